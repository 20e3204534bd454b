"""Per-particle weight from per-reading probabilities.

``p_ir = eps_range * P_range_ir + eps_material * P_material_ir``, then either
- ``sum_of_cubes`` (AMCL, and the original RaSpectLoc): w_i = 1 + sum_r p_ir^3, a heuristic that
  keeps weights from collapsing but throws away most of the information in many readings; or
- ``tempered_product``: log w_i = temperature * sum_r log p_ir, the log-likelihood of independent
  readings, tempered because neighbouring bearings are strongly correlated (they see the same
  wall), so treating them as independent would make the filter over-confident.
Both return log-weights (N,) so the filter can work in the log domain without underflow.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

COMBINATIONS = ("tempered_product", "sum_of_cubes")


def combine(
    p_range: np.ndarray | None,
    p_material: np.ndarray | None,
    eps_range: float,
    eps_material: float,
    combination: str,
    temperature: float,
) -> np.ndarray:
    """Log-weights (N,) from per-reading probabilities (N, R) of the range and material models.

    A model that is not in use is passed as None and its eps must be 0.
    """
    p = None
    for eps, term in ((eps_range, p_range), (eps_material, p_material)):
        if eps == 0.0:
            continue
        if term is None:
            raise ValueError("a model with a non-zero eps has no probabilities")
        p = eps * term if p is None else p + eps * term
    if p is None:
        raise ValueError("eps_range and eps_material: at least one must be positive")
    if combination == "sum_of_cubes":
        return np.log1p(np.sum(p**3, axis=1))
    if combination == "tempered_product":
        return temperature * np.sum(np.log(np.maximum(p, 1e-300)), axis=1)
    raise ValueError(
        f"combination: unknown {combination!r} (choose from {', '.join(COMBINATIONS)})"
    )


def combine_categorical(
    table: np.ndarray,
    summed: Callable[[np.ndarray], np.ndarray],
    eps: float,
    combination: str,
    temperature: float,
) -> np.ndarray:
    """``combine`` for a lone categorical model: P_ir = table[r, category_ir].

    table (R, K); ``summed(per_beam)`` returns sum_r per_beam[r, category_ir] (N,). Same result
    as ``combine(None, P, 0, eps, ...)``, but the non-linearity is applied to the small table
    once rather than to every (particle, beam) pair.
    """
    if combination == "sum_of_cubes":
        return np.log1p(summed((eps * table) ** 3))
    if combination == "tempered_product":
        return summed(temperature * np.log(np.maximum(eps * table, 1e-300)))
    raise ValueError(
        f"combination: unknown {combination!r} (choose from {', '.join(COMBINATIONS)})"
    )
