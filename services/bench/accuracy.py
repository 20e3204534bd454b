"""Accuracy on the CVSSP map: the paper's tables, each with the paper's numbers beside ours.

Imports the CVSSP BA00 map from the dataset folder, simulates the probe along ground-truth tours
with the `paper` and `cluttered` presets, runs the offline engine (the code behind
``raspectloc localise``) with 1,000 particles from a coarse start (sigma 2 m / 2 m / 2 rad)
and tabulates, per tour, the median over seeds (min-max):
  - per similarity function, materials only: ATE and RPE statistics;
  - weight configurations eps_R / eps_m (ranges simulated): ATE;
  - baselines: range only (AMCL), combined 0.5/0.5, materials only (Mod.L2), and materials
    only with AMCL's (and the original RaSpectLoc's) sum-of-cubes combination of readings.
``--presets probe36`` adds the rotating 36-reading probe.

Each (preset, tour, seed, ranges simulated) scenario is built once per job and every
configuration that shares it runs on it. Raw results (one JSON line per run, per-update errors
included) go beside the report; PNG plots too.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from raspectloc_common.errors import ConfigError
from services.bench import _accuracy_tables as tables
from services.bench._accuracy_tables import (
    COMBINED,
    FUNCTIONS,
    RANGE_ONLY,
    SUM_OF_CUBES,
    WEIGHTS,
    weight_name,
)
from services.bench._pool import run_jobs
from services.bench.report import Report, command_from_args, default_report_path, source_commit

PRESETS = ("paper", "cluttered", "probe36")
DEFAULT_PRESETS = ("paper", "cluttered")
TOURS = (0, 1, 2)
SIGMA = (2.0, 2.0, 2.0)
OPTIONS = ("dataset", "tours", "seeds", "presets", "functions", "particles", "duration_s",
           "weight_tours", "no_weights", "workers", "no_plots", "report")  # fmt: skip


@dataclass(frozen=True)
class RunConfig:
    """One filter configuration: similarity function and weights (ranges simulated if eps_R > 0)."""

    name: str
    function: str = "modl2"
    eps_range: float = 0.0
    eps_material: float = 1.0
    combination: str | None = None
    """FilterParams.combination; None: the default (the tempered product)."""

    @property
    def with_ranges(self) -> bool:
        return self.eps_range > 0

    def overrides(self) -> dict[str, Any]:
        """FilterParams overrides."""
        out = {"function": self.function, "eps_range": self.eps_range,
               "eps_material": self.eps_material}  # fmt: skip
        return out if self.combination is None else {**out, "combination": self.combination}


def run_configs(functions: tuple[str, ...] = FUNCTIONS, weights: bool = True) -> list[RunConfig]:
    """Materials only per function, with Mod.L2 (when among them) also with the sum of
    cubes; then (``weights``) the weight pairs and range only."""
    out = [RunConfig(f"materials/{f}", f) for f in functions]
    if "modl2" in functions:
        out.append(RunConfig(SUM_OF_CUBES, "modl2", combination="sum_of_cubes"))
    if weights:
        out += [RunConfig(weight_name(r, m), "modl2", r, m) for r, m in WEIGHTS]
        out.append(RunConfig(RANGE_ONLY, "modl2", 1.0, 0.0))
    return out


@dataclass(frozen=True)
class Job:
    """Configurations sharing one scenario (preset, tour, seed, ranges simulated)."""

    preset: str
    tour: int
    seed: int
    configs: tuple[RunConfig, ...]
    dataset: str
    map_dir: str
    particles: int
    duration_s: float | None

    @property
    def cost(self) -> float:
        """Relative run time (runs with both models cost about twice a single model's)."""
        return sum(2.0 if 0 < c.eps_range < 1 else 1.0 for c in self.configs)

    def label(self) -> str:
        ranges = "ranges" if self.configs[0].with_ranges else "no ranges"
        return (
            f"{self.preset} tour {self.tour} seed {self.seed} {ranges} ({len(self.configs)} runs)"
        )


def plan_jobs(
    presets: list[str],
    tours: list[int],
    seeds: list[int],
    configs: list[RunConfig],
    weight_tours: list[int],
    **common: Any,
) -> list[Job]:
    """One job per (preset, tour, seed, ranges simulated).

    The weight sweep runs on ``weight_tours`` only; the baselines among the range runs (range
    only, combined 0.5/0.5) run on every tour. The most expensive jobs come first so that the
    pool's last jobs are short.
    """
    jobs = []
    for preset in presets:
        for tour in tours:
            for seed in seeds:
                for ranges in (True, False):
                    group = tuple(
                        c
                        for c in configs
                        if c.with_ranges == ranges
                        and (not ranges or tour in weight_tours or c.name in (COMBINED, RANGE_ONLY))
                    )
                    if group:
                        jobs.append(Job(preset, tour, seed, group, **common))
    return sorted(jobs, key=lambda j: -j.cost)


_MAPS: dict[str, Any] = {}


def _load_map(map_dir: str) -> Any:
    # One load per worker process, not per job.
    from raspectloc_common.material_map import MaterialMap

    if map_dir not in _MAPS:
        _MAPS[map_dir] = MaterialMap.load(map_dir)
    return _MAPS[map_dir]


def _cached_scenario_class() -> type:
    from raspectloc_common.sim.scenario import Scenario

    class CachedScenario(Scenario):
        """A Scenario that keeps each synthesised scan, for several runs over one scenario.

        Scan i depends only on (seed, i), so the cache returns what a fresh synthesis would;
        run_scenario reads scans and never writes them (tests/services/bench/test_accuracy.py
        checks that a run on a used scenario equals a run on a fresh one).
        """

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._scans: dict[int, Any] = {}

        def scan(self, i: int) -> Any:
            if int(i) not in self._scans:
                self._scans[int(i)] = super().scan(i)
            return self._scans[int(i)]

    return CachedScenario


def run_job(job: Job) -> list[dict[str, Any]]:
    """Build the job's scenario once and run every configuration on it: one row per run."""
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.spectra import PreprocessingParams
    from raspectloc_common.trajectory import read_tum

    grid_map = _load_map(job.map_dir)
    truth = read_tum(Path(job.dataset) / "groundtruth" / f"tour{job.tour}.tum")
    if job.duration_s is not None:
        truth = truth.between(truth.stamps[0], truth.stamps[0] + job.duration_s)
    preset = load_preset(job.preset)
    t0 = time.perf_counter()
    scenario = _cached_scenario_class().build(
        grid_map, truth, preset, job.seed, with_ranges=job.configs[0].with_ranges
    )
    build_s = time.perf_counter() - t0
    rows = []
    for config in job.configs:
        params = filter_params_for(preset, particles=job.particles, **config.overrides())
        result = run_scenario(scenario, params, PreprocessingParams(), InitialPose(SIGMA),
                              scenario_build_s=build_s if not rows else 0.0)  # fmt: skip
        rows.append(result_row(job, config, result, float(truth.stamps[0])))
    return rows


def result_row(job: Job, config: RunConfig, result: Any, t_start: float) -> dict[str, Any]:
    """The JSON line of one run: identity, ATE/RPE statistics, timing, per-update errors.

    ``t`` [s] are the update stamps since ``t_start`` (the tour's first stamp), ``errors`` [m]
    the unaligned position error at each update.
    """
    r = result.report
    m = r["metrics"]
    aligned = m.get("ate_aligned")
    return {
        "preset": job.preset, "tour": job.tour, "seed": job.seed, "config": config.name,
        "function": config.function, "eps_range": config.eps_range,
        "eps_material": config.eps_material, "with_ranges": config.with_ranges,
        "particles": job.particles, "tour_duration_s": r["truth"]["duration_s"],
        "ate": m["ate"]["translation_m"], "ate_rotation_rad": m["ate"]["rotation_rad"],
        "ate_aligned": aligned["translation_m"] if aligned else None,
        "rpe": m["rpe"], "final_error_m": r["final_error_m"], "updates": r["updates"],
        "filter_wall_s": r["timing"]["filter_wall_s"],
        "simulation_wall_s": r["timing"]["simulation_wall_s"],
        "real_time_s": r["timing"]["real_time_s"],
        "t": [round(float(t) - t_start, 3) for t in result.estimate.stamps],
        "errors": [round(float(e), 5) for e in result.errors],
    }  # fmt: skip


def execute(
    jobs: list[Job], workers: int, out: TextIO | None = None, partial: Path | None = None
) -> list[dict[str, Any]]:
    """Run ``jobs`` (in ``workers`` processes when > 1); one progress line per finished job
    on ``out`` (default: standard error). With ``partial``, each finished job's rows are
    appended there as JSON lines at once, so a run that dies keeps what it measured."""
    out = sys.stderr if out is None else out
    total = sum(j.cost for j in jobs)
    done_cost, rows, start = 0.0, [], time.perf_counter()

    def finished(k: int, job: Job, job_rows: list[dict[str, Any]]) -> None:
        nonlocal done_cost
        done_cost += job.cost
        rows.extend(job_rows)
        if partial is not None:
            with partial.open("a", encoding="utf-8") as f:
                f.write("".join(json.dumps(r) + "\n" for r in job_rows))
        elapsed = time.perf_counter() - start
        eta = elapsed / done_cost * (total - done_cost)
        ate = ", ".join(f"{r['config']} {r['ate']['rmse']:.4f}" for r in job_rows)
        print(f"[{k}/{len(jobs)}] {job.label()}: ATE RMSE {ate} m; elapsed {elapsed / 60:.1f} min, "
              f"ETA {eta / 60:.1f} min", file=out, flush=True)  # fmt: skip

    run_jobs(jobs, run_job, workers, finished)
    return rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True,
                        help="CVSSP BA00 dataset folder (e.g. ../shared/datasets/cvssp-ba00)")  # fmt: skip
    parser.add_argument("--tours", type=int, nargs="+", default=list(TOURS), help="tours 0-2")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="seeds (medians over these; at least 3 for the published report)")  # fmt: skip
    parser.add_argument("--presets", nargs="+", choices=PRESETS, default=list(DEFAULT_PRESETS),
                        help="simulation presets (probe36: the rotating 36-reading probe; "
                             "default: paper cluttered)")  # fmt: skip
    parser.add_argument("--functions", nargs="+", choices=FUNCTIONS, default=list(FUNCTIONS),
                        help="similarity functions of the materials-only table")  # fmt: skip
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--duration-s", type=float, default=None,
                        help="cut each tour to its first N seconds (for quick checks)")  # fmt: skip
    parser.add_argument("--weight-tours", type=int, nargs="+", default=None,
                        help="tours of the weight sweep (default: all --tours); the baselines run on every tour")  # fmt: skip
    parser.add_argument("--no-weights", action="store_true",
                        help="skip the weight configurations and range only (no ranges simulated)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--no-plots", action="store_true", help="write no PNG figures")
    parser.add_argument("--report", type=Path, default=None,
                        help="report path (default benchmarks/reports/<date>-bench-accuracy.md)")  # fmt: skip


