"""Tests for raspectloc_common.spectra: axis, resampling, despiking, baselines, pipeline."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from pybaselines import Baseline

from raspectloc_common.config import from_mapping
from raspectloc_common.errors import ConfigError
from raspectloc_common.spectra import (
    BaselineParams,
    DespikeParams,
    PreprocessingParams,
    Preprocessor,
    SpectralAxis,
    despike,
    normalise,
    resample,
)

AXIS = SpectralAxis.linear(100.0, 1300.0, 256)


def _raman(axis, centres=(400.0, 700.0, 1000.0), width=15.0, height=1000.0):
    # HWHM 15 cm^-1 spans ~6 bins here, like the dataset's peaks on its 2.2 cm^-1 grid.
    x = axis.wavenumbers
    return sum(height / (1 + ((x - c) / width) ** 2) for c in centres)


def _fluorescence(axis, amplitude=4000.0):
    u = (axis.wavenumbers - axis.min) / (axis.max - axis.min)
    return amplitude * np.exp(-(((u - 0.7) / 0.6) ** 2)) + 0.25 * amplitude * u


def test_axis_spacing_and_weights_integrate():
    axis = SpectralAxis(np.array([0.0, 1.0, 3.0, 6.0]))
    np.testing.assert_array_equal(axis.spacing, [1.0, 2.0, 3.0])
    y = np.array([1.0, 2.0, 0.5, 4.0])
    assert axis.weights @ y == pytest.approx(np.trapezoid(y, axis.wavenumbers), rel=1e-12)
    assert (axis.n, axis.min, axis.max) == (4, 0.0, 6.0)


def test_resample_matches_np_interp_per_row():
    rng = np.random.default_rng(0)
    src = SpectralAxis(np.sort(rng.uniform(0, 100, 40)))
    dst = SpectralAxis.linear(src.min, src.max, 33)
    y = rng.random((3, 40))
    got = resample(y, src, dst)
    ref = [np.interp(dst.wavenumbers, src.wavenumbers, row) for row in y]
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(resample(y[1], src, dst), ref[1], rtol=1e-12)


def test_resample_outside_range_raises_or_fills():
    src, dst = SpectralAxis.linear(100, 1000, 10), SpectralAxis.linear(50, 1000, 10)
    with pytest.raises(
        ValueError, match=r"to_axis: range 50..1000 cm\^-1 lies outside .*100..1000"
    ):
        resample(np.ones((1, 10)), src, dst)
    out = resample(np.ones((1, 10)), src, dst, fill=0.0)
    assert out[0, 0] == 0.0 and out[0, -1] == 1.0


def test_resample_bad_shape():
    with pytest.raises(ValueError, match=r"spectra: expected shape \(k, 10\)"):
        resample(np.ones((2, 9)), SpectralAxis.linear(0, 1, 10), SpectralAxis.linear(0, 1, 5))


def test_despike_removes_cosmic_spike_and_keeps_peaks():
    rng = np.random.default_rng(1)
    clean = _raman(AXIS) + 200.0
    noisy = clean + rng.normal(0, 5, AXIS.n)
    spiked = noisy.copy()
    spiked[150] += 5000.0
    spiked[30:32] += 3000.0  # a two-bin spike (away from the peaks' steep flanks)
    out = despike(spiked[None, :])[0]
    assert abs(out[150] - noisy[150]) < 30 and np.abs(out[30:32] - noisy[30:32]).max() < 30
    untouched = np.ones(AXIS.n, dtype=bool)
    untouched[[150, 30, 31]] = False
    np.testing.assert_array_equal(out[untouched], spiked[untouched])
    # The replacement is the mean of the non-spike neighbours within the window.
    assert out[150] == pytest.approx(np.mean(spiked[[147, 148, 149, 151, 152, 153]]), rel=1e-12)


def test_despike_keeps_the_dataset_peaks(cvssp_dataset):
    rows = [
        np.loadtxt(
            cvssp_dataset / "spectra" / "interp512" / f"spec_{i}.csv", delimiter=",", usecols=(1,)
        )
        for i in range(8)
    ]
    y = np.array(rows)
    out = despike(y)
    change = np.abs(out - y).sum(axis=1) / y.sum(axis=1)
    assert (change < 0.02).all(), change  # a few isolated ROD points at most


def test_despike_flat_row_and_params():
    np.testing.assert_array_equal(despike(np.zeros((2, 20))), np.zeros((2, 20)))
    with pytest.raises(ValueError, match="threshold: must be > 0"):
        DespikeParams(threshold=0)


@pytest.mark.parametrize(
    ("method", "kwargs"),
    [
        ("modpoly", {"poly_order": 5, "max_iter": 100}),
        ("asls", {"lam": 1e5, "p": 0.01, "max_iter": 100}),
        ("airpls", {"lam": 1e5, "max_iter": 100}),
        ("snip", {"max_half_window": 40}),
    ],
)
def test_baseline_matches_pybaselines(method, kwargs):
    rng = np.random.default_rng(2)
    y = _raman(AXIS) + _fluorescence(AXIS) + rng.normal(0, 20, (3, AXIS.n))
    params = PreprocessingParams(
        despike=DespikeParams(enabled=False),
        baseline=BaselineParams(method=method),
        clip_negative=False,
        normalise="none",
    )
    got = Preprocessor(params, AXIS).apply(y)
    fitter = Baseline(AXIS.wavenumbers)
    ref = [row - getattr(fitter, method)(row, **kwargs)[0] for row in y]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6)


def test_default_removes_broad_fluorescence():
    rng = np.random.default_rng(3)
    peaks = _raman(AXIS, height=10_000.0)
    y = rng.poisson(peaks + _fluorescence(AXIS, 4 * peaks.max()), (20, AXIS.n)).astype(float)
    params = PreprocessingParams(clip_negative=False, normalise="none")
    out = Preprocessor(params, AXIS).apply(y)
    # The mean of 20 rows averages shot noise (0.02 of the peak per row) down to ~0.005.
    rms = np.sqrt(np.mean((out.mean(axis=0) - peaks) ** 2)) / peaks.max()
    assert rms < 0.04, rms  # measured 0.026; order 3 leaves 0.046
    order3 = PreprocessingParams(
        baseline=BaselineParams(poly_order=3), clip_negative=False, normalise="none"
    )
    out3 = Preprocessor(order3, AXIS).apply(y)
    assert np.sqrt(np.mean((out3.mean(axis=0) - peaks) ** 2)) / peaks.max() > rms


def test_normalise_modes_and_zero_rows():
    y = np.array([[1.0, 3.0, 0.0], [0.0, 0.0, 0.0], [-1.0, -1.0, 0.0]])
    np.testing.assert_allclose(normalise(y, "sum")[0], [0.25, 0.75, 0.0])
    np.testing.assert_allclose(normalise(y, "max")[0], [1 / 3, 1.0, 0.0])
    np.testing.assert_allclose(normalise(y, "vector")[0], np.array([1, 3, 0]) / np.sqrt(10))
    for how in ("sum", "max", "vector", "none"):
        out = normalise(y, how)
        assert np.isfinite(out).all() and (out[1] == 0).all()
    assert (normalise(y, "sum")[2] == 0).all()  # non-positive sum -> all zero, not flipped
    with pytest.raises(ValueError, match="how: unknown normalisation 'l1'"):
        normalise(y, "l1")


def test_preprocessor_contract():
    rng = np.random.default_rng(4)
    y = _raman(AXIS) + _fluorescence(AXIS) + rng.normal(0, 10, (4, AXIS.n))
    y[1] = 0.0
    keep = y.copy()
    pre = Preprocessor(PreprocessingParams(), AXIS)
    out = pre.apply(y)
    np.testing.assert_array_equal(y, keep)
    assert out.shape == y.shape and np.isfinite(out).all() and (out >= 0).all()
    assert (out[1] == 0).all()  # an all-zero row stays zero
    np.testing.assert_allclose(out[[0, 2, 3]].sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(pre.apply(y[2]), out[2], rtol=1e-10, atol=1e-15)
    np.testing.assert_array_equal(pre.apply(y), out)
    with pytest.raises(ValueError, match=r"spectra: row 0 contains NaN"):
        pre.apply(np.full(AXIS.n, np.nan))
    with pytest.raises(ValueError, match=r"spectra: expected shape \(k, 256\)"):
        pre.apply(np.ones((2, 100)))


YAML = """
resample: {start: 150.0, stop: 1250.0, n: 128}
despike: {threshold: 8.0, window: 2}
baseline: {method: asls, lam: 1.0e+5, p: 0.02}
clip_negative: false
normalise: vector
"""


def test_params_from_yaml_and_resampling_pipeline():
    params = from_mapping(PreprocessingParams, yaml.safe_load(YAML), "pre.yaml: preprocessing")
    assert params.baseline.method == "asls" and params.baseline.p == 0.02
    assert params.despike.window == 2 and params.normalise == "vector"
    pre = Preprocessor(params, AXIS)
    assert pre.output_axis.n == 128 and pre.output_axis.min == 150.0
    out = pre.apply(_raman(AXIS) + _fluorescence(AXIS))
    assert out.shape == (128,) and np.linalg.norm(out) == pytest.approx(1.0)
    assert from_mapping(PreprocessingParams, {}, "x") == PreprocessingParams()


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"baseline": {"method": "rubberband"}}, r"pre.yaml.baseline.method: 'rubberband' is not"),
        ({"baseline": {"lamda": 1.0}}, r"unknown key 'lamda'"),
        ({"baseline": {"p": 1.5}}, r"p: must be in \(0, 1\), got 1.5"),
        ({"normalise": "l1"}, r"normalise: 'l1' is not one of"),
        ({"resample": {"start": 10.0, "stop": 5.0, "n": 10}}, r"stop: must exceed start"),
    ],
)
def test_params_bad_yaml(data, match):
    with pytest.raises(ConfigError, match=match):
        from_mapping(PreprocessingParams, data, "pre.yaml")
