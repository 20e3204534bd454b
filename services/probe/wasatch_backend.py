"""The ``wasatch`` spectrometer backend: Wasatch Photonics Raman spectrometers and their laser.

A thin layer over Wasatch.PY (``wasatch`` on PyPI, written against 2.5.2) satisfying
``spectrometer.Spectrometer``. ``WasatchDevice(device_id).connect()`` opens the instrument (it
reads the EEPROM, applies the EEPROM's start-up settings and switches the laser off); from
then on every call goes straight to its ``FeatureIdentificationDevice`` (``dev.hardware``, the
FID: the ENG-0001 USB protocol), with ``raise_exceptions`` set so that USB errors of control
transfers raise instead of only flagging a shutdown that later calls then silently skip.

What the instrument is comes from its EEPROM (``dev.settings``): model, serial, pixels, the
wavelength polynomial (``settings.wavelengths``), the excitation wavelength and from it the
Raman shift of each pixel (``settings.wavenumbers``; ``laser_nm`` in the config replaces the
excitation for the shift), integration limits, whether it has a laser and a readable interlock.
Counts are 16-bit (full scale 65535: the EEPROM has no saturation field). No dark frame is
subtracted (the driver's job); wasatch does average its EEPROM's bad pixels with their
neighbours (``bad_pixel_mode`` average, its default).

Models: USB VID 0x24aa; PID 0x1000 (FX2, Hamamatsu silicon: the WP-785 / WP-830 X and XM
series), 0x2000 (FX2, InGaAs), 0x4000 (ARM: the XS series). wasatch treats every ARM unit as
"XS": only these have the laser watchdog (``set_laser_watchdog_sec``, whole seconds), only on
these it does not read the laser latch back (0xE2 "not robust on SiG") and fires the laser
only after a warning delay, so switching on is confirmed on FX2 models only.

Laser safety. Off right after connect, checked by reading the state back (FX2: the enable
latch, 0xE2, not through wasatch's 10 ms cache; models with interlock feedback and XS: also
is-firing, 0xFF/0x0D); off again (checked) in ``close`` before wasatch's ``disconnect``. On
only in ``set_laser_enabled(True)``, and refused while the power set point is 0 mW or the
interlock reads open (wasatch would latch the laser on and it would fire the moment the
interlock closes). The power set point is applied right after connect (``laser_power_mw``),
the laser stays off until the driver switches it on. XS models: the watchdog is armed at
connect (``laser_watchdog_s``) and read back; wasatch's own connect writes the EEPROM's value,
which is 0 (disabled) on many units.

Defects of wasatch 2.5.2 this module guards against (each guard says which where it is):

1. ``set_laser_power_perc(0)`` (and ``set_laser_power_mW`` of a power whose calibrated
   percentage rounds to a 0 us pulse) calls ``set_laser_enable`` without ``self.``: NameError.
2. ``disconnect()`` switches the laser off only if ``last_applied_laser_power`` is non-zero,
   and switching the laser ON stores 0 there: a lit laser is left on.
3. ``set_laser_enable`` returns success whatever its own read-back found, and stores the
   requested state in the 10 ms cache its read-back then may answer from.
4. A ``SpectrometerResponse`` is truthy even on failure; errors come back as ``error_msg`` /
   ``poison_pill``; a failed CAN_LASER_FIRE / IS_LASER_FIRING read turns into True; a failed
   detector temperature read returns None instead of a response.
5. Without ``raise_exceptions`` a USB error sets ``shutdown_requested`` and every later
   command is skipped but reported as success (after an unplug, "laser off" succeeds).
   ``raise_exceptions`` can only be set after connect (the FID is made inside it), so errors
   during connect are detected through ``shutdown_requested``.
6. ``WasatchBus`` swallows every USB error (no libusb backend, no permission) and lists
   nothing; it also lists Ocean, Andor and FTDI devices (other VIDs).
7. ``DeviceID(label=...)`` parses the hex VID/PID as decimal (ValueError): device ids are
   passed as objects, never as strings.
8. Connect loads ``<serial>.json`` from the working directory or ``$HOME/EnlightenSpectra/config``
   over the EEPROM (logged here when present), and raises KeyError without ``$HOME`` (a
   systemd unit without User=): ``$HOME`` is set from the password database first.
9. ``disconnect()`` never releases the claimed USB interface: released here afterwards.
10. A bulk read that fails is retried up to 3 times (each waiting up to 2 x integration time
    + 1 s on FX2), then an error response comes back with no exception and no shutdown flag.
11. ``set_laser_power_mW`` clamps silently into the EEPROM's [min, max] power: below the
    minimum it would raise the power; here that is an error (above the maximum: clamped down,
    logged).
12. ``disable_laser(shuttdown=True)`` in ``WasatchDevice.acquire_spectrum_standard`` is a
    TypeError: that path (and WasatchDevice's acquisition logic generally) is not used here.

Errors: every failure is a ``DriverError`` naming the model, serial and operation, the cause
chained (``usb.core.USBError`` errno 19 is an unplug). Integration times outside the EEPROM's
limits and invalid powers raise ``ValueError`` naming the setting.

Install: ``pip install raspectloc[wasatch]``; or the slim way, ``pip install --no-deps
wasatch==2.5.2`` plus ``numpy pyusb psutil pyudev`` (what its USB path imports), and a system
libusb (wasatch asks for libusb-0.1, Debian ``libusb-0.1-4``; pyusb falls back to libusb-1.0
when 0.1 is missing) with Wasatch's udev rule for access as a normal user.

Threading: one thread only (see ``spectrometer.py``). wasatch and pyusb are imported when first
used; importing this module needs only numpy.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, TypeVar

import numpy as np

from raspectloc_common.errors import DriverError
from services.probe.spectrometer import DeviceEntry, RawReading, SpectrometerInfo, raman_shift_cm1

log = logging.getLogger(__name__)

__all__ = ["WasatchParams", "WasatchSpectrometer", "list_devices", "open_wasatch"]

DRIVER = "wasatch"
WASATCH_VID = 0x24AA
FID_PIDS = {0x1000: "FX2 silicon", 0x2000: "FX2 InGaAs", 0x4000: "ARM"}
"""The USB product ids wasatch's FeatureIdentificationDevice speaks to."""
FULL_SCALE_COUNTS = 65535.0
"""Pixels come over USB as uint16; the EEPROM has no saturation field."""
MAX_INTEGRATION_MS = 0xFFFFFF
"""SET_INTEGRATION_TIME_MS carries 24 bits."""
ENODEV = 19

