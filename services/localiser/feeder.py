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

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from raspectloc_common.geometry import compose, inverse, wrap_angle
from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.mcl.lidar import LidarSweep
from raspectloc_common.messages import LidarScan, ProbeScan
from raspectloc_common.spectra import SpectralAxis, resample


def ns_to_s(ns: int | np.ndarray) -> float | np.ndarray:
    """Integer nanoseconds -> float seconds (``ns / 1e9``, see the module docstring)."""
    if isinstance(ns, np.ndarray):
        return ns.astype(np.int64) / 1e9
    return int(ns) / 1e9


def s_to_ns(t: float) -> int:
    """Float seconds -> integer nanoseconds, rounded to the nearest."""
    return round(float(t) * 1e9)


@dataclass(frozen=True)
class OdometryPolicy:
    """What the feeder accepts (see ``OdometryFeeder``); the defaults accept everything plausible
    for a ground robot and never reject a well-formed simulated stream."""

    max_speed_m_s: float = 5.0
    """A step faster than this (over at least 0.1 s) is a pose jump: rebased, not moved [m/s]."""
    max_yaw_rate_rad_s: float = 2 * math.pi
    """A step turning faster than this (over at least 0.1 s) is a pose jump [rad/s]."""
    max_future_s: float = 1.0
    """A stamp may run ahead of the local clock by at most this (plus max_time_rate) [s]."""
    max_time_rate: float = 10.0
    """Stamps may advance at most this many times faster than the local clock (sim speed-up)."""
    rebase_after: int = 25
    """This many consecutive, mutually consistent samples rejected for their stamps (a clock
    step) start a new time line; 0 = never."""
    max_abs_position_m: float = 1e6
    """A pose with |x| or |y| beyond this is implausible, rejected (a finite 1e308 would turn
    the particles' motion into inf and NaN) [m]."""
    max_abs_yaw_rad: float = 1e6
    """A yaw (not wrapped) beyond +-this is implausible, rejected: its sine and cosine are
    noise at 1e17 and beyond [rad]."""


_MIN_STEP_S = 0.1  # below it, the speed bound uses 0.1 s (stamps jitter, steps are tiny)
_SPIKE_WINDOW_S = 1.0  # samples back on the old line after a jump within this: a spike


