"""Rerun the benchmark reports.

raspectloc bench accuracy --dataset DIR [--tours 0 1 2] [--seeds 0 1 2] [--workers 2] ...
raspectloc bench speed --dataset DIR [--repeats 3] [--no-distributed] ...
raspectloc bench global [--dataset DIR] [--seeds 0..9] [--kidnap-maps hotel] ...
raspectloc bench world --dataset DIR [--tours 0 1 2] [--seeds 0 1 2] [--settings ...] ...
raspectloc bench realism --dataset DIR [--tours 0 1 2] [--seeds 0 1 2] [--global-seeds 10] ...
raspectloc bench mapping --dataset DIR [--tours 0 2] [--seeds 0 1 2] [--worlds ...] ...

Each writes a dated markdown report (default benchmarks/reports/<date>-bench-<name>.md) that
starts with the full command that regenerates it, raw results as JSON lines beside it, and
PNG plots (with the ``bench`` extra: pip install raspectloc[bench]).
"""

from __future__ import annotations

import argparse
import importlib

# name -> (module, one-line help). Each module provides add_arguments(parser) and run(args).
BENCHMARKS: dict[str, tuple[str, str]] = {
    "accuracy": ("services.bench.accuracy", "ATE/RPE tables of the paper on the CVSSP map"),
    "global": ("services.bench.global_loc", "global localisation and kidnapping success rates"),
    "speed": ("services.bench.speed", "filter wall time, per-update latency, memory, end-to-end"),
    "world": ("services.bench.world", "material identification and accuracy when the world is not the map"),
    "realism": ("services.bench.realism", "the filter per setting and discrepancy, labels, NEES, global (issue 12)"),
    "mapping": (
        "services.bench.mapping",
        "a material map learned from a mapping run against the painted map (issue 15)",
    ),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    for name, (module_name, help_) in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name,
            help=help_,
            description=(module.__doc__ or help_).strip(),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.set_defaults(bench_run=module.run)


def run(args: argparse.Namespace) -> int:
    return int(args.bench_run(args) or 0)
