"""How a world differs from the map: cells, labels, and what a probe's rays would hit.

``diff_world(world, grid, tour_poses)`` compares on the map's grid (the world is sampled at the
map's cell centres, so the two may differ in resolution and extent): cells occupied only in the
world, only in the map, and occupied in both but with different material *names* (an occupied
cell without a legend entry is named ``OCCUPIED``), with a per-material breakdown. Given a tour,
it casts ``bearings`` rays around each of at most ``max_poses`` poses in both and reports the
first-hit agreement: the fraction of rays whose first hit has the same material name in both or
that hit nothing in both, overall and by the world's range (bands 0-1, 1-3, 3-6, 6-max m).
``render_diff`` draws the comparison as a PNG.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from raspectloc_common.material_map import MaterialMap

__all__ = ["DIFF_COLOURS", "OCCUPIED", "WorldDiff", "diff_world", "render_diff"]

OCCUPIED = "(occupied)"
BAND_EDGES_M = (0.0, 1.0, 3.0, 6.0, 12.0)
# Meaning -> RGB of ``render_diff``.
DIFF_COLOURS: dict[str, tuple[int, int, int]] = {
    "free in both": (255, 255, 255),
    "occupied in both, same material": (90, 90, 90),
    "world only": (220, 30, 30),
    "map only": (40, 90, 230),
    "mislabelled (both occupied, different material)": (250, 160, 0),
    "unknown in the map": (200, 200, 200),
    "tour": (0, 170, 0),
}


@dataclass(frozen=True)
class WorldDiff:
    """Cell counts on the map's grid and (with a tour) the first-hit agreement."""

    cells: int
    """Cells of the map's grid."""
    both: int
    """Occupied in both."""
    same: int
    """Occupied in both with the same material name."""
    world_only: int
    """Occupied in the world only (free, unknown or outside in the map counts as not occupied)."""
    map_only: int
    """Occupied in the map only."""
    mislabelled: int
    """Occupied in both with different material names."""
    by_material: dict = field(default_factory=dict)
    """name -> {map, world, same, map_only, world_only, relabelled_from, relabelled_to} cells."""
    rays: dict | None = None
    """First-hit agreement (None without a tour): poses, bearings, rays, agreement, same,
    neither, world_only, map_only, different (fractions of rays), bands."""

    def as_dict(self) -> dict:
        """Plain-data form (for --json)."""
        return {
            "cells": self.cells, "both": self.both, "same": self.same,
            "world_only": self.world_only, "map_only": self.map_only,
            "mislabelled": self.mislabelled, "by_material": self.by_material, "rays": self.rays,
        }  # fmt: skip


def _names(m: MaterialMap) -> list[str]:
    """Name of each legend index, plus ``OCCUPIED`` for index -1 (the last entry)."""
    return [mat.name for mat in m.materials] + [OCCUPIED]


def _on_map_grid(world: MaterialMap, grid: MaterialMap) -> tuple[NDArray, NDArray, NDArray]:
    """(map code, world code, name list): per map cell an index into the shared name list,
    -1 where not occupied; the world is sampled at the map's cell centres."""
    rows, cols = np.mgrid[0 : grid.height, 0 : grid.width]
    cells = np.column_stack([cols.ravel(), rows.ravel()])
    centres = grid.cell_to_world(cells)
    wc = world.world_to_cell(centres)
    inside = world.in_bounds(wc)
    w_occ = np.zeros(len(cells), dtype=bool)
    w_lid = np.full(len(cells), -1, dtype=np.int64)
    w_occ[inside] = world.occupied[wc[inside, 1], wc[inside, 0]]
    w_lid[inside] = world.legend_id[wc[inside, 1], wc[inside, 0]]
    names = sorted(set(_names(grid)) | set(_names(world)))
    index = {n: i for i, n in enumerate(names)}
    m_lut = np.array([index[n] for n in _names(grid)])
    w_lut = np.array([index[n] for n in _names(world)])
    m_code = np.where(grid.occupied.ravel(), m_lut[grid.legend_id.ravel()], -1)
    w_code = np.where(w_occ, w_lut[w_lid], -1)
    shape = (grid.height, grid.width)
    return m_code.reshape(shape), w_code.reshape(shape), np.array(names, dtype=object)


def _subsample(poses: NDArray, max_poses: int) -> NDArray:
    if len(poses) <= max_poses:
        return poses
    return poses[np.unique(np.linspace(0, len(poses) - 1, max_poses).round().astype(int))]


def _hit_names(m: MaterialMap, origins: NDArray, angles: NDArray, max_range: float):
    hits = m.cast_rays(origins, angles, max_range)
    names = np.array(_names(m), dtype=object)
    hit = hits.cell[:, 0] >= 0
    out = np.full(len(angles), None, dtype=object)
    out[hit] = names[hits.legend[hit]]
    return out, hits.range, hit


