"""The localiser consumes ``lidar/scan`` on a real loopback Zenoh: policy, counters, use."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from raspectloc_common import keys
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import Header, LidarScan, Odometry, Pose2D, ProbeScan
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.trajectory import Trajectory
from services.localiser.feeder import engine_lidar, s_to_ns
from services.localiser.params import load_config
from services.localiser.service import LocaliserService
from tests.services.localiser.conftest import HOTEL, wait_for, write_config

MOUNT = (-0.05, 0.02, 0.1)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    """A 6 s corridor run with a lidar (10 Hz, 360 beams) and 61 probe bearings."""
    path = tmp_path_factory.mktemp("preset") / "lidar.yaml"
    path.write_text(
        f"base: paper\nscan:\n  bearings: 61\nlidar:\n  enabled: true\n  mount: {list(MOUNT)}\n"
    )
    t = np.arange(0.0, 6.0 + 1e-9, 1 / 30)
    poses = np.column_stack([2.0 + 0.5 * t, np.full_like(t, 7.5), np.zeros_like(t)])
    built = Scenario.build(MaterialMap.load(HOTEL), Trajectory(t, poses), load_preset(path), 3)
    return built, path


def _lidar_message(built: Scenario, i: int, mount=MOUNT, stamp_ns=None) -> LidarScan:
    r = built.lidar_scan(i)
    lidar = built.preset.lidar
    return LidarScan(
        header=Header(seq=i, stamp_ns=s_to_ns(r.stamp) if stamp_ns is None else stamp_ns, frame="lidar"),
        angles=r.angles, ranges=r.ranges, range_min=lidar.range_min_m,
        range_max=lidar.max_range_m, mount=Pose2D(*mount), sensor_id="sim-lidar",
    )  # fmt: skip


def _scan_message(built: Scenario, i: int) -> ProbeScan:
    r = built.scan(i)
    has = np.asarray(r.has_spectrum, dtype=bool)
    stamps_ns = np.array([s_to_ns(t) for t in r.stamps], dtype=np.int64)
    return ProbeScan(
        header=Header(seq=i, stamp_ns=int(stamps_ns.max()), frame="robot"),
        stamps_ns=stamps_ns, bearings=r.bearings, ranges=r.ranges,
        spectra=np.where(has[:, None], np.nan_to_num(r.spectra), 0.0), has_spectrum=has,
        axis=r.axis, integration_time_s=0.01, laser_power_mw=100.0,
    )  # fmt: skip


def test_engine_lidar_converts_the_message(scenario):
    built, _ = scenario
    msg = _lidar_message(built, 4)
    sweep = engine_lidar(msg)
    assert sweep.stamp == pytest.approx(built.lidar_stamps[4], abs=1e-9)
    np.testing.assert_array_equal(sweep.angles, msg.angles)
    assert (sweep.range_min, sweep.range_max) == (msg.range_min, msg.range_max)


def test_the_service_uses_lidar_scans_and_counts_rejections(
    scenario, router, endpoint, root, tmp_path
):
    built, preset_path = scenario
    body = {
        "map": str(HOTEL), "preset": str(preset_path), "seed": 3,
        "filter": {"particles": 200, "eps_range": 0.5, "eps_material": 0.5},
        "initial": {"mode": "gaussian", "pose": [2.0, 7.5, 0.0], "sigma": [0.2, 0.2, 0.1]},
        "lockstep": True, "odometry_timeout_s": 5.0, "particles_rate_hz": 0.0,
    }  # fmt: skip
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser", body)
    service = LocaliserService(load_config(cfg))
    assert service.config.filter.lidar_mount == MOUNT  # from the preset's lidar
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=service.run, args=(stop, ready.set), daemon=True)
    thread.start()
    try:
        assert ready.wait(30.0) and router.wait_alive("localiser", 30.0)
        odom, lidar_t = built.odometry, built.lidar_stamps
        j = k = 0
        for i in range(len(built)):
            t_end = built.schedule.stamps[i].max()
            while j < len(odom) and odom.stamps[j] <= t_end + 0.05:
                msg = Odometry(header=Header(seq=j, stamp_ns=s_to_ns(odom.stamps[j]), frame="odom"),
                               pose=Pose2D(*map(float, odom.poses[j])))  # fmt: skip
                router.publish(keys.ODOM, msg, block=True)
                j += 1
            while k < len(lidar_t) and lidar_t[k] <= t_end:
                router.publish(keys.LIDAR_SCAN, _lidar_message(built, k), block=True)
                k += 1
            if i == 3:
                # Out of order, from the future, before the odometry, garbage, a wrong mount.
                router.publish(keys.LIDAR_SCAN, _lidar_message(built, k - 2), block=True)
                router.publish(
                    keys.LIDAR_SCAN, _lidar_message(built, 0, stamp_ns=s_to_ns(1e6)), block=True
                )
                router._session.put(
                    router.key(keys.LIDAR_SCAN), b"\x00garbage", encoding=LidarScan.ENCODING
                )
            if i == 5 and k < len(lidar_t):  # the driver's mount is not the filter's
                router.publish(
                    keys.LIDAR_SCAN, _lidar_message(built, k, (0.0, 0.0, 0.0)), block=True
                )
                k += 1
            router.publish(keys.PROBE_SCAN, _scan_message(built, i), block=True)
        assert wait_for(lambda: service.counts["scans_processed"] == len(built), 30.0)
        c = service._diagnostic_counters()
        assert c["lidar_received"] == k + 2 and c["payloads_rejected_lidar"] == 1
        assert c["lidar_rejected_order"] == 1 and c["lidar_rejected_future"] == 1
        assert c["lidar_accepted"] == k and c["lidar_mount_mismatch"] == 1
        assert c["updates"] > 5 and c["lidar_scans_used"] == c["updates"]
        assert c["updates_without_lidar"] == 0
        pose = service._last.estimate.pose
        truth = built.truth.interpolate(np.array([service._last.stamp])).poses[0]
        assert np.hypot(*(pose[:2] - truth[:2])) < 0.2
    finally:
        stop.set()
        thread.join(10.0)
    assert not thread.is_alive()


def test_ros2_laser_scans_feed_the_range_model_through_the_relay(
    scenario, router, endpoint, root, tmp_path
):
    """Combined mode on a ROS 2 lidar: nav_msgs/Odometry and sensor_msgs/LaserScan from a
    stand-in ROS 2 node, relayed by the ros2 odometry source (with the lidar's mount), used by
    the localiser at every update."""
    pytest.importorskip("rosbags")
    from services.odometry.ros2_source import Ros2Source, Ros2SourceParams
    from tests.services import ros2_standin as ros
    from tests.services.localiser.test_ros2 import _run_source, _Running

    built, preset_path = scenario
    body = {
        "map": str(HOTEL), "preset": str(preset_path), "seed": 3,
        "filter": {"particles": 200, "eps_range": 0.5, "eps_material": 0.5,
                   "range_source": "lidar"},
        "initial": {"mode": "gaussian", "pose": [2.0, 7.5, 0.0], "sigma": [0.2, 0.2, 0.1]},
        "lockstep": True, "odometry_timeout_s": 5.0, "particles_rate_hz": 0.0,
    }  # fmt: skip
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser", body)
    service = LocaliserService(load_config(cfg))
    node = ros.StandInNode(endpoint)
    running = _Running()
    try:
        ready = threading.Event()
        running.start(lambda ready, stop: service.run(stop, ready.set), ready)
        assert ready.wait(30.0) and router.wait_alive("localiser", 30.0)
        source = Ros2Source(Ros2SourceParams(scan_topic="/scan", scan_frame_id="laser",
                                             lidar_mount=MOUNT))  # fmt: skip
        up = threading.Event()
        running.start(_run_source, source, endpoint, root, up)
        assert up.wait(10.0)
        assert wait_for(lambda: any("%scan/" in t and "/MS/" in t for t in node.tokens), 5.0)
        lidar = built.preset.lidar
        odom, lidar_t = built.odometry, built.lidar_stamps
        j = k = 0
        for i in range(len(built)):
            t_end = built.schedule.stamps[i].max()
            while j < len(odom) and odom.stamps[j] <= t_end + 0.05:
                node.publish("/odom", "nav_msgs/msg/Odometry",
                             ros.odometry(s_to_ns(odom.stamps[j]), *map(float, odom.poses[j])))
                j += 1
            while k < len(lidar_t) and lidar_t[k] <= t_end:
                r = built.lidar_scan(k)
                scan = ros.T["sensor_msgs/msg/LaserScan"](
                    header=ros.header(s_to_ns(r.stamp), "laser"),
                    angle_min=float(r.angles[0]), angle_max=float(r.angles[-1]),
                    angle_increment=float(r.angles[1] - r.angles[0]), time_increment=0.0,
                    scan_time=0.1, range_min=lidar.range_min_m, range_max=lidar.max_range_m,
                    ranges=np.where(np.isnan(r.ranges), np.inf, r.ranges).astype(np.float32),
                    intensities=np.zeros(0, np.float32),
                )  # fmt: skip
                node.publish("/scan", "sensor_msgs/msg/LaserScan", scan)
                k += 1
            # Odometry and lidar go through the relay, the scan straight: let the relay catch up.
            assert wait_for(lambda j=j, k=k: source.counters()["odom_published"] >= j
                            and source.counters()["scan_published"] >= k, 10.0)  # fmt: skip
            router.publish(keys.PROBE_SCAN, _scan_message(built, i), block=True)
        assert wait_for(lambda: service.counts["scans_processed"] == len(built), 30.0)
        c = service._diagnostic_counters()
        assert source.counters()["scan_published"] == k
        assert c["lidar_accepted"] == k and c["lidar_mount_mismatch"] == 0
        assert c["updates"] > 5 and c["lidar_scans_used"] == c["updates"]
        pose = service._last.estimate.pose
        truth = built.truth.interpolate(np.array([service._last.stamp])).poses[0]
        assert np.hypot(*(pose[:2] - truth[:2])) < 0.2
    finally:
        running.stop()
        node.close()
