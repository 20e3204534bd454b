"""The world is not the map: what the simulated readings look like to the filter, and the first
accuracy table of the unchanged filter when the world it is simulated in is not its map.

Imports the CVSSP BA00 map and the authors' Gazebo world of that floor (``raspectloc world
import-gazebo``, registered to the map) into a scratch folder, then for each setting:

  - ``paper / world = map``: the paper preset cast in the map itself (self-consistent: the
    figures every earlier report quotes);
  - ``paper / Gazebo world``: the paper preset (library spectra, idealised timing) cast in the
    Gazebo world;
  - ``field / Gazebo world``: the realistic robot (instrument spectra, physical timing, clock
    offset, mount offset, wheel odometry) in the Gazebo world;

measures how often the most likely library material of a reading (the filter's own
preprocessing and similarity, argmax over the map's library) is the material the ray really
hit, per range band, and runs the filter (1,000 particles, coarse start sigma 2 m / 2 m / 2 rad)
in four configurations: materials only with the beam model, materials only with the
likelihood field and ranges (as the paper ran it), range only (AMCL), combined 0.5/0.5.
Nothing is tuned: this is the baseline the next issue must beat.

A reading's true material is the world's material at the hit cell, matched to the map's
library by name; a hit on a material the library lacks (the world's ``unknown`` obstacles, the
map's stairs or misc) can never be identified and is counted apart.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from raspectloc_common.errors import ConfigError
from services.bench._pool import run_jobs
from services.bench.report import (
    Report,
    RunFiles,
    markdown_table,
    median_spread,
)

TOURS = (0, 1, 2)
SIGMA = (2.0, 2.0, 2.0)
BANDS = ((0.0, 1.0), (1.0, 3.0), (3.0, 6.0), (6.0, 12.0))
# name -> (preset, world key: None = the map itself)
SETTINGS: dict[str, tuple[str, str | None]] = {
    "paper / world = map": ("paper", None),
    "paper / Gazebo world": ("paper", "gazebo"),
    "field / Gazebo world": ("field", "gazebo"),
}
# name -> FilterParams overrides; every configuration runs on a scenario with ranges simulated
CONFIGS: dict[str, dict[str, Any]] = {
    "materials, beam": {"eps_range": 0.0, "eps_material": 1.0, "material_model": "beam"},
    "materials, likelihood field + ranges": {
        "eps_range": 0.0, "eps_material": 1.0, "material_model": "likelihood_field",
    },
    "range only (AMCL)": {"eps_range": 1.0, "eps_material": 0.0},
    "combined 0.5/0.5": {"eps_range": 0.5, "eps_material": 0.5},
}  # fmt: skip
OPTIONS = ("dataset", "tours", "seeds", "settings", "particles", "function", "duration_s",
           "id_readings", "workers", "report")  # fmt: skip


@dataclass(frozen=True)
class Job:
    """One scenario (setting, tour, seed): identification counts and/or filter runs on it."""

    setting: str
    tour: int
    seed: int
    dataset: str
    folders: tuple[tuple[str, str], ...]  # (key, folder): "map", "gazebo"
    particles: int
    function: str
    duration_s: float | None
    id_readings: int
    run_filter: bool = True

    def label(self) -> str:
        return f"{self.setting} tour {self.tour} seed {self.seed}"


def _folder(job: Job, key: str) -> str:
    return dict(job.folders)[key]


def _scenario(job: Job) -> Any:
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.trajectory import read_tum

    preset_name, world_key = SETTINGS[job.setting]
    grid = MaterialMap.load(_folder(job, "map"))
    world = None if world_key is None else MaterialMap.load(_folder(job, world_key))
    truth = read_tum(Path(job.dataset) / "groundtruth" / f"tour{job.tour}.tum")
    if job.duration_s is not None:
        truth = truth.between(truth.stamps[0], truth.stamps[0] + job.duration_s)
    return Scenario.build(grid, truth, load_preset(preset_name), job.seed, True, world)


def identification(scenario: Any, function: str, max_readings: int) -> dict[str, Any]:
    """Per range band: readings with a spectrum, how many have a true material in the map's
    library, and how many of those the argmax of the similarity gets right.

    Scans are taken evenly over the tour until about ``max_readings`` readings with a spectrum.
    """
    from raspectloc_common.similarity import Similarity
    from raspectloc_common.spectra import PreprocessingParams, Preprocessor

    grid, world = scenario.map, scenario.world_map
    pre = Preprocessor(PreprocessingParams(), grid.axis)
    sim = Similarity(function, pre.apply(np.array(grid.spectra)), grid.axis)
    names = list(grid.spectrum_names)
    # world spectrum index -> map spectrum index (-1: the library has no such material)
    to_map = np.array([names.index(n) if n in names else -1 for n in world.spectrum_names] + [-1])
    per_scan = max(1, int(np.mean(scenario.schedule.stamps.shape[1])))
    step = max(1, len(scenario) * per_scan // max(1, 2 * max_readings))
    # per band: with spectrum, true material in the library, identified, as the map predicts
    counts = np.zeros((len(BANDS), 4), dtype=np.int64)
    nominal_yaw = scenario.preset.mount.nominal[2]
    max_range = scenario.preset.probe.max_range_m
    confusion: dict[str, dict[str, int]] = {}
    seen = 0
    for i in range(0, len(scenario), step):
        r = scenario.scan(i)
        has = r.has_spectrum
        if not has.any():
            continue
        processed = pre.apply(r.spectra[has])
        # A spectrum the preprocessing flattens to zero gives the filter no evidence (it drops
        # it, as here): it counts as not identified.
        usable = np.any(processed > 0, axis=1)
        guess = np.full(processed.shape[0], -2)
        if usable.any():
            guess[usable] = np.argmax(sim.likelihood(processed[usable], validate=False), axis=1)
        truth = to_map[r.truth_material[has]]
        # What the map predicts along the same ray from the true pose: what the filter needs to
        # see at the true pose for the reading to support it.
        pose = r.truth_poses[has]
        angle = pose[:, 2] + r.bearings[has] - nominal_yaw
        predicted = grid.cast_rays(pose[:, :2], angle, max_range).material
        band = np.searchsorted([b[1] for b in BANDS], r.truth_range[has], side="left")
        band = np.minimum(band, len(BANDS) - 1)
        for b in range(len(BANDS)):
            sel = band == b
            counts[b, 0] += int(sel.sum())
            counts[b, 1] += int((sel & (truth >= 0)).sum())
            counts[b, 2] += int((sel & (truth >= 0) & (guess == truth)).sum())
            counts[b, 3] += int((sel & (guess == predicted)).sum())
        for t, g in zip(r.truth_material[has], guess, strict=True):
            row = confusion.setdefault(world.spectrum_names[t], {})
            label = names[g] if g >= 0 else "(no evidence)"
            row[label] = row.get(label, 0) + 1
        seen += int(has.sum())
        if seen >= max_readings:
            break
    return {"bands": counts.tolist(), "confusion": confusion, "readings": seen}


def run_job(job: Job) -> dict[str, Any]:
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.spectra import PreprocessingParams

    t0 = time.perf_counter()
    scenario = _scenario(job)
    row: dict[str, Any] = {"setting": job.setting, "tour": job.tour, "seed": job.seed,
                           "world": scenario.report()["world"], "runs": {}}  # fmt: skip
    if job.id_readings > 0:
        row["identification"] = identification(scenario, job.function, job.id_readings)
    if job.run_filter:
        for name, overrides in CONFIGS.items():
            params = filter_params_for(
                scenario.preset, particles=job.particles, function=job.function, **overrides
            )
            result = run_scenario(scenario, params, PreprocessingParams(), InitialPose(SIGMA))
            r = result.report
            row["runs"][name] = {
                "ate": r["metrics"]["ate"]["translation_m"],
                "final_error_m": r["final_error_m"],
                "updates": r["updates"],
                "filter_wall_s": r["timing"]["filter_wall_s"],
            }
    row["wall_s"] = time.perf_counter() - t0
    return row


def execute(jobs: list[Job], workers: int, partial: Path | None = None) -> list[dict[str, Any]]:
    """Run the jobs (``workers`` processes), one progress line per finished job on stderr."""
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()

    def finished(k: int, job: Job, row: dict[str, Any]) -> None:
        rows.append(row)
        if partial is not None:
            with partial.open("a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")
        elapsed = time.perf_counter() - start
        eta = elapsed / k * (len(jobs) - k)
        ate = ", ".join(f"{n} {v['ate']['rmse']:.3f}" for n, v in row["runs"].items())
        print(f"[{k}/{len(jobs)}] {job.label()}: ATE RMSE {ate or '-'} m; elapsed "
              f"{elapsed / 60:.1f} min, ETA {eta / 60:.1f} min", file=sys.stderr, flush=True)  # fmt: skip

    run_jobs(jobs, run_job, workers, finished)
    return rows


def identification_table(rows: list[dict[str, Any]], settings: list[str]) -> list[str]:
    headers = ["setting", "readings", *[f"{lo:g}-{hi:g} m" for lo, hi in BANDS], "all",
               "true material not in library", "= the map's material at the true pose"]  # fmt: skip
    out = []
    for setting in settings:
        total = np.zeros((len(BANDS), 4), dtype=np.int64)
        for row in rows:
            if row["setting"] == setting and "identification" in row:
                total += np.array(row["identification"]["bands"], dtype=np.int64)
        cells = [_pct(c, n) for _, n, c, _ in total]
        n_spec, n_all, c_all, c_map = total.sum(axis=0)
        out.append([setting, int(n_spec), *cells, _pct(c_all, n_all),
                    _pct(n_spec - n_all, n_spec), _pct(c_map, n_spec)])  # fmt: skip
    return markdown_table(headers, out)


def _pct(k: int, n: int) -> str:
    return "-" if n == 0 else f"{100.0 * k / n:.1f} % ({int(n)})"


def accuracy_table(rows: list[dict[str, Any]], settings: list[str], tours: list[int]) -> list[str]:
    headers = ["setting", "configuration", *[f"tour {t}" for t in tours]]
    out = []
    for setting in settings:
        for config in CONFIGS:
            cells = []
            for tour in tours:
                vals = [r["runs"][config]["ate"]["rmse"] for r in rows
                        if r["setting"] == setting and r["tour"] == tour and config in r["runs"]]  # fmt: skip
                cells.append(median_spread(vals, 3))
            out.append([setting, config, *cells])
    return markdown_table(headers, out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True,
                        help="CVSSP BA00 dataset folder (e.g. ../shared/datasets/cvssp-ba00)")  # fmt: skip
    parser.add_argument("--tours", type=int, nargs="+", default=list(TOURS), help="tours 0-2")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="seeds of the filter runs (medians over these)")  # fmt: skip
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS),
                        metavar="SETTING", help="which (preset, world) settings: " + "; ".join(SETTINGS))  # fmt: skip
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--function", default="modl2", help="similarity function (default modl2)")
    parser.add_argument("--duration-s", type=float, default=None,
                        help="cut each tour to its first N seconds (for quick checks)")  # fmt: skip
    parser.add_argument("--id-readings", type=int, default=20000,
                        help="readings with a spectrum per (setting, tour) for the identification table")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--report", type=Path, default=None,
                        help="report path (default benchmarks/reports/<date>-world.md)")  # fmt: skip


def check_arguments(args: argparse.Namespace) -> None:
    if args.id_readings < 0:
        raise ConfigError(f"--id-readings: must be >= 0, got {args.id_readings}")
    check_run_arguments(args)


def check_run_arguments(args: argparse.Namespace) -> None:
    """The checks every CVSSP tour benchmark shares: tours, seeds, particles, workers,
    duration, similarity function and the dataset folder (with the Gazebo world)."""
    bad = [t for t in args.tours if t not in TOURS]
    if bad:
        raise ConfigError(f"--tours: no tour {bad[0]} (the dataset has 0, 1, 2)")
    if not args.seeds or any(s < 0 for s in args.seeds):
        raise ConfigError(f"--seeds: seeds must be >= 0, got {args.seeds}")
    for name in ("particles", "workers"):
        if getattr(args, name) < 1:
            raise ConfigError(f"--{name}: must be >= 1, got {getattr(args, name)}")
    if args.duration_s is not None and not args.duration_s > 0:
        raise ConfigError(f"--duration-s: must be > 0 [s], got {args.duration_s}")
    from raspectloc_common.similarity import FUNCTIONS

    if args.function not in FUNCTIONS:
        raise ConfigError(f"--function: {args.function!r} is not one of {', '.join(FUNCTIONS)}")
    sdf = Path(args.dataset) / "gazebo" / "BA00_world.sdf"
    if not (Path(args.dataset) / "groundtruth").is_dir() or not sdf.is_file():
        raise ConfigError(f"--dataset: {args.dataset} has no groundtruth/ folder or no "
                          "gazebo/BA00_world.sdf (expected the CVSSP BA00 dataset)")  # fmt: skip


def prepare_folders(dataset: Path, work: Path) -> tuple[tuple[tuple[str, str], ...], Any]:
    """Import the CVSSP map and the Gazebo world into ``work``; returns folders and the import."""
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.world.gazebo import import_gazebo

    map_dir, world_dir = work / "cvssp", work / "cvssp-gazebo"
    import_cvssp(dataset, map_dir)
    imported = import_gazebo(dataset / "gazebo" / "BA00_world.sdf", world_dir, map_dir)
    return (("map", str(map_dir)), ("gazebo", str(world_dir))), imported


def plan_jobs(args: argparse.Namespace, folders: tuple[tuple[str, str], ...]) -> list[Job]:
    """One job per (setting, tour, seed); the identification runs on the first seed only."""
    jobs = []
    for setting in args.settings:
        for tour in args.tours:
            for k, seed in enumerate(args.seeds):
                jobs.append(Job(setting, tour, seed, str(args.dataset), folders, args.particles,
                                args.function, args.duration_s,
                                args.id_readings if k == 0 else 0))  # fmt: skip
    return jobs


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    files, command = RunFiles.for_run(args, "world", OPTIONS)
    report_path, raw = files.report, files.raw
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raspectloc-bench-world-") as tmp:
        folders, imported = prepare_folders(Path(args.dataset), Path(tmp))
        jobs = plan_jobs(args, folders)
        print(f"bench world: {len(jobs)} jobs, {len(jobs) * len(CONFIGS)} filter runs, "
              f"{args.workers} workers", file=sys.stderr, flush=True)  # fmt: skip
        rows = execute(jobs, args.workers, partial=files.partial)
    rows.sort(key=lambda r: (list(SETTINGS).index(r["setting"]), r["tour"], r["seed"]))
    files.finish(rows)
    elapsed = time.perf_counter() - start
    report = Report("The world is not the map (raspectloc bench world)", command)
    for heading, lines in sections(rows, args, imported, elapsed, raw):
        report.add(heading, lines)
    report.write(report_path)
    print(f"wrote {report_path}, {raw.name}")
    return 0


def sections(rows, args, imported, elapsed: float, raw: Path) -> list[tuple[str, list[str]]]:
    from raspectloc_common.sim.presets import load_preset

    setup = [
        f"- dataset {args.dataset}; tours {args.tours}; seeds {args.seeds}; {args.particles} "
        f"particles; start sigma 2 m / 2 m / 2 rad; similarity {args.function}; default "
        f"preprocessing; {len(rows)} scenarios in {elapsed / 60:.1f} min ({args.workers} workers)",
        "- Gazebo world: " + "; ".join(imported.lines()[:12]),
    ]
    for name in sorted({SETTINGS[s][0] for s in args.settings}):
        p = load_preset(name)
        setup.append(f"- preset `{name}`: {p.description}")
    setup.append(f"- raw results: `{raw.name}` (one JSON line per scenario)")
    ident = [
        "Share of readings with a spectrum whose most likely library material (argmax of the "
        f"{args.function} likelihood after the filter's preprocessing) is the material the ray "
        "really hit, by the true range; in brackets the readings counted (true material in the "
        "library). `true material not in library`: readings whose true material the library "
        "does not have (never identifiable). The last column is what the filter needs: the "
        "share of readings whose most likely material is the one the MAP predicts along the "
        "same ray from the true pose (where world and map disagree, a correct identification "
        "is evidence against the true pose). Seed of the first filter run, readings sampled "
        "evenly along each tour.",
        "",
        *identification_table(rows, args.settings),
    ]
    acc = [
        "ATE RMSE [m], unaligned, median over seeds (min-max). `paper / world = map` is the "
        "self-consistent simulation of the earlier reports (world = map); the other rows are "
        "cast in the authors' Gazebo world of the floor, registered to the map. Nothing is "
        "tuned: this is the baseline of the current filter.",
        "",
        *accuracy_table(rows, args.settings, args.tours),
    ]
    return [("Setup", setup), ("Material identification", ident), ("Accuracy", acc)]