_T = TypeVar("_T")


class _LaserStillOn(DriverError):
    """The laser reads on after switching it off."""


@dataclass(frozen=True)
class WasatchParams:
    """The ``wasatch`` backend's settings (the probe config's ``wasatch:`` ``device`` section)."""

    serial: str = ""
    """EEPROM serial number of the instrument to open (e.g. WP-00123); '' = the only one found
    (an error if several)."""
    laser_power_mw: float = 100.0
    """Laser power set point [mW] applied at connect; the laser stays OFF until the driver
    switches it on. 0 = no power (switching on is refused until a power is set)."""
    laser_watchdog_s: float = 2.0
    """XS models: the instrument switches its laser off after this long [s] (whole seconds,
    1..65535), armed at connect; other models have no watchdog and ignore it."""
    laser_nm: float | None = None
    """Excitation wavelength [nm] for the Raman shift, replacing the EEPROM's; None = the
    instrument's own (EEPROM)."""

    def __post_init__(self) -> None:
        if not isinstance(self.serial, str):
            raise ValueError(f"serial must be a string, got {self.serial!r}")
        if not (_is_number(self.laser_power_mw) and math.isfinite(self.laser_power_mw)
                and self.laser_power_mw >= 0):  # fmt: skip
            raise ValueError(
                f"laser_power_mw must be finite and >= 0 [mW], got {self.laser_power_mw!r}"
            )
        wd = self.laser_watchdog_s
        if not (_is_number(wd) and math.isfinite(wd) and 1 <= round(wd) <= 0xFFFF):
            raise ValueError(f"laser_watchdog_s must be 1..65535 [s] (whole seconds), got {wd!r}")
        nm = self.laser_nm
        if nm is not None and not (_is_number(nm) and math.isfinite(nm) and nm > 0):
            raise ValueError(f"laser_nm must be finite and > 0 [nm] (or unset), got {nm!r}")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _wasatch() -> SimpleNamespace:
    """The wasatch and pyusb names this module uses (DriverError when not installed)."""
    _ensure_home()
    try:
        import usb.backend.libusb0
        import usb.core
        import usb.util
        from wasatch.WasatchBus import WasatchBus
        from wasatch.WasatchDevice import WasatchDevice
    except ImportError as err:
        raise DriverError(
            f"the wasatch backend needs wasatch and pyusb (pip install raspectloc[wasatch]): {err}"
        ) from err
    except Exception as err:  # WasatchBus opens a udev netlink monitor when imported (Linux)
        raise DriverError(f"wasatch: importing it failed: {err}") from err
    return SimpleNamespace(WasatchBus=WasatchBus, WasatchDevice=WasatchDevice, core=usb.core,
                           util=usb.util, libusb0=usb.backend.libusb0)  # fmt: skip


