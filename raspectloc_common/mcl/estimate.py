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


def clustered_estimate(
    poses: np.ndarray,
    weights: np.ndarray,
    bin_xy: float = 0.5,
    bin_yaw: float = np.deg2rad(20.0),
    unimodal_std: float = 0.5,
) -> PoseEstimate:
    """Estimate of the heaviest particle cluster (AMCL reports its heaviest cluster too).

    A cloud whose position spread is under ``unimodal_std`` [m] is one cluster: its weighted
    mean. Otherwise particles are binned (``bin_xy`` [m], ``bin_yaw`` [rad]), bins that touch
    (26-neighbourhood, yaw wrapping round) form clusters, and the estimate is the weighted mean
    and covariance of the cluster with the largest total weight, so a filter split between two
    places reports one of them rather than a point between them.
    """
    overall = weighted_estimate(poses, weights)
    if overall.position_std < unimodal_std:
        return overall
    from scipy import ndimage  # lazy: only the localiser host needs it

    w = np.asarray(weights, dtype=np.float64)
    lo = poses[:, :2].min(axis=0)
    ij = np.floor((poses[:, :2] - lo) / bin_xy).astype(np.int64)
    n_yaw = max(int(np.ceil(2 * np.pi / bin_yaw)), 3)
    k = np.floor(np.mod(poses[:, 2], 2 * np.pi) / (2 * np.pi) * n_yaw).astype(np.int64) % n_yaw
    grid = np.zeros((ij[:, 0].max() + 1, ij[:, 1].max() + 1, n_yaw), dtype=bool)
    grid[ij[:, 0], ij[:, 1], k] = True
    labels, count = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    # Yaw wraps: bins in the first and last yaw slice that touch belong together.
    merge = np.arange(count + 1)
    first, last = labels[:, :, 0], labels[:, :, -1]
    for a, b in zip(first[(first > 0) & (last > 0)], last[(first > 0) & (last > 0)], strict=True):
        ra, rb = _root(merge, a), _root(merge, b)
        merge[max(ra, rb)] = min(ra, rb)
    roots = np.array([_root(merge, i) for i in range(count + 1)])
    cluster = roots[labels[ij[:, 0], ij[:, 1], k]]
    totals = np.bincount(cluster, weights=w, minlength=count + 1)
    members = cluster == int(np.argmax(totals))
    return weighted_estimate(poses[members], w[members])


def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        i = parent[i]
    return int(i)
