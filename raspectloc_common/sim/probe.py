"""Simulated Raman probe: ray cast the true pose, synthesise noisy raw counts (DESIGN.md).

Per reading (pose, bearing in the robot frame), the probe looks along ``yaw + bearing`` from
the robot's position. Where the ray hits a cell with a spectrum at range r <= max_range, the
expected photo-electrons per bin are::

    exposure = (laser_power / nominal_laser_power) * (integration_time / nominal_integration)
    signal   = peak_signal_e_at_1m * exposure * (r0 / r)^2 * s / max(s)
    baseline = A * exposure * (r0 / r)^2 * exp(-((x - c) / w)^2 / 2),  x in [0, 1] on the axis
    dark     = dark_current_e_per_s * integration_time

with s the hit material's raw library spectrum (negative values clipped to 0), r0 = 1 m, and
the fluorescence amplitude A, centre c and width w drawn per reading within the preset
bounds. The electrons read are Poisson(signal + baseline + dark) + Normal(0, read_noise_e)
+ cosmic-ray spikes (a Poisson number per reading, each 1..cosmic_ray_max_width bins wide);
the counts are ``round(adc_gain * electrons)`` clipped to [0, full_scale_counts].

A reading that hits nothing within max_range, or hits a cell without a spectrum (a plain
obstacle), has ``has_spectrum = False`` and a spectrum row of NaN (so that using it by
mistake shows). Its range is NaN if nothing was hit; the range of a hit obstacle is reported
whether or not it has a spectrum (a depth sensor sees any obstacle). Ranges are only reported
when asked for (``with_ranges``): true range + Normal(0, range_noise_sigma_m).

The map's library is never modified: the normalised copy is made once at construction, and
all noise comes from the caller's generator.

Instrument path (``instrument=InstrumentParams``): readings that hit a cell with a spectrum are
synthesised by ``sim.instrument.InstrumentSimulator`` instead, from the raw spectrum of the hit
material's name (``raw_spectra``; else of its spectrum name; else the world library row), with
its own line shape, calibration error (drawn once from ``instrument_rng``), detector response,
per-material optics and noise (the noise fields above are then unused), at range
max(r, min_range_m) [m] and this ``exposure``. The driver's step, ``pixel_axis.to_library_axis``
with the instrument's nominal calibration, puts the counts on the world map's axis, so the
readings look as on the library path. ``has_spectrum`` follows the same rule on both paths.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.pixel_axis import to_library_axis
from raspectloc_common.raw_spectra import RawSpectrum
from raspectloc_common.sim._checks import check_range
from raspectloc_common.sim._noise import add_cosmic_rays
from raspectloc_common.sim.instrument import InstrumentParams, InstrumentSimulator
from raspectloc_common.spectra import Preprocessor, SpectralAxis

__all__ = [
    "FluorescenceParams",
    "ProbePhysicsParams",
    "ProbeReadings",
    "ProbeSimulator",
    "preprocess_readings",
]


@dataclass(frozen=True)
class FluorescenceParams:
    """Broad fluorescence background, drawn per reading (uniform within each [min, max])."""

    amplitude_e_at_1m: tuple[float, float] = (500.0, 3000.0)
    """Peak of the background at 1 m and nominal exposure [e-]; (0, 0) switches it off."""
    centre: tuple[float, float] = (0.3, 1.3)
    """Position of the background's maximum, as a fraction of the axis (may lie beyond it)."""
    width: tuple[float, float] = (0.4, 1.2)
    """Gaussian width of the background, as a fraction of the axis span."""

    def __post_init__(self) -> None:
        check_range("fluorescence.amplitude_e_at_1m", self.amplitude_e_at_1m)
        check_range("fluorescence.centre", self.centre, lo=-10.0)
        check_range("fluorescence.width", self.width)
        if self.width[0] <= 0:
            raise ValueError(f"fluorescence.width must be > 0, got {self.width!r}")


