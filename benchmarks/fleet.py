"""Benchmark: a fleet of N simulated robots on one base-station host behind one router.

For each N (default 1, 4, 8) the script writes the fleet deployment of ``raspectloc fleet
generate`` (services/tools/fleet_cli.py: per robot a localiser, a simulated probe and simulated
odometry, each robot under its own key root ``rsl/<robot>``, every service a client of one
router), starts it with ``raspectloc up`` (one supervisor, whose process holds the router), and
from one client session in this process subscribes to every robot's ``probe/scan``,
``loc/pose``, ``loc/diagnostics`` and ``sim/truth``. Once every localiser has published its
first filter update (the global start), it measures for ``--wall-s`` seconds:

- scan-to-pose latency per robot: a scan's arrival here -> the arrival here of the pose stamped
  with that scan's stamp (``from_update`` poses only: a filter update; gated scans make none),
  one clock, as ``services/bench/speed.py``'s distributed run does at its recorder;
- scans received and dropped by each localiser (deltas of its ``loc/diagnostics`` counters
  ``scans_received`` / ``scans_dropped`` over the window);
- CPU of each localiser, each simulated probe and odometry, and of the supervisor process
  (the router runs in it: ``raspectloc up`` opens the router session itself) from
  ``/proc/<pid>/stat`` utime + stime over the window, in % of one core; and this client's own;
- each localiser's resident set (VmRSS at the end of the window, VmHWM its peak);
- the position error of each update pose against the nearest truth sample (median).

Scans are taken raw (only the msgpack header is read), so the client does not decode 361
spectra per scan. No viewer, no recorder (their cost is not the localiser's and a recorder of
N robots' spectra would write ~100 MB per robot-minute). Before each N the load average is
recorded: above 1 means other work shared the machine.

Run:  .venv/bin/python benchmarks/fleet.py [--robots 1 4 8] [--wall-s 40] [--particles 1000]
          [--report benchmarks/reports/YYYY-MM-DD-fleet.md]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from raspectloc_common import keys  # noqa: E402
from raspectloc_common.bus import BusConfig, open_session  # noqa: E402
from raspectloc_common.messages import Diagnostics, PoseEstimate  # noqa: E402
from services.bench.report import Report, markdown_table  # noqa: E402
from services.supervisor.local import free_port  # noqa: E402
from services.tools.fleet_cli import FleetParams, route_for, write_fleet  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
READY_TIMEOUT_S = 150.0  # for every localiser's first update (N imports + global starts at
# once); past it the window starts anyway and the robots without one are listed
LATE_POSE_S = 3.0  # after the window, for poses of scans that arrived in it


class RobotProbe:
    """What the client hears of one robot (callbacks on Zenoh threads)."""

    def __init__(self, robot: str) -> None:
        self.robot = robot
        self.lock = threading.Lock()
        self.scans: dict[int, int] = {}  # scan stamp -> first arrival [monotonic ns]
        self.updates: dict[int, tuple[int, float, float]] = {}  # stamp -> (arrival, x, y)
        self.truth: list[tuple[int, float, float]] = []
        self.diag: dict[str, Any] | None = None

    def subscribe(self, bus: Any) -> None:
        """Subscribe this robot's scans (raw), update poses, diagnostics and truth on ``bus``."""
        r = self.robot
        bus.subscribe_raw(f"{r}/{keys.PROBE_SCAN}", self.on_scan)
        bus.subscribe(f"{r}/{keys.LOC_POSE}", PoseEstimate, self.on_pose)
        bus.subscribe(f"{r}/{keys.LOC_DIAGNOSTICS}", Diagnostics, self.on_diag)
        bus.subscribe(f"{r}/{keys.SIM_TRUTH}", keys.DATA_TYPES[keys.SIM_TRUTH], self.on_truth)

    def on_scan(self, sample: Any) -> None:
        now = time.monotonic_ns()
        stamp = msgpack.unpackb(sample.payload)["header"]["stamp_ns"]
        with self.lock:
            self.scans.setdefault(stamp, now)

    def on_pose(self, msg: PoseEstimate) -> None:
        now = time.monotonic_ns()
        if msg.from_update:
            with self.lock:  # the last pose of a stamp wins (summarise() does the same)
                self.updates[msg.header.stamp_ns] = (now, msg.pose.x, msg.pose.y)

    def on_truth(self, msg: Any) -> None:
        with self.lock:
            self.truth.append((msg.header.stamp_ns, msg.pose.x, msg.pose.y))

    def on_diag(self, msg: Diagnostics) -> None:
        if msg.service.endswith("localiser"):
            with self.lock:
                self.diag = dict(msg.counters)

    def snapshot_diag(self) -> dict[str, Any]:
        with self.lock:
            return dict(self.diag or {})


