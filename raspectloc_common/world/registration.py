"""Rigid 2-D registration of a world's obstacles to a map's (world -> map transform).

``register(points, grid, params)`` finds (x, y, yaw) such that ``p_map = R(yaw) p_world + (x,
y)`` puts the world's obstacle points ``points`` (N, 2) [m] (for example the occupied cell
centres of a rasterised slice) on the map's obstacles: it minimises the mean of the distance
from each transformed point to the map's nearest obstacle cell (``grid.distance_to_obstacle``,
an exact Euclidean distance transform, read with bilinear interpolation by
``scipy.ndimage.map_coordinates``), truncated at ``truncate_m`` so obstacles that exist only in
the world count as a constant, points outside the map count as ``truncate_m``. The search is a
coarse grid over +-``search_m`` and +-``search_deg`` (rotation about the points' centroid, so
yaw and shift are nearly independent) on a subsample with nearest-cell look-ups, then
Nelder-Mead (``scipy.optimize.minimize``) from the best grid cells on up to ``max_points``
points. The result carries the residuals (mean and median distance [m] of the points inside
the map) before (identity) and after. A world that does not overlap the map (fewer than
``min_inside`` of the points inside the map, or a median residual above ``max_median_cells``
cells after the best transform) raises ``MapError`` saying so.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.ndimage import map_coordinates
from scipy.optimize import minimize

from raspectloc_common.errors import MapError
from raspectloc_common.material_map import MaterialMap

__all__ = ["Registration", "RegistrationParams", "apply_transform", "register"]


@dataclass(frozen=True)
class RegistrationParams:
    """Search range, robust cost and acceptance of ``register``."""

    search_m: float = 1.5
    """Half-width of the translation search in x and y [m]."""
    search_deg: float = 3.0
    """Half-width of the yaw search [deg]."""
    step_m: float = 0.1
    """Coarse grid step in x and y [m]."""
    step_deg: float = 1.0
    """Coarse grid step in yaw [deg]."""
    truncate_m: float = 0.5
    """Distances above this count as this (robust cost) [m]."""
    max_points: int = 10000
    """Points used by the refinement (a seeded subsample beyond this)."""
    coarse_points: int = 1000
    """Points used by the coarse grid search."""
    min_inside: float = 0.2
    """Least fraction of points inside the map after the transform, else ``MapError``."""
    max_median_cells: float = 4.0
    """Largest accepted median residual after the transform [cells], else ``MapError``."""

    def __post_init__(self) -> None:
        for name in ("search_m", "search_deg", "truncate_m", "max_median_cells"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v}")
        for name in ("step_m", "step_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v}")
        if self.truncate_m <= 0:
            raise ValueError(f"truncate_m: must be > 0, got {self.truncate_m}")
        for name in ("max_points", "coarse_points"):
            if int(getattr(self, name)) < 10:
                raise ValueError(f"{name}: must be >= 10, got {getattr(self, name)}")
        if not 0 <= self.min_inside <= 1:
            raise ValueError(f"min_inside: must be in [0, 1], got {self.min_inside}")


@dataclass(frozen=True)
class Registration:
    """World -> map transform and its residuals."""

    x: float
    """Translation x [m] (p_map = R(yaw) p_world + (x, y))."""
    y: float
    """Translation y [m]."""
    yaw: float
    """Rotation [rad]."""
    mean_before: float
    """Mean distance of the in-map points to the map's obstacles, identity transform [m]."""
    median_before: float
    """Median of the same [m]."""
    mean_after: float
    """Mean distance after the transform [m]."""
    median_after: float
    """Median distance after the transform [m]."""
    inside_before: float
    """Fraction of points inside the map, identity transform."""
    inside_after: float
    """Fraction of points inside the map after the transform."""
    points: int
    """Number of world obstacle points registered."""

    def to_dict(self) -> dict[str, float]:
        """Plain-data copy (world.yaml)."""
        return {k: (int(v) if k == "points" else float(v)) for k, v in asdict(self).items()}


def apply_transform(xy: np.ndarray, transform: tuple[float, float, float]) -> np.ndarray:
    """(N, 2) points -> R(yaw) xy + (x, y); ``transform`` = (x, y, yaw) [m, m, rad]."""
    x, y, yaw = (float(v) for v in transform)
    c, s = np.cos(yaw), np.sin(yaw)
    xy = np.asarray(xy, dtype=np.float64)
    return np.column_stack([c * xy[:, 0] - s * xy[:, 1] + x, s * xy[:, 0] + c * xy[:, 1] + y])


