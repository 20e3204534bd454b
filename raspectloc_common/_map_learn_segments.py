"""Segments, labels, new materials and confidence for ``map_learn.WallEvidence.result``.

The rule is the one in the ``map_learn`` module docstring; this module only carries it out.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from raspectloc_common.material_map import Material, MaterialMap, _unused_colour
from raspectloc_common.similarity import Similarity

if TYPE_CHECKING:
    from raspectloc_common.map_learn import LearnedMap, Library, WallEvidence

UNKNOWN = "unknown"
_UNKNOWN_COLOUR = (0, 0, 0)

_EIGHT = np.ones((3, 3), dtype=bool)
_DECISIVE = (
    0.9  # a small segment keeps its class when its own posterior against the neighbour's is this
)
_NEIGHBOURS = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]


def _components(cls_grid: np.ndarray) -> np.ndarray:
    """(H, W) segment id of each hit cell: connected (8-neighbour) cells of one class; -1 none."""
    from scipy.ndimage import label

    seg = np.full(cls_grid.shape, -1, np.int64)
    count = 0
    for c in np.unique(cls_grid[cls_grid >= 0]):
        ids, n = label(cls_grid == c, structure=_EIGHT)
        seg[ids > 0] = ids[ids > 0] - 1 + count
        count += n
    return seg


def _pool(seg_of_hit: np.ndarray, evidence: np.ndarray, segments: int) -> np.ndarray:
    pooled = np.zeros((segments, evidence.shape[1]))
    np.add.at(pooled, seg_of_hit, evidence)
    return pooled


def _neighbour_pairs(seg: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> dict[int, set]:
    """segment -> ids of the other segments among the 8 neighbours of its cells (rows, cols)."""
    h, w = seg.shape
    own = seg[rows, cols]
    out: dict[int, set] = {}
    for dr, dc in _NEIGHBOURS:
        r, c = rows + dr, cols + dc
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        other = np.full(rows.size, -1)
        other[inside] = seg[r[inside], c[inside]]
        for a, b in zip(own[(other >= 0) & (other != own)], other[(other >= 0) & (other != own)],
                        strict=True):  # fmt: skip
            out.setdefault(int(a), set()).add(int(b))
    return out


def _merge_small(cls_grid, seg, rows, cols, evidence, params) -> np.ndarray:
    """Rule 3: small, undecided segments take the class of the neighbour that explains them best."""
    seg_of_hit = seg[rows, cols]
    n_seg = int(seg_of_hit.max()) + 1
    pooled = _pool(seg_of_hit, evidence, n_seg)
    own = np.argmax(pooled, axis=1)
    sizes = np.bincount(seg_of_hit, minlength=n_seg)
    small = sizes < params.min_segment_cells
    if not small.any():
        return cls_grid
    sel = small[seg_of_hit]
    pairs = _neighbour_pairs(seg, rows[sel], cols[sel])
    new_cls = own.copy()
    tau = params.confidence_temperature
    for s, others in pairs.items():
        options = {int(own[o]) for o in others} - {int(own[s])}
        if not options:
            continue
        best = max(options, key=lambda c: pooled[s, c])
        margin = tau * (pooled[s, own[s]] - pooled[s, best])
        if 1.0 / (1.0 + np.exp(-margin)) < _DECISIVE:
            new_cls[s] = best
    out = cls_grid.copy()
    out[rows, cols] = new_cls[seg_of_hit]
    return out


def _cluster(spectra: np.ndarray, ev: WallEvidence) -> tuple[np.ndarray, list[np.ndarray]]:
    """Leader clustering of preprocessed ``spectra`` (k, n) in order: (k,) cluster of each, and
    each cluster's mean. A reading joins the first-best cluster whose preprocessed mean explains
    it with L >= f; else it starts a cluster. Batches of 256 against the means so far."""
    p, f = ev.params, ev.params.foreign_likelihood
    assign = np.full(spectra.shape[0], -1, np.int64)
    sums: list[np.ndarray] = []
    sizes: list[int] = []

    def lik(obs: np.ndarray, means: list[np.ndarray]) -> np.ndarray:
        lib = ev.pre.apply(np.vstack(means))
        return Similarity(p.function, lib, ev.library.axis, p.similarity).likelihood(
            obs, validate=False)  # fmt: skip

    for start in range(0, spectra.shape[0], 256):
        chunk = np.asarray(spectra[start : start + 256], dtype=np.float64)
        out = np.full(chunk.shape[0], -1, np.int64)
        if sums:
            l_ = lik(chunk, [t / c for t, c in zip(sums, sizes, strict=True)])
            best = np.argmax(l_, axis=1)
            ok = l_[np.arange(best.size), best] >= f
            out[ok] = best[ok]
        for i in range(chunk.shape[0]):
            if out[i] >= 0:
                continue
            rest = np.flatnonzero(out[i:] < 0) + i
            joins = rest[lik(chunk[rest], [chunk[i]])[:, 0] >= f]
            sums.append(np.zeros(chunk.shape[1]))
            sizes.append(0)
            out[i] = out[joins] = len(sums) - 1
        for j in np.unique(out):
            members = out == j
            sums[j] = sums[j] + chunk[members].sum(axis=0)
            sizes[j] += int(members.sum())
        assign[start : start + chunk.shape[0]] = out
    return assign, [t / c for t, c in zip(sums, sizes, strict=True)]


def _with_new_classes(ev: WallEvidence) -> tuple[np.ndarray, list[np.ndarray], list[int]]:
    """(cells, M + J + 1) evidence: the library's, J candidate new materials, the generic new
    class last; and the candidates' mean spectra and sizes (rule 4)."""
    m, p = ev.m, ev.params
    if not ev.unlike_spectra:
        return ev.evidence, [], []
    cells = np.concatenate(ev.unlike_cells)
    spectra = np.vstack(ev.unlike_spectra)
    assign, means = _cluster(spectra, ev)
    sizes = np.bincount(assign, minlength=len(means))
    keep = [j for j in np.argsort(-sizes, kind="stable") if sizes[j] >= p.min_new_readings]
    if not keep:
        return ev.evidence, [], []
    kept = [means[j] for j in keep]
    generic = ev.evidence[:, m : m + 1]
    extra = np.repeat(generic, len(kept), axis=1)
    lib = ev.pre.apply(np.vstack(kept))
    lik = Similarity(p.function, lib, ev.library.axis, p.similarity).likelihood(
        np.asarray(spectra, dtype=np.float64), validate=False)  # fmt: skip
    logp = np.log(np.maximum(ev.table(lik), 1e-300))
    np.add.at(extra, cells, logp[:, :-1] - logp[:, -1:])
    evidence = np.hstack([ev.evidence[:, :m], extra, generic])
    return evidence, kept, [int(sizes[j]) for j in keep]


