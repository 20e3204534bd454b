"""The localiser and the ros2 odometry source in a ROS 2 graph, met by a stand-in ROS 2 node.

The stand-in (tests/services/ros2_standin.py) speaks rmw_zenoh's documented formats with zenoh,
struct and rosbags only. It publishes the scenario's odometry as nav_msgs/Odometry; the probe's
scans and the first truth go on our own keys as in test_service. It receives /amcl_pose, /tf and
/particle_cloud and sends /initialpose.
"""

from __future__ import annotations

import copy
import struct
import threading

import numpy as np
import pytest

pytest.importorskip("rosbags")

from raspectloc_common import keys  # noqa: E402
from raspectloc_common.bus import BusConfig, open_session  # noqa: E402
from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario  # noqa: E402
from raspectloc_common.geometry import compose, inverse, wrap_angle  # noqa: E402
from raspectloc_common.messages import Header, LidarScan, Odometry, Pose2D, Truth  # noqa: E402
from raspectloc_common.sim.presets import load_preset  # noqa: E402
from raspectloc_common.spectra import PreprocessingParams  # noqa: E402
from raspectloc_common.trajectory import Trajectory  # noqa: E402
from services.localiser.feeder import s_to_ns  # noqa: E402
from services.localiser.params import load_config  # noqa: E402
from services.localiser.service import LocaliserService  # noqa: E402
from services.odometry.ros2_source import Ros2Source, Ros2SourceParams  # noqa: E402
from tests.services import ros2_standin as ros  # noqa: E402
from tests.services.localiser.conftest import wait_for, write_config  # noqa: E402
from tests.services.localiser.test_service import (  # noqa: E402
    PARTICLES,
    SIGMA,
    Collector,
    _body,
    _scan_message,
    _wait_ready,
    scenario,  # noqa: F401  (the module fixture)
)

TOLERANCE_S = 0.5


def _ros_round_trip(odom: Trajectory) -> Trajectory:
    """The odometry as it comes out of a nav_msgs/Odometry (yaw through a quaternion)."""
    yaws = [ros.yaw(ros.pose(0.0, 0.0, float(y)).orientation) for y in odom.poses[:, 2]]
    return Trajectory(odom.stamps.copy(), np.column_stack([odom.poses[:, :2], yaws]))


@pytest.fixture(scope="module")
def ros_offline(scenario):  # noqa: F811
    """The offline engine on the same input the ROS-fed localiser gets."""
    built, preset_path = scenario
    fed = copy.copy(built)
    fed.odometry = _ros_round_trip(built.odometry)
    params = filter_params_for(load_preset(preset_path), particles=PARTICLES)
    return fed, run_scenario(fed, params, PreprocessingParams(), InitialPose(SIGMA))


class _Running:
    """Services on threads; ``stop()`` ends them all."""

    def __init__(self) -> None:
        self.stops, self.threads = [], []

    def start(self, target, *args) -> threading.Event:
        stop = threading.Event()
        thread = threading.Thread(target=target, args=(*args, stop), daemon=True)
        thread.start()
        self.stops.append(stop)
        self.threads.append(thread)
        return stop

    def stop(self) -> None:
        for stop in self.stops:
            stop.set()
        for thread in self.threads:
            thread.join(15.0)
        assert not any(t.is_alive() for t in self.threads)


def _run_source(source: Ros2Source, endpoint: str, root: str, ready: threading.Event,
                stop: threading.Event) -> None:  # fmt: skip
    with open_session(BusConfig(mode="client", connect=(endpoint,), root=root)) as bus:
        source.declare(bus)
        ready.set()
        source.run(bus, stop, True)


def _run_localiser(service: LocaliserService, ready: threading.Event, stop: threading.Event):
    service.run(stop, ready.set)


def _start_source(running, endpoint, root, **params) -> Ros2Source:
    source = Ros2Source(Ros2SourceParams(**params))
    ready = threading.Event()
    running.start(_run_source, source, endpoint, root, ready)
    assert ready.wait(10.0)
    return source


