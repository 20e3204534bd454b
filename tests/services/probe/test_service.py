"""The probe service on real Zenoh (loopback router, client subprocess) and its config section."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from raspectloc_common import keys
from raspectloc_common.bus import BusConfig, QueryError, open_session
from raspectloc_common.errors import ConfigError
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import (
    Clock,
    Header,
    ProbeConfigReply,
    ProbeConfigRequest,
    ProbeScan,
)
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.route import load_route
from raspectloc_common.sim.scenario import Scenario
from services.probe.drivers import SimProbeParams, to_ns
from services.probe.service import ProbeServiceParams, _Health, _loop, parse_section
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

SEED = 11
ROUTE = {"waypoints": [[2.0, 7.5], [3.5, 7.5]], "speed_m_s": 0.5}
START_S = 20.0  # generous: two services may start at once on a shared 2-core machine


def sim_section(preset) -> dict:
    return {"map": str(HOTEL), "route": ROUTE, "preset": str(preset), "seed": SEED}


def scenario_for(preset) -> Scenario:
    params = parse_section({"sim": sim_section(preset)}, "probe")[1]
    truth = load_route(params.route)
    return Scenario.build(MaterialMap.load(HOTEL), truth, load_preset(preset), SEED)


def assert_scan_equals(msg: ProbeScan, readings, lo: int = 0, hi: int | None = None) -> None:
    sl = slice(lo, hi)
    has = readings.has_spectrum[sl]
    assert np.array_equal(msg.stamps_ns, to_ns(readings.stamps[sl]))
    assert np.array_equal(msg.bearings, readings.bearings[sl])
    assert np.array_equal(msg.ranges, readings.ranges[sl], equal_nan=True)
    assert np.array_equal(msg.has_spectrum, has)
    assert np.array_equal(msg.spectra[has], readings.spectra[sl][has])
    assert msg.axis.same_as(readings.axis)


class Rig:
    """A router with a probe subprocess, a scan collector and a way to drive the clock."""

    def __init__(self, bus, endpoint, tmp_path, section: dict) -> None:
        self.bus = bus
        self.scans = Collector()
        bus.subscribe(keys.PROBE_SCAN, ProbeScan, self.scans.callback("scan"))
        self.health = Health(bus)
        config = {"bus": bus_section(), "probe": section}
        self.service = Service("probe", config, tmp_path, endpoint, bus.root, "probe1")
        wait_until(lambda: self.health.alive("probe1"), START_S, "the probe's health token")

    def clock_to(self, t_ns: int, count: int) -> list[ProbeScan]:
        """Publish the clock at t_ns (again while waiting) until ``count`` scans arrived."""

        def arrived() -> bool:
            self.bus.publish(keys.SIM_CLOCK, Clock(header=Header(stamp_ns=t_ns), sim_time_ns=t_ns))
            return len(self.scans.of("scan")) >= count

        wait_until(arrived, 10.0, f"{count} scans after clock {t_ns}", poll=0.05)
        return self.scans.of("scan")

    def stop(self) -> None:
        assert self.service.stop() == 0, self.service.output()
        wait_until(lambda: not self.health.alive("probe1"), 5.0, "the health token to vanish")


def test_scans_equal_the_scenario_and_srv_config_changes_and_rejects(tmp_path) -> None:
    preset = write_preset(tmp_path)
    ref = scenario_for(preset)
    ends = to_ns(ref.schedule.stamps.max(axis=1))
    with router() as (bus, endpoint):
        rig = Rig(bus, endpoint, tmp_path, {"sim": sim_section(preset)})
        with rig.service:
            got = rig.clock_to(int(ends[2]), 3)
            assert [m.header.seq for m in got] == [0, 1, 2]
            for i, msg in enumerate(got):
                assert msg.header.stamp_ns == ends[i] and msg.header.frame == "robot"
                assert msg.laser_power_mw == 100.0 and msg.probe_id == "sim:small"
                assert_scan_equals(msg, ref.scan(i))
            reply = bus.query(
                keys.SRV_PROBE_CONFIG, ProbeConfigRequest(laser_power_mw=0.0), ProbeConfigReply
            )
            assert (reply.laser_power_mw, reply.integration_time_s) == (0.0, 0.01)
            off = rig.clock_to(int(ends[3]), 4)[3]
            assert off.laser_power_mw == 0.0 and not off.has_spectrum.any()
            for request, field in (
                (ProbeConfigRequest(laser_power_mw=1e6), "laser_power_mw"),
                (ProbeConfigRequest(integration_time_s=100.0), "integration_time_s"),
            ):
                with pytest.raises(QueryError, match=field) as err:
                    bus.query(keys.SRV_PROBE_CONFIG, request, ProbeConfigReply)
                assert err.value.code == "bad_request"
            reply = bus.query(
                keys.SRV_PROBE_CONFIG,
                ProbeConfigRequest(integration_time_s=0.02, laser_power_mw=100.0),
                ProbeConfigReply,
            )
            assert (reply.integration_time_s, reply.laser_power_mw) == (0.02, 100.0)
            longer = rig.clock_to(int(ends[4]), 5)[4]
            assert longer.integration_time_s == 0.02
            lit = longer.has_spectrum
            # Twice the integration time: about twice the signal over the dark level.
            assert longer.spectra[lit].mean() > 1.5 * got[0].spectra[got[0].has_spectrum].mean()
            rig.stop()


def test_per_reading_publishes_one_message_per_reading_grouped_by_seq(tmp_path) -> None:
    preset = write_preset(tmp_path, mode="rotating", bearings=6, rotation_hz=2.0)
    ref = scenario_for(preset)
    stamps = to_ns(ref.schedule.stamps)
    r = stamps.shape[1]
    with router() as (bus, endpoint):
        section = {"publish": "per_reading", "sim": sim_section(preset)}
        rig = Rig(bus, endpoint, tmp_path, section)
        with rig.service:
            part = rig.clock_to(int(stamps[0, 2]), 3)
            assert [m.header.seq for m in part] == [0, 1, 2]
            got = rig.clock_to(int(stamps[1, -1]), 2 * r)
            assert [m.header.seq for m in got] == list(range(2 * r))
            assert all(m.n_readings == 1 for m in got)
            for i in range(2):
                group = [m for m in got if m.header.seq // r == i]
                for j, msg in enumerate(group):
                    assert msg.header.stamp_ns == stamps[i, j]
                    assert_scan_equals(msg, ref.scan(i), j, j + 1)
            rig.stop()


def test_section_is_strict_and_names_the_field() -> None:
    sim = {"map": str(HOTEL), "route": ROUTE}
    params, driver = parse_section({"publish": "per_reading", "sim": sim}, "f.yaml: probe")
    assert params == ProbeServiceParams(publish="per_reading")
    assert isinstance(driver, SimProbeParams) and driver.route.speed_m_s == 0.5
    with pytest.raises(ConfigError, match=r"f.yaml: probe.sim: unknown key 'sed'"):
        parse_section({"sim": {**sim, "sed": 1}}, "f.yaml: probe")
    with pytest.raises(ConfigError, match=r"probe: unknown key 'rate'"):
        parse_section({"rate": 1, "sim": sim}, "probe")
    with pytest.raises(ConfigError, match=r"publish: 'sometimes' is not one of"):
        parse_section({"publish": "sometimes", "sim": sim}, "probe")
    with pytest.raises(ConfigError, match=r"driver: 'vendor' is not one of sim, serial"):
        parse_section({"driver": "vendor"}, "probe")
    with pytest.raises(ConfigError, match=r"probe.serial: port: required"):
        parse_section({"driver": "serial"}, "probe")
    with pytest.raises(ConfigError, match=r"route: required"):
        parse_section({"sim": {"map": str(HOTEL)}}, "probe")


class _StuckDriver:
    """A driver that is up and delivers nothing; its read hangs while ``stuck`` is set."""

    up, finished = True, False

    def __init__(self) -> None:
        self.stuck, self.release = threading.Event(), threading.Event()
        self.stuck_at = 0.0

    def read(self, timeout: float):
        if self.stuck.is_set():
            self.stuck_at = time.monotonic()
            self.release.wait(20.0)
            self.stuck.clear()
        time.sleep(timeout)
        return None


def test_a_stuck_loop_withdraws_the_health_token(caplog) -> None:
    stall_s, driver, stop = 0.5, _StuckDriver(), threading.Event()
    params = ProbeServiceParams(watchdog_stall_s=stall_s)
    with router() as (hub, endpoint):
        health = Health(hub)
        bus = open_session(BusConfig(mode="client", connect=(endpoint,), root=hub.root))
        args = (bus, driver, params, stop, _Health(bus, "probe", stall_s))
        thread = threading.Thread(target=_loop, args=args, daemon=True)
        thread.start()
        try:
            wait_until(lambda: health.alive("probe"), 10.0, "the probe's token")
            time.sleep(3 * stall_s)  # idle reads (0.1 s each) keep it
            assert health.alive("probe")
            driver.stuck.set()
            wait_until(lambda: not health.alive("probe"), 10.0, "the token to go")
            assert time.monotonic() - driver.stuck_at <= stall_s + 1.0
            assert "probe: main loop stuck" in caplog.text
            driver.release.set()
            wait_until(lambda: health.alive("probe"), 10.0, "the token to come back")
        finally:
            driver.release.set()
            stop.set()
            thread.join(5.0)
            bus.close()
    assert not thread.is_alive()


def test_watchdog_stall_must_be_positive() -> None:
    with pytest.raises(ValueError, match="watchdog_stall_s: must be finite and > 0, got 0"):
        ProbeServiceParams(watchdog_stall_s=0.0)
