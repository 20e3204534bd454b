"""Trajectory error metrics: absolute (ATE) and relative (RPE) pose error, in SE(2).

Definitions follow Sturm et al., "A Benchmark for the Evaluation of RGB-D SLAM Systems" (IROS
2012), with the pair selection and association of evo 1.38 so that results cross-check:

- Association: ``trajectory.associate`` (nearest stamps within ``max_difference``).
- ATE: per associated pair, the translation error ``|p_est - p_truth|`` [m] and the heading
  error ``|wrap(yaw_est - yaw_truth)|`` [rad]. Unaligned is primary (the map frame is the truth
  frame); ``align=True`` first moves the estimate by the least-squares SE(2) transform onto
  the truth (evo's ``align`` without scale, restricted to the plane).
- RPE: pairs (i, j) chosen on the associated truth (evo's ``pairs_from_reference=True``), and
  the error pose ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` with Q the truth and P the estimate;
  statistics of ``|t(E)|`` [m] and ``|yaw(E)|`` [rad].

Statistics match evo's: population std, numpy median.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from raspectloc_common import geometry
from raspectloc_common.errors import TrajectoryError
from raspectloc_common.trajectory import Trajectory, associate

__all__ = ["AteResult", "RpeResult", "Statistics", "ate", "rpe", "rpe_pairs"]


@dataclass(frozen=True)
class Statistics:
    """Summary of non-negative errors: rmse, mean, median, std (population), min, max, count."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    count: int

    @classmethod
    def of(cls, errors: ArrayLike) -> Statistics:
        """Statistics of ``errors`` (shape (K,), K >= 1, finite)."""
        e = np.asarray(errors, dtype=np.float64)
        if e.ndim != 1 or e.size == 0:
            raise ValueError(f"errors must be a non-empty 1-D array, got shape {e.shape}")
        if not np.all(np.isfinite(e)):
            raise ValueError("errors must be finite")
        return cls(
            rmse=float(np.sqrt(np.mean(e * e))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            min=float(np.min(e)),
            max=float(np.max(e)),
            count=int(e.size),
        )

    def to_dict(self) -> dict[str, float | int]:
        """``{rmse, mean, median, std, min, max, count}``."""
        return {
            "rmse": self.rmse,
            "mean": self.mean,
            "median": self.median,
            "std": self.std,
            "min": self.min,
            "max": self.max,
            "count": self.count,
        }


@dataclass(frozen=True, eq=False)
class AteResult:
    """Absolute trajectory error over K associated pairs.

    translation : Statistics of ``translation_errors`` [m]; rotation : of ``rotation_errors``
    [rad]. translation_errors, rotation_errors : ndarray, shape (K,).
    idx_truth, idx_estimate : ndarray, shape (K,), the associated pose indices.
    aligned : whether the estimate was aligned first; alignment : ndarray, shape (3,),
    [m, m, rad], the SE(2) transform applied to the estimate (identity when not aligned).
    """

    translation: Statistics
    rotation: Statistics
    translation_errors: NDArray[np.float64]
    rotation_errors: NDArray[np.float64]
    idx_truth: NDArray[np.intp]
    idx_estimate: NDArray[np.intp]
    aligned: bool
    alignment: NDArray[np.float64]

    def to_dict(self) -> dict[str, object]:
        """``{translation_m, rotation_rad, pairs, aligned, alignment: {x, y, yaw}}``."""
        x, y, yaw = (float(v) for v in self.alignment)
        return {
            "translation_m": self.translation.to_dict(),
            "rotation_rad": self.rotation.to_dict(),
            "pairs": int(self.idx_truth.size),
            "aligned": self.aligned,
            "alignment": {"x": x, "y": y, "yaw": yaw},
        }


@dataclass(frozen=True, eq=False)
class RpeResult:
    """Relative pose error over P pose pairs.

    translation : Statistics [m]; rotation : Statistics [rad], of the per-pair errors.
    pairs : ndarray, shape (P, 2), indices (i, j) into the *truth* trajectory.
    delta, unit : the pair spacing, in metres travelled along the truth ("m") or frames.
    """

    translation: Statistics
    rotation: Statistics
    translation_errors: NDArray[np.float64]
    rotation_errors: NDArray[np.float64]
    pairs: NDArray[np.intp]
    delta: float
    unit: str
    all_pairs: bool

    def to_dict(self) -> dict[str, object]:
        """``{translation_m, rotation_rad, pairs, delta, unit, all_pairs}``."""
        return {
            "translation_m": self.translation.to_dict(),
            "rotation_rad": self.rotation.to_dict(),
            "pairs": int(self.pairs.shape[0]),
            "delta": self.delta,
            "unit": self.unit,
            "all_pairs": self.all_pairs,
        }


def _associated(
    truth: Trajectory, estimate: Trajectory, max_difference: float, offset: float
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    idx_t, idx_e = associate(truth.stamps, estimate.stamps, max_difference, offset)
    if idx_t.size == 0:
        raise TrajectoryError(
            f"no matching stamps between truth {truth.name or '(unnamed)'} and estimate "
            f"{estimate.name or '(unnamed)'} within {max_difference} s (offset {offset} s); "
            "check that both use the same clock, or raise the maximum difference"
        )
    return idx_t, idx_e


def ate(
    truth: Trajectory,
    estimate: Trajectory,
    align: bool = False,
    max_difference: float = 0.02,
    offset: float = 0.0,
) -> AteResult:
    """Absolute trajectory error of ``estimate`` against ``truth``.

    max_difference, offset : association settings [s] (``trajectory.associate``; the offset is
    added to the estimate's stamps). align : first align the estimate to the truth with the
    least-squares SE(2) transform over the associated positions.
    Raises TrajectoryError when no stamps associate, or alignment is impossible (fewer than two
    distinct positions).
    """
    idx_t, idx_e = _associated(truth, estimate, max_difference, offset)
    q = truth.poses[idx_t]
    p = estimate.poses[idx_e]
    transform = np.zeros(3)
    if align:
        try:
            transform = geometry.align_se2(p[:, :2], q[:, :2])
        except ValueError as err:
            raise TrajectoryError(f"cannot align {estimate.name or 'the estimate'}: {err}") from err
        p = geometry.compose(transform, p)
    trans = np.hypot(p[:, 0] - q[:, 0], p[:, 1] - q[:, 1])
    rot = np.abs(geometry.wrap_angle(p[:, 2] - q[:, 2]))
    return AteResult(
        translation=Statistics.of(trans),
        rotation=Statistics.of(rot),
        translation_errors=trans,
        rotation_errors=rot,
        idx_truth=idx_t,
        idx_estimate=idx_e,
        aligned=align,
        alignment=transform,
    )


def rpe_pairs(
    truth: Trajectory, delta: float, unit: Literal["m", "frame"] = "m", all_pairs: bool = False
) -> NDArray[np.intp]:
    """Index pairs (i, j) for the RPE, shape (P, 2), chosen on ``truth``.

    unit "frame": ``j = i + delta`` (delta a positive integer). unit "m": j is the first pose
    whose distance travelled along the truth since i is at least ``delta`` [m].
    all_pairs False (evo's default): consecutive, non-overlapping pairs, each starting where
    the previous ended, from pose 0. all_pairs True: one pair for every start i that has a
    partner. (evo's all-pairs metre mode instead takes the j whose distance is nearest delta
    within a tolerance; the two agree in frame mode and in the consecutive mode.)
    """
    n = len(truth)
    if unit == "frame":
        if not (float(delta).is_integer() and delta >= 1):
            raise ValueError(f"delta must be a positive integer for unit 'frame', got {delta!r}")
        step = int(delta)
        starts = np.arange(0, n - step, 1 if all_pairs else step)
        return np.column_stack([starts, starts + step]).astype(np.intp)
    if unit != "m":
        raise ValueError(f"unit must be 'm' or 'frame', got {unit!r}")
    if not (np.isfinite(delta) and delta > 0.0):
        raise ValueError(f"delta must be finite and > 0 [m], got {delta!r}")
    dist = truth.cumulative_distance()
    if all_pairs:
        ends = np.maximum(np.searchsorted(dist, dist + delta, side="left"), np.arange(n) + 1)
        starts = np.flatnonzero(ends < n)
        return np.column_stack([starts, ends[starts]]).astype(np.intp)
    pairs = []
    i = 0
    while True:
        j = max(int(np.searchsorted(dist, dist[i] + delta, side="left")), i + 1)
        if j >= n:
            break
        pairs.append((i, j))
        i = j
    return np.array(pairs, dtype=np.intp).reshape(-1, 2)


def rpe(
    truth: Trajectory,
    estimate: Trajectory,
    delta: float = 1.0,
    unit: Literal["m", "frame"] = "m",
    max_difference: float = 0.02,
    offset: float = 0.0,
    all_pairs: bool = False,
) -> RpeResult:
    """Relative pose error of ``estimate`` against ``truth`` (see the module docstring).

    The trajectories are associated first; pairs come from ``rpe_pairs`` on the associated
    truth, so "frame" counts associated poses. Raises TrajectoryError when no stamps associate
    or no pair fits (the associated truth is shorter than delta).
    """
    idx_t, idx_e = _associated(truth, estimate, max_difference, offset)
    sync_truth = truth.subset(idx_t)
    pairs = rpe_pairs(sync_truth, delta, unit, all_pairs)
    if pairs.shape[0] == 0:
        span = f"{sync_truth.path_length():.3f} m" if unit == "m" else f"{len(sync_truth)} poses"
        raise TrajectoryError(
            f"RPE with delta {delta} {unit} has no pose pairs: the associated truth "
            f"{truth.name or ''} spans only {span}; use a smaller delta"
        )
    q = sync_truth.poses
    p = estimate.poses[idx_e]
    i, j = pairs[:, 0], pairs[:, 1]
    err = geometry.relative(geometry.relative(q[i], q[j]), geometry.relative(p[i], p[j]))
    trans = np.hypot(err[:, 0], err[:, 1])
    rot = np.abs(err[:, 2])
    return RpeResult(
        translation=Statistics.of(trans),
        rotation=Statistics.of(rot),
        translation_errors=trans,
        rotation_errors=rot,
        pairs=idx_t[pairs],
        delta=float(delta),
        unit=unit,
        all_pairs=all_pairs,
    )
