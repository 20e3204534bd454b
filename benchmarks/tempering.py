"""Sweep of the per-reading tempering (``reading_temperature``): filter consistency (2-D NEES),
effective sample size and ATE, to choose the default by measurement (issue 12).

    python benchmarks/tempering.py --dataset ../shared/datasets/cvssp-ba00 \
        [--temperatures 0.02 0.05 0.1 0.2 0.5 1.0] [--tours 0] [--seeds 0] [--workers 2]

Settings: `paper` with the world = the map (self-consistent) and `field` in the authors' Gazebo
world of the floor (registered to the map), both combined 0.5/0.5, 1000 particles, start sigma
2 m / 2 m / 2 rad. Writes benchmarks/reports/<date>-tempering.md (+ .jsonl).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.bench._pool import run_jobs  # noqa: E402
from services.bench.report import (  # noqa: E402
    Report,
    default_report_path,
    markdown_table,
    median_spread,
    source_commit,
)

SETTINGS = {"paper / world = map": ("paper", False), "field / Gazebo world": ("field", True)}


def run_job(job: dict) -> dict:
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams
    from raspectloc_common.trajectory import read_tum

    preset_name, in_world = SETTINGS[job["setting"]]
    grid = MaterialMap.load(job["map"])
    world = MaterialMap.load(job["world"]) if in_world else None
    truth = read_tum(Path(job["dataset"]) / "groundtruth" / f"tour{job['tour']}.tum")
    preset = load_preset(preset_name)
    scenario = Scenario.build(grid, truth, preset, job["seed"], True, world)
    params = filter_params_for(preset, particles=1000, eps_range=0.5, eps_material=0.5,
                               reading_temperature=job["temperature"])  # fmt: skip
    r = run_scenario(scenario, params, PreprocessingParams(), InitialPose((2.0, 2.0, 2.0))).report
    return {**job, "ate_rmse": r["metrics"]["ate"]["translation_m"]["rmse"],
            "final_error_m": r["final_error_m"], **r["consistency"]}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--temperatures", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2, 0.5, 1.0])
    ap.add_argument("--tours", type=int, nargs="+", default=[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--report", type=Path, default=None)
    args = ap.parse_args()
    source_commit()  # pin the code this run measures
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.world.gazebo import import_gazebo

    report_path = args.report or REPO / default_report_path("tempering")
    command = " ".join(["python", "benchmarks/tempering.py", *sys.argv[1:]])
    rows: list[dict] = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        map_dir, world_dir = Path(tmp) / "cvssp", Path(tmp) / "gazebo"
        import_cvssp(args.dataset, map_dir)
        import_gazebo(args.dataset / "gazebo" / "BA00_world.sdf", world_dir, map_dir)
        jobs = [{"setting": s, "temperature": t, "tour": tour, "seed": seed,
                 "dataset": str(args.dataset), "map": str(map_dir), "world": str(world_dir)}
                for s in SETTINGS for t in args.temperatures for tour in args.tours
                for seed in args.seeds]  # fmt: skip

        def finished(k: int, job: dict, row: dict) -> None:
            rows.append(row)
            print(f"[{k}/{len(jobs)}] {job['setting']} T={job['temperature']:g} tour {job['tour']} "
                  f"seed {job['seed']}: ATE {row['ate_rmse']:.3f} m, NEES "
                  f"{row['nees_2d_mean_converged']:.2f}, ESS {row['ess_ratio_median']:.2f}",
                  file=sys.stderr, flush=True)  # fmt: skip

        run_jobs(jobs, run_job, args.workers, finished)
    elapsed = time.perf_counter() - start
    raw = report_path.with_suffix(".jsonl")
    raw.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    table = []
    for s in SETTINGS:
        for t in args.temperatures:
            sel = [r for r in rows if r["setting"] == s and r["temperature"] == t]
            table.append([s, f"{t:g}", median_spread([r["ate_rmse"] for r in sel]),
                          median_spread([r["nees_2d_mean_converged"] for r in sel], 2),
                          median_spread([r["nees_2d_median_converged"] for r in sel], 2),
                          median_spread([r["ess_ratio_median"] for r in sel], 2),
                          median_spread([r["ess_below_half_fraction"] for r in sel], 2)])  # fmt: skip
    report = Report("Per-reading tempering: consistency and accuracy", command)
    report.add("Setup", [
        f"- tours {args.tours}, seeds {args.seeds}; combined eps 0.5/0.5 (product fusion), 1000 "
        "particles, start sigma 2 m / 2 m / 2 rad; `paper` cast in the map itself (world = map), "
        "`field` in the authors' Gazebo world registered to the map",
        "- NEES: 2-D normalised estimation error squared of the estimate's x-y covariance against "
        "the truth, over the updates after the first tenth (a consistent filter averages 2; the "
        "issue's target band is 1-4); ESS: effective sample size / particles before resampling",
        f"- {len(rows)} runs in {elapsed / 60:.1f} min, {args.workers} workers; raw: `{raw.name}`",
    ])  # fmt: skip
    report.add("Results", markdown_table(
        ["setting", "reading_temperature", "ATE RMSE [m]", "NEES mean", "NEES median",
         "ESS ratio median", "updates with ESS < N/2"], table))  # fmt: skip
    report.write(report_path)
    print(f"wrote {report_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
