"""The ``seabreeze`` spectrometer backend: Ocean Insight / Ocean Optics instruments on USB.

A thin layer over python-seabreeze 2.11.0's pure-Python backend (``pyseabreeze``, over pyusb
and the system's libusb-1.0) satisfying ``spectrometer.Spectrometer``. It opens one instrument
by serial number (or the only one present), applies the integration time at once, says what
the instrument is (model, serial, pixels, wavelength calibration, integration limits, full
scale) and takes one raw acquisition per ``read`` (no dark-count or non-linearity correction:
dark frames are the driver's).

Discovery is USB only, through pyseabreeze's USB transport: ``seabreeze.spectrometers.
list_devices()`` (which ``Spectrometer.from_serial_number`` calls) also sends an IPv4
multicast probe for Ethernet models on every call and waits 1 s for answers. Reading a serial
number opens the device briefly (pyseabreeze reads it from the EEPROM; about 0.1 s each), and
pyseabreeze resets a device (USB port reset) when it closes it and when its handle is
garbage-collected, even one another process has open.

Laser: Ocean spectrometers have none built in and do not know the excitation wavelength, so
``laser_nm`` is required in the configuration. ``info.laser_nm`` stays None (it means the
instrument's own value, see ``SpectrometerInfo``); the configured value is the backend's
``configured_laser_nm``, and the driver computes the Raman-shift axis with
``raman_shift_cm1(info.wavelengths_nm, backend.configured_laser_nm)``. ``has_laser`` is False:
switching a laser on raises ``DriverError`` (configure a separate laser), switching it off is a
no-op (there is nothing to switch off).

Errors: pyseabreeze lets transport errors through as raw ``usb.core.USBError`` (errno 19 when
the device was unplugged), wraps some at open (``USBTransportError``), raises
``SeaBreezeError`` for protocol errors and ValueError / struct.error / AssertionError for
malformed replies; all become a ``DriverError`` naming the model, serial and operation, with the
cause chained. Integration times outside the instrument's limits raise ``ValueError`` naming
``integration_time_s``.

Threading: one thread only (pyseabreeze does no locking), see ``spectrometer.py``.

seabreeze and pyusb are imported when first used; importing this module needs only numpy.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar

import numpy as np

from raspectloc_common.errors import DriverError
from services.probe.spectrometer import DeviceEntry, RawReading, SpectrometerInfo

log = logging.getLogger(__name__)

__all__ = ["SeabreezeParams", "SeabreezeSpectrometer", "list_devices", "open_seabreeze"]

DRIVER = "seabreeze"
_T = TypeVar("_T")


@dataclass(frozen=True)
class SeabreezeParams:
    """The ``seabreeze`` backend's settings (the probe config's ``seabreeze:`` section)."""

    serial: str = ""
    """Serial number of the instrument to open; '' = the only one found (an error if several)."""
    laser_nm: float | None = None
    """Excitation wavelength [nm] of the (separate) laser; required: Ocean spectrometers do not
    know it. The Raman shift of each pixel is computed from it."""
    open_timeout_s: float = 5.0
    """Longest wait for opening the instrument [s]; the driver enforces it (a backend call
    blocks, see spectrometer.py). Opening takes about 0.1 s per instrument on the bus + 0.1 s."""

    def __post_init__(self) -> None:
        if not isinstance(self.serial, str):
            raise ValueError(f"serial must be a string, got {self.serial!r}")
        laser = self.laser_nm
        if laser is None:
            raise ValueError(
                "laser_nm: required (the excitation wavelength [nm]; Ocean spectrometers "
                "do not know their laser)"
            )
        if isinstance(laser, bool) or not isinstance(laser, int | float):
            raise ValueError(f"laser_nm must be a number [nm], got {laser!r}")
        if not (math.isfinite(laser) and laser > 0):
            raise ValueError(f"laser_nm must be finite and > 0 [nm], got {laser!r}")
        timeout = self.open_timeout_s
        if isinstance(timeout, bool) or not isinstance(timeout, int | float) or not (
            math.isfinite(timeout) and timeout > 0
        ):  # fmt: skip
            raise ValueError(f"open_timeout_s must be finite and > 0 [s], got {timeout!r}")


class _Vendor(NamedTuple):
    """The pieces of seabreeze this module uses (imported on first use)."""

    spectrometer: Any
    """seabreeze.spectrometers.Spectrometer"""
    usb_transport: Any
    """pyseabreeze's USBTransport (USB discovery without the IPv4 multicast probe)."""
    device_factory: Callable[[Any], Any]
    """USB handle -> pyseabreeze's SeaBreezeDevice (one instance per device, as its API does)."""
    in_use: type[BaseException]
    errors: tuple[type[BaseException], ...]
    """What the vendor code raises for a device or transport failure."""


