"""Modes of a particle set: clusters by weight, headings by circular spread, convergence."""

import math

import numpy as np
import pytest
from scipy import stats

from raspectloc_common.geometry import compose
from raspectloc_common.mcl.estimate import (
    ConvergenceParams,
    PoseEstimate,
    analyse_modes,
    carry_estimate,
    circular_std,
    clustered_estimate,
)


def _cloud(rng, centre, sigma, n):
    poses = rng.normal(centre, sigma, (n, 3))
    poses[:, 2] = (poses[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return poses


def test_circular_std_equals_scipy_circstd():
    rng = np.random.default_rng(0)
    for spread in (0.01, 0.3, 1.0, 2.5):
        angles = rng.normal(2.9, spread, 400)  # straddles +-pi
        expected = stats.circstd(angles, high=np.pi, low=-np.pi)
        assert circular_std(angles) == pytest.approx(expected, rel=1e-10, abs=1e-12)
    # Integer weights are repeated samples.
    angles, counts = rng.uniform(-np.pi, np.pi, 30), rng.integers(1, 5, 30)
    expected = stats.circstd(np.repeat(angles, counts), high=np.pi, low=-np.pi)
    assert circular_std(angles, counts) == pytest.approx(expected, rel=1e-10)
    # Formula from the definition: sqrt(-2 ln R), R the mean resultant length.
    r = abs(np.mean(np.exp(1j * angles)))
    assert circular_std(angles) == pytest.approx(math.sqrt(-2 * math.log(r)), rel=1e-12)
    assert circular_std(np.array([0.0, np.pi])) > 5.0  # opposite headings cancel (R ~ 1e-16)


def test_one_tight_cluster_is_converged():
    rng = np.random.default_rng(1)
    poses = _cloud(rng, [3.0, 7.5, 3.1], [0.05, 0.05, 0.05], 1000)
    before = poses.copy()
    modes = analyse_modes(poses, np.ones(1000))
    np.testing.assert_array_equal(poses, before)  # inputs untouched
    assert modes.converged and modes.modes == 1 and modes.mode_weight == 1.0
    assert modes.yaw_circular_std == pytest.approx(0.05, rel=0.15)
    np.testing.assert_allclose(modes.estimate.pose[:2], [3.0, 7.5], atol=0.01)


def test_two_rooms_are_not_converged_even_when_each_is_tight():
    rng = np.random.default_rng(2)
    a = _cloud(rng, [2.0, 2.0, 0.0], [0.05, 0.05, 0.05], 600)
    b = _cloud(rng, [9.0, 6.0, 0.0], [0.05, 0.05, 0.05], 400)
    modes = analyse_modes(np.vstack([a, b]), np.ones(1000))
    assert not modes.converged
    np.testing.assert_allclose(modes.mode_weights, [0.6, 0.4])
    np.testing.assert_allclose(modes.estimate.pose[:2], [2.0, 2.0], atol=0.02)
    assert modes.estimate.position_std < 0.1  # the heaviest room is tight: weight decides
    # Weights, not particle counts, rank the clusters.
    w = np.r_[np.ones(600), np.full(400, 3.0)]
    weighted = analyse_modes(np.vstack([a, b]), w)
    np.testing.assert_allclose(weighted.mode_weights, [2 / 3, 1 / 3])
    np.testing.assert_allclose(weighted.estimate.pose[:2], [9.0, 6.0], atol=0.02)
    # A small stray cluster under 1 - min_mode_weight does not block convergence.
    few = _cloud(rng, [9.0, 6.0, 0.0], [0.05, 0.05, 0.05], 30)
    assert analyse_modes(np.vstack([a, few]), np.ones(630)).converged


def test_one_place_two_opposite_headings_is_not_converged_and_yaw_is_one_of_them():
    rng = np.random.default_rng(3)
    a = _cloud(rng, [5.0, 7.5, 0.4], [0.05, 0.05, 0.05], 550)
    b = _cloud(rng, [5.0, 7.5, 0.4 - np.pi], [0.05, 0.05, 0.05], 450)
    poses = np.vstack([a, b])
    modes = analyse_modes(poses, np.ones(1000))
    assert not modes.converged and modes.modes == 2
    np.testing.assert_allclose(modes.mode_weights, [0.55, 0.45])
    assert modes.estimate.pose[2] == pytest.approx(0.4, abs=0.02)  # not the average
    assert modes.yaw_circular_std < 0.1
    # The old estimate (position spread only) fed the averaged heading; this one does not.
    assert clustered_estimate(poses, np.ones(1000)).pose[2] == pytest.approx(0.4, abs=0.02)


def test_thresholds_decide_convergence():
    rng = np.random.default_rng(4)
    wide_yaw = _cloud(rng, [3.0, 3.0, 0.0], [0.05, 0.05, 0.4], 2000)
    modes = analyse_modes(wide_yaw, np.ones(2000))
    assert modes.mode_weight > 0.99 and not modes.converged  # one mode, heading too loose
    loose = ConvergenceParams(max_yaw_std_rad=0.6)
    assert analyse_modes(wide_yaw, np.ones(2000), loose).converged
    wide_xy = _cloud(rng, [3.0, 3.0, 0.0], [0.35, 0.35, 0.05], 2000)
    assert not analyse_modes(wide_xy, np.ones(2000)).converged
    with pytest.raises(ValueError, match="min_mode_weight"):
        ConvergenceParams(min_mode_weight=1.5)
    with pytest.raises(ValueError, match="max_yaw_std_rad"):
        ConvergenceParams(max_yaw_std_rad=0.0)


def test_carry_estimate_moves_by_odometry_and_grows_covariance():
    est = PoseEstimate(np.array([1.0, 2.0, 0.5]), np.diag([0.01, 0.02, 0.003]))
    delta = np.array([0.4, -0.1, 0.2])
    carried = carry_estimate(est, delta, (0.2, 0.1, 0.3, 0.05))
    np.testing.assert_allclose(carried.pose, compose(est.pose, delta), atol=1e-15)
    # Against the formula: J S J^T + diag(q_t, q_t, q_r), J by finite differences.
    eps, jac = 1e-7, np.zeros((3, 3))
    for k in range(3):
        step = np.zeros(3)
        step[k] = eps
        jac[:, k] = (compose(est.pose + step, delta) - compose(est.pose - step, delta)) / (2 * eps)
    t2, r2 = 0.4**2 + 0.1**2, 0.2**2
    q = np.diag([0.3 * t2 + 0.05 * r2, 0.3 * t2 + 0.05 * r2, 0.2 * r2 + 0.1 * t2])
    np.testing.assert_allclose(carried.covariance, jac @ est.covariance @ jac.T + q, atol=1e-9)
    still = carry_estimate(est, np.zeros(3), (0.2, 0.1, 0.3, 0.05))
    np.testing.assert_allclose(still.covariance, est.covariance, atol=1e-15)
