"""SE(2) algebra: identities, a plain matrix loop, hand-computed interpolation, alignment."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from raspectloc_common import geometry as g


def random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), rng.uniform(-np.pi, np.pi, n)]
    )


def matrix(p) -> np.ndarray:
    x, y, th = p
    return np.array([[math.cos(th), -math.sin(th), x], [math.sin(th), math.cos(th), y], [0, 0, 1]])


def pose(m: np.ndarray) -> np.ndarray:
    return np.array([m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0])])


def assert_poses_close(a, b, atol=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(a[..., :2], b[..., :2], atol=atol, rtol=0)
    np.testing.assert_allclose(g.wrap_angle(a[..., 2] - b[..., 2]), 0.0, atol=atol)


class TestWrapAngle:
    def test_range_and_equivalence(self):
        a = np.linspace(-20, 20, 4001)
        w = g.wrap_angle(a)
        assert np.all((w >= -np.pi) & (w < np.pi))
        np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
        np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)

    @pytest.mark.parametrize(
        ("a", "expected"),
        [(np.pi, -np.pi), (-np.pi, -np.pi), (3 * np.pi, -np.pi), (0.0, 0.0), (2 * np.pi, 0.0)],
    )
    def test_edges(self, a, expected):
        assert g.wrap_angle(a) == pytest.approx(expected, abs=1e-12)

    def test_tiny_negative_does_not_become_plus_pi(self):
        # (-1e-20 + pi) mod 2 pi rounds to 2 pi in floating point.
        assert g.wrap_angle(-1e-20) < np.pi
        assert g.wrap_angle(np.nextafter(np.pi, 0.0)) < np.pi


class TestCompose:
    def test_against_homogeneous_matrices(self):
        rng = np.random.default_rng(0)
        a, b = random_poses(rng, 50), random_poses(rng, 50)
        expected = np.array([pose(matrix(pa) @ matrix(pb)) for pa, pb in zip(a, b, strict=True)])
        assert_poses_close(g.compose(a, b), expected)

    def test_inverse_is_identity_both_ways(self):
        p = random_poses(np.random.default_rng(1), 100)
        assert_poses_close(g.compose(p, g.inverse(p)), np.zeros((100, 3)))
        assert_poses_close(g.compose(g.inverse(p), p), np.zeros((100, 3)))
        assert_poses_close(g.inverse(g.inverse(p)), p)

    def test_inverse_against_matrix_inverse(self):
        p = random_poses(np.random.default_rng(2), 20)
        expected = np.array([pose(np.linalg.inv(matrix(q))) for q in p])
        assert_poses_close(g.inverse(p), expected)

    def test_associative(self):
        rng = np.random.default_rng(3)
        a, b, c = (random_poses(rng, 30) for _ in range(3))
        assert_poses_close(g.compose(g.compose(a, b), c), g.compose(a, g.compose(b, c)))

    def test_relative(self):
        rng = np.random.default_rng(4)
        a, b = random_poses(rng, 40), random_poses(rng, 40)
        rel = g.relative(a, b)
        assert_poses_close(rel, g.compose(g.inverse(a), b))
        assert_poses_close(g.compose(a, rel), b)

    def test_broadcasting_single_with_many(self):
        rng = np.random.default_rng(5)
        a, b = random_poses(rng, 1)[0], random_poses(rng, 7)
        out = g.compose(a, b)
        assert out.shape == (7, 3)
        assert_poses_close(out, g.compose(np.tile(a, (7, 1)), b))
        assert g.compose(a, a).shape == (3,)

    def test_hand_value(self):
        # Robot at (1, 2) facing +y moves 1 m forward and turns left 90 degrees.
        out = g.compose([1.0, 2.0, np.pi / 2], [1.0, 0.0, np.pi / 2])
        assert_poses_close(out, [1.0, 3.0, -np.pi], atol=1e-12)
        assert -np.pi <= out[2] < np.pi

    def test_inputs_untouched(self):
        a = np.array([[1.0, 2.0, 3.0]])
        b = np.array([[0.5, 0.5, 3.0]])
        a0, b0 = a.copy(), b.copy()
        g.compose(a, b), g.relative(a, b), g.inverse(a)
        np.testing.assert_array_equal(a, a0)
        np.testing.assert_array_equal(b, b0)

    @pytest.mark.parametrize(
        ("bad", "match"),
        [(np.zeros(2), r"shape \(3,\) or \(N, 3\)"), ([0.0, np.nan, 0.0], "NaN")],
    )
    def test_bad_input(self, bad, match):
        with pytest.raises(ValueError, match=match):
            g.compose(bad, [0.0, 0.0, 0.0])


class TestQuaternions:
    def test_round_trip(self):
        yaw = np.linspace(-np.pi, np.pi, 1001, endpoint=False)
        q = g.quaternion_from_yaw(yaw)
        assert q.shape == (1001, 4)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
        assert np.all(q[:, 3] >= 0.0)
        np.testing.assert_allclose(g.yaw_from_quaternion(q[:, 2], q[:, 3]), yaw, atol=1e-14)
        np.testing.assert_allclose(g.yaw_from_quaternion_xyzw(q), yaw, atol=1e-14)

    def test_dataset_start_quaternion(self):
        # tour0's first line: qz = 0.182346, qw = 0.983234 -> yaw 0.367 (the README).
        assert g.yaw_from_quaternion(0.182346, 0.983234) == pytest.approx(0.36674, abs=1e-5)

    def test_general_quaternion_against_scipy(self):
        q = np.random.default_rng(6).normal(size=(200, 4))
        expected = Rotation.from_quat(q).as_euler("ZYX")[:, 0]
        np.testing.assert_allclose(
            g.wrap_angle(g.yaw_from_quaternion_xyzw(q) - expected), 0.0, atol=1e-9
        )

    def test_zero_quaternion(self):
        with pytest.raises(ValueError, match="zero"):
            g.yaw_from_quaternion(0.0, 0.0)
        with pytest.raises(ValueError, match="zero quaternion"):
            g.yaw_from_quaternion_xyzw(np.zeros(4))


class TestInterpolate:
    STAMPS = np.array([0.0, 1.0, 3.0])
    POSES = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, np.pi - 0.1], [3.0, 2.0, -np.pi + 0.1]])

    def test_hand_values(self):
        out = g.interpolate_poses(self.STAMPS, self.POSES, [0.5, 2.0, 2.5, 0.0, 1.0, 3.0])
        expected = [
            [0.5, 1.0, (np.pi - 0.1) / 2],
            # Yaw crosses +-pi by the short way (+0.2 rad), not the long way round.
            [2.0, 2.0, -np.pi],
            [2.5, 2.0, -np.pi + 0.05],
        ]
        assert_poses_close(out[:3], expected, atol=1e-12)
        np.testing.assert_array_equal(out[3:], self.POSES)  # exact at the stamps

    def test_outside_range_names_the_stamp(self):
        with pytest.raises(ValueError, match=r"3\.5 lies outside .*\[0\.0, 3\.0\]"):
            g.interpolate_poses(self.STAMPS, self.POSES, [1.0, 3.5])
        with pytest.raises(ValueError, match="-0.25"):
            g.interpolate_poses(self.STAMPS, self.POSES, [-0.25])

    def test_single_pose(self):
        out = g.interpolate_poses([2.0], [[1.0, 1.0, 1.0]], [2.0, 2.0])
        np.testing.assert_array_equal(out, [[1.0, 1.0, 1.0]] * 2)

    def test_bad_stamps(self):
        with pytest.raises(ValueError, match=r"strictly increasing.*stamps\[2\]"):
            g.interpolate_poses([0.0, 1.0, 1.0], self.POSES, [0.5])
        with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
            g.interpolate_poses(self.STAMPS, self.POSES[:2], [0.5])

    def test_matches_per_element_loop(self):
        rng = np.random.default_rng(7)
        t = np.cumsum(rng.uniform(0.01, 0.1, 50))
        p = random_poses(rng, 50)
        q = rng.uniform(t[0], t[-1], 200)
        out = g.interpolate_poses(t, p, q)
        for k, s in enumerate(q):
            i = max(int(np.searchsorted(t, s, side="right")) - 1, 0)
            i = min(i, t.size - 2)
            w = (s - t[i]) / (t[i + 1] - t[i])
            d = math.remainder(p[i + 1, 2] - p[i, 2], 2 * math.pi)
            expected = [*(p[i, :2] + w * (p[i + 1, :2] - p[i, :2])), p[i, 2] + w * d]
            assert_poses_close(out[k], expected, atol=1e-9)


class TestAlign:
    def test_recovers_known_transform(self):
        rng = np.random.default_rng(8)
        src = random_poses(rng, 30)
        transform = np.array([2.0, -3.0, 0.7])
        dst = g.compose(transform, src)
        assert_poses_close(g.align_se2(src[:, :2], dst[:, :2]), transform, atol=1e-12)

    def test_collinear_points_are_enough_in_2d(self):
        src = np.column_stack([np.linspace(0, 5, 6), np.zeros(6)])
        transform = np.array([1.0, 1.0, -2.5])
        dst = g.compose(transform, np.column_stack([src, np.zeros(6)]))[:, :2]
        assert_poses_close(g.align_se2(src, dst), transform, atol=1e-12)

    def test_least_squares_against_brute_force(self):
        rng = np.random.default_rng(9)
        src = rng.normal(size=(20, 2))
        dst = src @ np.array([[0.0, 1.0], [-1.0, 0.0]]) + rng.normal(scale=0.3, size=(20, 2))
        best = g.align_se2(src, dst)

        def cost(t):
            moved = g.compose(t, np.column_stack([src, np.zeros(20)]))[:, :2]
            return float(np.sum((moved - dst) ** 2))

        for d in np.eye(3) * 1e-4:
            assert cost(best) <= min(cost(best + d), cost(best - d))

    def test_degenerate(self):
        with pytest.raises(ValueError, match="two distinct"):
            g.align_se2(np.ones((5, 2)), np.random.default_rng(0).normal(size=(5, 2)))
        with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
            g.align_se2(np.ones((5, 2)), np.ones((4, 2)))