_pyseabreeze_selected = False


def _vendor() -> _Vendor:
    global _pyseabreeze_selected
    try:
        import seabreeze
        import seabreeze.spectrometers as sbs
    except ImportError as err:
        raise DriverError(f"the seabreeze backend needs seabreeze and pyusb: {err}") from err
    chosen = getattr(sbs.Spectrometer.__dict__.get("_backend"), "_backend", None)
    if chosen is None and not _pyseabreeze_selected:
        # pyseabreeze, not the default C backend (cseabreeze): seabreeze 2.11.0 has no aarch64
        # wheel of the C backend. wasatch's Ocean wrapper switches the process to pyseabreeze
        # too, so both agree. use() must come before the first Spectrometer (it warns after).
        seabreeze.use("pyseabreeze")
        _pyseabreeze_selected = True
    try:
        backend = sbs.Spectrometer._backend  # imports the selected backend (and pyusb)
    except ImportError as err:
        raise DriverError(f"seabreeze: pyseabreeze does not load: {err}") from err
    name = getattr(backend, "_backend_", "?")
    if name != "pyseabreeze":
        raise DriverError(
            f"seabreeze: this process already uses the {name} backend, not "
            "pyseabreeze (something opened a spectrometer through it first)"
        )
    from seabreeze.pyseabreeze import api, transport

    errors = (
        sbs.SeaBreezeError,
        OSError,  # usb.core.USBError (errno 19: unplugged; 110: time-out)
        transport.USBTransportError,
        transport.USBTransportDeviceInUse,
        RuntimeError,  # "No pyusb backend found" (no libusb-1.0), "device not opened"
        ValueError,  # malformed replies: short reads, unparsable EEPROM text
        struct.error,
        AssertionError,  # pyseabreeze checks some replies with assert
    )
    return _Vendor(sbs.Spectrometer, transport.USBTransport,
                   api._seabreeze_device_factory,  # private in 2.11.0; the extra pins it
                   transport.USBTransportDeviceInUse, errors)  # fmt: skip


class _Found(NamedTuple):
    device: Any
    entry: DeviceEntry
    in_use: bool
    """Another process has it (pyseabreeze cannot open it, nor read its serial)."""


def _usb_devices(vendor: _Vendor, stop_at: str = "") -> list[_Found]:
    """Every supported instrument on USB, its serial read (until ``stop_at`` is found)."""
    found: list[_Found] = []
    try:
        for handle in vendor.usb_transport.list_devices():
            _vid, _pid, bus, address = handle.identity
            dev = vendor.device_factory(handle)
            serial, in_use = _read_serial(vendor, dev)
            entry = DeviceEntry(DRIVER, str(dev.model), serial, f"usb:{bus}:{address}")
            found.append(_Found(dev, entry, in_use))
            if stop_at and serial == stop_at:
                break
    except vendor.errors as err:
        hint = " (is libusb-1.0 installed?)" if "backend" in str(err) else ""
        raise DriverError(f"seabreeze: listing USB devices failed{hint}: {err}") from err
    return found


def _read_serial(vendor: _Vendor, dev: Any) -> tuple[str, bool]:
    """Open ``dev`` briefly (pyseabreeze reads the serial then): (serial or '', in use)."""
    if not dev.is_open:
        try:
            dev.open()
        except vendor.in_use:
            # Not closed (pyseabreeze's close resets the device); pyseabreeze still resets it
            # when the USB handle is garbage-collected, as its own list_devices does.
            log.info("seabreeze: %s is in use by another process", dev.model)
            return "", True
        except vendor.errors as err:
            log.warning("seabreeze: %s: cannot open it to read its serial: %s", dev.model, err)
            _close_quietly(dev)
            return "", False
        _close_quietly(dev)
    serial = str(dev.serial_number)
    return ("" if serial == "?" else serial), False


