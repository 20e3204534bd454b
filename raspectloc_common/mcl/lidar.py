"""Lidar scans as the filter's range input.

The engine keeps the last few lidar scans (``LidarQueue``) and, at each filter update, uses the
newest one taken at or before the update's reference stamp and at most ``lidar_max_age_s``
before it; each scan is used at most once (a scan between two updates is evidence once), and it
and every older scan are then dropped. The choice depends only on the stamps, so an offline run
that hands over only the scans it needs and a service that hands over every scan pick the same.

Geometry. The scan is placed at its own stamp: the robot's motion from the reference stamp to
the scan's (odometry, interpolated) composed with ``lidar_mount`` gives the sensor's offset from
the particle; beam k leaves p ⊕ offset along yaw(p ⊕ offset) + angle_k (sensor frame, as in
``LidarScan``). ``lidar_beams`` beams are taken evenly over the scan (nav2's max_beams), and
ranges outside [range_min, min(range_max, lidar_max_range)) become no return (NaN).
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from raspectloc_common.geometry import relative
from raspectloc_common.mcl.observation import Observation, sensor_offsets
from raspectloc_common.mcl.odometry_buffer import OdometryBuffer

QUEUE_CAPACITY = 32
"""Lidar scans kept waiting for an update (3.2 s at 10 Hz); the oldest is dropped beyond it."""


@dataclass(frozen=True)
class LidarSweep:
    """One lidar scan as the engine takes it: stamp [s] (the whole scan at once); angles (B,)
    [rad, sensor frame]; ranges (B,) [m], NaN = no return; range_min, range_max [m]."""

    stamp: float
    angles: np.ndarray
    ranges: np.ndarray
    range_min: float = 0.0
    range_max: float = np.inf

    def __post_init__(self) -> None:
        angles = np.asarray(self.angles, dtype=np.float64)
        ranges = np.asarray(self.ranges, dtype=np.float64)
        if angles.ndim != 1 or ranges.shape != angles.shape or angles.size == 0:
            raise ValueError(
                f"angles and ranges: expected equal shapes (B,), B > 0, got {angles.shape}, {ranges.shape}"
            )
        if not (np.isfinite(self.stamp) and np.all(np.isfinite(angles))):
            raise ValueError("stamp and angles: must be finite")
        object.__setattr__(self, "angles", angles)
        object.__setattr__(self, "ranges", ranges)


def subsample(beams: int, wanted: int) -> np.ndarray:
    """Indices of ``wanted`` beams spread evenly over ``beams`` (all when wanted >= beams)."""
    if wanted >= beams:
        return np.arange(beams)
    return (np.arange(wanted) * beams) // wanted


class LidarQueue:
    """The lidar scans not yet used (see the module docstring); ``counters``: ``lidar_scans``
    (added), ``lidar_scans_used``, ``lidar_scans_unused`` (dropped older than a used one, or
    beyond the capacity), ``lidar_scans_outside_odometry`` (chosen, but not covered)."""

    def __init__(self, beams: int, max_range: float, max_age_s: float, mount: tuple) -> None:
        self.beams = int(beams)
        self.max_range = float(max_range)
        self.max_age_s = float(max_age_s)
        self.mount = np.asarray(mount, dtype=np.float64)
        self._scans: deque[LidarSweep] = deque()
        self.counters: Counter[str] = Counter()

    def __len__(self) -> int:
        return len(self._scans)

    def add(self, sweep: LidarSweep) -> None:
        """Queue ``sweep``; scans arrive in stamp order (an older one than the newest is dropped)."""
        self.counters["lidar_scans"] += 1
        if self._scans and sweep.stamp <= self._scans[-1].stamp:
            self.counters["lidar_scans_unused"] += 1
            return
        self._scans.append(sweep)
        if len(self._scans) > QUEUE_CAPACITY:
            self._scans.popleft()
            self.counters["lidar_scans_unused"] += 1

    def clear(self) -> None:
        self.counters["lidar_scans_unused"] += len(self._scans)
        self._scans.clear()

    def take(
        self, ref_stamp: float, odom_ref: np.ndarray, odometry: OdometryBuffer
    ) -> Observation | None:
        """The range observation of the scan for an update at ``ref_stamp`` (odometry pose
        ``odom_ref``), or None when no queued scan qualifies."""
        chosen = None
        for i, sweep in enumerate(self._scans):
            if sweep.stamp > ref_stamp:
                break
            chosen = i
        if chosen is None:
            return None
        sweep = self._scans[chosen]
        for _ in range(chosen + 1):
            self._scans.popleft()
        self.counters["lidar_scans_unused"] += chosen
        if ref_stamp - sweep.stamp > self.max_age_s:
            self.counters["lidar_scans_unused"] += 1
            return None
        if not odometry.covers([sweep.stamp]):
            self.counters["lidar_scans_outside_odometry"] += 1
            return None
        self.counters["lidar_scans_used"] += 1
        return self.observation(sweep, relative(odom_ref, odometry.at([sweep.stamp])[0]))

    def observation(self, sweep: LidarSweep, motion: np.ndarray) -> Observation:
        """The subsampled beams of ``sweep`` taken with the robot at ``motion`` (3,) from the
        reference, as an Observation without spectra (no material evidence)."""
        index = subsample(sweep.angles.size, self.beams)
        ranges = sweep.ranges[index]
        top = min(self.max_range, sweep.range_max)
        ranges = np.where((ranges >= sweep.range_min) & (ranges < top), ranges, np.nan)
        b = index.size
        offset = sensor_offsets(np.asarray(motion, dtype=np.float64)[None, :], self.mount)
        return Observation(
            offsets=np.repeat(offset, b, axis=0),
            bearings=sweep.angles[index],
            ranges=ranges,
            has_spectrum=np.zeros(b, dtype=bool),
            material_likelihood=np.zeros((b, 0)),
            evidence=np.zeros(b, dtype=bool),
        )
