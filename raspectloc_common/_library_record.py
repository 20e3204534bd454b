"""A library spectrum from a recording: the mean of the readings that faced one material.

``record_spectrum`` reads the probe scans (key ``probe/scan``) of a recording and keeps the
readings taken between two times and, optionally, at bearings in an interval (robot frame).
Per reading, in this order:

1. usable: has_spectrum, not flagged invalid, laser on (laser_power_mw > 0);
2. dark: the mean of the laser-off readings in the same time window (any bearing), if any, is
   subtracted (without them the dark level is a constant the baseline removal takes away);
3. the project's preprocessing (``spectra.Preprocessor``: Whitaker-Hayes despiking, then the
   modpoly baseline), without clipping or normalisation, then each reading scaled to unit sum
   (readings at other ranges differ in intensity only). A reading with no signal left (sum
   <= 0) is rejected;
4. outliers: r_i, the Pearson correlation of reading i with the per-bin median of all, is
   compared with the median of the r; a reading is rejected when r_i < median(r) - max(k *
   1.4826 MAD(r), min_drop) (k = ``reject_k`` 5, min_drop 0.05): another material, a reading
   half on an edge, a saturated or blocked reading;
5. the mean of the rest, scaled to a peak of 1, resampled onto the target axis (np.interp).

SNR: the mean's peak over its noise, estimated with DER_SNR (Stoehr et al. 2008): sigma =
1.482602 / sqrt(6) * median |2 f_i - f_(i-2) - f_(i+2)|, which sees white noise and not smooth
Raman bands; it grows as sqrt(readings) for shot-noise-limited readings.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from raspectloc_common import keys
from raspectloc_common import messages as msgs
from raspectloc_common.errors import MapError
from raspectloc_common.spectra import (
    BaselineParams,
    DespikeParams,
    PreprocessingParams,
    Preprocessor,
    SpectralAxis,
    resample,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecordParams:
    """Selecting, cleaning and averaging a recording's readings into a library spectrum."""

    baseline: BaselineParams = field(default_factory=BaselineParams)
    """Baseline removal applied to every reading (the filter's default: modpoly order 5)."""
    despike: bool = True
    """Remove cosmic rays with the project's Whitaker-Hayes despiking."""
    reject_k: float = 5.0
    """Outlier rule: reject r_i < median(r) - max(reject_k * 1.4826 MAD(r), reject_min_drop)."""
    reject_min_drop: float = 0.05
    """Smallest correlation drop below the median that rejects a reading."""
    min_readings: int = 1
    """Fewest readings that must remain after rejection."""

    def __post_init__(self) -> None:
        if not self.reject_k > 0:
            raise ValueError(f"reject_k: must be > 0, got {self.reject_k}")
        if not 0 <= self.reject_min_drop <= 2:
            raise ValueError(f"reject_min_drop: must lie in [0, 2], got {self.reject_min_drop}")
        if self.min_readings < 1:
            raise ValueError(f"min_readings: must be >= 1, got {self.min_readings}")


@dataclass(frozen=True)
class RecordedSpectrum:
    """What ``record_spectrum`` found: the spectrum (n,) on ``axis`` and its statistics."""

    spectrum: np.ndarray
    axis: SpectralAxis
    used: int
    """Readings averaged."""
    rejected: int
    """Readings rejected as outliers or for having no signal."""
    dark: int
    """Laser-off readings subtracted as the dark level."""
    snr: float
    window_ns: tuple[int, int]
    """Absolute stamps [ns] of the selection window."""
    considered: int
    """Usable readings in the time window and bearing interval (used + rejected)."""
    integration_time_s: float
    probe_id: str


def der_snr_noise(y: np.ndarray) -> float:
    """DER_SNR noise estimate of a spectrum (n,) (Stoehr et al. 2008)."""
    y = np.asarray(y, dtype=np.float64)
    if y.size < 5:
        return float("nan")
    return float(1.482602 / np.sqrt(6.0) * np.median(np.abs(2 * y[2:-2] - y[:-4] - y[4:])))


def in_bearings(bearings: np.ndarray, lo_deg: float, hi_deg: float) -> np.ndarray:
    """bool: bearings [rad] inside the interval from lo_deg counterclockwise to hi_deg [deg]
    (wrapping across 180 when lo_deg > hi_deg, as 170..-170)."""
    span = (hi_deg - lo_deg) % 360.0
    if span == 0 and hi_deg != lo_deg:
        span = 360.0
    d = (np.degrees(bearings) - lo_deg) % 360.0
    return d <= span + 1e-9


@dataclass
class _Selection:
    stamps: list[np.ndarray]
    spectra: list[np.ndarray]
    dark: list[np.ndarray]
    axis: SpectralAxis | None = None
    integration: float = 0.0
    probe_id: str = ""
    scans: int = 0