def _close_quietly(dev: Any) -> None:
    try:
        dev.close()
    except Exception as err:  # closing a device that failed: nothing left to release
        log.debug("seabreeze: closing %s: %s", dev, err)


def list_devices() -> list[DeviceEntry]:
    """The Ocean instruments on USB, with model, serial ('' when unreadable) and bus address.

    DriverError when USB cannot be searched (no libusb-1.0, no seabreeze).
    """
    return [f.entry for f in _usb_devices(_vendor())]


def open_seabreeze(params: SeabreezeParams, integration_time_s: float = 0.01
                   ) -> SeabreezeSpectrometer:  # fmt: skip
    """Open the instrument ``params.serial`` (or the only one) and apply ``integration_time_s``.

    The integration time [s] goes to the instrument right after opening: until then
    pyseabreeze waits for the model's maximum (over 10 minutes for a USB2000+) before a read
    times out. DriverError when no (or no such) instrument is found, when several are found
    and no serial is configured, or when opening fails; ValueError naming
    ``integration_time_s`` when it is outside the instrument's limits (it is closed again).
    """
    vendor = _vendor()
    found = _usb_devices(vendor, stop_at=params.serial)
    listing = ", ".join(f"{f.entry.model} {f.entry.serial or '(serial unreadable)'}"
                        for f in found) or "none"  # fmt: skip
    if params.serial:
        match = [f for f in found if f.entry.serial == params.serial]
        if not match:
            raise DriverError(f"seabreeze: no spectrometer with serial {params.serial!r} on "
                              f"USB (found: {listing})")  # fmt: skip
    else:
        if not found:
            raise DriverError("seabreeze: no Ocean spectrometer found on USB (plugged in? "
                              "udev rule installed?)")  # fmt: skip
        if len(found) > 1:
            raise DriverError(f"seabreeze: {len(found)} spectrometers found ({listing}): "
                              "configure serial to choose one")  # fmt: skip
        match = found
    dev, entry, in_use = match[0]
    name = f"seabreeze {entry.model} {entry.serial or '(serial unreadable)'}"
    if in_use:
        raise DriverError(f"{name} at {entry.address}: in use by another process")
    try:
        spec = vendor.spectrometer(dev)
    except vendor.errors as err:
        _close_quietly(dev)
        raise DriverError(f"{name}: opening failed: {err}") from err
    try:
        backend = SeabreezeSpectrometer(spec, params, vendor.errors)
    except BaseException:
        _close_quietly(spec)
        raise
    try:
        backend.set_integration_time(integration_time_s)
    except BaseException:
        backend.close()
        raise
    log.info("%s: opened (%d pixels, %.1f..%.1f nm, integration %g s, laser %g nm configured)",
             backend.name, backend.info.pixels, backend.info.wavelengths_nm[0],
             backend.info.wavelengths_nm[-1], integration_time_s,
             backend.configured_laser_nm)  # fmt: skip
    return backend


