"""Pose estimate of a particle set: weighted mean and covariance, modes and convergence.

``weighted_estimate`` is the weighted mean and covariance of a set. ``analyse_modes`` groups
the particles into clusters (modes) in position and heading, reports the heaviest one's
estimate, every cluster's weight and the heaviest one's circular heading spread, and decides
whether the set has converged: one mode, in position and in heading (``ConvergenceParams``).
``carry_estimate`` moves an estimate along the odometry travelled since it was made and grows
its covariance by the motion model (poses between filter updates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from raspectloc_common.geometry import compose, wrap_angle
from raspectloc_common.mcl import _kernels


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
        """sqrt of the larger eigenvalue of the x-y covariance block [m].

        The 2 x 2 symmetric block's eigenvalue in closed form, (a + c) / 2 + hypot((a - c) / 2,
        b), two positive terms, so no cancellation (tested against numpy's eigvalsh): 0.001 ms
        where eigvalsh took 0.009, three times per filter update (benchmarks/reports/
        2026-12-18-hot-paths.md).
        """
        a, b, c = (float(v) for v in (self.covariance[0, 0], self.covariance[0, 1],
                                      self.covariance[1, 1]))  # fmt: skip
        return math.sqrt(max(0.5 * (a + c) + math.hypot(0.5 * (a - c), b), 0.0))

    @property
    def yaw_std(self) -> float:
        return float(np.sqrt(max(self.covariance[2, 2], 0.0)))


@dataclass(frozen=True)
class ConvergenceParams:
    """Particle clustering (modes) and when a particle set counts as converged."""

    cluster_bin_xy_m: float = 0.5
    """Cluster grid cell in x and y [m]: particles in touching cells (26-neighbourhood over x,
    y, yaw) form one cluster, so clusters closer than one cell merge (nav2 AMCL's kd-tree
    clusters use 0.5 m cells)."""
    cluster_bin_yaw_rad: float = math.radians(20.0)
    """Cluster grid cell in heading [rad] (wraps round; nav2 AMCL: 10 deg)."""
    unimodal_std_m: float = 0.5
    """A set whose position std is under this and whose circular heading std is under
    unimodal_yaw_std_rad is one cluster without binning [m]."""
    unimodal_yaw_std_rad: float = 0.5
    """See unimodal_std_m [rad]; two equal headings 90 deg apart have a circular std of
    0.83 rad, opposite headings an infinite one, so such sets are always binned."""
    min_mode_weight: float = 0.95
    """Converged needs the heaviest cluster to hold at least this fraction of the weight."""
    max_position_std_m: float = 0.3
    """Converged needs the heaviest cluster's position std (larger x-y axis) below this [m]."""
    max_yaw_std_rad: float = 0.35
    """Converged needs the heaviest cluster's circular heading std sqrt(-2 ln R) below this
    [rad] (20 deg: two of nav2's 10-degree cluster cells)."""

    def __post_init__(self) -> None:
        for name in ("cluster_bin_xy_m", "cluster_bin_yaw_rad", "unimodal_std_m",
                     "unimodal_yaw_std_rad", "max_position_std_m", "max_yaw_std_rad"):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")
        if not 0.0 < self.min_mode_weight <= 1.0:
            raise ValueError(f"min_mode_weight: must be in (0, 1], got {self.min_mode_weight}")


@dataclass(frozen=True)
class ModeAnalysis:
    """The modes of a particle set.

    estimate : mean and covariance of the heaviest cluster (yaw: its circular mean).
    mode_weights : ndarray, shape (K,), each cluster's share of the weight, heaviest first
    (sums to 1). yaw_circular_std : circular heading std of the heaviest cluster [rad].
    converged : one mode (heaviest weight >= min_mode_weight) that is tight in position and
    heading (see ``ConvergenceParams``).
    """

    estimate: PoseEstimate
    mode_weights: np.ndarray
    yaw_circular_std: float
    converged: bool

    @property
    def modes(self) -> int:
        return int(self.mode_weights.size)

    @property
    def mode_weight(self) -> float:
        """Share of the weight in the heaviest cluster."""
        return float(self.mode_weights[0])


def circular_std(angles: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Circular standard deviation sqrt(-2 ln R) [rad] of ``angles`` (N,) [rad], R the length
    of the (weighted) mean resultant vector; inf when R is 0 (opposite headings cancel).
    Equals ``scipy.stats.circstd`` for equal weights."""
    angles = np.asarray(angles, dtype=np.float64)
    w = np.ones(angles.shape) if weights is None else np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"weights: must sum to a positive finite number, got {total}")
    return _circular_std_of(math.hypot(w @ np.cos(angles), w @ np.sin(angles)) / total)


def _circular_std_of(r: float) -> float:
    """sqrt(-2 ln R) for a mean resultant length R; inf when R is 0."""
    return math.inf if r <= 0 else math.sqrt(max(-2.0 * math.log(min(r, 1.0)), 0.0))


def weighted_estimate(poses: np.ndarray, weights: np.ndarray) -> PoseEstimate:
    """Weighted mean and covariance of ``poses`` (N, 3) with ``weights`` (N,).

    The yaw mean is the circular mean atan2(sum w sin, sum w cos).
    """
    return _moments(poses, weights)[0]


def _moments(poses: np.ndarray, weights: np.ndarray) -> tuple[PoseEstimate, float]:
    """``weighted_estimate`` and the heading's circular std (``circular_std``) of one set.

    Compiled when numba is there: the numpy form's sin, cos, wrap and products over (N, 3)
    arrays were 4-5x slower at 1,000 and 100,000 particles, and analyse_modes needed the sin
    and cos three times (benchmarks/reports/2026-12-17-hot-paths.md).
    """
    w = np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"weights: must sum to a positive finite number, got {total}")
    if _kernels.available:
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        _, mx, my, yaw, r, cov = _kernels.weighted_moments(poses, np.ascontiguousarray(w))
        estimate = PoseEstimate(pose=np.array([mx, my, yaw]), covariance=cov)
    else:
        w = w / total
        mean_xy = w @ poses[:, :2]
        sin, cos = w @ np.sin(poses[:, 2]), w @ np.cos(poses[:, 2])
        yaw, r = float(np.arctan2(sin, cos)), math.hypot(cos, sin)
        deviations = np.empty_like(poses, dtype=np.float64)
        deviations[:, :2] = poses[:, :2] - mean_xy
        deviations[:, 2] = wrap_angle(poses[:, 2] - yaw)
        covariance = (deviations * w[:, None]).T @ deviations
        estimate = PoseEstimate(pose=np.array([mean_xy[0], mean_xy[1], yaw]), covariance=covariance)
    return estimate, _circular_std_of(r)


def analyse_modes(
    poses: np.ndarray, weights: np.ndarray, params: ConvergenceParams | None = None
) -> ModeAnalysis:
    """Clusters of ``poses`` (N, 3) [m, m, rad] with ``weights`` (N,), and convergence.

    A set tight in position (std < unimodal_std_m) and heading (circular std <
    unimodal_yaw_std_rad) is one cluster. Otherwise particles are binned (cluster_bin_xy_m,
    cluster_bin_yaw_rad), bins that touch (26-neighbourhood, yaw wrapping round) form clusters,
    and the estimate is that of the cluster with the largest total weight: a filter split
    between two places, or between two headings at one place, reports one of them rather than
    a point (or a heading) between them. Inputs are not modified.
    """
    p = params or ConvergenceParams()
    w = np.asarray(weights, dtype=np.float64)
    overall, yaw_std = _moments(poses, w)
    if overall.position_std < p.unimodal_std_m and yaw_std < p.unimodal_yaw_std_rad:
        return _analysis(overall, np.ones(1), yaw_std, p)
    cluster = _cluster_labels(poses, p.cluster_bin_xy_m, p.cluster_bin_yaw_rad)
    totals = np.bincount(cluster, weights=w)
    order = np.argsort(-totals, kind="stable")
    shares = totals[order][totals[order] > 0] / totals.sum()
    members = cluster == int(order[0])
    estimate, yaw_std = _moments(poses[members], w[members])
    return _analysis(estimate, shares, yaw_std, p)


def _analysis(
    estimate: PoseEstimate, shares: np.ndarray, yaw_std: float, p: ConvergenceParams
) -> ModeAnalysis:
    converged = (
        shares[0] >= p.min_mode_weight
        and estimate.position_std < p.max_position_std_m
        and yaw_std < p.max_yaw_std_rad
    )
    return ModeAnalysis(estimate, shares, yaw_std, bool(converged))


def clustered_estimate(
    poses: np.ndarray,
    weights: np.ndarray,
    bin_xy: float = 0.5,
    bin_yaw: float = np.deg2rad(20.0),
    unimodal_std: float = 0.5,
) -> PoseEstimate:
    """Estimate of the heaviest particle cluster (AMCL reports its heaviest cluster too); the
    estimate of ``analyse_modes`` with these bins."""
    params = ConvergenceParams(
        cluster_bin_xy_m=bin_xy, cluster_bin_yaw_rad=float(bin_yaw), unimodal_std_m=unimodal_std
    )
    return analyse_modes(poses, weights, params).estimate


def carry_estimate(
    estimate: PoseEstimate, delta: np.ndarray, alphas: tuple[float, float, float, float]
) -> PoseEstimate:
    """``estimate`` moved by the odometry ``delta`` (3,) [m, m, rad] (robot frame at the
    estimate) travelled since it was made, its covariance grown as an EKF prediction would.

    covariance = J S J^T + diag(q_t, q_t, q_r), J the Jacobian of pose ⊕ delta in the pose,
    q_t = alpha3 t^2 + alpha4 r^2 and q_r = alpha1 r^2 + alpha2 t^2 for the distance t and the
    turn r of ``delta`` (the variances of sample_motion_model_odometry, alphas = (alpha1, ...,
    alpha4), with the translation noise taken as isotropic).
    """
    delta = np.asarray(delta, dtype=np.float64)
    yaw = float(estimate.pose[2])
    c, s = math.cos(yaw), math.sin(yaw)
    jac = np.eye(3)
    jac[0, 2] = -s * delta[0] - c * delta[1]
    jac[1, 2] = c * delta[0] - s * delta[1]
    a1, a2, a3, a4 = alphas
    t2, r2 = float(delta[0] ** 2 + delta[1] ** 2), float(wrap_angle(delta[2]) ** 2)
    q_t, q_r = a3 * t2 + a4 * r2, a1 * r2 + a2 * t2
    covariance = jac @ estimate.covariance @ jac.T + np.diag([q_t, q_t, q_r])
    return PoseEstimate(pose=compose(estimate.pose, delta), covariance=covariance)


def _cluster_labels(poses: np.ndarray, bin_xy: float, bin_yaw: float) -> np.ndarray:
    """Cluster index (N,) of each pose: connected occupied cells of an (x, y, yaw) grid."""
    from scipy import ndimage  # lazy: only the localiser host needs it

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
    return roots[labels[ij[:, 0], ij[:, 1], k]]


def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        i = parent[i]
    return int(i)
