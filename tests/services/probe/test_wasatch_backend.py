"""The wasatch backend against the real wasatch FID code, over a fake WP-785 at the USB boundary.

Only ``usb.core.find`` and the libusb-0.1 backend lookup are replaced (usb_fakes/wasatch.py):
WasatchBus, DeviceID, WasatchDevice, FeatureIdentificationDevice and the EEPROM parser are
wasatch 2.5.2's own. Assertions on the fake's transfer log check what reaches the instrument.
"""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

wasatch = pytest.importorskip("wasatch")
pytest.importorskip("usb")

import usb.backend.libusb0  # noqa: E402
import usb.core  # noqa: E402

from raspectloc_common.errors import DriverError  # noqa: E402
from services.probe.spectrometer import DeviceEntry  # noqa: E402
from services.probe.wasatch_backend import (  # noqa: E402
    WasatchParams,
    list_devices,
    open_wasatch,
)
from tests.services.probe.usb_fakes.wasatch import (  # noqa: E402
    DEFAULT_WAVECAL,
    FakeWasatch,
    FakeWasatchBus,
)

PINNED = wasatch.__version__ == "2.5.2"
"""Tests of wasatch's own defects hold for the version they were found in."""


@pytest.fixture
def fake(monkeypatch):
    device = FakeWasatch()
    FakeWasatchBus(device).install(monkeypatch)
    return device


@pytest.fixture
def spec(fake):
    backend = open_wasatch(WasatchParams())
    yield backend
    backend.close()


def expected_wavelengths(pixels=1024):
    """The calibration polynomial, computed here (coefficients as the EEPROM stores them)."""
    c = np.asarray(DEFAULT_WAVECAL, dtype=np.float32).astype(np.float64)
    p = np.arange(pixels, dtype=np.float64)
    return sum(c[i] * p**i for i in range(len(c)))


def out_index(fake, bRequest, wValue=None, start=0):
    for i, t in enumerate(fake.log[start:], start):
        if t.kind == "out" and t.bRequest == bRequest and (wValue is None or t.wValue == wValue):
            return i
    raise AssertionError(f"no 0x{bRequest:02X} (wValue {wValue}) after transfer {start}")


def reads_after(fake, start):
    return [(t.bRequest, t.wValue) for t in fake.log[start:] if t.kind == "in"]


# ---------------------------------------------------------------------- params, listing
def test_params_defaults_and_validation_name_the_field():
    p = WasatchParams()
    assert (p.serial, p.laser_power_mw, p.laser_watchdog_s, p.laser_nm) == ("", 100.0, 2.0, None)
    for kwargs, field in [({"laser_power_mw": -1.0}, "laser_power_mw"),
                          ({"laser_power_mw": float("nan")}, "laser_power_mw"),
                          ({"laser_watchdog_s": 0.2}, "laser_watchdog_s"),
                          ({"laser_watchdog_s": 70000}, "laser_watchdog_s"),
                          ({"laser_nm": -785.0}, "laser_nm"),
                          ({"laser_nm": True}, "laser_nm"),
                          ({"serial": 123}, "serial")]:  # fmt: skip
        with pytest.raises(ValueError, match=field):
            WasatchParams(**kwargs)


def test_list_devices_reports_wasatch_fids_only(monkeypatch):
    fake = FakeWasatch(usb_serial="WP-00123")
    ocean = SimpleNamespace(idVendor=0x2457, idProduct=0x1016, bus=1, address=9,
                            product="USB2000+", serial_number="USB2+F00001")  # fmt: skip
    FakeWasatchBus(fake, ocean).install(monkeypatch)
    assert list_devices() == [DeviceEntry("wasatch", "Wasatch Photonics Spectrometer",
                                          "WP-00123", "USB:0x24aa:0x1000:1:5")]
    assert fake.log == []  # listing never talks to the instrument


def test_list_devices_without_usb_serial_descriptor(fake):
    (entry,) = list_devices()
    assert (entry.driver, entry.serial, entry.address) == ("wasatch", "", "USB:0x24aa:0x1000:1:5")


def test_no_libusb_backend_is_an_error_not_an_empty_list(monkeypatch):
    def no_backend(*args, **kwargs):
        raise usb.core.NoBackendError("No backend available")

    monkeypatch.setattr(usb.core, "find", no_backend)
    monkeypatch.setattr(usb.backend.libusb0, "get_backend", lambda *a, **k: None)
    with pytest.raises(DriverError, match="libusb"):
        list_devices()


def test_open_without_a_device(monkeypatch):
    FakeWasatchBus().install(monkeypatch)
    with pytest.raises(DriverError, match="no Wasatch spectrometer"):
        open_wasatch(WasatchParams())


