"""What the sensor models see of one scan, after preprocessing and spectral matching."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Observation:
    """One scan's readings, placed relative to the robot pose at the update's reference stamp.

    offsets : ndarray, shape (R, 3), [m, m, rad]
        Robot pose at each reading's stamp in the robot frame at the reference stamp
        (zeros when all readings share one stamp); a particle p sees reading r from p ⊕ offset_r.
    bearings : ndarray, shape (R,), [rad]
        Probe bearing of each reading in the robot frame.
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
        """True when every reading was taken at the reference pose (no per-reading motion)."""
        return not np.any(self.offsets)


def reading_poses(poses: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Poses (N, R, 3) of the probe at each reading for particles ``poses`` (N, 3)."""
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    out = np.empty((poses.shape[0], offsets.shape[0], 3))
    out[..., 0] = poses[:, 0:1] + c * offsets[:, 0] - s * offsets[:, 1]
    out[..., 1] = poses[:, 1:2] + s * offsets[:, 0] + c * offsets[:, 1]
    out[..., 2] = poses[:, 2:3] + offsets[:, 2]
    return out
