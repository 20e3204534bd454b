"""Simulated 2-D lidar: ray cast the world from the sensor's true pose, add range noise.

Geometry. The lidar sits at ``mount`` (x, y, yaw) in the robot base frame, so its pose in the
world is ``pose ⊕ mount``. Its B beams cover the full circle at a spacing of 360 / B degrees,
starting at ``angle_min_deg`` (the last beam lies one spacing short of angle_min + 360, i.e.
angle_max is exclusive): ``angles[k] = wrap(radians(angle_min_deg) + k * 2 pi / B)`` [rad,
sensor frame, in [-pi, pi)]. Beam k looks along ``sensor_yaw + angles[k]`` in the world.

Measurement. The true range r is the distance to the first occupied world cell (``MaterialMap.
cast_rays``); the measured range is ``r + Normal(0, sigma_m)``. A beam returns nothing (NaN)
when it hits nothing within ``max_range_m``, when the *measured* range lies outside
[range_min_m, max_range_m] (a real driver filters what it reports, so noise near a limit can
push a reading across it), or when it drops out (probability ``dropout_probability``). A sensor
inside an obstacle sees range 0, below range_min: NaN.

Randomness. Each scan draws exactly B normals and then B uniforms from the caller's generator,
whatever the parameters, so a seeded scan is repeatable and the stream use does not depend on
what was hit. The world map and the caller's pose are never modified. numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from raspectloc_common.geometry import compose, wrap_angle
from raspectloc_common.material_map import MaterialMap

__all__ = ["MAX_BEAMS", "LidarParams", "LidarReadings", "LidarSimulator", "lidar_stamps"]

MAX_BEAMS = 16384
"""Most beams a simulated lidar may have (a LidarScan of that size is 256 KiB of arrays)."""
_EPS = 1e-9


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class LidarParams:
    """A simulated planar lidar (see the module docstring); ROS ``sensor_msgs/LaserScan`` names
    where they mean the same (angle_min, range_min, range_max)."""

    enabled: bool = False
    """Whether the simulation has a lidar at all (False: no scans are scheduled)."""
    beams: int = 360
    """Beams per scan over the full circle, spaced 360 / beams degrees (1..MAX_BEAMS)."""
    rate_hz: float = 10.0
    """Scans per second; a scan is instantaneous at its stamp [Hz], > 0."""
    angle_min_deg: float = -180.0
    """Angle of the first beam in the sensor frame [deg], in [-360, 360]; angle_max (= angle_min
    + 360) is exclusive."""
    range_min_m: float = 0.12
    """Shortest range reported; a shorter measured range is no return [m], >= 0."""
    max_range_m: float = 12.0
    """Longest range reported (range_max); no hit within it or a longer measured range is no
    return [m], > range_min_m."""
    sigma_m: float = 0.02
    """Standard deviation of the additive Gaussian range noise [m], >= 0."""
    dropout_probability: float = 0.0
    """Probability that a beam returns nothing regardless of what it hits, in [0, 1]."""
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Pose of the lidar in the robot base frame (x, y, yaw) [m, m, rad]."""
    frame: str = "lidar"
    """Name of the sensor frame (the LidarScan header's frame)."""

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"enabled must be true or false, got {self.enabled!r}")
        if isinstance(self.beams, bool) or not isinstance(self.beams, int | np.integer):
            raise ValueError(f"beams must be an integer, got {self.beams!r}")
        if not 1 <= self.beams <= MAX_BEAMS:
            raise ValueError(f"beams must be in [1, {MAX_BEAMS}], got {self.beams}")
        if not _finite("rate_hz", self.rate_hz) > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz!r}")
        if not -360.0 <= _finite("angle_min_deg", self.angle_min_deg) <= 360.0:
            raise ValueError(f"angle_min_deg must be in [-360, 360], got {self.angle_min_deg!r}")
        if not _finite("range_min_m", self.range_min_m) >= 0:
            raise ValueError(f"range_min_m must be >= 0, got {self.range_min_m!r}")
        if not _finite("max_range_m", self.max_range_m) > self.range_min_m:
            raise ValueError(
                f"max_range_m must be > range_min_m ({self.range_min_m}), got {self.max_range_m!r}"
            )
        if not _finite("sigma_m", self.sigma_m) >= 0:
            raise ValueError(f"sigma_m must be >= 0, got {self.sigma_m!r}")
        if not 0.0 <= _finite("dropout_probability", self.dropout_probability) <= 1.0:
            raise ValueError(
                f"dropout_probability must be in [0, 1], got {self.dropout_probability!r}"
            )
        mount = tuple(self.mount) if isinstance(self.mount, list | tuple) else None
        if mount is None or len(mount) != 3:
            raise ValueError(f"mount must be (x, y, yaw) [m, m, rad], got {self.mount!r}")
        object.__setattr__(
            self, "mount", tuple(_finite(f"mount[{i}]", v) for i, v in enumerate(mount))
        )
        if not isinstance(self.frame, str) or not self.frame:
            raise ValueError(f"frame must be a non-empty string, got {self.frame!r}")

    @property
    def angles(self) -> NDArray[np.float64]:
        """Beam angles, shape (beams,) [rad, sensor frame], wrapped to [-pi, pi)."""
        k = np.arange(self.beams, dtype=np.float64)
        return wrap_angle(math.radians(self.angle_min_deg) + k * (2.0 * math.pi / self.beams))


