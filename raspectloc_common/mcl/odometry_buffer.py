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
        self._stamps = np.empty(0)
        self._poses = np.empty((0, 3))

    def __len__(self) -> int:
        return int(self._stamps.size)

    @property
    def span(self) -> tuple[float, float] | None:
        """(oldest, newest) stamp [s], or None when empty."""
        if self._stamps.size == 0:
            return None
        return float(self._stamps[0]), float(self._stamps[-1])

    def add(self, stamps: np.ndarray | float, poses: np.ndarray) -> None:
        """Append samples: ``stamps`` (K,) [s] increasing and newer than the buffer, ``poses`` (K, 3)."""
        stamps = np.atleast_1d(np.asarray(stamps, dtype=np.float64))
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        if poses.shape != (stamps.size, 3):
            raise ValueError(f"poses: expected shape ({stamps.size}, 3), got {poses.shape}")
        if not (np.all(np.isfinite(stamps)) and np.all(np.isfinite(poses))):
            raise ValueError("odometry: stamps and poses must be finite")
        previous = self._stamps[-1] if self._stamps.size else -np.inf
        if np.any(np.diff(np.concatenate([[previous], stamps])) <= 0):
            raise ValueError(
                f"odometry stamps: must increase (last {previous}, got {stamps[:3]}...)"
            )
        poses = poses.copy()
        last_yaw = self._poses[-1, 2] if self._poses.size else poses[0, 2]
        steps = wrap_angle(np.diff(np.concatenate([[last_yaw], poses[:, 2]])))
        poses[:, 2] = last_yaw + np.cumsum(steps)
        self._stamps = np.concatenate([self._stamps, stamps])
        self._poses = np.concatenate([self._poses, poses])
        keep = self._stamps >= self._stamps[-1] - self.horizon_s
        keep[-2:] = True
        self._stamps, self._poses = self._stamps[keep], self._poses[keep]

    def covers(self, stamps: np.ndarray) -> bool:
        """True when every stamp lies within the buffered span."""
        if self._stamps.size == 0:
            return False
        stamps = np.asarray(stamps)
        return bool(stamps.min() >= self._stamps[0] and stamps.max() <= self._stamps[-1])

    def at(self, stamps: np.ndarray) -> np.ndarray:
        """Interpolated poses (K, 3) at ``stamps`` (K,); ValueError outside the span."""
        stamps = np.atleast_1d(np.asarray(stamps, dtype=np.float64))
        if not self.covers(stamps):
            span = self.span
            raise ValueError(
                f"stamps {stamps.min()}..{stamps.max()} outside the odometry span {span}"
            )
        out = np.empty((stamps.size, 3))
        for j in range(3):
            out[:, j] = np.interp(stamps, self._stamps, self._poses[:, j])
        out[:, 2] = wrap_angle(out[:, 2])
        return out
