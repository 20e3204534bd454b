"""Simulated differential-drive wheel odometry: encoders on wheels that are not what the robot
believes, integrated with the nominal geometry.

The model is physical rather than the filter's motion model (the simulator imports nothing of
``raspectloc_common.mcl``). Per output step (the truth sampled at ``rate_hz``):

1. Body increment. The truth's increment ``(dx, dy, dtheta)`` in the previous pose's frame is
   read as a circular arc: arc length ``s = (dx cos h + dy sin h) / sinc(h)`` with
   ``h = dtheta / 2`` (the chord points half-way through the turn). The component across the
   chord (``-dx sin h + dy cos h``: sideways motion of the truth, e.g. from an interpolated
   corner or a truth that slides) is what a robot's wheels cannot report: it is ignored.
2. True wheel travel on the ground, by inverse kinematics with the TRUE track
   ``b_true = track_width_m (1 + track_width_error)``: ``left = s - dtheta b_true / 2``,
   ``right = s + dtheta b_true / 2`` [m].
3. Slip. Events form a Poisson process of ``slip_rate_per_m`` per metre of the slip clock (the
   mean of the two wheels' |travel|, so a turn in place can slip too); each picks the left or
   the right wheel with equal chance and lasts ``slip_distance_m`` of the clock. While a wheel
   slips its encoder turns ``1 + slip_magnitude`` times what the ground moves under it (wheel
   spin on a smooth floor or a threshold). Overlapping events of one wheel merge (a wheel slips
   or not). A step partly inside an event gets the overlapping fraction.
4. Speed-dependent noise on each wheel's travel (floor texture, tyre compression, micro-slip):
   zero-mean Gaussian with ``std = travel_noise_per_sqrt_m * (1 + gain * |v|) * sqrt(|d|)``
   for a wheel step of travel d at wheel speed ``v = |d| / dt``. The variance is proportional to
   the travel (a random walk per metre), so it does not depend on the output rate, and a wheel
   that stands still gets none; the factor ``(1 + gain |v|)`` makes fast driving noisier.
5. Encoders. Each wheel turns ``travel / r_true`` with ``r_true = wheel_radius_m (1 + error)``;
   the cumulative angle is quantised to ``ticks_per_rev`` ticks (floor, from 0 at the start).
6. Odometry. Tick differences become wheel travel with the NOMINAL radius; forward kinematics
   with the NOMINAL track gives ``s = (l + r) / 2``, ``dtheta = (r - l) / b``, integrated as an
   exact arc (``dx = s sinc(h) cos h``, ``dy = s sinc(h) sin h``), the inverse of step 1, so
   with no errors the odometry follows the truth to within a tick.

Systematic drift (first order, ``WheelOdometryParams.drift``): radius errors scale distance by
``(1/(1+e_l) + 1/(1+e_r)) / 2`` and bend a straight drive by ``(1/(1+e_r) - 1/(1+e_l)) / b`` rad
per metre; a track error scales every turn by ``(1 + track_width_error)`` (the wheels travel
``dtheta b_true / 2`` and the odometry divides by the nominal b).

The odometry starts at (0, 0, 0) (``start="zero"``) or at the truth's first pose
(``start="truth"``); output stamps are ``t0 + k / rate_hz`` over the truth's span plus its end.
The only randomness is ``rng`` (slip events first, then the noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from raspectloc_common.geometry import interpolate_poses, relative
from raspectloc_common.sim._odometry_frames import chain, output_stamps
from raspectloc_common.trajectory import Trajectory

__all__ = ["WheelOdometryParams", "simulate_wheel_odometry"]


@dataclass(frozen=True)
class WheelOdometryParams:
    """A differential-drive robot's wheels and encoders, true versus nominal (defaults: a
    TurtleBot3-like base, uncalibrated: +0.6 % / +0.5 % radii, +2 % track, a 3 cm slip of 20 %
    every 20 m, 0.15 % travel noise per sqrt(m) at 0.5 m/s)."""

    wheel_radius_m: float = 0.033
    """Nominal wheel radius r [m], what the odometry integrates with (TurtleBot3: 0.033)."""
    track_width_m: float = 0.16
    """Nominal track width b, wheel to wheel [m] (TurtleBot3 burger: 0.160)."""
    ticks_per_rev: int = 4096
    """Encoder ticks per wheel revolution (Dynamixel XL430: 4096)."""
    left_radius_error: float = 0.006
    """Fractional left radius error: true radius = nominal * (1 + error)."""
    right_radius_error: float = 0.005
    """Fractional right radius error: true radius = nominal * (1 + error)."""
    track_width_error: float = 0.02
    """Fractional track error: true track = nominal * (1 + error) (contact patch uncertainty)."""
    slip_rate_per_m: float = 0.05
    """Slip events per metre of the slip clock (mean of the wheels' |travel|) [1/m]."""
    slip_distance_m: float = 0.03
    """Length of one slip event, measured on the slip clock [m]."""
    slip_magnitude: float = 0.2
    """While slipping, the wheel's encoder turns (1 + magnitude) times the ground travel."""
    travel_noise_per_sqrt_m: float = 0.001
    """Wheel travel noise std per sqrt(metre) of that wheel's travel at low speed [m/sqrt(m)]."""
    travel_noise_speed_gain_s_per_m: float = 1.0
    """Noise growth with wheel speed v: std scales by (1 + gain * |v|) [s/m]."""

    def __post_init__(self) -> None:
        for name in ("wheel_radius_m", "track_width_m", "slip_distance_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        tpr = self.ticks_per_rev
        if isinstance(tpr, bool) or not isinstance(tpr, int | np.integer) or tpr < 1:
            raise ValueError(f"ticks_per_rev must be an integer >= 1, got {tpr!r}")
        for name in ("left_radius_error", "right_radius_error", "track_width_error"):
            value = getattr(self, name)
            if not (math.isfinite(value) and abs(value) < 0.5):
                raise ValueError(f"{name} must be finite and |value| < 0.5, got {value!r}")
        for name in (
            "slip_rate_per_m",
            "slip_magnitude",
            "travel_noise_per_sqrt_m",
            "travel_noise_speed_gain_s_per_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")

    def drift(
        self, speed_m_s: float = 0.5, turn_rate_rad_s: float = 0.5
    ) -> dict[str, float]:
        """Expected drift to first order (module docstring): biases, and 1-sigma random walks
        of a straight drive at ``speed_m_s`` and a turn in place at ``turn_rate_rad_s``."""
        for name, value in (("speed_m_s", speed_m_s), ("turn_rate_rad_s", turn_rate_rad_s)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        b = self.track_width_m
        b_true = b * (1.0 + self.track_width_error)
        inv_l, inv_r = 1.0 / (1.0 + self.left_radius_error), 1.0 / (1.0 + self.right_radius_error)
        mean_inv = 0.5 * (inv_l + inv_r)
        slip = self.slip_rate_per_m * self.slip_magnitude * self.slip_distance_m  # per clock m
        jump = self.slip_magnitude * self.slip_distance_m  # one event's extra wheel travel [m]
        sigma_v = self.travel_noise_per_sqrt_m * (1.0 + self.travel_noise_speed_gain_s_per_m * speed_m_s)
        wheel_v_turn = turn_rate_rad_s * b_true / 2.0
        sigma_w = self.travel_noise_per_sqrt_m * (
            1.0 + self.travel_noise_speed_gain_s_per_m * wheel_v_turn
        )
        var_d = sigma_v**2 / 2.0 + self.slip_rate_per_m * (jump / 2.0) ** 2
        var_yaw = 2.0 * sigma_v**2 / b**2 + self.slip_rate_per_m * (jump / b) ** 2
        clock_per_rad = b_true / 2.0
        var_rot = clock_per_rad * (2.0 * sigma_w**2 / b**2 + self.slip_rate_per_m * (jump / b) ** 2)
        return {
            "distance_std_per_sqrt_m": math.sqrt(var_d),
            "yaw_std_deg_per_sqrt_m": math.degrees(math.sqrt(var_yaw)),
            "rotation_std_per_sqrt_rad": math.sqrt(var_rot),
            "distance_bias_fraction": mean_inv * (1.0 + slip / 2.0) - 1.0,
            "rotation_bias_fraction": (1.0 + self.track_width_error) * mean_inv * (1.0 + slip)
            - 1.0,
            "yaw_bias_deg_per_m": math.degrees((inv_r - inv_l) / b),
            "reference_speed_m_s": float(speed_m_s),
            "reference_turn_rate_rad_s": float(turn_rate_rad_s),
        }


def simulate_wheel_odometry(
    truth: Trajectory,
    params: WheelOdometryParams,
    rate_hz: float,
    start: Literal["zero", "truth"],
    rng: np.random.Generator,
) -> Trajectory:
    """Wheel-encoder odometry of a differential-drive robot driving ``truth`` (module docstring).

    truth : Trajectory with at least 2 poses, [s] and [m, m, rad] (not modified).
    params : WheelOdometryParams. rate_hz : output rate [Hz] > 0.
    start : ``"zero"`` (odometry frame origin at the first pose) or ``"truth"``.
    rng : numpy Generator, the only source of randomness.
    Returns a Trajectory in the odometry frame, named ``odometry(<truth name>)``.
    """
    if len(truth) < 2:
        raise ValueError(f"truth must have at least 2 poses, got {len(truth)}")
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    if start not in ("zero", "truth"):
        raise ValueError(f"start must be 'zero' or 'truth', got {start!r}")
    stamps = output_stamps(float(truth.stamps[0]), float(truth.stamps[-1]), rate_hz)
    sampled = interpolate_poses(truth.stamps, truth.poses, stamps)
    inc = relative(sampled[:-1], sampled[1:])
    arc, turn = _arc_from_increment(inc)
    half_track = 0.5 * params.track_width_m * (1.0 + params.track_width_error)
    ground = np.column_stack([arc - turn * half_track, arc + turn * half_track])  # (M, 2) [m]

    travel = ground + _slip_travel(ground, params, rng)
    travel = travel + _speed_noise(ground, np.diff(stamps), params, rng)

    true_radius = params.wheel_radius_m * (
        1.0 + np.array([params.left_radius_error, params.right_radius_error])
    )
    per_tick = 2.0 * math.pi / params.ticks_per_rev
    ticks = np.floor(np.cumsum(travel / true_radius, axis=0) / per_tick)
    ticks = np.vstack([np.zeros((1, 2)), ticks])
    wheel = np.diff(ticks, axis=0) * (per_tick * params.wheel_radius_m)  # nominal travel [m]
    odo_inc = _increment_from_arc(
        0.5 * (wheel[:, 0] + wheel[:, 1]), (wheel[:, 1] - wheel[:, 0]) / params.track_width_m
    )
    origin = np.array(truth.poses[0]) if start == "truth" else np.zeros(3)
    return Trajectory(stamps, chain(origin, odo_inc), f"odometry({truth.name})")


def _arc_from_increment(inc: NDArray) -> tuple[NDArray, NDArray]:
    """Arc length [m] and turn [rad] of increments (M, 3); motion across the chord dropped."""
    half = 0.5 * inc[:, 2]
    arc = (inc[:, 0] * np.cos(half) + inc[:, 1] * np.sin(half)) / np.sinc(half / np.pi)
    return arc, inc[:, 2]


def _increment_from_arc(arc: NDArray, turn: NDArray) -> NDArray[np.float64]:
    """Increments (M, 3) of circular arcs of length ``arc`` [m] turning by ``turn`` [rad]."""
    half = 0.5 * turn
    chord = arc * np.sinc(half / np.pi)
    return np.column_stack([chord * np.cos(half), chord * np.sin(half), turn])


def _slip_travel(
    ground: NDArray, params: WheelOdometryParams, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Extra encoder travel (M, 2) [m] from slip events (module docstring, step 3)."""
    clock = np.concatenate([[0.0], np.cumsum(0.5 * np.abs(ground).sum(axis=1))])
    count = int(rng.poisson(params.slip_rate_per_m * clock[-1]))
    starts = np.sort(rng.uniform(0.0, clock[-1], count))
    sides = rng.integers(0, 2, count)
    extra = np.zeros_like(ground)
    step = np.diff(clock)
    for side in (0, 1):
        covered = _coverage(clock, starts[sides == side], params.slip_distance_m)
        frac = np.divide(np.diff(covered), step, out=np.zeros_like(step), where=step > 0.0)
        extra[:, side] = params.slip_magnitude * frac * ground[:, side]
    return extra


def _coverage(x: NDArray, starts: NDArray, length: float) -> NDArray[np.float64]:
    """Measure of the union of [start, start + length] within [0, x], for sorted ``starts``."""
    if starts.size == 0:
        return np.zeros_like(x)
    ends = starts + length  # sorted, since the length is constant
    first = np.concatenate([[True], starts[1:] > ends[:-1]])  # a new merged interval begins
    a = starts[first]
    b = ends[np.concatenate([np.flatnonzero(first)[1:] - 1, [starts.size - 1]])]
    before = np.concatenate([[0.0], np.cumsum(b - a)])  # measure of the intervals before j
    j = np.searchsorted(a, x, side="right") - 1
    jc = np.clip(j, 0, None)
    inside = np.clip(x - a[jc], 0.0, b[jc] - a[jc])
    return np.where(j >= 0, before[jc] + inside, 0.0)


def _speed_noise(
    ground: NDArray, dt: NDArray, params: WheelOdometryParams, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Per-wheel travel noise (M, 2) [m]: var proportional to |travel|, std growing with speed."""
    dist = np.abs(ground)
    speed = dist / dt[:, None]
    gain = 1.0 + params.travel_noise_speed_gain_s_per_m * speed
    std = params.travel_noise_per_sqrt_m * gain * np.sqrt(dist)
    return std * rng.standard_normal(ground.shape)
