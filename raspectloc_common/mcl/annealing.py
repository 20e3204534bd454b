"""Likelihood tempering for the first update after (re)initialisation.

A coarse start (sigma 2 m, 2 m, 2 rad) spreads 1,000 particles so thinly that few lie within
the few centimetres where the material likelihood peaks; one importance step then keeps a
handful of particles tens of centimetres off, and the filter needs many updates to close the
gap. An SMC sampler (Del Moral, Doucet, Jasra 2006) brings the same scan in gradually instead:
weights L^delta with delta chosen so the effective sample size stays near a target, resampling,
then Metropolis-Hastings random-walk moves that leave prior x L^beta invariant, until beta = 1.
The result is a sample of the same posterior a single importance step targets, with far more
particles near its mode.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from raspectloc_common.geometry import wrap_angle
from raspectloc_common.mcl.resampling import low_variance_resample

LogDensity = Callable[[np.ndarray], np.ndarray]
"""poses (N, 3) -> log density (N,)."""


def temper_step(log_lik: np.ndarray, remaining: float, ess_ratio: float) -> float:
    """Largest delta in (0, remaining] whose weights exp(delta * log_lik) keep ESS >= ratio * N."""
    centred = log_lik - log_lik.max()

    def ess(delta: float) -> float:
        w = np.exp(delta * centred)
        return float(w.sum() ** 2 / np.dot(w, w))

    target = ess_ratio * log_lik.size
    if ess(remaining) >= target:
        return remaining
    lo, hi = 0.0, remaining
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ess(mid) >= target else (lo, mid)
    return max(lo, remaining * 1e-6)


def anneal(
    poses: np.ndarray,
    log_likelihood: LogDensity,
    log_prior: LogDensity,
    rng: np.random.Generator,
    max_stages: int,
    ess_ratio: float,
    mh_steps: int,
    proposal_scale: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Move ``poses`` (N, 3), drawn from the prior, to a sample of prior x likelihood.

    Returns the new poses (N, 3), their log-likelihoods (N,), and the number of stages used.
    If ``max_stages`` runs out before beta reaches 1, the last stage takes the rest at once.
    """
    poses = poses.copy()
    log_lik = log_likelihood(poses)
    beta = 0.0
    stages = 0
    while beta < 1.0:
        stages += 1
        remaining = 1.0 - beta
        delta = remaining if stages == max_stages else temper_step(log_lik, remaining, ess_ratio)
        weights = np.exp(delta * (log_lik - log_lik.max()))
        index = low_variance_resample(weights, poses.shape[0], rng)
        poses, log_lik = poses[index], log_lik[index]
        beta = min(1.0, beta + delta)
        for _ in range(mh_steps):
            poses, log_lik = _mh_move(
                poses, log_lik, beta, log_likelihood, log_prior, rng, proposal_scale
            )
    return poses, log_lik, stages


def _mh_move(poses, log_lik, beta, log_likelihood, log_prior, rng, proposal_scale):
    """One random-walk MH step per particle, invariant for prior x L^beta."""
    spread = np.std(poses, axis=0) * proposal_scale
    spread = np.maximum(spread, [1e-3, 1e-3, 1e-3])
    proposal = poses + rng.standard_normal(poses.shape) * spread
    proposal[:, 2] = wrap_angle(proposal[:, 2])
    proposal_lik = log_likelihood(proposal)
    log_accept = beta * (proposal_lik - log_lik) + log_prior(proposal) - log_prior(poses)
    accept = np.log(rng.random(poses.shape[0])) < log_accept
    poses = np.where(accept[:, None], proposal, poses)
    return poses, np.where(accept, proposal_lik, log_lik)


def gaussian_log_prior(mean: np.ndarray, sigma: np.ndarray) -> LogDensity:
    """log N(mean, diag(sigma^2)) up to a constant, yaw difference wrapped."""
    mean = np.asarray(mean, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)

    def log_prior(poses: np.ndarray) -> np.ndarray:
        d = poses - mean
        d[:, 2] = wrap_angle(d[:, 2])
        return -0.5 * np.sum((d / sigma) ** 2, axis=1)

    return log_prior
