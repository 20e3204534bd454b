"""Import, inspect, query and generate material maps.

raspectloc map import-cvssp SRC OUT [--spectra interp512|default256|rod]
raspectloc map show DIR [--json]
raspectloc map query DIR X Y [X Y ...] [--json]
raspectloc map make-hotel OUT [--seed N]
raspectloc map import-occupancy MAP.yaml OUT [--axis MIN MAX N]
raspectloc map export-occupancy DIR OUT.yaml [--format pgm|png]
raspectloc map label DIR --image LABELS.png --legend LEGEND.yaml [--out OUT]
raspectloc map render DIR OUT.png [--no-legend] [--scale N] [--confidence]
raspectloc map learn RECORDING.mcap --map DIR OUT [--poses TUM|loc/pose|sim/truth] [--library DIR]

Your own building: import the SLAM map (ROS map_server YAML + PGM/PNG) with import-occupancy
(obstacles of material "unknown"), paint the materials in colours on a copy of the map image,
write a legend (one line per material, "wall: [0, 0, 0]"; or {colour, spectrum, notes}), run
label, check the result with render. Formats: raspectloc_common.occupancy. Or drive a mapping
run with known poses and let learn label the walls from the probe's own readings
(raspectloc_common.map_learn).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.occupancy import DEFAULT_AXIS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    p = sub.add_parser("import-cvssp", help="import the CVSSP BA00 dataset folder as a map folder")
    p.add_argument("src", help="dataset folder laid out as ../shared/datasets/cvssp-ba00")
    p.add_argument("out", help="map folder to write")
    p.add_argument("--spectra", choices=("interp512", "default256", "rod"), default="interp512",
                   help="spectra set: published 512-bin, the original's 256-bin, or raw ROD resampled")  # fmt: skip
    p = sub.add_parser("show", help="size, resolution, origin, materials and spectra of a map")
    p.add_argument("dir", help="map folder (maps/hotel: the embedded map, from any folder)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p = sub.add_parser("query", help="material and free/occupied at world points [m]")
    p.add_argument("dir", help="map folder (maps/hotel: the embedded map, from any folder)")
    p.add_argument("coords", nargs="+", type=float, metavar="X Y", help="world x y pairs [m]")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p = sub.add_parser("make-hotel", help="generate the embedded hotel map")
    p.add_argument("out", help="map folder to write (the embedded map lives in maps/hotel)")
    p.add_argument("--seed", type=int, default=0, help="seed of the room material assignment")
    p = sub.add_parser(
        "import-occupancy",
        help="a ROS map_server occupancy grid (YAML + PGM/PNG) as a map folder",
        description="Read a ROS map_server map (image, resolution, origin, negate, "
        "occupied_thresh, free_thresh, mode trinary/scale/raw) and write a map folder whose "
        "occupied cells are obstacles of material 'unknown' until labelled (map label). A "
        "library already in OUT is kept; otherwise it is empty, on --axis.",
    )
    p.add_argument("yaml", help="map_server YAML (slam_toolbox / Cartographer / map_saver)")
    p.add_argument("out", help="map folder to write")
    p.add_argument("--axis", nargs=3, type=float, metavar=("MIN", "MAX", "N"), default=None,
                   help="spectral library axis [cm^-1] and points for a new library "
                   "(default: {:g} {:g} {:d})".format(*DEFAULT_AXIS))  # fmt: skip
    p = sub.add_parser(
        "export-occupancy",
        help="a map folder's occupancy as a ROS map_server YAML + image (as map_saver)",
    )
    p.add_argument("dir", help="map folder (maps/hotel: the embedded map, from any folder)")
    p.add_argument("out", help="YAML to write; the image goes beside it with the same stem")
    p.add_argument("--format", choices=("pgm", "png"), default="pgm", help="image format")
    p = sub.add_parser(
        "label",
        help="give the obstacles materials from a painted image and a colour legend",
        description="Every occupied cell takes the material whose legend colour is painted on "
        "its pixel; unpainted (white) cells and colours in no legend entry (anti-aliased "
        "edges) become 'unknown', counted. Paint on free cells is reported and ignored. "
        "Legend: 'name: [R, G, B]' per line, or 'name: {colour: [R, G, B], spectrum: "
        "FILE.csv, notes: ...}' (FILE: two columns, Raman shift cm^-1 and intensity, "
        "resampled onto the library's axis).",
    )
    p.add_argument("dir", help="map folder (from import-occupancy)")
    p.add_argument("--image", required=True, help="painted image, the map's size (PNG)")
    p.add_argument("--legend", required=True, help="YAML: material name -> colour")
    p.add_argument("--out", help="map folder to write (default: DIR, in place)")
    p = sub.add_parser("render", help="a picture of a map with a legend of its materials")
    p.add_argument("dir", help="map folder (maps/hotel: the embedded map, from any folder)")
    p.add_argument("png", help="image to write (PNG)")
    p.add_argument("--no-legend", action="store_true", help="the map only, no legend panel")
    p.add_argument("--scale", type=int, default=1, help="pixels per cell (default 1)")
    p.add_argument("--confidence", action="store_true",
                   help="shade each learned cell by its confidence (learned.npz of `map learn`): "
                   "full colour at 1, pale towards 0")  # fmt: skip
    _add_learn(sub)


def _add_learn(sub) -> None:
    from raspectloc_common.similarity import FUNCTIONS

    p = sub.add_parser(
        "learn",
        help="label an occupancy map's walls from a mapping run's probe readings",
        description="Cast every usable probe reading of RECORDING from its pose into the map's "
        "occupancy grid, collect the spectra that hit each wall segment and label the segment "
        "with the library material that explains them best (the filter's preprocessing, "
        "similarity and beam model), or with a new material (its mean spectrum added to the "
        "library) when none does. Cells never observed keep 'unknown'. OUT gets the map folder "
        "plus learned.npz (per-cell confidence, readings behind each label) and learned.yaml. "
        "The rule: raspectloc_common.map_learn.",
    )
    p.add_argument("recording", help="MCAP recording of the mapping run (probe/scan messages)")
    p.add_argument("out", help="map folder to write")
    p.add_argument("--map", required=True, dest="mapdir",
                   help="occupancy map folder (e.g. from import-occupancy)")  # fmt: skip
    p.add_argument("--poses", default="auto",
                   help="where the poses come from: a TUM file (a SLAM trajectory), loc/pose "
                   "(the localiser's, recorded) or sim/truth (the simulator's); default: "
                   "loc/pose if recorded, else sim/truth")  # fmt: skip
    p.add_argument("--library", help="take the spectral library from this folder: a library "
                   "folder (library.yaml) or a map folder (default: the map's own)")  # fmt: skip
    p.add_argument("--function", choices=FUNCTIONS, default=None,
                   help="spectral similarity (default modl2, the filter's)")  # fmt: skip
    p.add_argument("--max-range", type=float, default=None, help="probe range [m] (default 12)")
    p.add_argument("--probe-mount", nargs=3, type=float, metavar=("X", "Y", "YAW"), default=None,
                   help="probe pose on the base [m m rad] (default 0 0 0)")  # fmt: skip
    p.add_argument("--params", help="YAML with LearnParams fields (docs/parameters.md)")


def run(args: argparse.Namespace) -> int:
    return {
        "import-cvssp": _import, "show": _show, "query": _query, "make-hotel": _hotel,
        "import-occupancy": _import_occupancy, "export-occupancy": _export_occupancy,
        "label": _label, "render": _render, "learn": _learn,
    }[args.action](args)  # fmt: skip


def _import_occupancy(args: argparse.Namespace) -> int:
    from raspectloc_common.occupancy import import_occupancy
    from raspectloc_common.spectra import SpectralAxis

    axis = None
    if args.axis is not None:
        lo, hi, n = args.axis
        if not (n == int(n) and n >= 2 and hi > lo):
            print("raspectloc map import-occupancy: error: --axis: expected MIN < MAX and an "
                  f"integer N >= 2, got {lo:g} {hi:g} {n:g}", file=sys.stderr)  # fmt: skip
            return 2
        axis = SpectralAxis.linear(lo, hi, int(n))
    m, grid = import_occupancy(args.yaml, args.out, axis=axis)
    print(f"wrote {args.out}: {m.width} x {m.height} cells at {m.resolution} m, origin "
          f"{list(m.origin)} ({grid.mode}): {int(m.occupied.sum())} occupied (material "
          f"'unknown'), {int(m.free.sum())} free, {int(m.unknown.sum())} unknown; library "
          f"{len(m.spectrum_names)} spectra x {m.axis.n} bins")  # fmt: skip
    return 0


def _export_occupancy(args: argparse.Namespace) -> int:
    from raspectloc_common.occupancy import write_map_server

    m = MaterialMap.load(args.dir)
    path = write_map_server(m, args.out, image_format=args.format)
    print(f"wrote {path} and {path.with_suffix('.' + args.format).name}: {m.width} x "
          f"{m.height} cells at {m.resolution} m")  # fmt: skip
    return 0


def _label(args: argparse.Namespace) -> int:
    from raspectloc_common.occupancy import label_folder

    out = args.out or args.dir
    m, rep = label_folder(args.dir, args.image, args.legend, out=args.out)
    labelled = sum(rep.cells.values())
    print(f"wrote {out}: {labelled} of {int(m.occupied.sum())} obstacle cells labelled")
    for name, cells in rep.cells.items():
        print(f"  {name:<24} {cells:>9} cells")
    if rep.unpainted:
        print(f"  {rep.unpainted} obstacle cells unpainted (white): material 'unknown'")
    if rep.unlisted:
        top = ", ".join(f"{list(c)} x{n}" for c, n in rep.unlisted_colours)
        print(f"  {rep.unlisted} obstacle cells in colours of no legend entry (anti-aliased "
              f"or stray paint): material 'unknown'; most frequent {top}")  # fmt: skip
    if rep.off_obstacles:
        print(f"  {rep.off_obstacles} free or unknown cells painted a legend colour: left as "
              "they were (the occupancy grid decides what is an obstacle)")  # fmt: skip
    if rep.spectra:
        print(f"  library: {', '.join(rep.spectra)} from the legend's spectrum files "
              f"({len(m.spectrum_names)} spectra x {m.axis.n} bins)")  # fmt: skip
    return 0


def _render(args: argparse.Namespace) -> int:
    from raspectloc_common.errors import MapError
    from raspectloc_common.occupancy import render_picture

    if args.scale < 1:
        print(f"raspectloc map render: error: --scale must be >= 1, got {args.scale}",
              file=sys.stderr)  # fmt: skip
        return 2
    m = MaterialMap.load(args.dir)
    confidence = None
    if args.confidence:
        from raspectloc_common.map_learn import read_learned_layers

        confidence = read_learned_layers(args.dir, m)["confidence"]
    picture = render_picture(m, legend=not args.no_legend, scale=args.scale, confidence=confidence)
    try:
        picture.save(args.png, format="PNG")
    except OSError as err:
        raise MapError(f"{args.png}: cannot write: {err.strerror or err}") from err
    print(f"wrote {args.png}: {picture.width} x {picture.height} pixels")
    return 0


def _learn(args: argparse.Namespace) -> int:
    from collections import Counter
    from dataclasses import replace

    from raspectloc_common import keys
    from raspectloc_common import map_learn as ml
    from raspectloc_common.config import from_mapping, load_yaml
    from raspectloc_common.errors import ConfigError

    params = (from_mapping(ml.LearnParams, load_yaml(args.params), args.params) if args.params
              else ml.LearnParams())  # fmt: skip
    changes = {"function": args.function, "max_range": args.max_range,
               "probe_mount": None if args.probe_mount is None else tuple(args.probe_mount)}  # fmt: skip
    try:
        params = replace(params, **{k: v for k, v in changes.items() if v is not None})
    except ValueError as err:
        raise ConfigError(f"raspectloc map learn: {err}") from err
    recording = Path(args.recording)
    if not recording.is_file():
        raise ConfigError(f"{recording}: no such recording")
    grid = MaterialMap.load(args.mapdir)
    library = ml.library_from(args.library) if args.library else ml.library_of(grid)
    poses, source = _learn_poses(recording, args.poses, keys)
    counts: Counter = Counter()
    scans = ml.recording_scans(recording, counts)
    evidence = ml.WallEvidence(grid, library, params)
    for batch in ml.batched(ml.place_readings(scans, poses, params, counts)):
        evidence.add(batch)
    if not counts["scans"]:
        raise ConfigError(f"{recording}: no {keys.PROBE_SCAN} messages: nothing to learn from")
    if counts["readings"] and counts["outside_poses"] == counts["readings"]:
        raise ConfigError(
            f"{source}: the poses span {poses.stamps[0]:.3f}..{poses.stamps[-1]:.3f} s, but no "
            f"reading of {recording} lies within it: the poses do not cover the recording"
        )
    result = evidence.result()
    about = {"recording": str(recording), "map": str(args.mapdir), "poses": source,
             "library": library.source, "params": _plain(params)}  # fmt: skip
    ml.write_learned(result, args.out, about)
    _print_learned(args.out, result, counts, source)
    return 0


def _learn_poses(recording, choice: str, keys):
    """(Trajectory, where it came from) for --poses."""
    from raspectloc_common.errors import ConfigError
    from raspectloc_common.map_learn import recording_poses
    from raspectloc_common.recording import read_info
    from raspectloc_common.trajectory import read_tum

    if choice not in ("auto", keys.LOC_POSE, keys.SIM_TRUTH):
        if not Path(choice).is_file():
            raise ConfigError(f"--poses: {choice}: neither loc/pose, sim/truth nor a TUM file")
        return read_tum(choice), choice
    if choice == "auto":
        topics = {t.topic for t in read_info(recording).topics}
        found = [k for k in (keys.LOC_POSE, keys.SIM_TRUTH) if k in topics]
        if not found:
            raise ConfigError(f"--poses: {recording} has neither {keys.LOC_POSE} nor "
                              f"{keys.SIM_TRUTH} messages: give the trajectory as a TUM file "
                              "(--poses FILE.tum, e.g. from the SLAM run)")  # fmt: skip
        choice = found[0]
    return recording_poses(recording, choice), f"{recording}:{choice}"


def _plain(params) -> dict:
    from raspectloc_common.config import to_mapping

    return to_mapping(params)


def _print_learned(out, result, counts, source: str) -> None:
    m = result.map
    hit = int(np.count_nonzero(result.hits))
    labelled = int(np.count_nonzero(result.labelled()))
    print(f"wrote {out}: {labelled} of {int(m.occupied.sum())} obstacle cells labelled "
          f"({hit} hit by a reading, the rest within the footprint); poses from {source}")  # fmt: skip
    print(f"  readings: {counts['readings']} recorded, {result.counts.get('used', 0)} used; "
          + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in sorted({**counts, **result.counts}.items())
                      if k not in ("readings", "used", "scans", "placed") and v))  # fmt: skip
    cells = m.cell_counts()
    for i, mat in enumerate(m.materials):
        segs = [s for s in result.segments if s["material"] == mat.name]
        reads = sum(s["readings"] for s in segs)
        print(f"  {mat.name:<24} {int(cells[i]):>9} cells  {len(segs):>5} segments  "
              f"{reads:>7} readings")  # fmt: skip
    for new in result.new_materials:
        print(f"  new material {new['name']!r}: mean of {new['readings']} readings unlike the "
              "library, added to the library")  # fmt: skip
    print(f"  confidence and readings per cell: {Path(out) / 'learned.npz'}")


def _import(args: argparse.Namespace) -> int:
    from raspectloc_common.cvssp import import_cvssp

    m = import_cvssp(args.src, args.out, spectra=args.spectra)
    print(f"wrote {args.out}: {m.width} x {m.height} cells at {m.resolution} m")
    return 0


def _hotel(args: argparse.Namespace) -> int:
    from raspectloc_common.hotel import make_hotel

    m = make_hotel(args.out, seed=args.seed)
    print(f"wrote {args.out}: {m.width} x {m.height} cells at {m.resolution} m")
    return 0


def summary(m: MaterialMap) -> dict:
    """The ``map show --json`` document."""
    counts = m.cell_counts()
    return {
        "width": m.width,
        "height": m.height,
        "resolution": m.resolution,
        "origin": list(m.origin),
        "materials": [
            {
                "name": mat.name,
                "index": mat.spectrum,
                "cells": int(counts[i]),
                "colour": list(mat.colour),
            }
            for i, mat in enumerate(m.materials)
        ],  # fmt: skip
        "free_cells": int(m.free.sum()),
        "spectra": {
            "count": len(m.spectrum_names),
            "bins": m.axis.n,
            "axis_min": m.axis.min,
            "axis_max": m.axis.max,
            "names": list(m.spectrum_names),
        },  # fmt: skip
    }


def _show(args: argparse.Namespace) -> int:
    doc = summary(MaterialMap.load(args.dir))
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        print()
        return 0
    w, h, r = doc["width"], doc["height"], doc["resolution"]
    print(
        f"{args.dir}: {w} x {h} cells at {r} m ({w * r:.2f} m x {h * r:.2f} m), origin {doc['origin']}"
    )
    print(f"free cells: {doc['free_cells']}")
    for mat in doc["materials"]:
        idx = "-" if mat["index"] is None else mat["index"]
        print(
            f"  {mat['name']:<24} spectrum {idx!s:>3}  {mat['cells']:>9} cells  rgb {mat['colour']}"
        )
    s = doc["spectra"]
    print(f"spectra: {s['count']} x {s['bins']} bins, {s['axis_min']:g}-{s['axis_max']:g} cm^-1")
    return 0


def _query(args: argparse.Namespace) -> int:
    if len(args.coords) % 2:
        print("raspectloc map query: error: coordinates come in X Y pairs", file=sys.stderr)
        return 2
    m = MaterialMap.load(args.dir)
    xy = np.asarray(args.coords, dtype=float).reshape(-1, 2)
    legend, free = m.legend_at(xy), m.is_free_at(xy)
    cells = m.world_to_cell(xy)
    inside = m.in_bounds(cells)
    rows = [
        {"x": float(p[0]), "y": float(p[1]), "cell": [int(c[0]), int(c[1])] if ok else None,
         "material": m.materials[k].name if k >= 0 else None,
         "spectrum": m.materials[k].spectrum if k >= 0 else None, "free": bool(f)}
        for p, c, ok, k, f in zip(xy, cells, inside, legend, free, strict=True)
    ]  # fmt: skip
    if args.json:
        json.dump(rows, sys.stdout, indent=2)
        print()
        return 0
    for row in rows:
        state = "free" if row["free"] else ("outside" if row["cell"] is None else "not free")
        print(f"({row['x']:g}, {row['y']:g}) cell {row['cell']}: {row['material'] or '-'}, {state}")
    return 0
