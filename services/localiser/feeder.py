"""Bus data to engine input: stamps, odometry chunks, scans and latency figures.

No Zenoh here: the service's main loop owns these objects and calls them from one thread.

Stamps. The bus carries integer nanoseconds; the engine takes float seconds. ``ns_to_s``
divides by 1e9 (correctly rounded) instead of multiplying by 1e-9: a stamp t that is the
nearest double to a whole number of nanoseconds (for example k * 0.02 s) survives
``s_to_ns`` then ``ns_to_s`` unchanged, which the offline == distributed equality needs
(measured on the hotel scenario: division returns 100 % of the stamps bit for bit,
multiplication 64 %).
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.messages import ProbeScan
from raspectloc_common.spectra import SpectralAxis, resample


def ns_to_s(ns: int | np.ndarray) -> float | np.ndarray:
    """Integer nanoseconds -> float seconds (``ns / 1e9``, see the module docstring)."""
    if isinstance(ns, np.ndarray):
        return ns.astype(np.int64) / 1e9
    return int(ns) / 1e9


def s_to_ns(t: float) -> int:
    """Float seconds -> integer nanoseconds, rounded to the nearest."""
    return round(float(t) * 1e9)


class OdometryFeeder:
    """Odometry samples from the bus, fed to the engine in the offline runner's chunks.

    The offline runner (``experiment.run_scenario``) gives the engine, before each scan, every
    sample up to the scan's last reading plus the first sample after it. Feeding the same
    chunks matters for bit-exact equality: the engine unwraps yaw with a cumulative sum per
    chunk. A sample not newer than the last accepted one is rejected and counted.
    """

    def __init__(self) -> None:
        self._stamps: list[float] = []
        self._poses: list[tuple[float, float, float]] = []
        self._newest = -np.inf
        self._newest_pose: tuple[float, float, float] | None = None
        self._last_fed = -np.inf
        self.received = 0
        self.rejected = 0

    def push(self, stamp_s: float, pose: tuple[float, float, float]) -> bool:
        """Queue one sample (stamp [s], pose (x, y, yaw) odom frame); False if rejected."""
        if not stamp_s > self._newest:
            self.rejected += 1
            return False
        self._stamps.append(stamp_s)
        self._poses.append(pose)
        self._newest = stamp_s
        self._newest_pose = pose
        self.received += 1
        return True

    @property
    def newest_pose(self) -> tuple[float, float, float] | None:
        """The newest accepted odometry pose (odom frame), fed or not; None before any."""
        return self._newest_pose

    @property
    def pending(self) -> int:
        return len(self._stamps)

    def ready_for(self, t_end: float, exact: bool = True) -> bool:
        """Whether a scan ending at ``t_end`` [s] can be processed.

        exact : wait for a sample newer than ``t_end`` (the offline runner's chunks, needed
        for bit-exact equality; costs one odometry period of latency); otherwise a sample at
        ``t_end`` itself is enough.
        """
        return self._newest > t_end or (not exact and self._newest == t_end)

    def feed(self, engine: MaterialMcl, t_end: float) -> int:
        """Give ``engine`` the samples up to ``t_end`` [s] plus the first one after it.

        Returns the number of samples fed (0 when the last chunk already reached past t_end).
        """
        if self._last_fed > t_end or not self._stamps:
            return 0
        k = int(np.searchsorted(np.asarray(self._stamps), t_end, side="right"))
        upto = min(k + 1, len(self._stamps))
        engine.add_odometry(np.asarray(self._stamps[:upto]), np.asarray(self._poses[:upto]))
        self._last_fed = self._stamps[upto - 1]
        del self._stamps[:upto], self._poses[:upto]
        return upto


class ScanRing:
    """Drop-oldest buffer of (scan, receipt time [perf_counter s]); ``dropped`` counts losses.

    Thread-safe: Zenoh threads ``push``, the main loop ``get``s. The bus's RingSubscription
    does not keep the receipt time, which the receipt-to-pose latency needs.
    """

    def __init__(self, capacity: int) -> None:
        self._items: deque[tuple[ProbeScan, float]] = deque()
        self._capacity = capacity
        self._ready = threading.Condition()
        self.dropped = 0

    def push(self, msg: ProbeScan) -> None:
        """Add ``msg`` stamped now, dropping the oldest when full."""
        with self._ready:
            if len(self._items) >= self._capacity:
                self._items.popleft()
                self.dropped += 1
            self._items.append((msg, time.perf_counter()))
            self._ready.notify()

    def get(self, timeout: float) -> tuple[ProbeScan, float] | None:
        """The oldest (scan, receipt time); wait up to ``timeout`` s; None if none came."""
        with self._ready:
            if not self._ready.wait_for(lambda: bool(self._items), timeout):
                return None
            return self._items.popleft()


def engine_scan(msg: ProbeScan, axis: SpectralAxis) -> Scan:
    """The engine's ``Scan`` of ``msg``: stamps in seconds, spectra on the map's ``axis``.

    Spectra on another axis are resampled linearly (bins outside the probe's axis read 0).
    """
    counts = np.asarray(msg.spectra, dtype=np.float64)
    if not msg.axis.same_as(axis):
        counts = resample(counts, msg.axis, axis, fill=0.0)
    return Scan(
        stamps=ns_to_s(msg.stamps_ns),
        bearings=np.asarray(msg.bearings, dtype=np.float64),
        ranges=np.asarray(msg.ranges, dtype=np.float64),
        counts=counts,
        has_spectrum=np.asarray(msg.has_spectrum, dtype=bool),
    )


class LatencyWindow:
    """The last ``size`` latencies [s] with percentiles."""

    def __init__(self, size: int = 1000) -> None:
        self._values: deque[float] = deque(maxlen=size)
        self.count = 0

    def add(self, seconds: float) -> None:
        self._values.append(float(seconds))
        self.count += 1

    def summary(self, prefix: str) -> dict[str, float | int]:
        """``{prefix}_p50_s, _p99_s, _max_s, _last_s, _count}`` (only the count when empty)."""
        out: dict[str, float | int] = {f"{prefix}_count": self.count}
        if self._values:
            v = np.asarray(self._values)
            out[f"{prefix}_p50_s"] = float(np.percentile(v, 50))
            out[f"{prefix}_p99_s"] = float(np.percentile(v, 99))
            out[f"{prefix}_max_s"] = float(v.max())
            out[f"{prefix}_last_s"] = float(v[-1])
        return out
