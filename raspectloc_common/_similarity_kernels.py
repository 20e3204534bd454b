"""Compiled pairwise kernels for the similarity functions that numpy cannot vectorise cheaply.

Wasserstein-1 and Mod.L2 need an element-wise non-linearity on every (observation, library,
bin) triple, so numpy builds (k, m, n) temporaries; these fused loops avoid them (measured in
benchmarks/reports/2026-12-14-similarity.md). Single-threaded: the host's cores are shared with
ray casting. ``available`` is False when numba is not installed; callers then use numpy.

``likelihood_rows`` is the filter's hot path: every function's likelihood of a scan's spectra
in one compiled pass per row (the observation's own transform, then the m library rows, all in
one row's scratch buffer), rows split over the threads. The numpy versions in ``similarity``
build several (k, n) temporaries per call: 1.1-2.6x slower on one thread for 361 x 512
against 8 spectra (benchmarks/reports/2026-12-17-hot-paths.md).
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

    # Codes of likelihood_rows' ``function`` (similarity.FUNCTIONS order).
    SAM, KL, WASSERSTEIN, MODL2, SLK = range(5)

    @numba.njit(cache=True, fastmath=True)
    def _dot(a: np.ndarray, b: np.ndarray) -> float:
        s = 0.0
        for t in range(a.size):
            s += a[t] * b[t]
        return s

    @numba.njit(cache=True, fastmath=True)
    def _total(a: np.ndarray) -> float:
        s = 0.0
        for t in range(a.size):
            s += a[t]
        return s

    @numba.njit(cache=True, fastmath=True)
    def _abs_diff_dot(a: np.ndarray, b: np.ndarray, dx: np.ndarray) -> float:
        s = 0.0
        for t in range(a.size):
            s += abs(a[t] - b[t]) * dx[t]
        return s

    @numba.njit(cache=True, fastmath=True)
    def _modl2_pair(a: np.ndarray, c_up: np.ndarray, b: np.ndarray) -> float:
        s = 0.0
        for t in range(a.size):
            d = b[t] - a[t]
            c = c_up[t] if d > 0 else 1.0
            s += c * d * d
        return s

    @numba.njit(cache=True, fastmath=True)
    def _slk_self(a: np.ndarray, window: int) -> float:
        s = _dot(a, a)
        for j in range(1, window + 1):
            for t in range(a.size - j):
                d = a[t + j] - a[t]
                s += 2.0 * d * d
        return s

    @numba.njit(cache=True)
    def _likelihood_row(function, a, lib, lib_norm, dx, k, param, window, buf, buf2, out):
        """One observation a (n,) against the prepared library -> out (m,); see
        ``likelihood_rows``. buf, buf2: (n,) scratch."""
        m, n = lib.shape[0], a.size
        if function == SAM:
            norm = np.sqrt(_dot(a, a))
            for j in range(m):
                c = min(max(_dot(a, lib[j]) / norm, -1.0), 1.0)
                out[j] = np.exp(-np.arccos(c) / k)
        elif function == KL:
            inv, scale = 1.0 / _total(a), 1.0 / (1.0 + n * param)
            plogp = 0.0
            for t in range(n):
                p = (a[t] * inv + param) * scale
                buf[t] = p
                plogp += p * np.log(p)
            for j in range(m):
                d = max(plogp - _dot(buf, lib[j]), 0.0)
                out[j] = np.exp(-(d * d) / k)
        elif function == WASSERSTEIN:
            inv, c = 1.0 / _total(a), 0.0
            for t in range(n - 1):
                c += a[t]
                buf[t] = c * inv
            cdf = buf[: n - 1]
            for j in range(m):
                d = _abs_diff_dot(cdf, lib[j], dx)
                out[j] = np.exp(-(d * d) / k)
        elif function == MODL2:
            scale, top = param / _total(a), 0.0
            for t in range(n):
                buf[t] = a[t] * scale
                top = max(top, buf[t])
            top = min(top, 0.999)
            w = top / (1.0 - top)
            for t in range(n):
                buf2[t] = 1.0 / w if buf[t] != 0 else w
            for j in range(m):
                out[j] = np.exp(-_modl2_pair(buf, buf2, lib[j]) / k)
        else:  # SLK: lib holds G b per library row, lib_norm sqrt(S(b, b)), param the exponent
            norm = np.sqrt(_slk_self(a, window))
            for j in range(m):
                c = min(max(_dot(a, lib[j]) / (norm * lib_norm[j]), 0.0), 1.0)
                out[j] = c**param

    @numba.njit(cache=True, parallel=True)
    def likelihood_rows(function, a, lib, lib_norm, dx, k, param, window, blocks):
        """Likelihood (k_obs, m) of every row of a (k_obs, n) under the prepared library.

        function: SAM (lib: unit rows; k: sam_k), KL (lib: log of the smoothed library;
        param: kl_epsilon), WASSERSTEIN (lib: library CDFs (m, n - 1); dx: bin widths),
        MODL2 (lib: library at sum param = modl2_sum), SLK (lib: G b rows; lib_norm;
        param: slk_exponent; window: slk_window). Rows are split into ``blocks`` ranges, one
        per thread, each with its own scratch.
        """
        rows, n = a.shape
        out = np.empty((rows, lib.shape[0]))
        for b in numba.prange(blocks):
            buf, buf2 = np.empty(n), np.empty(n)
            for r in range(b * rows // blocks, (b + 1) * rows // blocks):
                _likelihood_row(function, a[r], lib, lib_norm, dx, k, param, window, buf,
                                buf2, out[r])  # fmt: skip
        return out
