"""ATE and RPE: hand values, a plain loop from the formula, and cross-checks against evo 1.38.

The evo cross-checks use trajectories whose stamps evo associates one-to-one (its rule and ours
then agree exactly), RPE pairs taken from the reference (``pairs_from_reference=True``), and
evo's ``align`` without scale for the aligned ATE. Tolerances: 1e-9 relative, which leaves
room for summation order only.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from raspectloc_common import geometry
from raspectloc_common.errors import TrajectoryError
from raspectloc_common.metrics import Statistics, ate, rpe, rpe_pairs
from raspectloc_common.trajectory import Trajectory, read_tum

RTOL = 1e-9


def random_walk(n: int = 1500, seed: int = 0, rate: float = 30.0) -> Trajectory:
    """A truth-like drive: forward speed ~0.5 m/s, smooth turning, stamps at ``rate`` Hz."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    yaw = np.cumsum(rng.normal(0.0, 0.05, n))
    speed = np.clip(0.5 + rng.normal(0.0, 0.1, n), 0.0, None)
    xy = np.cumsum(np.column_stack([np.cos(yaw), np.sin(yaw)]) * (speed * dt)[:, None], axis=0)
    return Trajectory(100.0 + dt * np.arange(n), np.column_stack([xy, yaw]), "truth")


def noisy_estimate(truth: Trajectory, seed: int, keep: int | None = None) -> Trajectory:
    """Noisy poses, a drifting frame offset, jittered stamps (2 ms) and optional subsampling."""
    rng = np.random.default_rng(seed)
    n = len(truth)
    idx = np.arange(n) if keep is None else np.sort(rng.choice(n, keep, replace=False))
    drift = geometry.compose([0.3, -0.2, 0.05], truth.poses[idx])
    poses = drift + rng.normal(0.0, [0.08, 0.08, 0.03], (idx.size, 3))
    return Trajectory(truth.stamps[idx] + rng.normal(0.0, 0.002, idx.size), poses, "estimate")


def to_evo(traj: Trajectory):
    evo_trajectory = pytest.importorskip("evo.core.trajectory")
    xyz = np.column_stack([traj.positions, np.zeros(len(traj))])
    q = geometry.quaternion_from_yaw(traj.yaws)
    return evo_trajectory.PoseTrajectory3D(xyz, q[:, [3, 0, 1, 2]], traj.stamps)


def evo_synced(truth: Trajectory, estimate: Trajectory, max_diff: float = 0.02):
    sync = pytest.importorskip("evo.core.sync")
    return sync.associate_trajectories(to_evo(truth), to_evo(estimate), max_diff=max_diff)


def evo_stats(metric, data) -> dict:
    metric.process_data(data)
    return {k: float(v) for k, v in metric.get_all_statistics().items()}


def assert_stats_match(ours: Statistics, theirs: dict, count: int) -> None:
    assert ours.count == count
    for key in ("rmse", "mean", "median", "std", "min", "max"):
        assert getattr(ours, key) == pytest.approx(theirs[key], rel=RTOL, abs=1e-12), key


class TestStatistics:
    def test_hand_values(self):
        s = Statistics.of([3.0, 4.0])
        assert s.to_dict() == {
            "rmse": pytest.approx(np.sqrt(12.5)),
            "mean": 3.5,
            "median": 3.5,
            "std": 0.5,
            "min": 3.0,
            "max": 4.0,
            "count": 2,
        }

    def test_bad(self):
        with pytest.raises(ValueError, match="non-empty"):
            Statistics.of([])
        with pytest.raises(ValueError, match="finite"):
            Statistics.of([1.0, np.nan])


