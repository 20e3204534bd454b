"""``raspectloc bench realism``: the filter when the world is not the map, setting by setting.

Every number here is simulated. The settings say which world produced it:

- ``paper / world = map``: the paper preset cast in the map itself (self-consistent, the
  number of the earlier reports);
- ``paper / Gazebo world``: the paper preset in the authors' Gazebo world of the floor
  (``world import-gazebo``, registered to the map): the paper's own setting;
- ``field / Gazebo world``: the realistic robot (instrument spectra, physical timing, clock
  offset, mount error, wheel odometry with slip, lidar) in the Gazebo world;
- ``field, clean / world = map``: the field robot with its discrepancies switched off
  (no calibration shift, no fluorescence, clocks agree, mount as nominal, no slip; the wheel
  radius and track errors stay, they are the base's odometry) in the map itself, and then
  each discrepancy alone on top of it: three through ``world perturb`` (mislabelled wall
  segments, opened doors, moved furniture) and five through the preset (calibration shift,
  fluorescence, clock offset, mount error, wheel slip), so a reader sees what each costs.

Configurations (each on one scenario with ranges simulated): materials only with the beam
model; materials only with the material likelihood field and ranges (the paper's own
configuration, ``eps 0 / 1``); labels (SeDAR-style: the most likely material per reading through
a confusion matrix measured on another tour with another seed, ``raspectloc_common.labels``);
range only (AMCL); combined 0.5 / 0.5 (product fusion). 1000 particles, start sigma 2 m / 2 m /
2 rad. A run is *lost* when its final error exceeds 0.5 m.

Global localisation (``bench global``'s runs, in the same pool): the field preset, uniform start,
10 seeds, on the embedded hotel (world = map: it has no independent world) and on CVSSP (the
first 100 s of tour 0, in the Gazebo world).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, replace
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
from services.bench.world import check_run_arguments

TOURS = (0, 1, 2)
SIGMA = (2.0, 2.0, 2.0)
LOST_M = 0.5
CALIBRATION_SEED = 10_000
"""Label confusion matrices are measured on tour (t + 1) mod 3 with seed CALIBRATION_SEED + seed."""
PAPER_LF_ATE_M = 0.14
"""The paper's ATE for Mod.L2 with the material likelihood field and ranges (its Table)."""

# The field preset with its discrepancies off (see the module docstring).
_CLEAN: dict[str, Any] = {
    "instrument": {"calibration_offset_cm": 0.0, "calibration_stretch": 0.0},
    "clock": {"offset_s": 0.0, "drift_ppm": 0.0},
    "mount": {"actual": [0.10, 0.0, 0.0]},
    "odometry": {"wheel": {"slip_rate_per_m": 0.0}},
}
# Discrepancies put back one at a time (values of the field preset).
_BACK: dict[str, dict[str, Any]] = {
    "calibration shift": {"instrument": {"calibration_offset_cm": 3.0, "calibration_stretch": 0.002}},
    "fluorescence": {},  # the field preset's own per-material fluorescence
    "clock offset": {"clock": {"offset_s": 0.025, "drift_ppm": 50.0}},
    "mount error": {"mount": {"actual": [0.11, 0.0, 0.0175]}},
    "wheel slip": {"odometry": {"wheel": {"slip_rate_per_m": 0.05}}},
}  # fmt: skip
# Perturbed worlds (``world perturb`` parameters), each made from the map with seed 0.
PERTURBATIONS: dict[str, dict[str, Any]] = {
    "mislabels": {"mislabel_fraction": 0.2},
    "open doors": {"door_toggle_p": 0.5},
    "moved furniture": {"move_furniture_m": 0.5},
}


@dataclass(frozen=True)
class Setting:
    name: str
    preset: str
    world: str | None  # folder key: None = the map itself
    clean: bool = False  # the field preset with its discrepancies off
    back: str | None = None  # the one preset discrepancy put back


