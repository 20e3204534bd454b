"""Opt-in tests with a real instrument on USB: `pytest -m hardware` (skipped without one).

They only read: the laser is never switched on here (`raspectloc probe check --lit` does that
for a person standing next to the instrument).
"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.hardware


def _instruments():
    from services.probe.device_tools import list_instruments

    found, _skipped = list_instruments()
    return found


def test_every_instrument_found_opens_and_reads_dark():
    found = _instruments()
    if not found:
        pytest.skip("no USB spectrometer attached (or no permission: see docs/instruments.md)")
    from services.probe.device_tools import check_instrument

    for entry in found:
        laser_nm = None if entry.driver == "wasatch" else 785.0
        report = check_instrument(entry.driver, entry.serial, laser_nm)
        assert report["pixels"] > 0 and report["axis_cm1"][0] < report["axis_cm1"][1]
        assert "lit_reading" not in report