# ---------------------------------------------------------------------- open, info
def test_open_reads_identity_and_calibration_from_the_eeprom(spec):
    info = spec.info
    assert (info.driver, info.model, info.serial, info.pixels) == ("wasatch", "WP-785",
                                                                   "WP-00123", 1024)  # fmt: skip
    wl = expected_wavelengths()
    np.testing.assert_allclose(info.wavelengths_nm, wl, rtol=1e-12)
    np.testing.assert_allclose(info.wavenumbers_cm1, 1e7 / 785.0 - 1e7 / wl, rtol=1e-9, atol=1e-9)
    assert info.laser_nm == 785.0 and spec.configured_laser_nm is None
    assert info.has_laser and not info.has_laser_watchdog
    assert (info.min_integration_s, info.max_integration_s) == (0.001, 60.0)
    assert info.saturation_counts == 65535.0
    assert (spec.min_laser_power_mw, spec.max_laser_power_mw) == (10.0, 450.0)


def test_laser_nm_override_moves_the_raman_axis_not_the_eeprom_value(fake):
    spec = open_wasatch(WasatchParams(laser_nm=785.5))
    try:
        wl = expected_wavelengths()
        np.testing.assert_allclose(spec.info.wavenumbers_cm1, 1e7 / 785.5 - 1e7 / wl, rtol=1e-12)
        assert spec.info.laser_nm == 785.0 and spec.configured_laser_nm == 785.5
    finally:
        spec.close()


def test_connect_switches_the_laser_off_and_reads_it_back(fake):
    fake.laser_latch = True  # left on by an earlier session
    spec = open_wasatch(WasatchParams(laser_power_mw=100.0))
    try:
        assert not fake.laser_latch
        # After wasatch's own connect (its last read is GET_DETECTOR_GAIN, 0xC5) the backend
        # sends LASER_ENABLE(0) itself and reads the latch (0xE2) and is-firing (0xFF/0x0D).
        end_of_connect = max(i for i, t in enumerate(fake.log) if t.bRequest == 0xC5)
        off = out_index(fake, 0xBE, 0, end_of_connect)
        assert reads_after(fake, off)[:2] == [(0xE2, 0), (0xFF, 0x0D)]
        # then the integration time (EEPROM start-up 10 ms) and the power set point:
        # 100 mW -> -2 + 0.25 * 100 = 23 % -> 230 us of a 1000 us period, modulation on
        assert fake.sent(0xB2)[-1].wValue == 10 and spec.integration_time_s == 0.010
        assert (fake.mod_period_us, fake.mod_width_us, fake.mod_enabled) == (1000, 230, True)
        assert spec.laser_power_mw == 100.0
        assert not [t for t in fake.log if t.kind == "out" and t.bRequest == 0xBE and t.wValue]
        assert fake.unknown == []  # every command wasatch sent is one the fake models
    finally:
        spec.close()


def test_missing_wavelength_calibration_is_an_error(monkeypatch):
    fake = FakeWasatch(wavelength_coeffs=(0.0, 1.0, 0.0, 0.0, 0.0))  # wasatch: pixel indices
    FakeWasatchBus(fake).install(monkeypatch)
    fake.laser_latch = True
    with pytest.raises(DriverError, match="WP-00123: no usable wavelength calibration"):
        open_wasatch(WasatchParams())
    assert not fake.laser_latch and fake.resets == 1  # switched off and released all the same


def test_model_without_laser(monkeypatch):
    fake = FakeWasatch(model="WP-VIS", has_laser=False, has_cooling=False, excitation_nm=0.0)
    FakeWasatchBus(fake).install(monkeypatch)
    spec = open_wasatch(WasatchParams())
    try:
        info = spec.info
        assert not info.has_laser and info.laser_nm is None and info.wavenumbers_cm1 is None
        assert spec.interlock_closed() is None and spec.laser_enabled() is False
        assert spec.temperature_c() is None and spec.read().laser_on is None
        with pytest.raises(DriverError, match="no laser"):
            spec.set_laser_enabled(True)
        assert not fake.sent(0xBE)
    finally:
        spec.close()
    assert not fake.sent(0xBE)


def test_model_without_interlock_feedback(monkeypatch):
    fake = FakeWasatch(interlock_feedback=False)
    FakeWasatchBus(fake).install(monkeypatch)
    spec = open_wasatch(WasatchParams())
    try:
        assert spec.interlock_closed() is None  # wasatch's can_laser_fire would say True
        start = len(fake.log)
        spec.set_laser_enabled(True)
        spec.set_laser_enabled(False)
        assert (0xFF, 0x0D) not in reads_after(fake, start)  # only the latch, 0xE2
        assert not fake.laser_latch
    finally:
        spec.close()


