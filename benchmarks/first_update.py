"""Benchmark: the localiser's first updates in the simulated demo, on a fresh machine and after.

Runs deploy/sim.yaml as `raspectloc demo` does (the hotel map, a global start, the viewer on,
speed 2: simulated, world = map), once with an empty numba cache (NUMBA_CACHE_DIR a new folder:
a fresh machine, every kernel compiles in this run) and once more on the cache that run filled
(every later start). Per run: the localiser's warm-up [s] (its log: before it declares itself
ready), the scan-to-pose latency of the first update (the tempered global start) and of the
second (the scan that waited for the first), the rest's p50 / p99 / max [ms] (the recording, on
the recorder's clock, as the demo's summary), scans dropped. With several --trees (another
checkout, e.g. `git worktree add /tmp/base <commit>`), the trees alternate run by run with the
same deployment file, so that before and after share the machine's state.

Run:  .venv/bin/python benchmarks/first_update.py [--trees . /tmp/base] [--repeats 2]
          [--report benchmarks/reports/YYYY-MM-DD-first-update.md]
"""

from __future__ import annotations

import json
import os
import re
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.bench.report import (  # noqa: E402
    Report,
    default_report_path,
    markdown_table,
    source_commit,
    tree_arguments,
    tree_commit,
)


def one_run(tree: Path, deployment: Path, run_dir: Path, cache: Path) -> dict:
    """One deployment run of ``tree``'s code with numba's cache in ``cache``."""
    from raspectloc_common.run_summary import summarise

    run_dir.mkdir(parents=True)
    env = {**os.environ, "PYTHONPATH": str(tree.resolve()), "NUMBA_CACHE_DIR": str(cache)}
    env.pop("NUMBA_NUM_THREADS", None)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-P", "-m", "services.cli", "up", str(deployment),
                           "--log-dir", str(run_dir)], cwd=run_dir, env=env,
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        raise RuntimeError(f"{tree}: deployment failed (exit {done.returncode}): "
                           f"{(done.stderr or done.stdout)[-2000:]}")  # fmt: skip
    log = (run_dir / "localiser.log").read_text(encoding="utf-8")
    warm = re.search(r"engine warmed up in ([0-9.]+) s", log)
    summary = summarise(run_dir / "recording.mcap")
    lat = summary.latency_s * 1e3
    rest = lat[2:]
    d = summary.diagnostics
    return {"warm_up_s": float(warm.group(1)) if warm else None, "first_ms": float(lat[0]),
            "second_ms": float(lat[1]), "rest_p50_ms": float(np.percentile(rest, 50)),
            "rest_p99_ms": float(np.percentile(rest, 99)), "rest_max_ms": float(rest.max()),
            "all_p99_ms": float(np.percentile(lat, 99)), "updates": int(lat.size),
            "dropped": d.get("scans_dropped"), "received": d.get("scans_received"),
            "wall_s": time.perf_counter() - start}  # fmt: skip


def main() -> int:
    args = tree_arguments(__doc__.split("\n\n")[0], REPO, 2, "fresh + warm runs per tree",
                          "services/cli.py")  # fmt: skip
    report_path = args.report or default_report_path("first-update", REPO / "benchmarks" / "reports")
    source_commit()  # pin the code this run measures
    from services.supervisor.local import local_sim_deployment, write_deployment

    rows = []
    with tempfile.TemporaryDirectory(prefix="raspectloc-first-") as tmp:
        work = Path(tmp)
        data, _ = local_sim_deployment("benchfirst", speed=None, seed=None)
        deployment = write_deployment(data, work / "deployment.yaml")
        for repeat in range(args.repeats):
            for t, tree in enumerate(args.trees):
                cache = work / f"numba-{t}-{repeat}"
                cache.mkdir()
                for state in ("fresh", "warm"):  # the warm run reuses what the fresh one filled
                    run = one_run(tree, deployment, work / f"run-{t}-{repeat}-{state}", cache)
                    rows.append({"tree": str(tree), "commit": tree_commit(tree), "repeat": repeat,
                                 "cache": state, **run})  # fmt: skip
                    print(f"first_update: {tree} {state}: first {run['first_ms']:.0f} ms, second "
                          f"{run['second_ms']:.0f} ms, warm-up {run['warm_up_s']} s",
                          file=sys.stderr, flush=True)  # fmt: skip
    raw = report_path.with_suffix(".jsonl")
    raw.parent.mkdir(parents=True, exist_ok=True)
    raw.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")

    def med(tree: str, state: str, key: str) -> str:
        values = [r[key] for r in rows if r["tree"] == tree and r["cache"] == state and r[key] is not None]
        if not values:
            return "-"
        return f"{statistics.median(values):.1f}" if key == "warm_up_s" else f"{statistics.median(values):.0f}"

    command = shlex.join([".venv/bin/python", "benchmarks/first_update.py", *sys.argv[1:]])
    report = Report("The localiser's first updates in the simulated demo", command)
    report.add("Setup", [
        "deploy/sim.yaml as `raspectloc demo` runs it: the hotel map, global start, viewer on, "
        "speed 2, 1,000 particles, one filter thread. Simulated; the world is the map. Each tree "
        "runs the same deployment file; the trees alternate run by run.",
        "`fresh`: NUMBA_CACHE_DIR an empty folder (a fresh machine: every kernel compiles in "
        "that run); `warm`: the next run on the cache the fresh run filled.",
        "Latency: scan arrival to the pose of its update, on the recorder's clock (as the demo's "
        "summary). `rest`: the updates after the first two.",
        f"Repeats per tree and cache state: {args.repeats}; the table gives medians.",
    ])  # fmt: skip
    table = []
    for tree in args.trees:
        for state in ("fresh", "warm"):
            commit = next(r["commit"] for r in rows if r["tree"] == str(tree))
            table.append([f"{tree} ({commit})", state, med(str(tree), state, "warm_up_s"),
                          med(str(tree), state, "first_ms"), med(str(tree), state, "second_ms"),
                          med(str(tree), state, "rest_p50_ms"), med(str(tree), state, "rest_p99_ms"),
                          med(str(tree), state, "rest_max_ms"), med(str(tree), state, "all_p99_ms"),
                          med(str(tree), state, "dropped")])  # fmt: skip
    report.add("Results", markdown_table(
        ["tree", "cache", "warm-up [s]", "first [ms]", "second [ms]", "rest p50 [ms]",
         "rest p99 [ms]", "rest max [ms]", "all p99 [ms]", "scans dropped"], table))  # fmt: skip
    report.add("Every run", markdown_table(
        ["tree", "repeat", "cache", "warm-up [s]", "first [ms]", "second [ms]", "rest p99 [ms]",
         "dropped / received"],
        [[r["commit"], r["repeat"], r["cache"], r["warm_up_s"], f"{r['first_ms']:.0f}",
          f"{r['second_ms']:.0f}", f"{r['rest_p99_ms']:.0f}", f"{r['dropped']} / {r['received']}"]
         for r in rows]))  # fmt: skip
    report.add("Raw", [f"`{raw.name}`"])
    print(report.write(report_path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
