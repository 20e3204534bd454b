"""Pose estimate of a particle set: weighted mean and covariance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PoseEstimate:
    """Weighted mean pose and covariance of a particle set.

    pose : ndarray, shape (3,), [m, m, rad]; covariance : ndarray, shape (3, 3), in the same
    units (yaw deviations wrapped to [-pi, pi) about the circular mean).
    """

    pose: np.ndarray
    covariance: np.ndarray

    @property
    def position_std(self) -> float:
        """sqrt of the larger eigenvalue of the x-y covariance block [m]."""
        return float(np.sqrt(max(np.linalg.eigvalsh(self.covariance[:2, :2]).max(), 0.0)))

    @property
    def yaw_std(self) -> float:
        return float(np.sqrt(max(self.covariance[2, 2], 0.0)))


def weighted_estimate(poses: np.ndarray, weights: np.ndarray) -> PoseEstimate:
    """Weighted mean and covariance of ``poses`` (N, 3) with ``weights`` (N,).

    The yaw mean is the circular mean atan2(sum w sin, sum w cos).
    """
    w = np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"weights: must sum to a positive finite number, got {total}")
    w = w / total
    mean_xy = w @ poses[:, :2]
    yaw = float(np.arctan2(w @ np.sin(poses[:, 2]), w @ np.cos(poses[:, 2])))
    deviations = np.empty_like(poses, dtype=np.float64)
    deviations[:, :2] = poses[:, :2] - mean_xy
    deviations[:, 2] = (poses[:, 2] - yaw + np.pi) % (2 * np.pi) - np.pi
    covariance = (deviations * w[:, None]).T @ deviations
    return PoseEstimate(pose=np.array([mean_xy[0], mean_xy[1], yaw]), covariance=covariance)