def test_connect_without_home(monkeypatch, fake):
    monkeypatch.delenv("HOME")  # wasatch 2.5.2's connect raises KeyError('HOME') without it
    spec = open_wasatch(WasatchParams())
    spec.close()


def test_usb_error_during_connect_is_not_a_success(fake):
    # wasatch swallows it (shutdown_requested) and its connect still says True
    fake.fail_next(bRequest=0xB2)
    with pytest.raises(DriverError, match="connect failed"):
        open_wasatch(WasatchParams())


def test_serial_selects_among_several(monkeypatch):
    a = FakeWasatch(serial="WP-00123", address=5)
    b = FakeWasatch(serial="WP-00456", address=6)
    FakeWasatchBus(a, b).install(monkeypatch)
    with pytest.raises(DriverError, match="2 spectrometers found"):
        open_wasatch(WasatchParams())
    spec = open_wasatch(WasatchParams(serial="WP-00456"))
    try:
        assert spec.info.serial == "WP-00456"
        assert a.resets == 1 and not a.laser_latch  # opened to read its EEPROM, then released
    finally:
        spec.close()
    with pytest.raises(DriverError, match="WP-00999.*found WP-00123, WP-00456"):
        open_wasatch(WasatchParams(serial="WP-00999"))


# ---------------------------------------------------------------------- reading
def test_read_returns_the_instruments_counts(spec, fake):
    fake.spectrum_fn = lambda ms, firing: 1000.0 + ms + np.arange(1024) % 7
    spec.set_integration_time(0.0123)
    assert fake.integration_ms == 12
    reading = spec.read()
    np.testing.assert_array_equal(reading.counts, 1012.0 + np.arange(1024) % 7)
    assert reading.counts.dtype == np.float64
    assert not reading.saturated and reading.laser_on is False
    assert reading.temperature_c == pytest.approx(-10.0)
    assert [t.bRequest for t in fake.log if t.kind == "bulk"] == [0x82]


def test_saturation_is_flagged(spec, fake):
    def frame(ms, firing):
        counts = np.full(1024, 2000.0)
        counts[700] = 70000.0  # clipped to the 16-bit full scale by the fake
        return counts

    fake.spectrum_fn = frame
    reading = spec.read()
    assert reading.saturated and reading.counts[700] == 65535.0


def test_integration_time_outside_the_eeprom_limits(spec):
    for bad in (0.0004, 61.0, float("nan")):
        with pytest.raises(ValueError, match="integration_time_s"):
            spec.set_integration_time(bad)


def test_unplug_gives_driver_error_naming_the_serial(spec, fake):
    fake.unplug()
    with pytest.raises(DriverError, match=r"WP-785 WP-00123: reading a spectrum .*unplugged") as e:
        spec.read()
    assert getattr(e.value.__cause__, "errno", None) == 19
    with pytest.raises(DriverError, match="WP-00123"):
        spec.temperature_c()


def test_a_hung_bulk_read_blocks_until_released(spec, fake):
    fake.hang_next_read()
    result = {}
    thread = threading.Thread(target=lambda: result.update(r=spec.read()), daemon=True)
    thread.start()
    assert fake.hanging.wait(2.0)
    thread.join(0.2)
    assert thread.is_alive()  # blocked in the bulk read
    fake.release()
    thread.join(2.0)
    assert not thread.is_alive() and result["r"].counts.shape == (1024,)


# ---------------------------------------------------------------------- laser
def test_laser_on_and_off(spec, fake):
    spec.set_laser_enabled(True)
    assert fake.laser_firing and spec.laser_enabled()
    assert spec.read().laser_on is True
    start = len(fake.log)
    spec.set_laser_enabled(False)
    assert not fake.laser_latch and not spec.laser_enabled()
    assert (fake.log[start].bRequest, fake.log[start].wValue) == (0xBE, 0)
    assert (0xE2, 0) in reads_after(fake, start)  # read back from the device


def test_interlock_open_refuses_to_switch_on(spec, fake):
    fake.interlock_closed = False
    assert spec.interlock_closed() is False
    start = len(fake.log)
    with pytest.raises(DriverError, match="interlock is open"):
        spec.set_laser_enabled(True)
    assert not fake.sent(0xBE, 1) and not fake.laser_latch
    assert fake.log[start:] and all(t.kind == "in" for t in fake.log[start:])
    fake.interlock_closed = True
    assert spec.interlock_closed() is True


@pytest.mark.skipif(not PINNED, reason="documents wasatch 2.5.2")
def test_what_wasatch_itself_does_with_the_interlock_open(spec, fake):
    """FID.set_laser_enable(True) with the interlock open latches the laser on and reports
    success; it fires the moment the interlock closes. Hence the backend refuses first."""
    fake.interlock_closed = False
    response = spec._fid.set_laser_enable(True)
    assert response.data is True and fake.laser_latch and not fake.laser_firing
    fake.interlock_closed = True
    assert fake.laser_firing
    spec.set_laser_enabled(False)
    assert not fake.laser_latch


