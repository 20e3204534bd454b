"""SE(2) pose algebra on numpy arrays.

A pose is ``[x, y, yaw]`` in [m, m, rad]; arrays of poses have shape ``(N, 3)``. Functions take a
single pose (shape ``(3,)``) or an array and broadcast like numpy, never mutate their inputs, and
return yaw wrapped to [-pi, pi). ``compose(a, b)`` is ``a ⊕ b``: pose ``b`` expressed in frame
``a``, mapped into the frame ``a`` is expressed in (the map). Quaternions follow the TUM order
``[qx, qy, qz, qw]``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "align_se2",
    "compose",
    "interpolate_poses",
    "inverse",
    "quaternion_from_yaw",
    "relative",
    "wrap_angle",
    "yaw_from_quaternion",
    "yaw_from_quaternion_xyzw",
]

TWO_PI = 2.0 * np.pi


def wrap_angle(a: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to [-pi, pi).

    a : array_like, any shape, [rad]. Returns an array of the same shape (0-d for a scalar).
    """
    a = np.asarray(a, dtype=np.float64)
    out = np.mod(a + np.pi, TWO_PI) - np.pi
    # np.mod of a tiny negative number rounds up to exactly 2 pi, which would give +pi.
    return np.where(out >= np.pi, out - TWO_PI, out)


