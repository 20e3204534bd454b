"""Unmapped clutter: obstacles the simulator sees but the localiser's map lacks.

``place_clutter`` puts boxes (squares at a random yaw) and cylinders into free space, away
from the truth path but within sight of it, and returns a copy of the map with them as
obstacles. Each carries one of a few synthetic spectra built from a small table of Raman peaks
of materials that are not in the map's library (common polymers, cellulose, sulfur, rutile);
a table entry too similar to any library spectrum (cosine of the high-passed spectra above
``max_similarity``) is dropped, so clutter never impersonates a mapped material. The peak
positions are approximate literature values; only their being distinct matters here.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.spectra import SpectralAxis

__all__ = [
    "CLUTTER_PEAKS",
    "ClutterObstacle",
    "ClutterParams",
    "ClutterResult",
    "clutter_spectra",
    "place_clutter",
]

log = logging.getLogger(__name__)

# name -> ((Raman shift [cm^-1], relative height), ...)
CLUTTER_PEAKS: dict[str, tuple[tuple[float, float], ...]] = {
    "polystyrene": ((620, 0.3), (1001, 1.0), (1031, 0.3), (1155, 0.15), (1583, 0.1), (1602, 0.35)),
    "ptfe": ((292, 0.5), (386, 0.5), (576, 0.2), (733, 1.0), (1216, 0.4), (1300, 0.5), (1380, 0.3)),
    "pet": ((632, 0.2), (858, 0.3), (1096, 0.3), (1286, 0.5), (1615, 1.0), (1726, 0.7)),
    "polyethylene": ((1062, 0.6), (1129, 0.6), (1295, 1.0), (1440, 0.9)),
    "pvc": ((363, 0.2), (637, 1.0), (694, 0.9), (1100, 0.3), (1177, 0.2), (1334, 0.4)),
    "pmma": ((364, 0.3), (484, 0.2), (601, 0.4), (812, 1.0), (970, 0.3), (1452, 0.6)),
    "cellulose": ((380, 0.4), (437, 0.3), (520, 0.2), (1095, 1.0), (1120, 0.8), (1378, 0.4)),
    "sulfur": ((153, 0.9), (219, 1.0), (473, 0.7)),
    "rutile": ((143, 0.3), (447, 1.0), (612, 0.9)),
    "nylon": ((930, 0.3), (1063, 0.3), (1128, 0.3), (1236, 0.3), (1296, 0.5), (1440, 1.0)),
}
_PEAK_FWHM_CM = 12.0  # typical Raman band width of a solid
# The truth distance field runs between cell centres; a truth point and an obstacle cell each
# reach res / sqrt(2) beyond their centres, so the clearance gets sqrt(2) cells of slack.
_CELL_SLACK = math.sqrt(2.0)


@dataclass(frozen=True)
class ClutterParams:
    """How many unmapped obstacles to place, and where they may go."""

    count: int = 0
    """Number of obstacles to place (0: no clutter)."""
    min_size_m: float = 0.2
    """Smallest obstacle extent (box side or cylinder diameter) [m]."""
    max_size_m: float = 0.6
    """Largest obstacle extent [m]."""
    clearance_m: float = 0.6
    """Minimum distance from every truth pose to any part of an obstacle [m]."""
    max_distance_m: float = 5.0
    """Obstacle centres lie at most this far from the truth path, where the probe sees them [m]."""
    spacing_m: float = 0.2
    """Minimum gap between two clutter obstacles [m]."""
    shapes: tuple[str, ...] = ("box", "cylinder")
    """Shapes to draw from (box, cylinder)."""
    max_similarity: float = 0.8
    """Clutter spectra at least this similar to a library spectrum are not used."""
    attempts_per_obstacle: int = 200
    """Placement tries per obstacle before giving up on it."""

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ValueError(f"count must be >= 0, got {self.count}")
        if not (0 < self.min_size_m <= self.max_size_m and math.isfinite(self.max_size_m)):
            raise ValueError(
                f"min_size_m, max_size_m must satisfy 0 < min <= max, got "
                f"{self.min_size_m!r}, {self.max_size_m!r}"
            )
        if not (math.isfinite(self.max_distance_m) and self.max_distance_m > self.clearance_m):
            raise ValueError(
                f"max_distance_m must be finite and > clearance_m ({self.clearance_m}), "
                f"got {self.max_distance_m!r}"
            )
        for name in ("clearance_m", "spacing_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        bad = sorted(set(self.shapes) - {"box", "cylinder"})
        if not self.shapes or bad:
            raise ValueError(
                f"shapes must be a non-empty list of box, cylinder; got {self.shapes!r}"
            )
        if not 0 < self.max_similarity <= 1:
            raise ValueError(f"max_similarity must be in (0, 1], got {self.max_similarity!r}")
        if self.attempts_per_obstacle < 1:
            raise ValueError(
                f"attempts_per_obstacle must be >= 1, got {self.attempts_per_obstacle}"
            )


@dataclass(frozen=True, eq=False)
class ClutterObstacle:
    """One placed obstacle: shape, centre (2,) [m], size [m] (side or diameter), yaw [rad],
    material name (in the world map's legend) and its cells (K, 2) (col, row)."""

    shape: str
    centre: NDArray[np.float64]
    size_m: float
    yaw: float
    material: str
    cells: NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class ClutterResult:
    """The world map (original + clutter) and the obstacles placed (possibly fewer than asked)."""

    world_map: MaterialMap
    obstacles: tuple[ClutterObstacle, ...]


def clutter_spectra(
    axis: SpectralAxis, library: ArrayLike, max_similarity: float = 0.8
) -> dict[str, NDArray[np.float64]]:
    """Synthetic spectra (name -> (n,) on ``axis``) of the table entries that are distinct from
    every row of ``library`` (M, n) and have at least two peaks on the axis. Peak heights are
    scaled so each spectrum's maximum is the median maximum of the library (1 if empty)."""
    lib = np.asarray(library, dtype=np.float64).reshape(-1, axis.n)
    scale = float(np.median(lib.max(axis=1))) if lib.size else 1.0
    scale = scale if scale > 0 else 1.0
    x = axis.wavenumbers
    sigma = _PEAK_FWHM_CM / (2.0 * math.sqrt(2.0 * math.log(2.0)))
    lib_hp = _unit_rows(_high_pass(lib)) if lib.size else np.zeros((1, axis.n))
    out: dict[str, NDArray[np.float64]] = {}
    for name, peaks in CLUTTER_PEAKS.items():
        inside = [(c, h) for c, h in peaks if axis.min <= c <= axis.max]
        if len(inside) < 2:
            continue
        s = sum(h * np.exp(-0.5 * ((x - c) / sigma) ** 2) for c, h in inside)
        s = s * (scale / s.max())
        sim = lib_hp @ _unit_rows(_high_pass(s[None, :]))[0]
        if np.max(sim) >= max_similarity:
            log.debug("clutter spectrum %s too similar to the library (%.2f)", name, np.max(sim))
            continue
        out[name] = s
    return out


def _high_pass(s: NDArray) -> NDArray:
    """Rows (K, n) minus a broad moving average, so broad baselines do not count as similar."""
    h = max(1, s.shape[1] // 32)
    padded = np.pad(s, ((0, 0), (h + 1, h)), mode="edge")
    c = np.cumsum(padded, axis=1)
    smooth = (c[:, 2 * h + 1 :] - c[:, : -2 * h - 1]) / (2 * h + 1)
    return s - smooth


def _unit_rows(a: NDArray) -> NDArray:
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    return np.divide(a, norm, out=np.zeros_like(a), where=norm > 0)


def place_clutter(
    world_map: MaterialMap, truth_xy: ArrayLike, params: ClutterParams, rng: np.random.Generator
) -> ClutterResult:
    """Place ``params.count`` obstacles (see the module docstring).

    world_map : the localiser's map (not modified). truth_xy : (N, 2) or (N, 3) truth poses
    [m] (only x, y are used). rng : numpy Generator. Obstacles that find no valid place after
    ``attempts_per_obstacle`` tries are skipped with a warning.
    """
    if params.count == 0:
        return ClutterResult(world_map, ())
    spectra = clutter_spectra(world_map.axis, world_map.spectra, params.max_similarity)
    if not spectra:
        raise ValueError("world_map: no clutter spectrum is distinct from the map's library")
    names = sorted(spectra)
    free = np.array(world_map.free)
    truth_clear = _distance_from_truth(world_map, truth_xy)
    margin = params.clearance_m + _CELL_SLACK * world_map.resolution
    near = truth_clear <= params.max_distance_m
    candidates = np.argwhere(free & near & (truth_clear >= margin + 0.5 * params.min_size_m))
    placed: list[ClutterObstacle] = []
    for _ in range(params.count):
        obstacle = _try_place(world_map, free, truth_clear, candidates, placed, names, params, rng)
        if obstacle is None:
            continue
        placed.append(obstacle)
        free[obstacle.cells[:, 1], obstacle.cells[:, 0]] = False
    if len(placed) < params.count:
        log.warning(
            "placed %d of %d clutter obstacles (no free space left)", len(placed), params.count
        )
    out = world_map
    for name in names:
        cells = [o.cells for o in placed if o.material == f"clutter:{name}"]
        if cells:
            out = out.with_obstacles(np.vstack(cells), f"clutter:{name}", spectra[name])
    return ClutterResult(out, tuple(placed))


def _distance_from_truth(world_map: MaterialMap, truth_xy: ArrayLike) -> NDArray:
    """(H, W) [m]: distance from each cell centre to the nearest truth position's cell."""
    from scipy.ndimage import distance_transform_edt

    xy = np.asarray(truth_xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] not in (2, 3) or xy.shape[0] == 0:
        raise ValueError(f"truth_xy must have shape (N, 2) or (N, 3), N >= 1, got {xy.shape}")
    cells = world_map.world_to_cell(xy[:, :2])
    cells = cells[world_map.in_bounds(cells)]
    mask = np.ones((world_map.height, world_map.width), dtype=bool)
    if cells.size == 0:
        return np.full(mask.shape, np.inf)
    mask[cells[:, 1], cells[:, 0]] = False
    return distance_transform_edt(mask) * world_map.resolution


def _try_place(
    world_map: MaterialMap,
    free: NDArray[np.bool_],
    truth_clear: NDArray[np.float64],
    candidates: NDArray[np.intp],
    placed: list[ClutterObstacle],
    names: list[str],
    params: ClutterParams,
    rng: np.random.Generator,
) -> ClutterObstacle | None:
    """One obstacle that fits (free cells, clear of the truth and of ``placed``), or None."""
    margin = params.clearance_m + _CELL_SLACK * world_map.resolution
    for _ in range(params.attempts_per_obstacle):
        if candidates.shape[0] == 0:
            return None
        row, col = candidates[rng.integers(candidates.shape[0])]
        shape = params.shapes[rng.integers(len(params.shapes))]
        size = float(rng.uniform(params.min_size_m, params.max_size_m))
        yaw = float(rng.uniform(-math.pi, math.pi)) if shape == "box" else 0.0
        material = f"clutter:{names[rng.integers(len(names))]}"
        centre = world_map.cell_to_world(np.array([[col, row]]))[0]
        cells = _footprint(world_map, centre, shape, size, yaw)
        if cells is None:
            continue
        if not np.all(free[cells[:, 1], cells[:, 0]]):
            continue
        if np.min(truth_clear[cells[:, 1], cells[:, 0]]) < margin:
            continue
        if any(
            np.linalg.norm(centre - o.centre) < 0.75 * (size + o.size_m) + params.spacing_m
            for o in placed
        ):
            continue  # 0.75 ~ half-diagonal of a square over its side, conservative
        return ClutterObstacle(shape, centre, size, yaw, material, cells)
    return None


def _footprint(
    world_map: MaterialMap, centre: NDArray, shape: str, size: float, yaw: float
) -> NDArray[np.int64] | None:
    """Cells (K, 2) whose centres lie inside the shape (at least the centre cell), or None if
    any lies outside the map."""
    res = world_map.resolution
    reach = 0.75 * size + res
    lo = world_map.world_to_cell((centre - reach)[None, :])[0]
    hi = world_map.world_to_cell((centre + reach)[None, :])[0]
    cols, rows = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    cells = np.column_stack([cols.ravel(), rows.ravel()])
    d = world_map.cell_to_world(cells) - centre
    if shape == "cylinder":
        inside = np.hypot(d[:, 0], d[:, 1]) <= 0.5 * size
    else:
        c, s = math.cos(yaw), math.sin(yaw)
        u, v = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        inside = (np.abs(u) <= 0.5 * size) & (np.abs(v) <= 0.5 * size)
    centre_cell = world_map.world_to_cell(centre[None, :])
    cells = np.unique(np.vstack([cells[inside], centre_cell]), axis=0)
    if not np.all(world_map.in_bounds(cells)):
        return None
    return cells.astype(np.int64)
