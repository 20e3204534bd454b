"""Tests for raspectloc_common.similarity: formulas, scipy cross-checks, contract, dataset."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from raspectloc_common import _similarity_kernels, similarity
from raspectloc_common.similarity import (
    FUNCTIONS,
    Similarity,
    SimilarityParams,
    distance,
    likelihood,
)
from raspectloc_common.spectra import PreprocessingParams, Preprocessor, SpectralAxis

AXIS = SpectralAxis(np.cumsum(np.random.default_rng(5).uniform(1.0, 3.0, 24)) + 100.0)


def _spectra(rows: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.gamma(0.7, 1.0, (rows, AXIS.n))
    x[rng.random(x.shape) < 0.2] = 0.0  # exact zeros exercise Mod.L2's a == 0 branch
    x[:, 0] += 0.1  # no all-zero rows
    return x


OBS, LIB = _spectra(3, 1), _spectra(4, 2)


# Plain per-pair loops written from the formulas in DESIGN.md ------------------------------
def _sam(a, b):
    dot = sum(x * y for x, y in zip(a, b, strict=True))
    return math.acos(max(-1.0, min(1.0, dot / math.sqrt(sum(a * a) * sum(b * b)))))


def _kl(a, b, eps):
    n = len(a)
    p = [(x / sum(a) + eps) / (1 + n * eps) for x in a]
    q = [(y / sum(b) + eps) / (1 + n * eps) for y in b]
    return sum(pi * math.log(pi / qi) for pi, qi in zip(p, q, strict=True))


def _w1(a, b, nu):
    ca = cb = total = 0.0
    for i in range(len(a) - 1):
        ca += a[i] / sum(a)
        cb += b[i] / sum(b)
        total += abs(ca - cb) * (nu[i + 1] - nu[i])
    return total


def _modl2(a, b, scale):
    a = [x * scale / sum(a) for x in a]
    b = [y * scale / sum(b) for y in b]
    w = max(a) / (1 - max(a))
    f2 = 0.0
    for x, y in zip(a, b, strict=True):
        c = (1 / w if x != 0 else w) if y > x else 1.0
        f2 += c * (x - y) ** 2
    return math.sqrt(f2)


def _slk(a, b, window):
    n, s = len(a), 0.0
    for i in range(n):
        s += a[i] * b[i]
        for j in range(-window, window + 1):
            if 0 <= i + j < n:
                s += (a[i] - a[i + j]) * (b[i] - b[i + j])
    return s


def _loop(name, obs, lib, p):
    fn = {
        "sam": lambda a, b: _sam(a, b),
        "kl": lambda a, b: _kl(a, b, p.kl_epsilon),
        "wasserstein": lambda a, b: _w1(a, b, AXIS.wavenumbers),
        "modl2": lambda a, b: _modl2(a, b, p.modl2_sum),
        "slk": lambda a, b: _slk(a, b, p.slk_window),
    }[name]
    return np.array([[fn(a, b) for b in lib] for a in obs])


@pytest.mark.parametrize("name", FUNCTIONS)
def test_distance_matches_per_pair_loop(name):
    # Mod.L2 needs max < 1 after scaling; on 24 bins a sum of 7 would break that, so scale to 1.
    p = SimilarityParams(modl2_sum=1.0)
    np.testing.assert_allclose(
        distance(name, OBS, LIB, AXIS, p), _loop(name, OBS, LIB, p), rtol=1e-9, atol=1e-12
    )


@pytest.mark.parametrize("name", ["wasserstein", "modl2"])
def test_numpy_fallback_matches_compiled_kernel(name, monkeypatch):
    fast = distance(name, OBS, LIB, AXIS)
    monkeypatch.setattr(_similarity_kernels, "available", False)
    monkeypatch.setattr(similarity, "_CHUNK_ELEMENTS", 50)  # forces several slabs
    np.testing.assert_allclose(distance(name, OBS, LIB, AXIS), fast, rtol=1e-12, atol=1e-14)


@pytest.mark.skipif(not _similarity_kernels.available, reason="numba not installed")
@pytest.mark.parametrize("name", FUNCTIONS)
@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_likelihood_matches_numpy(name, threads):
    # The filter's path (one compiled pass per row, rows over the threads) against the numpy
    # formulas; 37 rows so the blocks are uneven, 1-D input too.
    import numba

    p = SimilarityParams(modl2_sum=1.0, slk_exponent=1.7, slk_window=2)
    sim = Similarity(name, LIB, AXIS, p)
    obs = _spectra(37, 9)
    before = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        got = sim.likelihood(obs)
    finally:
        numba.set_num_threads(before)
    assert sim._compiled is not None
    np.testing.assert_allclose(got, sim._likelihood_numpy(obs), rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(sim.likelihood(obs[4]), got[4], rtol=1e-14)
    monkey = Similarity(name, LIB, AXIS, p)
    monkey._compiled = None  # the numba-less path through the public method
    np.testing.assert_allclose(monkey.likelihood(obs), got, rtol=1e-11, atol=1e-14)


def test_likelihood_formulas():
    p = SimilarityParams(sam_k=0.3, kl_k=2.0, wasserstein_k=40.0, modl2_k=0.7, slk_exponent=2.0)
    d = {n: distance(n, OBS, LIB, AXIS, p) for n in FUNCTIONS}
    lik = {n: likelihood(n, OBS, LIB, AXIS, p) for n in FUNCTIONS}
    np.testing.assert_allclose(lik["sam"], np.exp(-d["sam"] / 0.3), rtol=1e-12)
    np.testing.assert_allclose(lik["kl"], np.exp(-(d["kl"] ** 2) / 2.0), rtol=1e-12)
    np.testing.assert_allclose(
        lik["wasserstein"], np.exp(-(d["wasserstein"] ** 2) / 40.0), rtol=1e-12
    )
    np.testing.assert_allclose(lik["modl2"], np.exp(-(d["modl2"] ** 2) / 0.7), rtol=1e-12)
    self_a = np.array([_slk(a, a, 3) for a in OBS])
    self_b = np.array([_slk(b, b, 3) for b in LIB])
    cos = d["slk"] / np.sqrt(np.outer(self_a, self_b))
    np.testing.assert_allclose(lik["slk"], np.clip(cos, 0, 1) ** 2, rtol=1e-10)


def test_wasserstein_matches_scipy():
    got = distance("wasserstein", OBS, LIB, AXIS)
    nu = AXIS.wavenumbers
    ref = [[scipy.stats.wasserstein_distance(nu, nu, a, b) for b in LIB] for a in OBS]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


def test_kl_matches_scipy_entropy():
    eps = SimilarityParams().kl_epsilon

    def smooth(x):
        return (x / x.sum() + eps) / (1 + x.size * eps)

    ref = [[scipy.stats.entropy(smooth(a), smooth(b)) for b in LIB] for a in OBS]
    np.testing.assert_allclose(distance("kl", OBS, LIB, AXIS), ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", FUNCTIONS)
class TestContract:
    """What every similarity function promises."""

    def test_shape_range_finite(self, name):
        lik = likelihood(name, OBS, LIB, AXIS)
        assert lik.shape == (3, 4) and lik.dtype == np.float64
        assert np.isfinite(lik).all() and (lik >= 0).all() and (lik <= 1).all()
        assert np.isfinite(distance(name, OBS, LIB, AXIS)).all()

    def test_inputs_untouched_and_repeatable(self, name):
        obs, lib = OBS.copy(), LIB.copy()
        first = likelihood(name, obs, lib, AXIS)
        np.testing.assert_array_equal(obs, OBS)
        np.testing.assert_array_equal(lib, LIB)
        np.testing.assert_array_equal(likelihood(name, obs, lib, AXIS), first)

    def test_object_and_1d_observation(self, name):
        sim = Similarity(name, LIB, AXIS)
        full = likelihood(name, OBS, LIB, AXIS)
        np.testing.assert_allclose(sim.likelihood(OBS), full, rtol=1e-12)
        np.testing.assert_allclose(sim.likelihood(OBS[1]), full[1], rtol=1e-12)
        assert sim.likelihood(OBS[1]).shape == (4,)
        np.testing.assert_allclose(sim.likelihood(OBS, validate=False), full, rtol=1e-12)

    def test_identical_spectrum_is_a_perfect_match(self, name):
        lik = likelihood(name, LIB * 3.0, LIB, AXIS)  # scale-free: a spectrum vs itself
        np.testing.assert_allclose(np.diag(lik), 1.0, atol=1e-6)

    def test_single_bin_spectrum_is_finite(self, name):
        delta = np.zeros(AXIS.n)
        delta[5] = 2.0
        lik = likelihood(name, np.vstack([OBS, delta]), np.vstack([LIB, delta]), AXIS)
        assert np.isfinite(lik).all() and (lik >= 0).all() and (lik <= 1).all()

    def test_large_library_is_finite(self, name):
        lib = _spectra(1000, 9)
        lik = Similarity(name, lib, AXIS).likelihood(OBS)
        assert lik.shape == (3, 1000) and np.isfinite(lik).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"observed": np.ones((2, 5))}, r"observed: expected shape \(k, 24\)"),
        ({"observed": np.ones((2, 2, 24))}, r"observed: expected shape"),
        ({"library": np.ones(24)}, r"library: expected shape \(m, 24\)"),
        ({"library": np.ones((2, 23))}, r"library: expected shape"),
        ({"observed": np.where(np.arange(24) == 3, np.nan, 1.0)}, r"observed: row 0 .*NaN"),
        ({"library": np.vstack([LIB[0], np.full(24, np.inf)])}, r"library: row 1 .*infinite"),
        ({"observed": np.vstack([OBS[0], -OBS[1]])}, r"observed: row 1 has a negative value"),
        ({"library": np.vstack([LIB[:2], np.zeros(24)])}, r"library: row 2 is all zero"),
        ({"axis": SpectralAxis.linear(0, 1, 30)}, r"library: expected shape \(k, 30\)"),
        ({"axis": np.arange(24.0)}, r"axis: expected a SpectralAxis"),
        ({"name": "cosine"}, r"name: unknown similarity function 'cosine'"),
    ],
)
def test_bad_input_raises(kwargs, match):
    args = {"name": "sam", "observed": OBS, "library": LIB, "axis": AXIS} | kwargs
    with pytest.raises(ValueError, match=match):
        likelihood(args["name"], args["observed"], args["library"], args["axis"])


def test_bad_params_raise():
    with pytest.raises(ValueError, match="kl_k: must be a finite number > 0, got 0"):
        SimilarityParams(kl_k=0)
    with pytest.raises(ValueError, match="slk_window: must be in 0..50"):
        SimilarityParams(slk_window=-1)


# The eight dataset spectra --------------------------------------------------------------
def _load(dataset):
    rows = [
        np.loadtxt(
            dataset / "spectra" / "interp512" / f"spec_{i}.csv", delimiter=",", usecols=(0, 1)
        )
        for i in range(8)
    ]
    return SpectralAxis(rows[0][:, 0]), np.array([r[:, 1] for r in rows])


def _noisy(clean, axis, rng):
    """Realistic readings: ~10,000 e- peaks, fluorescence, shot and read noise, one spike."""
    peak = clean / clean.max(axis=1, keepdims=True) * 10_000.0
    u = (axis.wavenumbers - axis.min) / (axis.max - axis.min)
    fluor = 30_000.0 * np.exp(-(((u - 0.7) / 0.6) ** 2)) + 8_000.0 * u
    counts = rng.poisson(peak + fluor).astype(np.float64) + rng.normal(0.0, 10.0, peak.shape)
    for row in counts:
        row[rng.integers(20, axis.n - 20)] += rng.uniform(20_000.0, 60_000.0)
    return counts


@pytest.mark.parametrize("name", FUNCTIONS)
def test_dataset_spectrum_most_likely_under_itself(cvssp_dataset, name):
    axis, spectra = _load(cvssp_dataset)
    pre = Preprocessor(PreprocessingParams(), axis)
    library = pre.apply(spectra)
    sim = Similarity(name, library, axis)
    assert (np.argmax(sim.likelihood(library), axis=1) == np.arange(8)).all()
    rng = np.random.default_rng(2023)
    for trial in range(5):
        lik = sim.likelihood(pre.apply(_noisy(spectra, axis, rng)))
        best = np.argmax(lik, axis=1)
        assert (best == np.arange(8)).all(), f"{name} trial {trial}: best matches {best}"
