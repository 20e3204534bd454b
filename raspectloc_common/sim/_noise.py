"""Detector noise shared by the simulated probe and the simulated instrument."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def add_cosmic_rays(
    electrons: NDArray[np.float64],
    rate: float,
    amplitude_e: tuple[float, float],
    max_width: int,
    rng: np.random.Generator,
) -> None:
    """Add cosmic-ray spikes in place to ``electrons`` (K, n), an array the caller owns.

    A Poisson(``rate``) number of spikes per row, each 1..``max_width`` bins wide (uniform),
    starting at a uniform bin, of a height uniform in ``amplitude_e`` [e-].
    """
    k, n = electrons.shape
    per_reading = rng.poisson(rate, k)
    total = int(per_reading.sum())
    if total == 0:
        return
    rows = np.repeat(np.arange(k), per_reading)
    width = rng.integers(1, max_width + 1, total)
    start = rng.integers(0, n, total)
    lo, hi = amplitude_e
    height = lo + rng.random(total) * (hi - lo)
    for j in range(max_width):
        use = (j < width) & (start + j < n)
        np.add.at(electrons, (rows[use], start[use] + j), height[use])
