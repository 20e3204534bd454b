"""Lidar scans as the filter's range input: geometry, mounts, selection, the engine end to end."""

import numpy as np
import pytest

from raspectloc_common.geometry import compose
from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.mcl.lidar import LidarQueue, LidarSweep, subsample
from raspectloc_common.mcl.odometry_buffer import OdometryBuffer
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.sim.lidar import LidarParams, LidarSimulator
from raspectloc_common.spectra import PreprocessingParams, Preprocessor

TRUTH = np.array([2.5, 1.8, 0.3])
MOUNT = (0.3, 0.2, 0.5)


def _sweep(room, mount, pose=TRUTH, stamp=0.0, seed=0):
    sim = LidarSimulator(room, LidarParams(enabled=True, sigma_m=0.01, mount=mount))
    scan = sim.scan(pose, stamp, np.random.default_rng(seed))
    return LidarSweep(scan.stamp, scan.angles, scan.ranges, 0.12, 12.0)


def _engine(room, **overrides):
    params = FilterParams(
        particles=50, eps_range=1.0, eps_material=0.0, range_source="lidar", **overrides
    )
    return MaterialMcl(room, params, Preprocessor(PreprocessingParams(), room.axis))


def _grid(centre, step=0.1, n=3):
    shifts = np.arange(-n, n + 1) * step
    dx, dy = np.meshgrid(shifts, shifts)
    return np.column_stack(
        [centre[0] + dx.ravel(), centre[1] + dy.ravel(), np.full(dx.size, centre[2])]
    )


def _probe_obs(mcl):
    return mcl._observe(
        Scan(np.zeros(1), np.zeros(1), np.full(1, np.nan), np.zeros((1, 128)), np.zeros(1, bool)),
        np.zeros(3),
    )


@pytest.mark.parametrize("range_model", ["likelihood_field", "beam"])
def test_the_true_pose_scores_best_with_the_right_mount(room, range_model):
    sweep = _sweep(room, MOUNT)
    poses = _grid(TRUTH)
    centre = poses.shape[0] // 2
    right = _engine(room, lidar_mount=MOUNT, range_model=range_model)
    log_lik = right._log_likelihood(
        poses, _probe_obs(right), right.lidar.observation(sweep, np.zeros(3))
    )
    assert np.argmax(log_lik) == centre
    assert log_lik[centre] - np.delete(log_lik, centre).max() > 1.0
    # Ignoring the mount: the best pose is where the base would put the lidar, not the truth.
    wrong = _engine(room, lidar_mount=(0.0, 0.0, 0.0), range_model=range_model)
    log_lik = wrong._log_likelihood(
        poses, _probe_obs(wrong), wrong.lidar.observation(sweep, np.zeros(3))
    )
    assert np.argmax(log_lik) != centre


def test_the_mount_yaw_turns_the_beams(room):
    mcl = _engine(room, lidar_mount=(0.0, 0.0, 0.5))
    obs = mcl.lidar.observation(_sweep(room, (0.0, 0.0, 0.5)), np.zeros(3))
    from raspectloc_common.mcl.sensors import ScanGeometry

    geometry = ScanGeometry(TRUTH[None, :], obs, mcl.cache)
    np.testing.assert_allclose(geometry.beam_angles[0], TRUTH[2] + 0.5 + obs.bearings)
    np.testing.assert_allclose(geometry.origins[0], compose(TRUTH, np.array([0.0, 0.0, 0.5])))


def test_beams_are_subsampled_and_limited(room):
    assert subsample(360, 60).tolist() == list(range(0, 360, 6))
    assert subsample(10, 60).tolist() == list(range(10))
    mcl = _engine(room, lidar_beams=60, lidar_max_range=3.0)
    sweep = LidarSweep(
        0.0, np.linspace(-np.pi, np.pi, 360, endpoint=False), np.full(360, 4.0), 0.1, 12.0
    )
    obs = mcl.lidar.observation(sweep, np.zeros(3))
    assert obs.count == 60 and np.all(np.isnan(obs.ranges)) and not obs.evidence.any()
    short = LidarSweep(0.0, sweep.angles, np.full(360, 0.05), 0.1, 12.0)
    assert np.all(np.isnan(mcl.lidar.observation(short, np.zeros(3)).ranges))


def test_the_queue_uses_the_newest_scan_before_the_update_once():
    odometry = OdometryBuffer()
    odometry.add(np.array([0.0, 10.0]), np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    queue = LidarQueue(beams=4, max_range=12.0, max_age_s=0.5, mount=(0.0, 0.0, 0.0))
    angles = np.linspace(-np.pi, np.pi, 4, endpoint=False)
    for t in (1.0, 1.1, 1.2, 1.4):
        queue.add(LidarSweep(t, angles, np.ones(4)))
    queue.add(LidarSweep(1.3, angles, np.ones(4)))  # out of order: dropped
    obs = queue.take(1.35, np.zeros(3), odometry)
    # The scan at 1.2 s (not the one after the update), placed 0.12 m ahead by odometry.
    np.testing.assert_allclose(obs.offsets[0], [0.12, 0.0, 0.0], atol=1e-12)
    assert len(queue) == 1  # 1.4 s waits for the next update
    assert queue.take(1.35, np.zeros(3), odometry) is None  # nothing new: not reused
    assert queue.take(3.0, np.zeros(3), odometry) is None  # 1.4 s is too old by then
    c = queue.counters
    assert (c["lidar_scans"], c["lidar_scans_used"], c["lidar_scans_unused"]) == (5, 1, 4)


def test_the_engine_uses_lidar_scans_at_its_updates(room):
    mcl = _engine(room, lidar_mount=MOUNT, update_min_d=0.2)
    mcl.initialise_gaussian(TRUTH, np.array([0.3, 0.3, 0.1]))
    poses = [compose(TRUTH, np.array([0.25 * k, 0.0, 0.0])) for k in range(6)]
    probe = Scan(
        np.zeros(1), np.zeros(1), np.full(1, np.nan), np.zeros((1, 128)), np.zeros(1, bool)
    )
    errors = []
    for k, pose in enumerate(poses):
        mcl.add_odometry(float(k), pose)
        mcl.add_lidar(_sweep(room, MOUNT, pose, stamp=k - 0.05, seed=k))
        if k == 0:
            continue
        result = mcl.process_scan(
            Scan(
                np.full(1, float(k)),
                *[getattr(probe, f) for f in ("bearings", "ranges", "counts", "has_spectrum")],
            )
        )
        errors.append(np.hypot(*(result.estimate.pose[:2] - pose[:2])))
    assert mcl.counters["lidar_scans_used"] == 5 and mcl.counters["updates"] == 5
    assert errors[-1] < 0.1