SETTINGS: dict[str, Setting] = {
    s.name: s
    for s in (
        Setting("paper / world = map", "paper", None),
        Setting("paper / Gazebo world", "paper", "gazebo"),
        Setting("field / Gazebo world", "field", "gazebo"),
        Setting("field, clean / world = map", "field", None, clean=True),
        *[Setting(f"field, clean + {k}", "field", k, clean=True) for k in PERTURBATIONS],
        *[Setting(f"field, clean + {k}", "field", None, clean=True, back=k) for k in _BACK],
    )
}
CONFIGS: dict[str, dict[str, Any]] = {
    "materials, beam": {"eps_range": 0.0, "eps_material": 1.0, "material_model": "beam"},
    "materials, LF + ranges": {"eps_range": 0.0, "eps_material": 1.0, "material_model": "likelihood_field"},
    "labels (SeDAR-style)": {"eps_range": 0.0, "eps_material": 1.0, "material_model": "label"},
    "range only": {"eps_range": 1.0, "eps_material": 0.0},
    "combined 0.5/0.5": {"eps_range": 0.5, "eps_material": 0.5},
    # The full product of the two sensors' likelihoods (each at its own strength): not in the
    # default run; the "combined" is 0.5 / 0.5.
    "combined 1/1": {"eps_range": 1.0, "eps_material": 1.0},
}  # fmt: skip
DEFAULT_CONFIGS = [c for c in CONFIGS if c != "combined 1/1"]
GLOBAL_MODES = ("combined", "range", "materials")
OPTIONS = ("dataset", "tours", "seeds", "settings", "configs", "particles", "function",
           "duration_s", "global_seeds", "filter", "workers", "report")  # fmt: skip


def preset_for(setting: Setting) -> Any:
    """The SimPreset of ``setting`` (the field preset's discrepancies off or one put back)."""
    from raspectloc_common.config import to_mapping
    from raspectloc_common.sim.presets import load_preset, merge_sections

    if not setting.clean:
        return load_preset(setting.preset)
    field_preset = load_preset(setting.preset)
    overrides: dict[str, Any] = json.loads(json.dumps(_CLEAN))
    if setting.back != "fluorescence":
        instrument = to_mapping(field_preset.instrument)
        materials = [dict(m, fluorescence=[0.0, 0.0]) for m in instrument["materials"]]
        default = dict(instrument["default_optics"], fluorescence=[0.0, 0.0])
        overrides["instrument"].update(materials=materials, default_optics=default)
    if setting.back is not None:
        overrides = merge_sections(overrides, _BACK[setting.back])
    return load_preset(setting.preset, overrides)


@dataclass(frozen=True)
class Job:
    """One scenario (setting, tour, seed) and every configuration run on it."""

    setting: str
    tour: int
    seed: int
    dataset: str
    folders: tuple[tuple[str, str], ...]
    particles: int
    function: str
    duration_s: float | None
    configs: tuple[str, ...]
    overrides: tuple[tuple[str, Any], ...] = ()

    def label(self) -> str:
        return f"{self.setting} tour {self.tour} seed {self.seed}"


def _scenario(job: Job, tour: int, seed: int) -> Any:
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.trajectory import read_tum

    setting = SETTINGS[job.setting]
    folders = dict(job.folders)
    grid = MaterialMap.load(folders["map"])
    world = None if setting.world is None else MaterialMap.load(folders[setting.world])
    truth = read_tum(Path(job.dataset) / "groundtruth" / f"tour{tour}.tum")
    if job.duration_s is not None:
        truth = truth.between(truth.stamps[0], truth.stamps[0] + job.duration_s)
    return Scenario.build(grid, truth, preset_for(setting), seed, True, world)


