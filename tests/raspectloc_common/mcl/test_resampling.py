import numpy as np
import pytest

from raspectloc_common.mcl.resampling import (
    KldParams,
    effective_sample_size,
    kld_bound,
    kld_resample,
    low_variance_resample,
    normal_quantile,
    normalise_log_weights,
)


def test_normal_quantile_is_the_real_quantile_not_the_probability():
    assert normal_quantile(0.99) == pytest.approx(2.3263, abs=1e-4)
    assert normal_quantile(0.5) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="probability"):
        normal_quantile(1.0)


def test_effective_sample_size_bounds():
    assert effective_sample_size(np.ones(10)) == pytest.approx(10)
    assert effective_sample_size(np.array([1.0, 0, 0, 0])) == pytest.approx(1)
    with pytest.raises(ValueError, match="positive"):
        effective_sample_size(np.zeros(3))
    with pytest.raises(ValueError, match="positive"):
        effective_sample_size(np.array([np.nan, 1.0]))


def test_low_variance_resample_is_unbiased_and_low_variance():
    rng = np.random.default_rng(1)
    weights = rng.random(7)
    weights /= weights.sum()
    n, trials = 100, 4000
    counts = np.zeros((trials, 7))
    for t in range(trials):
        counts[t] = np.bincount(low_variance_resample(weights, n, rng), minlength=7)
    # Unbiased: the expected count of i is n * w_i.
    np.testing.assert_allclose(counts.mean(axis=0), n * weights, atol=0.1)
    # Low variance: each count is floor or ceil of n * w_i.
    assert np.all(counts >= np.floor(n * weights) - 1e-9)
    assert np.all(counts <= np.ceil(n * weights) + 1e-9)


def test_low_variance_resample_does_not_touch_input_and_repeats():
    w = np.array([0.2, 0.3, 0.5])
    before = w.copy()
    a = low_variance_resample(w, 50, np.random.default_rng(3))
    b = low_variance_resample(w, 50, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(w, before)
    with pytest.raises(ValueError, match="count"):
        low_variance_resample(w, 0, np.random.default_rng(0))


def test_kld_bound_matches_fox_formula():
    k, eps, z = 50, 0.01, 2.326
    a = 2 / (9 * (k - 1))
    expected = np.ceil((k - 1) / (2 * eps) * (1 - a + np.sqrt(a) * z) ** 3)
    assert kld_bound(k, eps, z) == expected
    assert kld_bound(1, eps, z) == 1


def test_kld_resample_count_grows_with_spread():
    rng = np.random.default_rng(0)
    params = KldParams(min_particles=50, max_particles=5000)
    tight = rng.normal(0, [0.05, 0.05, 0.02], (2000, 3))
    wide = rng.normal(0, [5.0, 5.0, 2.0], (2000, 3))
    w = np.ones(2000)
    n_tight = kld_resample(tight, w, params, rng).size
    n_wide = kld_resample(wide, w, params, rng).size
    assert params.min_particles <= n_tight < n_wide <= params.max_particles
    # The tight cloud straddles the bin edges at 0: 2 x 2 x 2 = 8 bins, so the bound for k = 8.
    assert n_tight == kld_bound(8, params.pf_err, normal_quantile(params.pf_z))


def test_kld_params_checked():
    with pytest.raises(ValueError, match="max_particles"):
        KldParams(min_particles=10, max_particles=5)
    with pytest.raises(ValueError, match="pf_z"):
        KldParams(pf_z=2.33)


@pytest.mark.parametrize(("n", "count"), [(1, 5), (2, 9), (7, 100), (1000, 1000), (1000, 5000),
                                          (3000, 10), (20_000, 20_000)])  # fmt: skip
def test_compiled_resample_draws_the_numpy_forms_indices(n, count, monkeypatch):
    # The merge walk against numpy's cumsum + searchsorted: zero weights (runs of them, at
    # either end), a weight far above the rest, the same generator state.
    from raspectloc_common.mcl import _kernels

    if not _kernels.available:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(n + count)
    cases = [rng.random(n), np.exp(rng.normal(0, 4, n)), np.ones(n)]
    zeros = rng.random(n)
    zeros[rng.random(n) < 0.6] = 0.0
    zeros[-1] = 1.0
    ends = rng.random(n)
    ends[-(n // 2 + 1):] = 0.0
    ends[0] = 1.0
    cases += [zeros, ends]
    for seed, w in enumerate(cases):
        fast = low_variance_resample(w, count, np.random.default_rng(seed))
        with monkeypatch.context() as m:
            m.setattr(_kernels, "available", False)
            slow = low_variance_resample(w, count, np.random.default_rng(seed))
        np.testing.assert_array_equal(fast, slow)
        assert fast.dtype == slow.dtype


def test_normalise_log_weights_against_scipy_logsumexp():
    from scipy.special import logsumexp, softmax

    rng = np.random.default_rng(5)
    cases = [rng.normal(0, 1, 1000), rng.normal(-5000, 40, 1000), rng.normal(700, 5, 10),
             np.array([-np.inf, -3.0, -np.inf, -2.5]), np.array([12.0])]  # fmt: skip
    for log_w in cases:
        total, weights = normalise_log_weights(log_w)
        assert total == pytest.approx(logsumexp(log_w), rel=1e-14, abs=1e-12)
        np.testing.assert_allclose(weights, softmax(log_w), rtol=1e-12, atol=1e-300)
        assert weights.sum() == pytest.approx(1.0, rel=1e-14)
