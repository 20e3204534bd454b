"""Benchmark: a soak run of deploy/sim.yaml for an hour, sampled every minute, slopes reported.

The script loads ``deploy/sim.yaml`` (simulated odometry and probe on the hotel map, a global
start, the localiser with its saved-pose restart, the recorder) and changes only what a long
run needs:

- the route drives the corridor back and forth (the deployment's lobby -> corridor waypoints,
  repeated) for the whole run plus a margin, at the deployment's 0.5 m/s;
- odometry ``speed`` 1.0 (real time, as on a robot: sim.yaml's 2.0 is for a short demo);
- the router on a free loopback port, the key root unique to this run;
- no viewer unless ``--viewer`` (an hour of .rrd is a viewer's cost, not the localiser's).

It starts the deployment with ``raspectloc up`` and from one client session subscribes to the
robot's ``probe/scan`` (raw: only the header is read), ``loc/pose``, ``loc/diagnostics`` and
``sim/truth``. Every ``--sample-s`` (60 s) it records, for the minute just ended:

- each service's resident set (VmRSS) and CPU (utime + stime over the minute, % of one core);
- scan-to-pose latency: a scan's arrival here -> the arrival of the update pose stamped with
  it (one clock), p50 / p99 / max, and the number of updates;
- the localiser's scan counters (received, dropped, processed) over the minute;
- the median position error of the minute's update poses against the nearest truth sample;
- the recording's size on disk.

Slopes are least-squares lines through the samples after ``--warmup-s`` (default 300 s: the
first minutes hold the numba compile, the global start's convergence and the allocator's
first growth), in units per hour. After the run the supervisor is stopped with SIGINT (its
ordered stop) and the recording is checked as ``raspectloc info --check`` does (every chunk
CRC-checked, every message decoded): the number of messages, and how many did not decode.

Run:  .venv/bin/python benchmarks/soak.py [--duration-s 3600] [--sample-s 60]
          [--report benchmarks/reports/YYYY-MM-DD-soak.md] [--keep DIR]
Short trial: --duration-s 300 --sample-s 30 --warmup-s 60.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(HERE))

from fleet import (  # noqa: E402  (a sibling benchmark: the same probes of a running fleet)
    RobotProbe,
    _errors,
    _f,
    _pct,
    children_by_name,
    cpu_s,
    git_head,
    memory_mb,
    stop,
    wait_port,
)

from raspectloc_common.bus import BusConfig, open_session  # noqa: E402
from services.bench.report import Report, markdown_table, source_commit  # noqa: E402
from services.supervisor.local import free_port  # noqa: E402

LEG_TIME_MARGIN = 1.25  # routes are sized from the straight legs; turns take the rest
SERVICES = ("localiser", "recorder", "probe", "odometry", "viewer")


def soak_deployment(duration_s: float, port: int, robot: str, viewer: bool) -> dict[str, Any]:
    """deploy/sim.yaml with the long route, real-time speed, this run's port and root."""
    data = yaml.safe_load((REPO / "deploy" / "sim.yaml").read_text(encoding="utf-8"))
    data["deployment"] = "soak"
    data["robot"] = robot
    data["workdir"] = str(REPO)
    data["router"] = {"listen": [f"tcp/127.0.0.1:{port}"]}
    route = data["scenario"]["route"]
    a, b = route["waypoints"][0], route["waypoints"][1]
    leg_s = math.dist(a, b) / route["speed_m_s"]
    legs = int(math.ceil((duration_s + 300.0) * LEG_TIME_MARGIN / leg_s)) + 1
    route["waypoints"] = [a if k % 2 == 0 else b for k in range(legs + 1)]
    services = data["services"]
    services["odometry"]["config"]["sim"]["speed"] = 1.0
    if not viewer:
        del services["viewer"]
        services["odometry"]["after"] = [s for s in services["odometry"]["after"] if s != "viewer"]
    return data


