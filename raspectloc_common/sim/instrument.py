"""Simulated Raman instrument: raw reference spectra -> detector counts on the instrument's pixels.

The library a localiser compares against was measured once on some instrument; the robot's
probe is another one. This model starts from finely sampled raw spectra (Raman Open Database
files, ``raw_spectra``) and applies what a dispersive CCD spectrometer does:

1. line shape: convolution with a Gaussian or Voigt (``scipy.special.voigt_profile``) of total
   FWHM ``line_fwhm_cm`` on a fine grid (the FWHM includes the pixel width: pixels sample the
   broadened spectrum at their centres);
2. calibration error, drawn once per run (``rng`` of the constructor), uniform within the
   bounds. Sign convention: the TRUE Raman shift of pixel p is
   ``true(p) = offset + (1 + stretch) * nominal(p)`` with ``nominal`` what the EEPROM
   calibration (``.calibration``) says, so a line at true shift v appears, once a driver puts
   the counts on an axis with the nominal calibration, at ``(v - offset) / (1 + stretch)``;
3. detector response: quantum efficiency of silicon over the true wavelength of each pixel
   (``ResponseParams``); the driver does not correct it. Each material's unit spectrum is its
   response-weighted spectrum divided by its largest pixel, so the strongest Raman pixel holds
   ``peak_signal_e_at_1m * cross_section * exposure / r^2`` electrons (r in m);
4. fluorescence per reading: ``A * S * g(v) * R(p) / max R`` electrons, with S the strongest
   Raman pixel's electrons, g a unit Gaussian in Raman shift (centre and width drawn per
   reading within the material's bounds), A drawn uniform in the material's ``fluorescence``
   bounds: A = 1 means a background as high as the Raman peak (before the response);
5. electrons: Poisson(signal + background + dark) + Normal(0, read_noise_e) (drawn as one
   normal of the same mean and variance where that is nearly exact: ``_MAX_SKEW_FOR_NORMAL``)
   + cosmic-ray spikes,
   clipped to [0, full_well_e]; counts = round(adc_gain * electrons) clipped to full scale.

Steps 1-3 are precomputed per source at construction; ``read`` only scales, adds the
background and draws noise. All inputs are copied; nothing the caller passes is modified.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from raspectloc_common.pixel_axis import PixelCalibration
from raspectloc_common.raw_spectra import RawSpectrum
from raspectloc_common.sim._checks import check_range
from raspectloc_common.sim._noise import add_cosmic_rays

__all__ = ["InstrumentParams", "InstrumentSimulator", "MaterialOptics", "ResponseParams"]

# Poisson draws cost ~50 ns each (18 ms for 361 x 1024 on the 2-core reference machine), normal
# draws ~15 ns. Shot + read noise is drawn as one normal with the same mean and variance where
# the sum's skewness lam / (lam + read^2)^1.5 is below this (with 10 e- read noise: every
# mean; with none: means above ~400 e-), as an exact Poisson plus normal read noise elsewhere.
_MAX_SKEW_FOR_NORMAL = 0.04
_FWHM_TO_SIGMA = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))


def _check(name: str, value: float, lo: float = 0.0, strict: bool = False) -> None:
    ok = math.isfinite(value) and (value > lo if strict else value >= lo)
    if not ok:
        raise ValueError(f"{name} must be finite and {'>' if strict else '>='} {lo}, got {value!r}")


@dataclass(frozen=True)
class ResponseParams:
    """Detector quantum efficiency over wavelength (silicon CCD: falls towards the NIR).

    QE(l) = qe_max * (1 - exp(-alpha(l) * thickness)), alpha(l) = alpha_800 exp(-(l - 800)/decay):
    the light absorbed in the active silicon depth. The defaults (back-illuminated, 20 um)
    give QE 0.86 at 785 nm falling to 0.51 at 886 nm (the default axis' 1450 cm^-1 end).
    """

    kind: Literal["silicon", "flat"] = "silicon"
    """'silicon' (the formula above) or 'flat' (QE = qe_max everywhere)."""
    qe_max: float = 0.9
    """Quantum efficiency where all light is absorbed (front reflection limits it), in (0, 1]."""
    thickness_um: float = 20.0
    """Active (depleted) silicon depth [um]: ~20 back-illuminated, ~40-50 deep depletion."""
    absorption_at_800nm_per_um: float = 0.085
    """Silicon absorption coefficient at 800 nm [1/um] (850 cm^-1, Green 2008)."""
    absorption_decay_nm: float = 98.0
    """e-folding of the absorption with wavelength [nm] (fits Green 2008 over 800-900 nm)."""

    def __post_init__(self) -> None:
        if self.kind not in ("silicon", "flat"):
            raise ValueError(f"response.kind: expected 'silicon' or 'flat', got {self.kind!r}")
        if not (math.isfinite(self.qe_max) and 0 < self.qe_max <= 1):
            raise ValueError(f"response.qe_max must be in (0, 1], got {self.qe_max!r}")
        for name in ("thickness_um", "absorption_at_800nm_per_um", "absorption_decay_nm"):
            _check(f"response.{name}", getattr(self, name), strict=True)

    def quantum_efficiency(self, wavelength_nm: ArrayLike) -> NDArray[np.float64]:
        """QE at each wavelength [nm] (same shape), dimensionless in (0, qe_max]."""
        wl = np.asarray(wavelength_nm, dtype=np.float64)
        if self.kind == "flat":
            return np.full(wl.shape, self.qe_max)
        alpha = self.absorption_at_800nm_per_um * np.exp(-(wl - 800.0) / self.absorption_decay_nm)
        return self.qe_max * -np.expm1(-alpha * self.thickness_um)


@dataclass(frozen=True)
class MaterialOptics:
    """How strongly one material scatters and fluoresces under the instrument's laser."""

    name: str = "*"
    """Material name as in the map's legend (or a spectrum name); '*' for the default."""
    cross_section: float = 1.0
    """Relative Raman cross-section: the strongest Raman pixel is scaled by it."""
    fluorescence: tuple[float, float] = (0.0, 0.5)
    """Background peak relative to the material's own Raman peak, (min, max), drawn per reading."""
    fluorescence_centre_cm: tuple[float, float] = (800.0, 3000.0)
    """Raman shift of the background's maximum (may lie beyond the axis), (min, max) [cm^-1]."""
    fluorescence_width_cm: tuple[float, float] = (600.0, 2000.0)
    """Gaussian standard deviation of the background, (min, max) [cm^-1]."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"materials.name must be a non-empty string, got {self.name!r}")
        _check(f"materials[{self.name}].cross_section", self.cross_section)
        check_range(f"materials[{self.name}].fluorescence", self.fluorescence)
        check_range(f"materials[{self.name}].fluorescence_centre_cm", self.fluorescence_centre_cm,
                    lo=-1e6)  # fmt: skip
        check_range(f"materials[{self.name}].fluorescence_width_cm", self.fluorescence_width_cm)
        if self.fluorescence_width_cm[0] <= 0:
            raise ValueError(
                f"materials[{self.name}].fluorescence_width_cm must be > 0, "
                f"got {self.fluorescence_width_cm!r}"
            )


@dataclass(frozen=True)
class InstrumentParams:
    """A dispersive CCD Raman spectrometer (see the module docstring)."""

    pixels: int = 1024
    """Detector pixels along the dispersion axis."""
    laser_nm: float = 785.0
    """Excitation wavelength [nm]."""
    wavelength_coeffs: tuple[float, float, float, float] = (788.0933, 0.0975849, -2.0e-6, 0.0)
    """Nominal (EEPROM) calibration c0..c3 [nm]: the default spans 50-1450 cm^-1 at 785 nm."""
    line_shape: Literal["gaussian", "voigt"] = "gaussian"
    """Instrument line shape: 'gaussian' or 'voigt'."""
    line_fwhm_cm: float = 6.0
    """Total FWHM of the line shape (Voigt: Olivero-Longbothum) [cm^-1]."""
    lorentz_fraction: float = 0.3
    """Voigt only: Lorentzian FWHM / total FWHM, in [0, 1]."""
    calibration_offset_cm: float = 3.0
    """Largest |offset| of the true axis from the nominal, drawn uniform once per run [cm^-1]."""
    calibration_stretch: float = 0.002
    """Largest |fractional stretch| of the true axis, drawn uniform once per run."""
    response: ResponseParams = field(default_factory=ResponseParams)
    """Detector quantum efficiency over wavelength (not corrected by the driver)."""
    peak_signal_e_at_1m: float = 10_000.0
    """Electrons in the strongest Raman pixel at cross_section 1, 1 m, nominal exposure [e-]."""
    materials: tuple[MaterialOptics, ...] = ()
    """Per-material optics, by name; names not listed use default_optics."""
    default_optics: MaterialOptics = field(default_factory=MaterialOptics)
    """Optics of materials not listed in ``materials``."""
    dark_current_e_per_s: float = 1000.0
    """Dark current per pixel [e-/s]."""
    read_noise_e: float = 10.0
    """Read noise per pixel, standard deviation [e-]."""
    full_well_e: float = 200_000.0
    """Saturation: electrons per pixel are clipped to [0, full_well_e] [e-]."""
    adc_gain_counts_per_e: float = 0.3
    """ADC counts per electron (0.3: the 16-bit full scale just above full well)."""
    full_scale_counts: float = 65_535.0
    """ADC full scale: counts are clipped to [0, full_scale_counts]."""
    cosmic_ray_rate: float = 0.01
    """Expected cosmic-ray spikes per reading."""
    cosmic_ray_amplitude_e: tuple[float, float] = (5_000.0, 50_000.0)
    """Spike height range [e-] (uniform)."""
    cosmic_ray_max_width: int = 3
    """Widest spike [pixels]; widths are uniform in 1..max."""

    def __post_init__(self) -> None:
        PixelCalibration(self.laser_nm, self.wavelength_coeffs, self.pixels)  # ValueErrors
        if self.line_shape not in ("gaussian", "voigt"):
            raise ValueError(f"line_shape: expected 'gaussian' or 'voigt', got {self.line_shape!r}")
        _check("line_fwhm_cm", self.line_fwhm_cm, strict=True)
        if not (math.isfinite(self.lorentz_fraction) and 0 <= self.lorentz_fraction <= 1):
            raise ValueError(f"lorentz_fraction must be in [0, 1], got {self.lorentz_fraction!r}")
        _check("calibration_offset_cm", self.calibration_offset_cm)
        if not (math.isfinite(self.calibration_stretch) and 0 <= self.calibration_stretch < 0.5):
            raise ValueError(
                f"calibration_stretch must be in [0, 0.5), got {self.calibration_stretch!r}"
            )
        for name in ("peak_signal_e_at_1m", "full_well_e", "adc_gain_counts_per_e",
                     "full_scale_counts"):  # fmt: skip
            _check(name, getattr(self, name), strict=True)
        for name in ("dark_current_e_per_s", "read_noise_e", "cosmic_ray_rate"):
            _check(name, getattr(self, name))
        check_range("cosmic_ray_amplitude_e", self.cosmic_ray_amplitude_e)
        if isinstance(self.cosmic_ray_max_width, bool) or self.cosmic_ray_max_width < 1:
            raise ValueError(f"cosmic_ray_max_width must be >= 1, got {self.cosmic_ray_max_width!r}")
        names = [m.name for m in self.materials]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"materials: name {dup[0]!r} listed more than once")

    def optics(self, name: str) -> MaterialOptics:
        """The optics of material ``name`` (``default_optics`` when not listed)."""
        for m in self.materials:
            if m.name == name:
                return m
        return self.default_optics


Source = RawSpectrum | tuple[str, ArrayLike, ArrayLike]


class InstrumentSimulator:
    """Counts an instrument reports for readings of ``sources`` (see the module docstring).

    params : InstrumentParams. sources : sequence of RawSpectrum or (name, wavenumbers [cm^-1],
    intensity); ``read`` indexes them; optics are looked up by name. rng : numpy Generator
    that draws this run's calibration error (once, here).
    """

    def __init__(
        self, params: InstrumentParams, sources: Sequence[Source], rng: np.random.Generator
    ) -> None:
        self.params = params
        srcs = [_as_raw(s, i) for i, s in enumerate(sources)]
        if not srcs:
            raise ValueError("sources: expected at least one source spectrum")
        self.calibration = PixelCalibration(params.laser_nm, params.wavelength_coeffs, params.pixels)
        nominal = self.calibration.wavenumbers()
        self.true_offset_cm = float(rng.uniform(-1.0, 1.0) * params.calibration_offset_cm)
        self.true_stretch = float(rng.uniform(-1.0, 1.0) * params.calibration_stretch)
        true = self.true_offset_cm + (1.0 + self.true_stretch) * nominal
        true.setflags(write=False)
        self.true_wavenumbers = true
        """TRUE Raman shift of each pixel, shape (pixels,), [cm^-1]."""
        true_wl = 1e7 / (1e7 / params.laser_nm - true)
        qe = params.response.quantum_efficiency(true_wl)
        self._rel_response = qe / qe.max()
        unit = np.vstack([_line_broadened(s, true, params) * qe for s in srcs])
        peak = unit.max(axis=1, keepdims=True)
        self._has_signal = peak[:, 0] > 0
        self.unit_spectra = np.divide(unit, peak, out=np.zeros_like(unit), where=peak > 0)
        """Noiseless Raman spectra (S, pixels) on the true pixels, each max 1 (0: no signal)."""
        self.unit_spectra.setflags(write=False)
        self.names = tuple(s.name for s in srcs)
        self._setup_coarse(params)
        optics = [params.optics(n) for n in self.names]
        self._cross = np.array([o.cross_section for o in optics])
        # (S, 3, 2): bounds of amplitude, centre, width per source.
        self._fluo = np.array(
            [[o.fluorescence, o.fluorescence_centre_cm, o.fluorescence_width_cm] for o in optics]
        )

    def _setup_coarse(self, params: InstrumentParams) -> None:
        widths = [o.fluorescence_width_cm[0] for o in (*params.materials, params.default_optics)]
        step_cm = float(np.diff(self.true_wavenumbers).max())
        n = params.pixels
        step = int(max(1, min(64, min(widths) / 20.0 / step_cm)))
        coarse = np.unique(np.append(np.arange(0, n, step), n - 1))
        j = np.clip(np.searchsorted(coarse, np.arange(n), side="right") - 1, 0, coarse.size - 2)
        self._coarse = coarse
        self._coarse_j = j
        self._coarse_f = (np.arange(n) - coarse[j]) / (coarse[j + 1] - coarse[j])

    @property
    def n_sources(self) -> int:
        return len(self.names)

    def read(
        self,
        source_index: ArrayLike,
        ranges: ArrayLike,
        exposure: float,
        rng: np.random.Generator,
        integration_time_s: float = 0.01,
    ) -> NDArray[np.float64]:
        """Counts (K, pixels) for K readings of sources (K,) at ranges (K,) [m] (> 0).

        exposure : (laser power / nominal) * (integration time / nominal), >= 0.
        integration_time_s : for the dark current [s]. rng : draws all the noise.
        """
        idx, r = self._check_read(source_index, ranges, exposure, integration_time_s)
        prm = self.params
        peak = prm.peak_signal_e_at_1m * exposure * self._cross[idx] / (r * r)  # (K,)
        lam = self.unit_spectra[idx]  # a new array (fancy indexing)
        lam *= peak[:, None]
        lo, hi = self._fluo[idx, :, 0], self._fluo[idx, :, 1]  # (K, 3): amplitude, centre, width
        if np.any(hi[:, 0] > 0):
            amp, centre, width = (lo + rng.random((idx.size, 3)) * (hi - lo)).T
            amp = amp * peak * self._has_signal[idx]  # relative to a Raman peak: none without
            lam += self._background(amp, centre, width)
        lam += prm.dark_current_e_per_s * integration_time_s
        electrons = self._shot_and_read_noise(lam, rng)
        add_cosmic_rays(
            electrons, prm.cosmic_ray_rate, prm.cosmic_ray_amplitude_e, prm.cosmic_ray_max_width, rng
        )
        np.clip(electrons, 0.0, prm.full_well_e, out=electrons)
        electrons *= prm.adc_gain_counts_per_e
        counts = np.rint(electrons, out=electrons)
        return np.clip(counts, 0.0, prm.full_scale_counts, out=counts)

    @property
    def saturation_counts(self) -> float:
        """The count a saturated pixel reads: full well through the ADC, or its full scale."""
        prm = self.params
        return float(min(np.rint(prm.full_well_e * prm.adc_gain_counts_per_e), prm.full_scale_counts))

    def _background(self, amp: NDArray, centre: NDArray, width: NDArray) -> NDArray:
        """amp * g * R / max R (K, N): g evaluated on every ``_coarse_step``-th pixel, then
        linearly interpolated (g is >= 600 cm^-1 wide: error < 1e-3 of its peak; exp on every
        pixel cost 14 ms of a 361-reading scan)."""
        xc = self.true_wavenumbers[self._coarse]
        z = (xc[None, :] - centre[:, None]) / width[:, None]
        g = np.exp(-0.5 * z * z)
        g *= amp[:, None]
        j, f = self._coarse_j, self._coarse_f
        out = g[:, j]
        out *= 1.0 - f
        out += g[:, j + 1] * f
        out *= self._rel_response
        return out

    def _shot_and_read_noise(self, lam: NDArray, rng: np.random.Generator) -> NDArray:
        read = self.params.read_noise_e
        z = rng.standard_normal(lam.shape, dtype=np.float32)
        out = np.sqrt(lam + read * read)
        out *= z
        out += lam
        # Skewness lam / (lam + read^2)^1.5 peaks at 0.385 / read (lam = 2 read^2).
        if 0.385 > _MAX_SKEW_FOR_NORMAL * read:
            small = lam * lam > _MAX_SKEW_FOR_NORMAL**2 * (lam + read * read) ** 3
            if small.any():
                out[small] = rng.poisson(lam[small]) + read * z[small]
        return out

    def _check_read(self, source_index, ranges, exposure, integration_time_s):
        raw = np.asarray(source_index)
        if raw.ndim != 1 or not (raw.size == 0 or np.issubdtype(raw.dtype, np.integer)):
            raise ValueError(f"source_index: expected a 1-D integer array, got {raw.dtype} {raw.shape}")
        idx = raw.astype(np.intp)
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_sources):
            bad = idx[(idx < 0) | (idx >= self.n_sources)][0]
            raise ValueError(f"source_index: {bad} outside 0..{self.n_sources - 1}")
        r = np.array(ranges, dtype=np.float64)
        if r.shape != idx.shape:
            raise ValueError(f"ranges: expected shape {idx.shape} [m], got {r.shape}")
        if not np.all(np.isfinite(r) & (r > 0)):
            raise ValueError("ranges: must be finite and > 0 [m]")
        _check("exposure", float(exposure))
        _check("integration_time_s", float(integration_time_s))
        return idx, r


def _as_raw(source: Source, i: int) -> RawSpectrum:
    if isinstance(source, RawSpectrum):
        return source
    try:
        name, wn, y = source
        return RawSpectrum(str(name), wn, y, source=f"sources[{i}]")
    except (TypeError, ValueError) as err:
        raise ValueError(f"sources[{i}]: expected (name, wavenumbers, intensity): {err}") from err


def _kernel(params: InstrumentParams, dx: float) -> NDArray[np.float64]:
    """Line shape sampled at spacing dx on a symmetric odd grid, times dx (area ~1)."""
    f = params.line_fwhm_cm
    if params.line_shape == "gaussian":
        half = 5.0 * f
        x = np.arange(-math.ceil(half / dx), math.ceil(half / dx) + 1) * dx
        sigma = f * _FWHM_TO_SIGMA
        return np.exp(-0.5 * (x / sigma) ** 2) * dx / (sigma * math.sqrt(2 * math.pi))
    f_l = params.lorentz_fraction * f
    f_g = math.sqrt(max((f - 0.5346 * f_l) ** 2 - 0.2166 * f_l**2, 0.0))
    half = 5.0 * f + 50.0 * f_l  # Lorentz tails: beyond 50 FWHM they hold < 0.7 % of the area
    x = np.arange(-math.ceil(half / dx), math.ceil(half / dx) + 1) * dx
    from scipy.special import voigt_profile  # lazy: a probe board's install has no scipy

    return voigt_profile(x, f_g * _FWHM_TO_SIGMA, f_l / 2.0) * dx


def _line_broadened(src: RawSpectrum, at: NDArray, params: InstrumentParams) -> NDArray:
    """src (negative values clipped to 0) convolved with the line shape, sampled at ``at``."""
    wn, y = src.wavenumbers, np.clip(src.intensity, 0.0, None)
    dx = min(float(np.median(np.diff(wn))), params.line_fwhm_cm / 20.0)
    kernel = _kernel(params, dx)
    pad = (kernel.size // 2) * dx
    grid = np.arange(wn[0] - pad, wn[-1] + pad + dx / 2, dx)
    fine = np.interp(grid, wn, y, left=0.0, right=0.0)
    from scipy.signal import fftconvolve  # lazy, as above

    conv = np.clip(fftconvolve(fine, kernel, mode="same"), 0.0, None)  # FFT round-off < 0
    return np.interp(at, grid, conv, left=0.0, right=0.0)
