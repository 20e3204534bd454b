"""Benchmark: the demo's recording size per simulated minute, this tree against a baseline.

Runs ``raspectloc up deploy/sim.yaml`` (the demo's deployment: simulated odometry and probe on
the hotel map, `paper` preset, seed 0, the localiser, the recorder; no viewer) to its end, once
with the code of ``--baseline REV`` (a temporary git worktree, the same virtualenv) and once
with this tree, and reads each recording with ``recording.read_info``: bytes on disk, and per
topic the payload bytes (before chunk compression) and message counts, over the simulated
duration (the recording's log-time span). Both runs record the same simulated data (seeded),
so the difference is the encoding alone; the other topics are listed to show what the rest
of a recording costs.

Run:  .venv/bin/python benchmarks/recording_size.py --baseline HEAD~1
          [--report benchmarks/reports/YYYY-MM-DD-recording-size.md]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import msgpack
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from raspectloc_common.recording import iter_raw, read_info  # noqa: E402
from services.bench.report import Report, markdown_table, source_commit  # noqa: E402
from services.supervisor.local import free_port  # noqa: E402


def run_demo(tree: Path, work: Path) -> dict[str, Any]:
    """deploy/sim.yaml of ``tree`` (no viewer, a free port) run to its end in ``work``."""
    data = yaml.safe_load((tree / "deploy" / "sim.yaml").read_text(encoding="utf-8"))
    data["workdir"] = str(tree)
    data["router"] = {"listen": [f"tcp/127.0.0.1:{free_port()}"]}
    data["robot"] = f"size{int(time.time() * 1000) % 10**8}"
    services = data["services"]
    services.pop("viewer", None)
    for spec in services.values():
        spec["after"] = [a for a in spec.get("after", []) if a != "viewer"]
    work.mkdir(parents=True)
    path = work / "sim.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    t0 = time.monotonic()
    # PYTHONPATH: the services the supervisor starts import this tree's code too (the
    # virtualenv's editable install points at the main checkout).
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, "-m", "services.cli", "up", str(path), "--log-dir",
                           str(work)], cwd=tree, env=env, capture_output=True, text=True,
                          timeout=600, check=False)  # fmt: skip
    if done.returncode != 0:
        raise RuntimeError(f"{tree}: raspectloc up exited {done.returncode}: {done.stderr[-2000:]}")
    info = read_info(work / "recording.mcap")
    minutes = simulated_span_s(work / "recording.mcap") / 60.0
    dtypes = sorted({msgpack.unpackb(r.data)["body"]["spectra"]["dtype"]
                     for r in iter_raw(work / "recording.mcap") if r.topic == "probe/scan"})  # fmt: skip
    topics = {t.topic: {"count": t.count, "payload_mb": t.payload_bytes / 1e6}
              for t in info.topics}  # fmt: skip
    return {"tree": str(tree), "wall_s": time.monotonic() - t0, "file_mb": info.size_bytes / 1e6,
            "sim_minutes": minutes, "mb_per_sim_minute": info.size_bytes / 1e6 / minutes,
            "messages": info.messages, "complete": info.complete, "topics": topics,
            "spectra_dtypes": dtypes, "wall_minutes": info.duration_s / 60.0}  # fmt: skip


def simulated_span_s(path: Path) -> float:
    """First to last sim/clock time of recording ``path`` [s]: the simulated duration."""
    times = [msgpack.unpackb(r.data)["body"]["sim_time_ns"] for r in iter_raw(path)
             if r.topic == "sim/clock"]  # fmt: skip
    return (max(times) - min(times)) * 1e-9


def git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True,
                          check=True).stdout.strip()  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", required=True, help="git revision to compare against")
    parser.add_argument(
        "--report", type=Path,
        default=REPO / "benchmarks" / "reports" / f"{time.strftime('%Y-%m-%d')}-recording-size.md",
    )  # fmt: skip
    args = parser.parse_args(argv)
    base_rev = git("rev-parse", args.baseline)
    command = f".venv/bin/python benchmarks/recording_size.py --baseline {args.baseline}"
    source_commit()
    rows = {}
    with tempfile.TemporaryDirectory(prefix="raspectloc-size-") as tmp:
        tree = Path(tmp) / "baseline"
        git("worktree", "add", "--detach", str(tree), base_rev)
        try:
            rows["baseline"] = run_demo(tree, Path(tmp) / "run-baseline")
        finally:
            git("worktree", "remove", "--force", str(tree))
        rows["this tree"] = run_demo(REPO, Path(tmp) / "run-this")
        shutil.rmtree(Path(tmp) / "run-baseline", ignore_errors=True)
    raw = args.report.with_suffix(".jsonl")
    raw.write_text("".join(json.dumps({"run": k, **v}) + "\n" for k, v in rows.items()))
    report = Report("The demo's recording size (benchmarks/recording_size.py)", command)
    b, t = rows["baseline"], rows["this tree"]
    report.add("Setup", [
        f"- baseline: `{base_rev}` ({args.baseline}); this tree: the environment's commit",
        "- deploy/sim.yaml as shipped (world = map, SIMULATED: hotel map, `paper` preset, seed "
        "0, odometry speed 2.0, recorder with map and deployment attached) without the viewer, "
        "run to its end; sizes from `recording.read_info`; per simulated minute = over the "
        "span of the recorded sim/clock (the demo runs at 2x, so a simulated minute is half a "
        "minute of wall time); each run's services import its own tree (PYTHONPATH)",
        f"- raw results: `{raw.name}`",
    ])  # fmt: skip
    report.add("Results", markdown_table(
        ["run", "file [MB]", "simulated [min]", "MB per simulated minute", "MB per wall minute",
         "messages", "probe/scan payload [MB, before compression]", "spectra dtype", "complete"],
        [[k, f"{v['file_mb']:.1f}", f"{v['sim_minutes']:.2f}", f"{v['mb_per_sim_minute']:.1f}",
          f"{v['file_mb'] / v['wall_minutes']:.1f}", v["messages"],
          f"{v['topics'].get('probe/scan', {}).get('payload_mb', 0):.1f}",
          ", ".join(v["spectra_dtypes"]), v["complete"]] for k, v in rows.items()]))  # fmt: skip
    change = 100 * (t["mb_per_sim_minute"] / b["mb_per_sim_minute"] - 1)
    report.add("Per topic (this tree)", markdown_table(
        ["topic", "messages", "payload [MB, before compression]"],
        [[k, v["count"], f"{v['payload_mb']:.2f}"] for k, v in sorted(t["topics"].items())]))
    report.add("Change", [
        f"- {b['mb_per_sim_minute']:.1f} -> {t['mb_per_sim_minute']:.1f} MB per simulated "
        f"minute ({change:+.0f} %); the issue's target is <= 60 MB, lossless"])  # fmt: skip
    report.add("How to reproduce", ["    " + command])
    print(f"wrote {report.write(args.report)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
