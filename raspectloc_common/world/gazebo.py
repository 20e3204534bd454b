"""Import a Gazebo (SDF 1.6) world as a world folder registered to a material map.

``import_gazebo(sdf, out, map_folder, ...)`` parses the SDF (``_sdf``: poses, ``<state>`` poses
and scales), names each top-level model's material with the mapping file (``mapping``; the
shipped CVSSP mapping by default), cuts every box and cylinder collision with the horizontal
plane z = ``height_m``, registers the slice to the map (``registration``; world -> map
transform) and rasterises it on a grid with the map's origin and resolution (or
``resolution``, covering the map's extent). The world's legend is the map's plus ``unknown``
(``with_unknown``); the folder is written atomically by ``write_world`` with ``world.yaml``
holding the source, the registration and the summary. Nothing is written on any error.

Slicing: a box is a convex polyhedron, so its slice is exact: the convex hull of where its 12
edges cross the plane. A cylinder is approximated by a 32-sided prism (exact cut of the prism,
whatever the tilt: a vertical one gives a 32-gon inscribed in the disc, area 0.6 % short; a
tilted one an inscribed approximation of its ellipse, caps included). Rasterising: a cell is
occupied when its centre lies inside a slice polygon; a polygon thinner than two cells (a
door leaf, a frame, a glazing pane) also marks every cell its centre line passes through, so a
thin wall is always a connected line of cells. Overlaps: the building (models mapped to
``wall``) is drawn first and every other model over it, in file order, because door leaves and
frames are cut into the walls' openings and a door painted as wall would hide it.

Oversized collisions: a cut longer than twice the map's extent is skipped, logged and listed in
``GazeboImport.oversized``. Gazebo itself would keep it; in the CVSSP world this is
``metal_radiator`` (saved size 1.7e6 m, 5258 m after its state scale, a 1 m slab across the
corridor the real tours drive through: an artefact of repeated GUI scale-and-save).
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from raspectloc_common.errors import MapError
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.world._folder import UNKNOWN, with_unknown, write_world
from raspectloc_common.world._sdf import Geometry, parse_sdf
from raspectloc_common.world.mapping import MaterialMapping, default_mapping_path, load_mapping
from raspectloc_common.world.registration import Registration, RegistrationParams, apply_transform
from raspectloc_common.world.registration import register as _register

__all__ = ["GazeboImport", "import_gazebo", "rasterise", "slice_geometries"]

log = logging.getLogger(__name__)

_CYLINDER_SIDES = 32
_BOX_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) / 2
_BOX_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1])
_ang = np.linspace(0, 2 * np.pi, _CYLINDER_SIDES, endpoint=False)
_CYL_UNIT = np.vstack([np.column_stack([np.cos(_ang), np.sin(_ang), np.full_like(_ang, z)]) for z in (-0.5, 0.5)])
_ring = np.arange(_CYLINDER_SIDES)
_CYL_EDGES = np.vstack([
    np.column_stack([_ring, (_ring + 1) % _CYLINDER_SIDES]),
    np.column_stack([_ring, (_ring + 1) % _CYLINDER_SIDES]) + _CYLINDER_SIDES,
    np.column_stack([_ring, _ring + _CYLINDER_SIDES]),
])  # fmt: skip


@dataclass(frozen=True)
class GazeboImport:
    """Summary of an import (also stored in ``world.yaml``)."""

    source: str
    """The SDF file."""
    out: str
    """The world folder written."""
    models: int
    """Top-level models in the SDF."""
    ignored_models: tuple[str, ...]
    """Models the mapping's ``ignore`` left out."""
    boxes: int
    """Box collisions read (ignored models excluded)."""
    cylinders: int
    """Cylinder collisions read (ignored models excluded)."""
    sliced: int
    """Collisions the plane z = height_m cuts."""
    skipped_meshes: int
    """Mesh collisions skipped (not sliceable: their files are not in the SDF)."""
    mesh_models: dict[str, int]
    """Mesh collisions skipped per model."""
    skipped_other: dict[str, int]
    """Other unsupported geometries (sphere, capsule, ...) per model."""
    cells: dict[str, int]
    """Occupied cells per material."""
    unknown_models: dict[str, int]
    """Collisions of models that matched no rule (material ``unknown``), per model name."""
    transform: tuple[float, float, float]
    """World -> map transform applied (x, y, yaw) [m, m, rad]."""
    transform_source: str
    """``registered``, ``offset`` (given) or ``none``."""
    registration: dict[str, float] | None
    """Residuals of the registration (``Registration.to_dict``), or None."""
    seconds: float
    """Wall time of the import [s]."""
    oversized: dict[str, float] = field(default_factory=dict)
    """Collisions skipped because their cut is longer than twice the map's extent [m], per path."""
    height_m: float = 0.3
    """Height of the slice [m]."""
    resolution: float = 0.05
    """Cell size of the world [m]."""
    mapping: str = ""
    """The mapping file used."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Grid size and other details."""

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON / YAML)."""
        d = asdict(self)
        d["transform"] = list(self.transform)
        d["ignored_models"] = list(self.ignored_models)
        return d

    def lines(self) -> list[str]:
        """Human-readable summary, one item per line."""
        x, y, yaw = self.transform
        out = [
            f"wrote {self.out}: world from {self.source} cut at z = {self.height_m:g} m, {self.resolution:g} m cells",
            f"models: {self.models} ({len(self.ignored_models)} ignored: {', '.join(self.ignored_models) or '-'})",
            f"collisions: {self.boxes} boxes, {self.cylinders} cylinders, {self.sliced} cut by the plane",
            f"skipped meshes: {self.skipped_meshes}" + (f" ({', '.join(sorted(self.mesh_models))})" if self.mesh_models else ""),
        ]  # fmt: skip
        if self.oversized:
            out.append("skipped oversized (> 2 x the map's extent): " + ", ".join(f"{k} ({v:.0f} m)" for k, v in self.oversized.items()))
        if self.skipped_other:
            out.append(f"skipped other geometry: {self.skipped_other}")
        out.append("cells: " + ", ".join(f"{k} {v}" for k, v in self.cells.items()))
        unknown = ", ".join(f"{k} x{v}" for k, v in sorted(self.unknown_models.items()))
        out.append(f"unknown model names (no rule, material {UNKNOWN!r}): {unknown or 'none'}")
        out.append(f"transform ({self.transform_source}, world -> map): x {x:+.3f} m, y {y:+.3f} m, yaw {np.degrees(yaw):+.3f} deg")
        if self.registration:
            r = self.registration
            out.append(
                f"residual to the map's obstacles: mean {r['mean_before']:.3f} -> {r['mean_after']:.3f} m, "
                f"median {r['median_before']:.3f} -> {r['median_after']:.3f} m ({r['points']} points)"
            )
        out.append(f"time: {self.seconds:.1f} s (mapping {self.mapping})")
        return out


@dataclass(frozen=True)
class _Slice:
    polygon: np.ndarray  # (K, 2) convex, counter-clockwise (K = 1 or 2 when degenerate)
    model: str
    material: str


def slice_geometries(geoms: list[Geometry] | tuple[Geometry, ...], height_m: float) -> list[np.ndarray | None]:
    """Each geometry's cut with z = ``height_m``: (K, 2) convex CCW polygon, or None if missed."""
    out: list[np.ndarray | None] = [None] * len(geoms)
    for kind, unit, edges in (("box", _BOX_SIGNS, _BOX_EDGES), ("cylinder", _CYL_UNIT, _CYL_EDGES)):
        idx = [i for i, g in enumerate(geoms) if g.kind == kind]
        if not idx:
            continue
        size = np.array([geoms[i].size for i in idx])  # (N, 3); cylinders (r, r, L)
        pose = np.array([geoms[i].pose for i in idx])  # (N, 4, 4)
        local = unit[None, :, :] * size[:, None, :]
        verts = np.einsum("nij,nvj->nvi", pose[:, :3, :3], local) + pose[:, None, :3, 3]
        a, b = verts[:, edges[:, 0]], verts[:, edges[:, 1]]  # (N, E, 3)
        za, zb = a[..., 2] - height_m, b[..., 2] - height_m
        cross = (za * zb <= 0) & (za != zb)
        t = np.where(cross, za / np.where(za != zb, za - zb, 1.0), 0.0)
        pts = a[..., :2] + t[..., None] * (b[..., :2] - a[..., :2])
        flat = (za == 0) & (zb == 0)  # edges lying in the plane
        for n, i in enumerate(idx):
            p = np.vstack([pts[n][cross[n]], a[n][flat[n], :2], b[n][flat[n], :2]])
            if len(p):
                out[i] = _hull(p)
    return out


