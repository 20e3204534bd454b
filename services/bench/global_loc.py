"""``raspectloc bench global``: global localisation and the kidnapped robot, per sensing mode.

Global localisation: the filter starts uniform over the free space (``InitialPose(None)``) and
runs along a route on each map (the embedded hotel with the demo's route; the CVSSP map, from
``--dataset``, with the first 100 s of tour 0) in three modes: materials only, combined
(eps_R = eps_m = 0.5, ranges simulated) and range only (AMCL, ranges simulated). A run
*converges* when the unaligned position error falls under 0.5 m and stays under it to the end;
the report gives the success rate over seeds, the time and distance driven until then, the
final error and, on the hotel (whose rooms are geometrically identical), how often the final
estimate lies in another room than the robot (``hotel.place_name``).

The kidnapped robot (``services.bench.kidnap``) runs in the same pool. Every run is one
JSON line in ``<report>.jsonl`` (the numbers of the report and the curves of the plots), one
line on stderr when it finishes, and the PNG plots sit next to the report.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from raspectloc_common.errors import ConfigError, RaSpectLocError
from services.bench.report import default_report_path

log = logging.getLogger(__name__)

# mode key -> (label, filter overrides, whether readings carry ranges)
MODES: dict[str, tuple[str, dict[str, float], bool]] = {
    "materials": ("materials only", {"eps_range": 0.0, "eps_material": 1.0}, False),
    "combined": ("combined 0.5/0.5", {"eps_range": 0.5, "eps_material": 0.5}, True),
    "range": ("range only", {"eps_range": 1.0, "eps_material": 0.0}, True),
}
MAPS = ("hotel", "cvssp")
CONVERGED_M = 0.5
"""Converged: the position error is under this [m] and stays under it to the end."""
HOTEL_ROUTE = ((1.5, 7.5), (30.0, 7.5), (30.0, 5.0))
"""The demo's route on the hotel [m]: along the corridor, then into the doorway of room S6."""
SPEED_M_S = 0.5
CVSSP_SECONDS = 100.0
"""Global runs on CVSSP use the first this many seconds of tour 0 [s]."""
_CURVE_DIGITS = 4


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument(
        "--dataset", type=Path, help="CVSSP dataset folder (../shared/datasets/cvssp-ba00); "
        "without it the CVSSP part is skipped",
    )  # fmt: skip
    parser.add_argument("--maps", nargs="+", choices=MAPS, default=list(MAPS), help="maps to run")
    parser.add_argument(
        "--modes", nargs="+", choices=list(MODES), default=list(MODES), help="sensing modes"
    )
    parser.add_argument(
        "--seeds", nargs="+", default=["0..9"], metavar="SEED",
        help="seeds: integers and inclusive ranges A..B (default 0..9)",
    )  # fmt: skip
    parser.add_argument("--particles", type=int, default=1000, help="particles (default 1000)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--preset", default="paper", help="simulation preset (default paper)")
    parser.add_argument(
        "--report", type=Path, help="markdown report (default benchmarks/reports/<date>-bench-global.md)"
    )  # fmt: skip
    parser.add_argument(
        "--duration", type=float, metavar="S",
        help="use at most the first S seconds of each global route (for quick checks)",
    )  # fmt: skip
    parser.add_argument(
        "--kidnap-duration", type=float, metavar="S",
        help="use at most S seconds of each kidnap segment (for quick checks)",
    )  # fmt: skip
    parser.add_argument("--no-kidnap", action="store_true", help="skip the kidnapped robot")
    parser.add_argument(
        "--kidnap-maps", nargs="+", choices=MAPS, help="maps of the kidnap runs (default --maps)"
    )
    parser.add_argument(
        "--kidnap-seeds",
        nargs="+",
        metavar="SEED",
        help="seeds of the kidnap runs (default --seeds)",
    )
    parser.add_argument(
        "--injections", nargs="+", choices=["off", "nav2", "fast"], default=["off", "nav2", "fast"],
        help="augmented-MCL settings of the kidnap runs (default all three)",
    )  # fmt: skip


