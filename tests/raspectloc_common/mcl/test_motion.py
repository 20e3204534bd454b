"""Tests of the odometry motion model (variance form) against its analytic statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from raspectloc_common.geometry import compose, relative, wrap_angle
from raspectloc_common.mcl.motion import (
    OdometryMotionModel,
    OdometryMotionModelParams,
    apply_increments,
)

PREV = np.array([1.0, 2.0, 0.3])
NOW = np.array([1.0 + 0.5 * math.cos(0.4), 2.0 + 0.5 * math.sin(0.4), 0.6])  # rot1 0.1, rot2 0.2


def _model(a1=0.05, a2=0.02, a3=0.03, a4=0.01) -> OdometryMotionModel:
    return OdometryMotionModel(OdometryMotionModelParams(a1, a2, a3, a4))


@pytest.mark.parametrize("field", ["alpha1", "alpha2", "alpha3", "alpha4", "pure_rotation_trans_m"])
@pytest.mark.parametrize("value", [-0.1, float("nan"), float("inf")])
def test_params_reject_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        OdometryMotionModelParams(**{field: value})


def test_decompose_forward_rotation_backward():
    m = _model()
    r1, t, r2 = m.decompose(PREV, NOW)
    assert (float(r1), float(t), float(r2)) == pytest.approx((0.1, 0.5, 0.2), abs=1e-12)
    # Pure rotation: no translation, all turning in rot2.
    r1, t, r2 = m.decompose([0, 0, 0.5], [0, 0, -0.5])
    assert (float(r1), float(t), float(r2)) == pytest.approx((0.0, 0.0, -1.0), abs=1e-12)
    # A translation below the threshold still counts as a pure rotation.
    r1, t, r2 = m.decompose([0, 0, 0], [0.0, 0.005, 1.0])
    assert float(r1) == 0.0 and float(r2) == pytest.approx(1.0)
    # Backwards: travel direction opposite to the heading.
    r1, t, r2 = m.decompose([0, 0, 0], [-1.0, 0.0, 0.0])
    assert abs(float(r1)) == pytest.approx(math.pi) and float(t) == pytest.approx(1.0)
    assert float(wrap_angle(r1 + r2)) == pytest.approx(0.0, abs=1e-12)


def test_decompose_batch_matches_loop():
    rng = np.random.default_rng(0)
    a = rng.uniform(-3, 3, (50, 3))
    b = a + rng.normal(0, 0.3, (50, 3))
    b[:5, :2] = a[:5, :2]  # some pure rotations
    m = _model()
    batch = np.stack(m.decompose(a, b), axis=-1)
    for i in range(50):
        dx, dy = b[i, 0] - a[i, 0], b[i, 1] - a[i, 1]
        t = math.hypot(dx, dy)
        r1 = 0.0 if t < 0.01 else math.remainder(math.atan2(dy, dx) - a[i, 2], 2 * math.pi)
        r2 = math.remainder(b[i, 2] - a[i, 2] - r1, 2 * math.pi)
        assert batch[i] == pytest.approx([r1, t, r2], abs=1e-9)


def test_zero_noise_reproduces_the_odometry_increment():
    m = OdometryMotionModel(OdometryMotionModelParams(0.0, 0.0, 0.0, 0.0))
    poses = np.array([[0.0, 0.0, 0.0], [5.0, -1.0, 2.5], [-3.0, 4.0, -3.0]])
    out = m.sample(poses, PREV, NOW, np.random.default_rng(1))
    expected = compose(poses, relative(PREV, NOW))
    np.testing.assert_allclose(out, expected, atol=1e-12)


def test_sample_matches_a_loop_of_thrun_formula():
    m = _model()
    poses = np.random.default_rng(2).uniform(-2, 2, (20, 3))
    out = m.sample(poses, PREV, NOW, np.random.default_rng(3))
    eps = np.random.default_rng(3).standard_normal((20, 3))
    a1, a2, a3, a4 = 0.05, 0.02, 0.03, 0.01
    r1, t, r2 = 0.1, 0.5, 0.2
    for i in range(20):
        r1h = r1 - eps[i, 0] * math.sqrt(a1 * r1**2 + a2 * t**2)
        th = t - eps[i, 1] * math.sqrt(a3 * t**2 + a4 * (r1**2 + r2**2))
        r2h = r2 - eps[i, 2] * math.sqrt(a1 * r2**2 + a2 * t**2)
        x, y, yaw = poses[i]
        exp = [x + th * math.cos(yaw + r1h), y + th * math.sin(yaw + r1h), yaw + r1h + r2h]
        assert out[i, :2] == pytest.approx(exp[:2], abs=1e-12)
        assert float(wrap_angle(out[i, 2] - exp[2])) == pytest.approx(0.0, abs=1e-12)


def test_increment_mean_and_variance_match_the_variance_form():
    m = _model()
    n = 200_000
    r1h, th, r2h = m.sample_increments(0.1, 0.5, 0.2, np.random.default_rng(4), size=n)
    expected_var = m.noise_variances(0.1, 0.5, 0.2)
    assert float(expected_var[0]) == pytest.approx(0.05 * 0.01 + 0.02 * 0.25)
    assert float(expected_var[1]) == pytest.approx(0.03 * 0.25 + 0.01 * (0.01 + 0.04))
    for sample, mean, var in zip((r1h, th, r2h), (0.1, 0.5, 0.2), expected_var, strict=True):
        # Mean within 5 standard errors; variance within 3 % (its standard error is 0.3 %).
        assert abs(sample.mean() - mean) < 5 * math.sqrt(var / n)
        assert sample.var() == pytest.approx(float(var), rel=0.03)


def test_pose_covariance_matches_linearisation_for_small_noise():
    m = _model(a1=1e-3, a2=5e-4, a3=1e-3, a4=2e-4)
    n = 100_000
    start = np.array([[2.0, -1.0, 1.2]])
    out = m.sample(np.repeat(start, n, axis=0), PREV, NOW, np.random.default_rng(5))
    mean = m.mean_pose(start[0], PREV, NOW)
    dev = out - mean
    dev[:, 2] = wrap_angle(dev[:, 2])
    emp = dev.T @ dev / n
    lin = m.covariance(start[0], PREV, NOW)
    assert np.abs(dev.mean(axis=0)).max() < 5 * math.sqrt(np.diag(lin).max() / n)
    # Second-order terms are ~ var_rot1 (1e-4 relative here); 4 % covers sampling error.
    np.testing.assert_allclose(emp, lin, rtol=0.04, atol=0.04 * np.abs(lin).max())


def test_backward_motion_gets_the_noise_of_forward_motion():
    m = _model()
    fwd = m.noise_variances(*m.decompose([0, 0, 0], [1.0, 0.1, 0.2]))
    back = m.noise_variances(*m.decompose([0, 0, 0], [-1.0, -0.1, 0.2]))
    np.testing.assert_allclose(np.array(fwd), np.array(back), rtol=1e-9)
    # A naive variance form would charge alpha1 * pi^2 for reversing.
    assert float(back[0]) < 0.05 * 0.1 + 0.02 * 1.02


def test_seeded_repeatable_and_inputs_untouched():
    m = _model()
    poses = np.random.default_rng(6).uniform(-1, 1, (100, 3))
    keep = poses.copy(), PREV.copy(), NOW.copy()
    a = m.sample(poses, PREV, NOW, np.random.default_rng(7))
    b = m.sample(poses, PREV, NOW, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    for arr, orig in zip((poses, PREV, NOW), keep, strict=True):
        np.testing.assert_array_equal(arr, orig)
    assert np.all((a[:, 2] >= -math.pi) & (a[:, 2] < math.pi))


def test_bad_shapes_raise():
    m = _model()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="poses"):
        m.sample(np.zeros(3), PREV, NOW, rng)
    with pytest.raises(ValueError, match="odom_now"):
        m.sample(np.zeros((2, 3)), PREV, np.zeros((2, 3)), rng)
    with pytest.raises(ValueError, match="odom_prev"):
        m.sample(np.zeros((2, 3)), [np.nan, 0, 0], NOW, rng)


def test_apply_increments_broadcasts():
    out = apply_increments(np.zeros((4, 3)), np.zeros(4), np.arange(4.0), np.full(4, 0.5))
    np.testing.assert_allclose(out[:, 0], np.arange(4.0))
    np.testing.assert_allclose(out[:, 2], 0.5)


def test_compiled_sample_matches_the_numpy_form(monkeypatch):
    # Headings either side of +-pi and a turn that carries some across: the same draws and
    # the same wrap as sample_increments + apply_increments.
    from raspectloc_common.mcl import _kernels

    if not _kernels.available:
        pytest.skip("numba not installed")
    model = OdometryMotionModel(OdometryMotionModelParams(alpha1=0.5, alpha3=0.3))
    start = np.random.default_rng(3).normal([2.0, -1.0, np.pi - 0.05], [0.5, 0.5, 0.1], (2000, 3))
    args = (start, [0.0, 0.0, 0.0], [0.4, 0.1, 0.3])
    fast = model.sample(*args, np.random.default_rng(11))
    monkeypatch.setattr(_kernels, "available", False)
    slow = model.sample(*args, np.random.default_rng(11))
    assert np.any(np.abs(fast[:, 2]) > 3.0) and np.all(fast[:, 2] < np.pi)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-14)
    # The block split of the many-particle form (its threads are pinned to 1 in the tests).
    eps = np.random.default_rng(12).normal(size=(start.shape[0], 3)) * 0.1
    serial = _kernels.apply_noisy_increment(start, eps, 0.3, 0.2, -0.1)
    split = np.empty_like(serial)
    _kernels._noisy_increment_parallel(start, eps, 0.3, 0.2, -0.1, split, 3)
    np.testing.assert_array_equal(split, serial)