class SeabreezeSpectrometer:
    """One opened Ocean instrument (``spectrometer.Spectrometer``); ``open_seabreeze`` builds it.

    spec : an open ``seabreeze.spectrometers.Spectrometer`` (pyseabreeze). errors : the vendor
    exceptions mapped to DriverError. Construction does no USB traffic (pyseabreeze cached the
    calibration on open), so the integration time set next is the first command after opening.

    configured_laser_nm : the configured excitation wavelength [nm] (``info.laser_nm`` is None:
    the instrument does not know it). name : 'seabreeze <model> <serial>', in every error.
    """

    def __init__(self, spec: Any, params: SeabreezeParams,
                 errors: tuple[type[BaseException], ...]) -> None:  # fmt: skip
        self._spec = spec
        self._errors = errors
        self._closed = False
        if params.laser_nm is None:  # SeabreezeParams refuses it; a hand-built one may not
            raise ValueError("laser_nm: required")
        self.configured_laser_nm = float(params.laser_nm)
        self.name = f"seabreeze {spec.model} {spec.serial_number}"
        self.info = self._call("reading the calibration", self._read_info)
        tec = self._call("listing features", lambda: spec.features.get("thermo_electric"))
        self._tec = tec[0] if tec else None
        # A pixel at full scale: pyseabreeze rescales counts by 65535 / the EEPROM's saturation
        # level in floating point, so a saturated pixel may read a hair below 65535.
        self._saturation_threshold = self.info.saturation_counts * (1.0 - 1e-9)

    def __repr__(self) -> str:
        return f"<SeabreezeSpectrometer {self.name} ({'closed' if self._closed else 'open'})>"

    # ------------------------------------------------------------------ helpers
    @contextmanager
    def _mapped(self, what: str) -> Iterator[None]:
        try:
            yield
        except self._errors as err:
            hint = " (unplugged?)" if getattr(err, "errno", None) == 19 else ""
            raise DriverError(f"{self.name}: {what} failed{hint}: {err}") from err

    def _call(self, what: str, fn: Callable[[], _T]) -> _T:
        if self._closed:
            raise DriverError(f"{self.name}: {what}: the instrument is closed")
        with self._mapped(what):
            return fn()

    def _read_info(self) -> SpectrometerInfo:
        spec = self._spec
        lo_us, hi_us = spec.integration_time_micros_limits
        try:
            full_scale = float(spec.max_intensity)
        except NotImplementedError:
            full_scale = 65535.0
        return SpectrometerInfo(
            driver=DRIVER,
            model=str(spec.model),
            serial=str(spec.serial_number),
            pixels=int(spec.pixels),
            wavelengths_nm=np.array(spec.wavelengths(), dtype=np.float64),
            wavenumbers_cm1=None,
            laser_nm=None,
            has_laser=False,
            has_laser_watchdog=False,
            min_integration_s=lo_us * 1e-6,
            max_integration_s=(hi_us - 1) * 1e-6,  # pyseabreeze takes [min, max) us
            saturation_counts=full_scale,
        )

    # ------------------------------------------------------------------ Spectrometer
    def set_integration_time(self, seconds: float) -> None:
        """Apply the integration time [s] (within [min_integration_s, max_integration_s])."""
        info = self.info
        ok = isinstance(seconds, int | float) and not isinstance(seconds, bool)
        micros = round(seconds * 1e6) if ok and math.isfinite(seconds) else None
        lo_us, hi_us = round(info.min_integration_s * 1e6), round(info.max_integration_s * 1e6)
        if micros is None or not lo_us <= micros <= hi_us:
            raise ValueError(
                f"integration_time_s: {seconds!r} s is outside the {info.model}'s limits "
                f"[{info.min_integration_s:g}, {info.max_integration_s:g}] s"
            )
        self._call("setting the integration time",
                   lambda: self._spec.integration_time_micros(micros))  # fmt: skip

    def read(self) -> RawReading:
        """One raw acquisition (no dark or non-linearity correction), float64 counts.

        Blocks about the integration time; pyseabreeze's own USB time-out is the integration
        time + 1 s.
        """

        def acquire() -> Any:
            return self._spec.intensities(correct_dark_counts=False, correct_nonlinearity=False)

        counts = np.array(self._call("reading a spectrum", acquire), dtype=np.float64)
        saturated = bool(np.any(counts >= self._saturation_threshold))
        return RawReading(counts=counts, saturated=saturated, temperature_c=self.temperature_c())

    def temperature_c(self) -> float | None:
        """Detector temperature [degC] from the thermo-electric cooler; None without one."""
        tec = self._tec
        if tec is None:
            return None
        return float(self._call("reading the temperature", tec.read_temperature_degrees_celsius))

    def set_laser_power_mw(self, power_mw: float) -> None:
        """Always DriverError: an Ocean spectrometer has no laser."""
        raise DriverError(f"{self.name} has no laser: configure a laser section")

    def set_laser_enabled(self, on: bool) -> None:
        """Switching on: DriverError (no laser); switching off: nothing to do."""
        if on:
            raise DriverError(f"{self.name} has no laser: configure a laser section")

    def laser_enabled(self) -> bool:
        """Always False (no laser)."""
        return False

    def interlock_closed(self) -> bool | None:
        """None: the instrument has no laser interlock to report."""
        return None

    def close(self) -> None:
        """Release the device. Idempotent; an unplugged device is logged, not raised."""
        if self._closed:
            return
        self._closed = True
        try:
            self._spec.close()
        except Exception as err:  # unplugged, or pyusb torn down: nothing left to release
            log.warning("%s: close: %s", self.name, err)
        else:
            log.info("%s: closed", self.name)
