"""Make simulated worlds that differ from the map, and compare them with it.

raspectloc world import-gazebo ...          (the authors' Gazebo world cut to a material grid)
raspectloc world perturb MAP OUT --seed N [--mislabel F] [--doors P] [--move-furniture M]
                 [--add-obstacles N] [--wall-offset M] [--keep-clear TUM ...] [--json]
raspectloc world diff WORLD MAP OUT.png [--tour TUM] [--bearings N] [--max-range M] [--json]

A world is a map folder plus world.yaml (its provenance); the simulator casts rays in it while
the filter keeps the map. 'perturb' relabels wall segments, opens doors, moves furniture, adds
objects and shifts walls; 'diff' counts the cells that differ and, along a tour, the fraction
of probe rays whose first hit has the same material in both.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from raspectloc_common.errors import ConfigError, MapError

_GAZEBO_MODULE = "services.tools._world_gazebo_cli"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    try:
        import importlib

        gazebo = importlib.import_module(_GAZEBO_MODULE)
    except ModuleNotFoundError as err:
        if err.name != _GAZEBO_MODULE:
            raise
    else:
        gazebo.add_parser(sub)
    p = sub.add_parser("perturb", help="a world made from a map by seeded perturbations")
    p.add_argument("map", help="map folder")
    p.add_argument("out", help="world folder to write (replaced if it exists)")
    p.add_argument("--seed", type=int, required=True, help="random seed (same seed, same world)")
    p.add_argument("--mislabel", type=float, default=0.0, metavar="FRACTION",
                   help="fraction of wall segments relabelled to another material (0..1)")
    p.add_argument("--doors", type=float, default=0.0, metavar="P_TOGGLE",
                   help="probability that each door is opened (0..1)")
    p.add_argument("--move-furniture", type=float, default=0.0, metavar="M",
                   help="largest furniture displacement [m]")
    p.add_argument("--add-obstacles", type=int, default=0, metavar="N",
                   help="number of new objects (0.2-0.6 m boxes and cylinders)")
    p.add_argument("--obstacle-material", default="unknown", metavar="NAME",
                   help="material of new objects: unknown (a foreign spectrum), random, or a name")
    p.add_argument("--wall-offset", type=float, default=0.0, metavar="M",
                   help="shift of every wall segment along its normal [m] (random sign)")
    p.add_argument("--wall-materials", default="wall", metavar="NAMES",
                   help="comma-separated wall material names (default: wall; else the most common)")
    p.add_argument("--keep-clear", nargs="+", default=[], metavar="TUM",
                   help="trajectories whose poses must stay free (e.g. the tours)")
    p.add_argument("--keep-clear-m", type=float, default=0.3, metavar="M",
                   help="clearance kept around those poses [m]")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p = sub.add_parser("diff", help="cells and first-hit materials that differ from the map")
    p.add_argument("world", help="world (or map) folder")
    p.add_argument("map", help="map folder")
    p.add_argument("png", help="PNG to write (both, world only, map only, mislabelled, tour)")
    p.add_argument("--tour", metavar="TUM", help="true trajectory for the first-hit agreement")
    p.add_argument("--bearings", type=int, default=36, metavar="N", help="rays per pose")
    p.add_argument("--max-range", type=float, default=12.0, metavar="M", help="probe range [m]")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")


def run(args: argparse.Namespace) -> int:
    if args.action == "perturb":
        return _perturb(args)
    if args.action == "diff":
        return _diff(args)
    world_run = getattr(args, "world_run", None)
    if world_run is None:  # pragma: no cover - argparse only offers registered actions
        raise ConfigError(f"world: unknown action {args.action!r}")
    return int(world_run(args) or 0)


def _load_map(folder: str, what: str):
    from raspectloc_common.material_map import MaterialMap

    if not Path(folder).is_dir():
        raise MapError(f"{folder}: {what} folder not found")
    return MaterialMap.load(folder)


def _perturb(args: argparse.Namespace) -> int:
    from raspectloc_common.trajectory import read_tum
    from raspectloc_common.world._folder import write_world
    from raspectloc_common.world.perturb import PerturbParams, perturb_world

    flags = {"--mislabel": "mislabel_fraction", "--doors": "door_toggle_p",
             "--move-furniture": "move_furniture_m", "--add-obstacles": "add_obstacles",
             "--wall-offset": "wall_offset_m", "--keep-clear-m": "keep_clear_m"}  # fmt: skip
    values = {field: getattr(args, flag[2:].replace("-", "_")) for flag, field in flags.items()}
    walls = tuple(n.strip() for n in args.wall_materials.split(",") if n.strip())
    try:
        params = PerturbParams(**values, wall_materials=walls or ("",),
                               obstacle_material=args.obstacle_material)  # fmt: skip
    except ValueError as err:
        field = str(err).split(":", 1)[0]
        flag = next((f for f, name in flags.items() if name == field), f"--{field}")
        flag = "--wall-materials" if field == "wall_materials" else flag
        raise ConfigError(f"{flag}: {str(err).split(':', 1)[-1].strip()}") from err
    grid = _load_map(args.map, "map")
    keep = [read_tum(path).poses for path in args.keep_clear]
    keep_clear = np.vstack(keep) if keep else None
    try:
        world, summary = perturb_world(grid, params, np.random.default_rng(args.seed), keep_clear)
    except ValueError as err:
        raise ConfigError(f"{args.map}: {err}") from err
    doc = summary.as_dict()
    meta = {"kind": "perturbed", "map": str(Path(args.map).resolve()), "seed": args.seed,
            "params": _params_doc(params), "keep_clear": list(args.keep_clear),
            "summary": doc}  # fmt: skip
    write_world(args.out, world, meta, map_folder=args.map)
    if args.json:
        json.dump({"out": args.out, **doc}, sys.stdout, indent=2)
        print()
        return 0
    print(f"wrote {args.out}: world from {args.map} (seed {args.seed})")
    print(f"  walls ({', '.join(doc['wall_materials']) or '-'}): {doc['segments_total']} segments, "
          f"{doc['segments_mislabelled']} mislabelled ({doc['cells_mislabelled']} cells), "
          f"{doc['wall_segments_offset']} offset, {doc['wall_segments_blocked']} blocked")  # fmt: skip
    print(f"  doors: {doc['doors_found']} found, {doc['doors_opened']} opened "
          f"({doc['door_cells_opened']} cells)")  # fmt: skip
    print(f"  furniture: {doc['furniture_found']} found, {doc['furniture_moved']} moved, "
          f"{doc['furniture_skipped']} skipped")  # fmt: skip
    print(f"  new objects: {doc['obstacles_added']} added, {doc['obstacles_skipped']} skipped")
    return 0


def _params_doc(params) -> dict:
    from dataclasses import asdict

    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(params).items()}


def _diff(args: argparse.Namespace) -> int:
    from raspectloc_common.trajectory import read_tum
    from raspectloc_common.world.diff import diff_world, render_diff

    if args.bearings < 1:
        raise ConfigError(f"--bearings: must be >= 1, got {args.bearings}")
    if not (math.isfinite(args.max_range) and args.max_range > 0):
        raise ConfigError(f"--max-range: must be finite and > 0, got {args.max_range}")
    world = _load_map(args.world, "world")
    grid = _load_map(args.map, "map")
    tour = read_tum(args.tour).poses if args.tour else None
    png_dir = Path(args.png).parent
    if not png_dir.is_dir():
        raise ConfigError(f"{args.png}: folder {png_dir} does not exist")
    d = diff_world(world, grid, tour, args.bearings, args.max_range)
    legend = render_diff(world, grid, args.png, tour)
    if args.json:
        json.dump({"png": args.png, **d.as_dict(),
                   "legend": {k: list(v) for k, v in legend.items()}}, sys.stdout, indent=2)  # fmt: skip
        print()
        return 0
    print(f"{args.world} vs map {args.map} on the map's {d.cells} cells:")
    print(f"  occupied in both {d.both} (same material {d.same}, mislabelled {d.mislabelled}), "
          f"world only {d.world_only}, map only {d.map_only}")  # fmt: skip
    for name, row in d.by_material.items():
        print(f"    {name:<20} map {row['map']:>8} world {row['world']:>8} same {row['same']:>8}"
              f" map-only {row['map_only']:>6} world-only {row['world_only']:>6}"
              f" relabelled {row['relabelled_from']:>6}")  # fmt: skip
    if d.rays is not None:
        r = d.rays
        print(f"  first hit along {args.tour}: {r['poses']} poses x {r['bearings']} bearings, "
              f"agreement {r['agreement']:.3f} (same material {r['same']:.3f}, neither hits "
              f"{r['neither']:.3f}, different {r['different']:.3f}, world only "
              f"{r['world_only']:.3f}, map only {r['map_only']:.3f})")  # fmt: skip
        for band in r["bands"]:
            agree = "-" if band["agreement"] is None else f"{band['agreement']:.3f}"
            print(f"    {band['band']:<10} {band['rays']:>7} rays  agreement {agree}")
    print(f"wrote {args.png}; colours:")
    for meaning, rgb in legend.items():
        print(f"    rgb {list(rgb)!s:<16} {meaning}")
    return 0