def run_job(job: Job) -> dict[str, Any]:
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.labels import measure_confusion
    from raspectloc_common.mcl.sensors import MaterialLabelModelParams
    from raspectloc_common.spectra import PreprocessingParams

    t0 = time.perf_counter()
    scenario = _scenario(job, job.tour, job.seed)
    # Every configuration reads the same scans: synthesise each once (a paper tour's scans used
    # by the filter are a few hundred MB at most).
    object.__setattr__(scenario, "scan", functools.cache(scenario.scan))
    row: dict[str, Any] = {"setting": job.setting, "tour": job.tour, "seed": job.seed,
                           "world": scenario.report()["world"], "runs": {},
                           "library": list(scenario.map.spectrum_names)}  # fmt: skip
    for name in job.configs:
        params = filter_params_for(
            scenario.preset, particles=job.particles, function=job.function,
            **{**CONFIGS[name], **dict(job.overrides)},
        )  # fmt: skip
        if params.material_model == "label":
            calibration = _scenario(job, (job.tour + 1) % 3, CALIBRATION_SEED + job.seed)
            counts = measure_confusion(calibration, params)
            row["confusion"] = counts.tolist()
            label = MaterialLabelModelParams(confusion=tuple(map(tuple, counts)))
            params = replace(params, material_label=label)
        result = run_scenario(scenario, params, PreprocessingParams(), InitialPose(SIGMA))
        r = result.report
        poses = result.estimate.poses
        row["runs"][name] = {
            "ate_rmse": r["metrics"]["ate"]["translation_m"]["rmse"],
            "final_error_m": r["final_error_m"],
            "finite": bool(np.all(np.isfinite(poses))),
            "nees": r["consistency"].get("nees_2d_mean_converged"),
            "ess": r["consistency"].get("ess_ratio_median"),
            "updates": r["updates"],
            "counters": {k: v for k, v in r["counters"].items() if v},
            "filter_wall_s": r["timing"]["filter_wall_s"],
        }
    row["wall_s"] = time.perf_counter() - t0
    return row


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True,
                        help="CVSSP BA00 dataset folder (e.g. ../shared/datasets/cvssp-ba00)")  # fmt: skip
    parser.add_argument("--tours", type=int, nargs="+", default=list(TOURS), help="tours 0-2")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="seeds of the tracking runs (medians over these; default 0 1 2)")  # fmt: skip
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS),
                        metavar="SETTING", help="which settings: " + "; ".join(SETTINGS))  # fmt: skip
    parser.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=DEFAULT_CONFIGS,
                        metavar="CONFIG", help="which configurations: " + "; ".join(CONFIGS))  # fmt: skip
    parser.add_argument("--particles", type=int, default=1000, help="particles (default 1000)")
    parser.add_argument("--function", default="modl2", help="similarity function (default modl2)")
    parser.add_argument("--duration-s", type=float, default=None,
                        help="cut each tour to its first N seconds (for quick checks)")  # fmt: skip
    parser.add_argument("--global-seeds", type=int, default=10,
                        help="seeds 0..N-1 of the global-localisation runs (0: none; default 10)")  # fmt: skip
    parser.add_argument("--filter", nargs="+", default=[], metavar="KEY=VALUE", dest="filter",
                        help="filter settings for every run (e.g. lidar_temperature=0.01; YAML values)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--report", type=Path, default=None,
                        help="report path (default benchmarks/reports/<date>-realism.md)")  # fmt: skip


def check_arguments(args: argparse.Namespace) -> None:
    check_run_arguments(args)
    args.overrides = parse_overrides(args.filter)
    if args.global_seeds < 0:
        raise ConfigError(f"--global-seeds: must be >= 0, got {args.global_seeds}")


def parse_overrides(items: list[str]) -> tuple[tuple[str, Any], ...]:
    """``KEY=VALUE`` pairs (values read as YAML) checked against FilterParams' fields."""
    import yaml

    from raspectloc_common.mcl.params import FilterParams

    known = set(FilterParams.__dataclass_fields__)
    out = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in known:
            raise ConfigError(f"--filter: {item!r} is not KEY=VALUE with a FilterParams key")
        out.append((key, yaml.safe_load(value)))
    return tuple(out)


def prepare_folders(
    dataset: Path, work: Path, settings: list[str]
) -> tuple[dict[str, str], list[str]]:
    """The map, the Gazebo world and the perturbed worlds the settings need, in ``work``;
    returns the folders by key and one summary line per world."""
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.trajectory import read_tum
    from raspectloc_common.world._folder import write_world
    from raspectloc_common.world.gazebo import import_gazebo
    from raspectloc_common.world.perturb import PerturbParams, perturb_world

    map_dir, gazebo_dir = work / "cvssp", work / "cvssp-gazebo"
    import_cvssp(dataset, map_dir)
    folders = {"map": str(map_dir)}
    lines = []
    keys = {SETTINGS[s].world for s in settings} - {None}
    if "gazebo" in keys:
        imported = import_gazebo(dataset / "gazebo" / "BA00_world.sdf", gazebo_dir, map_dir)
        folders["gazebo"] = str(gazebo_dir)
        lines.append("Gazebo world: " + "; ".join(imported.lines()[:12]))
    grid = MaterialMap.load(map_dir)
    tours = np.concatenate(
        [read_tum(dataset / "groundtruth" / f"tour{t}.tum").poses for t in TOURS]
    )
    for key, values in PERTURBATIONS.items():
        if key not in keys:
            continue
        world, summary = perturb_world(
            grid, PerturbParams(**values), np.random.default_rng(0), tours
        )
        out = work / f"cvssp-{key.replace(' ', '-')}"
        doc = summary.as_dict()
        meta = {"kind": "perturbed", "map": str(map_dir), "seed": 0, "params": values,
                "summary": doc}  # fmt: skip
        write_world(out, world, meta, map_folder=map_dir)
        folders[key] = str(out)
        changed = {k: v for k, v in doc.items() if isinstance(v, int) and v}
        lines.append(
            f"{key} (`world perturb --seed 0`, {values}, keep-clear: tours 0-2): {changed}"
        )
    return folders, lines