def _poses(name: str, p: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(p, dtype=np.float64)
    if arr.ndim not in (1, 2) or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (N, 3) [m, m, rad], got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def compose(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a ⊕ b``: pose ``b`` (relative to frame ``a``) expressed in the parent frame of ``a``.

    a, b : array_like, shape (3,) or (N, 3), [m, m, rad]; broadcast against each other.
    Returns shape (3,) or (N, 3).
    """
    a = _poses("a", a)
    b = _poses("b", b)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def inverse(p: ArrayLike) -> NDArray[np.float64]:
    """``p^-1``, so that ``compose(p, inverse(p))`` is the identity.

    p : array_like, shape (3,) or (N, 3), [m, m, rad]. Returns the same shape.
    """
    p = _poses("p", p)
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    x = -(c * p[..., 0] + s * p[..., 1])
    y = -(-s * p[..., 0] + c * p[..., 1])
    return np.stack([x, y, wrap_angle(-p[..., 2])], axis=-1)


def relative(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a^-1 ⊕ b``: pose ``b`` seen from pose ``a``.

    a, b : array_like, shape (3,) or (N, 3), [m, m, rad]; broadcast. Computed directly (rotate
    the difference) rather than by composing, which loses less precision far from the origin.
    """
    a = _poses("a", a)
    b = _poses("b", b)
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)


def yaw_from_quaternion(qz: ArrayLike, qw: ArrayLike) -> NDArray[np.float64]:
    """Yaw [rad] of a rotation about z given as the quaternion ``(0, 0, qz, qw)``.

    qz, qw : array_like, broadcast; need not be normalised. Returns yaw in [-pi, pi).
    """
    qz = np.asarray(qz, dtype=np.float64)
    qw = np.asarray(qw, dtype=np.float64)
    if np.any((qz == 0.0) & (qw == 0.0)):
        raise ValueError("quaternion (qz, qw) must not be zero")
    return wrap_angle(2.0 * np.arctan2(qz, qw))


def yaw_from_quaternion_xyzw(q: ArrayLike) -> NDArray[np.float64]:
    """Yaw [rad] (rotation about z, ZYX convention) of a general quaternion.

    q : array_like, shape (4,) or (N, 4), ``[qx, qy, qz, qw]``; need not be normalised (the
    formula is homogeneous in q). Returns shape () or (N,), in [-pi, pi).
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim not in (1, 2) or q.shape[-1] != 4:
        raise ValueError(f"q must have shape (4,) or (N, 4) [qx, qy, qz, qw], got {q.shape}")
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    if np.any(x * x + y * y + z * z + w * w == 0.0):
        raise ValueError("q must not contain a zero quaternion")
    return wrap_angle(np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z))


def quaternion_from_yaw(yaw: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion ``[qx, qy, qz, qw]`` of a rotation by ``yaw`` [rad] about z.

    yaw : array_like, shape () or (N,). Returns shape (4,) or (N, 4), with qw >= 0 for yaw in
    [-pi, pi) (the yaw is wrapped first, so equal angles give equal quaternions).
    """
    half = 0.5 * wrap_angle(yaw)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def _stamps(name: str, t: ArrayLike, strict: bool) -> NDArray[np.float64]:
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    if strict and arr.size > 1 and np.any(np.diff(arr) <= 0.0):
        k = int(np.argmax(np.diff(arr) <= 0.0)) + 1
        raise ValueError(
            f"{name} must be strictly increasing, but {name}[{k}] = {float(arr[k])!r} "
            f"follows {float(arr[k - 1])!r}"
        )
    return arr


def interpolate_poses(stamps: ArrayLike, poses: ArrayLike, query: ArrayLike) -> NDArray[np.float64]:
    """Poses at ``query`` times: linear in x and y, shortest arc in yaw.

    stamps : array_like, shape (N,), [s], strictly increasing.
    poses : array_like, shape (N, 3), [m, m, rad].
    query : array_like, shape (K,), [s], each within [stamps[0], stamps[-1]].
    Returns shape (K, 3). A query equal to a stamp returns that pose exactly. A query outside
    the range raises ValueError naming it (no extrapolation: it would invent motion).
    """
    t = _stamps("stamps", stamps, strict=True)
    p = _poses("poses", poses)
    q = _stamps("query", query, strict=False)
    if p.ndim != 2 or p.shape[0] != t.size:
        raise ValueError(f"poses must have shape ({t.size}, 3) to match stamps, got {p.shape}")
    if t.size == 0:
        raise ValueError("stamps must not be empty")
    outside = (q < t[0]) | (q > t[-1])
    if np.any(outside):
        bad = float(q[np.argmax(outside)])
        raise ValueError(
            f"query stamp {bad!r} lies outside the trajectory's range "
            f"[{float(t[0])!r}, {float(t[-1])!r}] (no extrapolation)"
        )
    if t.size == 1:
        return np.repeat(p, q.size, axis=0)
    i = np.clip(np.searchsorted(t, q, side="right") - 1, 0, t.size - 2)
    w = (q - t[i]) / (t[i + 1] - t[i])
    p0, p1 = p[i], p[i + 1]
    xy = p0[:, :2] + w[:, None] * (p1[:, :2] - p0[:, :2])
    yaw = wrap_angle(p0[:, 2] + w * wrap_angle(p1[:, 2] - p0[:, 2]))
    out = np.column_stack([xy, yaw])
    # Exact at the stamps (wrap_angle can move a yaw by an ulp).
    out[q == t[i]] = p0[q == t[i]]
    out[q == t[i + 1]] = p1[q == t[i + 1]]
    return out


def align_se2(source: ArrayLike, target: ArrayLike) -> NDArray[np.float64]:
    """Least-squares rigid 2-D alignment (Horn / Umeyama without scale).

    source, target : array_like, shape (N, 2), [m], corresponding points.
    Returns the pose ``T`` (shape (3,), [m, m, rad]) minimising
    ``sum |target_i - (R(T) source_i + t(T))|^2``, so ``compose(T, p)`` moves source poses onto
    the target. In 2-D the optimal angle has a closed form, ``atan2(sum cross, sum dot)`` of the
    centred points, so collinear points (a straight drive) are fine; it raises ValueError when
    the angle is undefined (fewer than two distinct points).
    """
    src = np.asarray(source, dtype=np.float64)
    dst = np.asarray(target, dtype=np.float64)
    if src.ndim != 2 or src.shape[1] != 2 or dst.shape != src.shape:
        raise ValueError(
            f"source and target must both have shape (N, 2), got {src.shape} and {dst.shape}"
        )
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise ValueError("source and target must be finite")
    mean_s, mean_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mean_s, dst - mean_d
    dot = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    cross = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    scale = float(np.sum(a * a) + np.sum(b * b))
    if src.shape[0] < 2 or np.hypot(dot, cross) <= 1e-12 * max(scale, np.finfo(float).tiny):
        raise ValueError("alignment needs at least two distinct, corresponding points")
    theta = np.arctan2(cross, dot)
    c, s = np.cos(theta), np.sin(theta)
    tx = mean_d[0] - (c * mean_s[0] - s * mean_s[1])
    ty = mean_d[1] - (s * mean_s[0] + c * mean_s[1])
    return np.array([tx, ty, float(wrap_angle(theta))])