def cpu_s(pid: int) -> float | None:
    """utime + stime of ``pid`` [s] (None if it is gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # fields 14 and 15 of proc(5)


def memory_mb(pid: int) -> tuple[float | None, float | None]:
    """(VmRSS, VmHWM) of ``pid`` [MB]; None for a process that is gone."""
    out: dict[str, float | None] = {"VmRSS": None, "VmHWM": None}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            name, _, value = line.partition(":")
            if name in out:
                out[name] = int(value.split()[0]) / 1024
    except OSError:
        pass
    return out["VmRSS"], out["VmHWM"]


def children_by_name(parent: int) -> dict[str, int]:
    """Service name (its ``--name``) -> pid, of the children of ``parent``."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rpartition(")")[2].split()[1])
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"--name" in argv:
            found[argv[argv.index(b"--name") + 1].decode()] = int(entry.name)
    return found


def wait_port(port: int, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"the router on port {port} did not come up in {timeout:g} s")


def _wait(cond, timeout: float, what: str, sup: subprocess.Popen) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if sup.poll() is not None:
            raise RuntimeError(f"the supervisor ended (exit {sup.returncode}) waiting for {what}")
        if time.monotonic() > end:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.1)


def run_fleet(n: int, args: argparse.Namespace, work: Path) -> dict[str, Any]:
    """One fleet of ``n`` robots: start, measure ``args.wall_s``, stop. Rows per robot."""
    tag = uuid.uuid4().hex[:6]
    port = free_port()
    params = FleetParams(robots=n, prefix=f"b{tag}r", base=f"b{tag}base", name=f"fleet{n}",
                         listen=f"tcp/127.0.0.1:{port}", particles=args.particles, speed=1.0,
                         seed=args.seed, workdir=str(REPO))  # fmt: skip
    run_dir = work / f"n{n}"
    path = write_fleet(params, run_dir)
    load_before = os.getloadavg()
    log = (run_dir / "supervisor.out").open("w")
    sup = subprocess.Popen([sys.executable, "-m", "services.cli", "up", str(path), "--log-dir",
                            str(run_dir)], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                           start_new_session=True)  # fmt: skip
    robots = {r: RobotProbe(r) for r in params.robot_names()}
    try:
        wait_port(port, 30.0)
        bus_cfg = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",), root="rsl")
        with open_session(bus_cfg) as bus:
            for probe in robots.values():
                probe.subscribe(bus)
            t_start = time.monotonic()
            try:
                _wait(lambda: all(p.updates for p in robots.values()), READY_TIMEOUT_S,
                      "every localiser's first update", sup)  # fmt: skip
            except TimeoutError as err:
                print(f"fleet: N = {n}: {err}; measuring anyway", file=sys.stderr, flush=True)
            ready_s = time.monotonic() - t_start
            not_ready = [r for r, p in robots.items() if not p.updates]
            time.sleep(2.0)
            row = measure(n, sup.pid, robots, args.wall_s)
            row |= {
                "ready_s": ready_s,
                "load_before": load_before,
                "prefix": params.prefix,
                "not_ready": [r.removeprefix(params.prefix) for r in not_ready],
            }
    except RuntimeError as err:  # the supervisor gave up: what happened is the result
        lines = (run_dir / "supervisor.out").read_text(errors="replace").splitlines()
        gave_up = [ln for ln in lines if "[supervisor]" in ln and ("gave up" in ln or
                   "no health token" in ln or "hung" in ln or "ended" in ln)]  # fmt: skip
        row = {"robots": n, "failed": str(err), "supervisor_lines": gave_up[-8:] or lines[-8:],
               "load_before": load_before}  # fmt: skip
    finally:
        status = stop(sup)
        log.close()
    row["supervisor_exit"] = status
    return row