def sample(sup_pid: int, probe: RobotProbe, recording: Path, t_run0: float,
           previous: dict[str, Any] | None) -> dict[str, Any]:  # fmt: skip
    """One minute's figures (``previous`` holds the last sample's counters and CPU)."""
    now_ns = time.monotonic_ns()
    pids = children_by_name(sup_pid)
    cpu = {name: cpu_s(pid) for name, pid in pids.items()}
    cpu["supervisor"] = cpu_s(sup_pid)
    diag = probe.snapshot_diag()
    row: dict[str, Any] = {"t_s": (now_ns * 1e-9) - t_run0, "load": os.getloadavg()[0]}
    for name, pid in pids.items():
        row[f"{name.rsplit('-', 1)[-1]}_rss_mb"] = memory_mb(pid)[0]
    row["localiser_hwm_mb"] = memory_mb(pids.get(_named(pids, "localiser"), -1))[1]
    row["recording_mb"] = recording.stat().st_size / 1e6 if recording.exists() else 0.0
    row["pids"] = pids
    if previous is not None:
        span = (now_ns - previous["_ns"]) * 1e-9
        for name in cpu:
            c0, c1 = previous["_cpu"].get(name), cpu[name]
            same = previous["pids"].get(name) == pids.get(name) or name == "supervisor"
            if c0 is not None and c1 is not None and same:
                row[f"{name.rsplit('-', 1)[-1]}_cpu_pct"] = 100 * (c1 - c0) / span
        with probe.lock:
            scans = {s: a for s, a in probe.scans.items() if previous["_ns"] <= a < now_ns}
            updates = dict(probe.updates)
            truth = np.array(probe.truth) if probe.truth else np.zeros((0, 3))
        lat = np.array([(updates[s][0] - a) * 1e-6 for s, a in scans.items() if s in updates])
        err = _errors([(s, updates[s][1], updates[s][2]) for s in scans if s in updates], truth)
        row |= {
            "updates": int(lat.size), "p50_ms": _pct(lat, 50), "p99_ms": _pct(lat, 99),
            "max_ms": float(lat.max()) if lat.size else None,
            "median_error_m": float(np.median(err)) if err.size else None,
            "max_error_m": float(err.max()) if err.size else None,
        }  # fmt: skip
        d0 = previous["_diag"]
        for key in ("scans_received", "scans_dropped", "scans_processed"):
            if key in diag:
                row[key] = diag[key] - d0.get(key, 0)
        restarts = diag.get("restarts")
        if restarts is not None:
            row["restarts"] = restarts
    row["_ns"], row["_cpu"], row["_diag"] = now_ns, cpu, diag
    return row


def _named(pids: dict[str, int], kind: str) -> str:
    return next((n for n in pids if n.rsplit("-", 1)[-1] == kind), "")


def prune(probe: RobotProbe, before_ns: int) -> None:
    """Forget scans, updates and truth older than ``before_ns`` (the client must not grow)."""
    with probe.lock:
        probe.scans = {s: a for s, a in probe.scans.items() if a >= before_ns}
        keep = {s for s in probe.scans}
        probe.updates = {s: u for s, u in probe.updates.items() if s in keep or u[0] >= before_ns}
        if probe.truth:
            oldest = min(probe.scans, default=None)
            if oldest is not None:
                probe.truth = [t for t in probe.truth if t[0] >= oldest - 5_000_000_000]


def slope_per_hour(rows: list[dict], key: str, warmup_s: float) -> tuple[float, int] | None:
    """Least-squares slope of ``key`` over time after the warm-up [unit / h], and the count."""
    pts = [(r["t_s"], r[key]) for r in rows if r["t_s"] >= warmup_s and r.get(key) is not None]
    if len(pts) < 3:
        return None
    t, v = np.array(pts).T
    return float(np.polyfit(t / 3600.0, v, 1)[0]), len(pts)


SLOPE_QUANTITIES = (
    ("localiser_rss_mb", "localiser RSS", "MB"), ("recorder_rss_mb", "recorder RSS", "MB"),
    ("probe_rss_mb", "probe RSS", "MB"), ("odometry_rss_mb", "odometry RSS", "MB"),
    ("p50_ms", "latency p50", "ms"), ("p99_ms", "latency p99", "ms"),
    ("localiser_cpu_pct", "localiser CPU", "% core"),
    ("median_error_m", "median position error", "m"),
    ("recording_mb", "recording size", "MB"),
)  # fmt: skip
"""(sample key, label, unit) of the quantities whose slopes the reports list."""


def slope_rows(rows: list[dict], warmup_s: float, quantities=SLOPE_QUANTITIES) -> list[list]:
    """[label, unit, median, min, max, slope per hour, samples] per quantity after the warm-up."""
    out = []
    for key, label, unit in quantities:
        vals = [r[key] for r in rows if r["t_s"] >= warmup_s and r.get(key) is not None]
        fit = slope_per_hour(rows, key, warmup_s)
        if fit is None or not vals:
            continue
        digits = 3 if unit == "m" else 1
        out.append([label, unit, _f(float(np.median(vals)), digits), _f(min(vals), digits),
                    _f(max(vals), digits), f"{fit[0]:+.{digits + 1}f}", fit[1]])  # fmt: skip
    return out


