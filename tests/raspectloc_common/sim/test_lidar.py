"""Simulated lidar: geometry against known walls, the mount, no-return rules, noise, seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from raspectloc_common.sim.lidar import (
    MAX_BEAMS,
    LidarParams,
    LidarReadings,
    LidarSimulator,
    lidar_stamps,
)

# room_map(): 100 x 100 cells of 0.1 m, walls in the outer ring, so the free space is
# x, y in [0.1, 9.9). From (3.05, 4.05) facing east: east 6.85, north 5.85, west 2.95, south 3.95.
POSE = np.array([3.05, 4.05, 0.0])
EXACT = LidarParams(enabled=True, sigma_m=0.0)
# Beam index of a sensor-frame angle with 360 beams from -180 deg: (deg + 180).
EAST, NORTH, WEST, SOUTH = 180, 270, 0, 90


def sim(room, **kw) -> LidarSimulator:
    return LidarSimulator(room, LidarParams(**{"enabled": True, "sigma_m": 0.0, **kw}))


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def test_beam_angles_cover_the_circle_with_angle_max_exclusive():
    a = LidarParams(beams=8).angles
    assert a.shape == (8,)
    assert np.allclose(a, np.radians([-180, -135, -90, -45, 0, 45, 90, 135]), atol=1e-12)
    shifted = LidarParams(beams=4, angle_min_deg=90.0).angles  # wraps to [-pi, pi)
    assert np.allclose(shifted, [math.pi / 2, -math.pi, -math.pi / 2, 0.0], atol=1e-12)
    assert np.all((shifted >= -math.pi) & (shifted < math.pi))


def test_known_wall_distances(room):
    out = sim(room).scan(POSE, 1.5, rng())
    assert isinstance(out, LidarReadings) and len(out) == 360 and out.stamp == 1.5
    got = out.ranges[[EAST, NORTH, WEST, SOUTH]]
    assert np.allclose(got, [6.85, 5.85, 2.95, 3.95], atol=1e-9)
    assert np.all(np.isfinite(out.ranges))  # a closed room: every beam hits a wall
    # Facing north instead: the sensor-frame beams turn with the robot.
    turned = sim(room).scan([3.05, 4.05, math.pi / 2], 0.0, rng()).ranges
    assert np.allclose(turned[[EAST, NORTH, WEST, SOUTH]], [5.85, 2.95, 3.95, 6.85], atol=1e-9)


def test_noisy_ranges_are_within_noise_and_have_the_stated_sigma(room):
    lidar = LidarSimulator(room, LidarParams(enabled=True, sigma_m=0.02))
    exact = sim(room).scan(POSE, 0.0, rng()).ranges
    g = rng(7)
    errors = np.concatenate([lidar.scan(POSE, 0.0, g).ranges - exact for _ in range(20)])
    assert np.all(np.abs(errors) < 5 * 0.02)
    assert abs(np.mean(errors)) < 0.002
    assert 0.019 < np.std(errors) < 0.021  # 7200 draws: the std's own error is ~1 %


def test_mount_offset_shifts_and_turns_the_scan(room):
    lidar = sim(room, mount=[0.2, 0.1, math.pi / 2])  # a YAML list is accepted
    assert lidar.params.mount == (0.2, 0.1, math.pi / 2)
    assert np.allclose(lidar.sensor_pose(POSE), [3.25, 4.15, math.pi / 2])
    r = lidar.scan(POSE, 0.0, rng()).ranges
    # From (3.25, 4.15) the sensor's 0 deg looks north, -90 east, 180 south, 90 west.
    assert np.allclose(r[[EAST, SOUTH, WEST, NORTH]], [5.75, 6.65, 4.05, 3.15], atol=1e-9)


def test_no_return_beyond_max_range_below_min_range_and_inside_a_wall(room):
    r = sim(room, max_range_m=3.0).scan(POSE, 0.0, rng()).ranges
    assert np.isnan(r[[EAST, NORTH, SOUTH]]).all()
    assert r[WEST] == pytest.approx(2.95)
    near = sim(room, range_min_m=0.12).scan([0.15, 4.05, 0.0], 0.0, rng()).ranges
    assert np.isnan(near[WEST])  # the west wall is 0.05 m away
    assert near[EAST] == pytest.approx(9.75)
    inside = sim(room).scan([0.05, 0.05, 0.0], 0.0, rng()).ranges  # range 0 < range_min
    assert np.isnan(inside).all()


def test_range_limits_apply_to_the_measured_range(room):
    # True range 2.95 west; max_range 2.96 with sigma 0.05: some measured ranges exceed it.
    lidar = LidarSimulator(room, LidarParams(enabled=True, sigma_m=0.05, max_range_m=2.96))
    g = rng(3)
    west = np.array([lidar.scan(POSE, 0.0, g).ranges[WEST] for _ in range(200)])
    assert 0.2 < np.isnan(west).mean() < 0.8
    assert np.all(west[~np.isnan(west)] <= 2.96)


def test_dropout(room):
    assert np.isnan(sim(room, dropout_probability=1.0).scan(POSE, 0.0, rng()).ranges).all()
    half = sim(room, dropout_probability=0.5).scan(POSE, 0.0, rng(1)).ranges
    assert 0.35 < np.isnan(half).mean() < 0.65  # 360 beams: sd of the fraction ~0.026


def test_seeded_scans_repeat_and_inputs_are_untouched(room):
    lidar = LidarSimulator(room, LidarParams(enabled=True, sigma_m=0.02, dropout_probability=0.1))
    pose = POSE.copy()
    a = lidar.scan(pose, 0.0, rng(5))
    b = lidar.scan(pose, 0.0, rng(5))
    c = lidar.scan(pose, 0.0, rng(6))
    assert np.array_equal(a.ranges, b.ranges, equal_nan=True)
    assert not np.array_equal(a.ranges, c.ranges, equal_nan=True)
    assert np.array_equal(pose, POSE)
    assert np.array_equal(a.truth_pose, POSE) and a.truth_pose is not pose
    for arr in (a.angles, a.ranges, a.truth_pose):
        assert not arr.flags.writeable
    assert not room.occupied.flags.writeable


def test_matches_a_plain_loop_over_cast_rays(small_map):
    prm = LidarParams(
        enabled=True, beams=90, angle_min_deg=-37.0, sigma_m=0.03, dropout_probability=0.2,
        range_min_m=0.3, max_range_m=2.5, mount=(0.1, -0.05, 0.4),
    )  # fmt: skip
    pose = np.array([1.2, 1.7, 2.3])
    got = LidarSimulator(small_map, prm).scan(pose, 0.0, rng(11)).ranges
    g = rng(11)
    noise, u = g.standard_normal(prm.beams), g.random(prm.beams)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    sx = pose[0] + c * prm.mount[0] - s * prm.mount[1]
    sy = pose[1] + s * prm.mount[0] + c * prm.mount[1]
    want = np.full(prm.beams, np.nan)
    for k in range(prm.beams):
        angle = math.radians(prm.angle_min_deg) + k * 2 * math.pi / prm.beams
        world = pose[2] + prm.mount[2] + angle
        true = small_map.cast_rays(np.array([[sx, sy]]), np.array([world]), 2.5, False).range[0]
        measured = true + prm.sigma_m * noise[k]
        if math.isfinite(measured) and 0.3 <= measured <= 2.5 and u[k] >= 0.2:
            want[k] = measured
    assert np.isfinite(want).sum() > 10 and np.isnan(want).sum() > 10  # both cases exercised
    assert np.allclose(got, want, rtol=0, atol=1e-9, equal_nan=True)


def test_casts_in_the_world_it_is_given(room):
    cells = np.array([[50, y] for y in range(30, 50)])  # a pillar at x in [5.0, 5.1)
    world = room.with_obstacles(cells, "crate")
    assert sim(world).scan(POSE, 0.0, rng()).ranges[EAST] == pytest.approx(1.95)
    assert sim(room).scan(POSE, 0.0, rng()).ranges[EAST] == pytest.approx(6.85)


def test_scan_rejects_bad_arguments(room):
    lidar = sim(room)
    with pytest.raises(ValueError, match="pose must be finite with shape"):
        lidar.scan([1.0, 2.0], 0.0, rng())
    with pytest.raises(ValueError, match="pose must be finite"):
        lidar.scan([1.0, np.nan, 0.0], 0.0, rng())
    with pytest.raises(ValueError, match="stamp must be finite"):
        lidar.scan(POSE, math.inf, rng())
    with pytest.raises(ValueError, match="rng must be a numpy Generator"):
        lidar.scan(POSE, 0.0, 3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="world_map must be a MaterialMap"):
        LidarSimulator(None, EXACT)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"enabled": 1}, "enabled must be true or false"),
        ({"beams": 0}, r"beams must be in \[1, 16384\], got 0"),
        ({"beams": MAX_BEAMS + 1}, "beams must be in"),
        ({"beams": 3.0}, "beams must be an integer"),
        ({"rate_hz": 0.0}, "rate_hz must be > 0"),
        ({"rate_hz": math.nan}, "rate_hz must be finite"),
        ({"angle_min_deg": 400.0}, r"angle_min_deg must be in \[-360, 360\]"),
        ({"range_min_m": -0.1}, "range_min_m must be >= 0"),
        ({"max_range_m": 0.1}, r"max_range_m must be > range_min_m \(0.12\), got 0.1"),
        ({"max_range_m": math.inf}, "max_range_m must be finite"),
        ({"sigma_m": -0.01}, "sigma_m must be >= 0"),
        ({"dropout_probability": 1.5}, r"dropout_probability must be in \[0, 1\]"),
        ({"mount": (0.0, 0.0)}, r"mount must be \(x, y, yaw\)"),
        ({"mount": (0.0, math.nan, 0.0)}, r"mount\[1\] must be finite"),
        ({"mount": "abc"}, "mount must be"),
        ({"frame": ""}, "frame must be a non-empty string"),
    ],
)
def test_params_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LidarParams(**kwargs)


def test_lidar_stamps():
    on = LidarParams(enabled=True, rate_hz=10.0)
    assert np.allclose(lidar_stamps(on, 0.0, 1.0), np.arange(11) / 10.0)
    assert np.allclose(lidar_stamps(on, 2.0, 2.95), 2.0 + np.arange(10) / 10.0)
    assert np.array_equal(lidar_stamps(on, 5.0, 5.0), [5.0])
    assert lidar_stamps(LidarParams(), 0.0, 100.0).shape == (0,)
    with pytest.raises(ValueError, match="t0 must be <= t1"):
        lidar_stamps(on, 2.0, 1.0)
    with pytest.raises(ValueError, match="t1 must be finite"):
        lidar_stamps(on, 0.0, math.inf)


def test_module_imports_numpy_only():
    import subprocess
    import sys

    code = (
        "import sys; import raspectloc_common.sim.lidar; "
        "bad = [m for m in ('scipy', 'numba', 'zenoh', 'raspectloc_common.mcl') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
