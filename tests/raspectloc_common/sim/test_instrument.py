"""Simulated Raman instrument: line shape, calibration error, response, optics, noise, errors."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import curve_fit
from scipy.special import voigt_profile

from raspectloc_common.pixel_axis import to_library_axis
from raspectloc_common.sim.instrument import (
    InstrumentParams,
    InstrumentSimulator,
    MaterialOptics,
    ResponseParams,
)
from raspectloc_common.spectra import SpectralAxis

FINE = np.arange(100.0, 1400.0, 0.05)
NO_FLUO = MaterialOptics(fluorescence=(0.0, 0.0))
QUIET = InstrumentParams(
    calibration_offset_cm=0.0, calibration_stretch=0.0, response=ResponseParams(kind="flat"),
    peak_signal_e_at_1m=1e8, default_optics=NO_FLUO, dark_current_e_per_s=0.0, read_noise_e=0.0,
    full_well_e=1e12, adc_gain_counts_per_e=1.0, full_scale_counts=1e15, cosmic_ray_rate=0.0,
)  # fmt: skip
LIBRARY = SpectralAxis.linear(146.7885, 1284.808, 512)


def _delta(at=1000.0):
    y = np.zeros_like(FINE)
    y[np.argmin(np.abs(FINE - at))] = 1.0
    return y


def _gauss(x, a, c, s):
    return a * np.exp(-0.5 * ((x - c) / s) ** 2)


def _sim(params=QUIET, sources=None, seed=0):
    sources = sources or [("a", FINE, _delta())]
    return InstrumentSimulator(params, sources, np.random.default_rng(seed))


def _read(sim, n=1, source=0, r=1.0, seed=1, exposure=1.0):
    return sim.read(np.full(n, source), np.full(n, r), exposure, np.random.default_rng(seed))


def test_gaussian_line_width_measured_from_the_output():
    for fwhm in (4.0, 6.0, 10.0):
        sim = _sim(dataclasses.replace(QUIET, line_fwhm_cm=fwhm))
        counts = _read(sim)[0]
        x = sim.true_wavenumbers
        near = np.abs(x - 1000.0) < 3 * fwhm
        (_, c, s), _ = curve_fit(_gauss, x[near], counts[near], p0=(counts.max(), 1000.0, 3.0))
        assert 2 * math.sqrt(2 * math.log(2)) * abs(s) == pytest.approx(fwhm, rel=0.01)
        assert c == pytest.approx(1000.0, abs=0.05)
        assert counts.max() == pytest.approx(1e8, rel=0.02)  # strongest pixel: peak signal


def test_voigt_line_shape_against_scipy():
    prm = dataclasses.replace(QUIET, line_shape="voigt", lorentz_fraction=0.5, line_fwhm_cm=6.0)
    sim = _sim(prm)
    out = _read(sim)[0]
    x = sim.true_wavenumbers
    f_l = 3.0  # 0.5 * 6; Gaussian part from Olivero & Longbothum (1977)
    f_g = math.sqrt((6.0 - 0.5346 * f_l) ** 2 - 0.2166 * f_l**2)
    ref = voigt_profile(x - 1000.0, f_g / 2.3548200450309493, f_l / 2)
    scale = (ref @ out) / (ref @ ref)
    assert np.max(np.abs(out - scale * ref)) < 2e-3 * out.max()
    # Measured total FWHM of a Voigt fitted to the output.
    model = lambda v, a, c, s, g: a * voigt_profile(v - c, abs(s), abs(g))  # noqa: E731
    p, _ = curve_fit(model, x, out, p0=(out.max() * 5, 1000.0, 2.0, 1.0))
    v = np.linspace(980, 1020, 40001)
    prof = model(v, *p)
    width = np.ptp(v[prof >= prof.max() / 2])
    assert width == pytest.approx(6.0, rel=0.01)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_calibration_error_moves_the_peak_as_documented(seed):
    prm = dataclasses.replace(QUIET, calibration_offset_cm=3.0, calibration_stretch=0.002)
    sim = _sim(prm, seed=seed)
    o, s = sim.true_offset_cm, sim.true_stretch
    assert 0 < abs(o) <= 3.0 and 0 < abs(s) <= 0.002
    np.testing.assert_allclose(
        sim.true_wavenumbers, o + (1 + s) * sim.calibration.wavenumbers(), rtol=1e-12
    )
    spectrum = to_library_axis(_read(sim), sim.calibration.wavenumbers(), LIBRARY)[0]
    x = LIBRARY.wavenumbers
    near = np.abs(x - 1000.0) < 15
    (_, c, _), _ = curve_fit(_gauss, x[near], spectrum[near], p0=(spectrum.max(), 1000.0, 3.0))
    assert c == pytest.approx((1000.0 - o) / (1.0 + s), abs=0.3)
    assert abs(c - 1000.0) > 0.3 or abs(o + 1000 * s) < 0.6  # the shift is really there


def test_saturation_at_full_scale_and_at_full_well():
    prm = dataclasses.replace(QUIET, full_well_e=1e6, full_scale_counts=65_535.0,
                              cosmic_ray_rate=5.0, read_noise_e=10.0)  # fmt: skip
    counts = _read(_sim(prm), n=20)
    assert counts.max() == 65_535.0 and np.all(counts <= 65_535.0) and counts.min() >= 0
    prm = dataclasses.replace(prm, full_well_e=2e5, adc_gain_counts_per_e=0.05)
    counts = _read(_sim(prm), n=20)
    assert counts.max() == pytest.approx(1e4) and np.all(counts <= 1e4)
    assert np.all(counts == np.rint(counts))


def test_shot_noise_variance_equals_mean():
    smooth = 0.001 + np.exp(-0.5 * ((FINE - 700.0) / 300.0) ** 2)
    prm = dataclasses.replace(QUIET, peak_signal_e_at_1m=3000.0)
    counts = _read(_sim(prm, [("a", FINE, smooth)]), n=3000, seed=5)
    mean, var = counts.mean(axis=0), counts.var(axis=0, ddof=1)
    for lo, hi in ((5.0, 300.0), (300.0, 3001.0)):  # exact Poisson and normal branches
        use = (mean > lo) & (mean < hi)
        assert use.sum() > 50
        ratio = var[use] / (mean[use] + 1 / 12)  # + rounding to integer counts
        # Each ratio has sd ~ sqrt(2 / 3000); the mean over pixels is tighter still.
        assert ratio.mean() == pytest.approx(1.0, abs=0.02)
        assert np.all(np.abs(ratio - 1) < 6 * math.sqrt(2 / 3000) + 0.05)


def test_response_curve_is_applied():
    flat_src = [("a", FINE, np.ones_like(FINE))]
    si = ResponseParams()
    sim = _sim(dataclasses.replace(QUIET, response=si), flat_src)
    out = _read(sim)[0]
    wl = 1e7 / (1e7 / 785.0 - sim.true_wavenumbers)
    qe = 0.9 * (1 - np.exp(-0.085 * np.exp(-(wl - 800.0) / 98.0) * 20.0))
    inside = (sim.true_wavenumbers > 150) & (sim.true_wavenumbers < 1350)
    o, q = out[inside], qe[inside]  # the source is flat there (its edges are broadened)
    np.testing.assert_allclose(o / o[0], q / q[0], rtol=1e-3)
    assert qe[-1] / qe[0] == pytest.approx(0.51 / 0.86, rel=0.03)
    np.testing.assert_allclose(si.quantum_efficiency(wl), qe, rtol=1e-12)


def test_cross_section_ratio_and_range_and_exposure():
    optics = (MaterialOptics("weak", 0.1, (0, 0)), MaterialOptics("strong", 2.0, (0, 0)))
    prm = dataclasses.replace(QUIET, materials=optics, peak_signal_e_at_1m=1e6)
    sim = _sim(prm, [("weak", FINE, _delta()), ("strong", FINE, _delta()), ("x", FINE, _delta())])
    weak, strong, other = (_read(sim, source=i).max() for i in range(3))
    assert strong / weak == pytest.approx(20.0, rel=0.01)
    assert other == pytest.approx(1e6, rel=0.01)  # default optics: cross-section 1
    assert _read(sim, r=2.0).max() == pytest.approx(0.25e5, rel=0.02)
    assert _read(sim, exposure=0.5).max() == pytest.approx(0.5e5, rel=0.02)


def test_fluorescence_per_material():
    fl = MaterialOptics("f", 1.0, (2.0, 2.0), (1000.0, 1000.0), (300.0, 300.0))
    var = MaterialOptics("v", 1.0, (0.5, 1.5))
    prm = dataclasses.replace(QUIET, materials=(fl, var), peak_signal_e_at_1m=1e6)
    src = [(n, FINE, _delta(400.0)) for n in ("f", "n", "v")]
    sim = _sim(prm, src)
    f, n, v = (_read(sim, n=50, source=i) for i in range(3))
    x = sim.true_wavenumbers
    expected = 2.0 * 1e6 * np.exp(-0.5 * ((x - 1000.0) / 300.0) ** 2)
    far = np.abs(x - 400.0) > 40
    np.testing.assert_allclose((f - n).mean(axis=0)[far], expected[far], rtol=0.01, atol=300)
    assert np.all(n[:, far] < 50)  # default optics here: none
    assert v[:, far].sum(axis=1).std() > 0.1 * v[:, far].sum(axis=1).mean()  # drawn per reading


def test_zero_signal_and_zero_exposure_give_dark_only():
    prm = dataclasses.replace(
        QUIET, dark_current_e_per_s=1e5, read_noise_e=10.0, adc_gain_counts_per_e=0.5,
        default_optics=MaterialOptics(fluorescence=(1.0, 3.0)),
    )  # fmt: skip
    sim = _sim(prm, [("zero", FINE, np.zeros_like(FINE)), ("a", FINE, _delta())])
    for counts in (_read(sim, n=200, source=0), _read(sim, n=200, source=1, exposure=0.0)):
        assert counts.mean() == pytest.approx(0.5 * 1000.0, abs=0.5)
        assert counts.std() == pytest.approx(0.5 * math.sqrt(1000 + 100), rel=0.05)
    assert not sim.unit_spectra[0].any()


def test_inputs_untouched_and_same_seed_same_counts():
    y = np.exp(-0.5 * ((FINE - 600) / 5) ** 2) - 0.1  # negative values are clipped, not kept
    y0 = y.copy()
    src = [("a", FINE, y), ("b", FINE, y)]
    idx, r = np.array([0, 1, 1]), np.array([1.0, 2.0, 3.0])
    idx0, r0 = idx.copy(), r.copy()
    a = InstrumentSimulator(InstrumentParams(), src, np.random.default_rng(4))
    b = InstrumentSimulator(InstrumentParams(), src, np.random.default_rng(4))
    ca = a.read(idx, r, 1.0, np.random.default_rng(9))
    np.testing.assert_array_equal(ca, b.read(idx, r, 1.0, np.random.default_rng(9)))
    assert not np.array_equal(ca, a.read(idx, r, 1.0, np.random.default_rng(10)))
    np.testing.assert_array_equal(y, y0)
    np.testing.assert_array_equal(idx, idx0)
    np.testing.assert_array_equal(r, r0)
    assert a.true_offset_cm == b.true_offset_cm and ca.shape == (3, 1024)
    assert np.all(np.isfinite(ca)) and a.unit_spectra.min() >= 0
    with pytest.raises(ValueError):
        a.unit_spectra[0, 0] = 1.0


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("pixels", 1, "pixels must be an integer >= 2"),
        ("laser_nm", -1.0, "laser_nm must be finite and > 0"),
        ("line_shape", "lorentz", "line_shape: expected 'gaussian' or 'voigt'"),
        ("line_fwhm_cm", 0.0, "line_fwhm_cm must be finite and > 0"),
        ("lorentz_fraction", 1.5, r"lorentz_fraction must be in \[0, 1\]"),
        ("calibration_offset_cm", -1.0, "calibration_offset_cm must be finite and >= 0"),
        ("calibration_stretch", 0.5, "calibration_stretch must be in"),
        ("peak_signal_e_at_1m", 0.0, "peak_signal_e_at_1m must be finite and > 0"),
        ("full_well_e", math.inf, "full_well_e must be finite"),
        ("read_noise_e", -1.0, "read_noise_e must be finite and >= 0"),
        ("cosmic_ray_max_width", 0, "cosmic_ray_max_width must be >= 1"),
        ("cosmic_ray_amplitude_e", (5.0, 1.0), "cosmic_ray_amplitude_e must be finite"),
        ("materials", (MaterialOptics("a"), MaterialOptics("a")), "name 'a' listed more"),
    ],
)
def test_params_errors_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        InstrumentParams(**{field: value})


def test_optics_and_response_errors():
    with pytest.raises(ValueError, match=r"materials\[w\].cross_section must be finite"):
        MaterialOptics("w", cross_section=-1.0)
    with pytest.raises(ValueError, match=r"materials\[w\].fluorescence must be"):
        MaterialOptics("w", fluorescence=(2.0, 1.0))
    with pytest.raises(ValueError, match=r"materials\[w\].fluorescence_width_cm must be > 0"):
        MaterialOptics("w", fluorescence_width_cm=(0.0, 1.0))
    with pytest.raises(ValueError, match=r"response.qe_max must be in \(0, 1\]"):
        ResponseParams(qe_max=1.2)
    with pytest.raises(ValueError, match="response.kind: expected"):
        ResponseParams(kind="ingaas")


def test_read_and_source_errors_name_the_argument():
    sim = _sim()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="source_index: 1 outside 0..0"):
        sim.read(np.array([1]), np.array([1.0]), 1.0, rng)
    with pytest.raises(ValueError, match="source_index: expected a 1-D integer array"):
        sim.read(np.array([0.5]), np.array([1.0]), 1.0, rng)
    with pytest.raises(ValueError, match=r"ranges: expected shape \(1,\)"):
        sim.read(np.array([0]), np.array([1.0, 2.0]), 1.0, rng)
    with pytest.raises(ValueError, match="ranges: must be finite and > 0"):
        sim.read(np.array([0]), np.array([0.0]), 1.0, rng)
    with pytest.raises(ValueError, match="exposure must be finite and >= 0"):
        sim.read(np.array([0]), np.array([1.0]), -1.0, rng)
    with pytest.raises(ValueError, match="sources: expected at least one"):
        InstrumentSimulator(QUIET, [], rng)
    with pytest.raises(ValueError, match=r"sources\[0\]: expected \(name, wavenumbers, intens"):
        InstrumentSimulator(QUIET, [("a", FINE[::-1], FINE)], rng)
    assert sim.read(np.zeros(0, int), np.zeros(0), 1.0, rng).shape == (0, 1024)
