"""Accuracy and speed of the offline engine on the CVSSP map (issue 3's targets).

Runs ``raspectloc_common.experiment.run_scenario`` (the code behind ``raspectloc localise``)
over a grid of tours x seeds x configurations in worker processes, then writes a dated
markdown report with the medians and spreads, plus the raw results as JSON lines.

    python benchmarks/engine.py --dataset ../shared/datasets/cvssp-ba00 \\
        --report benchmarks/reports/2026-12-14-engine.md

``--quick`` runs a small subset (tour 0, seed 0) to check the script works.
Each configuration is a name -> (preset, overrides of FilterParams) pair in CONFIGS.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from services.bench.report import cpu_model as _cpu  # noqa: E402
from services.bench.report import distribution_version as _version  # noqa: E402

FUNCTIONS = ("modl2", "sam", "kl", "wasserstein", "slk")
# name -> (preset, FilterParams overrides, ranges simulated)
CONFIGS: dict[str, tuple[str, dict, bool]] = {
    **{f"materials/{f}": ("paper", {"function": f}, False) for f in FUNCTIONS},
    "cluttered/modl2": ("cluttered", {"function": "modl2"}, False),
    "probe36/modl2": ("probe36", {"function": "modl2"}, False),
    "range-only (AMCL)": ("paper", {"eps_range": 1.0, "eps_material": 0.0}, True),
    "combined 0.5/0.5": ("paper", {"eps_range": 0.5, "eps_material": 0.5}, True),
    "materials/modl2 sum-of-cubes": (
        "paper",
        {"function": "modl2", "combination": "sum_of_cubes"},
        False,
    ),
}
TARGETS = {"materials/modl2": 0.05, "cluttered/modl2": 0.10, "probe36/modl2": 0.10}
TARGET_ANY_FUNCTION = 0.08


def run_one(job: tuple[str, str, int, str, int]) -> dict:
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams
    from raspectloc_common.trajectory import read_tum

    config, dataset, tour, map_dir, seed = job
    preset_name, overrides, ranges = CONFIGS[config]
    grid_map = MaterialMap.load(map_dir)
    truth = read_tum(Path(dataset) / "groundtruth" / f"tour{tour}.tum")
    preset = load_preset(preset_name)
    params = filter_params_for(preset, particles=1000, **overrides)
    t0 = time.perf_counter()
    scenario = Scenario.build(grid_map, truth, preset, seed, with_ranges=ranges)
    build = time.perf_counter() - t0
    result = run_scenario(scenario, params, PreprocessingParams(), InitialPose((2.0, 2.0, 2.0)),
                          scenario_build_s=build)  # fmt: skip
    r = result.report
    return {
        "config": config, "tour": tour, "seed": seed,
        "ate_rmse": r["metrics"]["ate"]["translation_m"]["rmse"],
        "ate": r["metrics"]["ate"]["translation_m"],
        "rpe": r["metrics"]["rpe"],
        "final_error_m": r["final_error_m"], "updates": r["updates"],
        "filter_wall_s": r["timing"]["filter_wall_s"],
        "breakdown": r["timing"]["filter_breakdown_s"],
        "real_time_s": r["timing"]["real_time_s"],
        "simulation_wall_s": r["timing"]["simulation_wall_s"],
    }  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--report", type=Path, required=True)
    parser.add_argument("--tours", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="tour 0, seed 0, modl2 only")
    args = parser.parse_args()
    if args.quick:
        args.tours, args.seeds, args.configs = [0], [0], ["materials/modl2"]
    from raspectloc_common.cvssp import import_cvssp

    with tempfile.TemporaryDirectory() as tmp:
        map_dir = Path(tmp) / "cvssp"
        import_cvssp(args.dataset, map_dir)
        jobs = [
            (c, str(args.dataset), t, str(map_dir), s)
            for c in args.configs
            for t in args.tours
            for s in args.seeds
        ]
        start = time.perf_counter()
        results = []
        with ProcessPoolExecutor(args.workers) as pool:
            for k, res in enumerate(pool.map(run_one, jobs), 1):
                results.append(res)
                print(f"[{k}/{len(jobs)}] {res['config']} tour {res['tour']} seed {res['seed']}: "
                      f"ATE {res['ate_rmse']:.4f} m, filter {res['filter_wall_s']:.2f} s", flush=True)  # fmt: skip
        elapsed = time.perf_counter() - start
    args.report.parent.mkdir(parents=True, exist_ok=True)
    raw = args.report.with_suffix(".jsonl")
    raw.write_text("".join(json.dumps(r) + "\n" for r in results))
    args.report.write_text(render(results, args, elapsed, raw))
    print(f"wrote {args.report} and {raw}")
    return 0


def render(results: list[dict], args: argparse.Namespace, elapsed: float, raw: Path) -> str:
    import numpy as np

    from raspectloc_common import __version__

    lines = [f"# Engine accuracy and speed on the CVSSP map ({dt.date.today().isoformat()})", ""]
    lines += ["Generated by:", "", "    " + " ".join(["python", *sys.argv]), ""]
    lines += ["## Environment", "", f"- machine: {_cpu()} ({os.cpu_count()} cores), {platform.platform()}",
              f"- python {platform.python_version()}, numpy {np.__version__}, raspectloc {__version__}, "
              f"numba {_version('numba')}, scipy {_version('scipy')}",
              f"- wall time of the whole benchmark: {elapsed / 60:.1f} min with {args.workers} workers "
              "(each run single-threaded; the two workers share the 2 cores)", ""]  # fmt: skip
    lines += ["## Setup", "",
              "- map: imported from the dataset with `raspectloc map import-cvssp` (interp512 spectra)",
              f"- tours {args.tours}, seeds {args.seeds}; 1000 particles; coarse start: truth's first pose "
              "plus a seeded offset with sigma 2 m, 2 m, 2 rad, particles spread with the same sigma",
              "- presets and filter parameters: `raspectloc_common/sim/presets/*.yaml` and `FilterParams` defaults, "
              "overrides per configuration as in `benchmarks/engine.py` CONFIGS",
              "- ATE: unaligned, over every filter update including the convergence from the coarse start; "
              "the truth is interpolated at the update stamps",
              "- filter wall time: the localiser's own work per tour (motion, preprocessing and spectral matching, "
              "sensor model, weighting, resampling), measured inside the run; the probe simulation is counted apart",
              f"- raw results: `{raw.name}`", ""]  # fmt: skip
    lines += ["## Accuracy: ATE RMSE [m], median of seeds (min-max)", ""]
    tours = sorted({r["tour"] for r in results})
    lines.append("| configuration | " + " | ".join(f"tour {t}" for t in tours) + " | target |")
    lines.append("|---" * (len(tours) + 2) + "|")
    configs = list(dict.fromkeys(r["config"] for r in results))
    for c in configs:
        cells = []
        for t in tours:
            v = [r["ate_rmse"] for r in results if r["config"] == c and r["tour"] == t]
            cells.append(f"{statistics.median(v):.4f} ({min(v):.4f}-{max(v):.4f})" if v else "-")
        target = TARGETS.get(
            c, TARGET_ANY_FUNCTION if c.startswith("materials/") and "cubes" not in c else None
        )
        lines.append(
            f"| {c} | " + " | ".join(cells) + f" | {'' if target is None else f'<= {target}'} |"
        )
    lines += [
        "",
        "## Speed: filter wall time per tour [s], median of seeds (multiple of real time)",
        "",
    ]
    lines.append(
        "| configuration | "
        + " | ".join(f"tour {t}" for t in tours)
        + " | of which preprocessing + matching (tour 0) |"
    )
    lines.append("|---" * (len(tours) + 2) + "|")
    for c in configs:
        cells = []
        for t in tours:
            rs = [r for r in results if r["config"] == c and r["tour"] == t]
            if not rs:
                cells.append("-")
                continue
            w = statistics.median(r["filter_wall_s"] for r in rs)
            cells.append(f"{w:.2f} ({rs[0]['real_time_s'] / w:.0f}x)")
        pm = [
            r["breakdown"].get("preprocess_match_s", 0)
            for r in results
            if r["config"] == c and r["tour"] == tours[0]
        ]
        lines.append(
            f"| {c} | " + " | ".join(cells) + f" | {statistics.median(pm):.2f} s |"
            if pm
            else " - |"
        )
    lines += ["", "The paper's implementation took 24 s (AMCL), 90 s (SAM), 110 s (KL), 150 s (SLK), 230 s (Mod.L2) "
              "and 1,570 s (Wasserstein) for tour 0 on the authors' machine (another machine: compare orders "
              "of magnitude, not ratios).", ""]  # fmt: skip
    lines += ["## How to reproduce", "", "    " + " ".join(["python", *sys.argv]), ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
