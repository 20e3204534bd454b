"""The USB spectrometer driver's own logic (threading, dark frames, axis, laser safety, faults,
hung calls) against an in-memory instrument that follows the ``spectrometer.Spectrometer``
contract. The vendors' code behind USB fakes is exercised in the backend tests."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from raspectloc_common.errors import DriverError
from services.probe.driver_api import DriverContext, SimClock
from services.probe.laser import LaserParams
from services.probe.spectrometer import RawReading, SpectrometerInfo, raman_shift_cm1
from services.probe.spectrometer_driver import SpectrometerDriverParams, SpectrometerProbeDriver
from tests.services.localiser.conftest import wait_for

PIXELS = 256
WAVELENGTHS = np.linspace(800.0, 900.0, PIXELS)  # a 785 nm laser: about 240..1630 cm^-1
DARK, PEAK = 300.0, 2000.0


class FakeInstrument:
    """An integrated-laser instrument: dark counts always, a Raman peak while the laser fires."""

    def __init__(self, laser: bool = True) -> None:
        self.info = SpectrometerInfo(
            driver="fake", model="FAKE-785", serial="F-1", pixels=PIXELS,
            wavelengths_nm=WAVELENGTHS, laser_nm=785.0 if laser else None, has_laser=laser,
            min_integration_s=1e-3, max_integration_s=5.0, saturation_counts=60000.0,
        )  # fmt: skip
        self.integration_s = None
        self.laser, self.interlock, self.power = False, True, 0.0
        self.calls: list[tuple] = []
        self.reads = self.dark_reads = 0
        self.fail_next_read = False
        self.saturate = False
        self.hang = threading.Event()
        self.release = threading.Event()
        self.closed = False
        self.temperature = -10.0

    def set_integration_time(self, seconds):
        self.calls.append(("integration", seconds))
        self.integration_s = seconds

    def read(self):
        if self.hang.is_set():
            self.release.wait(30.0)
        time.sleep(self.integration_s)
        if self.fail_next_read:
            self.fail_next_read = False
            raise DriverError("FAKE-785 F-1: read: USBError [Errno 19] No such device")
        self.reads += 1
        self.dark_reads += not self.laser
        counts = np.full(PIXELS, DARK)
        if self.laser:
            counts[PIXELS // 2] += PEAK
        if self.saturate:
            counts[10] = 65535.0
        return RawReading(counts=counts, saturated=bool(counts.max() >= 60000),
                          temperature_c=self.temperature, laser_on=self.laser)  # fmt: skip

    def temperature_c(self):
        return self.temperature

    def set_laser_power_mw(self, power_mw):
        self.calls.append(("power", power_mw))
        self.power = power_mw

    def set_laser_enabled(self, on):
        self.calls.append(("laser", on))
        if on and not self.interlock:
            raise DriverError("FAKE-785 F-1: interlock open")
        self.laser = on

    def laser_enabled(self):
        return self.laser

    def interlock_closed(self):
        return self.interlock

    def close(self):
        self.calls.append(("close",))
        self.laser = False
        self.closed = True


def _driver(instrument, per_reading=False, **params):
    base = dict(readings_per_scan=4, integration_time_s=0.005, call_margin_s=0.3,
                reconnect_s=0.05, laser=LaserParams(kind="integrated", power_mw=80.0))  # fmt: skip
    base.update(params)
    opened = []

    def open_device():
        opened.append(1)
        return instrument

    driver = SpectrometerProbeDriver(SpectrometerDriverParams(**base),
                                     DriverContext(SimClock(), per_reading), open_device,
                                     "fake-probe")  # fmt: skip
    assert driver.wait_up(5.0)
    return driver, opened


def _scans(driver, n, timeout=5.0):
    out, end = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < end:
        chunk = driver.read(0.1)
        if chunk is not None:
            out.append(chunk.scan)
    assert len(out) == n
    return out


def test_dark_first_then_laser_off_readings_on_the_instruments_own_axis():
    inst = FakeInstrument()
    driver, _ = _driver(inst)
    try:
        (scan,) = _scans(driver, 1)
        assert inst.calls[:3] == [("laser", False), ("power", 80.0), ("integration", 0.005)]
        assert driver.counters["dark_frames"] == 1
        np.testing.assert_allclose(scan.axis.wavenumbers, raman_shift_cm1(WAVELENGTHS, 785.0))
        assert not scan.has_spectrum.any() and scan.laser_power_mw == 0.0  # laser off
        assert scan.valid.all() and np.all(scan.temperature_c == -10.0)
        np.testing.assert_allclose(scan.spectra, 0.0, atol=1e-9)  # dark subtracted
        assert np.all(np.diff(scan.stamps_ns) > 0) and scan.bearings.tolist() == [0.0] * 4
    finally:
        driver.close()
    assert inst.closed and not inst.laser


def test_armed_readings_carry_the_peak_and_dark_frames_are_taken_with_the_laser_off():
    inst = FakeInstrument()
    driver, _ = _driver(inst, dark_every_s=0.05)
    try:
        assert driver.arm_laser() and inst.laser
        time.sleep(0.2)
        lit = [s for s in _scans(driver, 12) if s.has_spectrum.all()]
        assert lit and lit[-1].laser_power_mw == 80.0
        spectrum = lit[-1].spectra[0]
        assert spectrum[PIXELS // 2] == pytest.approx(PEAK) and abs(spectrum[0]) < 1e-9
        assert driver.counters["dark_frames"] >= 3 and inst.dark_reads >= 3
        # Back on after each dark frame: from the arm on, every switch-off (a dark frame) is
        # followed by a switch-on. (Sampling inst.laser alone races the next dark frame.)
        switches = [c[1] for c in list(inst.calls) if c[0] == "laser"]
        armed = switches[switches.index(True):]
        assert armed.count(False) >= 3
        assert all(a != b for a, b in zip(armed, armed[1:], strict=False)), switches
        assert wait_for(lambda: inst.laser, 1.0)
        # The interlock opens: the next dark frame's re-arm is refused and the laser stays off.
        inst.interlock = False
        assert wait_for(lambda: not driver.laser_emitting, 2.0)
        with pytest.raises(DriverError, match="interlock is open"):
            driver.arm_laser()
        assert not inst.laser
    finally:
        driver.close()


def test_configure_checks_values_retakes_the_dark_and_power_zero_is_off():
    inst = FakeInstrument()
    driver, _ = _driver(inst)
    try:
        _scans(driver, 1)
        with pytest.raises(ValueError, match="integration_time_s"):
            driver.configure(integration_time_s=50.0)
        with pytest.raises(ValueError, match="laser_power_mw"):
            driver.configure(laser_power_mw=-1.0)
        darks = driver.counters["dark_frames"]
        driver.configure(integration_time_s=0.01)
        assert ("integration", 0.01) in inst.calls
        _scans(driver, 1)
        assert driver.counters["dark_frames"] == darks + 1
        driver.arm_laser()
        driver.configure(laser_power_mw=0.0)
        assert not inst.laser and ("laser", False) in inst.calls[-3:]
        assert not driver.laser_emitting
    finally:
        driver.close()


def test_saturated_readings_are_flagged_invalid():
    inst = FakeInstrument()
    driver, _ = _driver(inst)
    try:
        _scans(driver, 1)
        inst.saturate = True
        scan = _scans(driver, 2)[-1]
        assert not scan.valid.any() and driver.counters["saturated"] >= 4
    finally:
        driver.close()


def test_a_fault_switches_the_laser_off_and_it_stays_off_after_the_reconnect():
    inst = FakeInstrument()
    driver, opened = _driver(inst)
    try:
        driver.arm_laser()
        inst.fail_next_read = True
        assert wait_for(lambda: len(opened) == 2 and driver.up, 5.0)
        assert ("close",) in inst.calls and driver.counters["faults"] == 1
        assert not inst.laser and not driver.laser_emitting
        assert "Errno 19" in driver.last_error
        scan = _scans(driver, 2)[-1]
        assert not scan.has_spectrum.any()
    finally:
        driver.close()


def test_a_hung_usb_call_takes_the_driver_down_at_once():
    inst = FakeInstrument()
    driver, _ = _driver(inst)
    try:
        _scans(driver, 1)
        inst.hang.set()
        # integration 5 ms x 2 + margin 0.3 s: down within about a third of a second.
        t0 = time.monotonic()
        assert wait_for(lambda: not driver.up, 2.0)
        assert time.monotonic() - t0 < 1.0
        inst.hang.clear()
        inst.release.set()
        assert wait_for(lambda: driver.up, 2.0)
        assert driver.counters["hung_calls"] == 1
    finally:
        driver.close()


def test_an_instrument_without_laser_needs_laser_nm_and_a_laser_section():
    inst = FakeInstrument(laser=False)
    driver = SpectrometerProbeDriver(
        SpectrometerDriverParams(integration_time_s=0.005, reconnect_s=0.05,
                                 laser=LaserParams(kind="none")),
        DriverContext(SimClock()), lambda: inst, "ocean",
    )  # fmt: skip
    try:
        assert not driver.wait_up(0.5)
        assert "set laser_nm" in driver.last_error
    finally:
        driver.close()
    driver, _ = _driver(inst, laser_nm=785.0, laser=LaserParams(kind="none"))
    try:
        with pytest.raises(DriverError, match="nothing to switch on"):
            driver.arm_laser()
        assert _scans(driver, 1)[0].laser_power_mw == 0.0
    finally:
        driver.close()


def test_per_reading_chunks_number_their_place_in_the_scan():
    inst = FakeInstrument()
    driver, _ = _driver(inst, per_reading=True)
    try:
        chunks = []
        while len(chunks) < 6:
            chunk = driver.read(0.5)
            assert chunk is not None
            chunks.append(chunk)
        assert [c.first_reading for c in chunks] == [0, 1, 2, 3, 0, 1]
        assert [c.scan_index for c in chunks] == [0, 0, 0, 0, 1, 1]
    finally:
        driver.close()


def test_the_laser_goes_off_when_the_service_stops_reading():
    inst = FakeInstrument()
    driver, _ = _driver(inst, consumer_timeout_s=0.3)
    try:
        driver.arm_laser()
        assert inst.laser
        # Nobody calls read(): the service's loop is stuck (what trips its health watchdog).
        assert wait_for(lambda: not inst.laser, 3.0)
        assert driver.counters["laser_off_consumer_stuck"] == 1 and not driver.laser_emitting
    finally:
        driver.close()


def test_the_probe_service_switches_the_laser_off_when_its_session_loses_the_router(monkeypatch):
    """The service's link check (the bus's router gone) and its stop path, with this driver."""
    from raspectloc_common.bus import BusConfig
    from services.probe import service
    from services.probe.driver_api import DriverSpec
    from tests.services.probe.harness import router

    inst = FakeInstrument()
    drivers = dict(service.DRIVERS)
    drivers["fake"] = DriverSpec(
        SpectrometerDriverParams,
        lambda p, ctx: SpectrometerProbeDriver(p, ctx, lambda: inst, "fake-probe"),
        "in-memory instrument",
    )
    monkeypatch.setattr(service, "DRIVERS", drivers)
    params = service.ProbeServiceParams(driver="fake")
    driver_params = SpectrometerDriverParams(
        integration_time_s=0.005, arm_laser_at_start=True,
        laser=LaserParams(kind="integrated", power_mw=80.0),
    )  # fmt: skip
    stop = threading.Event()
    with router() as (hub, endpoint):
        bus = BusConfig(mode="client", connect=(endpoint,), root=hub.root)
        thread = threading.Thread(target=service.main,
                                  args=(params, driver_params, bus, "probe", stop))  # fmt: skip
        thread.start()
        assert wait_for(lambda: inst.laser, 10.0)  # armed at start, as configured
    # The router is gone: the laser goes off within the link check's period.
    assert wait_for(lambda: not inst.laser, 3.0)
    assert ("laser", False) in inst.calls
    stop.set()
    thread.join(15.0)
    assert not thread.is_alive() and inst.closed and not inst.laser
