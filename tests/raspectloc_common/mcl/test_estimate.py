import numpy as np
import pytest

from raspectloc_common.mcl.estimate import weighted_estimate


def test_weighted_mean_and_covariance_against_loop():
    rng = np.random.default_rng(2)
    poses = rng.normal([1.0, -2.0, 0.3], [0.2, 0.5, 0.1], (500, 3))
    w = rng.random(500)
    est = weighted_estimate(poses, w)
    wn = w / w.sum()
    mean = np.array([sum(wn[i] * poses[i, j] for i in range(500)) for j in range(2)])
    np.testing.assert_allclose(est.pose[:2], mean, rtol=1e-12)
    cov = np.zeros((3, 3))
    for i in range(500):
        d = poses[i] - np.array([*mean, est.pose[2]])
        cov += wn[i] * np.outer(d, d)
    np.testing.assert_allclose(est.covariance, cov, rtol=1e-9, atol=1e-12)


def test_yaw_mean_is_circular_across_pi():
    poses = np.array([[0, 0, np.pi - 0.1], [0, 0, -np.pi + 0.1]])
    est = weighted_estimate(poses, np.ones(2))
    assert abs(abs(est.pose[2]) - np.pi) < 1e-9
    assert est.covariance[2, 2] == pytest.approx(0.01)


def test_bad_weights_rejected():
    with pytest.raises(ValueError, match="weights"):
        weighted_estimate(np.zeros((2, 3)), np.zeros(2))


@pytest.mark.parametrize("spread", [0.05, 3.0])
def test_compiled_moments_match_the_numpy_form(spread, monkeypatch):
    # Headings near +-pi and spread over the circle: the wrap, the circular mean and the
    # circular std (scipy.stats.circstd for equal weights) of both paths.
    import scipy.stats

    from raspectloc_common.mcl import _kernels
    from raspectloc_common.mcl.estimate import _moments, analyse_modes, circular_std

    if not _kernels.available:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(7)
    poses = rng.normal([1.0, -2.0, np.pi - 0.02], [0.3, 0.2, spread], (801, 3))
    w = rng.random(801)
    fast, fast_std = _moments(poses, w)
    assert fast_std == pytest.approx(circular_std(poses[:, 2], w), rel=1e-12)
    assert _moments(poses, np.ones(801))[1] == pytest.approx(
        scipy.stats.circstd(poses[:, 2]), rel=1e-10
    )
    modes = analyse_modes(poses, w)
    monkeypatch.setattr(_kernels, "available", False)
    slow, slow_std = _moments(poses, w)
    np.testing.assert_allclose(fast.pose, slow.pose, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(fast.covariance, slow.covariance, rtol=1e-10, atol=1e-14)
    assert fast_std == pytest.approx(slow_std, rel=1e-12)
    again = analyse_modes(poses, w)
    np.testing.assert_allclose(modes.estimate.pose, again.estimate.pose, rtol=1e-12)
    np.testing.assert_allclose(modes.mode_weights, again.mode_weights, rtol=1e-12)
    assert modes.converged == again.converged
    assert modes.yaw_circular_std == pytest.approx(again.yaw_circular_std, rel=1e-12)


def test_position_std_is_the_larger_xy_eigenvalue_as_numpy_computes_it():
    # The closed form against LAPACK (numpy's eigvalsh): isotropic, elongated along a
    # diagonal, degenerate (a line, a point) and far-from-origin scales.
    from raspectloc_common.mcl.estimate import PoseEstimate

    rng = np.random.default_rng(3)
    blocks = [np.eye(2) * 0.04, np.array([[1e-6, 0.0], [0.0, 0.0]]), np.zeros((2, 2)),
              np.array([[2.0, 1.999999], [1.999999, 2.0]]), np.diag([1e-12, 9.0])]  # fmt: skip
    for _ in range(200):
        a = rng.normal(size=(2, 2)) * 10.0 ** rng.uniform(-4, 2)
        blocks.append(a @ a.T)
    for block in blocks:
        cov = np.eye(3)
        cov[:2, :2] = block
        expected = np.sqrt(max(np.linalg.eigvalsh(block).max(), 0.0))
        got = PoseEstimate(np.zeros(3), cov).position_std
        assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)
