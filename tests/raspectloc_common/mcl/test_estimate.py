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