def _ensure_home() -> None:
    # Defect 8: wasatch's connect reads os.environ["HOME"] (its JSON override search) and fails
    # with KeyError without it, e.g. in a systemd unit without User=.
    if "HOME" not in os.environ:
        home = os.path.expanduser("~")  # the password database when HOME is unset
        os.environ["HOME"] = home if home != "~" else "/"
        log.info("wasatch: HOME was unset, set to %s (wasatch needs it)", os.environ["HOME"])


def _label(device_id: Any) -> str:
    return f"USB:0x{device_id.vid:04x}:0x{device_id.pid:04x}:{device_id.bus}:{device_id.address}"


def _device_ids(lib: SimpleNamespace) -> list[Any]:
    """The Wasatch FID devices on USB (DeviceID objects, sorted by bus address)."""
    # Defect 6: WasatchBus logs and swallows every USB error, so a missing libusb backend or a
    # permission problem would look like "no device": ask pyusb once ourselves first.
    try:
        list(lib.core.find(find_all=True, idVendor=WASATCH_VID,
                           backend=lib.libusb0.get_backend()))  # fmt: skip
    except lib.core.NoBackendError as err:
        raise DriverError(
            "wasatch: no libusb backend for pyusb (install libusb-0.1-4 or libusb-1.0-0)"
        ) from err
    except lib.core.USBError as err:
        raise DriverError(f"wasatch: listing USB devices failed: {err}") from err
    try:
        found = lib.WasatchBus().device_ids
    except Exception as err:  # pyudev / libudev problems surface here
        raise DriverError(f"wasatch: listing USB devices failed: {err}") from err
    # Defect 6: the bus also lists Ocean (0x2457), Andor and FTDI devices.
    ours = [d for d in found
            if d.is_usb() and d.vid == WASATCH_VID and d.pid in FID_PIDS]  # fmt: skip
    return sorted(ours, key=lambda d: (d.bus, d.address))


def _entry(device_id: Any) -> DeviceEntry:
    product = (getattr(device_id, "product", None) or "").strip()
    serial = (getattr(device_id, "serial_number", None) or "").strip()
    model = product or f"Wasatch {FID_PIDS[device_id.pid]} spectrometer"
    return DeviceEntry(DRIVER, model, serial, _label(device_id))


def list_devices() -> list[DeviceEntry]:
    """The Wasatch spectrometers on USB. Model and serial come from the USB descriptors
    (cheap, no connect): the serial is often '' (Wasatch keeps it in the EEPROM, read only
    when the device is opened) and the model a generic product name."""
    return [_entry(d) for d in _device_ids(_wasatch())]