def plan_jobs(args: argparse.Namespace, folders: dict[str, str]) -> list[Job]:
    # Slowest first (the paper's 361-reading scans), so the pool ends together.
    order = sorted(args.settings, key=lambda s: SETTINGS[s].preset != "paper")
    return [
        Job(setting, tour, seed, str(args.dataset), tuple(folders.items()), args.particles,
            args.function, args.duration_s, tuple(args.configs), args.overrides)
        for setting in order for tour in args.tours for seed in args.seeds
    ]  # fmt: skip


def global_jobs(args: argparse.Namespace, folders: dict[str, str]) -> list[dict[str, Any]]:
    from services.bench.global_loc import _repo_hotel

    sources = {
        "hotel": {"map_dir": str(_repo_hotel()), "tour": ""},
        "cvssp": {"map_dir": folders["map"], "world_dir": folders.get("gazebo"),
                  "tour": str(Path(args.dataset) / "groundtruth" / "tour0.tum")},
    }  # fmt: skip
    return [
        {**sources[m], "kind": "global", "map": m, "mode": mode, "seed": s,
         "particles": args.particles, "preset": "field", "duration": None,
         "filter": dict(args.overrides)}
        for m in ("hotel", "cvssp") for mode in GLOBAL_MODES for s in range(args.global_seeds)
    ]  # fmt: skip


def _run_any(job: Any) -> dict[str, Any]:
    if isinstance(job, Job):
        return run_job(job)
    from services.bench.global_loc import run_global

    return run_global(job)


