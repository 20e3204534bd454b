"""Speed: the filter alone over CVSSP tour 0, per-update latency, memory, end-to-end latency.

1. Tour 0 per similarity function (materials only) and AMCL (range only, ranges simulated):
   the filter's wall time (its own work: motion, preprocessing and spectral matching, sensor
   model, weighting, resampling; the probe simulation is timed apart and excluded) and its
   multiple of real time, median of --repeats runs in this one process, one after another.
2. Per-update latency of ``process_scan`` on a converged filter against particle count and
   bearings (361: `paper` preset, 36: `probe36`), every scan updating.
3. Memory: this process's peak resident set after each step (a high-water mark: it rises at
   the step that needs more) and the panorama cache's size.
4. Distributed end-to-end latency: deploy/sim.yaml (no viewer) through the supervisor on
   loopback at real-time pace; scan arrival -> pose arrival at the recorder (one clock).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from raspectloc_common.errors import ConfigError, RaSpectLocError
from services.bench.report import (
    Report,
    command_from_args,
    default_report_path,
    markdown_table,
    source_commit,
)

FUNCTIONS = ("sam", "kl", "wasserstein", "modl2", "slk")
NAMES = {"sam": "SAM", "kl": "KL", "wasserstein": "Wasserstein", "modl2": "Mod.L2",
         "slk": "SLK", "amcl": "AMCL (range only)",
         "field": "`field` preset (its own filter)"}  # fmt: skip
# The paper's processing times for tour 0 [s], on the authors' machine (dataset README).
PAPER_S = {"amcl": 24, "sam": 90, "kl": 110, "slk": 150, "modl2": 230, "wasserstein": 1570}
BEARING_PRESETS = {361: "paper", 36: "probe36", 20: "field"}
SKIPPED_UPDATES = 5  # annealing of the first update and the panorama cache filling
REPO = Path(__file__).resolve().parents[2]
OPTIONS = ("dataset", "functions", "repeats", "particles", "duration_s", "latency_particles",
           "latency_bearings", "latency_scans", "distributed_particles", "distributed_maps",
           "distributed_speed",
           "no_distributed", "no_plots", "report")  # fmt: skip


def peak_rss_mb() -> float:
    """This process's peak resident set size so far [MB] (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _overrides(name: str) -> tuple[dict[str, Any], bool]:
    if name == "amcl":
        return {"eps_range": 1.0, "eps_material": 0.0}, True
    if name == "field":  # the realistic preset with its own filter settings, unchanged
        return {}, False
    return {"function": name}, False


def _preset_of(name: str) -> str:
    return "field" if name == "field" else "paper"