def measure(n: int, sup_pid: int, robots: dict[str, RobotProbe], wall_s: float) -> dict:
    pids = children_by_name(sup_pid)
    watched = {**pids, "supervisor": sup_pid}
    cpu0 = {k: cpu_s(p) for k, p in watched.items()}
    diag0 = {r: p.snapshot_diag() for r, p in robots.items()}
    self0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.monotonic_ns()
    time.sleep(wall_s)
    t1 = time.monotonic_ns()
    cpu1 = {k: cpu_s(p) for k, p in watched.items()}
    self1 = resource.getrusage(resource.RUSAGE_SELF)
    mem = {r: memory_mb(pids.get(f"{r}-localiser", -1)) for r in robots}
    diag1 = {r: p.snapshot_diag() for r, p in robots.items()}
    time.sleep(LATE_POSE_S)
    span = (t1 - t0) * 1e-9
    # A service that ended or was restarted in the window has no figure (None).
    pct = {k: None if cpu0[k] is None or cpu1[k] is None else 100 * (cpu1[k] - cpu0[k]) / span
           for k in watched}  # fmt: skip
    gone = sorted(k for k, pid in pids.items() if children_by_name(sup_pid).get(k) != pid)
    per_robot = []
    for r, probe in robots.items():
        with probe.lock:
            scans = {s: a for s, a in probe.scans.items() if t0 <= a < t1}
            updates = dict(probe.updates)
            truth = np.array(probe.truth) if probe.truth else np.zeros((0, 3))
        lat = np.array([(updates[s][0] - a) * 1e-6 for s, a in scans.items() if s in updates])
        errors = _errors([(s, updates[s][1], updates[s][2]) for s in scans if s in updates],
                         truth)  # fmt: skip
        d0, d1 = diag0[r], diag1[r]
        # Counter deltas of one localiser process only: not when it was restarted in the
        # window, nor when a counter went down (the first snapshot was then its previous
        # process's last diagnostics).
        counted = f"{r}-localiser" not in gone and all(
            d1.get(k, 0) >= v for k, v in d0.items() if isinstance(v, int))

        def delta(key: str, d0=d0, d1=d1, counted=counted) -> int | None:
            return d1.get(key, 0) - d0.get(key, 0) if counted else None

        per_robot.append({
            "robot": r, "scans_here": len(scans), "updates": int(lat.size),
            "p50_ms": _pct(lat, 50), "p90_ms": _pct(lat, 90), "p99_ms": _pct(lat, 99),
            "max_ms": float(lat.max()) if lat.size else None,
            "received": delta("scans_received"), "dropped": delta("scans_dropped"),
            "processed": delta("scans_processed"),
            "loc_cpu_pct": pct.get(f"{r}-localiser"), "probe_cpu_pct": pct.get(f"{r}-probe"),
            "odometry_cpu_pct": pct.get(f"{r}-odometry"),
            "rss_mb": mem[r][0], "hwm_mb": mem[r][1],
            "median_error_m": float(np.median(errors)) if errors.size else None,
            "scan_counters": {k: delta(k) for k in d1
                              if k.startswith("scans_") and isinstance(d1[k], int)},
        })  # fmt: skip
    client = (self1.ru_utime + self1.ru_stime - self0.ru_utime - self0.ru_stime) / span * 100
    return {"robots": n, "window_s": span, "per_robot": per_robot, "ended_or_restarted": gone,
            "router_cpu_pct": pct["supervisor"], "client_cpu_pct": client}  # fmt: skip


def _pct(values: np.ndarray, q: float) -> float | None:
    return float(np.percentile(values, q)) if values.size else None


def _errors(poses: list[tuple[int, float, float]], truth: np.ndarray) -> np.ndarray:
    """Position error of each (stamp, x, y) against the truth sample nearest in stamp [m]."""
    if not poses or truth.shape[0] == 0:
        return np.zeros(0)
    truth = truth[np.argsort(truth[:, 0])]
    out = []
    for stamp, x, y in poses:
        i = int(np.clip(np.searchsorted(truth[:, 0], stamp), 1, len(truth) - 1))
        j = i if abs(truth[i, 0] - stamp) < abs(truth[i - 1, 0] - stamp) else i - 1
        out.append(np.hypot(x - truth[j, 1], y - truth[j, 2]))
    return np.array(out)


