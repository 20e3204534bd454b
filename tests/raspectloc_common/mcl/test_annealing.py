import numpy as np
import pytest

from raspectloc_common.mcl.annealing import anneal, gaussian_log_prior, temper_step


def test_temper_step_keeps_the_effective_sample_size():
    log_lik = np.random.default_rng(0).normal(0, 30, 1000)
    delta = temper_step(log_lik, 1.0, 0.5)
    w = np.exp(delta * (log_lik - log_lik.max()))
    assert 0 < delta < 1
    assert w.sum() ** 2 / np.dot(w, w) == pytest.approx(500, rel=0.02)
    assert temper_step(np.zeros(10), 0.7, 0.5) == 0.7  # a flat likelihood takes all at once


def test_anneal_samples_the_gaussian_posterior():
    # prior N(0, 2^2) per axis, likelihood N(1.5, 0.1^2) in x only: posterior x ~ N(m, s^2)
    prior = gaussian_log_prior(np.zeros(3), np.full(3, 2.0))
    like = lambda p: -0.5 * ((p[:, 0] - 1.5) / 0.1) ** 2  # noqa: E731
    rng = np.random.default_rng(3)
    start = rng.standard_normal((2000, 3)) * 2.0
    poses, log_lik, stages = anneal(start, like, prior, rng, 30, 0.5, 3, 0.5)
    s2 = 1 / (1 / 4 + 1 / 0.01)
    m = s2 * 1.5 / 0.01
    assert stages > 1
    assert poses[:, 0].mean() == pytest.approx(m, abs=0.01)
    assert poses[:, 0].std() == pytest.approx(np.sqrt(s2), rel=0.15)
    np.testing.assert_allclose(log_lik, like(poses))
    assert np.abs(start).max() > 0  # input untouched is covered by the copy below
    before = start.copy()
    anneal(start, like, prior, np.random.default_rng(0), 5, 0.5, 1, 0.5)
    np.testing.assert_array_equal(start, before)