def test_laser_that_stays_on_is_an_error(spec, fake):
    spec.set_laser_enabled(True)
    fake.laser_stuck_on = True
    with pytest.raises(DriverError, match="still reads ON"):
        spec.set_laser_enabled(False)
    with pytest.raises(DriverError, match="still reads ON"):
        spec.close()
    assert fake.resets == 1  # released all the same
    fake.laser_stuck_on = False


def test_zero_power_never_goes_through_set_laser_power_perc(spec, fake, monkeypatch):
    calls = []
    fid = spec._fid
    real = fid.set_laser_power_perc
    monkeypatch.setattr(fid, "set_laser_power_perc",
                        lambda *a, **k: calls.append(a) or real(*a, **k))  # fmt: skip
    spec.set_laser_enabled(True)
    start = len(fake.log)
    spec.set_laser_power_mw(0.0)
    assert calls == [] and spec.laser_power_mw == 0.0
    assert (fake.log[start].bRequest, fake.log[start].wValue) == (0xBE, 0) and not fake.laser_latch
    with pytest.raises(DriverError, match="0 mW"):
        spec.set_laser_enabled(True)
    spec.set_laser_power_mw(200.0)  # -2 + 0.25 * 200 = 48 %: through set_laser_power_mW
    assert calls == [(48.0,)] and fake.mod_width_us == 480


@pytest.mark.skipif(not PINNED, reason="documents wasatch 2.5.2")
def test_wasatch_defects_the_backend_avoids(spec, fake):
    fid = spec._fid
    with pytest.raises(NameError):
        fid.set_laser_power_perc(0)  # calls set_laser_enable without self.
    spec.set_laser_enabled(True)
    assert fid.last_applied_laser_power == 0.0  # so wasatch's disconnect skips "laser off"


def test_laser_power_limits(spec, fake):
    with pytest.raises(DriverError, match="below the laser's minimum 10 mW"):
        spec.set_laser_power_mw(5.0)
    with pytest.raises(ValueError, match="laser_power_mw"):
        spec.set_laser_power_mw(-1.0)
    spec.set_laser_power_mw(500.0)  # clamped to 450 mW: 110.5 % -> full power, no modulation
    assert spec.laser_power_mw == 450.0 and not fake.mod_enabled and fake.laser_power_perc == 100


# ---------------------------------------------------------------------- close
def test_close_switches_off_checked_before_disconnect(fake):
    spec = open_wasatch(WasatchParams())
    spec.set_laser_enabled(True)
    start = len(fake.log)
    spec.close()
    off = out_index(fake, 0xBE, 0, start)
    reset = next(i for i, t in enumerate(fake.log) if t.kind == "reset")
    assert off == start and off < reset
    assert (0xE2, 0) in [(t.bRequest, t.wValue) for t in fake.log[off:reset] if t.kind == "in"]
    assert not fake.laser_latch and fake.disposed == 1
    n = len(fake.log)
    spec.close()  # idempotent
    assert len(fake.log) == n
    with pytest.raises(DriverError, match="closed"):
        spec.read()


def test_close_after_unplug_does_not_raise_and_still_tries(fake):
    spec = open_wasatch(WasatchParams())
    spec.set_laser_enabled(True)
    fake.unplug()
    start = len(fake.log)
    spec.close()
    first = fake.log[start]
    assert (first.bRequest, first.wValue, first.kind, first.ok) == (0xBE, 0, "out", False)


# ---------------------------------------------------------------------- XS (ARM) models
def test_xs_model_arms_the_watchdog_and_reads_firing(monkeypatch):
    fake = FakeWasatch(pid=0x4000, model="WP-785XS", laser_watchdog_s=0)
    FakeWasatchBus(fake).install(monkeypatch)
    spec = open_wasatch(WasatchParams(laser_watchdog_s=2.0))
    try:
        assert spec.info.has_laser_watchdog and spec.laser_watchdog_s == 2
        # wasatch's connect wrote the EEPROM's 0 (disabled); the backend re-armed 2 s
        assert [t.wIndex for t in fake.sent(0xFF, 0x18)] == [0, 2]
        assert fake.laser_watchdog_s == 2
        start = len(fake.log)
        spec.set_laser_enabled(False)
        assert reads_after(fake, start) == [(0xFF, 0x0D)]  # XS: no 0xE2 read-back
        assert spec.interlock_closed() is True  # 0xEF answers 0x08 on XS
    finally:
        spec.close()
