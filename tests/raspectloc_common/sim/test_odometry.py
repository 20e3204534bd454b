"""Simulated odometry: exactness without noise, drift statistics, rate independence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from raspectloc_common.geometry import relative, wrap_angle
from raspectloc_common.sim.odometry import SimOdometryParams, simulate_odometry
from raspectloc_common.trajectory import Trajectory

NOISELESS = SimOdometryParams(
    alpha1=0.0, alpha2=0.0, alpha3=0.0, alpha4=0.0,
    distance_scale_error=0.0, rotation_scale_error=0.0, yaw_bias_rad_per_m=0.0, start="truth",
)  # fmt: skip
NO_BIAS = dataclasses.replace(
    SimOdometryParams(start="truth"),
    distance_scale_error=0.0,
    rotation_scale_error=0.0,
    yaw_bias_rad_per_m=0.0,
)


def _loop_truth(rate_hz: float) -> Trajectory:
    """20 s on a circle of radius 2 m (0.5 m/s), 5 s standing, 10 s straight: 15 m, 5 rad."""
    t = np.arange(0.0, 35.0 + 1e-9, 1.0 / rate_hz)
    w = 0.25
    a = w * np.minimum(t, 20.0)
    x = 2.0 * np.sin(a) + 0.5 * np.cos(a[-1]) * np.clip(t - 25.0, 0, None)
    y = 2.0 - 2.0 * np.cos(a) + 0.5 * np.sin(a[-1]) * np.clip(t - 25.0, 0, None)
    return Trajectory(t, np.column_stack([x, y, a]))


def _straight(distance=10.0, speed=0.5, rate_hz=30.0) -> Trajectory:
    t = np.arange(0.0, distance / speed + 1e-9, 1.0 / rate_hz)
    return Trajectory(t, np.column_stack([speed * t, np.zeros_like(t), np.zeros_like(t)]))


def _final_errors(truth, params, seeds) -> np.ndarray:
    """Final odometry pose seen from the final truth pose (odometry started on the truth)."""
    return np.array(
        [
            relative(
                truth.poses[-1],
                simulate_odometry(truth, params, np.random.default_rng(s)).poses[-1],
            )
            for s in seeds
        ]
    )


def test_noiseless_odometry_equals_the_truth():
    truth = _loop_truth(30.0)
    odo = simulate_odometry(truth, NOISELESS, np.random.default_rng(0))
    np.testing.assert_allclose(
        odo.poses[:, :2], truth.interpolate(odo.stamps).poses[:, :2], atol=1e-9
    )
    np.testing.assert_allclose(
        wrap_angle(odo.poses[:, 2] - truth.interpolate(odo.stamps).poses[:, 2]), 0, atol=1e-9
    )


def test_zero_start_gives_the_same_relative_motion():
    truth = _loop_truth(30.0)
    odo = simulate_odometry(
        truth, dataclasses.replace(NOISELESS, start="zero"), np.random.default_rng(0)
    )
    np.testing.assert_array_equal(odo.poses[0], [0.0, 0.0, 0.0])
    want = relative(truth.poses[0], truth.interpolate(odo.stamps).poses)
    np.testing.assert_allclose(odo.poses[:, :2], want[:, :2], atol=1e-9)


def test_output_stamps_follow_the_rate_over_the_truth_span():
    truth = Trajectory(
        np.array([0.0, 0.5, 1.03]), np.zeros((3, 3)) + [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]]
    )
    odo = simulate_odometry(
        truth, dataclasses.replace(NOISELESS, rate_hz=10.0), np.random.default_rng(0)
    )
    np.testing.assert_allclose(odo.stamps, np.append(np.arange(11) / 10.0, 1.03), atol=1e-12)


def test_drift_on_a_straight_drive_matches_the_parameters():
    p = SimOdometryParams(start="truth")
    d = 10.0
    e = _final_errors(_straight(d), p, range(400))
    drift = p.drift()
    # 400 samples: standard deviations within 15 % (their standard error is 3.5 %).
    assert e[:, 0].std() == pytest.approx(drift["distance_std_per_sqrt_m"] * math.sqrt(d), rel=0.15)
    assert e[:, 2].std() == pytest.approx(
        math.radians(drift["yaw_std_deg_per_sqrt_m"]) * math.sqrt(d), rel=0.15
    )
    # Systematic part: +0.5 % of distance, +0.1 deg per metre, within 4 standard errors.
    assert e[:, 0].mean() == pytest.approx(0.005 * d, abs=4 * e[:, 0].std() / 20)
    assert e[:, 2].mean() == pytest.approx(0.0017453 * d, abs=4 * e[:, 2].std() / 20)


def test_drift_when_turning_in_place():
    t = np.arange(0.0, 20.0 + 1e-9, 1.0 / 30.0)
    truth = Trajectory(t, np.column_stack([np.zeros_like(t), np.zeros_like(t), 0.5 * t]))  # 10 rad
    e = _final_errors(truth, SimOdometryParams(start="truth"), range(400))
    assert e[:, 2].std() == pytest.approx(0.02 * math.sqrt(10.0), rel=0.15)
    assert e[:, 2].mean() == pytest.approx(0.005 * 10.0, abs=4 * e[:, 2].std() / 20)
    # Translation from rotation only: var = alpha4 * A per radian, A = 0.1 rad, 10 rad.
    rms = math.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1)))
    assert rms == pytest.approx(math.sqrt(1e-4 * 0.1 * 10.0), rel=0.15)


def test_drift_statistics_do_not_depend_on_the_rates():
    seeds = range(300)
    slow = _final_errors(_loop_truth(10.0), dataclasses.replace(NO_BIAS, rate_hz=10.0), seeds)
    fast = _final_errors(_loop_truth(100.0), dataclasses.replace(NO_BIAS, rate_hz=100.0), seeds)
    np.testing.assert_allclose(fast.std(axis=0), slow.std(axis=0), rtol=0.15)
    # (Drawing the variance form per truth step instead would shrink the spread by sqrt(10).)
    assert fast[:, 2].std() > 0.02  # the drift is not trivially small


def test_no_drift_while_standing_still():
    truth = _loop_truth(30.0)
    odo = simulate_odometry(truth, SimOdometryParams(), np.random.default_rng(1))
    still = (odo.stamps >= 20.05) & (odo.stamps <= 24.95)
    assert np.ptp(odo.poses[still], axis=0).max() < 1e-9


def test_odometry_is_continuous_and_repeatable():
    truth = _loop_truth(30.0)
    a = simulate_odometry(truth, SimOdometryParams(rate_hz=100.0), np.random.default_rng(2))
    b = simulate_odometry(truth, SimOdometryParams(rate_hz=100.0), np.random.default_rng(2))
    np.testing.assert_array_equal(a.poses, b.poses)
    steps = np.hypot(*np.diff(a.poses[:, :2], axis=0).T)
    assert steps.max() < 0.5 * 0.01 * 1.2  # 0.5 m/s at 100 Hz, no jumps at segment ends
    assert np.abs(wrap_angle(np.diff(a.poses[:, 2]))).max() < 0.25 * 0.01 * 1.5


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"alpha3": -1.0}, "alpha3"),
        ({"noise_segment_m": 0.0}, "noise_segment_m"),
        ({"rate_hz": float("inf")}, "rate_hz"),
        ({"distance_scale_error": 0.7}, "distance_scale_error"),
        ({"start": "middle"}, "start"),
    ],
)
def test_params_reject_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SimOdometryParams(**kwargs)


def test_single_pose_truth_is_rejected():
    with pytest.raises(ValueError, match="at least 2"):
        simulate_odometry(
            Trajectory(np.zeros(1), np.zeros((1, 3))), SimOdometryParams(), np.random.default_rng(0)
        )