class OdometryFeeder:
    """Odometry samples from the bus, fed to the engine in the offline runner's chunks.

    The offline runner (``experiment.run_scenario``) gives the engine, before each scan, every
    sample up to the scan's last reading plus the first sample after it. Feeding the same
    chunks matters for bit-exact equality: the engine unwraps yaw with a cumulative sum per
    chunk.

    Policy (``OdometryPolicy``), each outcome counted in ``counts``:

    - ``rejected_order``: stamp not newer than the newest accepted sample (duplicate, reordered,
      clock stepped back);
    - ``rejected_time_jump``: stamp further ahead of the newest than the local clock allows
      (``max_future_s + max_time_rate * elapsed``; only checked when ``arrival_s`` is given);
    - ``rejected_invalid``: NaN or infinite stamp or pose;
    - ``rejected_implausible``: a finite pose beyond ``max_abs_position_m`` /
      ``max_abs_yaw_rad`` (checked before the stamp: it never advances the newest stamp);
    - ``jumps``: a pose step beyond ``max_speed_m_s`` / ``max_yaw_rate_rad_s`` (odometry reset,
      wheel slip spike): accepted, but the odometry reference is rebased so the corrected pose
      does not move across the step (particles are not moved by it); later samples carry the
      same correction;
    - ``spikes``: within 1 s of a jump, a sample that jumps back onto the line of the last
      sample before it (outliers, such as injected or corrupted samples, even several alike):
      the correction since is undone, so the outliers cost no motion (their samples stay,
      corrected to no motion);
    - ``rebases``: ``rebase_after`` consecutive samples rejected for their stamps but
      consistent among themselves: the clock really stepped; a new time line starts
      (``rebased`` is set for the caller, which must then reset the engine's odometry buffer);
      a pose jump across the rebase (a restarted odometry source) is rebased as above.
    """

    def __init__(self, policy: OdometryPolicy | None = None) -> None:
        self.policy = policy or OdometryPolicy()
        self._stamps: list[float] = []
        self._poses: list[tuple[float, float, float]] = []
        self._newest = -np.inf
        self._newest_arrival: float | None = None
        self._newest_raw: np.ndarray | None = None
        self._newest_pose: tuple[float, float, float] | None = None
        self._offset: np.ndarray | None = None  # correction after a pose jump (odom frame)
        # (stamp, raw pose, correction) of the last sample before the latest jumps, if any
        self._spike: tuple[float, np.ndarray, np.ndarray | None] | None = None
        self._streak: list[float] = []  # stamps of consecutive time-rejected samples
        self._last_fed = -np.inf
        # The newest two accepted samples of the current time line (stamp, corrected pose):
        # what an extrapolation to a scan's last reading follows.
        self._recent: list[tuple[float, tuple[float, float, float]]] = []
        self.rebased = False
        self.counts = dict.fromkeys(
            ("received", "rejected_order", "rejected_time_jump", "rejected_invalid",
             "rejected_implausible", "jumps", "spikes", "rebases", "extrapolated",
             "superseded"), 0)  # fmt: skip

    @property
    def received(self) -> int:
        return self.counts["received"]

    @property
    def rejected(self) -> int:
        c = self.counts
        return sum(v for k, v in c.items() if k.startswith("rejected_"))

    @property
    def newest_stamp(self) -> float | None:
        """Stamp [s] of the newest accepted sample, None before any."""
        return None if self._newest_raw is None else self._newest

    def push(
        self, stamp_s: float, pose: tuple[float, float, float], arrival_s: float | None = None
    ) -> bool:
        """Queue one sample (stamp [s], pose (x, y, yaw) odom frame, local receipt time
        [monotonic s] if known); False if rejected (see the class docstring)."""
        raw = np.asarray(pose, dtype=np.float64)
        if not (math.isfinite(stamp_s) and raw.shape == (3,) and np.all(np.isfinite(raw))):
            self.counts["rejected_invalid"] += 1
            return False
        p = self.policy
        if np.any(np.abs(raw[:2]) > p.max_abs_position_m) or abs(raw[2]) > p.max_abs_yaw_rad:
            self.counts["rejected_implausible"] += 1
            return False
        dt = None if self._newest_raw is None else stamp_s - self._newest
        if self._newest_raw is not None and not self._stamp_ok(stamp_s, arrival_s):
            if not self._streak_rebases(stamp_s):
                return False
            dt = self._streak[-1] - self._streak[0]  # a restarted source may also jump
        if dt is not None and self._is_jump(dt, raw):
            self._jump(stamp_s, raw)
        self._streak.clear()
        corrected = raw if self._offset is None else compose(self._offset, raw)
        if self._offset is not None and not np.all(np.isfinite(corrected)):
            self.counts["rejected_invalid"] += 1
            return False
        self._accept(stamp_s, tuple(float(v) for v in corrected), raw, arrival_s)
        return True

    def _jump(self, stamp_s: float, raw: np.ndarray) -> None:
        """A pose jump to ``raw``: undo the jumps since the last trusted sample if ``raw`` is
        back on its line (within ``_SPIKE_WINDOW_S``), else rebase the correction."""
        spike = self._spike
        if spike is not None and stamp_s - spike[0] > _SPIKE_WINDOW_S:
            spike = self._spike = None
        if spike is not None and not self._is_jump(stamp_s - spike[0], raw, spike[1]):
            self.counts["spikes"] += 1
            self._offset, self._spike = spike[2], None
            return
        self.counts["jumps"] += 1
        if spike is None:
            self._spike = (self._newest, self._newest_raw, self._offset)
        self._offset = compose(self._newest_pose, inverse(raw))

    def latest_plausible(self, now: float | None) -> float | None:
        """The latest stamp [s] the source's clock can plausibly show at local time ``now``
        [monotonic s]: the newest stamp plus ``max_future_s`` plus ``max_time_rate`` times the
        local time since it arrived (None before any sample; no growth if times are unknown).
        The same bound rejects odometry time jumps and scans from the future."""
        if self._newest_raw is None:
            return None
        p = self.policy
        elapsed = 0.0
        if now is not None and self._newest_arrival is not None:
            elapsed = max(0.0, now - self._newest_arrival)
        return self._newest + p.max_future_s + p.max_time_rate * elapsed

    def _stamp_ok(self, stamp_s: float, arrival_s: float | None) -> bool:
        if not stamp_s > self._newest:
            self.counts["rejected_order"] += 1
            return False
        if arrival_s is None or self._newest_arrival is None:
            return True
        if stamp_s > self.latest_plausible(arrival_s):
            self.counts["rejected_time_jump"] += 1
            return False
        return True

    def _streak_rebases(self, stamp_s: float) -> bool:
        """Track consecutive time-rejected samples; True when they start a new time line."""
        if self._streak and not (0 < stamp_s - self._streak[-1] <= self.policy.max_future_s):
            self._streak.clear()
        self._streak.append(stamp_s)
        if not self.policy.rebase_after or len(self._streak) < self.policy.rebase_after:
            return False
        self.counts["rebases"] += 1
        self.rebased = True
        self._spike = None
        self._stamps.clear()
        self._poses.clear()
        self._recent.clear()
        self._last_fed = -np.inf
        return True

    def _is_jump(self, dt: float, raw: np.ndarray, ref: np.ndarray | None = None) -> bool:
        """Whether the step from ``ref`` (default: the newest raw pose) to ``raw`` in ``dt``
        [s] is faster than the policy allows."""
        dt = max(dt, _MIN_STEP_S)
        step = raw - (self._newest_raw if ref is None else ref)
        turn = abs(float(wrap_angle(step[2])))
        p = self.policy
        return bool(
            math.hypot(step[0], step[1]) > p.max_speed_m_s * dt or turn > p.max_yaw_rate_rad_s * dt
        )

    def _accept(self, stamp_s, pose, raw, arrival_s) -> None:
        self._stamps.append(stamp_s)
        self._poses.append(pose)
        self._recent = [*self._recent[-1:], (stamp_s, pose)]
        self._newest = stamp_s
        self._newest_arrival = arrival_s
        self._newest_raw = raw
        self._newest_pose = pose
        self.counts["received"] += 1

    def source_frame(self, pose: np.ndarray) -> np.ndarray:
        """``pose`` (the engine's odometry, continuous across jumps) in the odometry source's
        own frame as it reports poses now: what a localiser started afresh would see. After a
        jump (a restarted source) the two differ by the correction the feeder applies."""
        pose = np.asarray(pose, dtype=np.float64)
        return pose if self._offset is None else compose(inverse(self._offset), pose)

    @property
    def newest_pose(self) -> tuple[float, float, float] | None:
        """The newest accepted odometry pose (odom frame), fed or not; None before any."""
        return self._newest_pose

    @property
    def oldest_pending(self) -> float | None:
        """Stamp [s] of the oldest sample not yet fed to the engine, None if none."""
        return self._stamps[0] if self._stamps else None

    @property
    def pending(self) -> int:
        return len(self._stamps)

    def ready_for(self, t_end: float, exact: bool = True, extrapolate_s: float = 0.0) -> bool:
        """Whether a scan ending at ``t_end`` [s] can be processed.

        exact : wait for a sample newer than ``t_end`` (the offline runner's chunks, needed
        for bit-exact equality; costs one odometry period of latency); otherwise a sample at
        ``t_end`` itself is enough, or (``extrapolate_s`` > 0) a newest sample at most that
        much older than ``t_end`` with one before it, which ``feed`` then extrapolates.
        """
        if self._newest > t_end or (not exact and self._newest == t_end):
            return True
        return not exact and self._extrapolates_to(t_end, extrapolate_s)

    def _extrapolates_to(self, t_end: float, extrapolate_s: float) -> bool:
        return len(self._recent) == 2 and 0.0 < t_end - self._newest <= extrapolate_s

    def feed(self, engine: MaterialMcl, t_end: float, extrapolate_s: float = 0.0) -> int:
        """Give ``engine`` the samples up to ``t_end`` [s] plus the first one after it; with
        ``extrapolate_s`` and no sample at or after ``t_end`` yet (``ready_for``), every sample
        and then one at ``t_end`` itself, extrapolated from the newest two at their velocity
        (counted ``extrapolated``). A sample arriving later with a stamp not past that one is
        dropped (``superseded``): the engine's odometry must keep increasing.

        Returns the number of samples fed (0 when the last chunk already reached past t_end).
        """
        while self._stamps and self._stamps[0] <= self._last_fed:
            del self._stamps[0], self._poses[0]
            self.counts["superseded"] += 1
        fed = 0
        if self._last_fed <= t_end and self._stamps:
            k = int(np.searchsorted(np.asarray(self._stamps), t_end, side="right"))
            fed = min(k + 1, len(self._stamps))
            engine.add_odometry(np.asarray(self._stamps[:fed]), np.asarray(self._poses[:fed]))
            self._last_fed = self._stamps[fed - 1]
            del self._stamps[:fed], self._poses[:fed]
        if self._last_fed < t_end and self._extrapolates_to(t_end, extrapolate_s):
            (t0, p0), (t1, p1) = self._recent
            # Constant velocity over the last step; yaw along its short way round (the engine
            # unwraps yaw against the sample before, so the wrapped sum is enough).
            f = (t_end - t1) / (t1 - t0)
            turn = float(wrap_angle(p1[2] - p0[2]))
            pose = (p1[0] + f * (p1[0] - p0[0]), p1[1] + f * (p1[1] - p0[1]), p1[2] + f * turn)
            engine.add_odometry(np.array([t_end]), np.array([pose]))
            self._last_fed = t_end
            self.counts["extrapolated"] += 1
            fed += 1
        return fed