@dataclass(frozen=True)
class ProbePhysicsParams:
    """Physics and noise of the simulated Raman probe (see the module docstring)."""

    max_range_m: float = 12.0
    """Farthest range at which a reading carries a spectrum or a range [m]."""
    min_range_m: float = 0.05
    """The signal is evaluated at max(r, min_range_m), so 1/r^2 stays finite [m]."""
    reference_range_m: float = 1.0
    """r0: the range at which peak_signal_e_at_1m applies [m]."""
    peak_signal_e_at_1m: float = 10_000.0
    """Expected electrons in the strongest Raman bin at r0 and nominal exposure [e-]."""
    laser_power_w: float = 0.1
    """Laser power used [W]."""
    nominal_laser_power_w: float = 0.1
    """Laser power at which peak_signal_e_at_1m holds [W]."""
    integration_time_s: float = 0.01
    """Integration time per reading [s]."""
    nominal_integration_time_s: float = 0.01
    """Integration time at which peak_signal_e_at_1m holds [s]."""
    fluorescence: FluorescenceParams = field(default_factory=FluorescenceParams)
    """Broad fluorescence background."""
    dark_current_e_per_s: float = 1000.0
    """Dark current per bin [e-/s]."""
    read_noise_e: float = 10.0
    """Gaussian read noise per bin, standard deviation [e-]."""
    cosmic_ray_rate: float = 0.01
    """Expected cosmic-ray spikes per reading."""
    cosmic_ray_amplitude_e: tuple[float, float] = (5_000.0, 50_000.0)
    """Spike height range [e-] (uniform)."""
    cosmic_ray_max_width: int = 3
    """Widest spike [bins]; widths are uniform in 1..max."""
    adc_gain_counts_per_e: float = 1.0
    """ADC counts per electron."""
    full_scale_counts: float = 65_535.0
    """ADC full scale: counts are clipped to [0, full_scale]."""
    range_noise_sigma_m: float = 0.01
    """Standard deviation of the range noise when ranges are reported [m]."""

    def __post_init__(self) -> None:
        positive = (
            "max_range_m", "min_range_m", "reference_range_m", "peak_signal_e_at_1m",
            "laser_power_w", "nominal_laser_power_w", "integration_time_s",
            "nominal_integration_time_s", "adc_gain_counts_per_e", "full_scale_counts",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name in (
            "dark_current_e_per_s",
            "read_noise_e",
            "cosmic_ray_rate",
            "range_noise_sigma_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        check_range("cosmic_ray_amplitude_e", self.cosmic_ray_amplitude_e)
        if self.cosmic_ray_max_width < 1:
            raise ValueError(f"cosmic_ray_max_width must be >= 1, got {self.cosmic_ray_max_width}")
        if self.min_range_m >= self.max_range_m:
            raise ValueError(
                f"min_range_m ({self.min_range_m}) must be below max_range_m ({self.max_range_m})"
            )

    @property
    def exposure(self) -> float:
        """(laser power / nominal) * (integration time / nominal), dimensionless."""
        return (self.laser_power_w / self.nominal_laser_power_w) * (
            self.integration_time_s / self.nominal_integration_time_s
        )


@dataclass(frozen=True, eq=False)
class ProbeReadings:
    """R simulated readings (one scan, or any batch).

    stamps : (R,) [s]; bearings : (R,) [rad, robot frame]; ranges : (R,) [m], NaN = none.
    spectra : (R, n) raw counts on ``axis``, NaN rows where ``has_spectrum`` is False.
    has_spectrum : (R,) bool. The ``truth_*`` fields are for tests and diagnostics only (the
    localiser must not use them): truth_poses (R, 3) [m, m, rad], truth_range (R,) [m] (inf:
    no hit within max_range), truth_material (R,) int (-1: none).
    """

    stamps: NDArray[np.float64]
    bearings: NDArray[np.float64]
    ranges: NDArray[np.float64]
    spectra: NDArray[np.float64]
    has_spectrum: NDArray[np.bool_]
    axis: SpectralAxis
    truth_poses: NDArray[np.float64]
    truth_range: NDArray[np.float64]
    truth_material: NDArray[np.int32]
    saturated: NDArray[np.bool_] | None = None
    """(R,) True where a pixel of the reading's raw counts reads the detector's saturation
    level (what a driver flags as a bad reading); None: not known (all False)."""

    def __len__(self) -> int:
        return int(self.stamps.size)


class ProbeSimulator:
    """Synthesises readings in ``world_map`` (which may hold clutter the localiser lacks).

    world_map : MaterialMap; params : ProbePhysicsParams. Both are kept, never modified.
    instrument : InstrumentParams for the instrument path (None: the library path).
    raw_spectra : material (or spectrum) name -> RawSpectrum (``read_raw_spectra``), used only
    on the instrument path. instrument_rng : draws the instrument's calibration error once
    (None: ``default_rng(0)``, so a run without one is repeatable).
    """

    def __init__(
        self,
        world_map: MaterialMap,
        params: ProbePhysicsParams,
        instrument: InstrumentParams | None = None,
        raw_spectra: Mapping[str, RawSpectrum] | None = None,
        instrument_rng: np.random.Generator | None = None,
    ) -> None:
        self.map = world_map
        self.params = params
        lib = np.clip(np.array(world_map.spectra, dtype=np.float64), 0.0, None)
        peak = lib.max(axis=1, keepdims=True) if lib.size else np.zeros((0, 1))
        # A library row with no positive value cannot give a Raman signal: treated as none.
        self._usable = peak[:, 0] > 0
        self._unit = np.divide(lib, peak, out=np.zeros_like(lib), where=peak > 0)
        x = world_map.axis.wavenumbers
        self._x = (x - x[0]) / (x[-1] - x[0])
        self.instrument: InstrumentSimulator | None = None
        if instrument is not None:
            rng = np.random.default_rng(0) if instrument_rng is None else instrument_rng
            self._setup_instrument(instrument, dict(raw_spectra or {}), rng)

    def _setup_instrument(
        self, prm: InstrumentParams, raw: dict[str, RawSpectrum], rng: np.random.Generator
    ) -> None:
        """One instrument source per legend entry with a spectrum (optics go by material name)."""
        wm = self.map
        sources: list[tuple[str, np.ndarray, np.ndarray]] = []
        self._legend_source = np.full(len(wm.materials), -1, dtype=np.intp)
        for i, m in enumerate(wm.materials):
            if m.spectrum is None:
                continue
            spec = raw.get(m.name) or raw.get(wm.spectrum_names[m.spectrum])
            if spec is None:
                sources.append((m.name, wm.axis.wavenumbers, np.asarray(wm.spectra[m.spectrum])))
            else:
                sources.append((m.name, spec.wavenumbers, spec.intensity))
            self._legend_source[i] = len(sources) - 1
        if not sources:  # no material with a spectrum: nothing will ever be synthesised
            return
        self.instrument = InstrumentSimulator(prm, sources, rng)
        self._pixel_wn = self.instrument.calibration.wavenumbers()
        # Fail now, naming both ranges, if the library axis is not within the pixels'.
        to_library_axis(np.zeros(prm.pixels), self._pixel_wn, wm.axis)

    def read(
        self,
        poses: ArrayLike,
        bearings: ArrayLike,
        rng: np.random.Generator,
        with_ranges: bool = False,
        stamps: ArrayLike | None = None,
    ) -> ProbeReadings:
        """Simulate one reading per row.

        poses : (R, 3) true robot poses [m, m, rad] (one per reading, at its own stamp).
        bearings : (R,) [rad, robot frame]. rng : numpy Generator. with_ranges : report ranges.
        stamps : (R,) [s] copied into the result (zeros if None).
        """
        p, b, t = self._check(poses, bearings, stamps)
        hits = self.map.cast_rays(p[:, :2], p[:, 2] + b, self.params.max_range_m)
        rng_true = np.asarray(hits.range, dtype=np.float64)
        hit = np.isfinite(rng_true) & (rng_true <= self.params.max_range_m)
        rng_true = np.where(hit, rng_true, np.inf)
        material = np.where(hit, hits.material, -1).astype(np.int32)
        has = material >= 0
        has[has] = self._usable[material[has]]
        spectra = np.full((b.size, self.map.axis.n), np.nan)
        saturated = np.zeros(b.size, dtype=bool)
        if has.any() and self.instrument is not None:
            spectra[has], saturated[has] = self._instrument_counts(
                hits.legend[has], rng_true[has], rng
            )
        elif has.any():
            spectra[has] = self._counts(material[has], rng_true[has], rng)
            saturated[has] = np.any(spectra[has] >= self.params.full_scale_counts, axis=1)
        ranges = np.full(b.size, np.nan)
        if with_ranges and hit.any():
            noise = rng.standard_normal(int(hit.sum())) * self.params.range_noise_sigma_m
            ranges[hit] = np.maximum(rng_true[hit] + noise, 0.0)
        return ProbeReadings(
            t, b, ranges, spectra, has, self.map.axis, p, rng_true, material, saturated
        )

    def expected_electrons(
        self,
        material: ArrayLike,
        ranges: ArrayLike,
        fluorescence: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Expected electrons (K, n) before noise, for materials (K,) at ranges (K,) [m].

        fluorescence : (K, 3) rows (amplitude at 1 m [e-], centre, width), None for none.
        """
        prm = self.params
        m = np.asarray(material, dtype=np.intp)
        r = np.maximum(np.asarray(ranges, dtype=np.float64), prm.min_range_m)
        scale = prm.exposure * (prm.reference_range_m / r) ** 2
        out = (prm.peak_signal_e_at_1m * scale)[:, None] * self._unit[m]
        if fluorescence is not None:
            amp, centre, width = (fluorescence[:, i : i + 1] for i in range(3))
            shape = np.exp(-0.5 * ((self._x[None, :] - centre) / width) ** 2)
            out += (amp[:, 0] * scale)[:, None] * shape
        return out + prm.dark_current_e_per_s * prm.integration_time_s

    def _counts(
        self, material: NDArray, ranges: NDArray, rng: np.random.Generator
    ) -> NDArray[np.float64]:
        prm = self.params
        k = material.size
        fl = prm.fluorescence
        bounds = np.array([fl.amplitude_e_at_1m, fl.centre, fl.width])
        fluo = bounds[:, 0] + rng.random((k, 3)) * (bounds[:, 1] - bounds[:, 0])
        lam = self.expected_electrons(material, ranges, fluo)
        electrons = rng.poisson(lam).astype(np.float64)
        electrons += rng.standard_normal(lam.shape) * prm.read_noise_e
        add_cosmic_rays(
            electrons, prm.cosmic_ray_rate, prm.cosmic_ray_amplitude_e, prm.cosmic_ray_max_width, rng
        )
        counts = np.rint(electrons * prm.adc_gain_counts_per_e)
        return np.clip(counts, 0.0, prm.full_scale_counts)

    def _instrument_counts(
        self, legend: NDArray, ranges: NDArray, rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Counts on the map's axis and whether a pixel saturated (on the raw pixels)."""
        prm = self.params
        counts = self.instrument.read(
            self._legend_source[legend], np.maximum(ranges, prm.min_range_m), prm.exposure, rng,
            integration_time_s=prm.integration_time_s,
        )  # fmt: skip
        saturated = np.any(counts >= self.instrument.saturation_counts, axis=1)
        return to_library_axis(counts, self._pixel_wn, self.map.axis), saturated

    def _check(self, poses, bearings, stamps) -> tuple[NDArray, NDArray, NDArray]:
        p = np.asarray(poses, dtype=np.float64)
        b = np.asarray(bearings, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"poses must have shape (R, 3) [m, m, rad], got {p.shape}")
        if b.shape != (p.shape[0],):
            raise ValueError(f"bearings must have shape ({p.shape[0]},) [rad], got {b.shape}")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(b))):
            raise ValueError("poses and bearings must be finite")
        t = np.zeros(b.size) if stamps is None else np.array(stamps, dtype=np.float64)
        if t.shape != b.shape:
            raise ValueError(f"stamps must have shape {b.shape} [s], got {t.shape}")
        return p.copy(), b.copy(), t


def preprocess_readings(readings: ProbeReadings, preprocessor: Preprocessor) -> NDArray:
    """Preprocessed spectra (R, preprocessor.output_axis.n); NaN rows where no spectrum.

    The preprocessor must be built for ``readings.axis``.
    """
    if not preprocessor.axis.same_as(readings.axis):
        raise ValueError("preprocessor: built for another axis than the readings'")
    out = np.full((len(readings), preprocessor.output_axis.n), np.nan)
    if readings.has_spectrum.any():
        out[readings.has_spectrum] = preprocessor.apply(readings.spectra[readings.has_spectrum])
    return out
