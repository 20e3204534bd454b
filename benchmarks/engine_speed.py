"""Speed of the offline engine: the filter alone over CVSSP tour 0, per similarity function.

For each function, runs the `paper` preset with 1000 particles over tour 0 ``--repeats`` times
in this one process (sequentially, so runs do not compete for the cores) and reports the
median filter wall time (the localiser's own work: motion, preprocessing and spectral
matching, sensor model, weighting, resampling; the probe simulation is timed apart) and its
multiple of real time. Also reports per-update latency against particle count and bearings.

    python benchmarks/engine_speed.py --dataset ../shared/datasets/cvssp-ba00 \\
        --report benchmarks/reports/2026-12-14-engine-speed.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from engine import _cpu, _version  # noqa: E402

FUNCTIONS = ("sam", "kl", "wasserstein", "modl2", "slk")
PAPER_S = {"AMCL": 24, "sam": 90, "kl": 110, "slk": 150, "modl2": 230, "wasserstein": 1570}


def tour_runs(grid_map, truth, repeats: int) -> list[dict]:
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams

    preset = load_preset("paper")
    rows = []
    configs = [(f, {"function": f}, False) for f in FUNCTIONS]
    configs.append(("AMCL", {"eps_range": 1.0, "eps_material": 0.0}, True))
    # Warm-up: compile the numba kernels (cached on disk afterwards) outside the timings.
    short = truth.between(truth.stamps[0], truth.stamps[0] + 20.0)
    for _, over, ranges in configs:
        run_scenario(Scenario.build(grid_map, short, preset, 0, with_ranges=ranges),
                     filter_params_for(preset, **over), PreprocessingParams(), InitialPose())  # fmt: skip
    for name, over, ranges in configs:
        walls, breakdowns, ates = [], [], []
        for _ in range(repeats):
            scenario = Scenario.build(grid_map, truth, preset, 0, with_ranges=ranges)
            result = run_scenario(scenario, filter_params_for(preset, particles=1000, **over),
                                  PreprocessingParams(), InitialPose())  # fmt: skip
            walls.append(result.report["timing"]["filter_wall_s"])
            breakdowns.append(result.report["timing"]["filter_breakdown_s"])
            ates.append(result.report["metrics"]["ate"]["translation_m"]["rmse"])
        k = int(np.argsort(walls)[len(walls) // 2])
        rows.append({"name": name, "wall": statistics.median(walls), "walls": walls,
                     "breakdown": breakdowns[k], "ate": ates[k], "updates": result.report["updates"],
                     "real": truth.duration})  # fmt: skip
        print(
            f"{name}: {statistics.median(walls):.2f} s (runs {', '.join(f'{w:.2f}' for w in walls)})",
            flush=True,
        )
    return rows


def latency_rows(grid_map, truth) -> list[dict]:
    """Per-update wall time of process_scan on a converged filter, by particles and bearings."""
    from raspectloc_common.experiment import filter_params_for
    from raspectloc_common.mcl.filter import MaterialMcl, Scan
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams, Preprocessor

    rows = []
    for preset_name, bearings in (("paper", 361), ("probe36", 36)):
        preset = load_preset(preset_name)
        segment = truth.between(truth.stamps[0], truth.stamps[0] + 60.0)
        scenario = Scenario.build(grid_map, segment, preset, 0)
        for particles in (1_000, 10_000, 100_000):
            params = replace(
                filter_params_for(preset, particles=particles),
                update_min_d=0.0, update_min_a=0.0, odometry_buffer_s=120.0,  # whole segment at once
            )  # fmt: skip
            mcl = MaterialMcl(
                grid_map, params, Preprocessor(PreprocessingParams(), grid_map.axis), 0
            )
            mcl.initialise_gaussian(segment.poses[0], np.array([0.05, 0.05, 0.05]))
            mcl.add_odometry(scenario.odometry.stamps, scenario.odometry.poses)
            times = []
            for i in range(min(len(scenario), 40)):
                r = scenario.scan(i)
                scan = Scan(r.stamps, r.bearings, r.ranges, r.spectra, r.has_spectrum)
                t0 = time.perf_counter()
                mcl.process_scan(scan)
                times.append(time.perf_counter() - t0)
            times = np.array(times[5:]) * 1e3  # skip the first updates (annealing, cache fill)
            rows.append({"bearings": bearings, "particles": particles, "p50": float(np.median(times)),
                         "p99": float(np.percentile(times, 99)), "cache_mb": mcl.cache.nbytes / 1e6})  # fmt: skip
            print(
                f"{bearings} bearings, {particles} particles: p50 {rows[-1]['p50']:.1f} ms",
                flush=True,
            )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--report", type=Path, required=True)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    from raspectloc_common import __version__
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.trajectory import read_tum

    with tempfile.TemporaryDirectory() as tmp:
        grid_map = import_cvssp(args.dataset, Path(tmp) / "cvssp")
    truth = read_tum(args.dataset / "groundtruth" / "tour0.tum")
    tours = tour_runs(grid_map, truth, args.repeats)
    latency = latency_rows(grid_map, truth)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    cmd = " ".join(["python", *sys.argv])
    out = [f"# Engine speed: the filter alone over CVSSP tour 0 ({dt.date.today().isoformat()})", "",
           "Generated by:", "", f"    {cmd}", "", "## Environment", "",
           f"- {_cpu()} ({os.cpu_count()} cores, shared with other work: quote medians), {platform.platform()}",
           f"- python {platform.python_version()}, numpy {np.__version__}, numba {_version('numba')}, "
           f"scipy {_version('scipy')}, raspectloc {__version__}; OPENBLAS_NUM_THREADS=1", "",
           "## Setup", "",
           f"- `paper` preset (361 bearings, 12 m), 1000 particles, seed 0, coarse start sigma 2 m / 2 m / 2 rad; "
           f"tour 0 = {truth.duration:.1f} s of data; {args.repeats} runs each, median reported",
           "- filter wall time = the localiser's own work (motion, preprocessing + spectral matching, sensor "
           "model, weighting, resampling); the probe simulation is timed apart and excluded",
           "- numba kernels compiled in a warm-up run first (a fresh machine compiles them once, ~10 s, cached)",
           "", "## Tour 0, per function", "",
           "| function | filter wall [s] (runs) | x real time | preprocessing + matching [s] | rest [s] | updates | ATE RMSE [m] | paper [s] |",
           "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in tours:
        pm = r["breakdown"].get("preprocess_match_s", 0.0)
        runs = ", ".join(f"{w:.2f}" for w in r["walls"])
        out.append(f"| {r['name']} | {r['wall']:.2f} ({runs}) | {r['real'] / r['wall']:.0f}x | {pm:.2f} | "
                   f"{r['wall'] - pm:.2f} | {r['updates']} | {r['ate']:.4f} | {PAPER_S[r['name']]} |")  # fmt: skip
    out += ["", "The paper's times were measured on the authors' machine, not this one; AMCL here is the same "
            "engine with the range likelihood field only (ranges simulated).", "",
            "## Per-update latency (converged filter, every scan updates)", "",
            "| bearings | particles | p50 [ms] | p99 [ms] | panorama cache [MB] |", "|---|---|---|---|---|"]  # fmt: skip
    for r in latency:
        out.append(
            f"| {r['bearings']} | {r['particles']:,} | {r['p50']:.1f} | {r['p99']:.1f} | {r['cache_mb']:.1f} |"
        )
    out += ["", f"Peak resident memory of the benchmark process: {peak_mb:.0f} MB.", "",
            "## How to reproduce", "", f"    {cmd}", ""]  # fmt: skip
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.write_text("\n".join(out))
    print(f"wrote {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
