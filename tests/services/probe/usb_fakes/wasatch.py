"""A fake Wasatch Photonics spectrometer (WP-785) at the pyusb boundary.

``FakeWasatch`` is a pyusb-like ``usb.core.Device`` that answers the USB commands Wasatch.PY's
FeatureIdentificationDevice (FID, ENG-0001) sends; ``FakeWasatchBus.install(monkeypatch)``
replaces ``usb.core.find`` and ``usb.backend.libusb0.get_backend`` (wasatch asks for the
libusb-0.1 backend first; the fake needs none) so that everything above them (WasatchBus,
DeviceID, WasatchDevice, FID, EEPROM parsing) is the real wasatch code. ``usb.util`` stays real:
its ``claim_interface`` / ``dispose_resources`` reach the fake's ``_ctx``.

What it models (FX2 model, USB PID 0x1000, the WP-785's; ``pid=0x4000`` gives an ARM "XS"
model, which wasatch treats differently: laser watchdog, no 0xE2 read-back, no trigger opcode):

- the EEPROM: 9 pages of 64 bytes built with ``wasatch.EEPROM.generate_write_buffers`` from the
  constructor's calibration (wavelength polynomial, excitation, pixels, laser power calibration
  and limits, integration limits, interlock feedback, detector TEC), read with
  ``0xFF/0x01`` (wIndex = page);
- 0xB2 integration time (wValue = low 16 bits, wIndex = high 8 bits, ms), 0xBF reads it;
- 0xBE laser enable (the firmware latch; ``laser_stuck_on`` makes it ignore "off"),
  0xE2 reads the latch, 0xEF can-laser-fire (the interlock; 0x08 on XS), 0xFF/0x0D is-firing
  (latch and interlock closed), 0xBD / 0xC7 / 0xDB laser modulation (the power in percent:
  ``laser_power_perc``), 0xFF/0x18 laser watchdog [s] (0xFF/0x17 reads it);
- 0xD7 detector temperature (raw ADC, big-endian, from ``detector_temperature_c`` through the
  EEPROM's ADC-to-degC calibration), 0xC0 / 0xB4 firmware versions, 0xC5 gain, 0xFF/0x04 FPGA
  options, 0xFF/0x2C microcontroller serial (XS), 0x8B laser warning delay (XS);
- 0xAD acquire: takes a spectrum from ``spectrum_fn(integration_ms, laser_firing)`` (clipped to
  0..65535: a value >= 65535 is a saturated pixel), read as little-endian uint16 with a bulk
  read on endpoint 0x82 (2048-pixel FX2 models: 1024 pixels on 0x82, then 1024 on 0x86). A bulk
  read with no acquisition pending times out at once (``USBTimeoutError``, errno 110).

Faults: ``unplug()`` (the next and every later transfer raises ``USBError`` errno 19 and the
bus no longer lists the device; ``replug()`` undoes it), ``fail_next(exc, bRequest)`` (one
transfer, or the next with that bRequest, raises), ``hang_next_read()`` (the next bulk read
blocks until ``release()``, or ``hang_limit_s``, then times out), ``interlock_closed`` (False:
the laser cannot fire), ``laser_stuck_on`` (LASER_ENABLE(0) is ignored).

Every transfer is recorded in ``log`` as a ``Transfer`` (bRequest, wValue, wIndex, data, kind,
ok): ``data`` is the payload sent (bytes) for "out", the length asked for (int) for "in" and
"bulk" (bRequest = endpoint); a USB port reset is kind "reset"; ``ok`` False when the fake
raised. ``sent(bRequest)`` and
``asked(bRequest)`` filter it; ``unknown`` lists the commands it answered without a model.

Importing this module needs pyusb (``usb``); building a device needs wasatch (its EEPROM class).
"""

from __future__ import annotations

import array
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NamedTuple

import numpy as np
import usb.backend.libusb0
import usb.core

__all__ = [
    "DEFAULT_WAVECAL",
    "FakeWasatch",
    "FakeWasatchBus",
    "Transfer",
    "default_spectrum",
]

WASATCH_VID = 0x24AA
PID_FX2 = 0x1000
PID_ARM = 0x4000

