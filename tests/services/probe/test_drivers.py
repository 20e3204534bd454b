"""The sim probe driver without Zenoh: scans equal Scenario.scan(i), pacing, settings, imports."""

from __future__ import annotations

import subprocess
import sys
import threading
from dataclasses import replace

import numpy as np
import pytest

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.route import RouteParams, load_route
from raspectloc_common.sim.scenario import Scenario
from services.probe.drivers import (
    DRIVERS,
    DriverContext,
    SimClock,
    SimProbeDriver,
    SimProbeParams,
    to_ns,
)
from tests.services.probe.harness import HOTEL, REPO, write_preset

ROUTE = RouteParams(waypoints=((2.0, 7.5), (3.5, 7.5)), speed_m_s=0.5)


def make_driver(tmp_path, per_reading: bool = False, **scan) -> tuple[SimProbeDriver, SimClock]:
    preset = write_preset(tmp_path, **scan)
    params = SimProbeParams(map=str(HOTEL), route=ROUTE, preset=str(preset), seed=5)
    clock = SimClock()
    return SimProbeDriver(params, DriverContext(clock, per_reading)), clock


def reference(tmp_path, **probe) -> Scenario:
    """The offline path's scenario for the same inputs (probe physics overridden)."""
    preset = load_preset(tmp_path / "small.yaml")
    if probe:
        preset = replace(preset, probe=replace(preset.probe, **probe))
    return Scenario.build(MaterialMap.load(HOTEL), load_route(ROUTE), preset, 5)


def assert_equal_scan(msg, readings, laser_on: bool = True) -> None:
    assert np.array_equal(msg.stamps_ns, to_ns(readings.stamps))
    assert np.array_equal(msg.bearings, readings.bearings)
    assert np.array_equal(msg.ranges, readings.ranges, equal_nan=True)
    has = readings.has_spectrum if laser_on else np.zeros_like(readings.has_spectrum)
    assert np.array_equal(msg.has_spectrum, has)
    assert np.array_equal(msg.spectra[has], readings.spectra[has])
    assert np.all(msg.spectra[~has] == 0.0)
    assert msg.axis.same_as(readings.axis)


def test_scans_are_released_by_the_clock_and_equal_the_scenario(tmp_path) -> None:
    driver, clock = make_driver(tmp_path)
    ref = reference(tmp_path)
    assert len(driver.scenario) == len(ref) > 5
    assert driver.read(0.01) is None  # no clock yet
    ends = driver.scan_end_ns
    clock.advance(int(ends[2]) - 1)
    got = [driver.read(0.01) for _ in range(3)]
    assert [c.scan_index for c in got[:2]] == [0, 1] and got[2] is None
    clock.advance(int(ends[2]))
    got.append(driver.read(0.01))
    for i, chunk in enumerate(got[:2] + got[3:]):
        assert chunk.completes_scan and chunk.first_reading == 0
        assert chunk.scan.header.stamp_ns == ends[i]
        assert chunk.scan.integration_time_s == 0.01 and chunk.scan.laser_power_mw == 100.0
        assert_equal_scan(chunk.scan, ref.scan(i))
        assert chunk.scan.has_spectrum.any()


def test_per_reading_releases_one_reading_at_its_stamp(tmp_path) -> None:
    driver, clock = make_driver(tmp_path, per_reading=True, mode="rotating", bearings=8)
    ref = reference(tmp_path).scan(0)
    stamps = to_ns(ref.stamps)
    clock.advance(int(stamps[2]))
    chunks = [driver.read(0.01) for _ in range(4)]
    assert chunks[3] is None
    clock.advance(int(stamps[-1]))
    chunks = chunks[:3] + [driver.read(0.01) for _ in range(5)]
    assert [c.first_reading for c in chunks] == list(range(8))
    assert chunks[-1].completes_scan and not chunks[0].completes_scan
    for j, chunk in enumerate(chunks):
        assert chunk.scan.n_readings == 1 and chunk.scan.header.stamp_ns == stamps[j]
    whole = {name: np.concatenate([getattr(c.scan, name) for c in chunks])
             for name in ("stamps_ns", "bearings", "ranges", "has_spectrum", "spectra")}  # fmt: skip
    assert np.array_equal(whole["bearings"], ref.bearings)
    assert np.array_equal(whole["has_spectrum"], ref.has_spectrum)
    assert np.array_equal(whole["spectra"][ref.has_spectrum], ref.spectra[ref.has_spectrum])


