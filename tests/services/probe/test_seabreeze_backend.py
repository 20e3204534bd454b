"""The seabreeze backend against the real pyseabreeze code, a fake USB2000+ under pyusb.

Only ``usb.core.find`` is replaced (``FakeUSBBus.install``); pyseabreeze's protocol, features
and transport run unchanged and talk OOI to ``FakeUSB2000Plus`` (usb_fakes/ocean.py).
"""

from __future__ import annotations

import errno
import math
import re
import threading
import time

import numpy as np
import pytest

pytest.importorskip("seabreeze")
usb_core = pytest.importorskip("usb.core")

from raspectloc_common.errors import DriverError  # noqa: E402
from services.probe.seabreeze_backend import (  # noqa: E402
    SeabreezeParams,
    list_devices,
    open_seabreeze,
)
from services.probe.spectrometer import raman_shift_cm1  # noqa: E402
from tests.services.probe.usb_fakes.ocean import (  # noqa: E402
    EP_SPECTRUM_IN,
    PIXELS,
    SYNC_BYTE,
    FakeUSB2000Plus,
    FakeUSBBus,
    opcodes,
)

SERIAL = "USB2+F01234"
SERIAL_RE = re.escape(SERIAL)
LASER_NM = 785.0


@pytest.fixture
def bus(monkeypatch):
    return FakeUSBBus().install(monkeypatch)


@pytest.fixture
def fake(bus):
    return bus.plug(FakeUSB2000Plus(SERIAL))


@pytest.fixture
def opened(fake):
    spec = open_seabreeze(SeabreezeParams(laser_nm=LASER_NM), integration_time_s=0.02)
    yield spec
    spec.close()


def itime_command(micros: int) -> bytes:
    return bytes([0x02]) + micros.to_bytes(4, "little")


def test_list_devices_finds_the_fake_and_an_unknown_serial_is_an_error(bus, fake):
    entries = list_devices()
    assert [(e.driver, e.model, e.serial) for e in entries] == [
        ("seabreeze", "USB2000PLUS", SERIAL)
    ]
    assert entries[0].address == f"usb:{fake.bus}:{fake.address}"
    assert fake.resets >= 1  # pyseabreeze released it after reading the serial
    with pytest.raises(DriverError, match=rf"no spectrometer with serial 'X1' on USB \(found: "
                                          rf"USB2000PLUS {SERIAL_RE}\)"):  # fmt: skip
        open_seabreeze(SeabreezeParams(serial="X1", laser_nm=LASER_NM))


def test_open_reports_the_instrument_sets_the_integration_time_first_and_has_no_laser(fake, opened):
    info = opened.info
    assert (info.driver, info.model, info.serial, info.pixels) == (
        "seabreeze", "USB2000PLUS", SERIAL, 2048)  # fmt: skip
    c0, c1, c2, c3 = fake.wavelength_coeffs
    expected = [c0 + c1 * p + c2 * p * p + c3 * p * p * p for p in range(PIXELS)]
    np.testing.assert_allclose(info.wavelengths_nm, expected, rtol=1e-12)
    assert info.wavenumbers_cm1 is None and info.laser_nm is None
    assert opened.configured_laser_nm == LASER_NM
    assert np.all(np.isfinite(raman_shift_cm1(info.wavelengths_nm, opened.configured_laser_nm)))
    assert not info.has_laser and not info.has_laser_watchdog
    assert info.min_integration_s == pytest.approx(1e-3)
    assert info.max_integration_s == pytest.approx(655.349999)
    assert info.saturation_counts == 65535.0

    # The integration time is the first command after pyseabreeze's open queries.
    cmds = fake.commands
    assert cmds[-1] == itime_command(20_000)
    assert opcodes(cmds).count(0x02) == 1 and 0x09 not in opcodes(cmds)
    assert cmds[-2][0] == 0x05  # the open's last EEPROM query (wavelength calibration)
    assert fake.integration_us == 20_000
    assert fake.unknown_commands == []  # the fake answers all pyseabreeze sends

    opened.set_integration_time(0.5)
    assert fake.commands[-1] == itime_command(500_000)
    sent = len(fake.commands)
    for bad in (1e-4, 700.0, math.nan, -1.0):
        with pytest.raises(ValueError, match=r"integration_time_s.*\[0\.001, 655\.35\] s"):
            opened.set_integration_time(bad)
    assert len(fake.commands) == sent

    # No laser: switching one on is an error, switching it off a no-op.
    for call in (lambda: opened.set_laser_power_mw(10.0), lambda: opened.set_laser_enabled(True)):
        with pytest.raises(DriverError, match=f"USB2000PLUS {SERIAL_RE} has no laser: configure"):
            call()
    opened.set_laser_enabled(False)
    assert opened.laser_enabled() is False
    assert opened.interlock_closed() is None
    assert opened.temperature_c() is None  # a USB2000+ has no thermo-electric cooler