def check_recording(path: Path) -> dict[str, Any]:
    """``raspectloc info --check``'s result (every message decoded) and the message count."""
    from raspectloc_common.recording import read_info
    from services.tools.info_cli import check

    t0 = time.monotonic()
    result = check(str(path))
    result["check_s"] = time.monotonic() - t0
    info = read_info(str(path))
    result["recorded_messages"] = info.messages
    result["complete"] = info.complete
    return result


def run(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    port, robot = free_port(), f"soak{uuid.uuid4().hex[:6]}"
    deployment = work / "soak.yaml"
    deployment.write_text(yaml.safe_dump(soak_deployment(args.duration_s, port, robot,
                                                         args.viewer), sort_keys=False))  # fmt: skip
    recording = work / "recording.mcap"
    log = (work / "supervisor.out").open("w")
    load0 = os.getloadavg()
    sup = subprocess.Popen([sys.executable, "-m", "services.cli", "up", str(deployment),
                            "--log-dir", str(work)], cwd=REPO, stdout=log,
                           stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
    probe = RobotProbe(robot)
    rows: list[dict[str, Any]] = []
    out: dict[str, Any] = {"load_before": load0, "robot": robot}
    try:
        wait_port(port, 30.0)
        bus_cfg = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",), root="rsl")
        with open_session(bus_cfg) as bus:
            probe.subscribe(bus)
            t_run0 = time.monotonic()
            previous = sample(sup.pid, probe, recording, t_run0, None)
            while time.monotonic() - t_run0 < args.duration_s:
                time.sleep(min(args.sample_s, max(0.0, args.duration_s
                                                  - (time.monotonic() - t_run0))))  # fmt: skip
                if sup.poll() is not None:
                    out["ended_early"] = f"the supervisor ended (exit {sup.returncode})"
                    break
                row = sample(sup.pid, probe, recording, t_run0, previous)
                rows.append({k: v for k, v in row.items() if not k.startswith("_")})
                previous = row
                prune(probe, row["_ns"] - 10_000_000_000)
                print(f"soak: {row['t_s']:6.0f} s  localiser RSS {_f(row.get('localiser_rss_mb'))} MB"
                      f"  p99 {_f(row.get('p99_ms'))} ms  error {_f(row.get('median_error_m'), 3)} m"
                      f"  recording {row['recording_mb']:.0f} MB  load {row['load']:.2f}",
                      file=sys.stderr, flush=True)  # fmt: skip
                partial = args.report.with_suffix(".partial.jsonl")
                partial.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    finally:
        t_stop = time.monotonic()
        out["supervisor_exit"] = stop(sup)
        out["stop_s"] = time.monotonic() - t_stop
        log.close()
    lines = (work / "supervisor.out").read_text(errors="replace").splitlines()
    out["restarts"] = [ln for ln in lines if "[supervisor]" in ln and "restart" in ln][-10:]
    out["rows"] = rows
    if recording.exists():
        out["recording_mb"] = recording.stat().st_size / 1e6
        out["check"] = check_recording(recording)
    return out


def write_report(out: dict[str, Any], args: argparse.Namespace, command: str, head: str) -> Path:
    rows = out["rows"]
    raw = args.report.with_suffix(".jsonl")
    raw.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    report = Report("Soak: deploy/sim.yaml for an hour (benchmarks/soak.py)", command)
    busy = max([out["load_before"][0], *(r["load"] for r in rows)], default=0.0) > 1.5
    report.add("Setup", [
        f"- `git rev-parse HEAD`: {head}",
        f"- world = map (SIMULATED: the probe reads spectra from the hotel map the localiser "
        f"uses); deploy/sim.yaml as shipped (paper preset, seed 0, global start, saved-pose "
        f"restart, recorder with the map and deployment attached) except: the route drives the "
        f"corridor (1.5, 7.5) <-> (30, 7.5) back and forth at 0.5 m/s, odometry speed 1.0 "
        f"(real time), {'with' if args.viewer else 'no'} viewer, router on a loopback port",
        f"- {args.duration_s:g} s of wall time, a sample every {args.sample_s:g} s; slopes "
        f"through the samples after {args.warmup_s:g} s (least squares, per hour)",
        "- latency: scan arrival -> arrival of the update pose stamped with it, at this "
        "benchmark's client (one clock); CPU from /proc/<pid>/stat, % of one core",
        f"- load average before: {out['load_before'][0]:.2f}; per sample in the raw rows",
        ("- **other work shared the machine during the run** (load above 1.5 in some "
         "minutes): latencies are upper bounds" if busy else
         "- the machine was otherwise quiet (load <= 1.5 in every sample)"),
        f"- raw samples: `{raw.name}`",
    ])  # fmt: skip
    slopes = slope_rows(rows, args.warmup_s, SLOPE_QUANTITIES)
    report.add(
        "Slopes (after the warm-up)",
        markdown_table(
            ["quantity", "unit", "median", "min", "max", "slope [unit / h]", "samples"], slopes
        ),
    )
    report.add("Per sample", markdown_table(
        ["t [s]", "localiser RSS [MB]", "localiser CPU [%]", "recorder RSS [MB]", "updates",
         "p50 [ms]", "p99 [ms]", "max [ms]", "scans dropped / received", "median error [m]",
         "recording [MB]", "load"],
        [[_f(r["t_s"]), _f(r.get("localiser_rss_mb")), _f(r.get("localiser_cpu_pct")),
          _f(r.get("recorder_rss_mb")), r.get("updates", "-"), _f(r.get("p50_ms")),
          _f(r.get("p99_ms")), _f(r.get("max_ms")),
          f"{r.get('scans_dropped', '-')} / {r.get('scans_received', '-')}",
          _f(r.get("median_error_m"), 3), _f(r["recording_mb"]), f"{r['load']:.2f}"]
         for r in rows]))  # fmt: skip
    end = [
        f"- supervisor exit status after SIGINT: {out['supervisor_exit']} "
        f"(ordered stop took {out['stop_s']:.1f} s)"
    ]
    if out.get("ended_early"):
        end.append(f"- **the run ended early**: {out['ended_early']}")
    end.append("- supervisor restart lines: " + ("; ".join(out["restarts"]) or "none"))
    chk = out.get("check")
    if chk is not None:
        end.append(
            f"- recording: {out['recording_mb']:.0f} MB; `info --check` "
            f"({chk['check_s']:.0f} s): {json.dumps(_check_summary(chk))}"
        )
    report.add("End of the run", end)
    report.add("How to reproduce", ["    " + command])
    return report.write(args.report)


def _check_summary(chk: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in chk.items() if k != "check_s" and not isinstance(v, list | dict)} | {
        k: v for k, v in chk.items() if isinstance(v, dict | list) and len(json.dumps(v)) < 400
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration-s", type=float, default=3600.0, help="wall time [s]")
    parser.add_argument("--sample-s", type=float, default=60.0, help="sample period [s]")
    parser.add_argument("--warmup-s", type=float, default=300.0,
                        help="samples before this are left out of the slopes [s]")  # fmt: skip
    parser.add_argument("--viewer", action="store_true", help="keep sim.yaml's viewer")
    parser.add_argument("--keep", type=Path, default=None,
                        help="run in DIR and keep it (recording, logs); default a temporary "
                        "folder, removed after")  # fmt: skip
    parser.add_argument(
        "--report", type=Path,
        default=REPO / "benchmarks" / "reports" / f"{time.strftime('%Y-%m-%d')}-soak.md",
    )  # fmt: skip
    args = parser.parse_args(argv)
    for name in ("duration_s", "sample_s"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')}: must be > 0, got {getattr(args, name)}")
    command = (f".venv/bin/python benchmarks/soak.py --duration-s {args.duration_s:g} "
               f"--sample-s {args.sample_s:g} --warmup-s {args.warmup_s:g}"
               + (" --viewer" if args.viewer else ""))  # fmt: skip
    head = git_head()
    source_commit()  # the report's environment names the code that ran, not the later checkout
    args.report.parent.mkdir(parents=True, exist_ok=True)
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        work = args.keep
    else:
        work = Path(tempfile.mkdtemp(prefix="raspectloc-soak-"))
    try:
        out = run(args, work)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    path = write_report(out, args, command, head)
    args.report.with_suffix(".partial.jsonl").unlink(missing_ok=True)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
