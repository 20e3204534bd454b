"""Import, inspect, query and generate material maps.

raspectloc map import-cvssp SRC OUT [--spectra interp512|default256|rod]
raspectloc map show DIR [--json]
raspectloc map query DIR X Y [X Y ...] [--json]
raspectloc map make-hotel OUT [--seed N]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from raspectloc_common.material_map import MaterialMap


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


def run(args: argparse.Namespace) -> int:
    return {"import-cvssp": _import, "show": _show, "query": _query, "make-hotel": _hotel}[
        args.action
    ](args)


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