def _hull(p: np.ndarray) -> np.ndarray:
    """Convex hull (CCW) of 2-D points; a segment (2 points) or a point when degenerate."""
    try:
        return p[ConvexHull(p).vertices]
    except (QhullError, ValueError):
        centred = p - p.mean(axis=0)
        if len(p) < 2 or not np.any(centred):
            return p[:1]
        u = np.linalg.svd(centred, full_matrices=False)[2][0]
        s = centred @ u
        return p[[int(np.argmin(s)), int(np.argmax(s))]]


def rasterise(polygon: np.ndarray, origin: tuple[float, float], resolution: float, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the cells of grid (``shape`` = (H, W)) the convex CCW ``polygon`` occupies.

    Cells whose centre is inside, plus, for a polygon thinner than two cells, the cells its
    centre line crosses (so a thin wall stays connected).
    """
    h, w = shape
    poly = np.asarray(polygon, dtype=np.float64)
    o = np.asarray(origin, dtype=np.float64)
    lo = np.floor((poly.min(axis=0) - o) / resolution).astype(int)
    hi = np.floor((poly.max(axis=0) - o) / resolution).astype(int)
    c0, r0 = np.maximum(lo, 0)
    c1, r1 = np.minimum(hi, [w - 1, h - 1])
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    if c0 <= c1 and r0 <= r1 and len(poly) >= 3:
        cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
        centres = np.column_stack([cc.ravel(), rr.ravel()]) * resolution + o + resolution / 2
        e = np.roll(poly, -1, axis=0) - poly
        rel = centres[:, None, :] - poly[None, :, :]
        inside = np.all(e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0] >= -1e-12, axis=1)
        rows.append(rr.ravel()[inside])
        cols.append(cc.ravel()[inside])
    line = _centre_line(poly, resolution)
    if line is not None:
        cells = np.floor((line - o) / resolution).astype(int)
        step = np.all(np.diff(cells, axis=0) != 0, axis=1)  # diagonal steps: add the corner cell
        cells = np.vstack([cells, np.column_stack([cells[1:, 0][step], cells[:-1, 1][step]])])
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        rows.append(cells[ok, 1])
        cols.append(cells[ok, 0])
    if not rows:
        return np.empty(0, int), np.empty(0, int)
    return np.concatenate(rows), np.concatenate(cols)


def _centre_line(poly: np.ndarray, resolution: float) -> np.ndarray | None:
    """Points every resolution / 4 along the long axis of a polygon thinner than two cells."""
    if len(poly) == 1:
        return poly
    if len(poly) == 2:
        a, b = poly
    else:
        e = np.roll(poly, -1, axis=0) - poly
        lengths = np.linalg.norm(e, axis=1)
        keep = lengths > 0
        d = e[keep] / lengths[keep, None]
        normal = np.column_stack([-d[:, 1], d[:, 0]])  # inward for CCW
        widths = np.max(normal @ poly.T - np.sum(normal * poly[keep], axis=1)[:, None], axis=1)
        k = int(np.argmin(widths))
        if widths[k] >= 2 * resolution:
            return None
        along = poly @ d[k]
        base = float(np.sum(normal[k] * poly[keep][k])) + widths[k] / 2
        a = d[k] * along.min() + normal[k] * base
        b = d[k] * along.max() + normal[k] * base
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (resolution / 4))) + 1)
    return a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]


def import_gazebo(
    sdf: str | Path,
    out: str | Path,
    map_folder: str | Path,
    mapping: str | Path | MaterialMapping | None = None,
    height_m: float = 0.3,
    resolution: float | None = None,
    offset: tuple[float, float, float] | None = None,
    register: bool = True,
    params: RegistrationParams | None = None,
) -> GazeboImport:
    """Import SDF world ``sdf`` into world folder ``out`` against map folder ``map_folder``.

    mapping : mapping file or ``MaterialMapping`` (default: the shipped CVSSP mapping).
    height_m : height of the horizontal cut [m]. resolution : world cell size [m] (default the
    map's; the grid keeps the map's origin and covers its extent). offset : (x, y, yaw) [m, m,
    rad] world -> map transform to apply instead of registering; register=False applies none.
    """
    t0 = time.perf_counter()
    if not np.isfinite(height_m):
        raise ValueError(f"height_m: must be finite, got {height_m}")
    if resolution is not None and not (np.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution: must be finite and > 0, got {resolution}")
    if offset is not None and (len(offset) != 3 or not np.all(np.isfinite(offset))):
        raise ValueError(f"offset: expected 3 finite numbers (x, y, yaw), got {offset}")
    grid = MaterialMap.load(map_folder)
    if mapping is None:
        mapping = default_mapping_path()
    rules = mapping if isinstance(mapping, MaterialMapping) else load_mapping(mapping)
    rules.check_materials([m.name for m in grid.materials])
    world = parse_sdf(sdf)
    ignored = tuple(m for m in world.models if rules.is_ignored(m))
    geoms = [g for g in world.geometries if not rules.is_ignored(g.model)]
    polys = slice_geometries(geoms, height_m)
    limit = 2.0 * max(grid.width, grid.height) * grid.resolution
    oversized: dict[str, float] = {}
    slices = []
    for g, p in zip(geoms, polys, strict=True):
        if p is None:
            continue
        extent = float(np.max(np.ptp(p, axis=0)))
        if extent > limit:  # e.g. CVSSP's metal_radiator: 5258 m long after its state scale
            oversized[g.path] = extent
            log.warning("%s: %s: its cut is %.0f m long (> 2 x the map's extent): skipped", sdf, g.path, extent)
            continue
        slices.append(_Slice(p, g.model, rules.material_for(g.model) or UNKNOWN))
    unknown_models = Counter(g.model for g in geoms if rules.material_for(g.model) == UNKNOWN)
    if not slices:
        raise MapError(f"{sdf}: no box or cylinder collision is cut by the plane z = {height_m} m")
    res = float(resolution or grid.resolution)
    shape = (int(np.ceil(grid.height * grid.resolution / res - 1e-9)), int(np.ceil(grid.width * grid.resolution / res - 1e-9)))
    reg = None
    if offset is not None:
        transform, how = tuple(float(v) for v in offset), "offset"
    elif register:
        reg = register_slices(slices, grid)
        transform, how = (reg.x, reg.y, reg.yaw), "registered"
    else:
        transform, how = (0.0, 0.0, 0.0), "none"
    moved = [_Slice(apply_transform(s.polygon, transform), s.model, s.material) for s in slices]
    legend = _paint(moved, grid, res, shape)
    materials, spectra, names, _ = with_unknown(grid, legend)
    index = {m.name: i for i, m in enumerate(materials)}
    legend_id = np.full(shape, -1, dtype=np.int32)
    for name, mask in legend.items():
        legend_id[mask] = index[name]
    built = MaterialMap(res, (grid.origin[0], grid.origin[1], 0.0), legend_id, materials, spectra, names, grid.axis)
    counts = built.cell_counts()
    summary = GazeboImport(
        source=str(sdf), out=str(out), models=len(world.models), ignored_models=ignored,
        boxes=sum(g.kind == "box" for g in geoms), cylinders=sum(g.kind == "cylinder" for g in geoms),
        sliced=len(slices), skipped_meshes=sum(v for k, v in world.meshes.items() if k not in ignored),
        mesh_models={k: v for k, v in world.meshes.items() if k not in ignored},
        skipped_other={k: v for k, v in world.other.items() if k not in ignored},
        cells={m.name: int(counts[i]) for i, m in enumerate(materials) if counts[i]},
        unknown_models=dict(unknown_models), transform=transform, transform_source=how,
        registration=None if reg is None else reg.to_dict(), seconds=0.0, height_m=float(height_m),
        resolution=res, mapping=rules.source, oversized=oversized,
        extra={"width": shape[1], "height": shape[0], "oversized_limit_m": limit},
    )  # fmt: skip
    meta = {
        "kind": "gazebo", "source": str(sdf), "map": str(map_folder), "height_m": float(height_m),
        "resolution": res, "mapping": rules.source,
        "registration": {"x": transform[0], "y": transform[1], "yaw": transform[2], "how": how,
                         "convention": "p_map = R(yaw) p_world + (x, y)", **(reg.to_dict() if reg else {})},
        "summary": summary.to_dict(),
    }  # fmt: skip
    write_world(out, built, meta, map_folder)
    seconds = time.perf_counter() - t0
    log.info("Gazebo import of %s: %d slices, %.1f s", sdf, len(slices), seconds)
    return GazeboImport(**{**asdict(summary), "seconds": seconds, "ignored_models": ignored, "transform": transform})


def register_slices(slices: list[_Slice], grid: MaterialMap, params: RegistrationParams | None = None) -> Registration:
    """Register the slices' occupied cell centres (rasterised in the world frame) to ``grid``."""
    allp = np.vstack([s.polygon for s in slices])
    res = grid.resolution
    origin = np.floor(allp.min(axis=0) / res) * res - res
    shape = tuple((np.ceil((allp.max(axis=0) - origin) / res).astype(int) + 2)[::-1])
    occ = np.zeros(shape, dtype=bool)
    for s in slices:
        r, c = rasterise(s.polygon, (origin[0], origin[1]), res, shape)
        occ[r, c] = True
    rc = np.argwhere(occ)
    points = (rc[:, ::-1] + 0.5) * res + origin
    return _register(points, grid, params)


def _paint(slices: list[_Slice], grid: MaterialMap, res: float, shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """Material -> occupied mask; walls first, everything else drawn over them in file order."""
    owner = np.full(shape, -1, dtype=np.int64)
    order = [i for i, s in enumerate(slices) if s.material == "wall"]
    order += [i for i, s in enumerate(slices) if s.material != "wall"]
    for i in order:
        r, c = rasterise(slices[i].polygon, grid.origin[:2], res, shape)
        owner[r, c] = i
    names = np.array([s.material for s in slices] + [""])
    masks = {}
    for name in dict.fromkeys(s.material for s in slices):
        mask = (owner >= 0) & (names[owner] == name)
        if mask.any():
            masks[name] = mask
    return masks