def _confidence(evidence: np.ndarray, column: np.ndarray, tau: float) -> np.ndarray:
    """Posterior of class ``column`` (-1: 0) from each row's tempered evidence (softmax)."""
    z = tau * evidence
    z = z - z.max(axis=1, keepdims=True)
    post = np.exp(z)
    post /= post.sum(axis=1, keepdims=True)
    out = np.zeros(evidence.shape[0])
    ok = column >= 0
    out[ok] = post[np.flatnonzero(ok), column[ok]]
    return out


def _fill_footprint(occupied, hit_grid, layers, footprint_cells) -> None:
    """Occupied cells within the footprint of a hit cell take that nearest hit cell's layers."""
    from scipy.ndimage import distance_transform_edt

    if footprint_cells <= 0 or hit_grid.all():
        return
    d, (ir, ic) = distance_transform_edt(~hit_grid, return_indices=True)
    fill = occupied & ~hit_grid & (d <= footprint_cells)
    for a in layers:
        a[fill] = a[ir[fill], ic[fill]]


def learn_labels(ev: WallEvidence) -> LearnedMap:
    from raspectloc_common.map_learn import LearnedMap

    grid, p, m = ev.map, ev.params, ev.m
    all_evidence, means, sizes = _with_new_classes(ev)
    hit_index = np.flatnonzero(ev.hits > 0)
    flat = ev.cells[hit_index]
    rows, cols = flat // grid.width, flat % grid.width
    evidence = all_evidence[hit_index]
    cls_grid = np.full(grid.occupied.shape, -1, np.int64)
    cls_grid[rows, cols] = np.argmax(evidence, axis=1)
    cls_grid = _merge_small(cls_grid, _components(cls_grid), rows, cols, evidence, p)
    seg = _components(cls_grid)
    seg_of_hit = seg[rows, cols]
    pooled = _pool(seg_of_hit, evidence, int(seg_of_hit.max()) + 1)
    seg_class = np.argmax(pooled, axis=1)
    # candidates that label a segment become new materials m, m + 1, ... (largest first)
    used = [j for j in range(len(means)) if np.any(seg_class == m + j)]
    to_label = np.full(m + len(means) + 1, -1, np.int64)
    to_label[:m] = np.arange(m)
    to_label[[m + j for j in used]] = m + np.arange(len(used))
    seg_label = to_label[seg_class]
    new_spectra, new_counts = [means[j] for j in used], [sizes[j] for j in used]
    column = np.where(seg_label >= 0, seg_class, -1)[seg_of_hit]
    shape = grid.occupied.shape
    label = np.full(shape, -1, np.int64)
    confidence = np.full(shape, np.nan)
    readings = np.zeros(shape, np.int64)
    hits = np.zeros(shape, np.int64)
    segment = np.full(shape, -1, np.int64)
    label[rows, cols] = seg_label[seg_of_hit]
    confidence[rows, cols] = _confidence(evidence, column, p.confidence_temperature)
    readings[rows, cols] = hits[rows, cols] = ev.hits[hit_index]
    segment[rows, cols] = seg_of_hit
    hit_grid = np.zeros(shape, bool)
    hit_grid[rows, cols] = True
    _fill_footprint(grid.occupied, hit_grid, (label, confidence, readings, segment),
                    p.footprint_m / grid.resolution)  # fmt: skip
    confidence[label < 0] = np.nan
    base = p.new_material_prefix
    new_names, k = [], 1
    for _ in new_spectra:
        while f"{base} {k}" in ev.library.names or f"{base} {k}" in ev.library.spectrum_names:
            k += 1
        new_names.append(f"{base} {k}")
        k += 1
    meta = [{"source": "raspectloc map learn: mean of the preprocessed readings unlike the "
             "library", "readings_used": int(n)} for n in new_counts]  # fmt: skip
    learned = build_map(grid, ev.library, label, new_spectra, new_names, meta)
    names = list(ev.library.names) + new_names
    rows_out = _segment_rows(seg_label, seg_of_hit, ev.hits[hit_index], segment, confidence, names)
    new_rows = [{"name": n, "readings": int(c), "library_index": m + j}
                for j, (n, c) in enumerate(zip(new_names, new_counts, strict=True))]  # fmt: skip
    return LearnedMap(learned, confidence, readings, hits, segment, rows_out, new_rows,
                      dict(ev.counts))  # fmt: skip