DEFAULT_WAVECAL = (775.25, 0.1484375, -1.9073486328125e-06, 3.0e-10, 0.0)
"""Wavelength [nm] of pixel p: sum(c[i] * p**i) (stored as float32 in the EEPROM)."""

ENODEV = 19
ETIMEDOUT = 110

SpectrumFn = Callable[[int, bool], Sequence[float]]


class Transfer(NamedTuple):
    """One USB transfer the host made (``t[:4]`` is (bRequest, wValue, wIndex, data))."""

    bRequest: int
    """Control request; for kind "bulk" the endpoint."""
    wValue: int
    wIndex: int
    data: bytes | int
    """kind "out": the payload sent; "in" / "bulk": the length asked for."""
    kind: str
    """"out" (host to device), "in" (device to host) or "bulk" (bulk read)."""
    ok: bool = True
    """False: the fake raised (unplugged, injected error, time-out)."""


def default_spectrum(integration_ms: int, laser_firing: bool, pixels: int = 1024) -> np.ndarray:
    """A plausible raw frame: offset + dark current + (laser firing) a Raman-like band."""
    p = np.arange(pixels, dtype=np.float64)
    counts = 800.0 + 0.05 * integration_ms + 40.0 * np.sin(p / 37.0) ** 2
    if laser_firing:
        counts += 30.0 * integration_ms * np.exp(-0.5 * ((p - 0.3 * pixels) / 4.0) ** 2)
        counts += 2.0 * integration_ms * np.exp(-p / (0.5 * pixels))  # fluorescence
    return counts


class _Context:
    """What ``usb.util.claim_interface`` / ``release_interface`` / ``dispose_resources`` reach."""

    def __init__(self, device: FakeWasatch) -> None:
        self._device = device

    def managed_claim_interface(self, device: Any, intf: Any) -> None:
        self._device._check_plugged("claim_interface")
        self._device.claimed = True

    def managed_release_interface(self, device: Any, intf: Any) -> None:
        self._device.claimed = False

    def dispose(self, device: Any, close_handle: bool = True) -> None:
        self._device.claimed = False
        self._device.disposed += 1


