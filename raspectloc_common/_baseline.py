"""Baseline estimation behind ``spectra.Preprocessor`` (see BaselineParams for the methods).

``modpoly`` runs per row in the compiled ``_compiled().modpoly_rows`` (numpy's batched
fallback below when numba is missing); both follow pybaselines 1.2.1's ``Baseline.modpoly``
(the same iterations and exit test, checked against it in tests). ``asls``, ``airpls`` and
``snip`` call one ``pybaselines.Baseline`` object (built once per axis) row by row, which
is 5-10x slower (benchmarks/reports/2026-12-14-similarity.md). A batched Whittaker solve
through scipy's ``solveh_banded`` on the stacked rows was tried and was slower still (15 ms
per solve for 361 x 512), so it is not used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from raspectloc_common.spectra import BaselineParams, SpectralAxis


class BaselineRemover:
    """Baseline estimate for (k, n) rows on one axis, with the per-axis setup done once."""

    def __init__(self, params: BaselineParams, axis: SpectralAxis) -> None:
        self.params = params
        self.n = axis.n
        if params.method == "modpoly":
            x = axis.wavenumbers
            u = 2.0 * (x - x[0]) / (x[-1] - x[0]) - 1.0  # pybaselines maps x onto [-1, 1]
            # Orthonormal columns spanning the same polynomials as pybaselines' Vandermonde
            # matrix (Legendre columns keep the QR well conditioned at order 10).
            q, _ = np.linalg.qr(np.polynomial.legendre.legvander(u, params.poly_order))
            self._q = q
            self.qt = np.ascontiguousarray(q.T)  # (order + 1, n), for the kernels
        elif params.method in ("asls", "airpls", "snip"):
            from pybaselines import Baseline

            self._pyb = Baseline(axis.wavenumbers, check_finite=False, assume_sorted=True)

    def __call__(self, y: np.ndarray) -> np.ndarray:
        """Baselines of the rows of y (k, n) -> new (k, n) array; y is not modified."""
        m = self.params.method
        if m == "none":
            return np.zeros_like(y)
        if m == "modpoly":
            p = self.params
            if _compiled().available:
                y = np.ascontiguousarray(y, dtype=np.float64)
                return _compiled().modpoly_rows(y, self.qt, p.iterations, p.tol)
            return self._modpoly_numpy(y)
        return np.array([self._one_row(r) for r in y]).reshape(y.shape)

    def _one_row(self, row: np.ndarray) -> np.ndarray:
        p = self.params
        if p.method == "asls":
            return self._pyb.asls(row, lam=p.lam, p=p.p, max_iter=p.iterations, tol=p.tol)[0]
        if p.method == "airpls":
            return self._pyb.airpls(row, lam=p.lam, max_iter=p.iterations, tol=p.tol)[0]
        return self._pyb.snip(row, max_half_window=p.half_window)[0]

    def _modpoly_numpy(self, y: np.ndarray) -> np.ndarray:
        """Modified polyfit (Lieber 2003) on all rows at once: refit to min(y, fit) until
        |new - old| / |old| < tol per row, at most max_iter refits (pybaselines' loop)."""
        p = self.params
        q, qt = self._q, self.qt
        work = np.array(y, dtype=np.float64)
        base = (work @ q) @ qt
        active = np.arange(y.shape[0])
        for _ in range(p.iterations):
            cur = np.minimum(work[active], base[active])
            work[active] = cur
            new = (cur @ q) @ qt
            change = _row_norm(new - base[active]) / np.maximum(_row_norm(base[active]), 1e-300)
            base[active] = new
            active = active[change >= p.tol]
            if active.size == 0:
                break
        return base


def _row_norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def _compiled():
    """The numba kernels, imported on first use: numba imports scipy, and the probe's import
    path (messages -> spectra) must stay free of it."""
    from raspectloc_common import _spectra_kernels

    return _spectra_kernels