class TestAte:
    def test_identical_is_zero(self):
        truth = random_walk(200)
        result = ate(truth, truth)
        assert result.translation.max == 0.0 and result.rotation.max == 0.0
        assert result.translation.count == 200

    def test_constant_offset_and_alignment_undoes_it(self):
        truth = random_walk(300)
        transform = np.array([1.0, -2.0, 0.3])
        est = Trajectory(truth.stamps, geometry.compose(transform, truth.poses))
        plain = ate(truth, est)
        assert plain.rotation.min == pytest.approx(0.3, abs=1e-12)
        assert plain.rotation.max == pytest.approx(0.3, abs=1e-12)
        aligned = ate(truth, est, align=True)
        assert aligned.translation.max < 1e-9 and aligned.rotation.max < 1e-12
        np.testing.assert_allclose(aligned.alignment, geometry.inverse(transform), atol=1e-9)

    def test_heading_error_wraps(self):
        truth = Trajectory([0.0], [[0.0, 0.0, np.pi - 0.01]])
        est = Trajectory([0.0], [[0.0, 0.0, -np.pi + 0.01]])
        assert ate(truth, est).rotation.max == pytest.approx(0.02, abs=1e-12)

    @pytest.mark.parametrize("seed", [1, 2])
    def test_against_evo_ape(self, seed):
        metrics = pytest.importorskip("evo.core.metrics")
        truth = random_walk(1500, seed)
        est = noisy_estimate(truth, seed, keep=600)
        data = evo_synced(truth, est)
        result = ate(truth, est)
        trans = evo_stats(metrics.APE(metrics.PoseRelation.translation_part), data)
        rot = evo_stats(metrics.APE(metrics.PoseRelation.rotation_angle_rad), data)
        assert_stats_match(result.translation, trans, data[0].num_poses)
        assert_stats_match(result.rotation, rot, data[0].num_poses)

    def test_aligned_against_evo_align_without_scale(self):
        metrics = pytest.importorskip("evo.core.metrics")
        truth = random_walk(1200, 3)
        est = noisy_estimate(truth, 3, keep=500)
        ref, est_evo = evo_synced(truth, est)
        est_evo = copy.deepcopy(est_evo)
        est_evo.align(ref, correct_scale=False)
        result = ate(truth, est, align=True)
        trans = evo_stats(metrics.APE(metrics.PoseRelation.translation_part), (ref, est_evo))
        rot = evo_stats(metrics.APE(metrics.PoseRelation.rotation_angle_rad), (ref, est_evo))
        assert_stats_match(result.translation, trans, ref.num_poses)
        assert_stats_match(result.rotation, rot, ref.num_poses)
        assert result.translation.rmse < ate(truth, est).translation.rmse

    def test_no_matching_stamps(self):
        truth = random_walk(50)
        late = Trajectory(truth.stamps + 100.0, truth.poses, "late.tum")
        with pytest.raises(TrajectoryError, match="no matching stamps .* late.tum within 0.02 s"):
            ate(truth, late)

    def test_alignment_needs_two_positions(self):
        truth = Trajectory([0.0, 1.0], [[0, 0, 0], [0, 0, 1]])
        with pytest.raises(TrajectoryError, match="cannot align"):
            ate(truth, truth, align=True)


def rpe_loop(truth: Trajectory, est: Trajectory, pairs) -> tuple[np.ndarray, np.ndarray]:
    """E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) with 3x3 homogeneous matrices, one pair at a time."""

    def m(p):
        c, s = np.cos(p[2]), np.sin(p[2])
        return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])

    trans, rot = [], []
    for i, j in pairs:
        q_rel = np.linalg.inv(m(truth.poses[i])) @ m(truth.poses[j])
        p_rel = np.linalg.inv(m(est.poses[i])) @ m(est.poses[j])
        e = np.linalg.inv(q_rel) @ p_rel
        trans.append(np.hypot(e[0, 2], e[1, 2]))
        rot.append(abs(np.arctan2(e[1, 0], e[0, 0])))
    return np.array(trans), np.array(rot)


