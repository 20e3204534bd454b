"""Odometry motion model: Thrun's ``sample_motion_model_odometry`` in the variance form.

An odometry increment between two odometry poses is decomposed into a first rotation
``rot1`` (turn towards the direction of travel), a translation ``trans`` and a second rotation
``rot2`` (Thrun, Burgard, Fox, *Probabilistic Robotics*, table 5.6). Each part is perturbed by
zero-mean Gaussian noise whose VARIANCE is a weighted sum of squared motion (the original
RaSpectLoc code wrongly used the sum as a standard deviation)::

    var_rot1  = alpha1 * rot1^2 + alpha2 * trans^2
    var_trans = alpha3 * trans^2 + alpha4 * (rot1^2 + rot2^2)
    var_rot2  = alpha1 * rot2^2 + alpha2 * trans^2

Driving backwards decomposes into ``rot1 ~ +-pi``; like nav2_amcl, the rotation terms of the
noise use the smaller of the forward and backward angles, ``min(|rot|, pi - |rot|)``, so a
reversing robot is not given the noise of two half turns. A translation shorter than
``pure_rotation_trans_m`` counts as a pure rotation (``rot1 = 0``, all turning in ``rot2``),
because the direction of a tiny translation is numerically meaningless.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from raspectloc_common.geometry import wrap_angle
from raspectloc_common.mcl import _kernels

__all__ = [
    "OdometryMotionModel",
    "OdometryMotionModelParams",
    "apply_increments",
]


@dataclass(frozen=True)
class OdometryMotionModelParams:
    """Noise of the odometry motion model (nav2_amcl names and meanings; defaults nav2's)."""

    alpha1: float = 0.2
    """Rotation noise from rotation (variance per rad^2 of rotation)."""
    alpha2: float = 0.2
    """Rotation noise from translation (variance [rad^2] per m^2 of translation)."""
    alpha3: float = 0.2
    """Translation noise from translation (variance per m^2 of translation)."""
    alpha4: float = 0.2
    """Translation noise from rotation (variance [m^2] per rad^2 of rotation)."""
    pure_rotation_trans_m: float = 0.01
    """Translations below this [m] are treated as pure rotations (nav2 hard-codes 0.01 m)."""

    def __post_init__(self) -> None:
        for name in ("alpha1", "alpha2", "alpha3", "alpha4", "pure_rotation_trans_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


def _pose_array(name: str, p: ArrayLike, shape: tuple[int, ...] | None = None) -> NDArray:
    arr = np.asarray(p, dtype=np.float64)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (N, 3) [m, m, rad], got {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def apply_increments(
    poses: ArrayLike, rot1: ArrayLike, trans: ArrayLike, rot2: ArrayLike
) -> NDArray[np.float64]:
    """Move ``poses`` by the increments ``(rot1, trans, rot2)`` (no noise).

    poses : array_like, shape (3,) or (N, 3), [m, m, rad]; rot1, trans, rot2 broadcast against
    ``poses[..., 0]`` [rad, m, rad]. Returns a new array of the broadcast shape, yaw wrapped.
    """
    p = _pose_array("poses", poses)
    heading = p[..., 2] + rot1
    x = p[..., 0] + trans * np.cos(heading)
    y = p[..., 1] + trans * np.sin(heading)
    return np.stack(np.broadcast_arrays(x, y, wrap_angle(heading + rot2)), axis=-1)


class OdometryMotionModel:
    """Samples and describes pose updates from pairs of odometry poses (see module docstring).

    params : OdometryMotionModelParams. Stateless otherwise; every method is pure.
    """

    def __init__(self, params: OdometryMotionModelParams | None = None) -> None:
        self.params = params if params is not None else OdometryMotionModelParams()

    def __repr__(self) -> str:
        return f"OdometryMotionModel({self.params!r})"

    def decompose(
        self, odom_prev: ArrayLike, odom_now: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Increment between two odometry poses as ``(rot1, trans, rot2)`` [rad, m, rad].

        odom_prev, odom_now : array_like, shape (3,) or (K, 3) (broadcast), [m, m, rad].
        Returns three arrays of shape () or (K,); rot1 and rot2 are wrapped to [-pi, pi),
        trans >= 0. ``trans < pure_rotation_trans_m`` gives ``rot1 = 0``.
        """
        a = _pose_array("odom_prev", odom_prev)
        b = _pose_array("odom_now", odom_now)
        dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
        trans = np.hypot(dx, dy)
        travel = wrap_angle(np.arctan2(dy, dx) - a[..., 2])
        rot1 = np.where(trans < self.params.pure_rotation_trans_m, 0.0, travel)
        rot2 = wrap_angle(b[..., 2] - a[..., 2] - rot1)
        return rot1, trans, rot2

    def noise_variances(
        self, rot1: ArrayLike, trans: ArrayLike, rot2: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Variances ``(var_rot1, var_trans, var_rot2)`` [rad^2, m^2, rad^2] of the noise on a
        decomposed increment (arrays broadcast), with nav2's forward/backward symmetry."""
        p = self.params
        r1 = _fold(np.asarray(rot1, dtype=np.float64))
        r2 = _fold(np.asarray(rot2, dtype=np.float64))
        t2 = np.square(np.asarray(trans, dtype=np.float64))
        var_rot1 = p.alpha1 * r1**2 + p.alpha2 * t2
        var_trans = p.alpha3 * t2 + p.alpha4 * (r1**2 + r2**2)
        var_rot2 = p.alpha1 * r2**2 + p.alpha2 * t2
        return var_rot1, var_trans, var_rot2

    def sample_increments(
        self,
        rot1: ArrayLike,
        trans: ArrayLike,
        rot2: ArrayLike,
        rng: np.random.Generator,
        size: int | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Noisy increments ``(rot1_hat, trans_hat, rot2_hat)``.

        rot1, trans, rot2 : array_like, broadcast to a common shape S [rad, m, rad].
        size : None for one draw per element of S, or N for N draws of a scalar increment.
        One ``rng.standard_normal((..., 3))`` call per invocation, so a seeded generator
        repeats exactly.
        """
        r1, t, r2 = np.broadcast_arrays(
            *(np.asarray(v, dtype=np.float64) for v in (rot1, trans, rot2))
        )
        shape = r1.shape if size is None else (int(size), *r1.shape)
        std = np.sqrt(np.stack(np.broadcast_arrays(*self.noise_variances(r1, t, r2)), axis=-1))
        eps = rng.standard_normal((*shape, 3)) * std
        return (
            wrap_angle(r1 - eps[..., 0]),
            t - eps[..., 1],
            wrap_angle(r2 - eps[..., 2]),
        )

    def sample(
        self,
        poses: ArrayLike,
        odom_prev: ArrayLike,
        odom_now: ArrayLike,
        rng: np.random.Generator,
    ) -> NDArray[np.float64]:
        """New particle poses after the odometry moved from ``odom_prev`` to ``odom_now``.

        poses : array_like, shape (N, 3), [m, m, rad] (not modified).
        odom_prev, odom_now : array_like, shape (3,), [m, m, rad], in the odometry frame.
        rng : numpy Generator; the same seed gives the same result.
        Returns a new array, shape (N, 3), yaw wrapped to [-pi, pi). Each particle draws its
        own noisy increment and applies it in its own heading frame.
        """
        p = _pose_array("poses", poses)
        if p.ndim != 2:
            raise ValueError(f"poses must have shape (N, 3) [m, m, rad], got {p.shape}")
        a = _pose_array("odom_prev", odom_prev, (3,))
        b = _pose_array("odom_now", odom_now, (3,))
        rot1, trans, rot2 = self.decompose(a, b)
        if _kernels.available:
            # The same draws (one standard_normal((N, 3)) call) and arithmetic as below, in one
            # compiled pass: the numpy form's temporaries made it 1.4-1.6x slower
            # (benchmarks/reports/2026-12-17-hot-paths.md).
            std = np.sqrt(np.array(self.noise_variances(rot1, trans, rot2), dtype=np.float64))
            eps = rng.standard_normal((p.shape[0], 3)) * std
            return _kernels.apply_noisy_increment(
                np.ascontiguousarray(p), eps, float(rot1), float(trans), float(rot2)
            )
        r1, t, r2 = self.sample_increments(rot1, trans, rot2, rng, size=p.shape[0])
        return apply_increments(p, r1, t, r2)

    def covariance(self, pose: ArrayLike, odom_prev: ArrayLike, odom_now: ArrayLike) -> NDArray:
        """Linearised covariance, shape (3, 3), of the sampled pose started exactly at ``pose``.

        pose, odom_prev, odom_now : array_like, shape (3,), [m, m, rad]. First order in the
        noise: ``J diag(var_rot1, var_trans, var_rot2) J^T`` with J the Jacobian of
        ``apply_increments`` with respect to ``(rot1, trans, rot2)``. Good while the noise
        standard deviations are small (a few degrees, a few percent of trans).
        """
        p = _pose_array("pose", pose, (3,))
        rot1, trans, rot2 = self.decompose(odom_prev, odom_now)
        variances = np.diag(np.array(self.noise_variances(rot1, trans, rot2), dtype=np.float64))
        heading = p[2] + rot1
        c, s = np.cos(heading), np.sin(heading)
        jac = np.array([[-trans * s, c, 0.0], [trans * c, s, 0.0], [1.0, 0.0, 1.0]])
        return jac @ variances @ jac.T

    def mean_pose(self, pose: ArrayLike, odom_prev: ArrayLike, odom_now: ArrayLike) -> NDArray:
        """Noise-free pose after the increment (``pose ⊕ relative(odom_prev, odom_now)``, except
        that a translation below ``pure_rotation_trans_m`` is applied along the heading).
        pose : shape (3,) or (N, 3), [m, m, rad]. Returns the same shape."""
        rot1, trans, rot2 = self.decompose(odom_prev, odom_now)
        return apply_increments(pose, rot1, trans, rot2)


def _fold(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    """min(|rot|, pi - |rot|) for rot in [-pi, pi): the turn of forward or backward travel."""
    mag = np.abs(wrap_angle(rot))
    return np.minimum(mag, np.pi - mag)
