"""Tests for raspectloc_common.spectra: axis, resampling, despiking, baselines, pipeline."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from pybaselines import Baseline

from raspectloc_common import _spectra_kernels
from raspectloc_common._despike import despike_numpy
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


needs_numba = pytest.mark.skipif(not _spectra_kernels.available, reason="numba not installed")


@needs_numba
@pytest.mark.parametrize("m", [1, 2, 3, 4, 7, 8, 64, 255, 256, 511, 512, 1000])
def test_kernel_median_matches_numpy(m):
    rng = np.random.default_rng(m)
    cases = [rng.normal(size=m), rng.integers(-3, 4, m).astype(float), np.zeros(m)]
    cases += [np.arange(m, dtype=float)[::-1], np.cumsum(rng.exponential(size=m))]
    cases.append(np.where(np.arange(m) % 7 == 0, 100.0, 0.0))
    for a in cases:
        got = _spectra_kernels._median(a.copy(), m)
        assert got == np.median(a), (m, a[:5])


def _spiky_counts(rng, k=40, n=200):
    """Integer counts (many equal differences) with peaks, spikes 1-3 bins wide, flat rows."""
    x = np.arange(n)
    y = rng.poisson(300 + 2000 * np.exp(-(((x - 0.4 * n) / 2.5) ** 2)), (k, n)).astype(float)
    for r in range(0, k, 2):
        at, width = rng.integers(3, n - 6), rng.integers(1, 4)
        y[r, at : at + width] += rng.uniform(2000, 20000)
    y[3] = 0.0
    y[5] = 7.0
    y[7, ::2] = 0.0  # MAD 0 with many outliers
    return y


@needs_numba
@pytest.mark.parametrize(
    "params",
    [
        DespikeParams(),
        DespikeParams(threshold=3.0, window=1, max_width=1),
        DespikeParams(threshold=5.0, window=5, max_width=5),
    ],
)
def test_despike_kernel_matches_numpy_version(params):
    y = _spiky_counts(np.random.default_rng(6))
    y = np.vstack([y, np.random.default_rng(7).normal(0, 1, (5, 200))])
    got = despike(y, params)
    ref = despike_numpy(y, params.threshold, params.window, params.max_width)
    np.testing.assert_array_equal(got, ref)
    assert (got != y).any()  # the cases exercise replacement
    odd = despike(y[:, :199], params)  # odd n: even-length differences, two-value median
    np.testing.assert_array_equal(
        odd, despike_numpy(y[:, :199], params.threshold, params.window, params.max_width)
    )


@needs_numba
@pytest.mark.parametrize("normalise_how", ["none", "sum", "max", "vector"])
@pytest.mark.parametrize("method", ["modpoly", "none"])
@pytest.mark.parametrize("spikes", [True, False])
def test_fused_pipeline_matches_stagewise_numpy(normalise_how, method, spikes, monkeypatch):
    y = _spiky_counts(np.random.default_rng(8), n=AXIS.n)
    y[9] = -5.0  # clipped to zero, then an all-zero row
    y[11] = 65535.0  # saturated: the fit's rounding noise must not survive the clip
    params = PreprocessingParams(
        despike=DespikeParams(enabled=spikes),
        baseline=BaselineParams(method=method, max_iter=7),
        clip_negative=normalise_how != "max",
        normalise=normalise_how,
    )
    got = Preprocessor(params, AXIS).apply(y)
    monkeypatch.setattr(_spectra_kernels, "available", False)
    ref = Preprocessor(params, AXIS).apply(y)
    if not params.clip_negative and method == "modpoly":
        # Unclipped, a flat row's residual is the fit's rounding noise, scaled up to 1 by
        # "max": not comparable between implementations.
        keep = np.setdiff1d(np.arange(len(y)), [5, 9, 11])
        got, ref = got[keep], ref[keep]
    scale = np.abs(ref).max(axis=1, keepdims=True) + 1e-300
    np.testing.assert_allclose(got / scale, ref / scale, rtol=0, atol=1e-12)
    zero = (ref == 0).all(axis=1)
    assert ((got == 0).all(axis=1) == zero).all()
    if params.clip_negative and method == "modpoly":
        assert zero[[3, 5, 9, 11]].all()
    assert zero.sum() < 6


@pytest.mark.parametrize("kernels", [True, False], ids=["numba", "numpy"])
@pytest.mark.parametrize(
    ("method", "kwargs"),
    [
        ("modpoly", {"poly_order": 5, "max_iter": 100, "tol": 1e-3}),
        ("modpoly", {"poly_order": 5, "max_iter": 5, "tol": 1e-3}),
        ("modpoly", {"poly_order": 5, "max_iter": 1, "tol": 1e-3}),
        ("modpoly", {"poly_order": 3, "max_iter": 50, "tol": 1e-2}),
        ("modpoly", {"poly_order": 10, "max_iter": 20, "tol": 1e-4}),
        ("asls", {"lam": 1e5, "p": 0.01, "max_iter": 100, "tol": 1e-3}),
        ("airpls", {"lam": 1e5, "max_iter": 100, "tol": 1e-3}),
        ("snip", {"max_half_window": 40}),
    ],
)
def test_baseline_matches_pybaselines(method, kwargs, kernels, monkeypatch):
    monkeypatch.setattr(_spectra_kernels, "available", kernels and _spectra_kernels.available)
    rng = np.random.default_rng(2)
    y = _raman(AXIS) + _fluorescence(AXIS) + rng.normal(0, 20, (3, AXIS.n))
    ours = {k: v for k, v in kwargs.items() if k != "max_half_window"}
    if method == "snip":
        ours["half_window"] = kwargs["max_half_window"]
    params = PreprocessingParams(
        despike=DespikeParams(enabled=False),
        baseline=BaselineParams(method=method, **ours),
        clip_negative=False,
        normalise="none",
    )
    got = Preprocessor(params, AXIS).apply(y)
    fitter = Baseline(AXIS.wavenumbers)
    ref = [row - getattr(fitter, method)(row, **kwargs)[0] for row in y]
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6)


def test_modpoly_defaults_match_pybaselines_with_the_same_settings():
    b = BaselineParams()
    rng = np.random.default_rng(5)
    y = rng.poisson(_raman(AXIS) + _fluorescence(AXIS), (4, AXIS.n)).astype(float)
    params = PreprocessingParams(despike=DespikeParams(enabled=False), normalise="none")
    got = Preprocessor(params, AXIS).apply(y)
    fitter = Baseline(AXIS.wavenumbers)
    it = b.iterations
    fits = [fitter.modpoly(r, poly_order=b.poly_order, max_iter=it, tol=b.tol) for r in y]
    np.testing.assert_allclose(got, np.maximum(y - [f[0] for f in fits], 0), rtol=0, atol=1e-6)
    # The default stops on max_iter, not tol, for these rows: the cap is what is compared.
    assert all(len(f[1]["tol_history"]) == it for f in fits)


def test_max_iter_default_is_per_method():
    assert BaselineParams().iterations == 3  # modpoly (the benchmark report's choice)
    assert BaselineParams(method="asls").iterations == 100
    assert BaselineParams(method="airpls", max_iter=7).iterations == 7
    assert from_mapping(BaselineParams, {"max_iter": None}, "x").iterations == 3
    with pytest.raises(ValueError, match="max_iter: must be >= 1 or None, got 0"):
        BaselineParams(max_iter=0)


def test_default_removes_broad_fluorescence():
    rng = np.random.default_rng(3)
    peaks = _raman(AXIS, height=10_000.0)
    y = rng.poisson(peaks + _fluorescence(AXIS, 4 * peaks.max()), (20, AXIS.n)).astype(float)
    params = PreprocessingParams(clip_negative=False, normalise="none")
    out = Preprocessor(params, AXIS).apply(y)
    # The mean of 20 rows averages shot noise (0.02 of the peak per row) down to ~0.005.
    rms = np.sqrt(np.mean((out.mean(axis=0) - peaks) ** 2)) / peaks.max()
    assert rms < 0.04, rms  # measured 0.0355 (3 refits; 0.026 converged); order 3 leaves more
    order3 = PreprocessingParams(
        baseline=BaselineParams(poly_order=3), clip_negative=False, normalise="none"
    )
    out3 = Preprocessor(order3, AXIS).apply(y)
    assert np.sqrt(np.mean((out3.mean(axis=0) - peaks) ** 2)) / peaks.max() > rms


@pytest.mark.parametrize("compiled", [True, False])
def test_signal_rows(compiled, monkeypatch):
    from raspectloc_common.spectra import signal_rows

    if compiled and not _spectra_kernels.available:
        pytest.skip("numba not installed")
    monkeypatch.setattr(_spectra_kernels, "available", compiled)
    y = np.random.default_rng(3).uniform(0, 1, (7, 12))
    y[1] = 0.0
    y[2, 5] = np.nan
    y[3, 0] = np.inf
    y[4] = -1.0
    y[5, :] = 0.0
    y[5, 11] = 1e-300
    y[6, 3] = -np.inf
    expect = np.array([True, False, False, False, False, True, False])
    np.testing.assert_array_equal(signal_rows(y), expect)
    assert signal_rows(np.zeros((0, 12))).shape == (0,)
    # Against numpy's formula on rows of every kind, a non-contiguous view among them.
    rng = np.random.default_rng(4)
    z = rng.choice([-1.0, 0.0, 0.0, 0.0, 2.0, np.nan, np.inf, -np.inf, 5e-324], (500, 9),
                   p=[0.1, 0.5, 0.1, 0.1, 0.1, 0.02, 0.02, 0.02, 0.04])  # fmt: skip
    for view in (z, z[::2, 1:]):
        expect = np.any(view > 0, axis=1) & np.all(np.isfinite(view), axis=1)
        np.testing.assert_array_equal(signal_rows(view), expect)


@needs_numba
def test_kernel_median_and_despike_end_on_nan():
    """Callers validate spectra first (Preprocessor.apply raises on NaN), but a NaN that gets
    through must not hang the select (it once looped for ever on a NaN pivot). In a child
    process: a compiled loop holds the GIL, so no thread here could time it out."""
    import subprocess
    import sys

    code = ("import numpy as np; from raspectloc_common import _spectra_kernels as k; "
            "row = np.full(511, np.nan); row[::3] = 1.0; k._median(row.copy(), 511); "
            "print(k.despike_rows(row[None, :].copy(), 8.0, 3, 3).shape)")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "(1, 511)"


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
