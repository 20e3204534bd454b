"""Compiled per-row kernels for despiking and the modpoly baseline (``spectra.Preprocessor``).

The numpy versions (``_despike.py``, ``_baseline.py``) spend their time in two ``np.median``
sorts per call and in fancy-indexed copies of the still-active rows at every modpoly
iteration; these loops treat one row at a time in buffers that stay in the L1 cache
(benchmarks/reports/2026-12-14-preprocessing.md has the timings). Single-threaded: the host's
cores are shared with ray casting. ``available`` is False when numba is not installed; callers
then use the numpy versions, which give the same results.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is part of the "all" extra
    numba = None

available = numba is not None
# Residuals at most this fraction of the row's largest |value| are rounding noise of the
# baseline fit (about n * 2.2e-16 for a flat row) and clip to zero with the negatives, so that a
# flat or saturated reading becomes all zero instead of normalised noise.
CLIP_FLOOR = 1e-10
_TINY = float(np.finfo(np.float64).tiny)  # pybaselines' floor on the exit test's denominator

if numba is not None:

    @numba.njit(cache=True)
    def _partition(a: np.ndarray, lo: int, hi: int, p: float, strict: bool) -> int:
        """Move a[lo:hi] values < p (<= p when not strict) to the front; returns their end.

        Branch-free (always swap, advance on the comparison): the comparisons on noisy
        spectra are unpredictable, and mispredicted branches made a textbook quickselect
        three times slower.
        """
        s = lo
        for i in range(lo, hi):
            v = a[i]
            a[i] = a[s]
            a[s] = v
            s += (v < p) if strict else (v <= p)
        return s

    @numba.njit(cache=True)
    def _select(a: np.ndarray, m: int, k: int) -> float:
        """k-th smallest of a[:m] (quickselect; reorders a[:m] so a[:k] <= result)."""
        lo, hi = 0, m
        while hi - lo > 1:
            x, y, z = a[lo], a[(lo + hi) // 2], a[hi - 1]
            p = max(min(x, y), min(max(x, y), z))  # median of three
            s = _partition(a, lo, hi, p, True)
            if k < s:
                hi = s
            elif s > lo:
                lo = s
            else:  # p is the least value left: split off the values equal to it
                e = _partition(a, s, hi, p, False)
                if k < e or e == lo:  # e == lo: p is NaN (no value compares), stop there
                    return p
                lo = e
        return a[lo]

    @numba.njit(cache=True)
    def _median(a: np.ndarray, m: int) -> float:
        """numpy's median of a[:m] (mean of the two middle values when m is even).

        A sample-bracketed select (Floyd & Rivest) and a two-buffer branch-free partition
        were tried: no faster on 511 values (0.53 and 0.92 ms against 0.57 ms per 361 rows).
        """
        k = m // 2
        upper = _select(a, m, k)
        if m % 2 == 1:
            return upper
        lower = a[0]
        for i in range(1, k):  # after the select, a[:k] holds the k smallest values
            lower = max(lower, a[i])
        return 0.5 * (lower + upper)

    @numba.njit(cache=True)
    def _spike_mask(d: np.ndarray, z: np.ndarray, t: float, max_width: int, spike: np.ndarray):
        """Mark isolated rise-fall runs (see ``DespikeParams``); returns whether any was found."""
        n = spike.size
        found = False
        for w in range(1, max_width + 1):
            # Run y[i : i + w]: rise d[i - 1], fall d[i + w - 1], quiet d[i - 2] and d[i + w].
            for i in range(2, n - w - 1):
                if z[i - 1] > t and z[i + w - 1] < -t and abs(z[i - 2]) < t and abs(z[i + w]) < t:
                    for j in range(w):
                        spike[i + j] = True
                    found = True
        return found

    @numba.njit(cache=True, fastmath=True)
    def _no_spike_possible(
        d: np.ndarray, med: float, t: float, max_width: int, dev: np.ndarray, cand: np.ndarray
    ) -> bool:
        """True when no rise-fall pair can pass ``t``, judged without the MAD's selection.

        A hit needs a rise and a fall both beyond t * mad / 0.6745 from the median and quiet
        neighbours nearer than that, so with x the largest min(rise, fall) excess among such
        candidates the MAD must be below y = 0.6745 x / t; and mad >= y when fewer than half
        of |d - med| lie below y, which one counting pass decides. All but the spiked rows of
        a scan are cleared here (the factor 1 + 1e-9 keeps rounding on the safe side), which
        skips the second selection. dev, cand: scratch of d's size (separate arrays, or
        LLVM cannot rule out aliasing and leaves the candidate loop scalar, 50 % slower).
        """
        m = d.size
        for i in range(m):
            dev[i] = d[i] - med
        cand[:] = 0.0
        for w in range(1, max_width + 1):
            # Rise d[i], fall d[i + w], i in 1..m - w - 2, through views indexed from 0:
            # indices that may look negative to LLVM (i - 1) kept this loop scalar, 2x slower.
            k = m - w - 2
            rise, fall = dev[1 : 1 + k], dev[1 + w : 1 + w + k]
            before, after, c = dev[:k], dev[w + 2 : w + 2 + k], cand[1 : 1 + k]
            for j in range(k):
                edge = min(rise[j], -fall[j])
                # The quiet neighbours must deviate less than the edges (z is monotone in
                # d - med), which rules out the tips of Raman peaks.
                quiet = max(abs(before[j]), abs(after[j]))
                c[j] = max(c[j], edge if quiet < edge else 0.0)
        x = _max4(cand)
        if not x > 0:
            return True
        y = 0.6745 * x / t * (1.0 + 1e-9)
        below = 0
        for i in range(m):
            below += abs(dev[i]) < y
        return below <= (m - 1) // 2

    @numba.njit(cache=True, fastmath=True)
    def _max4(a: np.ndarray, absolute: bool = False) -> float:
        """max(a) (of |a| when absolute) with four accumulators: a one-accumulator max loop
        does not vectorise and ran three times slower."""
        x0 = x1 = x2 = x3 = abs(a[0]) if absolute else a[0]
        n4 = a.size - a.size % 4
        for i in range(0, n4, 4):
            a0, a1, a2, a3 = a[i], a[i + 1], a[i + 2], a[i + 3]
            if absolute:
                a0, a1, a2, a3 = abs(a0), abs(a1), abs(a2), abs(a3)
            x0, x1, x2, x3 = max(x0, a0), max(x1, a1), max(x2, a2), max(x3, a3)
        for i in range(n4, a.size):
            x0 = max(x0, abs(a[i]) if absolute else a[i])
        return max(max(x0, x1), max(x2, x3))

    @numba.njit(cache=True)
    def _despike_row(row, out, t, window, max_width, d, buf, z, cand, spike) -> None:
        """Despiked row -> out (n,); d, buf, z, cand (n - 1,) and spike (n,) are scratch."""
        n = row.size
        out[:] = row
        for i in range(n - 1):
            d[i] = row[i + 1] - row[i]
            buf[i] = d[i]
        med = _median(buf, n - 1)
        if _no_spike_possible(d, med, t, max_width, z, cand):
            return
        for i in range(n - 1):
            buf[i] = abs(d[i] - med)
        mad = _median(buf, n - 1)
        if not mad > 0:  # flat or mostly flat row: no noise scale, no spikes
            return
        for i in range(n - 1):
            z[i] = 0.6745 * (d[i] - med) / mad
        spike[:] = False
        if not _spike_mask(d, z, t, max_width, spike):
            return
        for p in range(n):
            if spike[p]:
                s, c = 0.0, 0
                for q in range(max(0, p - window), min(n, p + window + 1)):
                    if not spike[q]:
                        s += row[q]
                        c += 1
                if c > 0:
                    out[p] = s / c

    @numba.njit(cache=True)
    def despike_rows(y: np.ndarray, threshold: float, window: int, max_width: int) -> np.ndarray:
        """Whitaker-Hayes despiking of every row of y (k, n) -> new (k, n); see DespikeParams."""
        k, n = y.shape
        out = np.empty((k, n))
        d, buf, z, cand = np.empty(n - 1), np.empty(n - 1), np.empty(n - 1), np.empty(n - 1)
        spike = np.zeros(n, dtype=np.bool_)
        for r in range(k):
            _despike_row(y[r], out[r], threshold, window, max_width, d, buf, z, cand, spike)
        return out

    @numba.njit(cache=True, fastmath=True)
    def _project(qt: np.ndarray, w: np.ndarray, c: np.ndarray) -> None:
        """c = qt @ w (coefficients of w in the orthonormal basis rows of qt)."""
        for j in range(qt.shape[0]):
            s = 0.0
            for i in range(w.size):
                s += qt[j, i] * w[i]
            c[j] = s

    @numba.njit(cache=True, fastmath=True)
    def _expand(qt: np.ndarray, c: np.ndarray, b: np.ndarray) -> None:
        """b = qt.T @ c (the polynomial with coefficients c)."""
        b[:] = 0.0
        for j in range(qt.shape[0]):
            cj = c[j]
            for i in range(b.size):
                b[i] += qt[j, i] * cj

    # The default order (5: six basis rows) written out: the generic loops above make 12
    # passes over the row per refit, these two (min with the fit, then the projection), with
    # the six coefficients and six accumulators in registers; 1.4x faster on 361 x 512
    # (benchmarks/reports/2026-12-17-hot-paths.md). The same sums, so the baselines
    # agree with the generic loops to rounding (1e-15 relative).
    @numba.njit(cache=True, fastmath=True)
    def _min_with_fit6(qt: np.ndarray, c: np.ndarray, w: np.ndarray) -> None:
        """w = min(w, qt.T @ c) for six rows."""
        c0, c1, c2, c3, c4, c5 = c[0], c[1], c[2], c[3], c[4], c[5]
        q0, q1, q2, q3, q4, q5 = qt[0], qt[1], qt[2], qt[3], qt[4], qt[5]
        for i in range(w.size):
            fit = q0[i] * c0 + q1[i] * c1 + q2[i] * c2 + q3[i] * c3 + q4[i] * c4 + q5[i] * c5
            w[i] = min(w[i], fit)

    @numba.njit(cache=True, fastmath=True)
    def _project6(qt: np.ndarray, w: np.ndarray, c: np.ndarray) -> None:
        """c = qt @ w for six rows, in one pass over w."""
        q0, q1, q2, q3, q4, q5 = qt[0], qt[1], qt[2], qt[3], qt[4], qt[5]
        a0 = a1 = a2 = a3 = a4 = a5 = 0.0
        for i in range(w.size):
            v = w[i]
            a0 += q0[i] * v
            a1 += q1[i] * v
            a2 += q2[i] * v
            a3 += q3[i] * v
            a4 += q4[i] * v
            a5 += q5[i] * v
        c[0], c[1], c[2], c[3], c[4], c[5] = a0, a1, a2, a3, a4, a5

    @numba.njit(cache=True, fastmath=True)
    def _expand6(qt: np.ndarray, c: np.ndarray, b: np.ndarray) -> None:
        """b = qt.T @ c for six rows, in one pass."""
        c0, c1, c2, c3, c4, c5 = c[0], c[1], c[2], c[3], c[4], c[5]
        q0, q1, q2, q3, q4, q5 = qt[0], qt[1], qt[2], qt[3], qt[4], qt[5]
        for i in range(b.size):
            b[i] = q0[i] * c0 + q1[i] * c1 + q2[i] * c2 + q3[i] * c3 + q4[i] * c4 + q5[i] * c5

    @numba.njit(cache=True)
    def _modpoly_row(row, b, qt, max_iter, tol, w, c, cn) -> None:
        """Modpoly baseline of row (n,) -> b (n,); w (n,), c and cn (order + 1,) scratch.

        pybaselines' loop: fit, then refit to min(w, fit) until |new - old| / |old| < tol or
        max_iter refits. The rows of qt are orthonormal, so that ratio of two baselines equals
        the ratio of their coefficient vectors and the exit test costs O(order), not O(n);
        the fit itself is needed only where w is clipped to it and for the result.
        """
        six = qt.shape[0] == 6
        w[:] = row
        if six:
            _project6(qt, w, c)
        else:
            _project(qt, w, c)
        for _ in range(max_iter):
            if six:
                _min_with_fit6(qt, c, w)
                _project6(qt, w, cn)
            else:
                _expand(qt, c, b)
                for i in range(w.size):
                    w[i] = min(w[i], b[i])
                _project(qt, w, cn)
            num, den = 0.0, 0.0
            for j in range(c.size):
                num += (cn[j] - c[j]) ** 2
                den += c[j] ** 2
                c[j] = cn[j]
            if np.sqrt(num) / max(np.sqrt(den), _TINY) < tol:
                break
        if six:
            _expand6(qt, c, b)
        else:
            _expand(qt, c, b)

    @numba.njit(cache=True)
    def modpoly_rows(y: np.ndarray, qt: np.ndarray, max_iter: int, tol: float) -> np.ndarray:
        """Modpoly baselines of the rows of y (k, n) -> (k, n).

        qt : (order + 1, n), orthonormal rows spanning the polynomials on the axis.
        """
        k, n = y.shape
        base = np.empty((k, n))
        w, c, cn = np.empty(n), np.empty(qt.shape[0]), np.empty(qt.shape[0])
        for r in range(k):
            _modpoly_row(y[r], base[r], qt, max_iter, tol, w, c, cn)
        return base

    @numba.njit(cache=True, fastmath=True)
    def _finish_row(x: np.ndarray, floor: float, norm: int) -> None:
        """In place: values <= floor become 0 (floor < 0: no clipping), then scale to unit
        sum (1), max |x| (2) or L2 norm (3); a row whose scale is not positive becomes zero
        (as ``spectra.normalise``)."""
        if floor >= 0:
            for i in range(x.size):
                x[i] = x[i] if x[i] > floor else 0.0
        if norm == 0:
            return
        s = 0.0
        if norm == 1:
            for i in range(x.size):
                s += x[i]
        elif norm == 2:
            s = _max4(x, True)
        else:
            for i in range(x.size):
                s += x[i] * x[i]
            s = np.sqrt(s)
        if s > 0:
            inv = 1.0 / s
            for i in range(x.size):
                x[i] *= inv
        else:
            x[:] = 0.0

    @numba.njit(cache=True)
    def signal_mask(y: np.ndarray) -> np.ndarray:
        """bool (k,): rows of y (k, n) with a value > 0 and none NaN or infinite, in one pass
        without temporaries (numpy's any and all made two (k, n) arrays;
        benchmarks/reports/2026-12-18-hot-paths-cast.md has both)."""
        k, n = y.shape
        out = np.empty(k, dtype=np.bool_)
        for r in range(k):
            positive, finite = False, True
            for i in range(n):
                v = y[r, i]
                positive |= v > 0.0
                finite &= math.isfinite(v)
            out[r] = positive and finite
        return out

    def pipeline_rows(y, spike_args, qt, max_iter, tol, clip, norm) -> np.ndarray:
        """despike -> modpoly (skipped when qt has no rows) -> clip -> normalise, per row.

        y (k, n) -> new (k, n). spike_args: (threshold, window, max_width) or window 0 for
        no despiking; norm: 0 none, 1 sum, 2 max, 3 vector. One row at a time stays in the
        L1 cache, and the only allocation is the result: the numpy tail alone (subtract,
        clip, normalise: three (k, n) temporaries) took 0.6 ms for (361, 512). Rows are
        independent, so they are split into one block per thread (each with its own scratch
        buffers) and run on all cores.
        """
        blocks = min(numba.get_num_threads(), max(y.shape[0], 1))
        return _pipeline_parallel(y, spike_args, qt, max_iter, tol, clip, norm, blocks)

    @numba.njit(cache=True, parallel=True)
    def _pipeline_parallel(y, spike_args, qt, max_iter, tol, clip, norm, blocks) -> np.ndarray:
        k = y.shape[0]
        out = np.empty(y.shape)
        for j in numba.prange(blocks):
            _pipeline_block(y, out, j * k // blocks, (j + 1) * k // blocks, spike_args, qt,
                            max_iter, tol, clip, norm)  # fmt: skip
        return out

    @numba.njit(cache=True)
    def _pipeline_block(y, out, lo, hi, spike_args, qt, max_iter, tol, clip, norm) -> None:
        """``pipeline_rows`` for rows lo..hi-1, written into ``out``."""
        n = y.shape[1]
        t, window, max_width = spike_args
        d, buf, z, cand = np.empty(n - 1), np.empty(n - 1), np.empty(n - 1), np.empty(n - 1)
        spike = np.zeros(n, dtype=np.bool_)
        clean, b, w = np.empty(n), np.empty(n), np.empty(n)
        c, cn = np.empty(qt.shape[0]), np.empty(qt.shape[0])
        for r in range(lo, hi):
            if window > 0:
                _despike_row(y[r], clean, t, window, max_width, d, buf, z, cand, spike)
            else:
                clean[:] = y[r]
            if qt.shape[0] > 0:
                _modpoly_row(clean, b, qt, max_iter, tol, w, c, cn)
                for i in range(n):
                    out[r, i] = clean[i] - b[i]
            else:
                out[r] = clean
            # The clip floor (CLIP_FLOOR) scales with the row before the baseline.
            floor = CLIP_FLOOR * _max4(clean, True) if clip else -1.0
            _finish_row(out[r], floor, norm)