class ScanRing:
    """Drop-oldest buffer of (scan, receipt time [perf_counter s]); ``dropped`` counts losses.

    Holds probe scans, and lidar scans in a ring of their own.

    Thread-safe: Zenoh threads ``push``, the main loop ``get``s. The bus's RingSubscription
    does not keep the receipt time, which the receipt-to-pose latency needs.
    """

    def __init__(self, capacity: int) -> None:
        self._items: deque[tuple[ProbeScan | LidarScan, float]] = deque()
        self._capacity = capacity
        self._ready = threading.Condition()
        self.dropped = 0

    def push(self, msg: ProbeScan | LidarScan) -> None:
        """Add ``msg`` stamped now, dropping the oldest when full."""
        with self._ready:
            if len(self._items) >= self._capacity:
                self._items.popleft()
                self.dropped += 1
            self._items.append((msg, time.perf_counter()))
            self._ready.notify()

    def get(self, timeout: float) -> tuple[ProbeScan | LidarScan, float] | None:
        """The oldest (scan, receipt time); wait up to ``timeout`` s; None if none came."""
        with self._ready:
            if not self._ready.wait_for(lambda: bool(self._items), timeout):
                return None
            return self._items.popleft()


class ArrivalGaps:
    """Gaps between arrivals of one input stream (local monotonic clock), thread-safe.

    A gap is counted when the next message arrives, so an outage in progress shows in
    ``last_age_s`` (growing) and enters ``gap_max_s`` / ``gaps`` once the stream is back.
    """

    def __init__(self, threshold_s: float) -> None:
        self._threshold = threshold_s
        self._lock = threading.Lock()
        self._last: float | None = None
        self.gap_max_s = 0.0
        self.gaps = 0

    def note(self, now: float | None = None) -> None:
        """An arrival at ``now`` [time.monotonic s] (default: now)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self._last is not None:
                gap = now - self._last
                self.gap_max_s = max(self.gap_max_s, gap)
                self.gaps += gap > self._threshold
            self._last = now

    def summary(self, prefix: str, now: float | None = None) -> dict[str, float | int]:
        """``{prefix}_gap_max_s, {prefix}_gaps, last_{prefix}_age_s}`` (age -1.0: none yet)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            age = -1.0 if self._last is None else now - self._last
            return {f"{prefix}_gap_max_s": self.gap_max_s, f"{prefix}_gaps": self.gaps,
                    f"last_{prefix}_age_s": age}  # fmt: skip


