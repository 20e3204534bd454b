"""Exact first-hit ray casting on an occupancy grid, vectorised over many rays (numpy only).

Grid convention (the one ``MaterialMap`` uses): ``occupied[row, col]``, row index growing with
y; cell (col, row) covers x in [ox + col*res, ox + (col+1)*res) and y in
[oy + row*res, oy + (row+1)*res) (half-open, as ``floor`` assigns points).

``cast_grid`` walks each ray through the cells its line passes (Amanatides & Woo, "A fast voxel
traversal algorithm for ray tracing", Eurographics 1987) and returns the FIRST occupied cell and
the distance from the origin to where the ray enters it. An origin inside an occupied cell hits
at range 0; an origin outside the grid starts where the ray enters the grid; rays that leave the
grid, or reach ``max_range`` first, hit nothing (range ``inf``, cell -1). Where the line passes
exactly through a cell corner both indices step at once (under the half-open convention the
line never touches the two side cells).

Acceleration: with a ``clearance`` array (a lower bound, in cells, on the distance from each
cell centre to the nearest occupied cell centre) a ray jumps ``clearance - sqrt(2)`` cells at
once through free space: any point within that distance of a point of the current cell lies in
no occupied cell, so the first hit is unchanged (tests check results equal plain traversal).
``chebyshev_clearance`` computes such a bound with numpy alone; the Euclidean distance
transform (scipy) is a tighter one. No scipy or numba is imported here, so a small board with
numpy only can ray cast.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Jump only when it skips at least this many cells: shorter jumps cost more than DDA steps.
_MIN_JUMP_CELLS = 1.0
# Safety margin (cells) on top of sqrt(2) for floating-point rounding of the jump target.
_JUMP_MARGIN = 0.01
# Direction components below this are exactly 0 (rays at multiples of pi/2 follow grid lines).
_SNAP = 1e-12


@dataclass(frozen=True)
class RayHits:
    """Result of casting N rays.

    range : (N,) float [m], inf where nothing was hit within max_range.
    material : (N,) int, spectrum library index of the hit cell (-1: no hit or no spectrum).
    legend : (N,) int, legend entry of the hit cell (-1: no hit or a plain obstacle).
    cell : (N, 2) int (col, row) of the hit cell, -1 where no hit.
    """

    range: np.ndarray
    material: np.ndarray
    legend: np.ndarray
    cell: np.ndarray


def chebyshev_clearance(occupied: np.ndarray, cap: int = 32) -> np.ndarray:
    """Chessboard distance (in cells) from each cell to the nearest occupied cell, capped.

    The chessboard distance never exceeds the Euclidean one, so it is a valid ``clearance`` for
    ``cast_grid``. occupied : bool (H, W). Returns float64 (H, W); cells farther than ``cap``
    (and all cells of a grid without obstacles) get ``cap``.
    """
    occ = np.asarray(occupied, dtype=bool)
    if occ.ndim != 2:
        raise ValueError(f"occupied: expected a 2-D array, got shape {occ.shape}")
    if cap < 1:
        raise ValueError(f"cap: must be >= 1, got {cap}")
    dist = np.full(occ.shape, float(cap))
    reached = occ.copy()
    dist[reached] = 0.0
    for k in range(1, cap):
        grown = reached.copy()
        # 3x3 dilation by shifted ORs: one ring of chessboard distance per pass.
        grown[1:, :] |= reached[:-1, :]
        grown[:-1, :] |= reached[1:, :]
        grown2 = grown.copy()
        grown2[:, 1:] |= grown[:, :-1]
        grown2[:, :-1] |= grown[:, 1:]
        new = grown2 & ~reached
        if not new.any():
            break
        dist[new] = float(k)
        reached = grown2
    return dist


def _check_inputs(occupied, resolution, grid_origin, origins, angles, max_range):
    occ = np.asarray(occupied)
    if occ.ndim != 2 or occ.dtype != bool:
        raise ValueError(f"occupied: expected a 2-D bool array, got {occ.dtype} shape {occ.shape}")
    if not (np.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution: must be finite and > 0, got {resolution}")
    org = np.asarray(origins, dtype=np.float64)
    ang = np.asarray(angles, dtype=np.float64)
    if org.ndim != 2 or org.shape[1] != 2:
        raise ValueError(f"origins: expected shape (N, 2), got {org.shape}")
    if ang.shape != (org.shape[0],):
        raise ValueError(f"angles: expected shape ({org.shape[0]},), got {ang.shape}")
    if not (np.all(np.isfinite(org)) and np.all(np.isfinite(ang))):
        raise ValueError("origins/angles: contain NaN or infinite values")
    if not max_range >= 0:
        raise ValueError(f"max_range: must be >= 0, got {max_range}")
    gx, gy = (float(v) for v in grid_origin)
    return occ, org, ang, gx, gy


def cast_grid(
    occupied: np.ndarray,
    resolution: float,
    grid_origin: tuple[float, float],
    origins: np.ndarray,
    angles: np.ndarray,
    max_range: float,
    clearance: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """First occupied cell along each ray.

    occupied : bool (H, W), row index growing with y. resolution : [m/cell].
    grid_origin : (ox, oy) [m], world position of the corner of cell (0, 0).
    origins : (N, 2) [m]; angles : (N,) [rad, world frame]; max_range : [m].
    clearance : optional float (H, W) [cells], a lower bound on the distance from each cell
    centre to the nearest occupied cell centre (see module docstring); results do not change.
    Returns ranges (N,) float [m] (inf: no hit within max_range) and cells (N, 2) int
    (col, row; -1 where no hit). Inputs are not modified.
    """
    occ, org, ang, gx, gy = _check_inputs(
        occupied, resolution, grid_origin, origins, angles, max_range
    )
    if clearance is not None:
        clearance = np.asarray(clearance, dtype=np.float64)
        if clearance.shape != occ.shape:
            raise ValueError(f"clearance: expected shape {occ.shape}, got {clearance.shape}")
    n = org.shape[0]
    ranges = np.full(n, np.inf)
    cells = np.full((n, 2), -1, dtype=np.int64)
    if n == 0:
        return ranges, cells
    # Work in cell units: cell (col, row) is [col, col+1) x [row, row+1).
    x0 = (org[:, 0] - gx) / resolution
    y0 = (org[:, 1] - gy) / resolution
    state = _Rays(x0, y0, _direction(np.cos(ang)), _direction(np.sin(ang)), occ.shape,
                  max_range / resolution)  # fmt: skip
    state.walk(occ, clearance, ranges, cells)
    ranges[np.isfinite(ranges)] *= resolution
    return ranges, cells


def _direction(d: np.ndarray) -> np.ndarray:
    """Snap |d| < 1e-12 to 0: cos(pi/2) = 6e-17 would otherwise drift off the grid line."""
    return np.where(np.abs(d) < _SNAP, 0.0, d)


def _slab(p0: np.ndarray, d: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Parameter interval [t_lo, t_hi] where p0 + t*d lies in [0, size]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (0.0 - p0) / d
        tb = (size - p0) / d
    lo = np.minimum(ta, tb)
    hi = np.maximum(ta, tb)
    par = d == 0
    inside = (p0 >= 0) & (p0 < size)
    lo[par] = np.where(inside[par], -np.inf, np.inf)
    hi[par] = np.where(inside[par], np.inf, -np.inf)
    return lo, hi


class _Rays:
    """Per-ray traversal state in cell units; ``walk`` fills the hit arrays.

    The exit time of column ``c`` is ``(c - px) * ix + fx`` with ``px = x0 - (sx > 0)``,
    ``ix = 1/dx``, ``fx = 0``; rays parallel to the axis get ``ix = 0``, ``fx = inf``. (The
    subtraction comes first: ``c * ix - px * ix`` cancels catastrophically for small dx.) The
    live rays' constants are kept compacted together so that each step touches only live rays.
    """

    def __init__(self, x0, y0, dx, dy, shape, t_max):
        self.x0, self.y0, self.dx, self.dy = x0, y0, dx, dy
        self.h, self.w = shape
        self.t_max = t_max
        self.sx = np.sign(dx).astype(np.int64)
        self.sy = np.sign(dy).astype(np.int64)
        self.px, self.ix, self.fx = self._exit_terms(x0, dx, self.sx)
        self.py, self.iy, self.fy = self._exit_terms(y0, dy, self.sy)
        lo_x, hi_x = _slab(x0, dx, self.w)
        lo_y, hi_y = _slab(y0, dy, self.h)
        self.t_start = np.maximum(0.0, np.maximum(lo_x, lo_y))
        self.t_end = np.minimum(hi_x, hi_y)

    @staticmethod
    def _exit_terms(p0, d, s):
        moving = s != 0
        inv = np.where(moving, 1.0 / np.where(moving, d, 1.0), 0.0)
        return p0 - (s > 0), inv, np.where(moving, 0.0, np.inf)

    def _entry(self, idx, col, row):
        """Time at which ray ``idx`` enters cell (col, row) (its start time if later)."""
        out = self.t_start[idx]
        for c, p0, d, s in ((col, self.x0, self.dx, self.sx), (row, self.y0, self.dy, self.sy)):
            m = s[idx] != 0
            t = np.full(idx.size, -np.inf)
            t[m] = (c[m] + (s[idx][m] < 0) - p0[idx][m]) / d[idx][m]
            out = np.maximum(out, t)
        return out

    def walk(self, occ, clearance, ranges, cells):
        ok = (self.t_start < self.t_end) & (self.t_start <= self.t_max)
        idx = np.flatnonzero(ok)
        ts = self.t_start[idx]
        col = np.clip(np.floor(self.x0[idx] + ts * self.dx[idx]), 0, self.w - 1).astype(np.int64)
        row = np.clip(np.floor(self.y0[idx] + ts * self.dy[idx]), 0, self.h - 1).astype(np.int64)
        occ_flat = occ.ravel()
        clr_flat = None if clearance is None else clearance.ravel()
        names = ("px", "ix", "fx", "py", "iy", "fy", "sx", "sy", "x0", "y0", "dx", "dy")
        live = {k: getattr(self, k)[idx] for k in names}
        live.update(idx=idx, col=col, row=row)
        # Every step advances a ray by at least one cell in x or y: a bound that catches bugs.
        for _ in range(2 * (self.w + self.h) + 4):
            if not live["idx"].size:
                return
            hit = occ_flat[live["row"] * self.w + live["col"]]
            if hit.any():
                hi, hc, hr = live["idx"][hit], live["col"][hit], live["row"][hit]
                ranges[hi] = self._entry(hi, hc, hr)
                cells[hi, 0] = hc
                cells[hi, 1] = hr
            # Hit rays advance too (harmlessly) so that one compaction per step drops all.
            keep = self._advance(live, clr_flat) & ~hit
            if not keep.all():
                live = {k: v[keep] for k, v in live.items()}
        raise RuntimeError("ray traversal did not terminate (internal error)")

    def _advance(self, s, clr_flat):
        """One DDA step (or one clearance jump) for every live ray, in place; returns alive."""
        col, row = s["col"], s["row"]
        tx = (col - s["px"]) * s["ix"] + s["fx"]
        ty = (row - s["py"]) * s["iy"] + s["fy"]
        t_next = np.minimum(tx, ty)
        col += s["sx"] * (tx <= ty)
        row += s["sy"] * (ty <= tx)
        inside = (col >= 0) & (col < self.w) & (row >= 0) & (row < self.h)
        if clr_flat is not None:
            jump = np.zeros(col.size)
            jump[inside] = clr_flat[row[inside] * self.w + col[inside]]
            far = np.flatnonzero(jump >= _MIN_JUMP_CELLS + np.sqrt(2.0) + _JUMP_MARGIN)
            if far.size:
                # The entry point of the new cell lies on its closed box; jump from there.
                t_new = t_next[far] + (jump[far] - np.sqrt(2.0) - _JUMP_MARGIN)
                col[far] = np.floor(s["x0"][far] + t_new * s["dx"][far]).astype(np.int64)
                row[far] = np.floor(s["y0"][far] + t_new * s["dy"][far]).astype(np.int64)
                t_next[far] = t_new
                inside = (col >= 0) & (col < self.w) & (row >= 0) & (row < self.h)
        return (t_next <= self.t_max) & inside
