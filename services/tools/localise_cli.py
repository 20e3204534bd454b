"""Run the localiser offline over a simulated scenario, or over a recording.

With --truth: simulates odometry and probe readings along a ground-truth trajectory (TUM)
with a named preset, runs the particle filter, writes the estimate at every filter update
(TUM) and a JSON report: the full resolved preset (with the world), the filter's parameters,
ATE/RPE against the truth, the update count, and the filter's own wall time apart from the
simulation's. The simulator casts its rays in --world (a world folder from `raspectloc world`)
when given, else in the map itself: then the world IS the map, a self-consistent simulation
whose accuracy says little about a real robot (reports label it `world_is_map: true`).

With --recording IN.mcap: runs the same engine over the recording's odom and probe/scan
messages (scored against its sim/truth when it has one; start with --init-pose, --init-sigma
around the recorded truth, or --init global). --recording BAGDIR reads a rosbag2 folder
instead (`raspectloc export rosbag2`, or a bag from ROS 2 tools): topics are chosen by type
(nav_msgs/Odometry, raspectloc_msgs/RamanScan, sensor_msgs/LaserScan with the filter's
lidar_mount; geometry_msgs/PoseStamped on /sim/truth for scoring), frames as the messages name
them. Without --map, an MCAP recording's own map is used (the map.tar that `raspectloc record
--map` attaches; the summary and the report say which map ran); a bag needs --map: its /map
occupancy grid carries no materials.

Example (the paper's setting, materials only):
  raspectloc localise --map maps/cvssp --truth tour0.tum --preset paper --seed 0 \\
      --particles 1000 --function modl2 --eps-range 0 --eps-material 1 \\
      --init-sigma 2 2 2 --out est.tum --report report.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from raspectloc_common.config import from_mapping, load_yaml
from raspectloc_common.errors import ConfigError
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl.resampling import KldParams
from raspectloc_common.similarity import FUNCTIONS
from raspectloc_common.spectra import PreprocessingParams
from services.tools._progress import progress_reporter


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from raspectloc_common.sim.presets import preset_names

    parser.add_argument(
        "--map", type=Path,
        help="material map folder: what the filter believes (required with --truth and with a "
        "rosbag2 bag; with an MCAP recording, default: the map attached to it)",
    )  # fmt: skip
    parser.add_argument(
        "--world", type=Path,
        help="with --truth: the world folder the simulator casts rays in (raspectloc world "
        "import-gazebo / perturb); default: the map itself (a self-consistent simulation)",
    )  # fmt: skip
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--truth", type=Path, help="ground-truth trajectory (TUM) to simulate along"
    )
    source.add_argument(
        "--recording", type=Path,
        help="an MCAP recording (raspectloc record) or a rosbag2 folder to run over",
    )  # fmt: skip
    parser.add_argument(
        "--init-pose", nargs=3, type=float, metavar=("X", "Y", "YAW"),
        help="with --recording: start here [m m rad] with --init-sigma (default: the recorded truth's first pose)",
    )  # fmt: skip
    parser.add_argument(
        "--preset",
        default="paper",
        help=f"simulation preset: {', '.join(preset_names())} or a YAML file",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of every random stream (default 0)"
    )
    parser.add_argument(
        "--particles", type=int, default=1000, help="fixed particle count (default 1000)"
    )
    parser.add_argument("--kld", action="store_true", help="adaptive particle count (KLD sampling)")
    parser.add_argument(
        "--min-particles", type=int, default=500, help="KLD lower bound (default 500)"
    )
    parser.add_argument(
        "--max-particles", type=int, default=None, help="KLD upper bound (default --particles)"
    )
    parser.add_argument(
        "--function", default="modl2", choices=FUNCTIONS, help="spectral similarity (default modl2)"
    )
    parser.add_argument(
        "--eps-range", type=float, default=0.0, help="weight of the range model (default 0)"
    )
    parser.add_argument(
        "--eps-material", type=float, default=1.0, help="weight of the material model (default 1)"
    )
    parser.add_argument(
        "--ranges", action="store_true", help="simulate ranges even when --eps-range is 0"
    )
    parser.add_argument("--range-model", choices=("likelihood_field", "beam"), default=None)
    parser.add_argument(
        "--material-model", choices=("beam", "likelihood_field", "label"), default=None,
        help="beam (ray cast, default), likelihood_field (needs ranges), or label (each reading "
        "reduced to its most likely material, judged through a confusion matrix built from "
        "material_label.accuracy: the SeDAR-style baseline)",
    )  # fmt: skip
    parser.add_argument("--combination", choices=("tempered_product", "sum_of_cubes"), default=None)
    init = parser.add_mutually_exclusive_group()
    init.add_argument(
        "--init-sigma", nargs=3, type=float, metavar=("SX", "SY", "SYAW"), default=(2.0, 2.0, 2.0),
        help="coarse start: truth's first pose plus a seeded offset with these sigmas [m m rad] (default 2 2 2)",
    )  # fmt: skip
    init.add_argument(
        "--init", choices=("global",), help="global localisation (uniform over free space)"
    )
    parser.add_argument(
        "--filter-config", type=Path, help="YAML with FilterParams fields to override"
    )
    parser.add_argument(
        "--preprocessing", type=Path, help="YAML with PreprocessingParams (default pipeline)"
    )
    parser.add_argument("--out", type=Path, help="write the estimate here (TUM)")
    parser.add_argument("--report", type=Path, help="write the JSON report here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from raspectloc_common.experiment import (
        InitialPose,
        filter_params_for,
        run_scenario,
    )
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.sim.spec import check_truth, check_world
    from raspectloc_common.trajectory import read_tum, write_tum

    if args.particles < 1:
        raise ConfigError(f"--particles: must be a positive count, got {args.particles}")
    if args.seed < 0:
        raise ConfigError(f"--seed: must be >= 0, got {args.seed}")
    grid_map, map_source = _load_map(args)
    if args.recording is not None:
        if args.world is not None:
            raise ConfigError("--world: only with --truth (a recording already holds its readings)")
        return _run_recording(args, grid_map, map_source)
    truth = read_tum(args.truth)
    check_truth(truth, grid_map, str(args.truth))
    world = None
    if args.world is not None:
        world = MaterialMap.load(args.world)
        check_world(world, grid_map, str(args.world))
    preset = load_preset(args.preset)
    overrides = _filter_overrides(args)
    params = filter_params_for(preset, **overrides)
    preprocessing = _preprocessing(args)
    with_ranges = args.ranges or params.uses_range
    t0 = time.perf_counter()
    scenario = Scenario.build(
        grid_map, truth, preset, args.seed, with_ranges=with_ranges, world=world
    )
    build_s = time.perf_counter() - t0
    init = InitialPose(sigma=None if args.init == "global" else tuple(args.init_sigma))
    with progress_reporter("localising", enabled=not args.quiet) as progress:
        result = run_scenario(
            scenario, params, preprocessing, init, progress, scenario_build_s=build_s
        )
    result.report["command"] = (
        " ".join(["raspectloc", "localise", *sys.argv[2:]]) if sys.argv else None
    )
    if args.out:
        write_tum(args.out, result.estimate)
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(result.report, indent=2, default=float) + "\n")
    _print_summary(result.report)
    return 0


def _load_map(args: argparse.Namespace) -> tuple[MaterialMap, str]:
    """The map the filter believes and where it came from: --map, else an MCAP recording's
    attached map.tar; --map is required otherwise (said in so many words for a bag, whose /map
    looks like a map but carries no materials)."""
    if args.map is not None:
        return MaterialMap.load(args.map), str(args.map)
    if args.recording is not None and args.recording.is_dir():
        raise ConfigError(
            f"--map: required with the rosbag2 bag {args.recording} (its /map occupancy grid "
            "carries no materials): give the material map folder, e.g. --map maps/hotel"
        )
    if args.recording is None:
        raise ConfigError(
            "--map: required with --truth (the material map folder the filter believes)"
        )
    from raspectloc_common.map_archive import MAP_ATTACHMENT
    from raspectloc_common.rosbag2 import attached_map

    if not args.recording.is_file():
        raise ConfigError(f"--recording: no such file: {args.recording}")
    grid_map = attached_map(args.recording)
    if grid_map is None:
        raise ConfigError(
            f"--map: required: {args.recording} carries no {MAP_ATTACHMENT} (record with "
            "`raspectloc record --map DIR` to attach one), give the material map folder"
        )
    return grid_map, f"{args.recording}:{MAP_ATTACHMENT}"


def _run_recording(args: argparse.Namespace, grid_map: MaterialMap, map_source: str) -> int:
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_recording
    from raspectloc_common.sim.presets import load_preset

    params = filter_params_for(load_preset(args.preset), **_filter_overrides(args))
    preprocessing = _preprocessing(args)
    init = InitialPose(sigma=None if args.init == "global" else tuple(args.init_sigma))
    with progress_reporter("localising", enabled=not args.quiet) as progress:
        result = run_recording(args.recording, grid_map, params, preprocessing, init, args.seed,
                               args.init_pose, progress)  # fmt: skip
    result.report["map"] = map_source  # not the temporary folder an attached map unpacked to
    _write_outputs(args, result)
    timing = result.report["timing"]
    print(f"map: {map_source}")
    line = f"updates {result.report['updates']} from {result.report['scans']} scans; filter {timing['filter_wall_s']:.2f} s"
    if "metrics" in result.report:
        ate = result.report["metrics"]["ate"]["translation_m"]
        line += f"; ATE rmse {ate['rmse']:.4f} m, final {result.report['final_error_m']:.4f} m"
    print(line)
    skipped = result.report.get("skipped_messages", {})
    if skipped.get("undecodable"):
        per_topic = ", ".join(f"{t} {n}" for t, n in skipped["by_topic"].items())
        print(
            f"skipped {skipped['undecodable']} undecodable messages ({per_topic}); "
            f"`raspectloc info --check {args.recording}` lists them",
            file=sys.stderr,
        )
    return 0


def _preprocessing(args: argparse.Namespace) -> PreprocessingParams:
    if args.preprocessing:
        return from_mapping(
            PreprocessingParams, load_yaml(args.preprocessing), str(args.preprocessing)
        )
    return PreprocessingParams()


def _write_outputs(args: argparse.Namespace, result) -> None:
    from raspectloc_common.trajectory import write_tum

    if args.out:
        write_tum(args.out, result.estimate)
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(result.report, indent=2, default=float) + "\n")


def _filter_overrides(args: argparse.Namespace) -> dict:
    overrides: dict = {}
    if args.filter_config:
        data = load_yaml(args.filter_config) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"{args.filter_config}: expected a mapping of FilterParams fields")
        from raspectloc_common.mcl.params import FilterParams

        parsed = from_mapping(FilterParams, data, str(args.filter_config))
        overrides.update({k: getattr(parsed, k) for k in data})
    overrides.update(
        particles=args.particles, function=args.function,
        eps_range=args.eps_range, eps_material=args.eps_material,
    )  # fmt: skip
    for flag, key in (("range_model", "range_model"), ("material_model", "material_model"),
                      ("combination", "combination")):  # fmt: skip
        if getattr(args, flag) is not None:
            overrides[key] = getattr(args, flag)
    if args.kld:
        overrides["kld"] = KldParams(
            min_particles=args.min_particles, max_particles=args.max_particles or args.particles
        )
    return overrides


def _print_summary(report: dict) -> None:
    ate = report["metrics"]["ate"]["translation_m"]
    timing = report["timing"]
    print(
        f"updates {report['updates']}  ATE rmse {ate['rmse']:.4f} m  mean {ate['mean']:.4f} m  "
        f"max {ate['max']:.4f} m  final {report['final_error_m']:.4f} m\n"
        f"filter {timing['filter_wall_s']:.2f} s for {timing['real_time_s']:.1f} s of data "
        f"({timing['real_time_factor']:.0f}x real time); simulation {timing['simulation_wall_s']:.2f} s"
    )
