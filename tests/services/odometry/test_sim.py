"""The sim source's tick plan, lock-step progress counter and parameters (no Zenoh)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from raspectloc_common.errors import DriverError
from raspectloc_common.messages import Diagnostics
from raspectloc_common.sim.route import RouteParams
from services.odometry.sim import (
    TICK_EVERY_S,
    Progress,
    SimSource,
    SimSourceParams,
    plan,
    to_ns,
    wait_ticking,
)
from tests.services.probe.harness import HOTEL, write_preset


def test_plan_matches_a_loop_written_from_the_rules() -> None:
    odom = np.arange(0.0, 2.0001, 0.02)
    truth = np.append(np.arange(0.0, 2.0, 1 / 30), 2.0)
    ends = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0])
    p = plan(odom, truth, ends)
    odom_ns, truth_ns, end_ns = to_ns(odom), to_ns(truth), to_ns(ends)
    expected = sorted(set(odom_ns.tolist()) | set(end_ns.tolist()) | {int(truth_ns[-1])})
    assert p.ticks.tolist() == expected
    for k, tick in enumerate(p.ticks.tolist()):
        # odometry up to the tick plus one more sample (the offline path's feeding rule)
        upto = min(sum(1 for t in odom_ns if t <= tick) + 1, len(odom_ns))
        assert p.odom_upto[k] == upto
        assert odom_ns[p.odom_upto[k] - 1] >= tick  # the tick is covered by odometry
        assert p.truth_upto[k] == sum(1 for t in truth_ns if t <= tick)
        # advancing past scan i's end needs scans_processed >= i
        passed = [i for i, e in enumerate(end_ns) if tick > e]
        assert p.need_processed[k] == (max(passed) if passed else -1)


def test_the_source_plans_the_scenario_it_builds(tmp_path) -> None:
    preset = write_preset(tmp_path)
    route = RouteParams(waypoints=((2.0, 7.5), (3.0, 7.5)), speed_m_s=0.5)
    source = SimSource(SimSourceParams(map=str(HOTEL), route=route, preset=str(preset), seed=2))
    sc = source.scenario
    assert np.array_equal(source.plan.odom_ns, to_ns(sc.odometry.stamps))
    assert np.array_equal(source.plan.scan_end_ns, to_ns(sc.schedule.stamps.max(axis=1)))
    assert source.plan.ticks[0] == to_ns(sc.truth.stamps[0])
    assert source.plan.ticks[-1] == to_ns(sc.truth.stamps[-1])
    assert set(source.plan.scan_end_ns.tolist()) <= set(source.plan.ticks.tolist())


def test_progress_is_monotone_and_filters_by_service() -> None:
    progress = Progress("loc")
    progress.on_diagnostics(Diagnostics(service="other", counters={"scans_processed": 9}))
    assert progress.processed == 0
    progress.on_diagnostics(Diagnostics(service="loc", counters={"scans_processed": 3}))
    progress.on_diagnostics(Diagnostics(service="loc", counters={"scans_processed": 1}))
    progress.on_diagnostics(Diagnostics(service="loc", counters={"scans_received": 7}))
    assert progress.processed == 3
    assert progress.wait(3, 0.0) and not progress.wait(4, 0.0)
    done = []
    waiter = threading.Thread(target=lambda: done.append(progress.wait(5, 5.0)))
    waiter.start()
    progress.on_diagnostics(Diagnostics(service="loc", counters={"scans_processed": 5.0}))
    waiter.join(5.0)
    assert done == [True]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({}, "route: required"),
        ({"speed": 0.0}, "speed must be"),
        ({"start_delay_s": -1.0}, "start_delay_s"),
        ({"wait_for": ("a/b",)}, r"wait_for\[0\]"),
        ({"seed": -1}, "seed"),
    ],
)
def test_params_are_checked(kwargs: dict, match: str) -> None:
    base = {"route": RouteParams(waypoints=((0.0, 0.0), (1.0, 0.0)))}
    args = kwargs if match == "route: required" else {**base, **kwargs}
    with pytest.raises(ValueError, match=match):
        SimSourceParams(**args)


class RecordingBus:
    """Stands in for a Bus: records every publish in order; wait_alive says yes."""

    root = "test/fake"

    def __init__(self) -> None:
        self.published: list[tuple[str, object]] = []

    def publish(self, key: str, msg: object, *, block: bool = False) -> None:
        assert block
        self.published.append((key, msg))

    def key(self, suffix: str) -> str:
        return f"{self.root}/{suffix}"

    def wait_alive(self, service: str, timeout: float) -> bool:
        return True


def test_run_publishes_odometry_and_truth_before_each_clock_tick(tmp_path) -> None:
    preset = write_preset(tmp_path)
    route = RouteParams(waypoints=((2.0, 7.5), (2.6, 7.5)), speed_m_s=0.5)
    params = SimSourceParams(
        map=str(HOTEL), route=route, preset=str(preset), seed=2, speed=1000.0, end_hold_s=0.0
    )
    source = SimSource(params)
    bus = RecordingBus()
    source.run(bus, threading.Event(), block=True)
    odom_ns = to_ns(source.scenario.odometry.stamps)
    truth_ns = to_ns(source.scenario.truth.stamps)
    odom = truth = -1
    ticks = []
    for key, msg in bus.published:
        if key == "odom":
            assert msg.header.stamp_ns == odom_ns[odom + 1]  # in order, none skipped
            odom += 1
        elif key == "sim/truth":
            assert msg.header.stamp_ns == truth_ns[truth + 1]
            truth += 1
        else:
            assert key == "sim/clock"
            t = msg.sim_time_ns
            ticks.append(t)
            assert odom_ns[odom] >= t and (odom + 1 == odom_ns.size or odom_ns[odom - 1] <= t)
            assert truth_ns[truth] <= t and (truth + 1 == truth_ns.size or truth_ns[truth + 1] > t)
    assert ticks == source.plan.ticks.tolist()
    assert odom + 1 == odom_ns.size and truth + 1 == truth_ns.size


def test_wall_time_base_needs_real_time_pace():
    import pytest

    from raspectloc_common.sim.route import RouteParams
    from services.odometry.sim import SimSourceParams

    route = RouteParams(waypoints=((2.0, 7.5), (3.0, 7.5)))
    assert SimSourceParams(route=route, time_base="wall").time_base == "wall"
    with pytest.raises(ValueError, match="time_base 'wall' needs speed 1.0"):
        SimSourceParams(route=route, time_base="wall", speed=2.0)
    with pytest.raises(ValueError, match="time_base"):
        SimSourceParams(route=route, time_base="gps")


class Ticks:
    """A watchdog's tick, recording when it was called."""

    def __init__(self) -> None:
        self.at = [time.monotonic()]

    def __call__(self) -> None:
        self.at.append(time.monotonic())

    def longest_gap(self) -> float:
        return float(np.max(np.diff(self.at + [time.monotonic()])))