def test_configure_changes_the_physics_of_later_scans(tmp_path) -> None:
    driver, clock = make_driver(tmp_path)
    clock.advance(int(driver.scan_end_ns[1]))
    assert driver.read(0.01).scan_index == 0
    settings = driver.configure(integration_time_s=0.02, laser_power_mw=50.0)
    assert (settings.integration_time_s, settings.laser_power_mw) == (0.02, 50.0)
    chunk = driver.read(0.01)
    assert (chunk.scan.integration_time_s, chunk.scan.laser_power_mw) == (0.02, 50.0)
    assert_equal_scan(chunk.scan, reference(tmp_path, integration_time_s=0.02,
                                            laser_power_w=0.05).scan(1))  # fmt: skip
    driver.configure(integration_time_s=0.01, laser_power_mw=100.0)  # back to the preset's
    clock.advance(int(driver.scan_end_ns[2]))
    assert_equal_scan(driver.read(0.01).scan, reference(tmp_path).scan(2))


def test_laser_off_gives_scans_without_spectra(tmp_path) -> None:
    driver, clock = make_driver(tmp_path)
    assert driver.configure(laser_power_mw=0.0).laser_power_mw == 0.0
    clock.advance(int(driver.scan_end_ns[0]))
    scan = driver.read(0.01).scan
    assert scan.laser_power_mw == 0.0 and not scan.has_spectrum.any()
    assert_equal_scan(scan, reference(tmp_path).scan(0), laser_on=False)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"integration_time_s": 11.0}, "integration_time_s: 11.0 s is outside"),
        ({"integration_time_s": 0.0}, "integration_time_s"),
        ({"laser_power_mw": 501.0}, "laser_power_mw: 501.0 mW is outside"),
        ({"laser_power_mw": -1.0}, "laser_power_mw"),
        ({"laser_power_mw": float("nan")}, "laser_power_mw"),
    ],
)
def test_configure_rejects_out_of_range_values(tmp_path, kwargs: dict, match: str) -> None:
    driver, _ = make_driver(tmp_path)
    with pytest.raises(ValueError, match=match):
        driver.configure(**kwargs)
    assert driver.settings().laser_power_mw == 100.0  # unchanged


def test_sim_clock_is_monotone_and_wakes_waiters() -> None:
    clock = SimClock()
    assert clock.now_ns == -1 and not clock.wait_until(0, 0.0)
    clock.advance(10)
    clock.advance(5)
    assert clock.now_ns == 10
    woke = []
    waiter = threading.Thread(target=lambda: woke.append(clock.wait_until(20, 5.0)))
    waiter.start()
    clock.advance(20)
    waiter.join(5.0)
    assert woke == [True]
    clock.close()
    assert not clock.wait_until(30, 5.0)  # closed: returns at once


def test_params_need_a_route_and_sane_limits() -> None:
    with pytest.raises(ValueError, match="route: required"):
        SimProbeParams()
    with pytest.raises(ValueError, match="max_laser_power_mw"):
        SimProbeParams(route=ROUTE, max_laser_power_mw=0.0)
    assert set(DRIVERS) == {"sim", "serial", "wasatch", "seabreeze"}
    assert DRIVERS["sim"].params is SimProbeParams


IMPORT_CHECK = """
import sys
{block}
import services.probe.cli, services.probe.service, services.probe.drivers
from services.probe.drivers import DriverContext, SimClock, SimProbeDriver, SimProbeParams
from raspectloc_common.sim.route import RouteParams
route = RouteParams(waypoints=((2.0, 7.5), (3.0, 7.5)))
SimProbeDriver(SimProbeParams(map={map!r}, route=route), DriverContext(SimClock()))
heavy = [m for m in ("scipy", "rerun", "numba", "pybaselines") if sys.modules.get(m)]
assert not heavy, heavy
"""


def test_probe_import_path_needs_no_scipy_or_rerun_on_the_probe_install() -> None:
    """The probe board's install has no numba: importing and building the sim driver (which
    uses scipy, when present, only to speed up ray casting) pulls in no scipy."""
    block = "sys.modules['numba'] = None  # as on the 'probe' extra"
    code = IMPORT_CHECK.format(block=block, map=str(HOTEL))
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_probe_import_path_needs_no_scipy_even_with_numba_installed() -> None:
    code = IMPORT_CHECK.format(block="", map=str(HOTEL))
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
