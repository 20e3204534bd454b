"""Grid geometry for world perturbations: wall segments, connected pieces, footprints.

``wall_segments(mask, res, segment_length_m)`` cuts the cells of one wall material into straight
runs: a cell belongs to a horizontal run when its horizontal extent of contiguous wall is at
least its vertical one (else to a vertical run); runs are the 8-connected components of each
class, and a run longer than ``segment_length_m`` along its axis is cut into equal pieces. Every
wall cell belongs to exactly one segment, so a segment is a stretch of wall, never one cell of
salt noise. ``touches_other`` finds the cells of a segment that hold it to another obstacle.
``components`` labels 8-connected pieces; ``principal_extents`` measures a piece
along its principal axes; ``footprint`` rasterises a box or cylinder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

_EIGHT = np.ones((3, 3), dtype=bool)
_ROW = np.array([[0, 0, 0], [1, 1, 1], [0, 0, 0]], dtype=bool)


@dataclass(frozen=True, eq=False)
class Segment:
    """A straight stretch of one wall material: cells (rows, cols) and its axis.

    horizontal : True when the run lies along x (its normal is y), False along y.
    """

    rows: NDArray[np.intp]
    cols: NDArray[np.intp]
    legend: int
    horizontal: bool


def _run_lengths(mask: NDArray[np.bool_], structure: NDArray[np.bool_]) -> NDArray[np.intp]:
    """Length of the straight run (along ``structure``) through each cell of ``mask``."""
    labels, n = ndimage.label(mask, structure=structure)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[0] = 0
    return sizes[labels]


def wall_segments(
    mask: NDArray[np.bool_], legend: int, resolution: float, segment_length_m: float
) -> list[Segment]:
    """Straight segments of the wall cells ``mask`` (H, W) (see the module docstring)."""
    h_run = _run_lengths(mask, _ROW)
    v_run = _run_lengths(mask, _ROW.T)
    horizontal = mask & (h_run >= v_run)
    out: list[Segment] = []
    for is_h, cls in ((True, horizontal), (False, mask & ~horizontal)):
        labels, n = ndimage.label(cls, structure=_EIGHT)
        if n == 0:
            continue
        rows, cols = np.nonzero(labels)
        lab = labels[rows, cols]
        order = np.argsort(lab, kind="stable")
        rows, cols, lab = rows[order], cols[order], lab[order]
        bounds = np.flatnonzero(np.diff(lab)) + 1
        for r, c in zip(np.split(rows, bounds), np.split(cols, bounds), strict=True):
            along = c if is_h else r
            lo, span = int(along.min()), int(along.max() - along.min() + 1)
            pieces = max(1, math.ceil(span * resolution / segment_length_m - 1e-9))
            piece = np.minimum((along - lo) * pieces // span, pieces - 1)
            for k in np.unique(piece):
                sel = piece == k
                out.append(Segment(r[sel], c[sel], legend, is_h))
    return out


def components(mask: NDArray[np.bool_]) -> list[tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """8-connected pieces of ``mask`` as (rows, cols), in label order."""
    labels, n = ndimage.label(mask, structure=_EIGHT)
    if n == 0:
        return []
    rows, cols = np.nonzero(labels)
    lab = labels[rows, cols]
    order = np.argsort(lab, kind="stable")
    rows, cols, lab = rows[order], cols[order], lab[order]
    bounds = np.flatnonzero(np.diff(lab)) + 1
    return list(zip(np.split(rows, bounds), np.split(cols, bounds), strict=True))


def principal_extents(rows: NDArray, cols: NDArray, resolution: float) -> tuple[float, float]:
    """(length, width) [m] of a piece: its extent along its major and minor principal axes,
    counting whole cells (a single cell is res x res)."""
    pts = np.column_stack([cols, rows]).astype(np.float64)
    if len(pts) < 2:
        return resolution, resolution
    centred = pts - pts.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    proj = centred @ vecs  # columns: minor, major
    ext = proj.max(axis=0) - proj.min(axis=0) + 1.0
    return float(ext[1] * resolution), float(ext[0] * resolution)


def touches(rows: NDArray, cols: NDArray, mask: NDArray[np.bool_]) -> bool:
    """True when any 8-neighbour of the cells (rows, cols) lies in ``mask`` (the cells' own
    membership in ``mask`` counts too)."""
    h, w = mask.shape
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r, c = rows + dr, cols + dc
            ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            if np.any(mask[r[ok], c[ok]]):
                return True
    return False


def footprint(
    centre: NDArray, shape: str, size: float, yaw: float, resolution: float,
    origin: tuple[float, float], grid_shape: tuple[int, int],
) -> tuple[NDArray[np.intp], NDArray[np.intp]] | None:  # fmt: skip
    """(rows, cols) of the cells whose centres lie inside a box (side ``size``, rotated by
    ``yaw``) or cylinder (diameter ``size``) at ``centre`` [m]; at least the centre cell. None
    if any lies outside a grid of ``grid_shape`` (H, W)."""
    reach = 0.75 * size + resolution
    ox, oy = origin
    c0, c1 = (int(math.floor((centre[0] + s * reach - ox) / resolution)) for s in (-1, 1))
    r0, r1 = (int(math.floor((centre[1] + s * reach - oy) / resolution)) for s in (-1, 1))
    rr, cc = np.meshgrid(np.arange(r0, r1 + 1), np.arange(c0, c1 + 1), indexing="ij")
    rr, cc = rr.ravel(), cc.ravel()
    dx = (cc + 0.5) * resolution + ox - centre[0]
    dy = (rr + 0.5) * resolution + oy - centre[1]
    if shape == "cylinder":
        inside = np.hypot(dx, dy) <= 0.5 * size
    else:
        c, s = math.cos(yaw), math.sin(yaw)
        inside = (np.abs(c * dx + s * dy) <= 0.5 * size) & (np.abs(-s * dx + c * dy) <= 0.5 * size)
    cr = int(math.floor((centre[1] - oy) / resolution))
    cc0 = int(math.floor((centre[0] - ox) / resolution))
    inside |= (rr == cr) & (cc == cc0)
    rows, cols = rr[inside], cc[inside]
    h, w = grid_shape
    if rows.min() < 0 or cols.min() < 0 or rows.max() >= h or cols.max() >= w:
        return None
    return rows, cols


def touches_other(rows: NDArray, cols: NDArray, occ: NDArray, seg_id: NDArray, i: int) -> NDArray:
    """bool per cell: a 4-neighbour is an obstacle that is not segment ``i``."""
    h, w = occ.shape
    out = np.zeros(len(rows), dtype=bool)
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        r, c = rows + dr, cols + dc
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        hit = np.zeros(len(rows), dtype=bool)
        hit[ok] = occ[r[ok], c[ok]] & (seg_id[r[ok], c[ok]] != i)
        out |= hit
    return out