def open_wasatch(params: WasatchParams, integration_time_s: float | None = None
                 ) -> WasatchSpectrometer:  # fmt: skip
    """Open the instrument with EEPROM serial ``params.serial`` (or the only one on USB).

    Right after connecting: laser off (read back), integration time (``integration_time_s``,
    default the EEPROM's start-up time) and laser power set point applied, XS watchdog armed.
    When a serial is configured and the USB descriptors do not carry it, candidates are opened
    one by one to read their EEPROM (wasatch's connect switches their lasers off; the others
    are released again). DriverError
    when none (or no such one) is found, when several are found and no serial is configured,
    or when connecting fails.
    """
    lib = _wasatch()
    ids = _device_ids(lib)
    if not ids:
        raise DriverError("wasatch: no Wasatch spectrometer found on USB "
                          "(plugged in? udev rule? see docs/instruments.md)")  # fmt: skip
    if not params.serial and len(ids) > 1:
        found = ", ".join(f"{_label(d)} {getattr(d, 'serial_number', None) or ''}".strip()
                          for d in ids)  # fmt: skip
        raise DriverError(f"wasatch: {len(ids)} spectrometers found ({found}): configure serial")
    if params.serial:
        by_descriptor = [d for d in ids
                         if (getattr(d, "serial_number", None) or "").strip() == params.serial]
        ids = by_descriptor or ids
    failures: list[str] = []
    seen: list[str] = []
    for device_id in ids:
        try:
            dev = _connect(lib, device_id)
        except DriverError as err:
            if not params.serial:
                raise
            failures.append(str(err))  # perhaps in use by another process: try the others
            continue
        serial = str(dev.settings.eeprom.serial_number or "").strip()
        if params.serial and serial != params.serial:
            seen.append(serial or "(no serial)")
            _release(lib, dev, f"wasatch {serial}")
            continue
        return WasatchSpectrometer(dev, params, lib, integration_time_s)
    details = ([f"found {', '.join(seen)}"] if seen else []) + failures
    detail = "; ".join(details)
    raise DriverError(f"wasatch: no spectrometer with serial {params.serial!r} ({detail})")


def _connect(lib: SimpleNamespace, device_id: Any) -> Any:
    name = f"wasatch {_label(device_id)}"
    dev = lib.WasatchDevice(device_id)  # Defect 7: the DeviceID object, never its label string
    try:
        response = dev.connect()
    except Exception as err:
        raise DriverError(f"{name}: connect failed: {err}") from err
    # Defect 4: a SpectrometerResponse is truthy even on failure: look at .data.
    if response is None or not getattr(response, "data", False) or dev.hardware is None:
        why = getattr(response, "error_msg", "") or "see the wasatch log"
        raise DriverError(f"{name}: connect failed: {why}")
    fid = dev.hardware
    # Defect 5: a USB error during connect only set shutdown_requested (raise_exceptions can
    # only be set now), and connect may still have said yes.
    if fid.shutdown_requested:
        _release(lib, dev, name)
        raise DriverError(f"{name}: connect failed: a USB command failed during connect")
    fid.raise_exceptions = True  # Defect 5: USB errors of control transfers now raise
    return dev


def _release(lib: SimpleNamespace, dev: Any, name: str) -> None:
    """wasatch's disconnect, then release the USB interface (Defect 9). Never raises."""
    fid = dev.hardware
    try:
        # The FID's own disconnect (what WasatchDevice.disconnect calls, without its 0.1 s
        # sleep): laser off only in the case of Defect 2, then a USB reset of the device.
        fid.disconnect()
    except Exception as err:  # unplugged
        log.warning("%s: disconnect: %s", name, err)
    fid.connected = dev.connected = False
    device = getattr(fid, "device", None)
    if device is not None:
        try:
            lib.util.dispose_resources(device)
        except Exception as err:  # unplugged: nothing left to release
            log.debug("%s: releasing the USB interface: %s", name, err)


