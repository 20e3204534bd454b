"""What a USB spectrometer backend is: the Protocol the vendor modules satisfy.

A backend (``wasatch_backend``, ``seabreeze_backend``) is a thin layer over the vendor's own
Python library: it opens one device, says what it is (``SpectrometerInfo``), takes one
acquisition at a time (``read``), and, where the instrument has an integrated laser (Wasatch),
switches it. Everything above it (the acquisition thread and its time-outs, dark frames, the
Raman-shift axis and its resampling, pointing, laser safety, publishing) is the spectrometer
driver's, the same for every backend.

Threading: a backend object is used from ONE thread only (the driver's acquisition thread):
the vendors' libraries do no locking (seabreeze) or keep state per call (wasatch). A backend
call may block (USB); the caller enforces time-outs.

Errors: every failure is a ``DriverError`` (``raspectloc_common.errors``) with a message naming
the device (model and serial) and what failed; the vendor's exception, if any, is chained.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["DeviceEntry", "RawReading", "Spectrometer", "SpectrometerInfo", "pixel_shifts",
           "raman_shift_cm1"]  # fmt: skip


def raman_shift_cm1(wavelengths_nm: np.ndarray, laser_nm: float) -> np.ndarray:
    """Raman shift [cm^-1] of each pixel: 1e7 / laser_nm - 1e7 / wavelength_nm."""
    wl = np.asarray(wavelengths_nm, dtype=np.float64)
    return 1e7 / float(laser_nm) - 1e7 / wl


def pixel_shifts(spec: Spectrometer, laser_nm: float | None = None
                 ) -> tuple[np.ndarray | None, float | None]:  # fmt: skip
    """(Raman shift of each pixel [cm^-1], the laser wavelength [nm]) of an opened instrument.

    The instrument's own wavenumbers unless ``laser_nm`` is given; otherwise its wavelengths at
    ``laser_nm``, else the backend's configured wavelength (Ocean: its device section), else the
    instrument's own (Wasatch EEPROM). (None, None) when no wavelength is known.
    """
    info = spec.info
    nm = laser_nm or getattr(spec, "configured_laser_nm", None) or info.laser_nm
    if info.wavenumbers_cm1 is not None and laser_nm is None:
        return np.asarray(info.wavenumbers_cm1, dtype=np.float64), nm
    if nm is None:
        return None, None
    return raman_shift_cm1(info.wavelengths_nm, nm), nm


@dataclass(frozen=True)
class DeviceEntry:
    """One instrument found on the bus (``list_devices``), before opening it."""

    driver: str
    """Backend name: 'wasatch' or 'seabreeze'."""
    model: str
    serial: str
    """Serial number ('' when it cannot be read without opening the device)."""
    address: str = ""
    """Where it is (USB bus/address, or the vendor's device id string)."""


@dataclass(frozen=True)
class SpectrometerInfo:
    """What an opened instrument is, from its own calibration (EEPROM)."""

    driver: str
    """Backend name: 'wasatch' or 'seabreeze'."""
    model: str
    serial: str
    pixels: int
    wavelengths_nm: np.ndarray
    """Per pixel, from the instrument's wavelength calibration (shape (pixels,))."""
    wavenumbers_cm1: np.ndarray | None = None
    """Per pixel Raman shift when the instrument has it (Wasatch: EEPROM + its laser); None:
    compute it from wavelengths_nm and the configured laser wavelength (raman_shift_cm1)."""
    laser_nm: float | None = None
    """The instrument's own excitation wavelength (Wasatch EEPROM); None: not known to it."""
    has_laser: bool = False
    """A laser the backend switches (set_laser_*); False: the laser is separate (Ocean)."""
    has_laser_watchdog: bool = False
    """The instrument switches its laser off by itself when not fed (Wasatch XS models)."""
    min_integration_s: float = 1e-3
    max_integration_s: float = 10.0
    saturation_counts: float = 65535.0
    """A pixel at or above this is saturated (the detector's full scale)."""


@dataclass(frozen=True)
class RawReading:
    """One acquisition as the instrument returned it."""

    counts: np.ndarray
    """Per pixel, float64, not dark-subtracted (shape (pixels,))."""
    saturated: bool
    """A pixel reached ``saturation_counts``."""
    temperature_c: float | None = None
    """Detector temperature during the read, where the instrument reports it."""
    laser_on: bool | None = None
    """Whether the instrument says its laser was firing (integrated lasers only)."""


class Spectrometer(Protocol):
    """An opened instrument (see the module docstring)."""

    info: SpectrometerInfo

    def set_integration_time(self, seconds: float) -> None:
        """Apply the integration time [s] to the next reads (within the info's limits)."""
        ...

    def read(self) -> RawReading:
        """Take one acquisition (blocks about the integration time)."""
        ...

    def temperature_c(self) -> float | None:
        """Detector temperature now [degC], None when the instrument has no sensor."""
        ...

    def set_laser_power_mw(self, power_mw: float) -> None:
        """Set the laser's power set point [mW] (does not switch it on). Only with has_laser."""
        ...

    def set_laser_enabled(self, on: bool) -> None:
        """Switch the integrated laser; after switching off, read back that it is off (raise
        DriverError otherwise). Only with has_laser."""
        ...

    def laser_enabled(self) -> bool:
        """Whether the instrument says its laser is firing (read from the device)."""
        ...

    def interlock_closed(self) -> bool | None:
        """Whether the laser may fire (interlock closed); None when the instrument cannot say."""
        ...

    def close(self) -> None:
        """Switch the laser off (checked) if it has one, then release the device. Idempotent;
        never raises for an already unplugged device (logs instead)."""
        ...