def stop(sup: subprocess.Popen) -> int:
    """SIGINT the supervisor (it stops its services in stages); if it is stuck, SIGKILL it
    and the process group of each of its services (each leads its own)."""
    if sup.poll() is None:
        children = children_by_name(sup.pid)
        sup.send_signal(signal.SIGINT)
        try:
            return sup.wait(60)
        except subprocess.TimeoutExpired:
            for pid in [sup.pid, *children.values()]:
                try:
                    os.killpg(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
    return sup.wait()


def summary_rows(rows: list[dict]) -> list[list[Any]]:
    """One line per N: medians over the robots, totals of CPU."""
    out = []
    for row in (r for r in rows if "failed" not in r):
        rob = row["per_robot"]

        def med(key: str, rob=rob) -> float | None:
            vals = [r[key] for r in rob if r[key] is not None]
            return float(np.median(vals)) if vals else None

        loc = [r["loc_cpu_pct"] or 0.0 for r in rob]
        sim = [(r["probe_cpu_pct"] or 0.0) + (r["odometry_cpu_pct"] or 0.0) for r in rob]
        counted = [r for r in rob if r["received"] is not None]
        drops = sum(r["dropped"] for r in counted)
        recv = sum(r["received"] for r in counted)
        out.append([
            row["robots"], _f(med("p50_ms")), _f(med("p90_ms")), _f(med("p99_ms")),
            _f(max((r["max_ms"] or 0.0) for r in rob)),
            (f"{drops} / {recv} ({100 * drops / recv:.0f} %)" if recv else "-")
            + (f" ({len(counted)} of {len(rob)} robots)" if len(counted) < len(rob) else ""),
            sum(r["updates"] for r in rob), _f(med("loc_cpu_pct")), _f(sum(loc)),
            _f(sum(sim)), _f(row["router_cpu_pct"]), _f(row["client_cpu_pct"]),
            _f(med("rss_mb")), _f(med("hwm_mb")), _f(med("median_error_m"), 2),
            f"{row['load_before'][0]:.2f}",
            f"{row['ready_s']:.0f}" + (f" (robot{'s' if len(row['not_ready']) > 1 else ''} {', '.join(row['not_ready'])} had none)"
                                       if row["not_ready"] else ""),
        ])  # fmt: skip
    return out


def robot_rows(rows: list[dict]) -> list[list[Any]]:
    out = []
    for row in (r for r in rows if "failed" not in r):
        for k, r in enumerate(row["per_robot"], 1):
            route = route_for(k)["waypoints"]
            out.append([
                row["robots"], f"robot{k}",
                f"({route[0][0]:g}, {route[0][1]:g}) -> ({route[2][0]:g}, {route[2][1]:g})",
                r["updates"], _f(r["p50_ms"]), _f(r["p90_ms"]), _f(r["p99_ms"]),
                f"{r['dropped']} / {r['received']}" if r["received"] is not None
                else "- (restarted)", _f(r["loc_cpu_pct"]),
                _f((r["probe_cpu_pct"] or 0) + (r["odometry_cpu_pct"] or 0)),
                _f(r["rss_mb"]), _f(r["hwm_mb"]), _f(r["median_error_m"], 2),
            ])  # fmt: skip
    return out


def _f(value: float | None, digits: int = 0) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def git_head() -> str:
    try:
        done = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return done.stdout.strip()


def write_report(rows: list[dict], args: argparse.Namespace, command: str, head: str,
                 load0: tuple[float, float, float]) -> Path:  # fmt: skip
    raw = args.report.with_suffix(".jsonl")
    raw.parent.mkdir(parents=True, exist_ok=True)
    raw.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    report = Report("A fleet on one base station (benchmarks/fleet.py)", command)
    busy = any(r["load_before"][0] > 1.0 for r in rows) or load0[0] > 1.0
    report.add("Setup", [
        f"- `git rev-parse HEAD`: {head} (the working tree had uncommitted changes of several "
        "engineers; the environment's commit line says `+changes` then)",
        f"- robots N = {', '.join(str(r['robots']) for r in rows)}; per robot a localiser "
        f"(`paper` preset, {args.particles} particles, global start, its own seed), a simulated "
        "probe and simulated odometry (speed 1.0: real time), its own key root rsl/<robot>, "
        "every service a client of the one router (in the supervisor's process); no viewer, "
        "no recorder; routes of `raspectloc fleet generate` (corridor end -> its own room -> "
        "back, 0.5 m/s); seeds: robot k has seed "
        f"{args.seed} + k - 1 (probe noise, odometry noise, filter)",
        f"- window: {args.wall_s:g} s of wall time per N, starting 2 s after every localiser's "
        "first update; latency: scan arrival -> arrival of the update pose stamped with it, "
        "both at this benchmark's client session (one clock); CPU from /proc/<pid>/stat over "
        "the window in % of one core (the machine has "
        f"{os.cpu_count()} cores: 100 % per core)",
        f"- load average (1, 5, 15 min) before the benchmark: {', '.join(f'{v:.2f}' for v in load0)}; "
        "before each N in the table's last column",
        ("- **other work was running on the machine** (load average above 1 before a run: "
         "other engineers' tests and benchmarks share these 2 cores): the figures are upper "
         "bounds of what a quiet machine shows" if busy else
         "- the machine was quiet (load average <= 1 before every run)"),
        f"- raw results: `{raw.name}`",
    ])  # fmt: skip
    report.add("Results (medians over the robots of each run)", markdown_table(
        ["N", "latency p50 [ms]", "p90 [ms]", "p99 [ms]", "max [ms]",
         "scans dropped / received (all robots)", "updates (all)", "localiser CPU [% core] per robot",
         "localisers [% core] total", "probe + odometry sims [% core] total",
         "supervisor + router [% core]", "client [% core]", "localiser RSS [MB]",
         "localiser peak RSS [MB]", "position error [m]", "load before",
         "start to every first update [s]"],
        summary_rows(rows)))  # fmt: skip
    restarted = [f"N = {r['robots']}: {', '.join(x.removeprefix(r['prefix']) for x in r['ended_or_restarted'])}"
                 for r in rows if r.get("ended_or_restarted")]  # fmt: skip
    if restarted:
        report.add("Services the supervisor restarted (or that ended) in the window", [
            "Their CPU has no figure; a restarted localiser's scan counters neither (they start "
            "again at 0).", "", *(f"- {line}" for line in restarted)])  # fmt: skip
    for row in (r for r in rows if "failed" in r):
        report.add(f"N = {row['robots']}: the run failed", [
            f"{row['failed']} (load before {row['load_before'][0]:.2f}); the supervisor's last "
            "lines:", "", *("    " + ln for ln in row["supervisor_lines"])])  # fmt: skip
    report.add("Per robot", markdown_table(
        ["N", "robot", "route (start -> room)", "updates", "p50 [ms]", "p90 [ms]", "p99 [ms]",
         "dropped / received", "localiser CPU [%]", "sims CPU [%]", "RSS [MB]", "peak RSS [MB]",
         "median error [m]"], robot_rows(rows)))  # fmt: skip
    report.add("How to reproduce", ["    " + command])
    return report.write(args.report)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 4, 8])
    parser.add_argument("--wall-s", type=float, default=40.0, help="measured window per N [s]")
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--report",
        type=Path,
        default=REPO / "benchmarks" / "reports" / f"{time.strftime('%Y-%m-%d')}-fleet.md",
    )
    args = parser.parse_args(argv)
    if not args.wall_s > 0:
        parser.error(f"--wall-s: must be > 0, got {args.wall_s}")
    for n in args.robots:
        FleetParams(robots=n)  # the generator's own range check, before anything starts
    command = (f".venv/bin/python benchmarks/fleet.py --robots {' '.join(map(str, args.robots))} "
               f"--wall-s {args.wall_s:g} --particles {args.particles} --seed {args.seed}")  # fmt: skip
    head, load0 = git_head(), os.getloadavg()
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory(prefix="raspectloc-fleet-") as tmp:
        for n in args.robots:
            print(f"fleet: N = {n} (load {os.getloadavg()[0]:.2f})", file=sys.stderr, flush=True)
            rows.append(run_fleet(n, args, Path(tmp)))
            partial = args.report.with_suffix(".partial.jsonl")
            partial.parent.mkdir(parents=True, exist_ok=True)
            partial.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
            if "failed" in rows[-1]:
                print(f"fleet: N = {n}: failed: {rows[-1]['failed']}", file=sys.stderr)
                continue
            r = summary_rows(rows[-1:])[0]
            print(f"fleet: N = {n}: p50 {r[1]} ms, p99 {r[3]} ms, drops {r[5]}, localiser CPU "
                  f"{r[7]} % per robot, router {r[10]} %", file=sys.stderr, flush=True)  # fmt: skip
    path = write_report(rows, args, command, head, load0)
    partial.unlink(missing_ok=True)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
