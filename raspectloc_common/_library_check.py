"""``library check``: can the filter tell the library's entries apart at the instrument's noise?

For each entry i, ``draws`` readings of a wall of material i are simulated (Monte-Carlo, fixed
seed) and put through what the localiser does with a reading: the default preprocessing
(``spectra.Preprocessor``) and the similarity function against the preprocessed library, giving
L_rj in [0, 1]. The filter's material beam model (``mcl.sensors.MaterialBeamModel.table``, its
default parameters) turns that into P(r | wall j) = h (1 - p_missed) L_rj + u f / 2 (h, u =
z_hit, z_rand normalised; f = foreign_likelihood); a reading whose best L_rj is below f is "none
of the library" and carries no evidence (ratio 1), as in the filter.

Results per function (M x M, row i = the material read, column j = the wall assumed):
``likelihood`` the mean L_ij; ``log_ratio`` the mean per-reading log P(r | i) / P(r | j)
[nats], the evidence one reading gives the right material over j; ``confusion`` the fraction of
readings whose best match is j; ``foreign`` (M,) the fraction judged none of the library.

Rule: the pair (i, j) is flagged "cannot tell apart" when exp(log_ratio[i, j]) < ``factor``
(default 2: on average a reading of i favours i over j by less than a factor of 2 before the
filter's tempering, which scales every log ratio alike) in either direction.

Noise (``noise_model``): the preset's instrument (default ``field``): electrons per bin =
Poisson(peak * (1 m / range)^2 * s / max(s) + fluorescence + dark) + Normal(0, read noise) +
cosmic rays, with peak = the preset's peak signal at 1 m times its exposure, the fluorescence a
Gaussian band drawn per reading within the preset's bounds (relative to the peak on the
instrument path, absolute on the library path), dark = dark current x integration time.
``noise_sigma`` replaces all that with Gaussian noise of standard deviation noise_sigma x the
entry's peak, on the entry as stored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from raspectloc_common.errors import MapError
from raspectloc_common.similarity import FUNCTIONS, Similarity, SimilarityParams
from raspectloc_common.spectra import PreprocessingParams, Preprocessor, SpectralAxis


@dataclass(frozen=True)
class CheckParams:
    """Monte-Carlo settings and the flagging rule of ``library check``."""

    draws: int = 16
    """Simulated readings per entry."""
    seed: int = 0
    """Seed of the noise draws (results are repeatable)."""
    range_m: float = 1.0
    """Distance from the probe to the wall [m] (signal falls as 1 / range^2)."""
    noise_sigma: float | None = None
    """Gaussian noise standard deviation as a fraction of each entry's peak; None: the preset's."""
    factor: float = 2.0
    """Flag a pair when a reading favours the right material by less than this factor."""
    preset: str = "field"
    """Simulation preset whose instrument noise is used."""

    def __post_init__(self) -> None:
        if not 1 <= self.draws <= 10_000:
            raise ValueError(f"draws: must be in 1..10000, got {self.draws}")
        if not (np.isfinite(self.range_m) and self.range_m > 0):
            raise ValueError(f"range_m: must be > 0, got {self.range_m}")
        if self.noise_sigma is not None and not (
            np.isfinite(self.noise_sigma) and self.noise_sigma >= 0
        ):
            raise ValueError(f"noise_sigma: must be >= 0, got {self.noise_sigma}")
        if not (np.isfinite(self.factor) and self.factor >= 1):
            raise ValueError(f"factor: must be >= 1, got {self.factor}")


@dataclass(frozen=True)
class NoiseModel:
    """Shot-noise model of one preset (see the module docstring). Electrons [e-]."""

    peak_e: float
    dark_e: float
    read_e: float
    fluorescence: tuple[float, float]
    """Amplitude bounds: [e-] at 1 m, or relative to the peak when ``relative``."""
    relative: bool
    centre: tuple[float, float]
    """Band centre bounds [cm^-1], or fractions of the axis when not ``relative``."""
    width: tuple[float, float]
    cosmic_rate: float
    cosmic_amplitude_e: tuple[float, float]
    cosmic_max_width: int
    name: str


def noise_model(preset_name: str) -> NoiseModel:
    from raspectloc_common.sim.presets import load_preset

    p = load_preset(preset_name)
    pr = p.probe
    if p.spectra == "instrument":
        ins, opt = p.instrument, p.instrument.default_optics
        return NoiseModel(ins.peak_signal_e_at_1m * pr.exposure, ins.dark_current_e_per_s * pr.integration_time_s,
                          ins.read_noise_e, tuple(opt.fluorescence), True, tuple(opt.fluorescence_centre_cm),
                          tuple(opt.fluorescence_width_cm), ins.cosmic_ray_rate, tuple(ins.cosmic_ray_amplitude_e),
                          ins.cosmic_ray_max_width, preset_name)  # fmt: skip
    fl = pr.fluorescence
    return NoiseModel(pr.peak_signal_e_at_1m * pr.exposure, pr.dark_current_e_per_s * pr.integration_time_s,
                      pr.read_noise_e, tuple(a * pr.exposure for a in fl.amplitude_e_at_1m), False,
                      tuple(fl.centre), tuple(fl.width), pr.cosmic_ray_rate, tuple(pr.cosmic_ray_amplitude_e),
                      pr.cosmic_ray_max_width, preset_name)  # fmt: skip


def simulate_readings(library: np.ndarray, axis: SpectralAxis, params: CheckParams,
                      model: NoiseModel | None, rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """(M * draws, n) raw readings, entry by entry (rows i * draws .. (i + 1) * draws - 1)."""
    from raspectloc_common.sim._noise import add_cosmic_rays

    lib = np.asarray(library, dtype=np.float64)
    m, n, k = lib.shape[0], lib.shape[1], params.draws
    truth = np.repeat(lib, k, axis=0)
    peak = np.abs(truth).max(axis=1, keepdims=True)
    if params.noise_sigma is not None:
        return truth + rng.standard_normal(truth.shape) * params.noise_sigma * peak
    unit = np.divide(np.clip(truth, 0, None), peak, out=np.zeros_like(truth), where=peak > 0)
    scale = model.peak_e / params.range_m**2
    lo, hi = (
        np.array(b, dtype=np.float64)
        for b in zip(model.fluorescence, model.centre, model.width, strict=True)
    )
    draw = lo + rng.random((m * k, 3)) * (hi - lo)
    x = (
        axis.wavenumbers
        if model.relative
        else (axis.wavenumbers - axis.min) / (axis.max - axis.min)
    )
    band = np.exp(-0.5 * ((x[None, :] - draw[:, 1:2]) / draw[:, 2:3]) ** 2)
    amp = draw[:, :1] * (scale if model.relative else 1.0 / params.range_m**2)
    lam = scale * unit + amp * band + model.dark_e
    electrons = rng.poisson(lam).astype(np.float64) + rng.standard_normal(lam.shape) * model.read_e
    add_cosmic_rays(
        electrons, model.cosmic_rate, model.cosmic_amplitude_e, model.cosmic_max_width, rng
    )
    del n
    return electrons


@dataclass(frozen=True)
class CheckResult:
    """One similarity function's matrices (see the module docstring) and flagged pairs."""

    function: str
    names: tuple[str, ...]
    likelihood: np.ndarray
    log_ratio: np.ndarray
    confusion: np.ndarray
    foreign: np.ndarray
    flagged: tuple[tuple[str, str, float], ...]
    """(read i, confused with j, exp(log_ratio[i, j])) for every ordered pair below factor."""

    def to_json(self) -> dict:
        return {"function": self.function, "names": list(self.names),
                "likelihood": self.likelihood.round(6).tolist(),
                "log_ratio": self.log_ratio.round(6).tolist(),
                "confusion": self.confusion.round(6).tolist(),
                "foreign": self.foreign.round(6).tolist(),
                "flagged": [{"read": a, "as": b, "ratio": round(r, 6)} for a, b, r in self.flagged]}  # fmt: skip


