"""What the sensor models see of one scan, after preprocessing and spectral matching.

Frames. A particle p is the robot's base frame at the update's reference stamp. Reading r
was taken with the robot at ``m_r`` (the odometry's motion from the reference stamp to the
reading's stamp, in the base frame at the reference) and the sensor mounted at ``s`` (x, y,
yaw) on the base; its sensor pose is ``p ⊕ m_r ⊕ s`` and ``offsets[r] = m_r ⊕ s``. The beam
leaves the sensor pose's position along the sensor pose's yaw plus the reading's bearing.

- Probe: bearings are robot-frame angles (the ProbeScan contract: motor angle plus the mount's
  yaw, as the simulator reports them), so the probe's sensor frame is taken as (x, y, 0): the
  ray starts at p ⊕ m_r ⊕ (x, y, 0) and runs along yaw(p) + yaw(m_r) + bearing_r. With the
  filter's ``probe_mount`` equal to the true mount this is exactly the simulator's ray (cast
  from truth ⊕ mount along truth yaw + mount yaw + motor angle).
- Lidar: angles are sensor-frame (LidarScan), so the whole mount (x, y, yaw) composes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Observation:
    """One scan's readings, placed relative to the robot pose at the update's reference stamp.

    offsets : ndarray, shape (R, 3), [m, m, rad]
        Sensor pose at each reading in the robot frame at the reference stamp (the motion since
        the reference composed with the mount, see the module docstring; zeros when all readings
        share one stamp and the sensor sits at the base frame); particle p sees reading r from
        p ⊕ offset_r.
    bearings : ndarray, shape (R,), [rad]
        Bearing of each reading from the sensor pose's heading (robot frame for the probe).
    ranges : ndarray, shape (R,), [m]
        Measured range, NaN where the reading has none.
    has_spectrum : ndarray, shape (R,), bool
        Whether the reading carries a spectrum (False: nothing within range, or no Raman signal).
    material_likelihood : ndarray, shape (R, M)
        Likelihood of each reading's spectrum under each library spectrum (rows of readings
        without a spectrum are unused and zero). Computed once per scan, never per particle.
    evidence : ndarray, shape (R,), bool, optional
        Whether the reading carries material evidence (default: every reading). False for a
        reading taken with the laser off, flagged invalid (saturated, bad), or whose spectrum is
        unlike every library spectrum ("none of the library"): the material models give it
        P = 1 for every particle. Its range, if any, still counts.
    """

    offsets: np.ndarray
    bearings: np.ndarray
    ranges: np.ndarray
    has_spectrum: np.ndarray
    material_likelihood: np.ndarray
    evidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.evidence is None:
            object.__setattr__(self, "evidence", np.ones(self.bearings.shape, dtype=bool))

    @property
    def count(self) -> int:
        return int(self.bearings.size)

    @property
    def simultaneous(self) -> bool:
        """True when every reading was taken from one sensor pose (no per-reading motion)."""
        return self.count == 0 or bool(np.all(self.offsets == self.offsets[0]))

    @property
    def origin(self) -> np.ndarray:
        """(3,) the sensor pose shared by every reading (meaningful when ``simultaneous``)."""
        return self.offsets[0] if self.count else np.zeros(3)


def sensor_offsets(
    motion: np.ndarray, mount: np.ndarray | tuple[float, float, float]
) -> np.ndarray:
    """Offsets (R, 3) ``motion_r ⊕ mount`` for robot motions ``motion`` (R, 3) and a sensor
    ``mount`` (3,) on the base; ``motion`` itself (not a copy) when the mount is zero."""
    mount = np.asarray(mount, dtype=np.float64)
    if not np.any(mount):
        return motion
    return reading_poses(motion, mount[None, :])[:, 0, :]


def reading_poses(poses: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Poses (N, R, 3) of the probe at each reading for particles ``poses`` (N, 3)."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    out = np.empty((poses.shape[0], offsets.shape[0], 3))
    out[..., 0] = poses[:, 0:1] + c * offsets[:, 0] - s * offsets[:, 1]
    out[..., 1] = poses[:, 1:2] + s * offsets[:, 0] + c * offsets[:, 1]
    out[..., 2] = poses[:, 2:3] + offsets[:, 2]
    return out
