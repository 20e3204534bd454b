"""Compiled pairwise kernels for the similarity functions that numpy cannot vectorise cheaply.

Wasserstein-1 and Mod.L2 need an element-wise non-linearity on every (observation, library,
bin) triple, so numpy builds (k, m, n) temporaries; these fused loops avoid them (measured in
benchmarks/reports/2026-12-14-similarity.md). Single-threaded: the host's cores are shared with
ray casting. ``available`` is False when numba is not installed; callers then use numpy.
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is part of the "all" extra
    numba = None

available = numba is not None

if numba is not None:

    @numba.njit(cache=True, fastmath=True)
    def wasserstein_cdf(ca: np.ndarray, cb: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """sum_t |ca[i, t] - cb[j, t]| dx[t] for all i, j: (k, m)."""
        k, m, n = ca.shape[0], cb.shape[0], ca.shape[1]
        out = np.empty((k, m))
        for i in range(k):
            for j in range(m):
                s = 0.0
                for t in range(n):
                    s += abs(ca[i, t] - cb[j, t]) * dx[t]
                out[i, j] = s
        return out

    @numba.njit(cache=True, fastmath=True)
    def modl2_sq(a: np.ndarray, c_up: np.ndarray, b: np.ndarray) -> np.ndarray:
        """sum_t c (b[j, t] - a[i, t])^2 with c = c_up[i, t] where b > a, else 1: (k, m)."""
        k, m, n = a.shape[0], b.shape[0], a.shape[1]
        out = np.empty((k, m))
        for i in range(k):
            for j in range(m):
                s = 0.0
                for t in range(n):
                    d = b[j, t] - a[i, t]
                    c = c_up[i, t] if d > 0 else 1.0
                    s += c * d * d
                out[i, j] = s
        return out
