"""Planar trajectories: the ``Trajectory`` type, TUM files, and timestamp association.

TUM format (Sturm et al., TUM RGB-D benchmark): one pose per line, ``t x y z qx qy qz qw``
separated by spaces, ``#`` starts a comment line. The reader takes yaw from the quaternion
(about z, ZYX convention) and ignores z; it tolerates trailing spaces (the CVSSP files have
them), tabs, commas, blank lines and comments. Every read error names the file, the line and
the field.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from raspectloc_common import geometry
from raspectloc_common.errors import TrajectoryError

__all__ = ["Trajectory", "associate", "read_tum", "write_tum"]

log = logging.getLogger(__name__)

TUM_FIELDS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
# Beyond these a planar reading of a TUM file throws information away: say so once.
_Z_WARN_M = 0.01
_TILT_WARN_RAD = 0.01


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A planar trajectory: poses at strictly increasing times.

    stamps : ndarray, shape (N,), float64, [s].
    poses : ndarray, shape (N, 3), float64, [m, m, rad], yaw wrapped to [-pi, pi).
    name : str, where it came from (a file path), used in messages.
    Arrays are copied and made read-only. Invalid data raises ValueError naming what is wrong.
    """

    stamps: NDArray[np.float64]
    poses: NDArray[np.float64]
    name: str = field(default="")

    def __post_init__(self) -> None:
        stamps = np.array(self.stamps, dtype=np.float64)
        poses = np.array(self.poses, dtype=np.float64)
        if poses.size == 0:
            poses = poses.reshape(0, 3)
        if stamps.ndim != 1:
            raise ValueError(f"stamps must be 1-D, got shape {stamps.shape}")
        if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] != stamps.size:
            raise ValueError(
                f"poses must have shape ({stamps.size}, 3) to match stamps, got {poses.shape}"
            )
        if not (np.all(np.isfinite(stamps)) and np.all(np.isfinite(poses))):
            raise ValueError("stamps and poses must be finite (no NaN or inf)")
        step = np.diff(stamps)
        if np.any(step <= 0.0):
            k = int(np.argmax(step <= 0.0)) + 1
            raise ValueError(
                f"stamps must be strictly increasing, but stamps[{k}] = {float(stamps[k])!r} "
                f"follows {float(stamps[k - 1])!r}"
            )
        poses[:, 2] = geometry.wrap_angle(poses[:, 2])
        stamps.flags.writeable = False
        poses.flags.writeable = False
        object.__setattr__(self, "stamps", stamps)
        object.__setattr__(self, "poses", poses)

    def __len__(self) -> int:
        return int(self.stamps.size)

    def __repr__(self) -> str:
        span = f", {float(self.stamps[0])!r}..{float(self.stamps[-1])!r} s" if len(self) else ""
        return f"Trajectory({self.name or 'unnamed'!r}, {len(self)} poses{span})"

    @property
    def positions(self) -> NDArray[np.float64]:
        """Positions, shape (N, 2), [m] (a read-only view)."""
        return self.poses[:, :2]

    @property
    def yaws(self) -> NDArray[np.float64]:
        """Headings, shape (N,), [rad] (a read-only view)."""
        return self.poses[:, 2]

    @property
    def duration(self) -> float:
        """Time from the first to the last pose [s] (0 for fewer than two poses)."""
        return float(self.stamps[-1] - self.stamps[0]) if len(self) > 1 else 0.0

    def cumulative_distance(self) -> NDArray[np.float64]:
        """Distance travelled in the plane from the first pose, shape (N,), [m]."""
        steps = np.hypot(*np.diff(self.positions, axis=0).T) if len(self) > 1 else np.empty(0)
        return np.concatenate([np.zeros(min(len(self), 1)), np.cumsum(steps)])

    def path_length(self) -> float:
        """Total distance travelled in the plane [m]."""
        d = self.cumulative_distance()
        return float(d[-1]) if d.size else 0.0

    def subset(self, indices: ArrayLike) -> Trajectory:
        """The poses at ``indices`` (int array, increasing), as a new trajectory."""
        idx = np.asarray(indices, dtype=np.intp)
        return Trajectory(self.stamps[idx], self.poses[idx], self.name)

    def between(self, t0: float, t1: float) -> Trajectory:
        """The poses with ``t0 <= stamp <= t1`` [s] (possibly none), as a new trajectory."""
        if not t0 <= t1:
            raise ValueError(f"between needs t0 <= t1, got t0={t0!r}, t1={t1!r}")
        lo = int(np.searchsorted(self.stamps, t0, side="left"))
        hi = int(np.searchsorted(self.stamps, t1, side="right"))
        return Trajectory(self.stamps[lo:hi], self.poses[lo:hi], self.name)

    def interpolate(self, stamps: ArrayLike) -> Trajectory:
        """Poses at ``stamps`` (shape (K,), [s], strictly increasing, within this trajectory's
        time range): linear in position, shortest arc in yaw. Outside the range raises
        ValueError."""
        query = np.asarray(stamps, dtype=np.float64)
        return Trajectory(
            query, geometry.interpolate_poses(self.stamps, self.poses, query), self.name
        )


