"""Clock faults (issue 7, item 5): the localiser's stated input policy (service docstring).

Scans stamped in the future, older than the odometry buffer or than ``max_scan_age_s``, out of
order; odometry stamps going back, leaping ahead, the clock stepping for good, the pose jumping;
arrival gaps. Inputs go through the service's subscriber callbacks (``on_scan``,
``on_odometry``: the code behind the bus after decoding) and its main-loop step; a fake bus
collects what it publishes. Every published pose must be finite.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time

import numpy as np
import pytest

from raspectloc_common import keys
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import Header, Odometry, Pose2D, PoseEstimate, ProbeScan
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.trajectory import Trajectory
from services.localiser.feeder import ArrivalGaps, OdometryFeeder, OdometryPolicy, s_to_ns
from services.localiser.params import load_config
from services.localiser.service import LocaliserService
from tests.services.localiser.conftest import HOTEL, write_config

SEED = 5
BASE_S = 1000.0  # added to every stamp, so that the clock can step back
DURATION_S = 12.0


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return corridor_scenario(tmp_path_factory)


def corridor_scenario(tmp_path_factory):
    """A 12 s corridor run along y = 7.5 m from x = 2 m at 0.5 m/s: 61 scans, 61 bearings."""
    preset_path = tmp_path_factory.mktemp("preset") / "small.yaml"
    preset_path.write_text("base: paper\nscan:\n  bearings: 61\n")
    t = np.arange(0.0, DURATION_S + 1e-9, 1 / 30)
    poses = np.column_stack([2.0 + 0.5 * t, np.full_like(t, 7.5), np.zeros_like(t)])
    scenario = Scenario.build(
        MaterialMap.load(HOTEL), Trajectory(t, poses), load_preset(preset_path), SEED
    )
    return scenario, preset_path


class FakeBus:
    """Collects what the service publishes (the main loop's only use of the bus here)."""

    def __init__(self) -> None:
        self.poses: list[PoseEstimate] = []

    def publish(self, key, msg, block=False) -> None:
        if key == keys.LOC_POSE:
            self.poses.append(msg)


class Harness:
    """A LocaliserService without Zenoh, fed scenario data through its callbacks."""

    def __init__(self, built, tmp_path, **extra) -> None:
        self.scenario, preset_path = built
        body = {
            "map": str(HOTEL), "preset": str(preset_path), "filter": {"particles": 150},
            "seed": SEED, "initial": {"mode": "gaussian", "pose": [2.0, 7.5, 0.0],
                                      "sigma": [0.1, 0.1, 0.05]},
            "odometry_timeout_s": 0.3, "particles_rate_hz": 0.0,
        }  # fmt: skip
        body.update(extra)
        cfg = write_config(
            tmp_path / "loc.yaml", "tcp/127.0.0.1:1", "test/clock", "localiser", body
        )
        self.service = LocaliserService(load_config(cfg))
        self.service._initialise_from_config()
        self.bus, self.stop = FakeBus(), threading.Event()
        self.next_odom = 0

    def odometry(self, j: int, dt_s: float = 0.0, offset=(0.0, 0.0, 0.0)) -> None:
        odom = self.scenario.odometry
        pose = odom.poses[j] + np.asarray(offset)
        msg = Odometry(header=Header(seq=j, stamp_ns=s_to_ns(odom.stamps[j] + BASE_S + dt_s), frame="odom"),
                       pose=Pose2D(*map(float, pose)))  # fmt: skip
        self.service.on_odometry(msg)

    def scan_msg(self, i: int, dt_s: float = 0.0) -> ProbeScan:
        r = self.scenario.scan(i)
        has = np.asarray(r.has_spectrum, dtype=bool)
        stamps_ns = np.array([s_to_ns(t + BASE_S + dt_s) for t in r.stamps], dtype=np.int64)
        return ProbeScan(
            header=Header(seq=i, stamp_ns=int(stamps_ns.max()), frame="robot"),
            stamps_ns=stamps_ns, bearings=r.bearings, ranges=r.ranges,
            spectra=np.where(has[:, None], np.nan_to_num(r.spectra), 0.0), has_spectrum=has,
            axis=r.axis, integration_time_s=0.01, laser_power_mw=100.0,
        )  # fmt: skip

    def run(self, scans, dt_s: float = 0.0, offset=(0.0, 0.0, 0.0)) -> None:
        """Odometry up to just past each scan, then the scan, then one main-loop step."""
        odom = self.scenario.odometry
        for i in scans:
            t_end = self.scenario.schedule.stamps[i].max()
            while self.next_odom < len(odom) and odom.stamps[self.next_odom] <= t_end + 0.05:
                self.odometry(self.next_odom, dt_s, offset)
                self.next_odom += 1
            self.deliver(self.scan_msg(i, dt_s))

    def deliver(self, scan: ProbeScan) -> None:
        self.service.on_scan(scan)
        self.service._step(self.bus, self.stop)

    def counter(self, name: str):
        return self.service._diagnostic_counters()[name]

    def error_m(self, dt_s: float = 0.0) -> float:
        """Position error of the last published pose against the truth at its stamp (less
        BASE_S and the clock step ``dt_s``)."""
        last = self.bus.poses[-1]
        truth = self.scenario.truth
        t = last.header.stamp_ns / 1e9 - BASE_S - dt_s
        tx, ty = (np.interp(t, truth.stamps, truth.poses[:, k]) for k in (0, 1))
        return float(math.hypot(last.pose.x - tx, last.pose.y - ty))

    def all_finite(self) -> bool:
        return all(
            np.all(np.isfinite([p.pose.x, p.pose.y, p.pose.yaw]))
            and np.all(np.isfinite(p.covariance))
            for p in self.bus.poses
        )


@pytest.mark.reliability
def test_future_order_and_stale_scans_are_rejected_and_counted(
    built, tmp_path, reliability_figures
):
    h = Harness(built, tmp_path)
    h.run(range(0, 5))
    processed = h.counter("scans_processed")
    assert processed >= 4 and h.bus.poses
    # Far in the future (an hour ahead of the odometry): rejected at once, no waiting.
    started = time.monotonic()
    h.deliver(h.scan_msg(5, dt_s=3600.0))
    assert h.counter("scans_rejected_future") == 1
    assert time.monotonic() - started < 0.25  # < odometry_timeout_s: it did not wait
    # Out of order and duplicate: older than (or as old as) the last processed scan.
    h.deliver(h.scan_msg(2))
    h.deliver(h.scan_msg(4))
    assert h.counter("scans_rejected_order") == 2
    # Within the tolerance but ahead of the odometry: held until the odometry comes.
    i = 5
    t_end = h.scenario.schedule.stamps[i].max()
    odom = h.scenario.odometry
    late = [j for j in range(h.next_odom, len(odom)) if odom.stamps[j] <= t_end + 0.05]
    h.next_odom = late[-1] + 1
    timer = threading.Timer(0.1, lambda: [h.odometry(j) for j in late])
    timer.start()
    h.deliver(h.scan_msg(i))
    timer.join()
    assert h.counter("scans_processed") == processed + 1
    assert h.counter("scans_dropped_odometry") == 0
    # Stale: odometry runs 5.5 s ahead while the scans stall (a partition of the probe link).
    t_next = h.scenario.schedule.stamps[6].max()
    while odom.stamps[h.next_odom] <= t_next + 5.5:
        h.odometry(h.next_odom)
        h.next_odom += 1
    h.deliver(h.scan_msg(6))
    assert h.counter("scans_rejected_stale") == 1
    assert h.counter("scans_dropped") == 4 and h.counter("scans_processed") == processed + 1
    assert h.all_finite()
    reliability_figures.update(
        injected="1 scan +3600 s, 2 out of order, 1 within tolerance, 1 stale by 5.5 s",
        scans_rejected_future=h.counter("scans_rejected_future"),
        scans_rejected_order=h.counter("scans_rejected_order"),
        scans_rejected_stale=h.counter("scans_rejected_stale"),
        held_and_processed=1,
        poses_published=len(h.bus.poses),
        poses_non_finite=h.counter("poses_non_finite"),
    )


def test_a_scan_older_than_the_odometry_buffer_is_stale(built, tmp_path):
    h = Harness(
        built, tmp_path, max_scan_age_s=0.0, filter={"particles": 150, "odometry_buffer_s": 1.0}
    )
    h.run(range(0, 20))
    processed = h.counter("scans_processed")
    oldest = h.service.engine.odometry.span[0]
    scan = h.scan_msg(20)
    stamps = scan.stamps_ns.copy()
    stamps[0] = s_to_ns(oldest - 0.5)  # its first reading predates the buffer
    h.deliver(dataclasses.replace(scan, stamps_ns=stamps))
    assert h.counter("scans_rejected_stale") == 1
    assert h.counter("scans_processed") == processed


@pytest.mark.reliability
def test_odometry_faults_are_rejected_or_rebased_and_the_pose_stays(
    built, tmp_path, reliability_figures
):
    h = Harness(built, tmp_path)
    h.run(range(0, 20))
    before = h.error_m()
    # Stamps going back, a stamp an hour ahead: rejected, the stream goes on.
    j = h.next_odom - 1
    h.odometry(j - 5)
    h.odometry(j, dt_s=3600.0)
    h.service._drain_odometry()
    assert h.counter("odometry_rejected_order") == 1
    assert h.counter("odometry_rejected_time_jump") == 1
    # The odometry resets to the origin from here on: an 8.5 m jump in one step.
    origin = -h.scenario.odometry.poses[h.next_odom]
    origin[2] = 0.0
    h.run(range(20, 30), offset=origin)
    assert h.counter("odometry_jumps") == 1
    assert h.counter("scans_processed") >= 25
    after_jump = h.error_m()
    assert after_jump < 0.5, f"the jump moved the particles: error {after_jump:.2f} m"
    # The robot's clock steps back 100 s for good: a new time line after 25 samples.
    shift = -100.0
    h.run(range(30, 34), dt_s=shift, offset=origin)
    assert h.counter("odometry_rebases") == 1
    assert h.counter("odometry_rejected_order") >= 25
    processed = h.counter("scans_processed")
    h.run(range(34, len(h.scenario)), dt_s=shift, offset=origin)
    assert h.counter("scans_processed") > processed, "no update on the new time line"
    assert h.error_m(shift) < 0.5
    assert h.all_finite() and h.counter("poses_non_finite") == 0
    reliability_figures.update(
        injected="odometry: 1 stamp back, 1 stamp +3600 s, a reset to the origin (8.5 m step), a -100 s clock step",
        odometry_rejected_order=h.counter("odometry_rejected_order"),
        odometry_rejected_time_jump=h.counter("odometry_rejected_time_jump"),
        odometry_jumps=h.counter("odometry_jumps"),
        odometry_rebases=h.counter("odometry_rebases"),
        error_before_m=round(before, 3),
        error_after_jump_m=round(after_jump, 3),
        error_end_m=round(h.error_m(shift), 3),
        poses_published=len(h.bus.poses),
    )


def test_feeder_policy_edges():
    f = OdometryFeeder(OdometryPolicy(max_future_s=1.0, max_time_rate=2.0, rebase_after=3))
    assert f.push(0.0, (0.0, 0.0, 0.0), arrival_s=0.0)
    assert not f.push(1.0, (math.nan, 0.0, 0.0), arrival_s=0.1)
    assert not f.push(math.inf, (0.0, 0.0, 0.0), arrival_s=0.1)
    assert f.counts["rejected_invalid"] == 2
    assert f.push(1.2, (0.1, 0.0, 0.0), arrival_s=0.1)  # 1.2 s <= 1.0 + 2 * 0.1
    assert not f.push(5.0, (0.1, 0.0, 0.0), arrival_s=0.2)  # 3.8 s > 1.0 + 2 * 0.1
    assert f.counts["rejected_time_jump"] == 1 and f.newest_stamp == 1.2
    assert f.push(2.2, (0.2, 0.0, 0.1), arrival_s=1.2)
    # A turn of 3 rad in 0.1 s is a jump: the corrected pose does not move across it.
    assert f.push(2.3, (0.2, 0.0, 3.1), arrival_s=1.3)
    assert f.counts["jumps"] == 1
    assert np.allclose(f.newest_pose, (0.2, 0.0, 0.1))
    # Later steps keep their motion in the robot frame: 0.1 m backwards (raw yaw 3.1 rad).
    assert f.push(2.4, (0.3, 0.0, 3.1), arrival_s=1.4)
    back = (0.1 * math.cos(3.1), -0.1 * math.sin(3.1))  # the step seen from the robot
    expected = (0.2 + math.cos(0.1) * back[0] - math.sin(0.1) * back[1],
                math.sin(0.1) * back[0] + math.cos(0.1) * back[1], 0.1)  # fmt: skip
    assert np.allclose(f.newest_pose, expected)
    # Inconsistent rejected samples never rebase; three consistent ones do.
    for stamp in (0.5, 0.1, 2.0):  # going back, then 1.9 s ahead: no common time line
        assert not f.push(stamp, (0.3, 0.0, 3.1), arrival_s=1.5)
    assert f.counts["rebases"] == 0
    assert not f.push(2.05, (0.3, 0.0, 3.1), arrival_s=1.5)
    assert f.push(2.1, (0.3, 0.0, 3.1), arrival_s=1.5) and f.rebased
    assert f.counts["rebases"] == 1 and f.newest_stamp == 2.1 and f.pending == 1
    assert f.rejected == f.counts["rejected_order"] + 3  # 2 invalid + 1 time jump
    assert f.received == 6


def test_arrival_gaps():
    gaps = ArrivalGaps(threshold_s=1.0)
    assert gaps.summary("scan", now=5.0) == {
        "scan_gap_max_s": 0.0, "scan_gaps": 0, "last_scan_age_s": -1.0,
    }  # fmt: skip
    for t in (0.0, 0.5, 2.0, 2.2, 12.2):
        gaps.note(t)
    assert gaps.summary("scan", now=13.0) == pytest.approx(
        {"scan_gap_max_s": 10.0, "scan_gaps": 2, "last_scan_age_s": 0.8}
    )


def test_service_reports_arrival_gaps(built, tmp_path):
    h = Harness(built, tmp_path, input_gap_s=0.5)
    h.run(range(0, 3))  # the first update compiles the kernels: maybe a gap already
    before = h.service._diagnostic_counters()
    time.sleep(0.7)
    h.run(range(3, 4))
    c = h.service._diagnostic_counters()
    assert c["scan_gaps"] == before["scan_gaps"] + 1 and c["scan_gap_max_s"] >= 0.7
    assert c["odometry_gaps"] == before["odometry_gaps"] + 1
    assert c["input_gaps"] == c["scan_gaps"] + c["odometry_gaps"]
    assert c["input_gap_max_s"] == max(c["scan_gap_max_s"], c["odometry_gap_max_s"])
    assert 0.0 <= c["last_scan_age_s"] < 0.5


def test_a_restarted_odometry_source_starts_a_new_time_line_without_moving_the_pose():
    """Stamps and pose both restart from zero (the source was restarted): after rebase_after
    samples the new time line is taken, and the pose jump across it is rebased too."""
    f = OdometryFeeder(OdometryPolicy(rebase_after=4))
    for k in range(50):
        assert f.push(100.0 + 0.02 * k, (10.0 + 0.01 * k, 0.0, 0.0), arrival_s=0.02 * k)
    held = f.newest_pose
    results = [f.push(0.02 * k, (0.01 * k, 0.0, 0.0), arrival_s=1.0 + 0.02 * k) for k in range(6)]
    assert results == [False, False, False, True, True, True] and f.rebased
    assert f.counts["rebases"] == 1 and f.counts["jumps"] == 1
    # The rebase sample sits where the old time line left off; later steps move from there.
    assert np.allclose(f.newest_pose, (held[0] + 0.02, 0.0, 0.0))


def test_after_an_odometry_outage_a_scan_waits_instead_of_being_from_the_future(built, tmp_path):
    """The future bound grows with the local time since the newest odometry arrived, so the
    scans that come back with the odometry after an outage are not taken for future ones."""
    h = Harness(built, tmp_path)
    h.run(range(0, 20))
    processed = h.counter("scans_processed")
    h.deliver(h.scan_msg(30))  # 2.2 s after the newest odometry, right away: from the future
    assert h.counter("scans_rejected_future") == 1
    time.sleep(0.3)  # an outage: the bound is now >= 1 + 10 * 0.3 s ahead of the odometry
    odom, t_end = h.scenario.odometry, h.scenario.schedule.stamps[31].max()
    late = [j for j in range(h.next_odom, len(odom)) if odom.stamps[j] <= t_end + 0.05]
    timer = threading.Timer(0.05, lambda: [h.odometry(j) for j in late])
    timer.start()
    h.deliver(h.scan_msg(31))
    timer.join()
    assert h.counter("scans_rejected_future") == 1
    assert h.counter("scans_processed") == processed + 1


def test_a_pose_saved_after_an_odometry_jump_resumes_in_the_right_place(built, tmp_path):
    # The odometry source restarts (its poses jump back to the origin); the localiser corrects
    # for the jump, converges and saves; then the localiser restarts too and carries the saved
    # pose by the odometry it now sees (the restarted source's frame, with no correction).
    state = str(tmp_path / "state.json")
    h = Harness(built, tmp_path, state_file=state)
    h.run(range(0, 20))
    origin = -h.scenario.odometry.poses[h.next_odom]
    origin[2] = 0.0
    h.run(range(20, 40), offset=origin)
    assert h.counter("odometry_jumps") == 1
    assert h.service._last.modes.converged
    h.service._save_state(force=True)
    # Resumed 1 s (30 odometry samples) later.
    (tmp_path / "resumed").mkdir()
    h2 = Harness(built, tmp_path / "resumed", state_file=state,
                 initial={"mode": "saved", "sigma": [0.05, 0.05, 0.02]})  # fmt: skip
    j = h.next_odom + 30
    h2.odometry(j, offset=origin)
    h2.service._step(h2.bus, h2.stop)
    assert h2.service._initialised
    pose = h2.service.engine.estimate().pose
    truth = h.scenario.truth
    t = h.scenario.odometry.stamps[j]
    tx, ty = (np.interp(t, truth.stamps, truth.poses[:, k]) for k in (0, 1))
    assert math.hypot(pose[0] - tx, pose[1] - ty) < 0.3, (pose, (tx, ty))
    # The first scan comes 2 s (1 m) later: its update moves the particles by the odometry
    # since the pose was carried, so the first published pose is still right.
    h2.next_odom = j + 1
    first = next(i for i in range(len(h.scenario)) if h.scenario.schedule.stamps[i].min() > t + 2.0)
    h2.run([first, first + 1], offset=origin)
    assert h2.counter("updates") >= 1 and h2.bus.poses
    assert h2.error_m() < 0.3, h2.error_m()


@pytest.mark.parametrize("extrapolate_s", [0.0, 0.05])
def test_a_scan_just_past_the_odometry_waits_or_is_extrapolated(built, tmp_path, extrapolate_s):
    # The odometry stops before the scan's last reading (its next sample is still on the
    # way): without extrapolation the scan waits odometry_timeout_s and is dropped; with it,
    # the scan is processed at once and the pose stays on the truth.
    h = Harness(built, tmp_path, odometry_extrapolate_s=extrapolate_s)
    h.run(range(0, 6))
    i = 6
    t_end = h.scenario.schedule.stamps[i].max()
    odom = h.scenario.odometry
    while odom.stamps[h.next_odom] < t_end:
        h.odometry(h.next_odom)
        h.next_odom += 1
    gap = t_end - odom.stamps[h.next_odom - 1]
    assert 0 < gap <= 0.05
    updates = lambda: sum(p.from_update for p in h.bus.poses)  # noqa: E731
    before = updates()
    started = time.monotonic()
    h.deliver(h.scan_msg(i))
    waited = time.monotonic() - started
    if extrapolate_s:
        assert waited < 0.2 and updates() == before + 1  # odometry_timeout_s is 0.3
        assert h.counter("odometry_extrapolated") == 1 and h.error_m() < 0.1
        h.run(range(7, 12))  # the odometry after it: the sample at the scan's stamp, if any,
        assert h.counter("scans_processed") >= 10 and h.error_m() < 0.1  # dropped
        assert h.counter("scans_dropped") == 0
    else:
        assert waited >= 0.3 and updates() == before
        assert h.counter("scans_dropped_odometry") == 1
        assert h.counter("odometry_extrapolated") == 0
    assert h.all_finite()
