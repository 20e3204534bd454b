"""Perturbed worlds: a map changed the way a real building differs from its drawing.

``perturb_world(grid, params, rng, keep_clear)`` returns a new ``MaterialMap`` (the input is
never modified) and a ``PerturbSummary`` of what changed, in this order:

1. Doors: a door is an 8-connected piece of a door material (name containing one of
   ``door_keywords``) shaped like a door (at most ``door_max_length_m`` long and
   ``door_max_width_m`` thick along its principal axes). Each is opened (its cells become free)
   with probability ``door_toggle_p``. Door-material pieces of another shape (a desk painted in
   the door colour) count as furniture.
2. Walls: the cells of each wall material are cut into straight segments
   (``_segments.wall_segments``). ``round(mislabel_fraction * segments)`` whole segments are
   relabelled to another map material that has a spectrum; every segment is shifted by
   ``wall_offset_m`` (rounded to cells, random sign) along its normal; it covers free cells and
   vacated wall cells, never another obstacle (which stays as it is). A vacated cell that touches
   another obstacle stays, so a shifted wall never opens a hole at a junction. A segment that
   would leave the map or come near a keep-clear pose stays where it is (counted as blocked).
3. Furniture: 8-connected pieces of the other materials that touch no wall or door, up to
   ``furniture_max_size_m`` long, each moved by a random whole-cell offset of at most
   ``move_furniture_m`` onto free cells only (``furniture_attempts`` tries, else skipped).
4. New objects: ``add_obstacles`` boxes or cylinders (``obstacle_size_m``) of material
   ``obstacle_material`` (``unknown``: a foreign spectrum, ``random``: a random map material with
   a spectrum, or a map material's name), in free space at least ``obstacle_clearance_m`` from
   every obstacle, so corridors stay passable.

Nothing that adds an obstacle cell lands within ``keep_clear_m`` of a keep-clear pose.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.world import _segments
from raspectloc_common.world._folder import UNKNOWN, with_unknown

__all__ = ["PerturbParams", "PerturbSummary", "perturb_world"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PerturbParams:
    """What to change in a map to make a world (see the module docstring)."""

    mislabel_fraction: float = 0.0
    """Fraction of wall segments relabelled to another material with a spectrum (0..1)."""
    door_toggle_p: float = 0.0
    """Probability that each (closed) door is opened (0..1)."""
    move_furniture_m: float = 0.0
    """Largest furniture displacement [m] (0: furniture stays)."""
    add_obstacles: int = 0
    """Number of new objects to place."""
    wall_offset_m: float = 0.0
    """Shift of every wall segment along its normal [m], rounded to cells, random sign."""
    wall_materials: tuple[str, ...] = ("wall",)
    """Names of wall materials; when none is in the map, its most common material is the wall."""
    segment_length_m: float = 2.0
    """Longest wall segment [m]; longer straight runs are cut into equal pieces."""
    door_keywords: tuple[str, ...] = ("door",)
    """A material whose name contains one of these (case-insensitive) is a door material."""
    door_max_length_m: float = 2.5
    """Longest door-material piece counted as a door [m]."""
    door_max_width_m: float = 0.5
    """Thickest door-material piece counted as a door [m]."""
    furniture_max_size_m: float = 3.0
    """Longest piece counted as movable furniture [m]."""
    furniture_attempts: int = 50
    """Offsets tried per furniture piece before it is skipped."""
    obstacle_material: str = UNKNOWN
    """Material of new objects: 'unknown', 'random' or a map material's name."""
    obstacle_size_m: tuple[float, float] = (0.2, 0.6)
    """Smallest and largest new object (box side or cylinder diameter) [m]."""
    obstacle_shapes: tuple[str, ...] = ("box", "cylinder")
    """Shapes of new objects (box, cylinder)."""
    obstacle_clearance_m: float = 0.6
    """Least distance from a new object to any other obstacle [m]."""
    obstacle_attempts: int = 200
    """Placement tries per new object before it is skipped."""
    keep_clear_m: float = 0.3
    """Least distance from a keep-clear pose to any added or moved obstacle cell [m]."""

    def __post_init__(self) -> None:
        for name in ("mislabel_fraction", "door_toggle_p"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name}: must be in 0..1, got {v!r}")
        for name in ("move_furniture_m", "wall_offset_m", "obstacle_clearance_m", "keep_clear_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v!r}")
        for name in ("segment_length_m", "door_max_length_m", "door_max_width_m",
                     "furniture_max_size_m"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}: must be finite and > 0, got {v!r}")
        for name in ("add_obstacles", "furniture_attempts", "obstacle_attempts"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < (0 if name == "add_obstacles" else 1):
                low = 0 if name == "add_obstacles" else 1
                raise ValueError(f"{name}: must be an integer >= {low}, got {v!r}")
        lo, hi = self.obstacle_size_m
        if not (0 < lo <= hi and math.isfinite(hi)):
            raise ValueError(f"obstacle_size_m: need 0 < min <= max, got {self.obstacle_size_m!r}")
        bad = sorted(set(self.obstacle_shapes) - {"box", "cylinder"})
        if not self.obstacle_shapes or bad:
            raise ValueError(f"obstacle_shapes: choose from box, cylinder; got {self.obstacle_shapes!r}")
        for name in ("wall_materials", "door_keywords"):
            v = getattr(self, name)
            if isinstance(v, str) or not all(isinstance(s, str) and s for s in v):
                raise ValueError(f"{name}: must be a tuple of non-empty names, got {v!r}")
        if not self.wall_materials:
            raise ValueError("wall_materials: must name at least one material")


@dataclass(frozen=True)
class PerturbSummary:
    """Counts of what ``perturb_world`` changed."""

    wall_materials: tuple[str, ...]
    """Materials treated as walls."""
    segments_total: int
    """Wall segments found."""
    segments_mislabelled: int
    """Wall segments relabelled."""
    cells_mislabelled: int
    """Cells of the relabelled segments."""
    doors_found: int
    """Door-shaped pieces of door materials."""
    doors_opened: int
    """Doors opened (cells made free)."""
    door_cells_opened: int
    """Cells freed by opening doors."""
    furniture_found: int
    """Movable furniture pieces."""
    furniture_moved: int
    """Pieces moved."""
    furniture_skipped: int
    """Pieces left in place for lack of free space."""
    obstacles_added: int
    """New objects placed."""
    obstacles_skipped: int
    """New objects that found no place."""
    wall_segments_offset: int
    """Wall segments shifted along their normal."""
    wall_segments_blocked: int
    """Segments not shifted (would leave the map or come near a keep-clear pose)."""

    def as_dict(self) -> dict:
        """Plain-data form (for world.yaml and --json)."""
        d = asdict(self)
        d["wall_materials"] = list(self.wall_materials)
        return d


def perturb_world(
    grid: MaterialMap,
    params: PerturbParams,
    rng: np.random.Generator,
    keep_clear: NDArray | None = None,
) -> tuple[MaterialMap, PerturbSummary]:
    """A world made from ``grid`` by ``params`` (see the module docstring).

    keep_clear : (N, 2) or (N, 3) poses [m] (x, y used) that must stay free with
    ``params.keep_clear_m`` around them (for example the tours the simulator drives).
    rng : numpy Generator; the same seed gives the same world.
    """
    kc = _keep_clear_distance(grid, keep_clear)
    if params.keep_clear_m > 0 and np.isfinite(kc).any():
        forbidden = kc < params.keep_clear_m
    else:
        forbidden = np.zeros(kc.shape, dtype=bool)
    lid = np.array(grid.legend_id, dtype=np.int32)
    extra = np.asarray(grid.occupied) & (lid < 0)
    names = [m.name for m in grid.materials]
    walls = _wall_ids(grid, params)
    door_ids = [i for i, n in enumerate(names)
                if any(k.lower() in n.lower() for k in params.door_keywords) and i not in walls]  # fmt: skip
    doors = _open_doors(grid, lid, door_ids, params, rng)
    seg = _perturb_walls(grid, lid, walls, forbidden, params, rng)
    door_cells = np.zeros(lid.shape, dtype=bool)
    for rows, cols in doors["pieces"]:
        door_cells[rows, cols] = True
    furn = _move_furniture(grid, lid, extra, walls, door_cells, forbidden, params, rng)
    materials, spectra, spec_names = list(grid.materials), grid.spectra, list(grid.spectrum_names)
    added = skipped = 0
    if params.add_obstacles > 0:
        choices = _obstacle_choices(grid, params)
        if params.obstacle_material == UNKNOWN:
            materials, spectra, spec_names, unk = with_unknown(grid, lid)
            choices = [unk]
        added, skipped = _add_obstacles(grid, lid, extra, kc, choices, params, rng)
    world = MaterialMap(
        grid.resolution, grid.origin, lid, materials, spectra, spec_names, grid.axis,
        occupied=extra, unknown=grid.unknown, thresholds=grid.thresholds,
    )  # fmt: skip
    summary = PerturbSummary(
        wall_materials=tuple(names[i] for i in walls),
        segments_total=seg["total"], segments_mislabelled=seg["mislabelled"],
        cells_mislabelled=seg["cells"], doors_found=len(doors["pieces"]),
        doors_opened=doors["opened"], door_cells_opened=doors["cells"],
        furniture_found=furn[0], furniture_moved=furn[1], furniture_skipped=furn[2],
        obstacles_added=added, obstacles_skipped=skipped,
        wall_segments_offset=seg["offset"], wall_segments_blocked=seg["blocked"],
    )  # fmt: skip
    return world, summary


def _keep_clear_distance(grid: MaterialMap, keep_clear: NDArray | None) -> NDArray:
    """(H, W) [m]: distance from each cell centre to the nearest keep-clear pose's cell."""
    shape = (grid.height, grid.width)
    if keep_clear is None:
        return np.full(shape, np.inf)
    xy = np.asarray(keep_clear, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] not in (2, 3) or not np.all(np.isfinite(xy)):
        raise ValueError(f"keep_clear: expected finite (N, 2) or (N, 3) poses, got shape {xy.shape}")
    cells = grid.world_to_cell(xy[:, :2]) if len(xy) else np.zeros((0, 2), np.int64)
    cells = cells[grid.in_bounds(cells)] if len(cells) else cells
    if len(cells) == 0:
        return np.full(shape, np.inf)
    mask = np.ones(shape, dtype=bool)
    mask[cells[:, 1], cells[:, 0]] = False
    return distance_transform_edt(mask) * grid.resolution


def _wall_ids(grid: MaterialMap, params: PerturbParams) -> list[int]:
    ids = [i for i, m in enumerate(grid.materials) if m.name in params.wall_materials]
    if ids:
        return ids
    counts = grid.cell_counts()
    if counts.size == 0 or counts.max() == 0:
        return []
    best = int(np.argmax(counts))
    log.info("no material named %s: the most common, %r, is the wall",
             ", ".join(params.wall_materials), grid.materials[best].name)  # fmt: skip
    return [best]


def _open_doors(grid: MaterialMap, lid: NDArray, door_ids: list[int], params: PerturbParams,
                rng: np.random.Generator) -> dict:  # fmt: skip
    """Find door-shaped pieces; open each with probability door_toggle_p (edits ``lid``)."""
    pieces = []
    mask = np.isin(grid.legend_id, door_ids) if door_ids else np.zeros(lid.shape, bool)
    for rows, cols in _segments.components(mask):
        length, width = _segments.principal_extents(rows, cols, grid.resolution)
        if length <= params.door_max_length_m + 1e-9 and width <= params.door_max_width_m + 1e-9:
            pieces.append((rows, cols))
    opened = cells = 0
    for rows, cols in pieces:
        if rng.random() < params.door_toggle_p:
            lid[rows, cols] = -1
            opened += 1
            cells += len(rows)
    return {"pieces": pieces, "opened": opened, "cells": cells}


def _perturb_walls(grid: MaterialMap, lid: NDArray, walls: list[int], forbidden: NDArray,
                   params: PerturbParams, rng: np.random.Generator) -> dict:  # fmt: skip
    """Relabel and shift wall segments (edits ``lid``); returns the counts."""
    segs: list[_segments.Segment] = []
    for k in walls:
        segs += _segments.wall_segments(grid.legend_id == k, k, grid.resolution,
                                        params.segment_length_m)  # fmt: skip
    n = len(segs)
    final = [s.legend for s in segs]
    n_mis = int(round(params.mislabel_fraction * n))
    cells_mis = 0
    if n_mis:
        targets = [i for i, m in enumerate(grid.materials) if m.spectrum is not None]
        for i in sorted(rng.choice(n, size=n_mis, replace=False).tolist()):
            options = [t for t in targets if t != segs[i].legend]
            if not options:
                raise ValueError(
                    f"mislabel_fraction: the map has no other material with a spectrum than "
                    f"{grid.materials[segs[i].legend].name!r}"
                )
            final[i] = options[int(rng.integers(len(options)))]
            cells_mis += len(segs[i].rows)
    k = int(round(params.wall_offset_m / grid.resolution))
    signs = rng.choice(np.array([-1, 1]), size=n) if n and k else np.zeros(n, dtype=int)
    seg_id = np.full(lid.shape, -1, dtype=np.int64)
    for i, s in enumerate(segs):
        seg_id[s.rows, s.cols] = i
    wall_orig = seg_id >= 0
    open_ = np.asarray(grid.free) | wall_orig  # a shifted wall covers these; other obstacles stay
    h, w = lid.shape
    shifts: dict[int, tuple[NDArray, NDArray]] = {}
    blocked = 0
    for i, s in enumerate(segs):
        if not k:
            break
        dr, dc = (int(signs[i]) * k, 0) if s.horizontal else (0, int(signs[i]) * k)
        r, c = s.rows + dr, s.cols + dc
        ok = (r.min() >= 0) and (c.min() >= 0) and (r.max() < h) and (c.max() < w)
        if ok:
            ok = not bool(np.any(forbidden[r, c]))
        if ok:
            shifts[i] = (r, c)
        else:
            blocked += 1
    occ = np.asarray(grid.occupied)
    kept = np.zeros(lid.shape, dtype=bool)
    for i in shifts:  # vacate, except cells that hold the wall to another obstacle
        s = segs[i]
        keep = _segments.touches_other(s.rows, s.cols, occ, seg_id, i)
        kept[s.rows[keep], s.cols[keep]] = True
        lid[s.rows[~keep], s.cols[~keep]] = -1
    for i, s in enumerate(segs):
        if i not in shifts:
            lid[s.rows, s.cols] = final[i]
        else:
            sel = kept[s.rows, s.cols]
            lid[s.rows[sel], s.cols[sel]] = final[i]
    for i, (r, c) in shifts.items():
        put = (open_[r, c] & (lid[r, c] < 0)) | (seg_id[r, c] == i)
        lid[r[put], c[put]] = final[i]
    return {"total": n, "mislabelled": n_mis, "cells": cells_mis, "offset": len(shifts),
            "blocked": blocked}  # fmt: skip


def _move_furniture(grid: MaterialMap, lid: NDArray, extra: NDArray, walls: list[int],
                    door_cells: NDArray, forbidden: NDArray, params: PerturbParams,
                    rng: np.random.Generator) -> tuple[int, int, int]:  # fmt: skip
    """Move furniture pieces (edits ``lid``); returns (found, moved, skipped)."""
    orig = grid.legend_id
    structure = np.isin(orig, walls) | door_cells
    mask = (orig >= 0) & ~structure
    pieces = []
    for rows, cols in _segments.components(mask):
        length, _ = _segments.principal_extents(rows, cols, grid.resolution)
        if length > params.furniture_max_size_m + 1e-9:
            continue
        if _segments.touches(rows, cols, structure | extra):
            continue
        pieces.append((rows, cols))
    kmax = int(math.floor(params.move_furniture_m / grid.resolution + 1e-9))
    if not pieces or params.move_furniture_m == 0:
        return len(pieces), 0, 0
    if kmax == 0:  # less than a cell: nowhere to go
        return len(pieces), 0, len(pieces)
    d = np.arange(-kmax, kmax + 1)
    dr, dc = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
    r2 = dr**2 + dc**2
    sel = (r2 > 0) & (r2 <= (params.move_furniture_m / grid.resolution) ** 2 + 1e-9)
    offsets = np.column_stack([dr[sel], dc[sel]])
    h, w = lid.shape
    moved = skipped = 0
    unknown = np.asarray(grid.unknown)
    for rows, cols in pieces:
        labels = lid[rows, cols].copy()
        lid[rows, cols] = -1
        free = (lid < 0) & ~extra & ~unknown & ~forbidden
        done = False
        for j in rng.permutation(len(offsets))[: params.furniture_attempts]:
            r, c = rows + offsets[j, 0], cols + offsets[j, 1]
            if r.min() < 0 or c.min() < 0 or r.max() >= h or c.max() >= w:
                continue
            if np.all(free[r, c]):
                lid[r, c] = labels
                done = True
                break
        if done:
            moved += 1
        else:
            lid[rows, cols] = labels
            skipped += 1
    return len(pieces), moved, skipped


def _obstacle_choices(grid: MaterialMap, params: PerturbParams) -> list[int]:
    names = [m.name for m in grid.materials]
    if params.obstacle_material == UNKNOWN:
        return []
    if params.obstacle_material == "random":
        out = [i for i, m in enumerate(grid.materials) if m.spectrum is not None]
        if not out:
            raise ValueError("obstacle_material: 'random' but the map has no material with a spectrum")
        return out
    if params.obstacle_material not in names:
        raise ValueError(
            f"obstacle_material: {params.obstacle_material!r} is not 'unknown', 'random' or a "
            f"material of the map ({', '.join(names)})"
        )
    return [names.index(params.obstacle_material)]


def _add_obstacles(grid: MaterialMap, lid: NDArray, extra: NDArray, kc: NDArray,
                   choices: list[int], params: PerturbParams,
                   rng: np.random.Generator) -> tuple[int, int]:  # fmt: skip
    """Place new objects (edits ``lid``); returns (added, skipped)."""
    res = grid.resolution
    unknown = np.asarray(grid.unknown)
    lo, hi = params.obstacle_size_m
    added = skipped = 0
    for _ in range(params.add_obstacles):
        occupied = (lid >= 0) | extra
        dist = distance_transform_edt(~occupied) * res if occupied.any() else np.full(lid.shape, np.inf)
        ok = ~occupied & ~unknown & (dist >= params.obstacle_clearance_m + 0.5 * lo)
        ok &= kc >= params.keep_clear_m + 0.5 * lo
        cand = np.argwhere(ok)
        placed = False
        for _ in range(params.obstacle_attempts if len(cand) else 0):
            row, col = cand[rng.integers(len(cand))]
            shape = params.obstacle_shapes[int(rng.integers(len(params.obstacle_shapes)))]
            size = float(rng.uniform(lo, hi))
            yaw = float(rng.uniform(-math.pi, math.pi)) if shape == "box" else 0.0
            centre = grid.cell_to_world(np.array([[col, row]]))[0]
            fp = _segments.footprint(centre, shape, size, yaw, res, grid.origin[:2], lid.shape)
            if fp is None:
                continue
            r, c = fp
            if np.min(dist[r, c]) < params.obstacle_clearance_m or np.min(kc[r, c]) < params.keep_clear_m:
                continue
            if np.any(occupied[r, c] | unknown[r, c]):
                continue
            lid[r, c] = choices[int(rng.integers(len(choices)))]
            placed = True
            break
        added += placed
        skipped += not placed
    if skipped:
        log.warning("placed %d of %d new objects (no free space left)", added, params.add_obstacles)
    return added, skipped