def test_a_ros2_fed_localiser_matches_the_offline_engine_and_speaks_rmw_zenoh(
    scenario, ros_offline, router, endpoint, root, tmp_path  # noqa: F811
):
    built, preset_path = scenario
    fed, offline = ros_offline
    ros2 = {"enabled": True, "transform_tolerance": TOLERANCE_S}
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser",
                       _body(preset_path, tmp_path, pose_rate_hz=0.0, ros2=ros2))  # fmt: skip
    service = LocaliserService(load_config(cfg))
    collector = Collector(router)
    node = ros.StandInNode(endpoint)
    running = _Running()
    try:
        ready = threading.Event()
        running.start(_run_localiser, service, ready)
        assert ready.wait(40.0)
        source = _start_source(running, endpoint, root)
        _wait_ready(router)
        # ROS graph: the localiser's and the source's tokens have reached the stand-in.
        assert wait_for(lambda: sum("/MS/" in t and "%odom/" in t for t in node.tokens) >= 1, 5.0)
        p0 = built.truth.poses[0]
        router.publish(keys.SIM_TRUTH, Truth(header=Header(stamp_ns=s_to_ns(built.truth.stamps[0])),
                       pose=Pose2D(*map(float, p0))), block=True)  # fmt: skip
        odom, j = fed.odometry, 0
        # An update's correction goes out on /tf with the next odometry sample, and lock-step
        # holds a scan until a sample covers it: once a sample covers an update's scan, wait
        # for that update's pose before the next sample, or a localiser lagging on a loaded
        # machine meets most of the tour's odometry first and broadcasts few corrections (seen
        # once: 1 of 11, beside two benchmarks). The updates are the offline engine's.
        update_stamps = offline.estimate.stamps
        for i in range(len(built)):
            t_end = built.schedule.stamps[i].max()
            sent = int(np.searchsorted(update_stamps, built.schedule.stamps[i - 1].max(), "right")) if i else 0  # fmt: skip
            while j < len(odom) and odom.stamps[j] <= t_end:
                node.publish("/odom", "nav_msgs/msg/Odometry",
                             ros.odometry(s_to_ns(odom.stamps[j]), *built.odometry.poses[j]))
                j += 1
                covered = min(int(np.searchsorted(update_stamps, odom.stamps[j - 1], "right")), sent)
                if covered > len(collector.poses):
                    assert wait_for(lambda j=j: source.counters()["odom_published"] >= j, 10.0)
                    assert wait_for(lambda n=covered: len(collector.poses) >= n, 30.0)
            # The scan goes straight to the localiser, the odometry through the relay: wait
            # until the relay has passed it on, or a loaded machine could deliver the scan
            # seconds ahead of its odometry (then refused as from the future).
            assert wait_for(lambda j=j: source.counters()["odom_published"] >= j, 10.0)
            router.publish(keys.PROBE_SCAN, _scan_message(built, i), block=True)
        while j < len(odom):
            node.publish("/odom", "nav_msgs/msg/Odometry",
                         ros.odometry(s_to_ns(odom.stamps[j]), *built.odometry.poses[j]))
            j += 1
        done = wait_for(lambda: collector.counter("scans_processed") == len(built), 60.0, every=0.05)
        assert done, collector.diagnostics[-1].counters if collector.diagnostics else "no diagnostics"
        assert wait_for(lambda: len(node.received["/amcl_pose"]) >= len(offline.estimate), 5.0)

        # Same poses as the offline engine on the same input.
        with collector.lock:
            poses = sorted(collector.poses, key=lambda m: m.header.seq)
        got = np.array([[p.pose.x, p.pose.y, p.pose.yaw] for p in poses])
        distributed = Trajectory(np.array([p.header.stamp_ns / 1e9 for p in poses]), got)
        assert len(got) == len(offline.estimate) > 5
        np.testing.assert_array_equal(distributed.stamps, offline.estimate.stamps)
        np.testing.assert_allclose(distributed.poses, offline.estimate.poses, rtol=0, atol=1e-9)
        # And it converged on the tour.
        truth_end = built.truth.poses[np.searchsorted(built.truth.stamps, distributed.stamps[-1])]
        assert np.hypot(*(got[-1, :2] - truth_end[:2])) < 0.3

        # /amcl_pose: rosbags decodes every sample; attachments valid, sequence 1, 2, 3, ...
        with node.lock:
            amcl = list(node.received["/amcl_pose"])
            tf = list(node.received["/tf"])
            cloud = list(node.received["/particle_cloud"])
        typename = "geometry_msgs/msg/PoseWithCovarianceStamped"
        assert {r.key for r in amcl} == {ros.data_key("/amcl_pose", typename)}
        seqs = [ros.parse_attachment(r.attachment)[0] for r in amcl]
        assert seqs == list(range(1, len(amcl) + 1))
        assert all(r.payload[:4] == b"\x00\x01\x00\x00" for r in amcl)
        decoded = [ros.STORE.deserialize_cdr(r.payload, typename) for r in amcl]
        assert all(m.header.frame_id == "map" for m in decoded)
        by_stamp = {p.header.stamp_ns: p for p in poses}
        for m in decoded:
            ours = by_stamp[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec]
            q = m.pose.pose
            assert q.position.x == pytest.approx(ours.pose.x, abs=1e-12)
            assert ros.yaw(q.orientation) == pytest.approx(wrap_angle(ours.pose.yaw), abs=1e-9)
            cov = np.asarray(m.pose.covariance).reshape(6, 6)
            assert cov[0, 0] == pytest.approx(ours.covariance[0, 0])
            assert cov[5, 5] == pytest.approx(ours.covariance[2, 2])

        # /tf: map -> odom, post-dated by the tolerance; applied to the odometry at an update it
        # gives that update's pose.
        assert len(tf) >= len(odom) // 2
        tf_seqs = [ros.parse_attachment(r.attachment)[0] for r in tf]
        assert tf_seqs == sorted(tf_seqs) and tf_seqs[0] == 1
        odom_at = {s_to_ns(t): p for t, p in zip(odom.stamps, built.odometry.poses, strict=True)}
        tol_ns = round(TOLERANCE_S * 1e9)
        transforms = []
        for r in tf:
            msg = ros.STORE.deserialize_cdr(r.payload, "tf2_msgs/msg/TFMessage")
            (t,) = msg.transforms
            assert (t.header.frame_id, t.child_frame_id) == ("map", "odom")
            stamp = t.header.stamp.sec * 10**9 + t.header.stamp.nanosec - tol_ns
            assert stamp in odom_at  # at an odometry sample, post-dated by the tolerance
            tr = t.transform
            transforms.append((stamp, [tr.translation.x, tr.translation.y, ros.yaw(tr.rotation)]))
        tf_stamps = np.array([s for s, _ in transforms])
        assert np.all(np.diff(tf_stamps) > 0)
        # Each transform is one update's correction (est ⊕ odom(t_update)^-1, the source's own
        # odometry), and most updates' corrections went out (the last ones may find no sample
        # after them: lock-step drains the tour's odometry ahead of the scans).
        corrections = np.array([
            compose([e.pose.x, e.pose.y, e.pose.yaw], inverse(odom_at[s]))
            for s, e in by_stamp.items() if s in odom_at
        ])  # fmt: skip
        sent = np.array([c for _, c in transforms])
        diff = np.abs(sent[:, None, :] - corrections[None, :, :]).max(axis=2)
        assert diff.min(axis=1).max() < 1e-9  # every transform is an update's correction
        checked = int((diff.min(axis=0) < 1e-9).sum())
        assert cloud, "no /particle_cloud"
        # The probe's scans, republished for `ros2 bag record`: our own type, decodable with
        # the definition alone (registered here from the text, as a bag reader would).
        # (Best effort, as sensor data: a burst may lose some on a loaded machine.)
        with node.lock:
            raman = list(node.received["/raman_scan"])
        assert raman and collector.counter("ros2_raman_scan_sent") == len(built)
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        from raspectloc_common.rosmsgs import RAMAN_SCAN, RAMAN_SCAN_MSG

        reader = get_typestore(Stores.ROS2_JAZZY)
        reader.register(get_types_from_msg(RAMAN_SCAN_MSG, RAMAN_SCAN))
        first = reader.deserialize_cdr(raman[0].payload, RAMAN_SCAN)
        # The first to arrive need not be scan 0 (best effort: lost while routes settle).
        sent_scans = [_scan_message(built, i) for i in range(len(built))]
        (i,) = [i for i, m in enumerate(sent_scans) if m.stamps_ns[0] == first.stamps_ns[0]]
        np.testing.assert_array_equal(first.stamps_ns, sent_scans[i].stamps_ns)

        # Graph: our node and endpoint tokens parse as rmw_zenoh's.
        with node.lock:
            tokens = [ros.parse_token(t) for t in node.tokens if "/NN/" in t or "raspectloc" in t]
        ours = [t for t in tokens if t["node"].startswith("raspectloc")]
        assert {t["node"] for t in ours if t["entity"] == "NN"} == {
            "raspectloc_localiser", "raspectloc_odometry"}  # fmt: skip
        pubs = {t["topic"]: t for t in ours if t["entity"] == "MP"}
        subs = {t["topic"]: t for t in ours if t["entity"] == "MS"}
        assert set(pubs) == {"/amcl_pose", "/tf", "/particle_cloud", "/raman_scan"}
        assert set(subs) == {"/odom", "/initialpose"}
        assert pubs["/amcl_pose"]["qos"] == ":1:,1:,:,:,,"  # transient local, depth 1
        assert pubs["/amcl_pose"]["hash"] == ros.STORE.hash_rihs01(typename)
        assert subs["/odom"]["type"] == "nav_msgs::msg::dds_::Odometry_"
        assert source.counters()["odom_published"] == len(odom)

        # /initialpose re-initialises the filter; one in another frame is counted and ignored.
        node.publish("/initialpose", typename, ros.initial_pose(4.0, 7.5, 0.0))
        node.publish("/initialpose", typename, ros.initial_pose(4.0, 7.5, 0.0, frame="odom"))
        assert wait_for(lambda: collector.counter("reinitialisations") == 1, 5.0)
        assert wait_for(lambda: collector.counter("ros2_initialpose_rejected") == 1, 5.0)
        assert collector.counter("ros2_initialpose_applied") == 1
        np.testing.assert_allclose(service.engine.poses.mean(axis=0)[:2], [4.0, 7.5], atol=0.05)
        assert checked >= len(corrections) - 2, (checked, len(corrections))
    finally:
        running.stop()
        node.close()


