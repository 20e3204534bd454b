"""Truth trajectories for simulated runs: a TUM file, or waypoints driven at a set speed.

``waypoint_route`` drives a robot through planar waypoints: it starts at the first waypoint
facing the second, drives each segment in a straight line at ``speed_m_s``, and at each corner
stops and turns in place at ``turn_rate_rad_s`` (the shorter way round) to face the next
segment. The result is sampled at ``rate_hz`` (30 Hz by default) from ``start_time_s``, with
one more sample at the exact arrival time, so the route ends at the last waypoint. It is a
pure function of its arguments (no randomness).

``RouteParams`` is the YAML form shared by the simulated services (``route:`` in their
config): either ``tum: path`` or ``waypoints: [[x, y], ...]`` with the speeds;
``load_route(params)`` builds the trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from raspectloc_common.geometry import wrap_angle
from raspectloc_common.trajectory import Trajectory, read_tum

__all__ = ["RouteParams", "load_route", "waypoint_route"]

_MIN_SEGMENT_M = 1e-6
_EPS_S = 1e-9


@dataclass(frozen=True)
class RouteParams:
    """Where the simulated robot drives: a TUM file, or waypoints at a set speed."""

    tum: str = ""
    """TUM trajectory file (map frame); relative paths are taken from the working directory."""
    waypoints: tuple[tuple[float, float], ...] = ()
    """Waypoints [[x, y], ...] in the map frame [m]; used when ``tum`` is empty."""
    speed_m_s: float = 0.5
    """Driving speed along the waypoint segments [m/s]."""
    turn_rate_rad_s: float = 0.5
    """Turning speed in place at the corners [rad/s]."""
    rate_hz: float = 30.0
    """Sample rate of the waypoint trajectory [Hz]."""
    start_time_s: float = 0.0
    """Stamp of the first waypoint sample [s]."""

    def __post_init__(self) -> None:
        if bool(self.tum) == bool(self.waypoints):
            raise ValueError(
                "route: give either tum (a TUM file) or waypoints ([[x, y], ...]), "
                f"got tum={self.tum!r} and {len(self.waypoints)} waypoints"
            )
        if self.waypoints and len(self.waypoints) < 2:
            raise ValueError(f"waypoints: need at least 2, got {len(self.waypoints)}")
        for name in ("speed_m_s", "turn_rate_rad_s", "rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.start_time_s) and self.start_time_s >= 0):
            raise ValueError(f"start_time_s must be finite and >= 0, got {self.start_time_s!r}")


def load_route(params: RouteParams) -> Trajectory:
    """The truth trajectory ``params`` describes (TrajectoryError for a bad TUM file)."""
    if params.tum:
        return read_tum(Path(params.tum))
    return waypoint_route(
        params.waypoints,
        params.speed_m_s,
        params.turn_rate_rad_s,
        params.rate_hz,
        params.start_time_s,
    )


def waypoint_route(
    waypoints: ArrayLike,
    speed_m_s: float,
    turn_rate_rad_s: float = 0.5,
    rate_hz: float = 30.0,
    start_time_s: float = 0.0,
    name: str = "waypoints",
) -> Trajectory:
    """Drive through ``waypoints`` (K, 2) [m]: straight segments, turns in place at corners.

    speed_m_s [m/s], turn_rate_rad_s [rad/s], rate_hz [Hz] > 0; start_time_s [s].
    Returns a Trajectory sampled at start_time_s + k / rate_hz plus the arrival time.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    if not math.isfinite(start_time_s):
        raise ValueError(f"start_time_s must be finite, got {start_time_s!r}")
    knot_t, knot_pose = _knots(waypoints, speed_m_s, turn_rate_rad_s, start_time_s)
    end = float(knot_t[-1])
    step = 1.0 / rate_hz
    count = int(math.floor((end - start_time_s) / step + _EPS_S)) + 1
    stamps = start_time_s + np.arange(count) * step
    # Arrival time as the last sample; drop a grid sample that would fall within 1 ns of it.
    stamps = np.append(stamps[stamps < end - _EPS_S], end)
    poses = np.column_stack([np.interp(stamps, knot_t, knot_pose[:, k]) for k in range(3)])
    return Trajectory(stamps, poses, name)


def _knots(
    waypoints: ArrayLike, speed: float, turn_rate: float, t0: float
) -> tuple[np.ndarray, np.ndarray]:
    """Phase boundaries: stamps (P,) [s] and poses (P, 3) with unwrapped yaw.

    Within a phase either the position (turn) or the yaw (drive) is constant, so linear
    interpolation between consecutive knots is exact.
    """
    pts = np.array(waypoints, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
        raise ValueError(f"waypoints must have shape (K >= 2, 2) [m], got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("waypoints must be finite")
    for name, value in (("speed_m_s", speed), ("turn_rate_rad_s", turn_rate)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    seg = np.diff(pts, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    if np.any(length < _MIN_SEGMENT_M):
        k = int(np.argmax(length < _MIN_SEGMENT_M))
        raise ValueError(f"waypoints {k} and {k + 1} coincide ({pts[k].tolist()}): no heading")
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    t, yaw = t0, float(heading[0])
    times, poses = [t], [(pts[0, 0], pts[0, 1], yaw)]
    for k in range(seg.shape[0]):
        if k > 0:
            turn = float(wrap_angle(heading[k] - heading[k - 1]))
            if abs(turn) > 0.0:
                t, yaw = t + abs(turn) / turn_rate, yaw + turn
                times.append(t)
                poses.append((pts[k, 0], pts[k, 1], yaw))
        t += float(length[k]) / speed
        times.append(t)
        poses.append((pts[k + 1, 0], pts[k + 1, 1], yaw))
    return np.array(times), np.array(poses)
