"""Resampling: effective sample size, low-variance resampling and KLD-adaptive particle counts.

References: Thrun, Burgard, Fox, "Probabilistic Robotics" (2005), Table 4.4 (low-variance
sampler) and Table 8.4 (KLD-sampling, Fox 2003). The KLD bound uses the real standard normal
quantile z_{1-delta} (about 2.33 for delta = 0.01), not the probability itself as the original
RaSpectLoc code did (kld_z = 0.99).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from raspectloc_common.mcl import _kernels


def effective_sample_size(weights: np.ndarray) -> float:
    """ESS = 1 / sum(w_i^2) of normalised weights ``weights`` (N,); in [1, N]."""
    w = np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"weights: must sum to a positive finite number, got {total}")
    w = w / total
    return float(1.0 / np.dot(w, w))


def normalise_log_weights(log_weights: np.ndarray) -> tuple[float, np.ndarray]:
    """(log sum_i exp(l_i), weights exp(l_i) / that sum) of log-weights ``log_weights`` (N,)
    with a finite largest entry, shifted by that entry (no overflow or underflow to all zero).

    The shift by the largest term replaces np.logaddexp.reduce (a log1p and an exp per entry)
    and a second exp: 0.041 against 0.012 ms at 1,000 particles, 4.3 against 1.1 ms at 100,000
    (benchmarks/reports/2026-12-18-hot-paths.md); the sums agree to the last bits (tests).
    """
    peak = float(log_weights.max())
    shifted = np.exp(log_weights - peak)
    total = float(shifted.sum())
    return peak + math.log(total), shifted / total


def low_variance_resample(weights: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (count,) drawn by the low-variance (systematic) sampler from ``weights`` (N,).

    One uniform offset, ``count`` evenly spaced pointers: each index i is drawn between
    floor(count * w_i) and ceil(count * w_i) times, so the draw is unbiased with minimal variance.
    """
    w = np.asarray(weights, dtype=np.float64)
    if count <= 0:
        raise ValueError(f"count: must be positive, got {count}")
    total = w.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError(f"weights: must sum to a positive finite number, got {total}")
    offset = rng.random()
    if _kernels.available:
        # One compiled merge walk instead of the cumulative array and a binary search per
        # pointer: the same indices, 0.070 -> 0.030 ms at 1,000 particles and 3.0 -> 0.71 ms
        # at 100,000 (benchmarks/reports/2026-12-18-hot-paths.md).
        return _kernels.systematic_indices(np.ascontiguousarray(w), float(total), offset,
                                           int(count))  # fmt: skip
    cumulative = np.cumsum(w / total)
    cumulative[-1] = 1.0  # guard against round-off leaving the last pointer unmatched
    pointers = (offset + np.arange(count)) / count
    return np.searchsorted(cumulative, pointers, side="right").clip(0, w.size - 1)


def normal_quantile(probability: float) -> float:
    """Upper standard-normal quantile z with P(Z <= z) = ``probability`` (0.99 -> 2.326)."""
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability: must lie in (0, 1), got {probability}")
    return NormalDist().inv_cdf(probability)


def kld_bound(bins: np.ndarray | int, epsilon: float, z: float) -> np.ndarray:
    """KLD-sampling particle count for ``bins`` occupied histogram bins (Fox 2003, Eq. 9).

    n = (k - 1) / (2 epsilon) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z)^3, for k > 1.
    ``z`` is the standard normal quantile of 1 - delta. Returns an array like ``bins``.
    """
    k = np.asarray(bins, dtype=np.float64)
    km1 = np.maximum(k - 1.0, 1e-12)
    a = 2.0 / (9.0 * km1)
    n = km1 / (2.0 * epsilon) * (1.0 - a + np.sqrt(a) * z) ** 3
    return np.where(k > 1, np.ceil(n), 1.0)


@dataclass(frozen=True)
class KldParams:
    """KLD-adaptive particle count settings (nav2_amcl names where they exist)."""

    min_particles: int = 500
    """Lower bound on the particle count (nav2: min_particles)."""
    max_particles: int = 5000
    """Upper bound on the particle count (nav2: max_particles)."""
    pf_err: float = 0.01
    """KL-divergence error bound epsilon (nav2: pf_err)."""
    pf_z: float = 0.99
    """Probability 1 - delta; converted to the normal quantile (about 2.33) (nav2: pf_z)."""
    bin_size_xy: float = 0.5
    """Histogram bin edge in x and y [m] (AMCL uses 0.5 m)."""
    bin_size_yaw: float = np.deg2rad(10.0)
    """Histogram bin edge in yaw [rad] (AMCL uses 10 degrees)."""

    def __post_init__(self) -> None:
        if self.min_particles < 1:
            raise ValueError(f"min_particles: must be >= 1, got {self.min_particles}")
        if self.max_particles < self.min_particles:
            raise ValueError(
                f"max_particles: must be >= min_particles ({self.min_particles}), got {self.max_particles}"
            )
        if not 0.0 < self.pf_err < 1.0:
            raise ValueError(f"pf_err: must lie in (0, 1), got {self.pf_err}")
        if not 0.5 < self.pf_z < 1.0:
            raise ValueError(f"pf_z: must lie in (0.5, 1), got {self.pf_z}")
        if self.bin_size_xy <= 0 or self.bin_size_yaw <= 0:
            raise ValueError("bin_size_xy and bin_size_yaw: must be positive")


def kld_resample(
    poses: np.ndarray, weights: np.ndarray, params: KldParams, rng: np.random.Generator
) -> np.ndarray:
    """Indices of a KLD-adaptive resample of ``poses`` (N, 3) with ``weights`` (N,).

    Draws ``max_particles`` candidates with the low-variance sampler, puts them in random
    order (so the count does not depend on the sampler's sorted order), and keeps the shortest
    prefix whose length reaches the KLD bound for the number of histogram bins it occupies.
    """
    candidates = low_variance_resample(weights, params.max_particles, rng)
    candidates = candidates[rng.permutation(candidates.size)]
    drawn = poses[candidates]
    keys = np.stack(
        [
            np.floor(drawn[:, 0] / params.bin_size_xy),
            np.floor(drawn[:, 1] / params.bin_size_xy),
            np.floor(np.mod(drawn[:, 2], 2 * np.pi) / params.bin_size_yaw),
        ],
        axis=1,
    ).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    new_bin = np.zeros(candidates.size, dtype=np.int64)
    new_bin[first] = 1
    occupied = np.cumsum(new_bin)
    needed = kld_bound(occupied, params.pf_err, normal_quantile(params.pf_z))
    count = np.arange(1, candidates.size + 1)
    enough = (count >= needed) & (count >= params.min_particles)
    n = int(np.argmax(enough)) + 1 if enough.any() else candidates.size
    return candidates[:n]
