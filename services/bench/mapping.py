"""Your own building: a material map learned from a mapping run (issue 15), against the painted map.

Simulation on the CVSSP BA00 floor:

1. import the CVSSP map (the painted map: materials painted by hand, its library the dataset's
   spectra) and the authors' Gazebo world of the floor (registered to the map);
2. strip the painted map to an occupancy grid: ``map export-occupancy`` (map_server YAML +
   PGM), read back through ``map import-occupancy``: every obstacle of material ``unknown``;
3. per world the simulator casts its rays in (the painted map itself: world = map, a
   self-consistent simulation; the Gazebo world: an independent world), a mapping run along
   tour 1 with the ``field`` preset, learned (``raspectloc_common.map_learn``, the code path of
   ``map learn``, fed the scenario's scans instead of a recording's) twice:
   - with the simulator's truth poses;
   - with the localiser's own poses: the filter run over the same scans on the occupancy grid
     (range only, the lidar: the grid has no materials yet), from a known start, its pose at
     every odometry sample rebuilt as ``loc/pose`` publishes it between updates (the last
     update's map->odom correction applied to the odometry);
   scored by the share of observed wall cells labelled with the painted map's material, and
   by how many of tours 0 and 2's probe rays end on a labelled cell (``ray_coverage``);
4. localisation on tours 0 and 2 (``field`` preset, coarse start) with the painted map and
   each learned map, in the same world, same seeds: ATE side by side.

The library is the painted map's (``--library`` a map folder, as a user with a library from
``raspectloc library`` would pass it); the learned maps' geometry is the painted map's, so
painted and learned maps differ only in their materials.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.bench._pool import run_jobs
from services.bench.report import (
    Report,
    RunFiles,
    markdown_table,
    median_spread,
)

MAPPING_TOUR = 1
SIGMA = (2.0, 2.0, 2.0)
MAPPING_SIGMA = (0.1, 0.1, 0.1)  # a mapping run starts where the user put the robot
WORLDS = {"world = painted map": None, "Gazebo world": "gazebo"}
MAPS = ("painted", "learned, truth poses", "learned, localiser poses")
CONFIGS: dict[str, dict[str, Any]] = {
    "materials, beam": {"eps_range": 0.0, "eps_material": 1.0},
    "combined 0.5/0.5": {"eps_range": 0.5, "eps_material": 0.5},
}
TARGET_RATIO, TARGET_ATE = 1.5, 0.05
OPTIONS = ("dataset", "tours", "seeds", "worlds", "preset", "particles", "function",
           "duration_s", "workers", "report")  # fmt: skip


def _world(folders: dict[str, str], world: str) -> Any:
    from raspectloc_common.material_map import MaterialMap

    key = WORLDS[world]
    return MaterialMap.load(folders["painted" if key is None else key])


def _truth(dataset: str, tour: int, duration_s: float | None) -> Any:
    from raspectloc_common.trajectory import read_tum

    truth = read_tum(Path(dataset) / "groundtruth" / f"tour{tour}.tum")
    if duration_s is not None:
        truth = truth.between(truth.stamps[0], truth.stamps[0] + duration_s)
    return truth


def scan_readings(scenario: Any) -> Any:
    """The scenario's probe scans as ``map_learn.ScanReadings`` (what a recording yields)."""
    from raspectloc_common.map_learn import ScanReadings

    for i in range(len(scenario)):
        r = scenario.scan(i)
        valid = None if r.saturated is None else ~r.saturated
        yield ScanReadings(r.stamps, r.bearings, r.ranges, r.spectra, r.has_spectrum, r.axis, valid)


def localiser_poses(estimate: Any, odometry: Any) -> Any:
    """The localiser's pose at every odometry sample after its first update: the last
    update's estimate composed with the odometry's motion since (what loc/pose publishes)."""
    from raspectloc_common.geometry import compose, interpolate_poses, relative
    from raspectloc_common.trajectory import Trajectory

    t_upd = np.clip(estimate.stamps, odometry.stamps[0], odometry.stamps[-1])
    odo_at = interpolate_poses(odometry.stamps, odometry.poses, t_upd)
    sel = odometry.stamps >= estimate.stamps[0]
    t = odometry.stamps[sel]
    k = np.searchsorted(estimate.stamps, t, side="right") - 1
    poses = compose(estimate.poses[k], relative(odo_at[k], odometry.poses[sel]))
    return Trajectory(t, poses, f"localiser({estimate.name})")