def execute(jobs: list[Any], workers: int, partial: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()

    def finished(k: int, job: Any, row: dict[str, Any]) -> None:
        rows.append(row)
        with partial.open("a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")
        elapsed = time.perf_counter() - start
        eta = elapsed / k * (len(jobs) - k)
        if isinstance(job, Job):
            what = (
                job.label()
                + ": ATE "
                + ", ".join(f"{n} {v['ate_rmse']:.3f}" for n, v in row["runs"].items())
            )
        else:
            from services.bench.global_loc import progress_line

            what = progress_line(row)
        print(f"[{k}/{len(jobs)}] {what}; elapsed {elapsed / 60:.1f} min, ETA {eta / 60:.1f} min",
              file=sys.stderr, flush=True)  # fmt: skip

    run_jobs(jobs, _run_any, workers, finished)
    return rows


def run(args: argparse.Namespace) -> int:
    check_arguments(args)
    files, command = RunFiles.for_run(args, "realism", OPTIONS)
    report_path, raw = files.report, files.raw
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raspectloc-bench-realism-") as tmp:
        folders, world_lines = prepare_folders(Path(args.dataset), Path(tmp), list(args.settings))
        if args.global_seeds and "gazebo" not in folders:
            folders, world_lines = prepare_folders(
                Path(args.dataset), Path(tmp), [*args.settings, "paper / Gazebo world"]
            )
        jobs: list[Any] = plan_jobs(args, folders)
        if args.global_seeds:
            jobs += global_jobs(args, folders)
        print(f"bench realism: {len(jobs)} jobs ({len(args.configs)} configurations per "
              f"tracking scenario), {args.workers} workers", file=sys.stderr, flush=True)  # fmt: skip
        rows = execute(jobs, args.workers, files.partial)
    files.finish(rows)
    report = Report(
        "A localiser that holds up when the world is not the map (raspectloc bench realism)",
        command,
    )
    for heading, lines in sections(rows, args, world_lines, time.perf_counter() - start, raw):
        report.add(heading, lines)
    report.write(report_path)
    print(f"wrote {report_path}, {raw.name}")
    return 0


# ---- report --------------------------------------------------------------------------------


def _tracking(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if "runs" in r]


def _runs(rows, setting: str, config: str, tour: int | None = None) -> list[dict[str, Any]]:
    return [r["runs"][config] for r in _tracking(rows)
            if r["setting"] == setting and config in r["runs"] and (tour is None or r["tour"] == tour)]  # fmt: skip


def _median(values: list[float]) -> float:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.median(values) if values else math.nan


def accuracy_table(rows, settings: list[str], configs: list[str], tours: list[int]) -> list[str]:
    headers = ["setting", "configuration", *[f"tour {t}: ATE [m] (lost)" for t in tours],
               "NEES median", "ESS median", "paper"]  # fmt: skip
    out = []
    for setting in settings:
        for config in configs:
            cells = []
            for tour in tours:
                runs = _runs(rows, setting, config, tour)
                lost = sum(1 for v in runs if not v["final_error_m"] <= LOST_M)
                cells.append(
                    f"{median_spread([v['ate_rmse'] for v in runs], 3)} ({lost}/{len(runs)})"
                )
            runs = _runs(rows, setting, config)
            paper = (f"{PAPER_LF_ATE_M:g}" if setting == "paper / Gazebo world"
                     and config == "materials, LF + ranges" else "-")  # fmt: skip
            out.append([setting, config, *cells, f"{_median([v['nees'] for v in runs]):.2f}",
                        f"{_median([v['ess'] for v in runs]):.2f}", paper])  # fmt: skip
    return markdown_table(headers, out)


def _tour_medians(rows, setting: str, config: str, tours: list[int]) -> list[float]:
    return [_median([v["ate_rmse"] for v in _runs(rows, setting, config, t)]) for t in tours]


def targets(
    rows, settings: list[str], configs: list[str], tours: list[int], global_rows
) -> list[str]:
    lines = []

    def check(name: str, values: list[float], limit: float) -> None:
        if not values or any(math.isnan(v) for v in values):
            lines.append(f"- {name}: not run")
            return
        worst = max(values)
        got = ", ".join(f"{v:.3f}" for v in values)
        verdict = "met" if worst <= limit else f"MISSED by {worst - limit:.3f} m"
        lines.append(f"- {name} <= {limit:g} m on every tour: per-tour medians {got} m: {verdict}")

    if "paper / Gazebo world" in settings:
        if "materials, LF + ranges" in configs:
            check("paper / Gazebo world, materials LF + ranges (the paper's configuration; the "
                  f"paper reports {PAPER_LF_ATE_M} m)",
                  _tour_medians(rows, "paper / Gazebo world", "materials, LF + ranges", tours), 0.10)  # fmt: skip
        if "materials, beam" in configs:
            vals = _tour_medians(rows, "paper / Gazebo world", "materials, beam", tours)
            lines.append("- beside it, the beam model without ranges: per-tour medians "
                         + ", ".join(f"{v:.3f}" for v in vals) + " m")  # fmt: skip
    s = "field / Gazebo world"
    for combined in ("combined 0.5/0.5", "combined 1/1"):
        if s not in settings or combined not in configs:
            continue
        comb = _tour_medians(rows, s, combined, tours)
        check(f"{s}, {combined}", comb, 0.08)
        for other in ("range only", "materials, beam"):
            if other not in configs:
                continue
            vals = _tour_medians(rows, s, other, tours)
            better = [c < o for c, o in zip(comb, vals, strict=True)]
            lines.append(f"- {s}: {combined} better than {other} on {sum(better)} of "
                         f"{len(tours)} tours ({other}: " + ", ".join(f"{v:.3f}" for v in vals) + " m)")  # fmt: skip
    hotel = [r for r in global_rows if r["map"] == "hotel"]
    if hotel:
        for mode in GLOBAL_MODES:
            rs = [r for r in hotel if r["mode"] == mode]
            ok = sum(r["converged"] for r in rs)
            wrong = sum(bool(r["wrong_place"]) for r in rs)
            goal = " (target >= 9)" if mode == "combined" else ""
            lines.append(f"- global, hotel, field, {mode}: {ok}/{len(rs)} converged{goal}, "
                         f"{wrong} ended in the wrong room")  # fmt: skip
    bad = [(r["setting"], r["tour"], r["seed"], c) for r in _tracking(rows)
           for c, v in r["runs"].items() if not v["finite"]]  # fmt: skip
    lines.append(
        f"- runs ending with a non-finite pose: {len(bad)}" + (f" {bad[:5]}" if bad else "")
    )
    return lines


def global_table(global_rows: list[dict[str, Any]]) -> list[str]:
    headers = ["map", "mode", "converged", "time to converge [s]", "distance [m]",
               "final error [m]", "wrong room"]  # fmt: skip
    out = []
    for m in ("hotel", "cvssp"):
        for mode in GLOBAL_MODES:
            rs = [r for r in global_rows if r["map"] == m and r["mode"] == mode]
            if not rs:
                continue
            ok = [r for r in rs if r["converged"]]
            wrong = "-" if m != "hotel" else f"{sum(bool(r['wrong_place']) for r in rs)}/{len(rs)}"
            out.append([m, mode, f"{len(ok)}/{len(rs)}",
                        median_spread([r["converged_time_s"] for r in ok], 1),
                        median_spread([r["converged_distance_m"] for r in ok], 1),
                        median_spread([r["final_error_m"] for r in rs], 3), wrong])  # fmt: skip
    return markdown_table(headers, out)


def confusion_lines(rows: list[dict[str, Any]], settings: list[str], names: list[str]) -> list[str]:
    from raspectloc_common.labels import confusion_table

    out: list[str] = []
    for setting in ("paper / Gazebo world", "field / Gazebo world"):
        mats = [np.array(r["confusion"]) for r in _tracking(rows)
                if r["setting"] == setting and "confusion" in r and r["tour"] == 0]  # fmt: skip
        if setting not in settings or not mats:
            continue
        headers, table = confusion_table(mats[0], names)
        out += [f"{setting}, calibrated on tour 1 (seed {CALIBRATION_SEED}) for tour 0; percent "
                "of each row (what the map predicts along the ray from the true pose):", "",
                *markdown_table(headers, table), ""]  # fmt: skip
    return out


def sections(
    rows, args, world_lines: list[str], elapsed: float, raw: Path
) -> list[tuple[str, list[str]]]:
    from raspectloc_common.sim.presets import load_preset

    settings, configs, tours = list(args.settings), list(args.configs), list(args.tours)
    global_rows = [r for r in rows if r.get("kind") == "global"]
    setup = [
        f"- Every number is SIMULATED. dataset {args.dataset}; tours {tours}; seeds {args.seeds}; "
        f"{args.particles} particles; start sigma 2 m / 2 m / 2 rad; similarity {args.function}; "
        f"default preprocessing; {len(rows)} jobs in {elapsed / 60:.1f} min ({args.workers} workers)"
        + (f"; filter settings for every run: {dict(args.overrides)}" if args.overrides else ""),
        *[f"- {line}" for line in world_lines],
        f"- presets: paper: {load_preset('paper').description}; field: {load_preset('field').description}",
        "- field, clean: calibration offset and stretch 0, fluorescence 0 for every material, "
        "clock offset and drift 0, mount actual = nominal (0.10, 0, 0), slip rate 0; each "
        "`+ X` row puts back the field preset's own value of X alone (or, for mislabels, open "
        "doors and moved furniture, casts the clean robot in the perturbed world)",
        f"- labels: confusion matrix counted on tour (t + 1) mod 3 with seed {CALIBRATION_SEED} + "
        "seed, one count of prior in every cell, against the map's prediction at the true pose",
        f"- lost: final error > {LOST_M} m; NEES: mean 2-D NEES after the first tenth of updates "
        "(consistent: 2), median over runs; ESS: median ESS / N per update, median over runs",
        f"- raw results: `{raw.name}` (one JSON line per tracking scenario or global run)",
    ]
    acc = [
        "ATE RMSE [m], unaligned, median over seeds (min-max), lost runs in brackets. `world = "
        "map` rows are self-consistent simulations; every other row is cast in a world the "
        "filter does not have (the Gazebo world or a perturbed map). The paper column is the "
        "paper's own figure where it has one (its robot, not this simulation).",
        "",
        *accuracy_table(rows, settings, configs, tours),
    ]
    out = [("Setup", setup), ("Targets", targets(rows, settings, configs, tours, global_rows)),
           ("Tracking accuracy", acc)]  # fmt: skip
    names = next((r["library"] for r in _tracking(rows) if "library" in r), [])
    conf = confusion_lines(rows, settings, names)
    if conf:
        out.append(("Label confusion (the SeDAR-style baseline's sensor model)", conf))
    if global_rows:
        out.append(("Global localisation (field preset, 1000 particles, uniform start)", [
            "Converged: the error falls under 0.5 m and stays under it to the end. Hotel: its "
            "demo route, world = map (the hotel has no independent world); CVSSP: the first "
            "100 s of tour 0 in the Gazebo world.", "", *global_table(global_rows)]))  # fmt: skip
    return out