def _segment_rows(
    seg_label, seg_of_hit, hit_counts, segment, confidence, names
) -> list[dict[str, Any]]:
    n = seg_label.size
    cells = np.bincount(segment[segment >= 0], minlength=n)
    hit_cells = np.bincount(seg_of_hit, minlength=n)
    reads = np.bincount(seg_of_hit, weights=hit_counts, minlength=n)
    scored = (segment >= 0) & np.isfinite(confidence)
    conf_n = np.bincount(segment[scored], minlength=n)
    conf_sum = np.bincount(segment[scored], weights=confidence[scored], minlength=n)
    return [{"segment": s, "material": names[seg_label[s]] if seg_label[s] >= 0 else "unknown",
             "cells": int(cells[s]), "hit_cells": int(hit_cells[s]), "readings": int(reads[s]),
             "confidence_mean": round(float(conf_sum[s] / conf_n[s]), 4) if conf_n[s] else None}
            for s in range(n)]  # fmt: skip


def material_colours(names: list[str], library: Library, taken: set) -> list[tuple[int, int, int]]:
    """A colour per material name: the library's own where it has one and it is free."""
    out = []
    for name in names:
        c = library.colours.get(name)
        if c is None or c in taken or c == (255, 255, 255):
            c = _unused_colour(taken | {(255, 255, 255)})
        taken.add(c)
        out.append(c)
    return out


def build_map(grid_map: MaterialMap, library: Library, label: np.ndarray,
              new_spectra: list[np.ndarray], new_names: list[str],
              new_meta: list[dict[str, Any]]) -> MaterialMap:  # fmt: skip
    """The learned MaterialMap: ``label`` (H, W) library index (0..M-1), new material M + j, or
    -1 (an occupied cell: unknown); the library grows by the new materials."""
    m = len(library.names)
    used = sorted(int(v) for v in np.unique(label[label >= 0]))
    names = list(library.names) + new_names
    taken: set = set()
    unknown_needed = bool(np.any(grid_map.occupied & (label < 0)))
    colours = material_colours([names[k] for k in used], library, taken)
    materials = [Material(names[k], colours[i], k) for i, k in enumerate(used)]
    # unknown: black as import-occupancy draws it, unless a library material has it
    unknown_colour = _UNKNOWN_COLOUR if _UNKNOWN_COLOUR not in taken else _unused_colour(taken)
    lut = np.full(len(names) + 1, -1, np.int32)
    lut[used] = np.arange(len(used))
    legend_id = np.where(label >= 0, lut[np.maximum(label, 0)], -1).astype(np.int32)
    if unknown_needed:
        materials.append(Material(UNKNOWN, unknown_colour, None))
        legend_id[grid_map.occupied & (label < 0)] = len(materials) - 1
    spectra = np.vstack([np.array(library.spectra).reshape(m, library.axis.n), *new_spectra])
    columns = list(library.spectrum_names) + new_names
    extra: dict[str, Any] = {}
    lib = library.folder_library
    if lib is not None and hasattr(lib, "with_entry"):
        for name, s, meta in zip(new_names, new_spectra, new_meta, strict=True):
            lib = lib.with_entry(name, s, meta)
        extra["library"] = lib
    return MaterialMap(grid_map.resolution, grid_map.origin, legend_id, materials, spectra,
                       columns, library.axis, occupied=grid_map.occupied, unknown=grid_map.unknown,
                       thresholds=grid_map.thresholds, **extra)  # fmt: skip