def test_wait_ticking_slices_a_long_wait_and_stops_early() -> None:
    ticks, stop = Ticks(), threading.Event()
    t0 = time.monotonic()
    assert not wait_ticking(stop, 1.2, ticks)
    assert 1.2 <= time.monotonic() - t0 < 2.0
    assert len(ticks.at) >= 4 and ticks.longest_gap() <= TICK_EVERY_S + 0.3
    threading.Timer(0.2, stop.set).start()
    assert wait_ticking(stop, 10.0, ticks)
    assert wait_ticking(stop, -1.0, ticks)  # already stopped, nothing left to wait


class NeverAliveBus(RecordingBus):
    def wait_alive(self, service: str, timeout: float) -> bool:
        time.sleep(timeout)
        return False


def test_run_ticks_through_its_start_delay_wait_for_and_end_hold(tmp_path) -> None:
    preset = write_preset(tmp_path)
    route = RouteParams(waypoints=((2.0, 7.5), (2.6, 7.5)), speed_m_s=0.5)
    common = dict(map=str(HOTEL), route=route, preset=str(preset), seed=2, speed=1000.0)
    params = SimSourceParams(**common, start_delay_s=1.2, end_hold_s=1.2, wait_for=("probe",))
    ticks = Ticks()
    SimSource(params).run(RecordingBus(), threading.Event(), True, ticks)
    assert ticks.longest_gap() <= TICK_EVERY_S + 0.3, np.diff(ticks.at)
    params = SimSourceParams(**common, wait_for=("probe",), wait_for_timeout_s=1.2)
    ticks = Ticks()
    with pytest.raises(DriverError, match="wait_for: 'probe' not alive after 1.2 s"):
        SimSource(params).run(NeverAliveBus(), threading.Event(), True, ticks)
    assert len(ticks.at) >= 3 and ticks.longest_gap() <= TICK_EVERY_S + 0.3