def label_scores(learned: Any, painted: Any, world: Any | None) -> dict[str, Any]:
    """Cells observed (hit; labelled, with the footprint) and the share labelled with the
    painted map's material (by name); cells whose painted material has no spectrum counted
    apart. With ``world`` (another world on the same grid), the share that matches the world's
    material where the world has an obstacle at that cell."""
    lm = learned.map
    names_l = np.array([m.name for m in lm.materials] + ["-"])[lm.legend_id]
    names_p = np.array([m.name for m in painted.materials] + ["-"])[painted.legend_id]
    has_spec = painted.material_id >= 0
    out: dict[str, Any] = {"occupied": int(painted.occupied.sum())}
    for kind, cells in (("hit", learned.hits > 0), ("labelled", learned.labelled())):
        scored = cells & has_spec
        out[kind] = {"cells": int(cells.sum()), "scored": int(scored.sum()),
                     "right": int(np.sum(scored & (names_l == names_p))),
                     "no_painted_spectrum": int(np.sum(cells & ~has_spec)),
                     "unknown": int(np.sum(cells & (lm.material_id < 0)))}  # fmt: skip
        if world is not None:
            names_w = np.array([m.name for m in world.materials] + ["-"])[world.legend_id]
            there = cells & (world.material_id >= 0)
            out[kind]["world_scored"] = int(there.sum())
            out[kind]["world_right"] = int(np.sum(there & (names_l == names_w)))
    out["new_materials"] = learned.new_materials
    out["readings"] = learned.counts
    return out


def ray_coverage(grid: Any, truth: Any, preset: Any) -> dict[str, Any]:
    """What a tour's probe rays (from the truth, the preset's schedule and nominal mount) end
    on in ``grid``: rays that hit an obstacle within range, and the share of those whose cell
    has a spectrum (a labelled cell; the rest end on ``unknown``)."""
    from raspectloc_common.geometry import compose, interpolate_poses
    from raspectloc_common.sim.scenario import build_schedule

    sched = build_schedule(preset.scan, float(truth.stamps[0]), float(truth.stamps[-1]),
                           preset.probe.integration_time_s)  # fmt: skip
    stamps, bearings = sched.stamps.ravel(), sched.bearings.ravel()
    poses = interpolate_poses(truth.stamps, truth.poses, stamps)
    mount = np.array([preset.mount.nominal[0], preset.mount.nominal[1], 0.0])
    origins = compose(poses, mount)[:, :2]
    hits = grid.cast_rays(origins, poses[:, 2] + bearings, preset.probe.max_range_m)
    hit = hits.cell[:, 0] >= 0
    labelled = hit & (hits.material >= 0)
    return {"rays": int(stamps.size), "hit": int(hit.sum()), "labelled": int(labelled.sum())}


@dataclass(frozen=True)
class MappingJob:
    world: str
    seed: int
    dataset: str
    folders: tuple[tuple[str, str], ...]
    preset: str
    particles: int
    function: str
    duration_s: float | None
    work: str

    def label(self) -> str:
        return f"mapping run, {self.world}, seed {self.seed}"


def run_mapping(job: MappingJob) -> dict[str, Any]:
    """Learn the two maps of one world (truth poses, localiser poses); save them under work."""
    from raspectloc_common import map_learn as ml
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams

    t0 = time.perf_counter()
    folders = dict(job.folders)
    painted = MaterialMap.load(folders["painted"])
    grid = MaterialMap.load(folders["occupancy"])
    world = _world(folders, job.world)
    library = ml.library_from(folders["painted"])
    # The mapping run's localiser knows the occupancy grid and the library, no materials yet.
    filter_map = ml.build_map(grid, library, np.full(grid.occupied.shape, -1), [], [], [])
    preset = load_preset(job.preset)
    truth = _truth(job.dataset, MAPPING_TOUR, job.duration_s)
    scenario = Scenario.build(filter_map, truth, preset, job.seed, True, world)
    params = ml.LearnParams(function=job.function, max_range=preset.probe.max_range_m,
                            probe_mount=tuple(preset.mount.nominal))  # fmt: skip
    row: dict[str, Any] = {"world": job.world, "seed": job.seed, "maps": {}}
    run = run_scenario(scenario, filter_params_for(preset, particles=job.particles,
                                                   eps_range=1.0, eps_material=0.0),
                       PreprocessingParams(), InitialPose(MAPPING_SIGMA))  # fmt: skip
    row["mapping_localiser_ate"] = run.report["metrics"]["ate"]["translation_m"]
    poses = {"learned, truth poses": scenario.truth,
             "learned, localiser poses": localiser_poses(run.estimate, scenario.odometry)}  # fmt: skip
    other_world = None if WORLDS[job.world] is None else world
    for name, trajectory in poses.items():
        t1 = time.perf_counter()
        counts: Counter = Counter()
        placed = ml.place_readings(scan_readings(scenario), trajectory, params, counts)
        learned = ml.learn_map(grid, library, placed, params)
        folder = Path(job.work) / f"{job.world}-{name}-{job.seed}".replace(" ", "_").replace(
            ",", ""
        )
        ml.write_learned(learned, folder, {"poses": name, "world": job.world})
        row["maps"][name] = {"folder": str(folder), "learn_s": time.perf_counter() - t1,
                             "placing": dict(counts),
                             **label_scores(learned, painted, other_world)}  # fmt: skip
        row["maps"][name]["coverage"] = {
            str(t): ray_coverage(learned.map, _truth(job.dataset, t, job.duration_s), preset)
            for t in (0, 2)
        }
    row["wall_s"] = time.perf_counter() - t0
    return row