def register(
    points: np.ndarray, grid: MaterialMap, params: RegistrationParams | None = None, seed: int = 0
) -> Registration:
    """Best world -> map transform of ``points`` (N, 2) [m] onto ``grid``'s obstacles."""
    params = params or RegistrationParams()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3 or not np.all(np.isfinite(pts)):
        raise ValueError(f"points: expected (N >= 3, 2) finite points, got shape {pts.shape}")
    if not grid.occupied.any():
        raise MapError(f"{grid.source or 'map'}: has no obstacle cells to register the world to")
    rng = np.random.default_rng(seed)
    field = np.array(grid.distance_to_obstacle())
    centre = pts.mean(axis=0)
    fine = pts[rng.choice(len(pts), params.max_points, replace=False)] if len(pts) > params.max_points else pts
    coarse = fine[rng.choice(len(fine), min(params.coarse_points, len(fine)), replace=False)]
    best = _grid_search(coarse, centre, field, grid, params)
    trunc = params.truncate_m

    def cost(v: np.ndarray, sample: np.ndarray) -> float:
        d, inside = _distances(_move(sample, centre, v), field, grid)
        return float(np.where(inside, np.minimum(d, trunc), trunc).mean())

    step = np.array([params.step_m, params.step_m, np.radians(params.step_deg)])

    def polish(v0: np.ndarray, sample: np.ndarray, scale: float):
        simplex = np.vstack([v0, v0 + np.diag(step * scale)])
        return minimize(cost, v0, args=(sample,), method="Nelder-Mead",
                        options={"initial_simplex": simplex, "xatol": 1e-4, "fatol": 1e-7})  # fmt: skip

    # the grid's best cells polished on the coarse sample, the best of them on the fine one
    v = min((polish(v0, coarse, 1.0) for v0 in best), key=lambda r: r.fun).x
    v = polish(v, fine, 0.25).x
    yaw = float(v[2])
    c, s = np.cos(yaw), np.sin(yaw)
    rot_c = np.array([c * centre[0] - s * centre[1], s * centre[0] + c * centre[1]])
    tx, ty = centre + v[:2] - rot_c
    before = _stats(pts, field, grid)
    after = _stats(apply_transform(pts, (tx, ty, yaw)), field, grid)
    reg = Registration(float(tx), float(ty), yaw, *before[:2], *after[:2], before[2], after[2], len(pts))
    _accept(reg, grid, params)
    return reg


def _accept(reg: Registration, grid: MaterialMap, params: RegistrationParams) -> None:
    where = grid.source or "map"
    if reg.inside_after < params.min_inside:
        raise MapError(
            f"{where}: the world does not overlap the map: after the best transform (x={reg.x:.2f} m, "
            f"y={reg.y:.2f} m, yaw={np.degrees(reg.yaw):.2f} deg) only {100 * reg.inside_after:.1f} % of "
            f"the world's {reg.points} obstacle points fall inside the map (need {100 * params.min_inside:.0f} %)"
        )
    limit = params.max_median_cells * grid.resolution
    if not reg.median_after <= limit:
        raise MapError(
            f"{where}: the world does not match the map: after the best transform (x={reg.x:.2f} m, "
            f"y={reg.y:.2f} m, yaw={np.degrees(reg.yaw):.2f} deg) the median distance from the world's "
            f"obstacles to the map's is {reg.median_after:.3f} m (limit {limit:.3f} m = "
            f"{params.max_median_cells:g} cells)"
        )


def _move(pts: np.ndarray, centre: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``pts`` by v[2] about ``centre``, then shift by v[:2]."""
    c, s = np.cos(v[2]), np.sin(v[2])
    q = pts - centre
    return np.column_stack([c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1]]) + centre + v[:2]


def _distances(xy: np.ndarray, field: np.ndarray, grid: MaterialMap) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear distance-field value at ``xy`` and whether each point lies inside the map."""
    u = (xy - np.asarray(grid.origin[:2])) / grid.resolution - 0.5  # cell-centre coordinates
    inside = (u[:, 0] >= -0.5) & (u[:, 0] < grid.width - 0.5) & (u[:, 1] >= -0.5) & (u[:, 1] < grid.height - 0.5)
    d = map_coordinates(field, [u[:, 1], u[:, 0]], order=1, mode="nearest")
    return d, inside


def _stats(xy: np.ndarray, field: np.ndarray, grid: MaterialMap) -> tuple[float, float, float]:
    d, inside = _distances(xy, field, grid)
    if not inside.any():
        return float("nan"), float("nan"), 0.0
    return float(d[inside].mean()), float(np.median(d[inside])), float(inside.mean())


def _grid_search(
    pts: np.ndarray, centre: np.ndarray, field: np.ndarray, grid: MaterialMap, params: RegistrationParams
) -> list[np.ndarray]:
    """The three best (dx, dy, dyaw) of the coarse grid (nearest-cell look-ups)."""
    shifts = np.arange(-params.search_m, params.search_m + 1e-9, params.step_m)
    yaws = np.radians(np.arange(-params.search_deg, params.search_deg + 1e-9, params.step_deg))
    dx, dy = np.meshgrid(shifts, shifts, indexing="ij")
    dxy = np.column_stack([dx.ravel(), dy.ravel()])  # (S, 2)
    trunc = params.truncate_m
    padded = np.pad(np.minimum(field, trunc), 1, constant_values=trunc)
    scores = np.empty((len(yaws), len(dxy)))
    origin = np.asarray(grid.origin[:2])
    for i, yaw in enumerate(yaws):
        q = _move(pts, centre, np.array([0.0, 0.0, yaw]))
        cells = np.floor((q[None, :, :] + dxy[:, None, :] - origin) / grid.resolution).astype(np.int64) + 1
        col = np.clip(cells[..., 0], 0, grid.width + 1)
        row = np.clip(cells[..., 1], 0, grid.height + 1)
        scores[i] = padded[row, col].mean(axis=1)
    order = np.argsort(scores, axis=None)[:3]
    out = []
    for k in order:
        i, j = np.unravel_index(k, scores.shape)
        out.append(np.array([dxy[j, 0], dxy[j, 1], yaws[i]]))
    return out
