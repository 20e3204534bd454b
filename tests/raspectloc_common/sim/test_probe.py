"""Probe physics on a tiny hand-made map where ranges and materials are known."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from raspectloc_common.sim.probe import (
    FluorescenceParams,
    ProbePhysicsParams,
    ProbeSimulator,
    preprocess_readings,
)
from raspectloc_common.spectra import PreprocessingParams, Preprocessor

from .conftest import AXIS, tiny_map

QUIET = ProbePhysicsParams(
    fluorescence=FluorescenceParams(amplitude_e_at_1m=(0.0, 0.0)),
    dark_current_e_per_s=0.0,
    read_noise_e=0.0,
    cosmic_ray_rate=0.0,
    full_scale_counts=1e9,
)
EAST, NORTH, WEST, SOUTH = 0.0, math.pi / 2, math.pi, -math.pi / 2


def _read(params, poses, bearings, seed=0, with_ranges=False, world=None):
    sim = ProbeSimulator(world or tiny_map(), params)
    return sim.read(
        np.atleast_2d(poses), np.atleast_1d(bearings), np.random.default_rng(seed), with_ranges
    )


def _repeat(pose, bearing, n):
    return np.repeat(np.array([pose], dtype=float), n, axis=0), np.full(n, bearing)


def test_known_ranges_materials_and_missing_spectra():
    poses = np.array([[1.05, 1.05, 0.0]] * 4)
    r = _read(QUIET, poses, [EAST, SOUTH, NORTH, WEST], with_ranges=True)
    # East: wall A at x = 3.0; south: B at y = 0.3; north: plain at y = 3.5; west: open.
    np.testing.assert_allclose(r.truth_range[:3], [1.95, 0.75, 2.45], atol=1e-9)
    assert math.isinf(r.truth_range[3])
    np.testing.assert_array_equal(r.truth_material, [0, 1, -1, -1])
    np.testing.assert_array_equal(r.has_spectrum, [True, True, False, False])
    assert np.all(np.isfinite(r.spectra[:2])) and np.all(np.isnan(r.spectra[2:]))
    # The plain obstacle still gives a range; open space gives none.
    assert np.isfinite(r.ranges[2]) and np.isnan(r.ranges[3])


def test_beyond_max_range_has_no_spectrum_and_no_range():
    params = dataclasses.replace(QUIET, max_range_m=1.5)
    r = _read(params, [[1.05, 1.05, 0.0]] * 2, [EAST, SOUTH], with_ranges=True)
    np.testing.assert_array_equal(r.has_spectrum, [False, True])
    assert np.isnan(r.ranges[0]) and np.isfinite(r.ranges[1])
    assert math.isinf(r.truth_range[0])


def test_ranges_off_unless_asked_and_noise_sigma():
    poses, bearings = _repeat([1.05, 1.05, 0.0], EAST, 4000)
    assert np.all(np.isnan(_read(QUIET, poses, bearings).ranges))
    r = _read(QUIET, poses, bearings, with_ranges=True)
    assert r.ranges.mean() == pytest.approx(1.95, abs=4 * 0.01 / math.sqrt(4000))
    assert r.ranges.std() == pytest.approx(0.01, rel=0.05)


def test_bearing_is_in_the_robot_frame():
    r = _read(QUIET, [[1.05, 1.05, math.pi / 2]], [-math.pi / 2])  # facing north, looking right
    assert r.truth_range[0] == pytest.approx(1.95) and r.truth_material[0] == 0


def test_mean_counts_scale_as_inverse_square_of_range():
    n = 3000
    sim = ProbeSimulator(tiny_map(), QUIET)
    near = sim.read(*_repeat([2.0, 1.05, 0.0], EAST, n), np.random.default_rng(1))
    far = sim.read(*_repeat([1.0, 1.05, 0.0], EAST, n), np.random.default_rng(2))
    assert near.truth_range[0] == pytest.approx(1.0) and far.truth_range[0] == pytest.approx(2.0)
    # Total counts are Poisson sums: relative standard error ~ 1 / sqrt(n * total) << 1 %.
    ratio = near.spectra.sum() / far.spectra.sum()
    assert ratio == pytest.approx(4.0, rel=0.01)
    # The brightest bin at 1 m averages peak_signal_e_at_1m.
    assert near.spectra.max(axis=1).mean() == pytest.approx(10_000.0, rel=0.01)


def test_mean_counts_match_expected_electrons_with_all_terms():
    params = dataclasses.replace(
        ProbePhysicsParams(),
        cosmic_ray_rate=0.0,
        fluorescence=FluorescenceParams((1000.0, 1000.0), (0.5, 0.5), (0.8, 0.8)),
    )
    sim = ProbeSimulator(tiny_map(), params)
    n = 2000
    r = sim.read(*_repeat([1.05, 1.05, 0.0], EAST, n), np.random.default_rng(3))
    expected = sim.expected_electrons([0], [1.95], np.array([[1000.0, 0.5, 0.8]]))[0]
    # Per bin: Poisson + read noise variance; 5 standard errors.
    se = np.sqrt((expected + params.read_noise_e**2) / n)
    assert np.all(np.abs(r.spectra.mean(axis=0) - expected) < 5 * se + 0.5)


def test_expected_electrons_matches_a_loop_of_the_formula():
    params = ProbePhysicsParams(laser_power_w=0.2, integration_time_s=0.005)
    world = tiny_map()
    sim = ProbeSimulator(world, params)
    material, ranges = np.array([0, 1, 1]), np.array([0.5, 2.0, 0.01])
    fluo = np.array([[800.0, 0.4, 0.6], [2000.0, 1.2, 1.0], [0.0, 0.5, 0.5]])
    got = sim.expected_electrons(material, ranges, fluo)
    x = (AXIS.wavenumbers - AXIS.min) / (AXIS.max - AXIS.min)
    for k in range(3):
        s = world.spectra[material[k]]
        r = max(ranges[k], params.min_range_m)
        scale = (0.2 / 0.1) * (0.005 / 0.01) / r**2
        for i in range(AXIS.n):
            base = fluo[k, 0] * scale * math.exp(-0.5 * ((x[i] - fluo[k, 1]) / fluo[k, 2]) ** 2)
            want = 10_000.0 * scale * s[i] / s.max() + base + 1000.0 * 0.005
            assert got[k, i] == pytest.approx(want, rel=1e-12, abs=1e-9)


def test_clipping_to_full_scale_and_zero():
    params = dataclasses.replace(QUIET, full_scale_counts=5000.0, read_noise_e=50.0)
    r = _read(params, *_repeat([2.0, 1.05, 0.0], EAST, 50))
    assert r.spectra.max() == 5000.0 and r.spectra.min() == 0.0
    assert np.all(r.spectra == np.rint(r.spectra))
    assert (r.spectra == 5000.0).any(axis=1).all()


def test_cosmic_rays_are_rare_large_and_narrow():
    params = dataclasses.replace(QUIET, cosmic_ray_rate=3.0)
    sim = ProbeSimulator(tiny_map(), params)
    n = 2000
    poses, bearings = _repeat([1.05, 1.05, 0.0], EAST, n)
    r = sim.read(poses, bearings, np.random.default_rng(4))
    expected = sim.expected_electrons([0], [1.95])[0]
    spiky = r.spectra - expected > 4000.0  # Poisson noise here is below 30 sigma of that
    assert spiky.any(axis=1).mean() == pytest.approx(1 - math.exp(-3.0), abs=0.03)
    assert spiky.sum(axis=1).max() <= 3 * 12  # widths 1..3, a handful of spikes at most
    clean = ProbeSimulator(tiny_map(), QUIET).read(poses, bearings, np.random.default_rng(4))
    assert not (clean.spectra - expected > 4000.0).any()


def test_preprocessed_mean_is_close_to_the_map_spectrum():
    world = tiny_map()
    sim = ProbeSimulator(world, ProbePhysicsParams())
    poses, bearings = _repeat([2.0, 1.05, 0.0], EAST, 200)
    r = sim.read(poses, bearings, np.random.default_rng(5))
    pre = Preprocessor(PreprocessingParams(), AXIS)
    obs = preprocess_readings(r, pre)
    ref = pre.apply(world.spectra[0])
    mean = obs.mean(axis=0)
    cosine = mean @ ref / (np.linalg.norm(mean) * np.linalg.norm(ref))
    assert cosine > 0.99
    # A single reading is noisier but still clearly this material rather than B.
    other = pre.apply(world.spectra[1])
    single = obs[0]
    assert single @ ref / np.linalg.norm(single) / np.linalg.norm(ref) > 0.9
    assert single @ other / np.linalg.norm(single) / np.linalg.norm(other) < 0.5


def test_preprocess_readings_keeps_nan_rows_and_checks_axis():
    r = _read(QUIET, [[1.05, 1.05, 0.0]] * 2, [EAST, WEST])
    pre = Preprocessor(PreprocessingParams(), AXIS)
    out = preprocess_readings(r, pre)
    assert np.all(np.isfinite(out[0])) and np.all(np.isnan(out[1]))
    from raspectloc_common.spectra import SpectralAxis

    with pytest.raises(ValueError, match="axis"):
        preprocess_readings(r, Preprocessor(PreprocessingParams(), SpectralAxis.linear(0, 1, 200)))


def test_seeded_repeatable_and_inputs_untouched():
    world = tiny_map()
    lib = np.array(world.spectra)
    poses = np.array([[1.05, 1.05, 0.0], [2.0, 1.05, 0.3], [1.5, 2.0, -2.0]])
    bearings = np.array([0.0, -0.2, 1.0])
    keep = poses.copy(), bearings.copy()
    sim = ProbeSimulator(world, ProbePhysicsParams(cosmic_ray_rate=0.5))
    a = sim.read(poses, bearings, np.random.default_rng(9), with_ranges=True)
    b = sim.read(poses, bearings, np.random.default_rng(9), with_ranges=True)
    for field in ("spectra", "ranges", "has_spectrum", "truth_range"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    c = sim.read(poses, bearings, np.random.default_rng(10), with_ranges=True)
    assert not np.array_equal(a.spectra[a.has_spectrum], c.spectra[c.has_spectrum])
    np.testing.assert_array_equal(world.spectra, lib)
    np.testing.assert_array_equal(poses, keep[0])
    np.testing.assert_array_equal(bearings, keep[1])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"max_range_m": 0.0}, "max_range_m"),
        ({"read_noise_e": -1.0}, "read_noise_e"),
        ({"peak_signal_e_at_1m": float("nan")}, "peak_signal_e_at_1m"),
        ({"cosmic_ray_max_width": 0}, "cosmic_ray_max_width"),
        ({"cosmic_ray_amplitude_e": (10.0, 5.0)}, "cosmic_ray_amplitude_e"),
        ({"min_range_m": 20.0}, "min_range_m"),
    ],
)
def test_params_reject_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ProbePhysicsParams(**kwargs)


def test_read_rejects_bad_shapes():
    sim = ProbeSimulator(tiny_map(), QUIET)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="poses"):
        sim.read(np.zeros((2, 2)), np.zeros(2), rng)
    with pytest.raises(ValueError, match="bearings"):
        sim.read(np.zeros((2, 3)), np.zeros(3), rng)
    with pytest.raises(ValueError, match="finite"):
        sim.read(np.full((1, 3), np.nan), np.zeros(1), rng)


# ---- instrument path ------------------------------------------------------------------------
def _instrument_sim(raw=None, seed=0, **kwargs):
    from raspectloc_common.sim.instrument import InstrumentParams

    inst = InstrumentParams(**kwargs)
    return ProbeSimulator(tiny_map(), ProbePhysicsParams(), inst, raw, np.random.default_rng(seed))


def test_instrument_path_keeps_the_library_axis_and_has_spectrum():
    poses = np.array([[1.05, 1.05, 0.0]] * 4)
    bearings = [EAST, SOUTH, NORTH, WEST]
    lib = _read(ProbePhysicsParams(), poses, bearings, with_ranges=True)
    r = _instrument_sim().read(poses, np.array(bearings), np.random.default_rng(0), True)
    assert r.axis.same_as(AXIS) and r.spectra.shape == (4, AXIS.n)
    np.testing.assert_array_equal(r.has_spectrum, lib.has_spectrum)
    np.testing.assert_array_equal(r.truth_material, lib.truth_material)
    assert np.all(np.isfinite(r.spectra[:2])) and np.all(np.isnan(r.spectra[2:]))
    # Material A's library peak (500 cm^-1) is where the instrument's converted peak is.
    x = AXIS.wavenumbers
    assert abs(x[np.argmax(r.spectra[0])] - 500.0) < 15.0


def test_instrument_path_uses_the_raw_spectrum_by_material_name():
    from raspectloc_common.raw_spectra import RawSpectrum

    fine = np.arange(90.0, 1310.0, 0.5)
    raw = {"A": RawSpectrum("A", fine, np.exp(-0.5 * ((fine - 700.0) / 1.0) ** 2))}
    n = 50
    poses, bearings = _repeat([2.0, 1.05, 0.0], EAST, n)
    sim = _instrument_sim(raw, cosmic_ray_rate=0.0)
    mean = sim.read(poses, bearings, np.random.default_rng(3)).spectra.mean(axis=0)
    assert abs(AXIS.wavenumbers[np.argmax(mean)] - 700.0) < 10.0
    # Range dependence as on the library path: 1/r^2.
    near = sim.read(*_repeat([2.5, 1.05, 0.0], EAST, n), np.random.default_rng(4)).spectra
    assert near.max(axis=1).mean() / mean.max() == pytest.approx(4.0, rel=0.1)


def test_instrument_default_is_the_library_path_and_axis_must_fit():
    poses, bearings = _repeat([1.05, 1.05, 0.0], EAST, 5)
    a = ProbeSimulator(tiny_map(), QUIET).read(poses, bearings, np.random.default_rng(1))
    b = ProbeSimulator(tiny_map(), QUIET, None, None, None).read(
        poses, bearings, np.random.default_rng(1)
    )
    np.testing.assert_array_equal(a.spectra, b.spectra)
    with pytest.raises(ValueError, match="axis: library range 100..1300 cm"):
        _instrument_sim(wavelength_coeffs=(800.0, 0.05, 0.0, 0.0))


def test_saturated_readings_are_flagged_on_both_paths():
    # Far from the wall: no pixel near full well; a hundred times the signal: every one.
    poses, bearings = _repeat([1.05, 1.05, 0.0], EAST, 5)
    rng = np.random.default_rng(0)
    weak = _instrument_sim(cosmic_ray_rate=0.0).read(poses, bearings, rng)
    assert weak.saturated is not None and not weak.saturated.any()
    strong = _instrument_sim(cosmic_ray_rate=0.0, peak_signal_e_at_1m=1e8).read(poses, bearings, rng)
    assert strong.saturated.all() and strong.has_spectrum.all()
    lib = ProbeSimulator(
        tiny_map(), dataclasses.replace(QUIET, peak_signal_e_at_1m=1e9, full_scale_counts=65_535.0)
    )
    assert lib.read(poses, bearings, rng).saturated.all()
    none = ProbeSimulator(tiny_map(), QUIET).read(*_repeat([1.05, 1.05, 0.0], NORTH, 3), rng)
    assert not none.has_spectrum.any() and not none.saturated.any()