@dataclass(frozen=True)
class LocaliseJob:
    world: str
    map_name: str
    map_folder: str
    tour: int
    seed: int
    dataset: str
    folders: tuple[tuple[str, str], ...]
    preset: str
    particles: int
    function: str
    duration_s: float | None

    def label(self) -> str:
        return f"{self.world}, {self.map_name}, tour {self.tour}, seed {self.seed}"


def run_localise(job: LocaliseJob) -> dict[str, Any]:
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams

    t0 = time.perf_counter()
    grid = MaterialMap.load(job.map_folder)
    world = _world(dict(job.folders), job.world)
    preset = load_preset(job.preset)
    scenario = Scenario.build(grid, _truth(job.dataset, job.tour, job.duration_s), preset,
                              job.seed, False, world)  # fmt: skip
    row: dict[str, Any] = {"world": job.world, "map": job.map_name, "tour": job.tour,
                           "seed": job.seed, "runs": {}}  # fmt: skip
    for name, overrides in CONFIGS.items():
        params = filter_params_for(preset, particles=job.particles, function=job.function,
                                   **overrides)  # fmt: skip
        r = run_scenario(scenario, params, PreprocessingParams(), InitialPose(SIGMA)).report
        row["runs"][name] = {"ate": r["metrics"]["ate"]["translation_m"],
                             "final_error_m": r["final_error_m"], "updates": r["updates"]}  # fmt: skip
    row["wall_s"] = time.perf_counter() - t0
    return row


def _execute(jobs: list, run_job, workers: int, partial: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()

    def finished(k: int, job: Any, row: dict[str, Any]) -> None:
        rows.append(row)
        with partial.open("a", encoding="utf-8") as f:
            f.write(json.dumps(row, default=float) + "\n")
        elapsed = time.perf_counter() - start
        print(f"[{k}/{len(jobs)}] {job.label()} ({row['wall_s']:.0f} s); elapsed "
              f"{elapsed / 60:.1f} min", file=sys.stderr, flush=True)  # fmt: skip

    run_jobs(jobs, run_job, workers, finished)
    return rows


def prepare_folders(dataset: Path, work: Path, gazebo: bool) -> tuple[dict[str, str], Any]:
    """Painted map, occupancy round trip (export-occupancy -> import-occupancy), Gazebo world."""
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.occupancy import import_occupancy, write_map_server

    painted = import_cvssp(dataset, work / "painted")
    write_map_server(painted, work / "occupancy-grid" / "cvssp.yaml")
    grid, _ = import_occupancy(work / "occupancy-grid" / "cvssp.yaml", work / "occupancy")
    if not (np.array_equal(grid.occupied, painted.occupied)
            and np.array_equal(grid.unknown, painted.unknown)):  # fmt: skip
        raise RuntimeError("the occupancy round trip changed the grid (internal error)")
    folders = {"painted": str(work / "painted"), "occupancy": str(work / "occupancy")}
    imported = None
    if gazebo:
        from raspectloc_common.world.gazebo import import_gazebo

        imported = import_gazebo(dataset / "gazebo" / "BA00_world.sdf", work / "gazebo",
                                 work / "painted")  # fmt: skip
        folders["gazebo"] = str(work / "gazebo")
    return folders, imported


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True,
                        help="CVSSP BA00 dataset folder (e.g. ../shared/datasets/cvssp-ba00)")  # fmt: skip
    parser.add_argument("--tours", type=int, nargs="+", default=[0, 2],
                        help="localisation tours (default 0 2; the mapping run is tour 1)")  # fmt: skip
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="seeds of the localisation runs (medians over these); the mapping "
                        "run uses the first")  # fmt: skip
    parser.add_argument("--worlds", nargs="+", choices=list(WORLDS), default=list(WORLDS),
                        metavar="WORLD", help="; ".join(WORLDS))  # fmt: skip
    parser.add_argument("--preset", default="field", help="simulation preset (default field)")
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--function", default="modl2", help="similarity function (default modl2)")
    parser.add_argument("--duration-s", type=float, default=None,
                        help="cut each tour to its first N seconds (for quick checks)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--report", type=Path, default=None,
                        help="report path (default benchmarks/reports/<date>-mapping.md)")  # fmt: skip