def tour_runs(grid_map: Any, truth: Any, names: list[str], repeats: int, particles: int) -> list:
    """Filter wall time over ``truth`` per configuration name (a function or "amcl")."""
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams

    presets = {p: load_preset(p) for p in {_preset_of(n) for n in names}}
    scenarios = {(p, r): Scenario.build(grid_map, truth, presets[p], 0, with_ranges=r)
                 for p, r in {(_preset_of(n), _overrides(n)[1]) for n in names}}  # fmt: skip
    short = truth.between(truth.stamps[0], truth.stamps[0] + min(20.0, truth.duration))
    rows = []
    for name in names:
        over, ranges = _overrides(name)
        preset = presets[_preset_of(name)]
        # Warm-up: numba compiles its kernels (cached on disk afterwards) outside the timings.
        warm = Scenario.build(grid_map, short, preset, 0, with_ranges=ranges)
        run_scenario(warm, filter_params_for(preset, particles=100, **over),
                     PreprocessingParams(), InitialPose())  # fmt: skip
        runs = []
        for _ in range(repeats):
            result = run_scenario(scenarios[preset.name, ranges],
                                  filter_params_for(preset, particles=particles, **over),
                                  PreprocessingParams(), InitialPose())  # fmt: skip
            runs.append(result.report)
        walls = [r["timing"]["filter_wall_s"] for r in runs]
        mid = runs[int(np.argsort(walls)[len(walls) // 2])]
        rows.append({"kind": "tour", "name": name, "wall_s": statistics.median(walls),
                     "walls_s": walls, "real_time_s": truth.duration, "updates": mid["updates"],
                     "preprocess_match_s": mid["timing"]["filter_breakdown_s"].get("preprocess_match_s", 0.0),
                     "ate_rmse_m": mid["metrics"]["ate"]["translation_m"]["rmse"],
                     "peak_rss_mb": peak_rss_mb()})  # fmt: skip
        print(f"bench speed: {name}: {rows[-1]['wall_s']:.2f} s", file=sys.stderr, flush=True)
    return rows


def latency_rows(grid_map: Any, truth: Any, particles: list[int], bearings: list[int],
                 scans: int) -> list:  # fmt: skip
    """Per-update wall time of process_scan [ms] on a filter started at the truth."""
    from raspectloc_common.experiment import filter_params_for
    from raspectloc_common.mcl.filter import MaterialMcl, Scan
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams, Preprocessor

    segment = truth.between(truth.stamps[0], truth.stamps[0] + min(60.0, truth.duration))
    rows = []
    for b in bearings:
        preset = load_preset(BEARING_PRESETS[b])
        scenario = Scenario.build(grid_map, segment, preset, 0)
        n = min(len(scenario), scans)
        if n <= SKIPPED_UPDATES:
            raise ConfigError(f"latency: only {n} scans in the segment; need more than "
                              f"{SKIPPED_UPDATES} (raise --duration-s or --latency-scans)")  # fmt: skip
        readings = [scenario.scan(i) for i in range(n)]
        for count in particles:
            # No gating and a buffer over the whole segment: every scan is an update.
            params = replace(filter_params_for(preset, particles=count), update_min_d=0.0,
                             update_min_a=0.0, odometry_buffer_s=120.0)  # fmt: skip
            mcl = MaterialMcl(
                grid_map, params, Preprocessor(PreprocessingParams(), grid_map.axis), 0
            )
            mcl.initialise_gaussian(segment.poses[0], np.array([0.05, 0.05, 0.05]))
            mcl.add_odometry(scenario.odometry.stamps, scenario.odometry.poses)
            times = []
            for r in readings:
                scan = Scan(r.stamps, r.bearings, r.ranges, r.spectra, r.has_spectrum)
                t0 = time.perf_counter()
                mcl.process_scan(scan)
                times.append(time.perf_counter() - t0)
            ms = np.array(times[SKIPPED_UPDATES:]) * 1e3
            rows.append({"kind": "latency", "bearings": b, "particles": count, "updates": int(ms.size),
                         "p50_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
                         "p99_ms": float(np.percentile(ms, 99)), "cache_mb": mcl.cache.nbytes / 1e6,
                         "peak_rss_mb": peak_rss_mb()})  # fmt: skip
            print(f"bench speed: {b} bearings, {count} particles: p50 {rows[-1]['p50_ms']:.1f} ms",
                  file=sys.stderr, flush=True)  # fmt: skip
    return rows


def distributed_run(
    particles: int, work: Path, speed: float, cvssp: tuple[Path, Path] | None = None
) -> dict[str, Any]:
    """deploy/sim.yaml (no viewer) at ``speed`` with ``particles``; latency from its recording.

    ``cvssp``: (imported map folder, TUM route) to run on the CVSSP floor instead of the
    hotel, the localiser started about the route's first pose (sigma 0.5 m / 0.5 m / 0.5 rad;
    a global start on that floor needs far more than 1,000 particles).
    """
    from raspectloc_common.run_summary import summarise
    from raspectloc_common.trajectory import read_tum
    from services.supervisor.local import local_sim_deployment, write_deployment

    data, _ = local_sim_deployment(f"benchspeed{particles}", viewer=False, speed=speed)
    loc = data["services"]["localiser"]["config"]
    loc.setdefault("filter", {})["particles"] = particles
    if cvssp is not None:
        map_dir, route = cvssp
        data["scenario"]["map"], data["scenario"]["route"] = str(map_dir), {"tum": str(route)}
        first = read_tum(route).poses[0]
        loc["initial"] = {"mode": "gaussian", "pose": [float(v) for v in first],
                          "sigma": [0.5, 0.5, 0.5]}  # fmt: skip
    run_dir = work / f"{'cvssp' if cvssp else 'hotel'}-p{particles}"
    run_dir.mkdir(parents=True)
    path = write_deployment(data, run_dir / "deployment.yaml")
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "services.cli", "up", str(path), "--log-dir",
                           str(run_dir)], cwd=REPO, capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        raise RaSpectLocError(f"distributed run with {particles} particles failed (exit "
                              f"{done.returncode}): {done.stderr[-2000:] or done.stdout[-2000:]}")  # fmt: skip
    summary = summarise(run_dir / "recording.mcap")
    lat = summary.latency_s * 1e3
    steady = lat[1:]  # the first update brings the global start in by tempering: listed apart
    d = summary.diagnostics
    return {"kind": "distributed", "map": "cvssp" if cvssp else "hotel", "particles": particles,
            "updates": int(lat.size),
            "first_ms": float(lat[0]), "p50_ms": float(np.percentile(steady, 50)),
            "p90_ms": float(np.percentile(steady, 90)), "p99_ms": float(np.percentile(steady, 99)),
            "max_ms": float(steady.max()), "memory_mb": d.get("memory_peak_mb"),
            "dropped": d.get("scans_dropped"), "received": d.get("scans_received"),
            "final_error_m": summary.final_error_m, "wall_s": time.perf_counter() - start}  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataset", type=Path, required=True, help="CVSSP BA00 dataset folder")
    parser.add_argument("--functions", nargs="+", choices=[*FUNCTIONS, "amcl", "field"],
                        default=[*FUNCTIONS, "amcl", "field"],
                        help="tour-0 runs (amcl: range only; field: the `field` preset with its "
                        "own filter: rotating 20-reading probe, instrument spectra)")  # fmt: skip
    parser.add_argument("--repeats", type=int, default=3, help="runs per function (median)")
    parser.add_argument("--particles", type=int, default=1000, help="particles of the tour runs")
    parser.add_argument("--duration-s", type=float, default=None,
                        help="cut tour 0 to its first N seconds (for quick checks)")  # fmt: skip
    parser.add_argument("--latency-particles", type=int, nargs="+", default=[1000, 10000, 100000])
    parser.add_argument("--latency-bearings", type=int, nargs="+", choices=sorted(BEARING_PRESETS),
                        default=[361, 36, 20],
                        help="per-update rows: 361 (paper), 36 (probe36), 20 (field)")  # fmt: skip
    parser.add_argument("--latency-scans", type=int, default=40,
                        help=f"scans timed per latency row (the first {SKIPPED_UPDATES} not counted)")  # fmt: skip
    parser.add_argument("--distributed-particles", type=int, nargs="+", default=[1000, 10000])
    parser.add_argument("--distributed-maps", nargs="+", choices=["hotel", "cvssp"],
                        default=["hotel", "cvssp"],
                        help="floors of the distributed runs: hotel (deploy/sim.yaml as shipped) "
                             "and cvssp (the imported CVSSP map along the first 60 s of tour 0)")  # fmt: skip
    parser.add_argument("--distributed-speed", type=float, default=1.0,
                        help="sim time per wall time of the distributed runs (1: real time)")  # fmt: skip
    parser.add_argument("--no-distributed", action="store_true", help="skip the distributed runs")
    parser.add_argument("--no-plots", action="store_true", help="write no PNG figures")
    parser.add_argument("--report", type=Path, default=None,
                        help="report path (default benchmarks/reports/<date>-bench-speed.md)")  # fmt: skip


def check_arguments(args: argparse.Namespace) -> None:
    """Raise ConfigError naming the first bad option."""
    if args.latency_scans <= SKIPPED_UPDATES:
        raise ConfigError(f"--latency-scans: must be > {SKIPPED_UPDATES} (the first "
                          f"{SKIPPED_UPDATES} are not counted), got {args.latency_scans}")  # fmt: skip
    for name in ("repeats", "particles"):
        if getattr(args, name) < 1:
            raise ConfigError(
                f"--{name.replace('_', '-')}: must be >= 1, got {getattr(args, name)}"
            )
    for name in ("latency_particles", "distributed_particles"):
        if any(n < 1 for n in getattr(args, name)):
            raise ConfigError(f"--{name.replace('_', '-')}: counts must be >= 1, got {getattr(args, name)}")  # fmt: skip
    if args.duration_s is not None and not args.duration_s > 0:
        raise ConfigError(f"--duration-s: must be > 0 [s], got {args.duration_s}")
    if not args.distributed_speed > 0:
        raise ConfigError(f"--distributed-speed: must be > 0, got {args.distributed_speed}")
    if not (Path(args.dataset) / "groundtruth" / "tour0.tum").is_file():
        raise ConfigError(f"--dataset: {args.dataset} has no groundtruth/tour0.tum (expected the "
                          "CVSSP BA00 dataset, e.g. ../shared/datasets/cvssp-ba00)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.trajectory import read_tum, write_tum

    check_arguments(args)
    if not args.no_plots:
        from services.bench.plots import pyplot

        pyplot()
    args.report = Path(args.report or default_report_path("bench-speed"))
    command = command_from_args(["bench", "speed"], args, OPTIONS)
    source_commit()  # pin the code this run measures
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raspectloc-bench-") as tmp:
        grid_map = import_cvssp(args.dataset, Path(tmp) / "cvssp")
        tour = read_tum(Path(args.dataset) / "groundtruth" / "tour0.tum")
        truth = tour
        if args.duration_s is not None:
            truth = truth.between(truth.stamps[0], truth.stamps[0] + args.duration_s)
        rows = tour_runs(grid_map, truth, list(args.functions), args.repeats, args.particles)
        rows += latency_rows(grid_map, truth, args.latency_particles, args.latency_bearings,
                             args.latency_scans)  # fmt: skip
        if not args.no_distributed:
            route = Path(tmp) / "tour0-60s.tum"  # as long as the hotel route (65 s)
            write_tum(route, tour.between(tour.stamps[0], tour.stamps[0] + 60.0))
            for floor in args.distributed_maps:
                cvssp = (Path(tmp) / "cvssp", route) if floor == "cvssp" else None
                for n in args.distributed_particles:
                    rows.append(distributed_run(n, Path(tmp), args.distributed_speed, cvssp))
    raw = args.report.with_suffix(".jsonl")
    raw.parent.mkdir(parents=True, exist_ok=True)
    raw.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    pngs = [] if args.no_plots else make_plots(rows, args.report)
    report = Report("Speed of the localiser (raspectloc bench speed)", command)
    for heading, lines in sections(rows, args, time.perf_counter() - start, raw, pngs, command):
        report.add(heading, lines)
    report.write(args.report)
    print(f"wrote {args.report}, {raw.name}" + "".join(f", {p.name}" for p in pngs))
    return 0


def sections(rows: list[dict], args: Any, elapsed: float, raw: Path, pngs: list[Path],
             command: str) -> list[tuple[str, list[str]]]:  # fmt: skip
    """(heading, lines) of every report section after the environment."""
    tours = [r for r in rows if r["kind"] == "tour"]
    latency = [r for r in rows if r["kind"] == "latency"]
    dist = [r for r in rows if r["kind"] == "distributed"]
    real = tours[0]["real_time_s"] if tours else float("nan")
    cut = f" (cut to its first {args.duration_s:g} s)" if args.duration_s else ""
    out = [("Setup", [
        f"- tour 0 of `{args.dataset}`{cut}: {real:.1f} s of data; `paper` preset (361 bearings, "
        f"12 m), {args.particles} particles, seed 0, coarse start sigma 2 m / 2 m / 2 rad; "
        f"{args.repeats} runs per function in this process, one after another, median reported; "
        "the `field` row: the `field` preset instead (rotating 20-reading probe at <= 3 m, "
        "instrument spectra, wheel odometry, its own filter settings: readings buffer, gating); "
        "world = map for every row (SIMULATED)",
        "- filter wall time: the localiser's own work (motion, preprocessing + spectral matching, "
        "sensor model, weighting, resampling); the probe simulation is timed apart and excluded; numba "
        "kernels compiled in an untimed warm-up run first",
        f"- latency: `process_scan` on a filter started at the truth (sigma 0.05), no update gating, "
        f"{args.latency_scans} scans of the first 60 s of tour 0, the first {SKIPPED_UPDATES} not counted",
        "- memory: this process's peak resident set after each row (a high-water mark), and the "
        "panorama cache's size",
        "- the machine is shared (2 cores): quote medians; "
        f"whole benchmark {elapsed / 60:.1f} min; raw results: `{raw.name}`"])]  # fmt: skip
    body = [[NAMES[r["name"]], f"{r['wall_s']:.2f} (" + ", ".join(f"{w:.2f}" for w in r["walls_s"]) + ")",
             f"{r['real_time_s'] / r['wall_s']:.0f}x", f"{r['preprocess_match_s']:.2f}",
             f"{r['wall_s'] - r['preprocess_match_s']:.2f}", r["updates"], f"{r['ate_rmse_m']:.4f}",
             f"{r['peak_rss_mb']:.0f}", PAPER_S.get(r["name"], "n/a")] for r in tours]  # fmt: skip
    out.append(("Tour 0: the filter alone", [*markdown_table(
        ["configuration", "filter wall [s] (runs)", "x real time", "preprocessing + matching [s]",
         "rest [s]", "updates", "ATE RMSE [m]", "peak RSS after [MB]", "paper [s]"], body), "",
        "Paper: the authors' processing times for the full tour 0 (356 s), measured on their machine, "
        "not this one: compare orders of magnitude, not ratios. AMCL here is the same engine with the "
        "range likelihood field only (ranges simulated)." + (" Our rows cover a cut tour." if cut else "")]))  # fmt: skip
    body = [[r["bearings"], f"{r['particles']:,}", r["updates"], f"{r['p50_ms']:.1f}", f"{r['p90_ms']:.1f}",
             f"{r['p99_ms']:.1f}", f"{r['cache_mb']:.1f}", f"{r['peak_rss_mb']:.0f}"] for r in latency]  # fmt: skip
    out.append(("Per-update latency", markdown_table(
        ["bearings", "particles", "updates", "p50 [ms]", "p90 [ms]", "p99 [ms]",
         "panorama cache [MB]", "peak RSS after [MB]"], body)))  # fmt: skip
    if dist:
        body = [[r.get("map", "hotel"), f"{r['particles']:,}", r["updates"], f"{r['p50_ms']:.0f}", f"{r['p90_ms']:.0f}",
                 f"{r['p99_ms']:.0f}", f"{r['max_ms']:.0f}", f"{r['first_ms']:.0f}",
                 f"{r['dropped']} / {r['received']}", f"{r['memory_mb']:.0f}" if r["memory_mb"] else "-",
                 f"{r['final_error_m']:.3f}"] for r in dist]  # fmt: skip
        out.append(("Distributed end-to-end latency", [
            f"deploy/sim.yaml without the viewer: `paper` preset, speed {args.distributed_speed:g}, "
            "one router, every service a client on loopback; hotel: the shipped route and a global "
            "start; cvssp: the imported CVSSP map along the first 60 s of tour 0, started about its "
            "first pose (sigma 0.5 m / 0.5 m / 0.5 rad). Latency: scan "
            "arrival -> arrival of the pose stamped with that scan, both at the recorder (one clock); the "
            "first update (global start, tempered) apart. Memory: the localiser's peak RSS from its last "
            "diagnostics.", "", *markdown_table(
                ["map", "particles", "updates", "p50 [ms]", "p90 [ms]", "p99 [ms]", "max [ms]",
                 "first update [ms]", "scans dropped / received", "localiser peak RSS [MB]",
                 "final error [m]"], body)]))  # fmt: skip
    if pngs:
        out.append(("Plots", [f"![{p.stem}]({p.name})" for p in pngs]))
    out.append(("How to reproduce", ["    " + command]))
    return out


def make_plots(rows: list[dict], report: Path) -> list[Path]:
    """Per-update latency (p50) against particle count, one line per bearing count."""
    from services.bench import plots

    latency = [r for r in rows if r["kind"] == "latency"]
    series = {}
    for b in sorted({r["bearings"] for r in latency}, reverse=True):
        pts = sorted((r["particles"], r["p50_ms"]) for r in latency if r["bearings"] == b)
        series[f"{b} bearings (p50)"] = ([p for p, _ in pts], [v for _, v in pts])
    if not series:
        return []
    return [plots.xy_png(plots.plot_path(report, "latency"), series, xlabel="particles",
                         ylabel="per-update latency [ms]", title="Filter update latency (one process)",
                         logx=True, logy=True)]  # fmt: skip
