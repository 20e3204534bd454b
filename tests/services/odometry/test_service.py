"""The odometry service on real Zenoh (loopback router, client subprocess) and its config."""

from __future__ import annotations

import signal
import threading

import numpy as np
import pytest

from raspectloc_common import keys
from raspectloc_common.errors import ConfigError
from raspectloc_common.messages import Clock, Diagnostics, Odometry, Truth
from raspectloc_common.trajectory import Trajectory, write_tum
from services.odometry.service import OdometryServiceParams, parse_section
from services.odometry.sim import SimSource, to_ns
from services.odometry.sources import TumSourceParams
from tests.services.probe.harness import (
    HOTEL,
    Collector,
    Health,
    Service,
    bus_section,
    router,
    wait_until,
    write_preset,
)

START_S = 20.0  # generous: services may start at once on a shared 2-core machine
ROUTE = {"waypoints": [[2.0, 7.5], [3.5, 7.5]], "speed_m_s": 0.5}


def sim_section(preset, **extra) -> dict:
    return {"map": str(HOTEL), "route": ROUTE, "preset": str(preset), "seed": 4, **extra}


def watch(bus) -> tuple[Collector, Health]:
    col = Collector()
    for key, kind in ((keys.ODOM, Odometry), (keys.SIM_TRUTH, Truth), (keys.SIM_CLOCK, Clock)):
        bus.subscribe(key, kind, col.callback(key))
    return col, Health(bus)


def test_sim_publishes_odometry_truth_and_clock_of_the_scenario(tmp_path) -> None:
    preset = write_preset(tmp_path)
    section = sim_section(preset, speed=10.0, start_delay_s=0.2)
    source = SimSource(parse_section({"sim": section}, "odometry")[1])
    sc = source.scenario
    with router() as (bus, endpoint):
        col, health = watch(bus)
        config = {"bus": bus_section(), "odometry": {"sim": section}}
        with Service("odometry", config, tmp_path, endpoint, bus.root, "odo") as svc:
            assert svc.wait(START_S + 5) == 0, svc.output()  # exits 0 at the end of the route
        wait_until(lambda: not health.alive("odo"), 5.0, "the health token to vanish")
        items = col.snapshot()
    odom = [m for k, m in items if k == keys.ODOM]
    truth = [m for k, m in items if k == keys.SIM_TRUTH]
    clock = [m.sim_time_ns for k, m in items if k == keys.SIM_CLOCK]
    assert [m.header.stamp_ns for m in odom] == to_ns(sc.odometry.stamps).tolist()
    assert np.array_equal([[m.pose.x, m.pose.y, m.pose.yaw] for m in odom], sc.odometry.poses)
    assert all(m.header.frame == "odom" for m in odom)
    assert [m.header.stamp_ns for m in truth] == to_ns(sc.truth.stamps).tolist()
    assert np.array_equal([[m.pose.x, m.pose.y, m.pose.yaw] for m in truth], sc.truth.poses)
    assert clock == source.plan.ticks.tolist()  # every tick, in order, ending at the route's end
    # The order across keys is checked on the publishing side (test_sim.py): a receiver's
    # callbacks for different keys run on different Zenoh threads, so arrival order across
    # keys is not guaranteed (seen here: about 1 tick in 150 overtook its odometry).


def test_lockstep_holds_the_clock_until_diagnostics_report_progress(tmp_path) -> None:
    preset = write_preset(tmp_path)
    section = sim_section(preset, speed=50.0, lockstep=True, lockstep_service="loc")
    source = SimSource(parse_section({"sim": section}, "odometry")[1])
    ends = source.plan.scan_end_ns.tolist()
    with router() as (bus, endpoint):
        col, _ = watch(bus)

        def latest() -> int:
            ticks = [m.sim_time_ns for m in col.of(keys.SIM_CLOCK)]
            return max(ticks, default=-1)

        def report(n: int, service: str = "loc") -> None:
            bus.publish(keys.LOC_DIAGNOSTICS,
                        Diagnostics(service=service, counters={"scans_processed": n}))  # fmt: skip

        config = {"bus": bus_section(), "odometry": {"sim": section}}
        with Service("odometry", config, tmp_path, endpoint, bus.root, "odo") as svc:
            wait_until(lambda: latest() == ends[1], START_S, "the clock to reach scan 1's end")
            report(5, service="someone-else")  # not the localiser: ignored
            with pytest.raises(AssertionError):  # held: at speed 50 the route takes 60 ms
                wait_until(lambda: latest() > ends[1], 0.5, "the clock to pass scan 1")
            report(1)
            wait_until(lambda: latest() == ends[2], 5.0, "the clock to reach scan 2's end")
            assert svc.proc.poll() is None
            report(len(ends) - 1)
            wait_until(lambda: latest() == source.plan.ticks[-1], 5.0, "the end of the route")
            assert svc.proc.poll() is None  # still waiting for the last scan to be processed
            report(len(ends))
            assert svc.wait() == 0, svc.output()


