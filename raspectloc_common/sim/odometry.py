"""Simulated wheel odometry: a noisy, drifting copy of a ground-truth trajectory.

Rate independence. The variance form of the motion model charges ``alpha * delta^2`` per
increment, so applying it to every small step of a 30 Hz truth would give a drift that shrinks
as the rate grows (N steps of size D/N accrue variance alpha D^2 / N). Instead the truth is cut
into segments of a fixed amount of motion, measured by ``u = distance / noise_segment_m +
|turn| / noise_segment_rad`` (a segment ends each time u passes an integer), and the motion
model noise is drawn once per segment. The segment boundaries depend only on the path, so the
drift statistics do not depend on the truth's sampling rate or on the odometry output rate.
Within a segment the odometry follows the true motion, plus the segment's pose error blended
in linearly in u; between segments the errors compose, a random walk. While the robot stands
still u does not grow, so the odometry does not drift.

With segments of length L (straight) or angle A (turning in place) the random part accrues
per metre and per radian (the variance form per segment, summed)::

    var(distance) = alpha3 * L         per metre
    var(yaw)      = 2 * alpha2 * L     per metre (rot1 and rot2 each draw alpha2 * L^2)
    var(yaw)      = alpha1 * A         per radian of turning

A systematic bias comes on top: ``distance_scale_error`` (fraction of each translation),
``rotation_scale_error`` (fraction of each net turn) and ``yaw_bias_rad_per_m``.

The odometry frame starts at (0, 0, 0) (``start: zero``, what a robot reports) or at the
truth's first pose (``start: truth``). Output stamps are ``t0 + k / rate_hz`` over the truth's
span, plus the truth's last stamp if the grid does not land on it, so every stamp in the
truth's span can be interpolated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from raspectloc_common.geometry import compose, interpolate_poses, relative, wrap_angle
from raspectloc_common.mcl.motion import (
    OdometryMotionModel,
    OdometryMotionModelParams,
    apply_increments,
)
from raspectloc_common.trajectory import Trajectory

__all__ = ["SimOdometryParams", "simulate_odometry"]

# Output-grid slack [s]: a stamp within this of the truth's end counts as the end.
_STAMP_EPS = 1e-9


@dataclass(frozen=True)
class SimOdometryParams:
    """Noise, bias and rate of simulated wheel odometry (defaults: typical wheel odometry,
    2 % of distance and 1 degree per metre, 2 % of rotation, per sqrt(m) / sqrt(rad))."""

    alpha1: float = 0.004
    """Rotation noise from rotation (motion model alpha1, applied per segment)."""
    alpha2: float = 0.0015231
    """Rotation noise from translation (alpha2, per segment): 1 deg per metre at L = 0.1 m."""
    alpha3: float = 0.004
    """Translation noise from translation (alpha3, per segment): 2 % per metre at L = 0.1 m."""
    alpha4: float = 0.0001
    """Translation noise from rotation (alpha4, per segment)."""
    noise_segment_m: float = 0.1
    """Straight-line length of one noise segment L [m]."""
    noise_segment_rad: float = 0.1
    """Turn of one noise segment A when turning in place [rad]."""
    distance_scale_error: float = 0.005
    """Systematic fraction added to every translation (wheel radius error)."""
    rotation_scale_error: float = 0.005
    """Systematic fraction added to every net turn (track width error)."""
    yaw_bias_rad_per_m: float = 0.0017453
    """Systematic yaw drift per metre travelled [rad/m] (0.1 deg/m)."""
    rate_hz: float = 50.0
    """Odometry output rate [Hz]."""
    start: Literal["zero", "truth"] = "zero"
    """Odometry frame origin: (0, 0, 0) at the first stamp, or the truth's first pose."""

    def __post_init__(self) -> None:
        for name in ("alpha1", "alpha2", "alpha3", "alpha4"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        for name in ("noise_segment_m", "noise_segment_rad", "rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name in ("distance_scale_error", "rotation_scale_error", "yaw_bias_rad_per_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and abs(value) < 0.5):
                raise ValueError(f"{name} must be finite and |value| < 0.5, got {value!r}")
        if self.start not in ("zero", "truth"):
            raise ValueError(f"start must be 'zero' or 'truth', got {self.start!r}")

    def motion_params(self) -> OdometryMotionModelParams:
        """The motion model parameters the per-segment noise is drawn with."""
        return OdometryMotionModelParams(self.alpha1, self.alpha2, self.alpha3, self.alpha4)

    def drift(self) -> dict[str, float]:
        """Nominal random drift (1 sigma) and bias implied by the parameters (module docstring)."""
        per_m = self.noise_segment_m
        return {
            "distance_std_per_sqrt_m": math.sqrt(self.alpha3 * per_m),
            "yaw_std_deg_per_sqrt_m": math.degrees(math.sqrt(2.0 * self.alpha2 * per_m)),
            "rotation_std_per_sqrt_rad": math.sqrt(self.alpha1 * self.noise_segment_rad),
            "distance_bias_fraction": self.distance_scale_error,
            "rotation_bias_fraction": self.rotation_scale_error,
            "yaw_bias_deg_per_m": math.degrees(self.yaw_bias_rad_per_m),
        }


def simulate_odometry(
    truth: Trajectory, params: SimOdometryParams, rng: np.random.Generator
) -> Trajectory:
    """Noisy odometry along ``truth`` (see the module docstring).

    truth : Trajectory with at least 2 poses, [s] and [m, m, rad] (not modified).
    params : SimOdometryParams. rng : numpy Generator (the only source of randomness).
    Returns a Trajectory in the odometry frame, named ``odometry(<truth name>)``.
    """
    if len(truth) < 2:
        raise ValueError(f"truth must have at least 2 poses, got {len(truth)}")
    t, p = truth.stamps, truth.poses
    u = _motion_parameter(p, params)
    u_b, t_b = _boundaries(t, u)
    truth_b = interpolate_poses(t, p, t_b)
    corrections = _segment_corrections(truth_b, params, rng)
    true_inc = relative(truth_b[:-1], truth_b[1:])
    noisy_inc = compose(true_inc, corrections)
    start = p[0] if params.start == "truth" else np.zeros(3)
    odo_b = _chain(start, noisy_inc)

    stamps = _output_stamps(t[0], t[-1], params.rate_hz)
    truth_q = interpolate_poses(t, p, stamps)
    k = np.clip(np.searchsorted(t_b, stamps, side="right") - 1, 0, t_b.size - 2)
    span = u_b[k + 1] - u_b[k]
    u_q = np.interp(stamps, t, u)
    frac = np.divide(u_q - u_b[k], span, out=np.zeros_like(span), where=span > 0)
    frac = np.clip(frac, 0.0, 1.0)
    within = relative(truth_b[k], truth_q)
    partial = corrections[k] * frac[:, None]
    poses = compose(compose(odo_b[k], within), partial)
    return Trajectory(stamps, poses, f"odometry({truth.name})")


def _motion_parameter(poses: NDArray, params: SimOdometryParams) -> NDArray[np.float64]:
    """u at each truth pose: cumulative distance / L + cumulative |turn| / A, shape (N,)."""
    step_d = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    step_a = np.abs(wrap_angle(np.diff(poses[:, 2])))
    du = step_d / params.noise_segment_m + step_a / params.noise_segment_rad
    return np.concatenate([[0.0], np.cumsum(du)])


def _boundaries(t: NDArray, u: NDArray) -> tuple[NDArray, NDArray]:
    """Segment boundaries (u values and stamps): 0, each integer u passes, and the end."""
    u_end = float(u[-1])
    levels = np.arange(1.0, math.floor(u_end) + 1.0) if u_end >= 1.0 else np.empty(0)
    if levels.size and u_end - levels[-1] < 1e-9:
        levels = levels[:-1]  # the end itself is the last boundary
    i = np.searchsorted(u, levels, side="left")  # u[i - 1] < level <= u[i]
    w = (levels - u[i - 1]) / (u[i] - u[i - 1])
    t_levels = t[i - 1] + w * (t[i] - t[i - 1])
    u_b = np.concatenate([[0.0], levels, [u_end]])
    t_b = np.concatenate([[t[0]], t_levels, [t[-1]]])
    return u_b, t_b


def _segment_corrections(
    truth_b: NDArray, params: SimOdometryParams, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Per segment, the pose error (true increment^-1 ⊕ noisy increment), shape (K, 3)."""
    model = OdometryMotionModel(params.motion_params())
    rot1, trans, rot2 = model.decompose(truth_b[:-1], truth_b[1:])
    r1, tr, r2 = model.sample_increments(rot1, trans, rot2, rng)
    tr = tr * (1.0 + params.distance_scale_error)
    turn = wrap_angle(rot1 + rot2)
    r2 = r2 + params.rotation_scale_error * turn + params.yaw_bias_rad_per_m * trans
    zero = np.zeros((rot1.size, 3))
    exact = apply_increments(zero, rot1, trans, rot2)
    noisy = apply_increments(zero, r1, tr, r2)
    return relative(exact, noisy)


def _chain(start: NDArray, increments: NDArray) -> NDArray[np.float64]:
    """Poses start, start ⊕ inc0, start ⊕ inc0 ⊕ inc1, ...: shape (K + 1, 3), vectorised."""
    yaw = start[2] + np.concatenate([[0.0], np.cumsum(increments[:, 2])])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    dx = c * increments[:, 0] - s * increments[:, 1]
    dy = s * increments[:, 0] + c * increments[:, 1]
    x = start[0] + np.concatenate([[0.0], np.cumsum(dx)])
    y = start[1] + np.concatenate([[0.0], np.cumsum(dy)])
    return np.column_stack([x, y, wrap_angle(yaw)])


def _output_stamps(t0: float, t1: float, rate_hz: float) -> NDArray[np.float64]:
    n = int(math.floor((t1 - t0) * rate_hz + _STAMP_EPS)) + 1
    stamps = t0 + np.arange(n) / rate_hz
    stamps = stamps[stamps < t1 + _STAMP_EPS]
    stamps[-1] = min(stamps[-1], t1)
    if t1 - stamps[-1] > _STAMP_EPS:
        stamps = np.append(stamps, t1)
    return stamps