# Value bounds of the scans' content (issue 17, tests/services/test_hostile.py). The message
# constructors guarantee finite values of the right shapes; these refuse finite values no
# instrument produces, which would overflow in the engine (a square of 1e308 is inf).
MAX_ABS_ANGLE_RAD = 1e3
"""|bearing| or |lidar angle| beyond this: refused (wrapped angles within it are accepted;
sine and cosine are exact to ~1e-13 there) [rad]."""
MAX_RANGE_M = 1e6
"""A probe or lidar range (or lidar range_max) beyond this: refused [m]."""
MAX_ABS_COUNTS = 1e15
"""|spectral count| beyond this: refused (detectors count to ~1e9; squares stay finite)."""
MAX_ABS_WAVENUMBER = 1e6
"""A spectral axis reaching beyond +-this [cm^-1] is refused (its bin widths overflow)."""
MAX_READINGS = 10_000
"""A probe scan of more readings than this is refused: each reading is cast for every particle,
so a 32 MiB scan of 800,000 readings would be 10^8 rays for one update (a probe rotation has
tens to hundreds)."""
MAX_BEAMS = 100_000
"""A lidar scan of more beams than this is refused (the engine subsamples; ROS lidars send
hundreds to a few thousand)."""


def scan_problem(msg: ProbeScan) -> str | None:
    """Why the content of a non-empty probe scan is refused (the suffix of its
    ``scans_rejected_*`` counter), None if it is plausible: ``readings`` (more than
    ``MAX_READINGS``), ``bearings``, ``ranges``, ``spectra`` (beyond the bounds above, or
    subnormal), ``axis`` (a spectral axis beyond ``MAX_ABS_WAVENUMBER``)."""
    if msg.n_readings > MAX_READINGS:
        return "readings"
    if np.any(np.abs(msg.bearings) > MAX_ABS_ANGLE_RAD):
        return "bearings"
    if np.any(msg.ranges > MAX_RANGE_M):  # NaN (no range) compares False
        return "ranges"
    spectra = msg.spectra
    if spectra.size:
        # The largest |count| from the minimum and the maximum: two passes without the float64
        # copy and its |x| (0.23 -> 0.03 ms for a 361 x 512 scan of uint16 counts;
        # benchmarks/reports/2026-12-18-hot-paths-messages.md).
        if max(-float(spectra.min()), float(spectra.max())) > MAX_ABS_COUNTS:
            return "spectra"
        # Subnormal counts (below the smallest normal double, 2.2e-308): the preprocessor's
        # normalising sum of them underflows and turns the spectrum into inf. Only float64
        # holds them: integers and float32's nonzero values are larger.
        if spectra.dtype.kind == "f" and spectra.dtype.itemsize >= 8:
            magnitude = np.abs(spectra)
            if bool(((magnitude > 0) & (magnitude < np.finfo(np.float64).tiny)).any()):
                return "spectra"
    if max(abs(msg.axis.min), abs(msg.axis.max)) > MAX_ABS_WAVENUMBER:
        return "axis"
    return None