def test_tum_source_replays_the_file(tmp_path) -> None:
    stamps = 1.7e9 + np.arange(12) * 0.05  # Unix-time stamps, as in recorded files
    poses = np.column_stack([np.linspace(0, 1, 12), np.zeros(12), np.linspace(0, 0.5, 12)])
    write_tum(tmp_path / "odom.tum", Trajectory(stamps, poses, "odom"))
    section = {"source": "tum", "tum": {"file": str(tmp_path / "odom.tum"), "rate": 5.0,
                                        "frame": "wheel_odom"}}  # fmt: skip
    with router() as (bus, endpoint):
        col, _ = watch(bus)
        config = {"bus": bus_section(), "odometry": section}
        with Service("odometry", config, tmp_path, endpoint, bus.root, "odo") as svc:
            assert svc.wait(START_S) == 0, svc.output()
    got = col.of(keys.ODOM)
    assert [m.header.stamp_ns for m in got] == to_ns(stamps).tolist()
    assert [m.header.seq for m in got] == list(range(12))
    assert all(m.header.frame == "wheel_odom" for m in got)
    assert np.allclose([[m.pose.x, m.pose.y, m.pose.yaw] for m in got], poses, atol=1e-12)
    assert col.of(keys.SIM_CLOCK) == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_cleanly_and_the_health_token_vanishes(tmp_path, sig: int) -> None:
    preset = write_preset(tmp_path)
    section = sim_section(preset, speed=0.5)
    with router() as (bus, endpoint):
        col, health = watch(bus)
        config = {"bus": bus_section(), "odometry": {"sim": section}}
        with Service("odometry", config, tmp_path, endpoint, bus.root, "odo") as svc:
            wait_until(lambda: health.alive("odo"), START_S, "the health token")
            wait_until(lambda: col.of(keys.SIM_CLOCK), 5.0, "the first clock tick")
            assert svc.stop(sig) == 0, svc.output()
        wait_until(lambda: not health.alive("odo"), 5.0, "the health token to vanish")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"lockstep": True, "lockstep_timeout_s": 0.3}, "lock-step: waited"),
        ({"wait_for": ["nobody"], "wait_for_timeout_s": 0.3}, "wait_for: 'nobody' not alive"),
    ],
    ids=["lockstep-timeout", "wait-for"],
)
def test_run_time_faults_exit_1_with_one_line(tmp_path, extra: dict, message: str) -> None:
    section = sim_section(write_preset(tmp_path), speed=50.0, **extra)
    with router() as (bus, endpoint):
        config = {"bus": bus_section(), "odometry": {"sim": section}}
        with Service("odometry", config, tmp_path, endpoint, bus.root, "odo") as svc:
            assert svc.wait(START_S) == 1
            last = svc.output().strip().splitlines()[-1]
            assert last.startswith("raspectloc odometry: error:") and message in last


def test_section_is_strict_and_names_the_field(tmp_path) -> None:
    params, source = parse_section({"source": "tum", "tum": {"file": "a.tum"}}, "f: odometry")
    assert params == OdometryServiceParams(source="tum") and source == TumSourceParams("a.tum")
    with pytest.raises(ConfigError, match=r"f: odometry.tum: unknown key 'speed'"):
        parse_section({"source": "tum", "tum": {"file": "a", "speed": 2}}, "f: odometry")
    with pytest.raises(ConfigError, match=r"odometry.sim: given, but the source is 'tum'"):
        parse_section({"source": "tum", "tum": {"file": "a"}, "sim": {}}, "odometry")
    with pytest.raises(ConfigError, match=r"source: 'gps' is not one of sim, tum"):
        parse_section({"source": "gps"}, "odometry")
    with pytest.raises(ConfigError, match=r"odometry.sim.lockstep: expected true or false"):
        parse_section({"sim": {"route": ROUTE, "lockstep": "yes"}}, "odometry")
    with pytest.raises(ConfigError, match=r"file: required"):
        parse_section({"source": "tum"}, "odometry")


def test_tum_source_ticks_the_watchdog_between_sparse_samples(tmp_path) -> None:
    from services.odometry.sim import TICK_EVERY_S
    from services.odometry.sources import TumSource
    from tests.services.odometry.test_sim import RecordingBus, Ticks

    stamps = np.array([0.0, 1.2])  # 1.2 s apart at rate 1: longer than a tick interval
    write_tum(tmp_path / "odom.tum", Trajectory(stamps, np.zeros((2, 3)), "odom"))
    source = TumSource(TumSourceParams(str(tmp_path / "odom.tum"), end_hold_s=0.6))
    bus, ticks = RecordingBus(), Ticks()
    source.run(bus, threading.Event(), True, ticks)
    assert [k for k, _ in bus.published] == [keys.ODOM, keys.ODOM]
    assert ticks.longest_gap() <= TICK_EVERY_S + 0.3, np.diff(ticks.at)


def test_watchdog_stall_must_be_positive() -> None:
    with pytest.raises(ValueError, match="watchdog_stall_s: must be finite and > 0, got nan"):
        OdometryServiceParams(watchdog_stall_s=float("nan"))
