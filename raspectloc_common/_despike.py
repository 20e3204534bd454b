"""numpy version of the Whitaker-Hayes despiking in ``spectra.despike`` (see DespikeParams).

Used when numba is missing; the compiled ``_spectra_kernels.despike_rows`` gives the same
points and values (checked in tests) about 10x faster (benchmarks/reports/
2026-12-14-preprocessing.md).
"""

from __future__ import annotations

import numpy as np


def despike_numpy(y: np.ndarray, threshold: float, window: int, max_width: int) -> np.ndarray:
    """Despiked copy of y (k, n >= 3), float64."""
    d = np.diff(y, axis=1)
    med = np.median(d, axis=1, keepdims=True)
    mad = np.median(np.abs(d - med), axis=1, keepdims=True)
    # A row with MAD 0 (flat or mostly flat) has no usable noise scale: no spikes there.
    z = np.divide(0.6745 * (d - med), mad, out=np.zeros_like(d), where=mad > 0)
    up, down, quiet = z > threshold, z < -threshold, np.abs(z) < threshold
    spike = np.zeros(y.shape, dtype=bool)
    n = y.shape[1]
    for w in range(1, max_width + 1):
        # Run y[i : i + w], i in 2..n - w - 2: rise d[i - 1], fall d[i + w - 1], and quiet
        # d[i - 2], d[i + w] on either side. Real peaks rise over several outlying steps.
        hit = up[:, 1 : n - w - 2] & down[:, w + 1 : n - 2]
        hit &= quiet[:, : n - w - 3] & quiet[:, w + 2 : n - 1]
        for j in range(w):
            spike[:, 2 + j : n - w - 1 + j] |= hit
    if not spike.any():
        return y.copy()
    good = (~spike).astype(np.float64)
    sums = _window_sum(y * good, window)
    counts = _window_sum(good, window)
    repl = np.divide(sums, counts, out=y.copy(), where=counts > 0)
    return np.where(spike, repl, y)


def _window_sum(a: np.ndarray, h: int) -> np.ndarray:
    """Sum of ``a`` (k, n) over index windows [i - h, i + h] clipped to the row."""
    # Direct sums of 2h + 1 shifted slices, not cumsum differences: those cancel digits on
    # large counts and made the replacement differ from the compiled kernel's in the last bits.
    k, n = a.shape
    out = np.zeros((k, n))
    for s in range(-h, h + 1):
        lo, hi = max(0, -s), min(n, n - s)
        out[:, lo:hi] += a[:, lo + s : hi + s]
    return out