def parse_seeds(tokens: Sequence[str], flag: str = "--seeds") -> list[int]:
    """Seeds from tokens "N" or "A..B" (inclusive), in order, without repeats."""
    seeds: list[int] = []
    for token in tokens:
        m = re.fullmatch(r"(\d+)(?:\.\.(\d+))?", str(token).strip())
        if m is None:
            raise ConfigError(f"{flag}: {token!r} is not an integer >= 0 or a range A..B")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise ConfigError(f"{flag}: range {token!r} runs backwards")
        seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    if not seeds:
        raise ConfigError(f"{flag}: give at least one seed")
    return seeds


def run(args: argparse.Namespace) -> int:
    from services.bench import kidnap
    from services.bench.global_report import write_outputs
    from services.bench.report import source_commit

    source_commit()  # pin the code this run measures
    seeds = parse_seeds(args.seeds)
    k_seeds = (
        seeds if args.kidnap_seeds is None else parse_seeds(args.kidnap_seeds, "--kidnap-seeds")
    )
    _check_args(args)
    # Before the pool starts, so the workers inherit it (see services/cli.py for why).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    maps = list(dict.fromkeys(args.maps))
    if "cvssp" in maps and args.dataset is None:
        print("bench global: no --dataset given, skipping the CVSSP map", file=sys.stderr)
        maps.remove("cvssp")
    if not maps:
        raise ConfigError("bench global: no map left to run (give --dataset for cvssp)")
    report = args.report or default_report_path("bench-global")
    with tempfile.TemporaryDirectory(prefix="raspectloc-bench-global-") as tmp:
        sources = _map_sources(maps, args.dataset, Path(tmp))
        common = {"particles": args.particles, "preset": args.preset}
        jobs = [
            {**common, **sources[m], "kind": "global", "map": m, "mode": mode, "seed": s,
             "duration": args.duration}
            for m in maps for mode in args.modes for s in seeds
        ]  # fmt: skip
        if not args.no_kidnap:
            k_maps = [m for m in maps if args.kidnap_maps is None or m in args.kidnap_maps]
            jobs += kidnap.jobs(
                k_maps, args.modes, k_seeds, sources, common, args.kidnap_duration, args.injections
            )
        records = execute(jobs, args.workers)
    paths = write_outputs(records, Path(report), _command(args, seeds, k_seeds), args)
    for path in paths:
        print(f"wrote {path}")
    return 0


def _check_args(args: argparse.Namespace) -> None:
    if args.particles < 1:
        raise ConfigError(f"--particles: must be >= 1, got {args.particles}")
    if args.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {args.workers}")
    for name in ("duration", "kidnap_duration"):
        value = getattr(args, name)
        if value is not None and not (np.isfinite(value) and value > 0):
            raise ConfigError(f"--{name.replace('_', '-')}: must be > 0 seconds, got {value}")
    if args.dataset is not None and not Path(args.dataset).is_dir():
        raise ConfigError(f"--dataset: {args.dataset} is not a folder")
    from raspectloc_common.sim.presets import load_preset

    load_preset(args.preset)  # fails here, naming the known presets, not in every worker


def _map_sources(maps: list[str], dataset: Path | None, tmp: Path) -> dict[str, dict[str, str]]:
    """Per map: its folder and (CVSSP) the tour file; CVSSP is imported into ``tmp``."""
    sources = {}
    if "hotel" in maps:
        sources["hotel"] = {"map_dir": str(_repo_hotel()), "tour": ""}
    if "cvssp" in maps:
        from raspectloc_common.cvssp import import_cvssp

        assert dataset is not None
        import_cvssp(dataset, tmp / "cvssp")
        sources["cvssp"] = {
            "map_dir": str(tmp / "cvssp"), "tour": str(Path(dataset) / "groundtruth" / "tour0.tum")
        }  # fmt: skip
    return sources


