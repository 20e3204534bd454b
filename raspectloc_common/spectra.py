"""Spectral axis and the preprocessing pipeline applied to map spectra and observations.

Pipeline order (``Preprocessor.apply``): resample -> despike -> baseline -> clip -> normalise.
Despiking comes first because a cosmic spike would pull a least-squares baseline up.

Despiking and the default ``modpoly`` baseline run per row in compiled kernels
(``_spectra_kernels``, numba), with numpy versions giving the same results when numba is
missing (``_despike``, ``_baseline``); the pybaselines methods run row by row. Timings and the
classification accuracy behind the defaults: benchmarks/reports/2026-12-14-preprocessing.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from raspectloc_common._baseline import BaselineRemover
from raspectloc_common._despike import despike_numpy

BaselineMethod = Literal["none", "modpoly", "asls", "airpls", "snip"]
Normalisation = Literal["none", "sum", "max", "vector"]
_DEFAULT_MAX_ITER = {"modpoly": 3, "asls": 100, "airpls": 100}  # see BaselineParams.max_iter


@dataclass(frozen=True, eq=False)
class SpectralAxis:
    """Raman shift axis.

    wavenumbers : ndarray, shape (n,), [cm^-1], strictly increasing and finite.
    """

    wavenumbers: np.ndarray

    def __post_init__(self) -> None:
        wn = np.asarray(self.wavenumbers, dtype=np.float64)
        if wn.ndim != 1 or wn.size < 2:
            raise ValueError(
                f"wavenumbers: expected a 1-D array of at least 2 values, got shape {wn.shape}"
            )
        if not np.all(np.isfinite(wn)):
            raise ValueError("wavenumbers: contains NaN or infinite values")
        if np.any(np.diff(wn) <= 0):
            i = int(np.argmax(np.diff(wn) <= 0))
            raise ValueError(
                f"wavenumbers: not strictly increasing at index {i + 1} ({wn[i]} -> {wn[i + 1]})"
            )
        wn = wn.copy()
        wn.setflags(write=False)
        object.__setattr__(self, "wavenumbers", wn)

    @classmethod
    def linear(cls, start: float, stop: float, n: int) -> SpectralAxis:
        """Evenly spaced axis from ``start`` to ``stop`` cm^-1 inclusive, ``n`` points."""
        return cls(np.linspace(start, stop, int(n)))

    @property
    def n(self) -> int:
        return int(self.wavenumbers.size)

    @property
    def min(self) -> float:
        return float(self.wavenumbers[0])

    @property
    def max(self) -> float:
        return float(self.wavenumbers[-1])

    @property
    def spacing(self) -> np.ndarray:
        """Gaps between neighbouring points, shape (n - 1,), [cm^-1]."""
        return np.diff(self.wavenumbers)

    @property
    def weights(self) -> np.ndarray:
        """Trapezoid-rule bin widths, shape (n,), [cm^-1]: ``weights @ y`` integrates y."""
        d = self.spacing
        w = np.zeros(self.n)
        w[:-1] += d / 2
        w[1:] += d / 2
        return w

    def same_as(self, other: SpectralAxis, atol: float = 1e-6) -> bool:
        """True when both axes have the same points (within ``atol`` cm^-1)."""
        return self.n == other.n and bool(
            np.allclose(self.wavenumbers, other.wavenumbers, rtol=0, atol=atol)
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SpectralAxis) and self.same_as(other)

    def __hash__(self) -> int:
        return hash((self.n, round(self.min, 6), round(self.max, 6)))

    def __len__(self) -> int:
        return self.n


def as_spectra(spectra: object, n: int, name: str = "spectra") -> tuple[np.ndarray, bool]:
    """``spectra`` as a float64 (k, n) array (a view where possible) and whether it was 1-D.

    Raises ValueError naming ``name`` for a wrong shape or NaN/inf values.
    """
    arr = np.asarray(spectra, dtype=np.float64)
    was_1d = arr.ndim == 1
    if was_1d:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != n:
        raise ValueError(f"{name}: expected shape (k, {n}) or ({n},), got {np.shape(spectra)}")
    if not np.isfinite(arr).all():
        row = int(np.argmax(~np.isfinite(arr).all(axis=1)))
        raise ValueError(f"{name}: row {row} contains NaN or infinite values")
    return arr, was_1d


def resample(
    spectra: np.ndarray, from_axis: SpectralAxis, to_axis: SpectralAxis, fill: float | None = None
) -> np.ndarray:
    """Linear interpolation of ``spectra`` (k, from_axis.n) onto ``to_axis``: (k, to_axis.n).

    Target points outside ``from_axis`` raise ValueError naming both ranges, unless ``fill``
    is given (then they take that value). A 1-D input gives a 1-D output.
    """
    y, was_1d = as_spectra(spectra, from_axis.n)
    x, t = from_axis.wavenumbers, to_axis.wavenumbers
    tol = 1e-9 * (from_axis.max - from_axis.min)
    outside = (t < from_axis.min - tol) | (t > from_axis.max + tol)
    if outside.any() and fill is None:
        raise ValueError(
            f"to_axis: range {to_axis.min:g}..{to_axis.max:g} cm^-1 lies outside from_axis "
            f"range {from_axis.min:g}..{from_axis.max:g} cm^-1 (pass fill= to allow it)"
        )
    tc = np.clip(t, x[0], x[-1])
    hi = np.clip(np.searchsorted(x, tc, side="right"), 1, x.size - 1)
    frac = (tc - x[hi - 1]) / (x[hi] - x[hi - 1])
    out = y[:, hi - 1] * (1.0 - frac) + y[:, hi] * frac
    if outside.any():
        out[:, outside] = fill
    return out[0] if was_1d else out


@dataclass(frozen=True)
class BaselineParams:
    """Baseline removal: algorithm name (pybaselines' names) and its parameters."""

    # Default modpoly order 5 (chosen before the kernels: 22 ms then for 361 x 512, asls 131,
    # airpls 127): residual at the shot-noise floor; order 3 left broad residue that broke
    # Wasserstein matching (benchmarks/reports/2026-12-14-similarity.md).
    method: BaselineMethod = "modpoly"  # modpoly, asls, airpls, snip (pybaselines) or none
    poly_order: int = 5  # modpoly: polynomial order (Lieber & Mahadevan-Jansen 2003)
    lam: float = 1e5  # asls/airpls: Whittaker smoothing lambda (Eilers 2003), index-based
    p: float = 0.01  # asls: asymmetry weight for points above the baseline
    half_window: int = 40  # snip: max half window [bins] (Ryan et al. 1988)
    # None: 3 refits for modpoly, 100 for asls and airpls. Modpoly's 3 gives 2.3 ms for the
    # whole pipeline on (361, 512) with the kernels and the best classification accuracy that
    # still removes fluorescence to the test's bound (fewer refits scored higher but left
    # twice the residue; 100, the old default, scored lowest for Wasserstein and Mod.L2: 0.934
    # and 0.962 against 0.958 and 0.979); benchmarks/reports/2026-12-14-preprocessing.md.
    max_iter: int | None = None  # modpoly/asls/airpls: iteration cap (None: per method)
    tol: float = 1e-3  # modpoly/asls/airpls: exit criterion (pybaselines' meaning)

    def __post_init__(self) -> None:
        if not 0 <= self.poly_order <= 10:
            raise ValueError(f"poly_order: must be in 0..10, got {self.poly_order}")
        if not self.lam > 0:
            raise ValueError(f"lam: must be > 0, got {self.lam}")
        if not 0 < self.p < 1:
            raise ValueError(f"p: must be in (0, 1), got {self.p}")
        if self.half_window < 1:
            raise ValueError(f"half_window: must be >= 1, got {self.half_window}")
        if self.max_iter is not None and self.max_iter < 1:
            raise ValueError(f"max_iter: must be >= 1 or None, got {self.max_iter}")

    @property
    def iterations(self) -> int:
        """The iteration cap in force: ``max_iter``, or the method's default when None."""
        if self.max_iter is not None:
            return self.max_iter
        return _DEFAULT_MAX_ITER.get(self.method, 1)
        if not self.tol > 0:
            raise ValueError(f"tol: must be > 0, got {self.tol}")


@dataclass(frozen=True)
class DespikeParams:
    """Cosmic-ray removal after Whitaker & Hayes (2018): modified z-score of first differences.

    A spike is a run of at most ``max_width`` points entered by one rise and left by one fall
    whose modified z-scores exceed ``threshold``, with the differences just outside the run
    below it. Plain Whitaker-Hayes (every point next to an outlying difference) flattened up to
    9 % of the dataset's clean spectra, whose Raman peaks are only 4-6 bins wide; with the
    isolation test no point of the eight dataset spectra is touched while every simulated
    cosmic spike is caught. Spikes within 2 bins of either end, or on a steep peak flank, are
    missed. Spike points become the mean of the non-spike points within ``window`` bins.
    """

    enabled: bool = True  # Whitaker-Hayes despiking on or off
    threshold: float = 8.0  # modified z-score limit on first differences
    window: int = 3  # half width [bins] of the replacement neighbourhood
    max_width: int = 3  # widest spike [bins]; cosmic rays hit 1-3 detector columns (the sim presets make 1-3)

    def __post_init__(self) -> None:
        if not self.threshold > 0:
            raise ValueError(f"threshold: must be > 0, got {self.threshold}")
        if self.window < 1:
            raise ValueError(f"window: must be >= 1, got {self.window}")
        if not 1 <= self.max_width <= 5:
            raise ValueError(f"max_width: must be in 1..5, got {self.max_width}")


@dataclass(frozen=True)
class ResampleParams:
    """Common target axis: ``n`` evenly spaced points from ``start`` to ``stop`` cm^-1."""

    start: float
    stop: float
    n: int

    def __post_init__(self) -> None:
        if not self.stop > self.start:
            raise ValueError(f"stop: must exceed start ({self.start}), got {self.stop}")
        if self.n < 2:
            raise ValueError(f"n: must be >= 2, got {self.n}")

    def axis(self) -> SpectralAxis:
        return SpectralAxis.linear(self.start, self.stop, self.n)


@dataclass(frozen=True)
class PreprocessingParams:
    """The preprocessing pipeline; YAML maps onto it with ``config.from_mapping``."""

    resample: ResampleParams | None = None  # None: keep the input axis
    despike: DespikeParams = field(default_factory=DespikeParams)  # cosmic-ray removal
    baseline: BaselineParams = field(default_factory=BaselineParams)  # fluorescence removal
    # Set values < 0 to 0 after baseline removal (and those within rounding of 0: below 1e-10
    # of the row's largest |value|, so a flat or saturated row becomes all zero).
    clip_negative: bool = True  # negatives (and rounding noise) after the baseline become 0
    normalise: Normalisation = "sum"  # none, sum, max or vector (unit length)

    def __post_init__(self) -> None:
        if self.normalise not in ("none", "sum", "max", "vector"):
            raise ValueError(f"normalise: unknown {self.normalise!r}")
        if self.baseline.method not in ("none", "modpoly", "asls", "airpls", "snip"):
            raise ValueError(f"baseline.method: unknown {self.baseline.method!r}")


def despike(spectra: np.ndarray, params: DespikeParams | None = None) -> np.ndarray:
    """Whitaker-Hayes despiking of ``spectra`` (k, n) -> new (k, n) array; see DespikeParams."""
    params = params or DespikeParams()
    y = np.asarray(spectra, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] < 3:
        raise ValueError(f"spectra: expected shape (k, n >= 3), got {y.shape}")
    args = (params.threshold, params.window, params.max_width)
    if _compiled().available:
        return _compiled().despike_rows(np.ascontiguousarray(y), *args)
    return despike_numpy(y, *args)


def normalise(spectra: np.ndarray, how: Normalisation) -> np.ndarray:
    """Scale each row of ``spectra`` (k, n) to unit sum, max, or L2 norm -> new (k, n) array.

    A row whose scale is not positive (all zero, or a non-positive sum) becomes all zero,
    never NaN; the similarity functions then reject it as an all-zero spectrum.
    """
    y = np.asarray(spectra, dtype=np.float64)
    if how == "none":
        return y.copy()
    if how == "sum":
        scale = y.sum(axis=1, keepdims=True)
    elif how == "max":
        scale = np.abs(y).max(axis=1, keepdims=True)
    elif how == "vector":
        scale = np.sqrt(np.einsum("ij,ij->i", y, y))[:, None]
    else:
        raise ValueError(f"how: unknown normalisation {how!r} (none, sum, max, vector)")
    return np.divide(y, scale, out=np.zeros_like(y), where=scale > 0)


class Preprocessor:
    """The preprocessing pipeline for spectra on ``axis`` (one object per input axis).

    Build once (it precomputes the resampling, polynomial and pybaselines setup) and call
    ``apply`` for map spectra and observations alike. ``output_axis`` is the result's axis.
    With numba and a ``none`` or ``modpoly`` baseline, despike -> baseline -> clip ->
    normalise run as one compiled pass per row (2.3 ms for (361, 512) against 73 ms before).
    """

    def __init__(self, params: PreprocessingParams, axis: SpectralAxis) -> None:
        self.params = params
        self.axis = axis
        self.output_axis = params.resample.axis() if params.resample else axis
        self._baseline = BaselineRemover(params.baseline, self.output_axis)
        # One compiled pass per row when every stage has a kernel (the default pipeline).
        self._fused = _compiled().available and params.baseline.method in ("none", "modpoly")

    def apply(self, spectra: np.ndarray) -> np.ndarray:
        """spectra : (k, axis.n) or (axis.n,) -> new array (k, output_axis.n) or (output_axis.n,).

        Never mutates the input. Raises ValueError for a wrong shape or NaN/inf values.
        """
        y, was_1d = as_spectra(spectra, self.axis.n)
        p = self.params
        if p.resample is not None:
            y = resample(y, self.axis, self.output_axis)
        if self._fused:
            y = self._apply_fused(y)
            return y[0] if was_1d else y
        if p.despike.enabled:
            y = despike(y, p.despike)
        resid = y - self._baseline(y)
        if p.clip_negative:
            floor = _compiled().CLIP_FLOOR * np.abs(y).max(axis=1, keepdims=True)
            resid = np.where(resid > floor, resid, 0.0)
        y = resid
        y = normalise(y, p.normalise)
        return y[0] if was_1d else y

    def _apply_fused(self, y: np.ndarray) -> np.ndarray:
        p, b = self.params, self.params.baseline
        ds = p.despike
        spike_args = (float(ds.threshold), ds.window if ds.enabled else 0, ds.max_width)
        qt = self._baseline.qt if b.method == "modpoly" else np.empty((0, y.shape[1]))
        norm = _NORM_CODES[p.normalise]
        return _compiled().pipeline_rows(
            np.ascontiguousarray(y), spike_args, qt, b.iterations, b.tol, p.clip_negative, norm
        )


_NORM_CODES = {"none": 0, "sum": 1, "max": 2, "vector": 3}


def signal_rows(spectra: np.ndarray) -> np.ndarray:
    """bool (k,): the rows of ``spectra`` (k, n) with a positive value and no NaN or
    infinity, the rows a similarity function can compare."""
    y = np.asarray(spectra, dtype=np.float64)
    if y.ndim == 2 and _compiled().available:
        return _compiled().signal_mask(np.ascontiguousarray(y))
    return np.any(y > 0, axis=1) & np.all(np.isfinite(y), axis=1)


def _compiled():
    """The numba kernels, imported on first use: numba imports scipy, and the probe's import
    path (messages -> spectra) must stay free of it."""
    from raspectloc_common import _spectra_kernels

    return _spectra_kernels
