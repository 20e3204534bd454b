"""The five spectral similarity functions, vectorised one (observation) vs many (library).

Observed spectrum ``a``, library spectrum ``b``, n bins on one ``SpectralAxis``. Likelihood
``L = exp(-f^2 / K)`` from the raw distance f unless noted (DESIGN.md "The algorithm"):

- ``sam``: f = arccos(a.b / |a||b|) [rad]; L = exp(-f / sam_k) (the original's form, K 0.2).
- ``kl``: p, q = sum-normalised, then (x + eps) / (1 + n eps); f = sum p log(p/q) [nats]; K 10.
- ``wasserstein``: W1 over the axis of the sum-normalised spectra, sum |CDF_a - CDF_b| dnu
  [cm^-1], equal to scipy.stats.wasserstein_distance(nu, nu, a, b); K 500.
- ``modl2`` (Khan et al.): a, b scaled to sum ``modl2_sum`` (7, the original's library scale,
  which keeps every bin < 1); f^2 = sum c_i (a_i - b_i)^2 with c_i = 1/w where b_i > a_i != 0,
  w where b_i > a_i = 0, 1 otherwise, w = max(a) / (1 - max(a)); K 0.5. f is returned.
- ``slk`` (Conroy et al.): S(a, b) = sum_i [a_i b_i + sum_{|j|<=W} (a_i - a_{i+j})(b_i - b_{i+j})]
  (terms with i + j outside the axis dropped) = a^T G b for a fixed banded G, so one matrix
  product against the precomputed G b. ``distance`` returns the raw S (a
  similarity); the likelihood is the normalised kernel S(a,b) / sqrt(S(a,a) S(b,b)) clipped to
  [0, 1] and raised to ``slk_exponent`` (scale-free, 1 for identical shapes).

All functions take non-negative, finite spectra with at least one positive bin per row.
``Similarity`` holds the library-side work for a fixed map library (the hot path).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from raspectloc_common import _similarity_kernels as _kernels
from raspectloc_common.spectra import SpectralAxis

FUNCTIONS: tuple[str, ...] = ("sam", "kl", "wasserstein", "modl2", "slk")

# Without numba, pairwise (k, m, n) temporaries are built in slabs of at most this many elements
# (8 MiB of float64), so m = 1000 libraries stay bounded in memory.
_CHUNK_ELEMENTS = 1 << 20


@dataclass(frozen=True)
class SimilarityParams:
    """Constants of the five similarity functions (defaults: the original's K)."""

    sam_k: float = 0.2  # SAM: L = exp(-theta / sam_k), theta [rad]
    kl_k: float = 10.0  # KL: L = exp(-KL^2 / kl_k)
    kl_epsilon: float = 1e-5  # KL: additive smoothing per bin of the sum-normalised spectra
    wasserstein_k: float = 500.0  # Wasserstein-1: L = exp(-W^2 / K), W [cm^-1]
    modl2_k: float = 0.5  # Mod.L2: L = exp(-f^2 / K)
    modl2_sum: float = 7.0  # Mod.L2: spectra scaled to this sum before comparing
    slk_window: int = 3  # SLK: neighbourhood half width W [bins]
    slk_exponent: float = 1.0  # SLK: L = clip(normalised kernel, 0, 1) ** exponent

    def __post_init__(self) -> None:
        for name in ("sam_k", "kl_k", "kl_epsilon", "wasserstein_k", "modl2_k", "modl2_sum"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value}")
        if not 0 <= self.slk_window <= 50:
            raise ValueError(f"slk_window: must be in 0..50, got {self.slk_window}")
        if not (np.isfinite(self.slk_exponent) and self.slk_exponent > 0):
            raise ValueError(f"slk_exponent: must be a finite number > 0, got {self.slk_exponent}")


def check_spectra(spectra: object, n: int, name: str) -> tuple[np.ndarray, bool]:
    """``spectra`` as float64 (k, n) plus whether it was 1-D; ValueError says what is wrong."""
    arr = np.asarray(spectra, dtype=np.float64)
    was_1d = arr.ndim == 1
    if was_1d:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != n or arr.shape[0] == 0:
        raise ValueError(
            f"{name}: expected shape (k, {n}) or ({n},) for the axis's {n} points, "
            f"got {np.shape(spectra)}"
        )
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise ValueError(f"{name}: row {int(np.argmin(finite))} contains NaN or infinite values")
    low = arr.min(axis=1)
    if (low < 0).any():
        row = int(np.argmin(low))
        raise ValueError(
            f"{name}: row {row} has a negative value ({low[row]:g}); spectra must "
            "be >= 0 (clip after baseline removal)"
        )
    high = arr.max(axis=1)
    if (high <= 0).any():
        raise ValueError(f"{name}: row {int(np.argmin(high))} is all zero (no signal to compare)")
    return arr, was_1d


class Similarity:
    """One similarity function against a fixed library, with the library-side work done once.

    library : ndarray, shape (m, n), spectra on ``axis``; copied, never modified.
    ``likelihood(observed)`` / ``distance(observed)``: observed (k, n) -> (k, m), or (n,) -> (m,).
    """

    def __init__(
        self,
        name: str,
        library: np.ndarray,
        axis: SpectralAxis,
        params: SimilarityParams | None = None,
        validate: bool = True,
    ) -> None:
        if name not in FUNCTIONS:
            raise ValueError(f"name: unknown similarity function {name!r} (one of {FUNCTIONS})")
        if not isinstance(axis, SpectralAxis):
            raise ValueError(f"axis: expected a SpectralAxis, got {type(axis).__name__}")
        self.name, self.axis = name, axis
        self.params = params or SimilarityParams()
        if validate:
            lib, was_1d = check_spectra(library, axis.n, "library")
        else:
            lib = np.asarray(library, dtype=np.float64)
            was_1d = lib.ndim == 1
            lib = lib[None, :] if was_1d else lib
        if was_1d:
            raise ValueError(f"library: expected shape (m, {axis.n}), got {np.shape(library)}")
        self.m = lib.shape[0]
        self._lib = getattr(self, f"_prepare_{name}")(lib)
        self._compiled = self._compiled_args() if _kernels.available else None

    def distance(self, observed: np.ndarray, validate: bool = True) -> np.ndarray:
        """Raw distance (SAM rad, KL nats, W1 cm^-1, Mod.L2 f; SLK: raw kernel S), (k, m)."""
        a, was_1d = self._observed(observed, validate)
        d = getattr(self, f"_distance_{self.name}")(a)
        return d[0] if was_1d else d

    def likelihood(self, observed: np.ndarray, validate: bool = True) -> np.ndarray:
        """Likelihood in [0, 1] of each observation under each library spectrum, (k, m)."""
        a, was_1d = self._observed(observed, validate)
        if self._compiled is not None:
            blocks = min(_kernels.numba.get_num_threads(), a.shape[0])
            code, *library_side = self._compiled
            lik = _kernels.likelihood_rows(code, np.ascontiguousarray(a), *library_side, blocks)
        else:
            lik = self._likelihood_numpy(a)
        return lik[0] if was_1d else lik

    def _likelihood_numpy(self, a: np.ndarray) -> np.ndarray:
        p = self.params
        if self.name == "slk":
            lik = np.clip(self._slk_cosine(a), 0.0, 1.0) ** p.slk_exponent
        else:
            d = getattr(self, f"_distance_{self.name}")(a)
            if self.name == "sam":
                lik = np.exp(-d / p.sam_k)
            else:
                k = {"kl": p.kl_k, "wasserstein": p.wasserstein_k, "modl2": p.modl2_k}[self.name]
                lik = np.exp(-(d * d) / k)
        return lik

    def _compiled_args(self) -> tuple:
        """``_kernels.likelihood_rows``' arguments but the observations and the block count:
        (function code, lib, lib_norm, dx, k, param, window)."""
        p, none = self.params, np.zeros(0)
        lib, lib_norm, dx = self._lib, none, none
        if self.name == "sam":
            k, param = p.sam_k, 0.0
        elif self.name == "kl":
            k, param = p.kl_k, p.kl_epsilon
        elif self.name == "wasserstein":
            k, param, dx = p.wasserstein_k, 0.0, np.asarray(self.axis.spacing, float)
        elif self.name == "modl2":
            k, param = p.modl2_k, p.modl2_sum
        else:  # G b as rows, and sqrt(S(b, b))
            lib, lib_norm, k, param = self._lib[0].T, self._lib[1], 1.0, p.slk_exponent
        lib = np.ascontiguousarray(lib, dtype=np.float64)
        return (FUNCTIONS.index(self.name), lib, lib_norm, dx, float(k), float(param),
                int(p.slk_window))  # fmt: skip

    def _observed(self, observed: np.ndarray, validate: bool) -> tuple[np.ndarray, bool]:
        if validate:
            return check_spectra(observed, self.axis.n, "observed")
        a = np.asarray(observed, dtype=np.float64)
        return (a[None, :], True) if a.ndim == 1 else (a, False)

    # SAM -----------------------------------------------------------------------------------
    def _prepare_sam(self, lib: np.ndarray) -> np.ndarray:
        return lib / np.linalg.norm(lib, axis=1, keepdims=True)

    def _distance_sam(self, a: np.ndarray) -> np.ndarray:
        cos = (a / np.linalg.norm(a, axis=1, keepdims=True)) @ self._lib.T
        return np.arccos(np.clip(cos, -1.0, 1.0))

    # KL ------------------------------------------------------------------------------------
    def _smooth(self, x: np.ndarray) -> np.ndarray:
        eps = self.params.kl_epsilon
        return (x / x.sum(axis=1, keepdims=True) + eps) / (1.0 + x.shape[1] * eps)

    def _prepare_kl(self, lib: np.ndarray) -> np.ndarray:
        return np.log(self._smooth(lib))

    def _distance_kl(self, a: np.ndarray) -> np.ndarray:
        p = self._smooth(a)
        # sum p log p - p . log q for every library q: one matrix product.
        d = np.einsum("ij,ij->i", p, np.log(p))[:, None] - p @ self._lib.T
        return np.maximum(d, 0.0)  # rounding can dip a self-match just below 0

    # Wasserstein-1 -------------------------------------------------------------------------
    def _cdf(self, x: np.ndarray) -> np.ndarray:
        c = np.cumsum(x[:, :-1], axis=1)
        return c / x.sum(axis=1, keepdims=True)

    def _prepare_wasserstein(self, lib: np.ndarray) -> np.ndarray:
        return self._cdf(lib)

    def _distance_wasserstein(self, a: np.ndarray) -> np.ndarray:
        ca, cb, dx = self._cdf(a), self._lib, self.axis.spacing
        if _kernels.available:
            return _kernels.wasserstein_cdf(ca, cb, dx)
        out = np.empty((a.shape[0], self.m))
        for sl in _row_slabs(a.shape[0], self.m * dx.size):
            out[sl] = np.abs(ca[sl, None, :] - cb[None, :, :]) @ dx
        return out

    # Mod.L2 --------------------------------------------------------------------------------
    def _scale_modl2(self, x: np.ndarray) -> np.ndarray:
        return x * (self.params.modl2_sum / x.sum(axis=1, keepdims=True))

    def _prepare_modl2(self, lib: np.ndarray) -> np.ndarray:
        return self._scale_modl2(lib)

    def _distance_modl2(self, a: np.ndarray) -> np.ndarray:
        a = self._scale_modl2(a)
        # w = max(a)/(1 - max(a)); the cap keeps w finite for a spectrum with >= 99.9 % of its
        # mass in one bin (never the case on the dataset: max 0.44 at sum 7).
        top = np.minimum(a.max(axis=1), 0.999)
        w = top / (1.0 - top)
        # Weight where b > a: 1/w on bins with a != 0, w on bins with a == 0.
        c_up = np.where(a != 0, 1.0 / w[:, None], w[:, None])
        b = self._lib
        if _kernels.available:
            return np.sqrt(_kernels.modl2_sq(a, c_up, b))
        out = np.empty((a.shape[0], self.m))
        for sl in _row_slabs(a.shape[0], b.size):
            diff = b[None, :, :] - a[sl, None, :]
            c = np.where(diff > 0, c_up[sl, None, :], 1.0)
            out[sl] = np.einsum("kmn,kmn->km", c * diff, diff)
        return np.sqrt(out)

    # SLK -----------------------------------------------------------------------------------
    # S(a, b) = a^T G b with G = I + 2 sum_j D_j^T D_j (D_j: lag-j differences; lags +j and -j
    # give the same product). The library side G b is precomputed, so S is one matrix product.
    def _self_kernel(self, x: np.ndarray) -> np.ndarray:
        s = np.einsum("ij,ij->i", x, x)
        for j in range(1, self.params.slk_window + 1):
            d = x[:, j:] - x[:, :-j]
            s += 2.0 * np.einsum("ij,ij->i", d, d)
        return s

    def _prepare_slk(self, lib: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = lib.copy()
        for j in range(1, self.params.slk_window + 1):
            d = lib[:, j:] - lib[:, :-j]
            g[:, j:] += 2.0 * d
            g[:, :-j] -= 2.0 * d
        return np.ascontiguousarray(g.T), np.sqrt(self._self_kernel(lib))

    def _distance_slk(self, a: np.ndarray) -> np.ndarray:
        return a @ self._lib[0]

    def _slk_cosine(self, a: np.ndarray) -> np.ndarray:
        # S(a, a) > 0 for any non-zero a (it includes sum a_i^2), so no division by zero.
        norm_a = np.sqrt(self._self_kernel(a))
        return (a @ self._lib[0]) / (norm_a[:, None] * self._lib[1][None, :])


def _row_slabs(k: int, per_row: int) -> list[slice]:
    step = max(1, _CHUNK_ELEMENTS // max(per_row, 1))
    return [slice(i, min(i + step, k)) for i in range(0, k, step)]


def likelihood(
    name: str,
    observed: np.ndarray,
    library: np.ndarray,
    axis: SpectralAxis,
    params: SimilarityParams | None = None,
) -> np.ndarray:
    """Likelihood in [0, 1] of observed (k, n) (or (n,)) under library (m, n) -> (k, m) (or (m,))."""
    return Similarity(name, library, axis, params).likelihood(observed)


def distance(
    name: str,
    observed: np.ndarray,
    library: np.ndarray,
    axis: SpectralAxis,
    params: SimilarityParams | None = None,
) -> np.ndarray:
    """Raw distance (similarity S for ``slk``) of observed (k, n) vs library (m, n) -> (k, m)."""
    return Similarity(name, library, axis, params).distance(observed)
