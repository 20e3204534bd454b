"""A ProbeScan taken with the laser off becomes a laser-off engine Scan (issue 12)."""

from dataclasses import replace

import numpy as np

from raspectloc_common.spectra import SpectralAxis
from services.localiser.feeder import engine_scan

from .test_feeder import _scan


def test_zero_laser_power_makes_a_laser_off_scan():
    axis = SpectralAxis.linear(100.0, 200.0, 11)
    msg = _scan(axis, np.ones((3, 11)))
    assert engine_scan(msg, axis).laser_on
    dark = engine_scan(replace(msg, laser_power_mw=0.0), axis)
    assert not dark.laser_on and dark.stamps.size == 3