def test_bad_ros2_input_is_counted_and_never_published(router, endpoint, root, caplog):
    """No attachment, an old-style attachment, a payload of another type, a truncated one, a
    hash of another distribution, a frame mismatch: each counted, logged once, none reaches
    our odom key; good samples around them still do."""
    got, lidar = [], []
    router.subscribe(keys.ODOM, Odometry, got.append)
    router.subscribe(keys.LIDAR_SCAN, LidarScan, lidar.append)
    node = ros.StandInNode(endpoint)
    running = _Running()
    try:
        source = _start_source(running, endpoint, root, scan_topic="/scan",
                               lidar_mount=(0.1, 0.0, 0.0), scan_frame_id="laser")  # fmt: skip
        assert wait_for(lambda: any("%scan/" in t for t in node.tokens), 5.0)
        odom_type = "nav_msgs/msg/Odometry"
        good = ros.odometry(1_000_000_000, 1.0, 2.0, 0.5)
        key = ros.data_key("/odom", odom_type)
        cdr = bytes(ros.STORE.serialize_cdr(good, odom_type))
        other = bytes(ros.STORE.serialize_cdr(ros.initial_pose(0, 0, 0), "geometry_msgs/msg/PoseWithCovarianceStamped"))
        att = struct.pack("<qqB", 100, 0, 16) + b"g" * 16
        node.publish("/odom", odom_type, good)  # good (seq 1 of the stand-in's publisher)
        node.put_raw(key, cdr, None)  # no attachment
        node.put_raw(key, cdr, b"sequence_number=1;source_timestamp=0")  # pre-0.2.4 form
        node.put_raw(key, other, att)  # another type's CDR
        node.put_raw(key, cdr[: len(cdr) // 2], att)  # truncated
        node.publish("/odom", odom_type, good, type_hash="TypeHashNotSupported")  # Humble
        node.publish("/odom", odom_type, ros.odometry(2_000_000_000, 1, 2, 0.5, frame="world"))
        node.publish("/odom", odom_type, ros.odometry(3_000_000_000, 1.5, 2.0, 0.5))
        scan = ros.T["sensor_msgs/msg/LaserScan"](
            header=ros.header(3_000_000_000, "laser"), angle_min=-1.0, angle_max=1.0,
            angle_increment=1.0, time_increment=0.0, scan_time=0.1, range_min=0.1, range_max=5.0,
            ranges=np.array([1.0, 9.0, np.inf], dtype=np.float32),
            intensities=np.zeros(0, np.float32),
        )  # fmt: skip
        node.publish("/scan", "sensor_msgs/msg/LaserScan", scan)
        scan.header.frame_id = "base_link"
        node.publish("/scan", "sensor_msgs/msg/LaserScan", scan)
        assert wait_for(lambda: len(got) == 2 and len(lidar) == 1, 5.0), (got, source.counters())
        c = source.counters()
        assert c["ros2_odom_no_attachment"] == 1 and c["ros2_odom_bad_attachment"] == 1
        # The other type's payload and the truncated one do not decode as an Odometry.
        assert c["ros2_odom_undecodable"] == 2, c
        assert c["ros2_odom_wrong_type_hash"] == 1
        assert c["odom_frame_mismatch"] == 1 and c["scan_frame_mismatch"] == 1
        assert c["odom_published"] == 2 and c["scan_published"] == 1
        assert [m.header.stamp_ns for m in got] == [1_000_000_000, 3_000_000_000]
        assert got[0].pose.yaw == pytest.approx(0.5) and got[0].header.frame == "odom"
        (ls,) = lidar
        np.testing.assert_allclose(ls.angles, [-1.0, 0.0, 1.0])
        assert ls.ranges[0] == 1.0 and np.isnan(ls.ranges[1:]).all()  # beyond range_max: none
        assert (ls.mount.x, ls.range_max) == (0.1, 5.0)
        for kind in ("no_attachment", "bad_attachment", "undecodable", "wrong_type_hash"):
            assert caplog.text.count(f"({kind};") == 1, kind
    finally:
        running.stop()
        node.close()