@dataclass(frozen=True, eq=False)
class LidarReadings:
    """One simulated scan.

    stamp : float, acquisition time [s] (the whole scan is taken at once).
    angles : ndarray float64, shape (B,), beam angles [rad, sensor frame].
    ranges : ndarray float64, shape (B,), measured ranges [m]; NaN = no return (nothing within
        max range, measured range outside [range_min, max_range], or a dropout).
    truth_pose : ndarray float64, shape (3,), the robot's true base pose [m, m, rad] (map frame).
    Arrays are read-only.
    """

    stamp: float
    angles: NDArray[np.float64]
    ranges: NDArray[np.float64]
    truth_pose: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.angles.shape[0])


def _frozen(a: ArrayLike) -> NDArray[np.float64]:
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


class LidarSimulator:
    """Casts ``params.beams`` rays into ``world_map`` from the lidar's true pose (module doc)."""

    def __init__(self, world_map: MaterialMap, params: LidarParams) -> None:
        if not isinstance(world_map, MaterialMap):
            raise ValueError(f"world_map must be a MaterialMap, got {type(world_map).__name__}")
        if not isinstance(params, LidarParams):
            raise ValueError(f"params must be LidarParams, got {type(params).__name__}")
        self.world_map = world_map
        self.params = params
        self._angles = _frozen(params.angles)

    def sensor_pose(self, pose: ArrayLike) -> NDArray[np.float64]:
        """The lidar's pose in the world, ``pose ⊕ mount``: shape (3,) [m, m, rad]."""
        return compose(self._pose(pose), np.asarray(self.params.mount))

    def scan(self, pose: ArrayLike, stamp: float, rng: np.random.Generator) -> LidarReadings:
        """One scan from the true robot pose.

        pose : array_like, shape (3,), true robot base pose [m, m, rad] (not modified).
        stamp : float, acquisition time [s], finite. rng : the noise source (B normals, then
        B uniforms are drawn). Returns ``LidarReadings``.
        """
        p = self._pose(pose)
        stamp = _finite("stamp", stamp)
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        prm, b = self.params, self._angles.shape[0]
        sensor = self.sensor_pose(p)
        hits = self.world_map.cast_rays(
            np.repeat(sensor[None, :2], b, axis=0), sensor[2] + self._angles, prm.max_range_m
        )
        noise = rng.standard_normal(b) * prm.sigma_m
        dropped = rng.random(b) < prm.dropout_probability
        with np.errstate(invalid="ignore"):
            measured = np.asarray(hits.range, dtype=np.float64) + noise  # inf stays inf
        valid = np.isfinite(measured) & (measured >= prm.range_min_m)
        valid &= (measured <= prm.max_range_m) & ~dropped
        ranges = np.where(valid, measured, np.nan)
        return LidarReadings(stamp, self._angles, _frozen(ranges), _frozen(p))

    @staticmethod
    def _pose(pose: ArrayLike) -> NDArray[np.float64]:
        p = np.array(pose, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pose must be finite with shape (3,) [m, m, rad], got {pose!r}")
        return p


def lidar_stamps(params: LidarParams, t0: float, t1: float) -> NDArray[np.float64]:
    """Scan stamps ``t0 + k / rate_hz`` within [t0, t1] [s], shape (L,); empty when disabled.

    t0, t1 : finite, t0 <= t1 [s]. The first scan is at t0 (as the probe's sweeps).
    """
    t0, t1 = _finite("t0", t0), _finite("t1", t1)
    if t0 > t1:
        raise ValueError(f"t0 must be <= t1, got {t0!r} > {t1!r}")
    if not params.enabled:
        return np.empty(0)
    n = int(math.floor((t1 - t0) * params.rate_hz + _EPS)) + 1
    return np.minimum(t0 + np.arange(n) / params.rate_hz, t1)
