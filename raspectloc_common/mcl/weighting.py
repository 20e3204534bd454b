"""Per-particle weight from per-reading likelihoods.

Fusion of the range and material models per reading, ``fusion``:
- ``product`` (default): ``p_ir = P_range_ir^eps_range * P_material_ir^eps_material``, a product
  of likelihoods with the eps as exponents (log p = eps_R log P_R + eps_m log P_m). eps 1/0 is
  range only, 0/1 materials only, 0.5/0.5 the geometric mean of the two (the evidence of one
  sensor's worth, shared), 1/1 the full product of two independent sensors. Each model is a
  normalised likelihood (see ``sensors``), so the scales of the two never decide which wins.
- ``paper_sum``: ``p_ir = eps_R P_range_ir + eps_m P_material_ir``, the RaSpectLoc paper's
  additive mixture, kept for reproducing it. The range terms are densities [1/m] (up to about
  8 for sigma_hit 0.05 m) and the material terms probabilities, so the mix is scale dependent.

Combination over readings, ``combination``:
- ``sum_of_cubes`` (AMCL, and the original RaSpectLoc): w_i = 1 + sum_r p_ir^3, a heuristic that
  keeps weights from collapsing but throws away most of the information in many readings; or
- ``tempered_product``: log w_i = sum_r tau log p_ir with tau the per-reading temperature: the
  log-likelihood of independent readings, tempered because neighbouring bearings are strongly
  correlated (they see the same wall). tau is applied per reading, so the same readings split
  into any number of scans give the same total.
Readings without evidence for a model have P = 1 there (log 0: no contribution).
Both return log-weights (N,) so the filter can work in the log domain without underflow.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

COMBINATIONS = ("tempered_product", "sum_of_cubes")
FUSIONS = ("product", "paper_sum")
_TINY = 1e-300


def fused_log(
    p_range: np.ndarray | None,
    p_material: np.ndarray | None,
    eps_range: float,
    eps_material: float,
    fusion: str = "product",
) -> np.ndarray:
    """log p_ir (N, R) of the fused per-reading likelihood; a model not in use is None, eps 0."""
    terms = []
    for eps, term in ((eps_range, p_range), (eps_material, p_material)):
        if eps == 0.0:
            continue
        if term is None:
            raise ValueError("a model with a non-zero eps has no probabilities")
        terms.append((eps, term))
    if not terms:
        raise ValueError("eps_range and eps_material: at least one must be positive")
    if fusion == "product":
        out = None
        for eps, term in terms:
            part = eps * np.log(np.maximum(term, _TINY))
            out = part if out is None else out + part
        return out
    if fusion == "paper_sum":
        return np.log(np.maximum(sum(eps * term for eps, term in terms), _TINY))
    raise ValueError(f"fusion: unknown {fusion!r} (choose from {', '.join(FUSIONS)})")


def combine(
    p_range: np.ndarray | None,
    p_material: np.ndarray | None,
    eps_range: float,
    eps_material: float,
    combination: str,
    temperature: float,
    fusion: str = "product",
) -> np.ndarray:
    """Log-weights (N,) from per-reading likelihoods (N, R) of the range and material models.

    ``temperature``: the per-reading exponent tau of the tempered product. A model that is not
    in use is passed as None and its eps must be 0.
    """
    log_p = fused_log(p_range, p_material, eps_range, eps_material, fusion)
    if combination == "sum_of_cubes":
        return np.log1p(np.sum(np.exp(3.0 * log_p), axis=1))
    if combination == "tempered_product":
        return temperature * np.sum(log_p, axis=1)
    raise ValueError(
        f"combination: unknown {combination!r} (choose from {', '.join(COMBINATIONS)})"
    )


def reading_terms(
    p: np.ndarray, eps: float, combination: str, fusion: str = "product"
) -> np.ndarray:
    """What ``combine`` sums over readings, for the likelihoods ``p`` of a lone model with
    weight ``eps``: log p^eps (tempered product) or its cube (sum of cubes). Applied to a small
    table (categories, cells) rather than to every (particle, reading) pair; ``finish`` turns
    the sums into log-weights."""
    log_p = fused_log(p, None, eps, 0.0, fusion)
    if combination == "sum_of_cubes":
        return np.exp(3.0 * log_p)
    if combination == "tempered_product":
        return log_p
    raise ValueError(
        f"combination: unknown {combination!r} (choose from {', '.join(COMBINATIONS)})"
    )


def finish(sums: np.ndarray, combination: str, temperature: float) -> np.ndarray:
    """Log-weights (N,) from per-particle sums of ``reading_terms``."""
    if combination == "sum_of_cubes":
        return np.log1p(sums)
    return temperature * sums


def combine_categorical(
    table: np.ndarray,
    summed: Callable[[np.ndarray], np.ndarray],
    eps: float,
    combination: str,
    temperature: float,
    fusion: str = "product",
) -> np.ndarray:
    """``combine`` for a lone categorical model: P_ir = table[r, category_ir].

    table (R, K); ``summed(per_beam)`` returns sum_r per_beam[r, category_ir] (N,). Same result
    as ``combine(None, P, 0, eps, ...)``, but the non-linearity is applied to the small table
    once rather than to every (particle, beam) pair.
    """
    return finish(summed(reading_terms(table, eps, combination, fusion)), combination, temperature)