class WasatchSpectrometer:
    """One opened Wasatch instrument (``spectrometer.Spectrometer``); build it with
    ``open_wasatch``.

    configured_laser_nm : ``laser_nm`` from the config (None: the EEPROM's, ``info.laser_nm``).
    laser_power_mw : the power set point applied [mW] (0 = none).
    min_laser_power_mw, max_laser_power_mw : the EEPROM's laser power range [mW].
    laser_watchdog_s : the armed watchdog [s] (XS), None without one.
    """

    def __init__(self, dev: Any, params: WasatchParams, lib: SimpleNamespace,
                 integration_time_s: float | None = None) -> None:  # fmt: skip
        self._dev = dev
        self._fid = dev.hardware
        self._lib = lib
        self._closed = False
        settings = dev.settings
        ee = settings.eeprom
        self._ee = ee
        self._xs = bool(settings.is_xs())
        self._name = f"wasatch {str(ee.model or '').strip()} {str(ee.serial_number or '').strip()}"
        self.configured_laser_nm = None if params.laser_nm is None else float(params.laser_nm)
        self.laser_power_mw = 0.0
        self.min_laser_power_mw = float(ee.min_laser_power_mW)
        self.max_laser_power_mw = float(ee.max_laser_power_mW)
        self.laser_watchdog_s: int | None = None
        try:
            self.info = self._read_info(settings)
            self._warn_json_override(settings)
            if self.info.has_laser:
                self._laser_off_checked("at connect")
            t = integration_time_s
            if t is None:
                t = max(int(ee.startup_integration_time_ms), 1) * 1e-3
                t = min(max(t, self.info.min_integration_s), self.info.max_integration_s)
            self.set_integration_time(t)
            if self.info.has_laser:
                # wasatch's connect-time "laser off" set the power to 100 % as a side effect
                # (set_laser_enable with no power set yet): apply the configured set point.
                self.set_laser_power_mw(params.laser_power_mw)
            if self.info.has_laser_watchdog:
                self._arm_watchdog(int(round(params.laser_watchdog_s)))
        except BaseException:
            try:
                self.close()
            except DriverError as err:  # the laser reads on: logged by close; the first error
                log.debug("%s: close after a failed open: %s", self._name, err)
            raise
        log.info("%s: connected (%d pixels, %.1f..%.1f nm, laser %s)", self._name,
                 self.info.pixels, self.info.wavelengths_nm.min(), self.info.wavelengths_nm.max(),
                 f"{self.info.laser_nm} nm" if self.info.has_laser else "none")  # fmt: skip

    # ------------------------------------------------------------------ helpers
    def _call(self, what: str, fn: Callable[[], _T]) -> _T:
        """Run a wasatch call; every failure (raised or flagged) becomes a DriverError."""
        if self._closed:
            raise DriverError(f"{self._name}: {what}: the instrument is closed")
        fid = self._fid
        if fid.shutdown_requested or not fid.connected:
            # Defect 5: in that state wasatch skips every command and reports success.
            raise DriverError(f"{self._name}: {what}: the instrument is disconnected "
                              "(a USB error earlier)")  # fmt: skip
        try:
            result = fn()
        except DriverError:
            raise
        except Exception as err:  # USBError (raise_exceptions), and wasatch's own bugs
            hint = " (unplugged?)" if getattr(err, "errno", None) == ENODEV else ""
            raise DriverError(f"{self._name}: {what} failed{hint}: {err}") from err
        if fid.shutdown_requested:
            raise DriverError(f"{self._name}: {what} failed: wasatch flagged a USB error")
        return result

    def _ok(self, response: Any, what: str, command: bool = False) -> Any:
        """The response if it says success (Defect 4: it is truthy either way). ``command``:
        a set_* call, for which data False means refused / not sent."""
        if response is None:
            raise DriverError(f"{self._name}: {what}: wasatch declined (no response)")
        if response.poison_pill or response.error_msg:
            raise DriverError(f"{self._name}: {what} failed: {response.error_msg or 'USB error'}")
        if command and response.data is False:
            raise DriverError(f"{self._name}: {what} failed (wasatch returned False)")
        return response

    def _read_info(self, settings: Any) -> SpectrometerInfo:
        ee = settings.eeprom
        pixels = int(settings.pixels())
        raw = settings.wavelengths
        wavelengths = np.asarray([] if raw is None else raw, dtype=np.float64)
        step = np.diff(wavelengths)
        # wasatch falls back to pixel indices (0, 1, 2, ...) as "wavelengths" when the EEPROM
        # calibration is missing or flat, or the detector has < 128 pixels.
        if (wavelengths.shape != (pixels,) or pixels < 2 or not np.all(np.isfinite(wavelengths))
                or np.any(wavelengths <= 0) or not (np.all(step > 0) or np.all(step < 0))
                or np.array_equal(wavelengths, np.arange(pixels, dtype=np.float64))):  # fmt: skip
            coeffs = settings.get_wavecal_coeffs()
            raise DriverError(f"{self._name}: no usable wavelength calibration in the EEPROM "
                              f"({pixels} pixels, coefficients {coeffs})")  # fmt: skip
        excitation = float(settings.excitation() or 0.0)
        laser_nm = excitation if excitation > 0 else None
        wavenumbers: np.ndarray | None = None
        if self.configured_laser_nm is not None:
            wavenumbers = raman_shift_cm1(wavelengths, self.configured_laser_nm)
        elif laser_nm is not None and settings.wavenumbers is not None:
            wavenumbers = np.asarray(settings.wavenumbers, dtype=np.float64)
            if wavenumbers.shape != (pixels,):
                wavenumbers = raman_shift_cm1(wavelengths, laser_nm)
        has_laser = bool(ee.has_laser)
        lo_ms = max(int(ee.min_integration_time_ms), 1)  # the FID sends whole ms, >= 1
        hi_ms = min(max(int(ee.max_integration_time_ms), lo_ms), MAX_INTEGRATION_MS)
        return SpectrometerInfo(
            driver=DRIVER,
            model=str(ee.model or "").strip(),
            serial=str(ee.serial_number or "").strip(),
            pixels=pixels,
            wavelengths_nm=wavelengths,
            wavenumbers_cm1=wavenumbers,
            laser_nm=laser_nm,
            has_laser=has_laser,
            has_laser_watchdog=has_laser and self._xs,
            min_integration_s=lo_ms * 1e-3,
            max_integration_s=hi_ms * 1e-3,
            saturation_counts=FULL_SCALE_COUNTS,
        )

    def _warn_json_override(self, settings: Any) -> None:
        # Defect 8: connect applied <serial>.json over the EEPROM if it found one.
        serial = self.info.serial
        for folder in (".", os.path.join(os.environ.get("HOME", "/"), "EnlightenSpectra",
                                         "config")):  # fmt: skip
            path = os.path.join(folder, f"{serial}.json")
            if serial and os.path.exists(path):
                log.warning("%s: wasatch applied %s over the EEPROM's settings", self._name,
                            os.path.abspath(path))  # fmt: skip
                return

    def _need_laser(self, what: str) -> None:
        if not self.info.has_laser:
            raise DriverError(f"{self._name}: {what}: the instrument has no laser of its own")

    def _has_feedback(self) -> bool:
        """The model can say whether its laser fires and where its interlock is."""
        return bool(self._ee.has_interlock_feedback) or self._xs

    def _latch(self) -> bool:
        """The laser enable latch (0xE2) as the device says it, bypassing wasatch's cache."""
        fid = self._fid
        # Defect 3: get_laser_enabled answers from a 10 ms cache that set_laser_enable fills
        # with the requested state; forget it so the device is asked.
        fid.settings.state.laser_enabled_last_refreshed = None
        response = self._ok(fid.get_laser_enabled(), "reading the laser state")
        if response.data is None:
            raise DriverError(f"{self._name}: reading the laser state: no answer")
        return bool(response.data)

    def _firing(self) -> bool:
        """IS_LASER_FIRING (0xFF/0x0D): light is coming out (models with feedback, XS)."""
        response = self._ok(self._fid.is_laser_firing(), "reading whether the laser fires")
        return bool(response.data)

    def _laser_state(self, what: str) -> bool:
        """Any sign of the laser being on: the latch (FX2) or firing (feedback / XS)."""
        on = False
        if not self._xs:  # XS: get_laser_enabled only echoes wasatch's own state
            on = self._call(what, self._latch)
        if self._has_feedback():
            on = self._call(what, self._firing) or on
        return on

    def _laser_off_checked(self, why: str) -> None:
        """SET_LASER_ENABLE(0) through wasatch, then read back: DriverError if it reads on."""
        what = f"switching the laser off ({why})"
        # Defect 3: its return value says nothing about the laser; the read-back below does.
        self._call(what, lambda: self._fid.set_laser_enable(False))
        if self._laser_state(f"checking the laser is off ({why})"):
            raise _LaserStillOn(f"{self._name}: the laser still reads ON after switching it off "
                              f"({why})")  # fmt: skip

    def _arm_watchdog(self, seconds: int) -> None:
        # wasatch's connect wrote the EEPROM's laser_watchdog_sec (often 0 = disabled).
        self._ok(self._call("arming the laser watchdog",
                            lambda: self._fid.set_laser_watchdog_sec(seconds)),
                 "arming the laser watchdog", command=True)  # fmt: skip
        armed = self._ok(self._call("reading the laser watchdog",
                                    self._fid.get_laser_watchdog_sec),
                         "reading the laser watchdog").data  # fmt: skip
        if armed != seconds:
            raise DriverError(f"{self._name}: laser watchdog reads {armed!r} s after arming "
                              f"{seconds} s")  # fmt: skip
        self.laser_watchdog_s = seconds

    # ------------------------------------------------------------------ Spectrometer
    def set_integration_time(self, seconds: float) -> None:
        """Apply the integration time [s] (within [min_integration_s, max_integration_s]);
        the instrument takes whole milliseconds (rounded)."""
        lo, hi = self.info.min_integration_s, self.info.max_integration_s
        ok = _is_number(seconds) and math.isfinite(seconds)
        ms = int(round(seconds * 1000.0)) if ok else 0
        if not (ok and round(lo * 1000) <= ms <= round(hi * 1000)):
            raise ValueError(
                f"integration_time_s: {seconds!r} s is outside the {self.info.model}'s "
                f"limits [{lo:g}, {hi:g}] s (whole milliseconds)"
            )
        # set_integration_time_ms returns None when it declines (IMX sensor stabilising).
        self._ok(self._call("setting the integration time",
                            lambda: self._fid.set_integration_time_ms(ms)),
                 "setting the integration time", command=True)  # fmt: skip
        self.integration_time_s = ms * 1e-3

    def read(self) -> RawReading:
        """One raw acquisition (ACQUIRE, then a bulk read of the pixels); blocks about the
        integration time (wasatch waits up to 2 x integration + 1 s per attempt, FX2)."""
        response = self._call("reading a spectrum", self._fid.get_line)
        # Defect 10: a failed bulk read comes back as an error response after 3 attempts.
        if response is None or response.poison_pill or response.error_msg:
            why = getattr(response, "error_msg", "") or "USB error"
            raise DriverError(f"{self._name}: reading a spectrum failed: {why}")
        if response.data is None:  # keep-alive: no detector, stabilising, external trigger
            raise DriverError(f"{self._name}: reading a spectrum: no spectrum (keep-alive)")
        counts = np.asarray(response.data, dtype=np.float64)
        if counts.shape != (self.info.pixels,):
            raise DriverError(f"{self._name}: reading a spectrum: {counts.shape} counts, "
                              f"expected {self.info.pixels}")  # fmt: skip
        laser_on = self.laser_enabled() if self.info.has_laser else None
        return RawReading(
            counts=counts,
            saturated=bool(np.any(counts >= self.info.saturation_counts)),
            temperature_c=self.temperature_c(),
            laser_on=laser_on,
        )

    def temperature_c(self) -> float | None:
        """Detector temperature [degC]; None for models without a detector TEC (wasatch reads
        the sensor, 0xD7, only on those; it caches it for 0.1 s)."""
        if not self._ee.has_cooling:
            return None
        response = self._call("reading the detector temperature",
                              self._fid.get_detector_temperature_degC)  # fmt: skip
        # Defect 4: it returns None (not a response) when the raw read gave nothing.
        data = self._ok(response, "reading the detector temperature").data
        if data is None or not math.isfinite(float(data)):
            raise DriverError(f"{self._name}: reading the detector temperature: no value")
        return float(data)

    def set_laser_power_mw(self, power_mw: float) -> None:
        """Set the laser power set point [mW] (does not switch the laser on; if it is on, the
        new power applies at once). 0 switches the laser off (checked) and leaves no set point.
        DriverError below the EEPROM's minimum power (wasatch would raise it) or without a
        power calibration; above the maximum it is clamped (logged)."""
        self._need_laser("setting the laser power")
        if not (_is_number(power_mw) and math.isfinite(power_mw) and power_mw >= 0):
            raise ValueError(f"laser_power_mw must be finite and >= 0 [mW], got {power_mw!r}")
        if power_mw == 0:
            # Defect 1: never through set_laser_power_perc(0) / set_laser_power_mW(0).
            self._laser_off_checked("power 0 mW")
            self.laser_power_mw = 0.0
            return
        ee = self._ee
        if not ee.has_laser_power_calibration():
            raise DriverError(f"{self._name}: setting the laser power: the EEPROM has no laser "
                              "power calibration (mW)")  # fmt: skip
        lo, hi = self.min_laser_power_mw, self.max_laser_power_mw
        if power_mw < lo:  # Defect 11: wasatch would silently raise it to the minimum
            raise DriverError(f"{self._name}: laser power {power_mw:g} mW is below the laser's "
                              f"minimum {lo:g} mW")  # fmt: skip
        if power_mw > hi:
            log.warning("%s: laser power %g mW clamped to the laser's maximum %g mW", self._name,
                        power_mw, hi)  # fmt: skip
            power_mw = hi
        perc = float(ee.laser_power_mW_to_percent(power_mw))
        period_us = 1000 if self._fid.settings.state.laser_power_high_resolution else 100
        if not (math.isfinite(perc) and (perc >= 100 or round(perc * period_us / 100.0) >= 1)):
            # Defect 1: a 0 us pulse width takes wasatch's NameError path.
            raise DriverError(f"{self._name}: laser power {power_mw:g} mW calibrates to "
                              f"{perc:.3g} %: too low to modulate")  # fmt: skip
        self._ok(self._call("setting the laser power",
                            lambda: self._fid.set_laser_power_mW(power_mw)),
                 "setting the laser power", command=True)  # fmt: skip
        self.laser_power_mw = float(power_mw)

    def set_laser_enabled(self, on: bool) -> None:
        """Switch the laser. On: refused (DriverError) while the power set point is 0 or the
        interlock reads open; confirmed by the enable latch on FX2 models (XS: emission starts
        after the firmware's warning delay; see ``read().laser_on``). Off: always read back;
        DriverError if it still reads on."""
        self._need_laser("switching the laser")
        if not on:
            self._laser_off_checked("on request")
            return
        if self.laser_power_mw <= 0:
            raise DriverError(f"{self._name}: laser power set point is 0 mW: set a power first")
        if self.interlock_closed() is False:
            # wasatch itself would latch the laser on: it would fire when the interlock closes.
            raise DriverError(f"{self._name}: the interlock is open: the laser stays off")
        self._ok(self._call("switching the laser on", lambda: self._fid.set_laser_enable(True)),
                 "switching the laser on", command=True)  # fmt: skip
        if not self._xs and not self._call("checking the laser is on", self._latch):
            # Defect 3: wasatch said yes whatever its read-back found.
            try:
                self._laser_off_checked("it did not switch on")
            except DriverError as err:
                raise DriverError(f"{self._name}: the laser did not switch on ({err})") from err
            raise DriverError(f"{self._name}: the laser did not switch on")
        log.warning("%s: laser enabled (%.4g mW)", self._name, self.laser_power_mw)

    def laser_enabled(self) -> bool:
        """Whether the instrument says its laser is on: is-firing where the model reports it
        (interlock feedback, XS), else the enable latch (0xE2). False without a laser."""
        if not self.info.has_laser:
            return False
        if self._has_feedback():
            return self._call("reading whether the laser fires", self._firing)
        return self._call("reading the laser state", self._latch)

    def interlock_closed(self) -> bool | None:
        """Whether the laser may fire (CAN_LASER_FIRE, 0xEF); None when the model cannot say
        (no interlock feedback: wasatch would answer True) or has no laser."""
        if not self.info.has_laser or not self._has_feedback():
            return None
        response = self._call("reading the interlock", self._fid.can_laser_fire)
        # Defect 4: a failed read becomes True ("may fire") in wasatch; _ok rejects it first.
        return bool(self._ok(response, "reading the interlock").data)

    def close(self) -> None:
        """Laser off (explicit, checked) BEFORE wasatch's disconnect (Defect 2: it may leave a
        lit laser on), then release the device. Idempotent; an unplugged device is logged, not
        raised. DriverError (after releasing) only when the laser still reads on."""
        if self._closed:
            return
        still_on: DriverError | None = None
        if self._ee.has_laser:
            try:
                self._laser_off_checked("at close")
            except _LaserStillOn as err:
                still_on = err
                log.error("%s", err)
            except DriverError as err:  # unplugged, or already disconnected
                log.warning("%s: laser off at close: %s", self._name, err)
        self._closed = True
        _release(self._lib, self._dev, self._name)
        if still_on is not None:
            raise still_on

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"<WasatchSpectrometer {self._name} ({state})>"