def _select(path: Path, key: str, window, bearings) -> tuple[_Selection, tuple[int, int]]:
    from raspectloc_common.recording import iter_messages

    sel = _Selection([], [], [])
    start_ns, t0, t1 = None, None, None
    for rec in iter_messages(path, [key]):
        scan = rec.message
        if not isinstance(scan, msgs.ProbeScan) or scan.n_readings == 0:
            continue
        if start_ns is None:
            start_ns = int(scan.stamps_ns.min())
            t0, t1 = (v if absolute else start_ns + v for v, absolute in window)
        inside = (scan.stamps_ns >= t0) & (scan.stamps_ns <= t1) & scan.has_spectrum
        if scan.valid is not None:
            inside &= scan.valid
        if not inside.any():
            continue
        if sel.axis is None:
            sel.axis, sel.integration, sel.probe_id = (
                scan.axis,
                scan.integration_time_s,
                scan.probe_id,
            )
        elif not scan.axis.same_as(sel.axis):
            raise MapError(f"{path}: probe scans in the window are on different axes "
                           f"({sel.axis.n} and {scan.axis.n} points)")  # fmt: skip
        spectra = np.asarray(scan.spectra, dtype=np.float64)
        if scan.laser_power_mw <= 0:
            sel.dark.append(spectra[inside])
            continue
        if bearings is not None:
            inside &= in_bearings(scan.bearings, *bearings)
        sel.stamps.append(scan.stamps_ns[inside])
        sel.spectra.append(spectra[inside])
        sel.scans += 1
    if start_ns is None:
        raise MapError(f"{path}: no probe scans on key {key!r}")
    return sel, (int(t0), int(t1))


def _reject(rows: np.ndarray, params: RecordParams) -> np.ndarray:
    """bool (k,): readings kept by the correlation rule (module docstring, step 4)."""
    if len(rows) < 3:
        return np.ones(len(rows), bool)
    med = np.median(rows, axis=0)
    a = rows - rows.mean(axis=1, keepdims=True)
    b = med - med.mean()
    denom = np.linalg.norm(a, axis=1) * np.linalg.norm(b)
    r = np.divide(a @ b, denom, out=np.zeros(len(rows)), where=denom > 0)
    centre = float(np.median(r))
    spread = 1.4826 * float(np.median(np.abs(r - centre)))
    return r >= centre - max(params.reject_k * spread, params.reject_min_drop)


def record_spectrum(
    path: str | Path,
    window: tuple[tuple[int, bool], tuple[int, bool]],
    bearings: tuple[float, float] | None = None,
    axis: SpectralAxis | None = None,
    params: RecordParams | None = None,
    key: str = keys.PROBE_SCAN,
    extrapolate: str = "error",
) -> RecordedSpectrum:
    """The mean spectrum of a recording's readings in ``window`` (see the module docstring).

    window : ((t0, absolute), (t1, absolute)): stamps [ns], absolute or after the first
        probe reading's stamp. bearings : (lo, hi) [deg, robot frame] or None for all.
    axis : the target axis (a library's); None: the scans' own. Raises ``MapError``.
    """
    path, params = Path(path), params or RecordParams()
    sel, (t0, t1) = _select(path, key, window, bearings)
    what = f"{path}: window {t0 / 1e9:.3f}..{t1 / 1e9:.3f} s"
    if bearings is not None:
        what += f", bearings {bearings[0]:g}..{bearings[1]:g} deg"
    counts = np.vstack(sel.spectra) if sel.spectra else np.zeros((0, 1))
    if len(counts) == 0:
        raise MapError(f"{what}: no usable readings (laser on, with a spectrum, valid)")
    dark = np.vstack(sel.dark) if sel.dark else None
    if dark is not None:
        counts = counts - dark.mean(axis=0)
    pre = Preprocessor(PreprocessingParams(
        despike=DespikeParams(enabled=params.despike),
        baseline=params.baseline, clip_negative=False, normalise="none"), sel.axis)  # fmt: skip
    y = pre.apply(counts)
    total = y.sum(axis=1)
    signal = total > 0
    rows = y[signal] / total[signal, None]
    keep = _reject(rows, params)
    used = int(keep.sum())
    rejected = len(counts) - used
    if used < params.min_readings:
        raise MapError(f"{what}: {used} readings left after rejecting {rejected}; "
                       f"need {params.min_readings}")  # fmt: skip
    mean = rows[keep].mean(axis=0)
    peak = float(mean.max())
    if not peak > 0:
        raise MapError(f"{what}: the mean of {used} readings has no positive peak")
    mean = mean / peak
    noise = der_snr_noise(mean)
    snr = float(1.0 / noise) if noise > 0 else float("inf")
    out_axis = axis or sel.axis
    if not out_axis.same_as(sel.axis):
        try:
            mean = resample(mean, sel.axis, out_axis, fill=0.0 if extrapolate == "zero" else None)
        except ValueError as err:
            raise MapError(f"{what}: the scans' axis does not cover the library's: {err}") from err
    log.info("%s: %d readings used, %d rejected, %d dark, SNR %.1f", what, used, rejected,
             0 if dark is None else len(dark), snr)  # fmt: skip
    return RecordedSpectrum(mean, out_axis, used, rejected, 0 if dark is None else len(dark),
                            snr, (t0, t1), len(counts), sel.integration, sel.probe_id)  # fmt: skip
