"""A ProbeScan taken with the laser off becomes a laser-off engine Scan (issue 12)."""

from dataclasses import replace

import numpy as np
import pytest

from raspectloc_common.spectra import SpectralAxis
from services.localiser.feeder import engine_scan
from tests.services.localiser.test_clock_faults import Harness, corridor_scenario

from .test_feeder import _scan


def test_zero_laser_power_makes_a_laser_off_scan():
    axis = SpectralAxis.linear(100.0, 200.0, 11)
    msg = _scan(axis, np.ones((3, 11)))
    assert engine_scan(msg, axis).laser_on
    dark = engine_scan(replace(msg, laser_power_mw=0.0), axis)
    assert not dark.laser_on and dark.stamps.size == 3


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return corridor_scenario(tmp_path_factory)


def test_the_localiser_reports_a_stretch_without_usable_spectra(built, tmp_path, caplog):
    # 61 scans over 12 s; the laser goes off for scans 20-49 (about 6 s), with the warning
    # threshold at 3 s: one alarm, raised during the dark stretch and cleared after it.
    h = Harness(built, tmp_path, no_spectra_warn_s=3.0)
    h.run(range(0, 20))
    assert h.counter("no_usable_spectra") == 0 and h.counter("no_usable_spectra_s") == 0.0
    odom = h.scenario.odometry
    for i in range(20, 50):
        t_end = h.scenario.schedule.stamps[i].max()
        while h.next_odom < len(odom) and odom.stamps[h.next_odom] <= t_end + 0.05:
            h.odometry(h.next_odom)
            h.next_odom += 1
        h.deliver(replace(h.scan_msg(i), laser_power_mw=0.0))
    assert h.counter("no_usable_spectra") == 1 and h.counter("no_usable_spectra_alarms") == 1
    gap = h.counter("no_usable_spectra_s")
    dark = h.scenario.schedule.stamps[49].max() - h.scenario.schedule.stamps[19].max()
    assert gap == pytest.approx(dark, abs=1e-6)
    assert "no usable spectra for" in caplog.text
    h.run(range(50, 61))
    assert h.counter("no_usable_spectra") == 0 and h.counter("no_usable_spectra_s") == 0.0
    assert h.counter("no_usable_spectra_alarms") == 1
    assert "usable spectra again after" in caplog.text


def test_readings_the_driver_flags_carry_no_material_evidence():
    axis = SpectralAxis.linear(100.0, 200.0, 11)
    msg = _scan(axis, np.ones((3, 11)))
    assert engine_scan(msg, axis).valid is None
    flagged = engine_scan(replace(msg, valid=np.array([True, False, True])), axis)
    np.testing.assert_array_equal(flagged.valid, [True, False, True])