def _repo_hotel() -> Path:
    here = Path(__file__).resolve().parents[2] / "maps" / "hotel"
    if not (here / "map.yaml").is_file():
        raise RaSpectLocError(f"{here}: the embedded hotel map is missing")
    return here


def _command(args: argparse.Namespace, seeds: list[int], k_seeds: list[int]) -> str:
    from services.bench.report import command_line

    argv = ["bench", "global"]
    if args.dataset is not None:
        argv += ["--dataset", str(args.dataset)]
    argv += ["--maps", *args.maps, "--modes", *args.modes, "--seeds", *_seed_tokens(seeds)]
    argv += ["--particles", str(args.particles), "--workers", str(args.workers)]
    argv += ["--preset", args.preset]
    if args.report is not None:
        argv += ["--report", str(args.report)]
    for flag, value in (("--duration", args.duration), ("--kidnap-duration", args.kidnap_duration)):
        if value is not None:
            argv += [flag, f"{value:g}"]
    if args.no_kidnap:
        argv.append("--no-kidnap")
        return command_line(argv)
    if args.kidnap_maps is not None:
        argv += ["--kidnap-maps", *args.kidnap_maps]
    if k_seeds != seeds:
        argv += ["--kidnap-seeds", *_seed_tokens(k_seeds)]
    if list(args.injections) != ["off", "nav2", "fast"]:
        argv += ["--injections", *args.injections]
    return command_line(argv)


def _seed_tokens(seeds: list[int]) -> list[str]:
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return [f"{seeds[0]}..{seeds[-1]}"]
    return [str(s) for s in seeds]


def execute(jobs: list[dict[str, Any]], workers: int) -> list[dict[str, Any]]:
    """Run ``jobs`` in a process pool; one stderr line per finished run; results in job order."""
    from services.bench import kidnap

    runners: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
        "global": run_global, "kidnap": kidnap.run_kidnap,
    }  # fmt: skip
    out: list[dict[str, Any] | None] = [None] * len(jobs)
    # spawn: the workers start clean (no inherited threads or numba state from the caller).
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(runners[j["kind"]], j): i for i, j in enumerate(jobs)}
        for done, future in enumerate(as_completed(futures), 1):
            record = future.result()
            out[futures[future]] = record
            print(f"[{done}/{len(jobs)}] {progress_line(record)}", file=sys.stderr, flush=True)
    return [r for r in out if r is not None]


def progress_line(r: dict[str, Any]) -> str:
    """One line about a finished run, for stderr."""
    head = f"{r['kind']} {r['map']} {r['mode']} seed {r['seed']}"
    if r["kind"] == "kidnap":
        head += f" injection {r['injection']}"
        ok = f"recovered after {r['recovery_time_s']:.1f} s" if r["recovered"] else "not recovered"
    else:
        ok = f"converged at {r['converged_time_s']:.1f} s" if r["converged"] else "not converged"
    return f"{head}: {ok}, final error {r['final_error_m']:.3f} m ({r['run_wall_s']:.1f} s)"


# ---- worker side -------------------------------------------------------------------------


def settle_index(errors: np.ndarray, start: int = 0, threshold: float = CONVERGED_M) -> int | None:
    """First index >= start from which every error is under ``threshold``; None if none."""
    e = np.asarray(errors, dtype=np.float64)[start:]
    if e.size == 0 or not e[-1] < threshold:
        return None
    bad = np.flatnonzero(~(e < threshold))
    return start + (int(bad[-1]) + 1 if bad.size else 0)


def travelled(truth, stamps: np.ndarray, jumps: Sequence[float] = ()) -> np.ndarray:
    """Distance driven along ``truth`` up to each of ``stamps`` [m], teleports not counted."""
    steps = np.hypot(*np.diff(truth.poses[:, :2], axis=0).T)
    for t in jumps:  # the step that ends at a teleport's first stamp is the jump itself
        steps[int(np.searchsorted(truth.stamps, t)) - 1] = 0.0
    cumulative = np.concatenate([[0.0], np.cumsum(steps)])
    return np.interp(stamps, truth.stamps, cumulative)