def _parse_line(path: Path, lineno: int, text: str) -> list[float]:
    fields = text.replace(",", " ").split()
    if len(fields) != len(TUM_FIELDS):
        raise TrajectoryError(
            f"{path}:{lineno}: expected {len(TUM_FIELDS)} fields ({' '.join(TUM_FIELDS)}), "
            f"got {len(fields)}"
        )
    values = []
    for name, raw in zip(TUM_FIELDS, fields, strict=True):
        try:
            value = float(raw)
        except ValueError:
            raise TrajectoryError(
                f"{path}:{lineno}: field {name} is not a number: {raw!r}"
            ) from None
        if not np.isfinite(value):
            raise TrajectoryError(f"{path}:{lineno}: field {name} is not finite: {raw!r}")
        values.append(value)
    if not any(values[4:]):
        raise TrajectoryError(f"{path}:{lineno}: quaternion (qx qy qz qw) is all zero")
    return values


def read_tum(path: str | os.PathLike[str]) -> Trajectory:
    """Read a TUM trajectory file into a planar ``Trajectory`` (named after the path).

    Raises TrajectoryError naming the file, the line and the field for: an unreadable file, no
    poses, a wrong number of fields, a non-numeric or non-finite value, a zero quaternion, and a
    stamp that is not after the previous one (duplicate or out of order).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise TrajectoryError(f"{path}: cannot read trajectory file: {err}") from err
    rows: list[list[float]] = []
    prev_line = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        row = _parse_line(path, lineno, stripped)
        if rows and row[0] <= rows[-1][0]:
            what = "repeats" if row[0] == rows[-1][0] else "is before"
            raise TrajectoryError(
                f"{path}:{lineno}: field t = {row[0]!r} {what} the stamp {rows[-1][0]!r} on "
                f"line {prev_line}; stamps must be strictly increasing"
            )
        rows.append(row)
        prev_line = lineno
    if not rows:
        raise TrajectoryError(f"{path}: no poses (the file is empty or holds only comments)")
    data = np.array(rows)
    _warn_if_not_planar(path, data)
    yaw = geometry.yaw_from_quaternion_xyzw(data[:, 4:8])
    return Trajectory(data[:, 0], np.column_stack([data[:, 1:3], yaw]), str(path))


def _warn_if_not_planar(path: Path, data: NDArray[np.float64]) -> None:
    q = data[:, 4:8] / np.linalg.norm(data[:, 4:8], axis=1, keepdims=True)
    # sin(tilt / 2) ~ |(qx, qy)| for a rotation whose axis leaves the z axis.
    tilt = 2.0 * np.arcsin(np.clip(np.hypot(q[:, 0], q[:, 1]), 0.0, 1.0))
    if np.max(np.abs(data[:, 3])) > _Z_WARN_M or np.max(tilt) > _TILT_WARN_RAD:
        log.warning(
            "%s: not planar (max |z| %.3g m, max tilt %.3g rad); using x, y and yaw only",
            path,
            np.max(np.abs(data[:, 3])),
            np.max(tilt),
        )


def write_tum(path: str | os.PathLike[str], traj: Trajectory) -> None:
    """Write ``traj`` as a TUM file (z = qx = qy = 0), every number at full precision.

    Written to a temporary file in the same folder and renamed over ``path``, so a reader never
    sees a half-written file. Raises TrajectoryError naming the path on an OSError.
    """
    path = Path(path)
    q = geometry.quaternion_from_yaw(traj.yaws).reshape(-1, 4)
    lines = ["# t x y z qx qy qz qw\n"]
    # Python floats (tolist) print as the shortest string that reads back bit-identical.
    rows = zip(traj.stamps.tolist(), traj.poses.tolist(), q.tolist(), strict=True)
    for t, (x, y, _), (_, _, qz, qw) in rows:
        lines.append(f"{t!r} {x!r} {y!r} 0.0 0.0 0.0 {qz!r} {qw!r}\n")
    tmp_name = None
    try:
        with tempfile.NamedTemporaryFile(
            "w",
            encoding="utf-8",
            dir=path.parent,
            prefix=f".{path.name}.",
            suffix=".tmp",
            delete=False,
        ) as tmp:
            tmp_name = tmp.name
            tmp.writelines(lines)
        os.replace(tmp_name, path)
    except OSError as err:
        if tmp_name is not None and os.path.exists(tmp_name):
            os.unlink(tmp_name)
        raise TrajectoryError(f"{path}: cannot write trajectory file: {err}") from err


def associate(
    stamps_a: ArrayLike,
    stamps_b: ArrayLike,
    max_difference: float = 0.02,
    offset: float = 0.0,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """One-to-one nearest-time matches between two sorted stamp arrays.

    stamps_a : array_like, shape (N,), [s], non-decreasing.
    stamps_b : array_like, shape (M,), [s], non-decreasing; compared as ``stamps_b + offset``.
    max_difference : the largest accepted |t_a - (t_b + offset)| [s].
    Returns ``(idx_a, idx_b)``, int arrays of equal length, both increasing.

    The rule is evo's (``evo.core.sync.matching_time_indices`` as called by
    ``associate_trajectories``): walk the shorter array (b when the lengths are equal); match
    each of its stamps to the nearest stamp of the longer one (the earlier on a tie), and keep
    the match if the difference is at most ``max_difference``. evo may then use one stamp of
    the longer array twice; here, of the stamps claiming the same partner, only the closest
    (the earliest on a tie) keeps it, so the result is one-to-one and equals evo's whenever
    evo's is (always so when the shorter array's stamps are more than ``2 max_difference``
    apart).
    """
    a = np.asarray(stamps_a, dtype=np.float64)
    b = np.asarray(stamps_b, dtype=np.float64)
    for name, arr in (("stamps_a", a), ("stamps_b", b)):
        if arr.ndim != 1 or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be a 1-D array of finite stamps, got shape {arr.shape}")
        if np.any(np.diff(arr) < 0.0):
            raise ValueError(f"{name} must be sorted (non-decreasing)")
    if not (np.isfinite(max_difference) and max_difference >= 0.0):
        raise ValueError(f"max_difference must be finite and >= 0 [s], got {max_difference!r}")
    if not np.isfinite(offset):
        raise ValueError(f"offset must be finite [s], got {offset!r}")
    empty = np.empty(0, dtype=np.intp)
    if a.size == 0 or b.size == 0:
        return empty, empty.copy()
    b_longer = b.size > a.size
    # The same arithmetic as evo (offset added to the longer array, negated when that is a),
    # so boundary cases round the same way.
    short, long_ = (a, b + offset) if b_longer else (b, a - offset)
    i_short, i_long = _nearest_matches(short, long_, max_difference)
    return (i_short, i_long) if b_longer else (i_long, i_short)


def _nearest_matches(
    short: NDArray[np.float64], long_: NDArray[np.float64], max_difference: float
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    upper = np.minimum(np.searchsorted(long_, short, side="right"), long_.size - 1)
    lower = np.maximum(upper - 1, 0)
    d_up = np.abs(long_[upper] - short)
    d_lo = np.abs(short - long_[lower])
    take_up = d_up < d_lo
    best = np.where(take_up, upper, lower)
    diff = np.where(take_up, d_up, d_lo)
    keep = np.flatnonzero(diff <= max_difference)
    best, diff = best[keep], diff[keep]
    # One-to-one: per partner, the closest claimant wins (lexsort: partner, then difference,
    # then position, so the first of each partner's run is the winner).
    order = np.lexsort((keep, diff, best))
    first = np.ones(order.size, dtype=bool)
    first[1:] = best[order][1:] != best[order][:-1]
    winners = np.sort(order[first])
    return keep[winners].astype(np.intp), best[winners].astype(np.intp)