def lidar_problem(msg: LidarScan) -> str | None:
    """Why a lidar scan's content is refused (the suffix of its ``lidar_rejected_*`` counter),
    None if plausible: ``empty`` (no beams), ``beams`` (more than ``MAX_BEAMS``), ``angles``,
    ``ranges`` (a range or range_max beyond ``MAX_RANGE_M``)."""
    if msg.n_beams == 0:
        return "empty"
    if msg.n_beams > MAX_BEAMS:
        return "beams"
    if np.any(np.abs(msg.angles) > MAX_ABS_ANGLE_RAD):
        return "angles"
    if msg.range_max > MAX_RANGE_M or np.any(msg.ranges > MAX_RANGE_M):
        return "ranges"
    return None


def set_pose_problem(pose: np.ndarray, sigma: np.ndarray, extent_m: float) -> str | None:
    """Why a requested initial pose (x, y, yaw) [m, m, rad] with ``sigma`` (3,) is refused, None
    if usable: a yaw beyond ``MAX_ABS_ANGLE_RAD``, a position sigma beyond ``extent_m`` (the
    map's diagonal: particles far outside it say nothing), a yaw sigma beyond
    ``MAX_ABS_ANGLE_RAD``. (Whether the pose lies on the map is the service's check.)"""
    if abs(float(pose[2])) > MAX_ABS_ANGLE_RAD:
        return f"yaw {float(pose[2]):.3g} rad is beyond +-{MAX_ABS_ANGLE_RAD:g}"
    if np.any(sigma[:2] > extent_m) or sigma[2] > MAX_ABS_ANGLE_RAD:
        return (f"sigma {np.asarray(sigma).tolist()} exceeds the map's extent ({extent_m:.1f} m)"
                f" or {MAX_ABS_ANGLE_RAD:g} rad")  # fmt: skip
    return None


def engine_scan(msg: ProbeScan, axis: SpectralAxis) -> Scan:
    """The engine's ``Scan`` of ``msg``: stamps in seconds, spectra on the map's ``axis``.

    Spectra on another axis are resampled linearly (bins outside the probe's axis read 0).
    A scan with ``laser_power_mw == 0`` is a laser-off scan: its readings carry no material
    evidence (their ranges still count); so do readings the driver flags (``valid`` False).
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
        laser_on=msg.laser_power_mw > 0,
        valid=None if msg.valid is None else np.asarray(msg.valid, dtype=bool),
    )


def engine_lidar(msg: LidarScan) -> LidarSweep:
    """The engine's ``LidarSweep`` of ``msg``: the header's stamp in seconds, the beams as they
    are (a range outside [range_min, range_max] is no return, as in ROS; the engine applies it).
    The message's ``mount`` is not used: the filter's ``lidar_mount`` is (see the service)."""
    return LidarSweep(
        stamp=ns_to_s(msg.header.stamp_ns),
        angles=np.asarray(msg.angles, dtype=np.float64),
        ranges=np.asarray(msg.ranges, dtype=np.float64),
        range_min=float(msg.range_min),
        range_max=float(msg.range_max),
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