def check_library(names, spectra: np.ndarray, axis: SpectralAxis, functions=FUNCTIONS,
                  params: CheckParams | None = None,
                  similarity: SimilarityParams | None = None) -> list[CheckResult]:  # fmt: skip
    """``library check`` for each of ``functions`` (see the module docstring)."""
    from raspectloc_common.mcl.params import FilterParams
    from raspectloc_common.mcl.sensors import MaterialBeamModelParams

    params = params or CheckParams()
    names = tuple(names)
    lib = np.asarray(spectra, dtype=np.float64)
    if len(names) < 2:
        raise MapError(f"library check needs at least 2 entries, got {len(names)}")
    unknown = [f for f in functions if f not in FUNCTIONS]
    if unknown:
        raise ValueError(f"functions: unknown {unknown[0]!r} (one of {', '.join(FUNCTIONS)})")
    pre = Preprocessor(PreprocessingParams(), axis)
    prepared = pre.apply(lib)
    dead = ~np.any(prepared > 0, axis=1)
    if dead.any():
        raise MapError(f"library entry {names[int(np.argmax(dead))]!r}: nothing left after "
                       "baseline removal (a flat or all-zero spectrum)")  # fmt: skip
    model = None if params.noise_sigma is not None else noise_model(params.preset)
    rng = np.random.default_rng(params.seed)
    readings = pre.apply(simulate_readings(lib, axis, params, model, rng))
    usable = np.any(readings > 0, axis=1)
    beam, f = MaterialBeamModelParams(), FilterParams().foreign_likelihood
    h, u = beam.z_hit / (beam.z_hit + beam.z_rand), beam.z_rand / (beam.z_hit + beam.z_rand)
    m, k = len(names), params.draws
    out = []
    for name in functions:
        lik = np.zeros((len(readings), m))
        if usable.any():
            lik[usable] = Similarity(name, prepared, axis, similarity).likelihood(readings[usable])
        evidence = usable & (lik.max(axis=1) >= f)
        logp = np.log(h * (1 - beam.p_missed) * lik + u * f / 2)
        diff = np.where(
            evidence[:, None],
            logp[np.arange(len(readings)), np.repeat(np.arange(m), k)][:, None] - logp,
            0.0,
        )
        best = np.eye(m)[np.argmax(lik, axis=1)] * evidence[:, None]
        per = lambda a: a.reshape(m, k, *a.shape[1:]).mean(axis=1)  # noqa: E731
        log_ratio = per(diff)
        flagged = tuple((names[i], names[j], float(np.exp(log_ratio[i, j])))
                        for i in range(m) for j in range(m)
                        if i != j and np.exp(log_ratio[i, j]) < params.factor)  # fmt: skip
        out.append(CheckResult(name, names, per(lik), log_ratio, per(best),
                               per((~evidence).astype(float)), flagged))  # fmt: skip
    return out