def check_arguments(args: argparse.Namespace) -> None:
    """Raise ConfigError naming the first bad option."""
    if args.weight_tours is None:
        args.weight_tours = list(args.tours)
    for name in ("tours", "weight_tours"):
        bad = [t for t in getattr(args, name) if t not in TOURS]
        if bad:
            raise ConfigError(f"--{name.replace('_', '-')}: no tour {bad[0]} (the dataset has 0, 1, 2)")  # fmt: skip
    extra = sorted(set(args.weight_tours) - set(args.tours))
    if extra:
        raise ConfigError(f"--weight-tours: tour {extra[0]} is not among --tours {args.tours}")
    if any(s < 0 for s in args.seeds):
        raise ConfigError(f"--seeds: seeds must be >= 0, got {args.seeds}")
    if args.particles < 1:
        raise ConfigError(f"--particles: must be >= 1, got {args.particles}")
    if args.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {args.workers}")
    if args.duration_s is not None and not args.duration_s > 0:
        raise ConfigError(f"--duration-s: must be > 0 [s], got {args.duration_s}")
    if not (Path(args.dataset) / "groundtruth").is_dir():
        raise ConfigError(f"--dataset: {args.dataset} has no groundtruth/ folder (expected the "
                          "CVSSP BA00 dataset, e.g. ../shared/datasets/cvssp-ba00)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from raspectloc_common.cvssp import import_cvssp

    check_arguments(args)
    source_commit()  # pin the code this run measures
    if not args.no_plots:
        from services.bench.plots import pyplot

        pyplot()  # fail now, not after an hour of runs, when matplotlib is missing
    report_path = Path(args.report or default_report_path("bench-accuracy"))
    args.report = report_path
    command = command_from_args(["bench", "accuracy"], args, OPTIONS)
    configs = run_configs(tuple(args.functions), not args.no_weights)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raspectloc-bench-") as tmp:
        map_dir = Path(tmp) / "cvssp"
        import_cvssp(args.dataset, map_dir)
        jobs = plan_jobs(args.presets, args.tours, args.seeds, configs, args.weight_tours,
                         dataset=str(args.dataset), map_dir=str(map_dir),
                         particles=args.particles, duration_s=args.duration_s)  # fmt: skip
        print(f"bench accuracy: {len(jobs)} jobs, {sum(len(j.configs) for j in jobs)} runs, "
              f"{args.workers} workers", file=sys.stderr, flush=True)  # fmt: skip
        raw = report_path.with_suffix(".jsonl")
        partial = raw.with_name(raw.name + ".partial")
        raw.parent.mkdir(parents=True, exist_ok=True)
        partial.unlink(missing_ok=True)
        rows = execute(jobs, args.workers, partial=partial)
    rows = tables.sort_rows(rows, configs, args.presets)
    elapsed = time.perf_counter() - start
    raw.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    partial.unlink()
    pngs = [] if args.no_plots else tables.make_plots(rows, report_path, args.presets)
    report = Report("Accuracy on the CVSSP map (raspectloc bench accuracy)", command)
    for heading, lines in tables.sections(rows, args, configs, elapsed, raw, pngs, command):
        report.add(heading, lines)
    report.write(report_path)
    print(f"wrote {report_path}, {raw.name}" + "".join(f", {p.name}" for p in pngs))
    return 0
