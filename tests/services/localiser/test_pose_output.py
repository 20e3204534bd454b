"""Odometry-rate pose output (issue 12): between filter updates, every odometry sample yields a
pose on loc/pose, the last update's map->odom correction applied to it, stamped with the
sample's stamp; ``pose_rate_hz: 0`` gives poses only at updates.

Odometry at 50 Hz paced in real time, a scan once a second, over a real loopback Zenoh (router
in the test, the localiser in-process as a client). The odometry stamps are the scenario's
shifted by 5 ms, so an update's pose (stamped at its scan) is told apart from the poses between
updates (stamped at odometry samples) by its stamp.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from raspectloc_common import keys
from raspectloc_common.geometry import compose, interpolate_poses, inverse, relative
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl.estimate import PoseEstimate as PoseEstimate_
from raspectloc_common.mcl.estimate import carry_estimate
from raspectloc_common.messages import Header, Odometry, Pose2D, PoseEstimate
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.trajectory import Trajectory
from services.localiser.feeder import s_to_ns
from services.localiser.params import load_config
from services.localiser.service import LocaliserService
from tests.services.localiser.conftest import HOTEL, wait_for, write_config
from tests.services.localiser.test_service import _scan_message, _wait_ready

SEED = 7
ODOM_SHIFT_S = 0.005
SCANS = (2, 7, 12, 17, 22, 27)  # one a second (scans come every 0.2 s in the scenario)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A 6 s corridor run along y = 7.5 m from x = 2 m at 0.5 m/s; odometry at 50 Hz."""
    preset_path = tmp_path_factory.mktemp("preset") / "small.yaml"
    preset_path.write_text("base: paper\nscan:\n  bearings: 61\n")
    t = np.arange(0.0, 6.0 + 1e-9, 1 / 30)
    poses = np.column_stack([2.0 + 0.5 * t, np.full_like(t, 7.5), np.zeros_like(t)])
    scenario = Scenario.build(
        MaterialMap.load(HOTEL), Trajectory(t, poses), load_preset(preset_path), SEED
    )
    assert np.allclose(np.diff(scenario.odometry.stamps), 0.02)
    return scenario, preset_path


class Poses:
    def __init__(self, bus) -> None:
        self.lock = threading.Lock()
        self.items: list[PoseEstimate] = []
        bus.subscribe(keys.LOC_POSE, PoseEstimate, self._on)

    def _on(self, msg: PoseEstimate) -> None:
        with self.lock:
            self.items.append(msg)

    def by_seq(self) -> list[PoseEstimate]:
        with self.lock:
            return sorted(self.items, key=lambda m: m.header.seq)


def _run(built, router, endpoint, root, tmp_path, **extra):
    """Start the localiser, stream the scenario at 50 Hz odometry and 1 Hz scans; returns
    (poses by seq, odometry stamps [ns], odometry poses, scan stamps [ns], diagnostics)."""
    scenario, preset_path = built
    body = {
        "map": str(HOTEL), "preset": str(preset_path), "filter": {"particles": 150},
        "seed": SEED, "initial": {"mode": "gaussian", "pose": [2.0, 7.5, 0.0],
                                  "sigma": [0.1, 0.1, 0.05]},
        "odometry_timeout_s": 1.0, "particles_rate_hz": 0.0, **extra,
    }  # fmt: skip
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser", body)
    service = LocaliserService(load_config(cfg))
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=service.run, args=(stop, ready.set), daemon=True)
    thread.start()
    try:
        assert ready.wait(60.0)
        poses = Poses(router)
        _wait_ready(router)
        odom = scenario.odometry
        stamps_ns = np.array([s_to_ns(t + ODOM_SHIFT_S) for t in odom.stamps], dtype=np.int64)
        scans = {i: _scan_message(scenario, i) for i in SCANS}
        pending = sorted(SCANS)
        start = time.monotonic()
        for j in range(len(odom)):
            while time.monotonic() < start + 0.02 * j:  # 50 Hz, as a robot's odometry
                time.sleep(0.002)
            msg = Odometry(header=Header(seq=j, stamp_ns=int(stamps_ns[j]), frame="odom"),
                           pose=Pose2D(*map(float, odom.poses[j])))  # fmt: skip
            router.publish(keys.ODOM, msg, block=True)
            while pending and scans[pending[0]].header.stamp_ns < stamps_ns[j]:
                router.publish(keys.PROBE_SCAN, scans[pending.pop(0)], block=True)
        processed = len(SCANS) - 1  # the last scan waits for odometry past it: none comes
        assert wait_for(lambda: service.counts["scans_processed"] >= processed, 20.0)
        n_expected = service.counts["pose_seq"]
        assert wait_for(lambda: len(poses.by_seq()) >= n_expected, 10.0)
        counters = service._diagnostic_counters()
        m = service.engine.params.motion
        counters["alphas"] = (m.alpha1, m.alpha2, m.alpha3, m.alpha4)
    finally:
        stop.set()
        thread.join(20.0)
    assert not thread.is_alive()
    # The service may still have turned a late odometry sample into a pose after the counters
    # were read: count what it published once it has stopped, and wait for all of it.
    counters["poses_between_updates"] = service.counts["poses_between_updates"]
    counters["updates"] = int(service.engine.counters["updates"])
    assert wait_for(lambda: len(poses.by_seq()) >= service.counts["pose_seq"], 10.0)
    scan_ns = np.array([scans[i].header.stamp_ns for i in SCANS], dtype=np.int64)
    assert not np.isin(scan_ns, stamps_ns).any()  # the two kinds of pose are told apart
    return poses.by_seq(), stamps_ns, odom.poses, scan_ns, counters


