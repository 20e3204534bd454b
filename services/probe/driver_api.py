"""What a probe driver is: the Protocol every driver satisfies and the types it exchanges.

The probe service takes ``ScanChunk``s from a ``ProbeDriver`` (one whole scan per rotation, or
one reading at a time, each already a ``ProbeScan``) and only numbers and publishes them.
Drivers live in their own modules (``sim_driver``, ``serial_driver``) and are chosen by name
from ``drivers.DRIVERS``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from raspectloc_common.errors import DriverError
from raspectloc_common.messages import ProbeScan
from raspectloc_common.spectra import SpectralAxis


def to_ns(seconds: Any) -> np.ndarray:
    """Stamps [s] -> int64 [ns] by rounding to nearest (the bus's time unit)."""
    return np.rint(np.asarray(seconds, dtype=np.float64) * 1e9).astype(np.int64)


def configured_axis(axis_map: str, axis: tuple[float, float, int] | None) -> SpectralAxis | None:
    """The axis a driver resamples onto: ``axis_map``'s (a map folder), else ``axis`` [start
    cm^-1, stop cm^-1, n], else None (the instrument's own)."""
    if axis_map:
        from raspectloc_common.material_map import MaterialMap

        return MaterialMap.load(axis_map).axis
    if axis is not None:
        return SpectralAxis.linear(axis[0], axis[1], int(axis[2]))
    return None


@dataclass(frozen=True)
class InstrumentAxis:
    """An instrument's pixels ordered by Raman shift, and the axis readings are resampled to.

    order : (pixels,) pixel indices in increasing Raman shift; native : the shifts in that
    order; target : the configured axis (or native).
    """

    order: np.ndarray
    native: SpectralAxis
    target: SpectralAxis

    @classmethod
    def of(cls, shift_cm1: Any, target: SpectralAxis | None, who: str) -> InstrumentAxis:
        """From each pixel's Raman shift; DriverError (naming ``who``) when the shifts are not
        monotonic or ``target`` lies outside them (by more than one pixel)."""
        shift = np.asarray(shift_cm1, dtype=np.float64)
        order = np.argsort(shift)
        if np.any(np.diff(shift[order]) <= 0):
            raise DriverError(f"{who}: calibration gives a non-monotonic Raman shift")
        native = SpectralAxis(shift[order])
        target = target or native
        tol = float(np.max(np.diff(native.wavenumbers)))
        if target.min < native.min - tol or target.max > native.max + tol:
            raise DriverError(
                f"axis {target.min:g}..{target.max:g} cm^-1 lies outside the instrument's "
                f"{native.min:g}..{native.max:g} cm^-1"
            )
        return cls(order, native, target)


@dataclass(frozen=True)
class ProbeSettings:
    """Acquisition settings: integration_time_s [s] > 0, laser_power_mw [mW] >= 0 (0 = off)."""

    integration_time_s: float
    laser_power_mw: float


@dataclass(frozen=True)
class ScanChunk:
    """Readings ``first_reading .. first_reading + n - 1`` of scan ``scan_index``.

    readings_per_scan : R, readings in a whole scan. scan : the readings as a ProbeScan whose
    header stamp is its last reading's stamp (seq is left 0 for the service to set).
    """

    scan_index: int
    first_reading: int
    readings_per_scan: int
    scan: ProbeScan

    @property
    def completes_scan(self) -> bool:
        return self.first_reading + self.scan.n_readings == self.readings_per_scan


class ProbeDriver(Protocol):
    """What the probe service needs from an instrument (simulated or real)."""

    probe_id: str
    """Instrument name, copied into every ProbeScan."""

    def settings(self) -> ProbeSettings:
        """Current acquisition settings."""
        ...

    def configure(
        self, integration_time_s: float | None = None, laser_power_mw: float | None = None
    ) -> ProbeSettings:
        """Apply the given settings (None = unchanged) to later scans; return the settings.

        Raises ValueError naming the field for a value the instrument cannot take. Thread
        safe: called from a Zenoh thread while ``read`` runs.
        """
        ...

    def read(self, timeout_s: float) -> ScanChunk | None:
        """The next chunk of readings, or None if none is ready within ``timeout_s`` [s]."""
        ...

    @property
    def finished(self) -> bool:
        """True when no more readings will come (end of a simulated route)."""
        ...

    @property
    def up(self) -> bool:
        """Whether the instrument is connected and answering; the service's health token
        follows it."""
        ...

    def close(self) -> None:
        """Release the instrument; ``read`` returns None afterwards."""
        ...


class SimClock:
    """The latest simulation time [ns] seen on ``sim/clock``; thread safe, never goes back."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._now_ns = -1
        self._closed = False

    @property
    def now_ns(self) -> int:
        """Latest time [ns]; -1 before the first tick."""
        with self._cond:
            return self._now_ns

    def advance(self, t_ns: int) -> None:
        """Move the clock to ``t_ns`` if it is later (older or repeated ticks are ignored)."""
        with self._cond:
            if t_ns > self._now_ns:
                self._now_ns = int(t_ns)
                self._cond.notify_all()

    def wait_until(self, t_ns: int, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] for the clock to reach ``t_ns``; True if it has."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._closed or self._now_ns >= t_ns, timeout_s
            ) and (self._now_ns >= t_ns)

    def close(self) -> None:
        """Wake every waiter (they return False unless the time was reached)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


@dataclass(frozen=True)
class DriverContext:
    """What the service gives a driver: the sim clock and the publish granularity."""

    clock: SimClock
    per_reading: bool = False


@dataclass(frozen=True)
class DriverSpec:
    """One entry of ``DRIVERS``: its parameter class, a factory and a one-line summary."""

    params: type
    build: Callable[[Any, DriverContext], ProbeDriver]
    summary: str
    uses_sim_clock: bool = False
    """The service subscribes ``sim/clock`` and feeds the context's SimClock."""
