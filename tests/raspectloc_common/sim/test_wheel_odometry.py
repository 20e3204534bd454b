"""Wheel odometry: exact kinematics, systematic drift from wheel geometry, slip, speed noise."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from raspectloc_common.geometry import relative, wrap_angle
from raspectloc_common.sim.odometry import SimOdometryParams, simulate_odometry
from raspectloc_common.sim.route import waypoint_route
from raspectloc_common.sim.wheel_odometry import WheelOdometryParams, simulate_wheel_odometry
from raspectloc_common.trajectory import Trajectory

CLEAN = WheelOdometryParams(
    left_radius_error=0.0, right_radius_error=0.0, track_width_error=0.0,
    slip_rate_per_m=0.0, travel_noise_per_sqrt_m=0.0,
)  # fmt: skip
TICK_M = 2.0 * math.pi * CLEAN.wheel_radius_m / CLEAN.ticks_per_rev  # one tick of travel [m]
TICK_RAD = TICK_M / CLEAN.track_width_m  # the heading of one tick on one wheel [rad]
LOOP = [[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0], [0.0, 0.5]]


def _run(truth, params, seed=0, rate_hz=50.0, start="truth"):
    return simulate_wheel_odometry(truth, params, rate_hz, start, np.random.default_rng(seed))


def _final_errors(truth, params, seeds, rate_hz=50.0):
    """Final odometry pose seen from the final truth pose (odometry started on the truth)."""
    return np.array([relative(truth.poses[-1], _run(truth, params, s, rate_hz).poses[-1]) for s in seeds])


def _noisy(sigma=0.002, gain=2.0, **kwargs):
    return dataclasses.replace(
        CLEAN, travel_noise_per_sqrt_m=sigma, travel_noise_speed_gain_s_per_m=gain, **kwargs
    )


def _straight(distance=10.0, speed=0.5):
    return waypoint_route([[0.0, 0.0], [distance, 0.0]], speed)


def test_clean_wheels_reproduce_the_truth_within_the_tick_quantisation():
    truth = _straight()
    odo = _run(truth, CLEAN)
    err = relative(truth.interpolate(odo.stamps).poses, odo.poses)
    assert np.abs(err[:, 0]).max() <= 2 * TICK_M
    assert np.abs(err[:, 2]).max() <= 2 * TICK_RAD
    assert np.abs(err[:, 1]).max() <= 10.0 * 2 * TICK_RAD  # the heading ripple over 10 m
    # With corners (turns in place between the 30 Hz truth samples) it stays within ticks.
    loop = waypoint_route(LOOP, 0.5)
    odo = _run(loop, CLEAN)
    err = relative(loop.interpolate(odo.stamps).poses, odo.poses)
    assert np.abs(err[:, :2]).max() < 5e-3 and np.abs(err[:, 2]).max() < 3e-3


def test_start_zero_gives_the_motion_relative_to_the_first_pose():
    truth = waypoint_route([[1.0, 2.0], [4.0, 6.0], [0.0, 6.0]], 0.5)
    a = _run(truth, CLEAN, start="truth")
    b = _run(truth, CLEAN, start="zero")
    np.testing.assert_array_equal(b.poses[0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(b.poses, relative(truth.poses[0], a.poses), atol=1e-9)
    assert b.name == "odometry(waypoints)"


def test_radius_errors_bend_a_straight_drive_by_the_exact_arc():
    e_l, e_r, b, d = 0.005, -0.005, CLEAN.track_width_m, 10.0
    params = dataclasses.replace(CLEAN, left_radius_error=e_l, right_radius_error=e_r)
    truth = _straight(d)
    final = _run(truth, params).poses[-1]
    # The encoders turn d / r_true, the odometry multiplies by r_nominal: d / (1 + e) per wheel.
    d_l, d_r = d / (1 + e_l), d / (1 + e_r)
    theta, s = (d_r - d_l) / b, (d_l + d_r) / 2  # one constant-curvature arc
    want = [s * math.sin(theta) / theta, s * (1 - math.cos(theta)) / theta, theta]
    assert theta == pytest.approx(0.625, rel=1e-3)  # 0.5 % per side: 36 degrees in 10 m
    np.testing.assert_allclose(final[:2], want[:2], atol=5e-3)
    assert final[2] == pytest.approx(want[2], abs=2 * TICK_RAD)
    bias = params.drift()
    assert math.radians(bias["yaw_bias_deg_per_m"]) * d == pytest.approx(theta, rel=1e-9)
    assert bias["distance_bias_fraction"] == pytest.approx(s / d - 1, rel=1e-9)


def test_track_width_error_scales_turns_by_one_plus_the_error():
    # True track b (1 + e): a turn dtheta moves each wheel dtheta b (1 + e) / 2, and the
    # odometry divides by the nominal b, so it reports dtheta (1 + e). (An error defined the
    # other way round, nominal = true (1 + e), would give 1 / (1 + e).)
    e = 0.05
    params = dataclasses.replace(CLEAN, track_width_error=e)
    truth = waypoint_route([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]], 0.5, turn_rate_rad_s=0.5)
    final = _run(truth, params).poses[-1]
    turn = math.pi / 2 * (1 + e)
    assert final[2] == pytest.approx(turn, abs=3 * TICK_RAD)
    np.testing.assert_allclose(final[:2], [2 + 2 * math.cos(turn), 2 * math.sin(turn)], atol=2e-3)
    assert params.drift()["rotation_bias_fraction"] == pytest.approx(e, rel=1e-9)


def test_slip_events_over_report_distance_where_they_happen():
    lam, length, mag, d = 1.0, 0.2, 0.5, 10.0
    params = dataclasses.replace(
        CLEAN, slip_rate_per_m=lam, slip_distance_m=length, slip_magnitude=mag
    )
    truth = _straight(d)
    totals = []
    for seed in range(40):
        odo = _run(truth, params, seed)
        step = np.hypot(*np.diff(odo.poses[:, :2], axis=0).T)
        truth_step = np.hypot(*np.diff(truth.interpolate(odo.stamps).poses[:, :2], axis=0).T)
        excess = step - truth_step
        # Never less than the ground moved; at most both wheels slipping (mag of the step).
        assert excess.min() > -2 * TICK_M
        assert excess.max() < mag * truth_step.max() + 2 * TICK_M
        slipping = excess > 0.25 * mag * truth_step.max()  # one wheel slips: mag / 2 of a step
        if slipping.any():  # slips last about `length` of travel, not single steps
            runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], slipping, [0]]))))[::2]
            assert runs.max() * 0.01 >= 0.5 * length
        totals.append(excess.sum())
    # Per wheel the slipping fraction of the clock is 1 - exp(-lam / 2 * length) (merged
    # Poisson intervals); the encoder adds mag of it, and the body gets half of each wheel.
    want = mag * d * (1 - math.exp(-lam / 2 * length))
    assert np.mean(totals) == pytest.approx(want, rel=0.2)
    assert min(totals) >= 0.0


def test_speed_dependent_noise_spreads_more_when_driving_faster():
    params, d = _noisy(), 5.0
    stds = {}
    for speed in (0.2, 1.0):
        e = _final_errors(_straight(d, speed), params, range(100))
        stds[speed] = e[:, 2].std()
        want = math.radians(params.drift(speed_m_s=speed)["yaw_std_deg_per_sqrt_m"]) * math.sqrt(d)
        assert stds[speed] == pytest.approx(want, rel=0.2)  # 100 samples: standard error 7 %
    assert stds[1.0] / stds[0.2] == pytest.approx((1 + 2.0) / (1 + 0.4), rel=0.25)


def test_speed_noise_drift_does_not_depend_on_the_output_rate():
    params = _noisy(0.003, 1.0)
    truth = waypoint_route(LOOP, 0.5)
    slow = _final_errors(truth, params, range(200), rate_hz=50.0)
    fast = _final_errors(truth, params, range(200, 400), rate_hz=100.0)
    np.testing.assert_allclose(fast.std(axis=0), slow.std(axis=0), rtol=0.2)
    # (A noise std proportional to each step's travel instead would shrink by sqrt(2).)
    assert fast[:, 2].std() > 0.05  # not trivially small


def test_slip_events_do_not_depend_on_the_output_rate():
    # Events are drawn first, on the slip clock: a seed gives the same slips at any rate.
    params = dataclasses.replace(CLEAN, slip_rate_per_m=0.3, slip_distance_m=0.1, slip_magnitude=0.2)
    truth = waypoint_route(LOOP, 0.5)
    slow = _final_errors(truth, params, range(50), rate_hz=50.0)
    fast = _final_errors(truth, params, range(50), rate_hz=100.0)
    assert slow[:, 2].std() > 0.1  # the slips matter
    assert np.abs(fast - slow)[:, :2].max() < 0.01 and np.abs(fast - slow)[:, 2].max() < 0.005


def test_no_drift_while_standing_still():
    moving = _straight(2.0)
    t_end = moving.stamps[-1]
    still_t = t_end + np.arange(1, 151) / 30.0
    truth = Trajectory(
        np.concatenate([moving.stamps, still_t]),
        np.vstack([moving.poses, np.repeat(moving.poses[-1:], still_t.size, axis=0)]),
    )
    odo = _run(truth, WheelOdometryParams(slip_rate_per_m=5.0, travel_noise_per_sqrt_m=0.01), 3)
    still = odo.stamps > t_end + 1e-9
    assert still.sum() > 200 and np.ptp(odo.poses[still], axis=0).max() == 0.0


def test_the_input_is_untouched_and_a_seed_repeats():
    truth = waypoint_route(LOOP, 0.5)
    stamps, poses = truth.stamps.copy(), truth.poses.copy()
    a = _run(truth, WheelOdometryParams(slip_rate_per_m=1.0), 5)
    b = _run(truth, WheelOdometryParams(slip_rate_per_m=1.0), 5)
    c = _run(truth, WheelOdometryParams(slip_rate_per_m=1.0), 6)
    np.testing.assert_array_equal(truth.stamps, stamps)
    np.testing.assert_array_equal(truth.poses, poses)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.stamps, b.stamps)
    assert not np.array_equal(a.poses, c.poses)
    assert np.all(np.isfinite(a.poses))


def test_output_stamps_follow_the_rate_over_the_truth_span():
    truth = Trajectory(np.array([0.0, 0.5, 1.03]), [[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    odo = _run(truth, CLEAN, rate_hz=10.0)
    np.testing.assert_allclose(odo.stamps, np.append(np.arange(11) / 10.0, 1.03), atol=1e-12)


def test_simulate_odometry_dispatches_on_the_model():
    truth = waypoint_route(LOOP, 0.5)
    wheel = WheelOdometryParams(slip_rate_per_m=0.5)
    params = SimOdometryParams(model="wheel", wheel=wheel, rate_hz=40.0, start="zero")
    got = simulate_odometry(truth, params, np.random.default_rng(9))
    want = simulate_wheel_odometry(truth, wheel, 40.0, "zero", np.random.default_rng(9))
    np.testing.assert_array_equal(got.poses, want.poses)
    assert params.drift() == wheel.drift()
    segment = simulate_odometry(truth, SimOdometryParams(rate_hz=40.0), np.random.default_rng(9))
    assert not np.array_equal(segment.poses, got.poses)
    with pytest.raises(ValueError, match="model"):
        SimOdometryParams(model="tum")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"wheel_radius_m": 0.0}, "wheel_radius_m"),
        ({"track_width_m": -0.16}, "track_width_m"),
        ({"ticks_per_rev": 0}, "ticks_per_rev"),
        ({"ticks_per_rev": 4096.5}, "ticks_per_rev"),
        ({"ticks_per_rev": True}, "ticks_per_rev"),
        ({"left_radius_error": 0.6}, "left_radius_error"),
        ({"right_radius_error": float("nan")}, "right_radius_error"),
        ({"track_width_error": -0.5}, "track_width_error"),
        ({"slip_rate_per_m": -1.0}, "slip_rate_per_m"),
        ({"slip_distance_m": 0.0}, "slip_distance_m"),
        ({"slip_magnitude": float("inf")}, "slip_magnitude"),
        ({"travel_noise_per_sqrt_m": -1e-3}, "travel_noise_per_sqrt_m"),
        ({"travel_noise_speed_gain_s_per_m": -1.0}, "travel_noise_speed_gain_s_per_m"),
    ],
)
def test_params_reject_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        WheelOdometryParams(**kwargs)


def test_bad_arguments_are_rejected():
    truth = _straight(1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        _run(truth, CLEAN, rate_hz=0.0)
    with pytest.raises(ValueError, match="start"):
        _run(truth, CLEAN, start="middle")
    with pytest.raises(ValueError, match="at least 2"):
        _run(Trajectory(np.zeros(1), np.zeros((1, 3))), CLEAN)
    with pytest.raises(ValueError, match="speed_m_s"):
        CLEAN.drift(speed_m_s=-1.0)


def test_drift_in_place_matches_a_turn_on_the_spot():
    params = _noisy(0.004, 1.0)
    t = np.arange(0.0, 20.0 + 1e-9, 1.0 / 30.0)
    truth = Trajectory(t, np.column_stack([np.zeros_like(t), np.zeros_like(t), 0.5 * t]))
    e = _final_errors(truth, params, range(150))
    want = params.drift(turn_rate_rad_s=0.5)["rotation_std_per_sqrt_rad"] * math.sqrt(10.0)
    assert wrap_angle(e[:, 2]).std() == pytest.approx(want, rel=0.2)
