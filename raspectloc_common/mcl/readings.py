"""Matched probe readings and the bounded buffer that keeps them between filter updates.

A probe scan's readings are matched against the library once (``Readings``: what the sensor
models need of each reading, without the spectra); their poses are not fixed until an update,
when each reading is placed by its own stamp from odometry relative to the update's reference.
So readings of scans that the update gate skips can wait in ``ReadingsBuffer`` and join the
next update (``FilterParams.accumulate_readings``): no reading is wasted, and because tempering
is per reading (``reading_temperature``) more readings simply add their evidence.

Memory: (6 + M) * 8 bytes per reading (M library spectra), about 0.2 MB for 2,000 readings of a
15-material library; the raw spectra are not kept.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Readings:
    """R matched readings. stamps (R,) [s]; bearings (R,) [rad, robot frame]; ranges (R,) [m],
    NaN where none; has_spectrum (R,) bool; likelihood (R, M) library likelihoods; evidence
    (R,) bool, whether the reading carries material evidence (see ``Observation``)."""

    stamps: np.ndarray
    bearings: np.ndarray
    ranges: np.ndarray
    has_spectrum: np.ndarray
    likelihood: np.ndarray
    evidence: np.ndarray

    def __len__(self) -> int:
        return int(self.stamps.size)

    def select(self, keep: np.ndarray | slice) -> Readings:
        """The readings at ``keep`` (a mask, indices or slice)."""
        return Readings(*(getattr(self, f)[keep] for f in _FIELDS))

    @staticmethod
    def concatenate(parts: list[Readings]) -> Readings:
        """The readings of ``parts`` in order (at least one part)."""
        if len(parts) == 1:
            return parts[0]
        return Readings(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))


_FIELDS = ("stamps", "bearings", "ranges", "has_spectrum", "likelihood", "evidence")


class ReadingsBuffer:
    """Readings waiting for the next update, oldest first, bounded in count and age.

    ``add`` appends a scan's readings and then drops, oldest first, readings beyond
    ``max_readings`` (``dropped_count``) and readings older than ``max_age_s`` before the newest
    (``dropped_age``); ``len`` never exceeds ``max_readings`` after an ``add``. ``take`` empties
    the buffer and returns what it held. ``counters`` (the filter reports them):
    ``readings_buffered``, ``readings_dropped_buffer`` (the count bound),
    ``readings_dropped_age``, ``readings_dropped_odometry`` (no odometry for them at ``take``),
    ``readings_accumulated`` (handed to an update).
    """

    def __init__(self, max_readings: int, max_age_s: float):
        if max_readings < 1 or not max_age_s > 0:
            raise ValueError(
                f"max_readings >= 1 and max_age_s > 0: got {max_readings}, {max_age_s}"
            )
        self.max_readings = int(max_readings)
        self.max_age_s = float(max_age_s)
        self._parts: deque[Readings] = deque()
        self._count = 0
        self.counters: Counter[str] = Counter()

    def __len__(self) -> int:
        return self._count

    @property
    def oldest_stamp(self) -> float | None:
        return float(self._parts[0].stamps.min()) if self._parts else None

    @property
    def dropped_count(self) -> int:
        return self.counters["readings_dropped_buffer"]

    @property
    def dropped_age(self) -> int:
        return self.counters["readings_dropped_age"]

    def add(self, readings: Readings) -> None:
        """Append ``readings`` (newer than what is held), then apply the bounds."""
        if len(readings) == 0:
            return
        self.counters["readings_buffered"] += len(readings)
        self._parts.append(readings)
        self._count += len(readings)
        self._drop_older_than(float(readings.stamps.max()) - self.max_age_s)
        excess = self._count - self.max_readings
        while excess > 0:
            head = self._parts[0]
            if len(head) <= excess:
                self._parts.popleft()
                removed = len(head)
            else:
                self._parts[0] = head.select(slice(excess, None))
                removed = excess
            self._count -= removed
            self.counters["readings_dropped_buffer"] += removed
            excess -= removed

    def take(
        self, newest_stamp: float | None = None, span: tuple[float, float] | None = None
    ) -> list[Readings]:
        """Empty the buffer; with ``newest_stamp``, first drop readings too old for it; with
        ``span`` (the odometry's (oldest, newest) stamps), keep only readings within it."""
        if newest_stamp is not None:
            self._drop_older_than(newest_stamp - self.max_age_s)
        parts = list(self._parts)
        self.clear()
        if span is not None:
            covered = [(p.stamps >= span[0]) & (p.stamps <= span[1]) for p in parts]
            self.counters["readings_dropped_odometry"] += sum(int(np.sum(~c)) for c in covered)
            parts = [
                p if c.all() else p.select(c)
                for p, c in zip(parts, covered, strict=True)
                if c.any()
            ]
        self.counters["readings_accumulated"] += sum(len(p) for p in parts)
        return parts

    def clear(self) -> None:
        self._parts.clear()
        self._count = 0

    def _drop_older_than(self, cutoff: float) -> None:
        while self._parts:
            head = self._parts[0]
            old = head.stamps < cutoff
            if not old.any():
                return
            n_old = int(old.sum())
            if n_old == len(head):
                self._parts.popleft()
            else:
                self._parts[0] = head.select(~old)
            self._count -= n_old
            self.counters["readings_dropped_age"] += n_old