def setup(job: dict[str, Any]):
    """Map, preset and filter parameters of ``job`` (in a worker)."""
    from raspectloc_common.experiment import filter_params_for
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.presets import load_preset

    grid_map = MaterialMap.load(job["map_dir"])
    preset = load_preset(job["preset"])
    overrides = dict(MODES[job["mode"]][1], **job.get("filter", {}))
    return grid_map, preset, filter_params_for(preset, particles=job["particles"], **overrides)


def global_truth(job: dict[str, Any]):
    """The truth route of a global run, cut to ``job['duration']`` seconds when given."""
    from raspectloc_common.sim.route import waypoint_route
    from raspectloc_common.trajectory import read_tum

    if job["map"] == "hotel":
        truth, seconds = waypoint_route(HOTEL_ROUTE, SPEED_M_S, name="hotel demo route"), None
    else:
        truth, seconds = read_tum(job["tour"]), CVSSP_SECONDS
    if job.get("duration") is not None:
        seconds = min(seconds or np.inf, job["duration"])
    if seconds is not None:
        truth = truth.between(truth.stamps[0], truth.stamps[0] + seconds)
    return truth


def place_check(job: dict[str, Any], estimate, truth) -> tuple[str | None, str | None]:
    """(estimated place, true place) at the last update on the hotel; (None, None) elsewhere."""
    if job["map"] != "hotel":
        return None, None
    from raspectloc_common.hotel import place_name

    est = estimate.poses[-1]
    tru = truth.interpolate([estimate.stamps[-1]]).poses[0]
    return place_name(est[0], est[1]), place_name(tru[0], tru[1])


def curve(times: np.ndarray, distances: np.ndarray, errors: np.ndarray) -> dict[str, list]:
    r = _CURVE_DIGITS
    return {
        "time_s": np.round(times, r).tolist(),
        "distance_m": np.round(distances, r).tolist(),
        "error_m": np.round(errors, r).tolist(),
    }


def run_global(job: dict[str, Any]) -> dict[str, Any]:
    """One global-localisation run (in a worker): a JSON-ready record."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from raspectloc_common.experiment import InitialPose, run_scenario
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams

    t0 = time.perf_counter()
    grid_map, preset, params = setup(job)
    truth = global_truth(job)
    world = None
    if job.get("world_dir"):
        from raspectloc_common.material_map import MaterialMap

        world = MaterialMap.load(job["world_dir"])
    scenario = Scenario.build(grid_map, truth, preset, job["seed"], MODES[job["mode"]][2], world)
    result = run_scenario(scenario, params, PreprocessingParams(), InitialPose(None))
    est = result.estimate
    times = est.stamps - truth.stamps[0]
    dist = travelled(truth, est.stamps)
    k = settle_index(result.errors)
    place, true_place = place_check(job, est, truth)
    return {
        "kind": "global", "map": job["map"], "mode": job["mode"], "seed": job["seed"],
        "particles": job["particles"], "preset": job["preset"], "route": truth.name,
        "world": scenario.report()["world"],
        "route_s": truth.duration, "route_m": truth.path_length(), "updates": len(est),
        "converged": k is not None, "converged_update": k,
        "converged_time_s": None if k is None else float(times[k]),
        "converged_distance_m": None if k is None else float(dist[k]),
        "final_error_m": float(result.errors[-1]), "final_place": place, "true_place": true_place,
        "wrong_place": None if place is None else place != true_place,
        "filter_wall_s": result.report["timing"]["filter_wall_s"],
        "run_wall_s": time.perf_counter() - t0, "curve": curve(times, dist, result.errors),
    }  # fmt: skip


def write_jsonl(records: list[dict[str, Any]], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8") as f:
        for r in records:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    return path
