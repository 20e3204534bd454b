"""Simulated wheel odometry: a noisy, drifting copy of a ground-truth trajectory.

Two models (``SimOdometryParams.model``): ``segment`` (this module, below: rate-independent
noise of the odometry motion model's form, the paper preset's idealisation) and ``wheel``
(``wheel_odometry``: differential-drive encoders on wheels whose radii and track differ from
the nominal ones, slip and speed-dependent noise). The per-segment noise is Thrun's
``sample_motion_model_odometry`` in the variance form, written here again: the simulator
imports nothing of the filter (``raspectloc_common.mcl``) it is used to test.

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
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from raspectloc_common.geometry import compose, interpolate_poses, relative, wrap_angle
from raspectloc_common.sim._odometry_frames import chain as _chain
from raspectloc_common.sim._odometry_frames import output_stamps as _output_stamps
from raspectloc_common.sim.wheel_odometry import WheelOdometryParams, simulate_wheel_odometry
from raspectloc_common.trajectory import Trajectory

__all__ = ["SimOdometryParams", "simulate_odometry"]

# A segment translation below this [m] counts as a pure rotation (rot1 = 0), as in nav2_amcl.
_PURE_ROTATION_TRANS_M = 0.01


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
    model: Literal["segment", "wheel"] = "segment"
    """Noise model: segment (the alphas and biases above) or wheel (the ``wheel`` section)."""
    wheel: WheelOdometryParams = field(default_factory=WheelOdometryParams)
    """Differential-drive wheels and encoders, used when model is wheel."""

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
        if self.model not in ("segment", "wheel"):
            raise ValueError(f"model must be 'segment' or 'wheel', got {self.model!r}")
        if not isinstance(self.wheel, WheelOdometryParams):
            raise ValueError(f"wheel must be WheelOdometryParams, got {type(self.wheel).__name__}")

    def drift(self) -> dict[str, float]:
        """Nominal random drift (1 sigma) and bias implied by the parameters (module docstring);
        for the wheel model ``WheelOdometryParams.drift()`` (at 0.5 m/s and 0.5 rad/s)."""
        if self.model == "wheel":
            return self.wheel.drift()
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
    """Noisy odometry along ``truth`` (see the module docstring), or, with ``model: wheel``,
    ``simulate_wheel_odometry(truth, params.wheel, params.rate_hz, params.start, rng)``.

    truth : Trajectory with at least 2 poses, [s] and [m, m, rad] (not modified).
    params : SimOdometryParams. rng : numpy Generator (the only source of randomness).
    Returns a Trajectory in the odometry frame, named ``odometry(<truth name>)``.
    """
    if len(truth) < 2:
        raise ValueError(f"truth must have at least 2 poses, got {len(truth)}")
    if params.model == "wheel":
        return simulate_wheel_odometry(truth, params.wheel, params.rate_hz, params.start, rng)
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
    rot1, trans, rot2 = _decompose(truth_b[:-1], truth_b[1:])
    r1, tr, r2 = _sample_increments(rot1, trans, rot2, params, rng)
    tr = tr * (1.0 + params.distance_scale_error)
    turn = wrap_angle(rot1 + rot2)
    r2 = r2 + params.rotation_scale_error * turn + params.yaw_bias_rad_per_m * trans
    exact = _apply_increments(rot1, trans, rot2)
    noisy = _apply_increments(r1, tr, r2)
    return relative(exact, noisy)


# Thrun's sample_motion_model_odometry in the variance form (Probabilistic Robotics, table
# 5.6), written here so that the simulator imports nothing of the filter it is testing.


def _decompose(a: NDArray, b: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Increments a -> b, shape (K, 3) each, as (rot1, trans, rot2) [rad, m, rad], shape (K,)."""
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    trans = np.hypot(dx, dy)
    travel = wrap_angle(np.arctan2(dy, dx) - a[:, 2])
    rot1 = np.where(trans < _PURE_ROTATION_TRANS_M, 0.0, travel)
    rot2 = wrap_angle(b[:, 2] - a[:, 2] - rot1)
    return rot1, trans, rot2


def _sample_increments(
    rot1: NDArray, trans: NDArray, rot2: NDArray, params: SimOdometryParams, rng: np.random.Generator
) -> tuple[NDArray, NDArray, NDArray]:
    """Noisy (rot1, trans, rot2): zero-mean Gaussian noise with the variance form's variances

    var_rot1 = alpha1 rot1^2 + alpha2 trans^2, var_trans = alpha3 trans^2 + alpha4 (rot1^2 +
    rot2^2), var_rot2 = alpha1 rot2^2 + alpha2 trans^2, rotations folded to min(|r|, pi - |r|)
    (a reversing robot is not charged two half turns). One ``standard_normal((K, 3))`` call.
    """
    r1, r2 = _fold(rot1), _fold(rot2)
    t2 = np.square(trans)
    var_rot1 = params.alpha1 * r1**2 + params.alpha2 * t2
    var_trans = params.alpha3 * t2 + params.alpha4 * (r1**2 + r2**2)
    var_rot2 = params.alpha1 * r2**2 + params.alpha2 * t2
    std = np.sqrt(np.stack([var_rot1, var_trans, var_rot2], axis=-1))
    eps = rng.standard_normal((rot1.size, 3)) * std
    return wrap_angle(rot1 - eps[:, 0]), trans - eps[:, 1], wrap_angle(rot2 - eps[:, 2])


def _fold(rot: NDArray) -> NDArray[np.float64]:
    """min(|rot|, pi - |rot|): the turn of forward or backward travel."""
    mag = np.abs(wrap_angle(rot))
    return np.minimum(mag, np.pi - mag)


def _apply_increments(rot1: NDArray, trans: NDArray, rot2: NDArray) -> NDArray[np.float64]:
    """The poses (K, 3) reached from the origin by the increments (rot1, trans, rot2)."""
    return np.column_stack(
        [trans * np.cos(rot1), trans * np.sin(rot1), wrap_angle(rot1 + rot2)]
    )