class FakeWasatch:
    """A Wasatch spectrometer on a fake USB bus (see the module docstring).

    Constructor arguments are the EEPROM's contents and the USB identity; everything else is a
    plain attribute a test may change at any time (``interlock_closed``, ``laser_stuck_on``,
    ``detector_temperature_c``, ``spectrum_fn``, ``realtime``).
    """

    def __init__(
        self,
        *,
        model: str = "WP-785",
        serial: str = "WP-00123",
        pid: int = PID_FX2,
        bus: int = 1,
        address: int = 5,
        pixels: int = 1024,
        wavelength_coeffs: Sequence[float] = DEFAULT_WAVECAL,
        excitation_nm: float = 785.0,
        has_laser: bool = True,
        max_laser_power_mw: float = 450.0,
        min_laser_power_mw: float = 10.0,
        laser_power_coeffs: Sequence[float] = (-2.0, 0.25, 0.0, 0.0),
        min_integration_ms: int = 1,
        max_integration_ms: int = 60_000,
        startup_integration_ms: int = 10,
        has_cooling: bool = True,
        adc_to_degc: Sequence[float] = (-40.0, 0.03125, 0.0),
        interlock_feedback: bool = True,
        laser_watchdog_s: int = 0,
        firmware: str | None = None,
        fpga: str = "026-007",
        usb_product: str | None = "Wasatch Photonics Spectrometer",
        usb_serial: str | None = None,
        spectrum_fn: SpectrumFn | None = None,
    ) -> None:  # fmt: skip
        self.idVendor = WASATCH_VID
        self.idProduct = pid
        self.bus = bus
        self.address = address
        self.product = usb_product
        self.serial_number = usb_serial
        self.manufacturer = "Wasatch Photonics"
        self.iSerialNumber = 3 if usb_serial else 0
        self._ctx = _Context(self)

        self.model = model
        self.serial = serial
        self.pixels = pixels
        self.wavelength_coeffs = tuple(float(c) for c in wavelength_coeffs)
        self.excitation_nm = excitation_nm
        self.adc_to_degc = tuple(float(c) for c in adc_to_degc)
        self.is_arm = pid == PID_ARM
        self.firmware = firmware or ("1.0.30.2" if self.is_arm else "10.0.0.11")
        self.fpga = fpga
        self.eeprom_pages = build_eeprom_pages(
            model=model, serial=serial, pixels=pixels, wavelength_coeffs=wavelength_coeffs,
            excitation_nm=excitation_nm, has_laser=has_laser,
            max_laser_power_mw=max_laser_power_mw, min_laser_power_mw=min_laser_power_mw,
            laser_power_coeffs=laser_power_coeffs, min_integration_ms=min_integration_ms,
            max_integration_ms=max_integration_ms, startup_integration_ms=startup_integration_ms,
            has_cooling=has_cooling, adc_to_degc=adc_to_degc,
            interlock_feedback=interlock_feedback, laser_watchdog_s=laser_watchdog_s,
        )  # fmt: skip

        # instrument state (tests may set these)
        self.spectrum_fn: SpectrumFn = spectrum_fn or (
            lambda ms, firing: default_spectrum(ms, firing, self.pixels)
        )
        self.interlock_closed = True
        self.laser_stuck_on = False
        self.detector_temperature_c = -10.0
        self.realtime = False
        """True: a bulk read waits the integration time (else it answers at once)."""
        self.hang_limit_s = 30.0
        self.integration_ms = startup_integration_ms
        self.laser_latch = False
        self.mod_enabled = False
        self.mod_period_us = 0
        self.mod_width_us = 0
        self.laser_watchdog_s = laser_watchdog_s
        self.tec_enabled = False
        self.claimed = False
        self.configured = False
        self.resets = 0
        self.disposed = 0
        self.acquisitions = 0

        self.log: list[Transfer] = []
        self.unknown: list[Transfer] = []
        self._lock = threading.Lock()
        self._pending: list[bytes] = []
        self._unplugged = False
        self._fail_next: BaseException | None = None
        self._fail_request: int | None = None
        self._hang = False
        self._released = threading.Event()
        self.hanging = threading.Event()
        """Set while a bulk read is blocked by ``hang_next_read``."""

    # ------------------------------------------------------------------ test controls
    @property
    def plugged(self) -> bool:
        return not self._unplugged

    @property
    def laser_firing(self) -> bool:
        """Light is coming out: the latch is on and the interlock is closed."""
        return self.laser_latch and self.interlock_closed and not self._unplugged

    @property
    def laser_power_perc(self) -> float:
        """The modulated power in percent (100 when modulation is off)."""
        if not self.mod_enabled:
            return 100.0
        return 100.0 * self.mod_width_us / self.mod_period_us if self.mod_period_us else 0.0

    def unplug(self) -> None:
        """From the next transfer on, every transfer raises USBError errno 19 (ENODEV)."""
        self._unplugged = True
        self.laser_latch = False  # no power, no light
        self._released.set()

    def replug(self) -> None:
        self._unplugged = False
        self._released.clear()

    def fail_next(self, exc: BaseException | None = None, bRequest: int | None = None) -> None:
        """The next transfer (with that bRequest, or any) raises ``exc`` (default: USBError
        errno 5, EIO)."""
        self._fail_next = exc or usb.core.USBError("Input/Output Error", errno=5)
        self._fail_request = bRequest

    def hang_next_read(self) -> None:
        """The next bulk read blocks until ``release()`` (or ``hang_limit_s``, then time-out)."""
        self._released.clear()
        self._hang = True

    def release(self) -> None:
        """Let a hung bulk read go on (it then returns its spectrum)."""
        self._released.set()

    def sent(self, bRequest: int, wValue: int | None = None) -> list[Transfer]:
        """The host-to-device commands with that bRequest (and wValue), in order."""
        return [t for t in self.log if t.kind == "out" and t.bRequest == bRequest
                and (wValue is None or t.wValue == wValue)]  # fmt: skip

    def asked(self, bRequest: int, wValue: int | None = None) -> list[Transfer]:
        """The device-to-host reads with that bRequest (and wValue), in order."""
        return [t for t in self.log if t.kind == "in" and t.bRequest == bRequest
                and (wValue is None or t.wValue == wValue)]  # fmt: skip

    def clear_log(self) -> None:
        with self._lock:
            self.log.clear()
            self.unknown.clear()

    def raw_temperature(self) -> int:
        c0, c1, _c2 = self.adc_to_degc
        return max(0, min(0xFFFF, int(round((self.detector_temperature_c - c0) / c1))))

    # ------------------------------------------------------------------ pyusb Device API
    def set_configuration(self, configuration: Any = None) -> None:
        self._check_plugged("set_configuration")
        self.configured = True

    def reset(self) -> None:
        """USB port reset (wasatch's disconnect does one); logged as kind "reset"."""
        self._record(Transfer(0, 0, 0, b"", "reset"))
        self.resets += 1

    def ctrl_transfer(self, bmRequestType: int, bRequest: int, wValue: int = 0, wIndex: int = 0,
                      data_or_wLength: Any = None, timeout: Any = None) -> Any:  # fmt: skip
        device_to_host = bool(bmRequestType & 0x80)
        if device_to_host:
            length = int(data_or_wLength or 0)
            self._record(Transfer(bRequest, wValue, wIndex, length, "in"))
            return array.array("B", self._answer(bRequest, wValue, wIndex, length))
        if data_or_wLength is None:
            payload = b""
        elif isinstance(data_or_wLength, int):
            payload = bytes(data_or_wLength)
        else:
            payload = bytes(bytearray(data_or_wLength))
        self._record(Transfer(bRequest, wValue, wIndex, payload, "out"))
        self._command(bRequest, wValue, wIndex, payload)
        return len(payload)

    def read(self, endpoint: int, size_or_buffer: Any, timeout: Any = None) -> array.array:
        size = size_or_buffer if isinstance(size_or_buffer, int) else len(size_or_buffer)
        self._record(Transfer(endpoint, 0, 0, int(size), "bulk"))
        if self._hang:
            self._hang = False
            self.hanging.set()
            released = self._released.wait(self.hang_limit_s)
            self.hanging.clear()
            if not released:
                self._mark_failed()
                raise usb.core.USBTimeoutError("Operation timed out", errno=ETIMEDOUT)
            self._check_plugged("bulk read")
        if self.realtime:
            time.sleep(self.integration_ms / 1000.0)
        with self._lock:
            if not self._pending:
                self._mark_failed()
                raise usb.core.USBTimeoutError("Operation timed out", errno=ETIMEDOUT)
            block = self._pending.pop(0)
        return array.array("B", block[:size])

    def __repr__(self) -> str:
        return (f"<FakeWasatch {self.model} {self.serial} 0x{self.idVendor:04x}:"
                f"0x{self.idProduct:04x} bus {self.bus} address {self.address}>")  # fmt: skip

    # ------------------------------------------------------------------ internals
    def _record(self, transfer: Transfer) -> None:
        with self._lock:
            self.log.append(transfer)
        exc = None
        if self._fail_next is not None and self._fail_request in (None, transfer.bRequest):
            exc, self._fail_next = self._fail_next, None
        if exc is None and self._unplugged:
            exc = usb.core.USBError("No such device (it may have been disconnected)",
                                    errno=ENODEV)  # fmt: skip
        if exc is not None:
            self._mark_failed()
            raise exc

    def _mark_failed(self) -> None:
        with self._lock:
            self.log[-1] = self.log[-1]._replace(ok=False)

    def _check_plugged(self, what: str) -> None:
        if self._unplugged:
            raise usb.core.USBError(f"No such device (it may have been disconnected): {what}",
                                    errno=ENODEV)  # fmt: skip

    def _command(self, req: int, value: int, index: int, data: bytes) -> None:
        if req == 0xB2:  # SET_INTEGRATION_TIME_MS: 24 bits, wValue low 16, wIndex high 8
            self.integration_ms = value | ((index & 0xFF) << 16)
        elif req == 0xBE:  # SET_LASER_ENABLE (wasatch: set_strobe_enable)
            if value or not self.laser_stuck_on:
                self.laser_latch = bool(value)
        elif req == 0xBD:  # SET_MOD_ENABLE
            self.mod_enabled = bool(value)
        elif req == 0xC7:  # SET_MOD_PERIOD (40 bits: wValue, wIndex, data[0])
            self.mod_period_us = value | (index << 16) | ((data[0] if data else 0) << 32)
        elif req == 0xDB:  # SET_MOD_WIDTH
            self.mod_width_us = value | (index << 16) | ((data[0] if data else 0) << 32)
        elif req == 0xD6:  # SET_DETECTOR_TEC_ENABLE
            self.tec_enabled = bool(value)
        elif req == 0xAD:  # ACQUIRE_SPECTRUM
            self._acquire()
        elif req == 0xFF and value == 0x18:  # SET_LASER_WATCHDOG_SEC (wIndex, big-endian)
            self.laser_watchdog_s = index
        elif req in (0xB6, 0xB7, 0xD2, 0xD8, 0xFF, 0x90, 0x84, 0xE7):
            pass  # offset, gain, trigger source, TEC set point, second tier, I2C: accepted
        else:
            self.unknown.append(self.log[-1])

    def _acquire(self) -> None:
        counts = np.asarray(self.spectrum_fn(self.integration_ms, self.laser_firing),
                            dtype=np.float64)  # fmt: skip
        if counts.shape != (self.pixels,):
            raise AssertionError(f"spectrum_fn gave shape {counts.shape}, not ({self.pixels},)")
        raw = np.clip(np.rint(counts), 0, 0xFFFF).astype("<u2").tobytes()
        self.acquisitions += 1
        with self._lock:
            if self.pixels == 2048 and not self.is_arm:  # two endpoints, 1024 pixels each
                self._pending += [raw[:2048], raw[2048:]]
            else:
                self._pending.append(raw)

    def _answer(self, req: int, value: int, index: int, length: int) -> bytes:
        def out(*values: int) -> bytes:
            return bytes(values) + bytes(max(0, length - len(values)))

        if req == 0xFF:  # second-tier ("upper") commands: wValue selects
            if value == 0x01:  # GET_MODEL_CONFIG: the EEPROM page wIndex
                return self.eeprom_pages[index][:64] if index < len(self.eeprom_pages) else (
                    bytes([0xFF] * 64))
            if value == 0x04:  # READ_COMPILATION_OPTIONS: internal laser, area scan, act. integ.
                return out(0x80, 0x30, 0x00)
            if value == 0x0D:  # IS_LASER_FIRING
                return out(1 if self.laser_firing else 0)
            if value == 0x17:  # GET_LASER_WATCHDOG_SEC (big-endian)
                return out((self.laser_watchdog_s >> 8) & 0xFF, self.laser_watchdog_s & 0xFF)
            if value == 0x2C:  # GET_MICROCONTROLLER_SERIAL_NUMBER (12 bytes)
                return out(*range(0x10, 0x1C))
            if value == 0x08:  # GET_OPT_HAS_LASER
                return out(1)
        elif req == 0xC0:  # GET_CODE_REVISION: LSB first
            parts = [int(x) for x in self.firmware.split(".")]
            return out(*reversed(parts))
        elif req == 0xB4:  # GET_FPGA_REV (ASCII)
            return (self.fpga.encode("ascii") + bytes(length))[:length]
        elif req == 0xBF:  # GET_INTEGRATION_TIME_MS (24-bit little-endian)
            ms = self.integration_ms
            return out(ms & 0xFF, (ms >> 8) & 0xFF, (ms >> 16) & 0xFF)
        elif req == 0xC5:  # GET_DETECTOR_GAIN: LSB (fraction / 256), MSB (integral)
            return out(0xE6, 0x01)
        elif req == 0xE2:  # GET_LASER_ENABLED: the latch
            return out(1 if self.laser_latch else 0)
        elif req == 0xEF:  # CAN_LASER_FIRE: the interlock (XS answers 0x08 for yes)
            return out((0x08 if self.is_arm else 0x01) if self.interlock_closed else 0x00)
        elif req == 0xE3:  # GET_MOD_ENABLED
            return out(1 if self.mod_enabled else 0)
        elif req == 0xD7:  # GET_CCD_TEMP: raw ADC, big-endian
            raw = self.raw_temperature()
            return out((raw >> 8) & 0xFF, raw & 0xFF)
        elif req == 0xDA:  # GET_CCD_TEC_ENABLED
            return out(1 if self.tec_enabled else 0)
        elif req == 0x8B:  # GET_LASER_WARNING_DELAY_SEC (XS)
            return out(3)
        self.unknown.append(self.log[-1])
        return bytes(length)


