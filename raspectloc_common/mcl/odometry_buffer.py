"""Odometry history, so readings can be placed at their own stamps."""

from __future__ import annotations

import numpy as np

from raspectloc_common.geometry import wrap_angle


class OdometryBuffer:
    """Time-ordered odometry poses (odom frame) with interpolation.

    Keeps ``horizon_s`` seconds of history behind the newest sample. Yaw is unwrapped on
    insertion so linear interpolation takes the short way round.
    """

    def __init__(self, horizon_s: float = 30.0):
        if horizon_s <= 0:
            raise ValueError(f"horizon_s: must be positive, got {horizon_s}")
        self.horizon_s = float(horizon_s)
        # Samples live in rows lo..hi-1 of buffers that grow by doubling; old samples are
        # dropped by moving lo. Appending one sample was a concatenation of the whole history
        # (1,500 samples at 50 Hz over 30 s: 0.1-0.2 ms per sample, once per odometry message).
        self._stamp_rows = np.empty(64)
        self._pose_rows = np.empty((64, 3))
        self._lo = self._hi = 0

    @property
    def _stamps(self) -> np.ndarray:
        return self._stamp_rows[self._lo : self._hi]

    @property
    def _poses(self) -> np.ndarray:
        return self._pose_rows[self._lo : self._hi]

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def span(self) -> tuple[float, float] | None:
        """(oldest, newest) stamp [s], or None when empty."""
        if not len(self):
            return None
        held = self._stamps
        return float(held[0]), float(held[-1])

    def add(self, stamps: np.ndarray | float, poses: np.ndarray) -> None:
        """Append samples: ``stamps`` (K,) [s] increasing and newer than the buffer, ``poses`` (K, 3)."""
        stamps = np.atleast_1d(np.asarray(stamps, dtype=np.float64))
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        if poses.shape != (stamps.size, 3):
            raise ValueError(f"poses: expected shape ({stamps.size}, 3), got {poses.shape}")
        if not (np.isfinite(stamps).all() and np.isfinite(poses).all()):
            raise ValueError("odometry: stamps and poses must be finite")
        if stamps.size == 0:
            return
        empty = not len(self)
        previous = -np.inf if empty else self._stamp_rows[self._hi - 1]
        if stamps[0] <= previous or (stamps.size > 1 and bool((np.diff(stamps) <= 0).any())):
            raise ValueError(
                f"odometry stamps: must increase (last {previous}, got {stamps[:3]}...)"
            )
        poses = poses.copy()
        last_yaw = poses[0, 2] if empty else self._pose_rows[self._hi - 1, 2]
        steps = wrap_angle(np.diff(np.concatenate([[last_yaw], poses[:, 2]])))
        poses[:, 2] = last_yaw + np.cumsum(steps)
        self._reserve(stamps.size)
        self._stamp_rows[self._hi : self._hi + stamps.size] = stamps
        self._pose_rows[self._hi : self._hi + stamps.size] = poses
        self._hi += stamps.size
        # Keep the samples within horizon_s of the newest, and always the newest two.
        held = self._stamps
        first = int(np.searchsorted(held, held[-1] - self.horizon_s, side="left"))
        self._lo += max(0, min(first, held.size - 2))

    def _reserve(self, extra: int) -> None:
        """Room for ``extra`` more rows after hi: the held rows moved to the front, into
        buffers twice as large when they would be more than half full."""
        capacity = self._stamp_rows.size
        if self._hi + extra <= capacity:
            return
        held = self._hi - self._lo
        if 2 * (held + extra) > capacity:
            capacity = max(2 * (held + extra), 64)
        stamps, poses = np.empty(capacity), np.empty((capacity, 3))
        stamps[:held], poses[:held] = self._stamps, self._poses
        self._stamp_rows, self._pose_rows = stamps, poses
        self._lo, self._hi = 0, held

    def covers(self, stamps: np.ndarray) -> bool:
        """True when every stamp lies within the buffered span."""
        span = self.span
        if span is None:
            return False
        stamps = np.asarray(stamps)
        return bool(stamps.min() >= span[0] and stamps.max() <= span[1])

    def at(self, stamps: np.ndarray) -> np.ndarray:
        """Interpolated poses (K, 3) at ``stamps`` (K,); ValueError outside the span."""
        stamps = np.atleast_1d(np.asarray(stamps, dtype=np.float64))
        if not self.covers(stamps):
            span = self.span
            raise ValueError(
                f"stamps {stamps.min()}..{stamps.max()} outside the odometry span {span}"
            )
        out = np.empty((stamps.size, 3))
        held, poses = self._stamps, self._poses
        for j in range(3):
            out[:, j] = np.interp(stamps, held, poses[:, j])
        out[:, 2] = wrap_angle(out[:, 2])
        return out