class TestRpe:
    def test_pairs_by_frame(self):
        truth = random_walk(11)
        assert rpe_pairs(truth, 3, "frame").tolist() == [[0, 3], [3, 6], [6, 9]]
        assert rpe_pairs(truth, 3, "frame", all_pairs=True)[:, 0].tolist() == list(range(8))

    def test_pairs_by_distance_hand_values(self):
        x = [0.0, 0.25, 0.75, 1.0, 1.5, 2.0, 2.25]  # exact in binary
        truth = Trajectory(np.arange(7.0), np.column_stack([x, np.zeros(7), np.zeros(7)]))
        assert rpe_pairs(truth, 1.0).tolist() == [[0, 3], [3, 5]]
        assert rpe_pairs(truth, 1.0, all_pairs=True).tolist() == [[0, 3], [1, 4], [2, 5], [3, 5]]

    def test_against_loop_from_formula(self):
        truth = random_walk(600, 4)
        est = noisy_estimate(truth, 4)
        result = rpe(truth, est, delta=0.5, unit="m", all_pairs=True)
        trans, rot = rpe_loop(truth, est, result.pairs)
        np.testing.assert_allclose(result.translation_errors, trans, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(result.rotation_errors, rot, rtol=1e-9, atol=1e-12)

    @pytest.mark.parametrize(
        ("delta", "unit", "all_pairs"),
        [(1.0, "m", False), (0.3, "m", False), (5, "frame", False), (7, "frame", True)],
    )
    def test_against_evo_rpe(self, delta, unit, all_pairs):
        metrics = pytest.importorskip("evo.core.metrics")
        truth = random_walk(1500, 5)
        est = noisy_estimate(truth, 5, keep=700)
        data = evo_synced(truth, est)
        result = rpe(truth, est, delta=delta, unit=unit, all_pairs=all_pairs)
        evo_unit = metrics.Unit.meters if unit == "m" else metrics.Unit.frames
        for relation, ours in (
            (metrics.PoseRelation.translation_part, result.translation),
            (metrics.PoseRelation.rotation_angle_rad, result.rotation),
        ):
            metric = metrics.RPE(
                relation, delta, evo_unit, all_pairs=all_pairs, pairs_from_reference=True
            )
            theirs = evo_stats(metric, data)
            assert_stats_match(ours, theirs, len(metric.error))

    def test_errors(self):
        truth = random_walk(30)
        with pytest.raises(TrajectoryError, match="delta 100.0 m has no pose pairs"):
            rpe(truth, truth, delta=100.0)
        with pytest.raises(ValueError, match="positive integer"):
            rpe(truth, truth, delta=2.5, unit="frame")
        with pytest.raises(ValueError, match="unit must be"):
            rpe(truth, truth, unit="s")
        with pytest.raises(ValueError, match="delta must be finite and > 0"):
            rpe(truth, truth, delta=0.0)


def test_dataset_tour_with_noise_against_evo(cvssp_dataset):
    """Tour 2 of the CVSSP set against a noisy, subsampled copy: ATE, aligned ATE and RPE."""
    metrics = pytest.importorskip("evo.core.metrics")
    truth = read_tum(cvssp_dataset / "groundtruth" / "tour2.tum")
    est = noisy_estimate(truth, 11, keep=3000)
    ref, est_evo = evo_synced(truth, est)
    assert ref.num_poses == 3000  # evo associates every estimate pose, one-to-one
    ape = evo_stats(metrics.APE(metrics.PoseRelation.translation_part), (ref, est_evo))
    assert_stats_match(ate(truth, est).translation, ape, 3000)
    rel = metrics.RPE(
        metrics.PoseRelation.rotation_angle_rad, 1.0, metrics.Unit.meters, pairs_from_reference=True
    )
    assert_stats_match(rpe(truth, est).rotation, evo_stats(rel, (ref, est_evo)), len(rel.error))
    aligned = copy.deepcopy(est_evo)
    aligned.align(ref, correct_scale=False)
    ape = evo_stats(metrics.APE(metrics.PoseRelation.translation_part), (ref, aligned))
    assert_stats_match(ate(truth, est, align=True).translation, ape, 3000)