def test_poses_at_the_odometry_rate_are_the_correction_applied_to_odometry(
    built, router, endpoint, root, tmp_path
):
    poses, odom_ns, odom_poses, scan_ns, counters = _run(
        built, router, endpoint, root, tmp_path, pose_rate_hz=50.0
    )
    assert [p.header.seq for p in poses] == list(range(1, len(poses) + 1))  # none lost
    updates = [p for p in poses if p.header.stamp_ns in set(scan_ns.tolist())]
    between = [p for p in poses if p.header.stamp_ns in set(odom_ns.tolist())]
    assert len(updates) + len(between) == len(poses)
    assert len(updates) == counters["updates"] >= 4
    # The message says which kind each pose is.
    assert all(p.from_update for p in updates) and not any(p.from_update for p in between)
    assert len(between) == counters["poses_between_updates"]
    odom_s = odom_ns / 1e9
    last_update = None
    checked = 0
    for p in poses:
        if p in updates:
            last_update = p
            continue
        assert last_update is not None, "a pose between updates before the first update"
        assert p.header.stamp_ns > last_update.header.stamp_ns
        # T_map_odom = estimate ⊕ odom(t_update)^-1, applied to the sample at the pose's stamp.
        u = last_update
        at_update = interpolate_poses(odom_s, odom_poses, np.array([u.header.stamp_ns / 1e9]))[0]
        correction = compose([u.pose.x, u.pose.y, u.pose.yaw], inverse(at_update))
        sample = odom_poses[int(np.flatnonzero(odom_ns == p.header.stamp_ns)[0])]
        expected = compose(correction, sample)
        got = np.array([p.pose.x, p.pose.y, p.pose.yaw])
        np.testing.assert_allclose(got[:2], expected[:2], rtol=0, atol=1e-9)
        assert abs((got[2] - expected[2] + np.pi) % (2 * np.pi) - np.pi) < 1e-9
        # The update's covariance carried along the odometry (EKF prediction, motion noise).
        grown = carry_estimate(
            PoseEstimate_(np.array([u.pose.x, u.pose.y, u.pose.yaw]), u.covariance),
            relative(at_update, sample), counters["alphas"],
        )  # fmt: skip
        np.testing.assert_allclose(p.covariance, grown.covariance, rtol=1e-6, atol=1e-12)
        assert np.trace(p.covariance) > 0 and np.linalg.eigvalsh(p.covariance).min() > 0
        assert p.converged == u.converged and p.particle_count == u.particle_count
        checked += 1
    # Every odometry sample after the first update got its pose: the odometry rate, 50 Hz.
    stamps = np.array([p.header.stamp_ns for p in between])
    assert np.all(np.diff(stamps) == s_to_ns(0.02))
    first = int(np.flatnonzero(odom_ns == stamps[0])[0])
    # The sample just past the first scan is drained before that update (it brackets the
    # scan): the first pose between updates is at the next sample.
    assert stamps[0] - updates[0].header.stamp_ns <= s_to_ns(0.02) + s_to_ns(ODOM_SHIFT_S + 0.02)
    assert checked == len(between) > 0.8 * (len(odom_ns) - first)
    assert len(between) > 150


def test_pose_rate_zero_gives_poses_only_at_updates(built, router, endpoint, root, tmp_path):
    poses, _, _, scan_ns, counters = _run(built, router, endpoint, root, tmp_path, pose_rate_hz=0.0)
    assert [p.header.stamp_ns for p in poses] == sorted(p.header.stamp_ns for p in poses)
    assert {p.header.stamp_ns for p in poses} <= set(scan_ns.tolist())
    assert len(poses) == counters["updates"] >= 4
    assert counters["poses_between_updates"] == 0