def build_eeprom_pages(
    *, model: str, serial: str, pixels: int, wavelength_coeffs: Sequence[float],
    excitation_nm: float, has_laser: bool, max_laser_power_mw: float, min_laser_power_mw: float,
    laser_power_coeffs: Sequence[float], min_integration_ms: int, max_integration_ms: int,
    startup_integration_ms: int, has_cooling: bool, adc_to_degc: Sequence[float],
    interlock_feedback: bool, laser_watchdog_s: int,
) -> list[bytes]:  # fmt: skip
    """The 9 EEPROM pages (64 bytes each), packed by wasatch's own ``EEPROM`` class."""
    from wasatch.EEPROM import EEPROM

    ee = EEPROM()
    ee.format = EEPROM.LATEST_REV
    ee.model = model
    ee.serial_number = serial
    ee.has_laser = has_laser
    ee.has_cooling = has_cooling
    ee.has_interlock_feedback = interlock_feedback
    ee.detector = "S11511" if not model.upper().endswith("XS") else "S16011"
    ee.active_pixels_horizontal = pixels
    ee.actual_pixels_horizontal = pixels
    ee.active_pixels_vertical = 64
    ee.wavelength_coeffs = [float(c) for c in wavelength_coeffs] + [0.0] * (
        5 - len(wavelength_coeffs))
    ee.excitation_nm_float = float(excitation_nm)
    ee.excitation_nm = float(round(excitation_nm))
    ee.max_laser_power_mW = float(max_laser_power_mw)
    ee.min_laser_power_mW = float(min_laser_power_mw)
    ee.laser_power_coeffs = [float(c) for c in laser_power_coeffs]
    ee.min_integration_time_ms = int(min_integration_ms)
    ee.max_integration_time_ms = int(max_integration_ms)
    ee.startup_integration_time_ms = int(startup_integration_ms)
    ee.startup_temp_degC = -10
    ee.min_temp_degC = -20
    ee.max_temp_degC = 20
    ee.degC_to_dac_coeffs = [2000.0, -50.0, 0.0]
    ee.adc_to_degC_coeffs = [float(c) for c in adc_to_degc]
    ee.detector_gain = 1.9
    ee.detector_gain_odd = 1.9
    ee.laser_watchdog_sec = int(laser_watchdog_s)
    ee.calibration_date = "2026-12-01"
    ee.calibrated_by = "RSL"
    ee.assembly_revision_packed = [0] * 6
    ee.user_data = [0] * 64
    ee.product_configuration = ""
    ee.multi_wavelength_calibration.initialize()  # it packs its own copies of these fields
    ee.generate_write_buffers()
    return [bytes(page) for page in ee.write_buffers]


class FakeWasatchBus:
    """The USB bus: ``find`` behaves like ``usb.core.find`` over ``devices`` (unplugged ones
    are not listed). ``install(monkeypatch)`` puts it in place for one test."""

    def __init__(self, *devices: Any) -> None:
        self.devices: list[Any] = list(devices)
        self.finds = 0

    def find(self, find_all: bool = False, backend: Any = None, custom_match: Any = None,
             **args: Any) -> Any:  # fmt: skip
        self.finds += 1

        def matches() -> Iterator[Any]:
            for dev in self.devices:
                if not getattr(dev, "plugged", True):
                    continue
                if all(getattr(dev, key, None) == want for key, want in args.items()) and (
                        custom_match is None or custom_match(dev)):
                    yield dev

        if find_all:
            return matches()
        return next(matches(), None)

    def install(self, monkeypatch: Any) -> FakeWasatchBus:
        """Replace ``usb.core.find`` and the libusb-0.1 backend lookup (no system libusb)."""
        monkeypatch.setattr(usb.core, "find", self.find)
        monkeypatch.setattr(usb.backend.libusb0, "get_backend", lambda *a, **k: None)
        return self