def _check(args: argparse.Namespace) -> None:
    from raspectloc_common.errors import ConfigError
    from raspectloc_common.similarity import FUNCTIONS

    if any(t not in (0, 1, 2) for t in args.tours):
        raise ConfigError(f"--tours: the dataset has tours 0, 1, 2, got {args.tours}")
    if not args.seeds or any(s < 0 for s in args.seeds):
        raise ConfigError(f"--seeds: seeds must be >= 0, got {args.seeds}")
    for name in ("particles", "workers"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name}: must be >= 1, got {getattr(args, name)}")
    if args.duration_s is not None and not args.duration_s > 0:
        raise ConfigError(f"--duration-s: must be > 0 [s], got {args.duration_s}")
    if args.function not in FUNCTIONS:
        raise ConfigError(f"--function: {args.function!r} is not one of {', '.join(FUNCTIONS)}")
    if not (Path(args.dataset) / "groundtruth").is_dir():
        raise ConfigError(f"--dataset: {args.dataset} has no groundtruth/ folder (expected the "
                          "CVSSP BA00 dataset)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from services.bench._mapping_report import sections

    _check(args)
    files, command = RunFiles.for_run(args, "mapping", OPTIONS)
    report_path, raw = files.report, files.raw
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raspectloc-bench-mapping-") as tmp:
        folders, imported = prepare_folders(Path(args.dataset), Path(tmp),
                                            "Gazebo world" in args.worlds)  # fmt: skip
        pairs = tuple(folders.items())
        common = (str(args.dataset), pairs, args.preset, args.particles, args.function,
                  args.duration_s)  # fmt: skip
        mjobs = [MappingJob(w, args.seeds[0], *common, tmp) for w in args.worlds]
        print(f"bench mapping: {len(mjobs)} mapping runs", file=sys.stderr, flush=True)
        mapping = _execute(mjobs, run_mapping, args.workers, files.partial)
        ljobs = []
        for row in sorted(mapping, key=lambda r: list(WORLDS).index(r["world"])):
            maps = {
                "painted": folders["painted"],
                **{k: v["folder"] for k, v in row["maps"].items()},
            }
            for name in MAPS:
                for tour in args.tours:
                    for seed in args.seeds:
                        ljobs.append(LocaliseJob(row["world"], name, maps[name], tour, seed,
                                                 *common))  # fmt: skip
        print(f"bench mapping: {len(ljobs)} localisation scenarios, {len(ljobs) * len(CONFIGS)} "
              "filter runs", file=sys.stderr, flush=True)  # fmt: skip
        loc = _execute(ljobs, run_localise, args.workers, files.partial)
    rows = [{"kind": "mapping", **r} for r in mapping] + [{"kind": "localise", **r} for r in loc]
    files.finish(rows, default=float)
    elapsed = time.perf_counter() - start
    report = Report("Your own building: a learned material map (raspectloc bench mapping)", command)
    for heading, lines in sections(mapping, loc, args, imported, elapsed, raw):
        report.add(heading, lines)
    report.write(report_path)
    print(f"wrote {report_path}, {raw.name} ({elapsed / 60:.1f} min)")
    return 0


def ate_table(loc: list[dict[str, Any]], worlds: list[str], tours: list[int]) -> list[str]:
    headers = ["world", "configuration", "map", *[f"tour {t}" for t in tours]]
    out = []
    for world in worlds:
        for config in CONFIGS:
            for name in MAPS:
                cells = []
                for tour in tours:
                    vals = [r["runs"][config]["ate"]["rmse"] for r in loc
                            if r["world"] == world and r["map"] == name and r["tour"] == tour]  # fmt: skip
                    cells.append(median_spread(vals, 3))
                out.append([world, config, name, *cells])
    return markdown_table(headers, out)