def test_read_returns_the_counts_exactly(fake, opened):
    counts = np.random.default_rng(3).integers(0, 60_000, PIXELS).astype(np.float64)
    fake.set_counts(counts)
    reading = opened.read()
    assert reading.counts.dtype == np.float64
    np.testing.assert_array_equal(reading.counts, counts)
    assert not reading.saturated and reading.temperature_c is None
    assert fake.commands[-1] == bytes([0x09])
    endpoint, raw = fake.transfers[-1]
    assert endpoint == EP_SPECTRUM_IN and len(raw) == 2 * PIXELS + 1 and raw[-1] == SYNC_BYTE
    seen = []
    fake.spectrum = lambda micros: seen.append(micros) or np.full(PIXELS, 7.0)
    np.testing.assert_array_equal(opened.read().counts, 7.0)
    assert seen == [20_000]  # the hook sees the integration time the instrument has

    fake.fail_next(errno.EIO)  # one failed transfer: an error, and the next read works
    with pytest.raises(DriverError, match=rf"{SERIAL_RE}: reading a spectrum failed: "):
        opened.read()
    assert opened.read().counts[0] == 7.0

    fake.pace = True  # the spectrum is ready only after the integration time
    opened.set_integration_time(0.05)
    start = time.monotonic()
    opened.read()
    assert time.monotonic() - start >= 0.05


def test_saturated_pixels_are_flagged(fake, opened):
    fake.set_counts(np.full(PIXELS, 1000.0))
    fake.saturate(slice(100, 103))
    reading = opened.read()
    assert reading.saturated
    np.testing.assert_array_equal(reading.counts[100:103], 65535.0)
    fake.clear_saturation()
    assert not opened.read().saturated


def test_a_programmed_saturation_level_rescales_to_full_scale(bus):
    fake = bus.plug(FakeUSB2000Plus(SERIAL, saturation_level=62_000))
    spec = open_seabreeze(SeabreezeParams(laser_nm=LASER_NM))
    try:
        fake.set_counts(np.full(PIXELS, 31_000.0))
        fake.saturate([5])
        reading = spec.read()
    finally:
        spec.close()
    # pyseabreeze multiplies by 65535 / level: the level reads (about) 65535, half of it half.
    assert reading.counts[0] == pytest.approx(65535.0 / 2)
    assert reading.counts[5] == pytest.approx(65535.0)
    assert reading.saturated


def test_unplug_gives_a_driver_error_naming_the_serial_and_close_does_not_raise(bus, fake, opened):
    bus.unplug(fake)
    with pytest.raises(DriverError, match=rf"USB2000PLUS {SERIAL_RE}: reading a spectrum failed "
                                          r"\(unplugged\?\)") as caught:  # fmt: skip
        opened.read()
    assert isinstance(caught.value.__cause__, usb_core.USBError)
    assert caught.value.__cause__.errno == errno.ENODEV
    with pytest.raises(DriverError, match=SERIAL_RE):
        opened.set_integration_time(0.1)
    opened.close()
    opened.close()
    with pytest.raises(DriverError, match="closed"):
        opened.read()
    assert list_devices() == []


def test_several_devices_need_a_serial(bus):
    first, second = bus.plug(FakeUSB2000Plus("FLMA00001")), bus.plug(FakeUSB2000Plus("FLMA00002"))
    with pytest.raises(DriverError, match=r"2 spectrometers found \(USB2000PLUS FLMA00001, "
                                          r"USB2000PLUS FLMA00002\): configure serial"):  # fmt: skip
        open_seabreeze(SeabreezeParams(laser_nm=LASER_NM))
    spec = open_seabreeze(SeabreezeParams(serial="FLMA00002", laser_nm=LASER_NM))
    try:
        assert spec.info.serial == "FLMA00002"
        assert second.commands[-1] == itime_command(10_000)
        assert 0x02 not in opcodes(first.commands)
    finally:
        spec.close()


def test_no_device_and_a_device_in_use(bus):
    with pytest.raises(DriverError, match="no Ocean spectrometer found on USB"):
        open_seabreeze(SeabreezeParams(laser_nm=LASER_NM))
    busy = bus.plug(FakeUSB2000Plus(SERIAL))
    busy.claimed_elsewhere = True
    assert [e.serial for e in list_devices()] == [""]
    with pytest.raises(DriverError, match="in use by another process"):
        open_seabreeze(SeabreezeParams(laser_nm=LASER_NM))
    assert not any(busy.commands)  # it was never configured, so nothing was sent


def test_a_hung_read_blocks_until_released(fake, opened):
    fake.set_counts(np.full(PIXELS, 42.0))
    results: list = []
    for release_errno in (None, errno.EIO):
        fake.hang_next_read()
        worker = threading.Thread(target=lambda: results.append(_outcome(opened.read)))
        worker.start()
        assert fake.wait_hung(2.0)
        assert worker.is_alive()
        fake.release(release_errno)
        worker.join(2.0)
        assert not worker.is_alive()
    assert isinstance(results[0], np.ndarray) and np.all(results[0] == 42.0)
    assert isinstance(results[1], DriverError) and SERIAL in str(results[1])


@pytest.mark.parametrize("laser", [None, math.nan, math.inf, 0.0, -785.0, "785", True])
def test_laser_nm_is_required_and_positive(laser):
    with pytest.raises(ValueError, match="laser_nm"):
        SeabreezeParams(laser_nm=laser)


@pytest.mark.parametrize("timeout", [0.0, -1.0, math.nan])
def test_open_timeout_must_be_positive(timeout):
    with pytest.raises(ValueError, match="open_timeout_s"):
        SeabreezeParams(laser_nm=LASER_NM, open_timeout_s=timeout)


def _outcome(fn):
    try:
        return fn().counts
    except DriverError as err:
        return err
