"""Evaluate an estimated trajectory against the ground truth (both TUM files).

Prints the absolute trajectory error (ATE; unaligned is primary, because the map frame is the
truth frame; SE(2)-aligned is secondary) and the relative pose error (RPE, translational and
rotational), each as rmse, mean, median, std, min and max, after associating the stamps.

JSON output (--json), one object:
  truth, estimate       {path, poses, duration_s, path_length_m}
  association           {max_difference_s, offset_s, pairs}
  ate                   {translation_m, rotation_rad, pairs, aligned, alignment {x, y, yaw}}
  ate_aligned           the same, after the least-squares SE(2) alignment (alignment = the
                        transform applied to the estimate, [m, m, rad]); null if impossible
  rpe                   {translation_m, rotation_rad, pairs, delta, unit, all_pairs}; null if
                        no pair fits
  notes                 list of strings: why a section is null
where every statistics block is {rmse, mean, median, std, min, max, count}; lengths in metres,
angles in radians, times in seconds.

Exit status: 0 on success, 2 for an unreadable or malformed file (one line naming the file and
line) or when no stamps associate.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from raspectloc_common import metrics
from raspectloc_common.errors import ConfigError, TrajectoryError
from raspectloc_common.trajectory import Trajectory, read_tum

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--truth", required=True, type=Path, help="ground-truth TUM file")
    parser.add_argument("--estimate", required=True, type=Path, help="estimated TUM file")
    parser.add_argument("--json", action="store_true", help="print one JSON object (keys above)")
    parser.add_argument(
        "--max-difference",
        type=float,
        default=0.02,
        metavar="S",
        help="largest stamp difference for associating poses [s] (default: %(default)s)",
    )
    parser.add_argument(
        "--offset",
        type=float,
        default=0.0,
        metavar="S",
        help="added to the estimate's stamps before associating [s] (default: %(default)s)",
    )
    parser.add_argument(
        "--rpe-delta",
        type=float,
        default=1.0,
        metavar="D",
        help="RPE pair spacing, in --rpe-unit (default: %(default)s)",
    )
    parser.add_argument(
        "--rpe-unit",
        choices=("m", "frame"),
        default="m",
        help="RPE spacing unit: metres travelled along the truth, or frames (default: m)",
    )
    parser.add_argument(
        "--rpe-all-pairs",
        action="store_true",
        help="RPE over every start pose instead of consecutive, non-overlapping pairs",
    )


def _check_args(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.max_difference) and args.max_difference >= 0.0):
        raise ConfigError(f"--max-difference must be >= 0 s, got {args.max_difference}")
    if not math.isfinite(args.offset):
        raise ConfigError(f"--offset must be finite, got {args.offset}")
    if not (math.isfinite(args.rpe_delta) and args.rpe_delta > 0.0):
        raise ConfigError(f"--rpe-delta must be > 0, got {args.rpe_delta}")
    if args.rpe_unit == "frame" and not args.rpe_delta.is_integer():
        raise ConfigError(
            f"--rpe-delta must be a whole number of frames with --rpe-unit frame, "
            f"got {args.rpe_delta}"
        )


def _describe(path: Path, traj: Trajectory) -> dict[str, Any]:
    return {
        "path": str(path),
        "poses": len(traj),
        "duration_s": traj.duration,
        "path_length_m": traj.path_length(),
    }


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    """The report as the JSON-ready dictionary documented in the module docstring."""
    _check_args(args)
    truth = read_tum(args.truth)
    estimate = read_tum(args.estimate)
    assoc = {"max_difference": args.max_difference, "offset": args.offset}
    primary = metrics.ate(truth, estimate, align=False, **assoc)
    report: dict[str, Any] = {
        "truth": _describe(args.truth, truth),
        "estimate": _describe(args.estimate, estimate),
        "association": {
            "max_difference_s": args.max_difference,
            "offset_s": args.offset,
            "pairs": int(primary.idx_truth.size),
        },
        "ate": primary.to_dict(),
        "ate_aligned": None,
        "rpe": None,
        "notes": [],
    }
    try:
        report["ate_aligned"] = metrics.ate(truth, estimate, align=True, **assoc).to_dict()
    except TrajectoryError as err:
        report["notes"].append(f"aligned ATE not computed: {err}")
    try:
        rel = metrics.rpe(
            truth, estimate, args.rpe_delta, args.rpe_unit, all_pairs=args.rpe_all_pairs, **assoc
        )
        report["rpe"] = rel.to_dict()
    except TrajectoryError as err:
        report["notes"].append(f"RPE not computed: {err}")
    return report


def _table(report: dict[str, Any]) -> str:
    lines = []
    for key in ("truth", "estimate"):
        d = report[key]
        lines.append(
            f"{key + ':':<10}{d['path']}  ({d['poses']} poses, {d['duration_s']:.1f} s, "
            f"{d['path_length_m']:.2f} m)"
        )
    a = report["association"]
    lines.append(f"associated {a['pairs']} pose pairs (max difference {a['max_difference_s']} s)")
    rows: list[tuple[str, dict[str, Any] | None]] = [
        ("ATE translation [m]", report["ate"]["translation_m"]),
        ("ATE rotation [rad]", report["ate"]["rotation_rad"]),
    ]
    aligned = report["ate_aligned"]
    rows += [
        ("ATE aligned translation [m]", aligned and aligned["translation_m"]),
        ("ATE aligned rotation [rad]", aligned and aligned["rotation_rad"]),
    ]
    rel = report["rpe"]
    rows += [
        ("RPE translation [m]", rel and rel["translation_m"]),
        ("RPE rotation [rad]", rel and rel["rotation_rad"]),
    ]
    width = max(len(name) for name, _ in rows)
    lines.append("")
    lines.append(f"{'':<{width}}" + "".join(f"{k:>10}" for k in STAT_KEYS) + f"{'count':>8}")
    for name, stats in rows:
        if stats is None:
            lines.append(f"{name:<{width}}{'not computed':>12}")
            continue
        cells = "".join(f"{stats[k]:>10.4f}" for k in STAT_KEYS)
        lines.append(f"{name:<{width}}{cells}{stats['count']:>8}")
    if aligned:
        t = aligned["alignment"]
        lines.append(
            f"\nalignment (estimate -> truth): x {t['x']:.4f} m, y {t['y']:.4f} m, yaw {t['yaw']:.5f} rad"
        )
    if rel:
        lines.append(f"RPE: {rel['pairs']} pairs, delta {rel['delta']:g} {rel['unit']}")
    lines += [f"note: {n}" for n in report["notes"]]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    report = evaluate(args)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(_table(report))
    return 0