def first_hit_agreement(
    world: MaterialMap, grid: MaterialMap, poses: NDArray, bearings: int, max_range: float,
    max_poses: int = 500,
) -> dict:  # fmt: skip
    """Rays from ``poses`` (N, 3) [m, m, rad], ``bearings`` evenly around each (relative to the
    yaw), cast in both to ``max_range`` [m]; see the module docstring for the figures."""
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0 or not np.all(np.isfinite(p)):
        raise ValueError(f"tour_poses: expected finite (N, 3) poses, N >= 1, got shape {p.shape}")
    if int(bearings) != bearings or bearings < 1:
        raise ValueError(f"bearings: must be an integer >= 1, got {bearings!r}")
    if not (np.isfinite(max_range) and max_range > 0):
        raise ValueError(f"max_range: must be finite and > 0, got {max_range!r}")
    p = _subsample(p, max_poses)
    rel = 2.0 * np.pi * np.arange(int(bearings)) / int(bearings)
    angles = (p[:, 2:3] + rel[None, :]).ravel()
    origins = np.repeat(p[:, :2], int(bearings), axis=0)
    w_name, w_range, w_hit = _hit_names(world, origins, angles, max_range)
    m_name, _, m_hit = _hit_names(grid, origins, angles, max_range)
    same = w_hit & m_hit & (w_name == m_name)
    neither = ~w_hit & ~m_hit
    n = len(angles)
    edges = [e for e in BAND_EDGES_M[:-1] if e < max_range] + [float(max_range)]
    bands = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        last = hi == edges[-1]
        sel = w_hit & (w_range >= lo) & ((w_range <= hi) if last else (w_range < hi))
        k = int(sel.sum())
        bands.append({"band": f"{lo:g}-{hi:g} m", "rays": k,
                      "agreement": float(same[sel].mean()) if k else None})  # fmt: skip
    k = int((~w_hit).sum())
    bands.append({"band": "no hit", "rays": k,
                  "agreement": float(neither[~w_hit].mean()) if k else None})  # fmt: skip
    return {
        "poses": len(p), "bearings": int(bearings), "max_range": float(max_range), "rays": n,
        "agreement": float((same | neither).mean()), "same": float(same.mean()),
        "neither": float(neither.mean()), "world_only": float((w_hit & ~m_hit).mean()),
        "map_only": float((~w_hit & m_hit).mean()),
        "different": float((w_hit & m_hit & ~same).mean()), "bands": bands,
    }  # fmt: skip


def diff_world(
    world: MaterialMap,
    grid: MaterialMap,
    tour_poses: NDArray | None = None,
    bearings: int | None = None,
    max_range: float = 12.0,
    max_poses: int = 500,
) -> WorldDiff:
    """Compare ``world`` with ``grid`` (the map); see the module docstring.

    tour_poses : (N, 3) [m, m, rad] true poses, subsampled evenly to ``max_poses``.
    bearings : rays per pose (default 36, every 10 degrees). max_range : [m].
    """
    m_code, w_code, names = _on_map_grid(world, grid)
    m_occ, w_occ = m_code >= 0, w_code >= 0
    both = m_occ & w_occ
    same = both & (m_code == w_code)
    by_material: dict[str, dict[str, int]] = {}
    for i, name in enumerate(names):
        in_m, in_w = m_code == i, w_code == i
        if not (in_m.any() or in_w.any()):
            continue
        by_material[str(name)] = {
            "map": int(in_m.sum()), "world": int(in_w.sum()), "same": int((in_m & in_w).sum()),
            "map_only": int((in_m & ~w_occ).sum()), "world_only": int((in_w & ~m_occ).sum()),
            "relabelled_from": int((in_m & w_occ & ~in_w).sum()),
            "relabelled_to": int((in_w & m_occ & ~in_m).sum()),
        }  # fmt: skip
    rays = None
    if tour_poses is not None:
        rays = first_hit_agreement(world, grid, tour_poses, 36 if bearings is None else bearings,
                                   max_range, max_poses)  # fmt: skip
    return WorldDiff(
        cells=int(m_code.size), both=int(both.sum()), same=int(same.sum()),
        world_only=int((w_occ & ~m_occ).sum()), map_only=int((m_occ & ~w_occ).sum()),
        mislabelled=int((both & ~same).sum()), by_material=by_material, rays=rays,
    )  # fmt: skip


def render_diff(
    world: MaterialMap, grid: MaterialMap, path_png: str | os.PathLike[str],
    tour: NDArray | None = None,
) -> dict[str, tuple[int, int, int]]:  # fmt: skip
    """Write a PNG on the map's grid coloured by ``DIFF_COLOURS`` (the returned legend); the
    tour (N, 2+) [m] is drawn as a line. The file appears only once complete."""
    from PIL import Image, ImageDraw

    m_code, w_code, _ = _on_map_grid(world, grid)
    img = np.full((grid.height, grid.width, 3), 255, dtype=np.uint8)
    m_occ, w_occ = m_code >= 0, w_code >= 0
    img[np.asarray(grid.unknown) & ~w_occ] = DIFF_COLOURS["unknown in the map"]
    img[m_occ & w_occ & (m_code == w_code)] = DIFF_COLOURS["occupied in both, same material"]
    img[m_occ & w_occ & (m_code != w_code)] = DIFF_COLOURS[
        "mislabelled (both occupied, different material)"
    ]
    img[w_occ & ~m_occ] = DIFF_COLOURS["world only"]
    img[m_occ & ~w_occ] = DIFF_COLOURS["map only"]
    image = Image.fromarray(img[::-1])  # image row 0 is the top
    if tour is not None and len(tour) > 1:
        xy = np.asarray(tour, dtype=np.float64)[:, :2]
        cols = (xy[:, 0] - grid.origin[0]) / grid.resolution
        rows = grid.height - (xy[:, 1] - grid.origin[1]) / grid.resolution
        ImageDraw.Draw(image).line(list(zip(cols.tolist(), rows.tolist(), strict=True)),
                                   fill=DIFF_COLOURS["tour"], width=1)  # fmt: skip
    out = Path(path_png)
    parent = out.parent if str(out.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".png", dir=parent)
    os.close(fd)
    try:
        image.save(tmp, format="PNG")
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dict(DIFF_COLOURS)
