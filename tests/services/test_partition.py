"""deploy/split.yaml across two network namespaces, with the link cut for 10 s mid-run (issue 7.3).

The robot host (probe + odometry, sim at 2x real time, publishing with DROP: see
``SENSOR_BLOCK``; its supervisor and router) and the base host (localiser + recorder, its
supervisor and router) each run in their own namespace, joined by a veth pair; the robot's
router connects to the base's over it. Mid-run the link goes down
for ``CUT_S`` and comes back. Everything is judged afterwards from the base's recording (log
time = the base's receive time, the same clock in both namespaces) and the supervisors' output:

- no service restarted on either host (one "started (pid ...)" per service, no restart lines,
  the same pids alive after the restore);
- the recording is honest: per key, seq and stamps only increase; no message arrived before its
  stamp says it was made; nothing arrived while the link was down; only messages on their way
  during the partition are missing, and any made during it that arrived after the restore kept
  their original stamps (counted as late);
- the localiser counted the gap and what it did with the stale scans, and converged again.

Health watchers (one client per namespace) log when the other host's tokens vanish and return:
that shows whether Zenoh's lease expired during the cut and when the routers reconnected.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import yaml

from raspectloc_common import keys
from raspectloc_common.recording import iter_messages
from tests.services.deploy_helpers import REPO, Supervisor
from tests.services.netns import NetnsPair, unavailable_reason

CUT_S = 10.0
"""How long the link is down [s] (the issue's figure)."""
CUT_AFTER_S = 6.0
"""Wall time from the start of the drive to the cut [s]: the localiser has converged by then
(from truth_offset, sigma 0.3), and the route (31 s of wall time) leaves 15 s after the restore
to converge again (with 11 s a loaded CI run once ended still converging, at 0.56 m)."""
PIDS_AFTER_S = 6.0
"""When, after the restore, the services' pids are checked to be the ones started [s]."""
SPEED = 2.0
"""Sim time per wall time (as deploy/split.yaml)."""
PORT = 7447
"""Both routers' port: each namespace has its own loopback, so the default is free."""
MAX_SCAN_AGE_WALL_S = 5.0 / SPEED
"""The localiser's default max_scan_age_s (5 s of stamp time) in wall time [s]."""
SENSOR_BLOCK = False
"""deploy/split.yaml has the probe and odometry publish with congestion control DROP (their
default, BLOCK, is meant for lock-step runs); the test checks the file says so. Measured with
BLOCK: when the robot's router keeps a half-open session after the restore (Zenoh lease race,
see the reliability report), the probe's put blocks and its driver piles up the scans of the
outage; they arrive 2-10 s late after the reconnection, the localiser rejects them as stale, and
on a loaded machine the sim probe never works the backlog off, so no fresh scan (and no pose)
follows before the route ends. Fresh data beats old data over a radio link."""
ROBOT_KEYS = (keys.PROBE_SCAN, keys.ODOM, keys.SIM_TRUTH, keys.SIM_CLOCK)

# A health watcher: prints "<unix ns> <service> up|down" for every token change it sees.
_WATCHER = """
import sys, time
from raspectloc_common.bus import BusConfig, open_session
endpoint, root = sys.argv[1:3]
with open_session(BusConfig(mode="client", connect=(endpoint,), root=root)) as bus:
    bus.watch_health(lambda s, up: print(time.time_ns(), s, "up" if up else "down", flush=True))
    print(time.time_ns(), "-", "watching", flush=True)
    while True:
        time.sleep(1)
"""


class NsSupervisor(Supervisor):
    """`raspectloc up FILE --host HOST` inside a namespace (output collected as Supervisor)."""

    def __init__(self, net: NetnsPair, ns: str, deployment: Path, log_dir: Path, host: str):
        argv = [sys.executable, "-m", "services.cli", "up", str(deployment),
                "--log-dir", str(log_dir), "--host", host]  # fmt: skip
        self.proc = net.popen(
            ns, argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()


def _deployment(tmp_path: Path, net: NetnsPair) -> tuple[Path, str]:
    """deploy/split.yaml with the robot in namespace a, the base in b, no viewer."""
    data = yaml.safe_load((REPO / "deploy" / "split.yaml").read_text())
    data["workdir"] = str(REPO)
    data["robot"] = f"part{net.a}"
    base = f"tcp/{net.b_ip}:{PORT}"
    # Only the endpoints change: the routers keep split.yaml's other settings (lease_s).
    data["hosts"]["base"]["router"]["listen"] = [f"tcp/127.0.0.1:{PORT}", base]
    data["hosts"]["robot"]["router"].update(listen=[f"tcp/127.0.0.1:{PORT}"], connect=[base])
    data["hosts"]["base"]["services"].remove("viewer")  # rerun: CPU the 2 cores need elsewhere
    services = data["services"]
    services.pop("viewer")
    services["localiser"]["config"]["initial"] = {"mode": "truth_offset", "sigma": [0.3, 0.3, 0.3]}
    assert services["odometry"]["config"]["sim"]["speed"] == SPEED
    for name in ("probe", "odometry"):
        assert services[name]["config"]["block"] is SENSOR_BLOCK, f"split.yaml: {name}.block"
    path = tmp_path / "partition.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, keys.root_for(data["robot"])


def _watch(net: NetnsPair, ns: str, root: str, out: Path) -> subprocess.Popen:
    argv = [sys.executable, "-c", _WATCHER, f"tcp/127.0.0.1:{PORT}", root]
    with out.open("w") as f:  # the child keeps its own copy of the descriptor
        return net.popen(ns, argv, cwd=REPO, stdout=f, stderr=subprocess.STDOUT)


def _health_events(path: Path) -> list[tuple[float, str, str]]:
    rows = [line.split() for line in path.read_text().splitlines()]
    return [(int(r[0]) * 1e-9, r[1], r[2]) for r in rows if len(r) == 3 and r[0].isdigit()]


def _run(tmp_path: Path, net: NetnsPair) -> dict:
    """Run the deployment, cut and restore the link; the wall times and supervisors' output."""
    path, root = _deployment(tmp_path, net)
    base = NsSupervisor(net, net.b, path, tmp_path / "base", "base")
    robot = None
    try:
        base.wait_for_line(r"\[supervisor\] recorder ready", 90)
        base.wait_for_line(r"\[supervisor\] localiser ready", 90)
        _watch(net, net.b, root, tmp_path / "watch-base.txt")
        robot = NsSupervisor(net, net.a, path, tmp_path / "robot", "robot")
        robot.wait_for_line(r"\[supervisor\] probe started", 30)  # the router is up
        _watch(net, net.a, root, tmp_path / "watch-robot.txt")
        robot.wait_for_line(r"driving \d+ ticks", 60)
        time.sleep(CUT_AFTER_S)
        t_cut = time.time()
        net.cut()
        time.sleep(CUT_S)
        net.restore()
        t_restore = time.time()
        (tmp_path / "t_cut").write_text(repr(t_cut))
        time.sleep(PIDS_AFTER_S)
        alive = {s: set(net.pids(ns)) for s, ns in ((base, net.b), (robot, net.a))}
        pids_kept = all(set(s.pids()) <= pids for s, pids in alive.items())
        robot_status = robot.proc.wait(90)
        time.sleep(2.0)  # the last messages reach the recorder
    finally:
        if robot is not None:
            robot.stop()
        base_status = base.stop()
    return {
        "t_cut": t_cut, "t_restore": t_restore, "robot": robot, "base": base,
        "robot_status": robot_status, "base_status": base_status, "pids_kept": pids_kept,
        "mcap": tmp_path / "base" / "recording.mcap",
    }  # fmt: skip


def _assert_no_restart(sup: Supervisor, services: list[str]) -> None:
    text = "\n".join(sup.lines)
    for name in services:
        started = [line for line in sup.lines if f"] {name} started (pid" in line]
        assert len(started) == 1, f"{name} started {len(started)} times:\n{text[-3000:]}"
    for word in ("restarted", "restart ", "hung", "gave up", "no health token"):
        assert word not in text, f"{word!r} in the supervisor's output:\n{text[-3000:]}"


def _robot_timing(by_topic: dict, t_cut: float) -> dict:
    """Per robot-side key: receive time, the wall time each message was made, lateness, seq.

    The sim paces stamps at SPEED, so made = stamp / SPEED + offset, the offset being the 5th
    percentile of (receive - stamp / SPEED) over the messages received before the cut (an
    on-time message then has lateness ~ 0).
    """
    before = [
        log - stamp / SPEED
        for topic in ROBOT_KEYS
        for log, stamp, _ in by_topic[topic]
        if log < t_cut
    ]
    offset = float(np.percentile(before, 5))
    out = {}
    for topic in ROBOT_KEYS:
        rows = np.array(by_topic[topic], dtype=np.float64).reshape(-1, 3)
        made = rows[:, 1] / SPEED + offset
        out[topic] = {"log": rows[:, 0], "made": made, "late": rows[:, 0] - made,
                      "seq": rows[:, 2].astype(np.int64)}  # fmt: skip
    return out


def _check_honest(topic: str, t: dict, t_cut: float, t_restore: float, t_back: float) -> dict:
    """Assert the recording of one robot-side key invents nothing; its gap figures.

    t_back: when robot-side messages reached the base again (the reconnection).
    """
    seq, made, log = t["seq"], t["made"], t["log"]
    assert seq.size > 20, f"{topic}: only {seq.size} messages recorded"
    assert np.all(np.diff(seq) > 0), f"{topic}: seq not increasing in the recording"
    assert np.all(np.diff(made) > 0), f"{topic}: stamps not increasing in the recording"
    assert t["late"].min() > -0.5, f"{topic}: received {-t['late'].min():.2f} s before made"
    during = (log > t_cut + 0.5) & (log < t_restore)
    assert not during.any(), f"{topic}: {during.sum()} messages received while the link was cut"
    missing = np.setdiff1d(np.arange(seq[0], seq[-1] + 1), seq)
    missing_made = np.interp(missing, seq, made)  # stamps are evenly spaced in seq
    # Lost may be only what was on its way while the link was down: between the last message
    # received before the cut and the first received after the restore (a backlogged sender
    # publishes later than its stamps say, so the stamps alone cannot tell).
    last_before, first_after = seq[log < t_cut].max(), seq[log >= t_restore].min()
    outside = missing[(missing < last_before) | (missing > first_after)]
    assert outside.size == 0, f"{topic}: messages lost outside the partition: seq {outside[:10]}"
    # Late: beyond the sender's own lag before the cut (a loaded sim probe lags) by over 1 s.
    usual = float(np.percentile(t["late"][log < t_cut], 95))
    late = (made >= t_cut) & (log >= t_restore) & (t["late"] > usual + 1.0)
    return {
        "recorded": int(seq.size),
        "lost": int(missing.size),
        "delivered_late": int(late.sum()),
        "max_late_s": round(float(t["late"].max()), 2),
        "lost_made_from_s": round(float(missing_made.min() - t_cut), 2) if missing.size else None,
        "lost_made_to_s": round(float(missing_made.max() - t_cut), 2) if missing.size else None,
    }


def _pose_errors(by_topic: dict) -> tuple[np.ndarray, np.ndarray]:
    """(receive time [s], position error [m]) of each recorded pose with a recorded truth."""
    truth = np.array([(s, x, y) for _, s, (x, y) in by_topic["truth_xy"]]).reshape(-1, 3)
    rows = []
    for log, stamp, (x, y) in by_topic["pose_xy"]:
        i = int(np.argmin(np.abs(truth[:, 0] - stamp)))
        if abs(truth[i, 0] - stamp) < 0.2:
            rows.append((log, np.hypot(x - truth[i, 1], y - truth[i, 2])))
    arr = np.array(rows).reshape(-1, 2)
    return arr[:, 0], arr[:, 1]


def _read(mcap: Path) -> tuple[dict, list[dict]]:
    """Per robot key [(receive s, stamp s, seq)], poses/truth with xy, diagnostics counters."""
    by_topic: dict = defaultdict(list)
    diagnostics = []
    for topic, log_ns, msg in iter_messages(mcap):
        log, stamp = log_ns * 1e-9, msg.header.stamp_ns * 1e-9
        if topic in ROBOT_KEYS:
            by_topic[topic].append((log, stamp, msg.header.seq))
        if topic == keys.SIM_TRUTH:
            by_topic["truth_xy"].append((log, stamp, (msg.pose.x, msg.pose.y)))
        elif topic == keys.LOC_POSE and msg.from_update:
            # The filter's updates: the odometry-rate poses between them repeat the last
            # update's error for a fifth of a second each, so "the last ten poses" would be
            # one update, not ten.
            by_topic["pose_xy"].append((log, stamp, (msg.pose.x, msg.pose.y)))
        elif topic == keys.LOC_DIAGNOSTICS:
            diagnostics.append({"log": log, **msg.counters})
    return by_topic, diagnostics


def _first(events: list, t_from: float, services: tuple[str, ...], state: str) -> float | None:
    """When one of ``services`` was first seen ``state`` in the 30 s from ``t_from``."""
    times = [
        t for t, s, u in events if t_from <= t < t_from + 30.0 and s in services and u == state
    ]
    return min(times) if times else None


def _zenoh_figures(watch: dict, t_cut: float, t_restore: float) -> dict:
    """What each side's health watcher saw of the other side's tokens (times from the cut)."""

    def rel(t: float | None) -> float | None:
        return None if t is None else round(t - t_cut, 2)

    remote = {"base": ("probe", "odometry"), "robot": ("localiser", "recorder")}
    out = {}
    for host, services in remote.items():
        out[f"{host}_saw_remote_down_s"] = rel(_first(watch[host], t_cut, services, "down"))
        out[f"{host}_saw_remote_up_s"] = rel(_first(watch[host], t_cut, services, "up"))
    out["restored_at_s"] = rel(t_restore)
    return out


def _convergence(log_s: np.ndarray, err: np.ndarray, t_cut: float, t_restore: float) -> dict:
    """Assert the pose was good before the cut and is again after the restore; the figures."""
    assert np.median(err[log_s < t_cut][-10:]) < 0.3, "not converged before the cut"
    after = log_s >= t_restore
    assert after.sum() >= 10, f"only {after.sum()} poses after the restore"
    bad = np.flatnonzero(after & (err >= 0.5))
    k = bad[-1] + 1 if bad.size else np.flatnonzero(after)[0]
    assert k < log_s.size, f"error never back under 0.5 m after the restore: {err[after]}"
    assert np.median(err[-10:]) < 0.3, f"final errors {np.round(err[-10:], 2)}"
    return {
        "first_pose_after_restore_s": round(float(log_s[after][0] - t_restore), 2),
        "converged_after_restore_s": round(float(log_s[k] - t_restore), 2),
        "max_error_after_restore_m": round(float(err[after].max()), 3),
        "final_error_m": round(float(np.median(err[-10:])), 3),
        "error_before_cut_m": round(float(np.median(err[log_s < t_cut][-10:])), 3),
    }


def _check_localiser(last: dict, scan_gap: float, figures: dict) -> dict:
    """The localiser named the gap (as the recorder saw it) and accounted for every scan."""
    for key in ("scan_gap_max_s", "odometry_gap_max_s", "scans_rejected_stale"):
        assert key in last, f"localiser diagnostics have no {key!r}: {sorted(last)}"
    assert CUT_S - 1.0 < last["scan_gap_max_s"] < CUT_S + 15.0, last
    assert CUT_S - 1.0 < last["odometry_gap_max_s"] < CUT_S + 15.0, last
    assert abs(last["scan_gap_max_s"] - scan_gap) < 1.0, (last["scan_gap_max_s"], scan_gap)
    assert last["scan_gaps"] >= 1 and last["odometry_gaps"] >= 1, last
    received = last["scans_received"]
    assert received == last["scans_processed"] + last["scans_dropped"], last
    assert abs(received - figures["recorded"]) <= 2, (received, figures)
    if figures["max_late_s"] > MAX_SCAN_AGE_WALL_S + 1.0:
        assert last["scans_rejected_stale"] > 0, f"late scans but none rejected as stale: {last}"
    names = ("scan_gap_max_s", "scan_gaps", "odometry_gap_max_s", "odometry_gaps", "input_gaps",
             "scans_received", "scans_processed", "scans_rejected_stale", "scans_dropped_ring",
             "scans_dropped_odometry", "scans_dropped")  # fmt: skip
    return {f"localiser_{n}": round(last[n], 2) for n in names if n in last}


@pytest.mark.slow
@pytest.mark.reliability
def test_split_deployment_survives_a_10s_partition(tmp_path, reliability_figures):
    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(f"network namespaces unavailable: {reason}")
    started = time.monotonic()
    with NetnsPair() as net:
        run = _run(tmp_path, net)
    t_cut, t_restore = run["t_cut"], run["t_restore"]
    outputs = {h: "\n".join(run[h].lines[-40:]) for h in ("robot", "base")}
    assert run["robot_status"] == 0, outputs["robot"]
    assert run["base_status"] == 0, outputs["base"]
    _assert_no_restart(run["robot"], ["probe", "odometry"])
    _assert_no_restart(run["base"], ["localiser", "recorder"])
    assert run["pids_kept"], "a service started before the cut was gone after the restore"

    watch = {h: _health_events(tmp_path / f"watch-{h}.txt") for h in ("base", "robot")}
    by_topic, diagnostics = _read(run["mcap"])
    timing = _robot_timing(by_topic, t_cut)
    firsts = [t["log"][t["log"] >= t_restore] for t in timing.values()]
    assert all(f.size for f in firsts), "a robot-side key never came back after the restore"
    t_back = min(float(f.min()) for f in firsts)
    assert t_back - t_restore < 20.0, f"robot data back only {t_back - t_restore:.1f} s after"
    per_key = {k: _check_honest(k, timing[k], t_cut, t_restore, t_back) for k in ROBOT_KEYS}
    scan_log = timing[keys.PROBE_SCAN]["log"]
    robot_log = np.sort(np.concatenate([t["log"] for t in timing.values()]))
    recorded_gap = float(np.diff(robot_log).max())
    assert CUT_S - 0.5 < recorded_gap < CUT_S + 20.0, f"recorded gap {recorded_gap:.2f} s"

    log_s, err = _pose_errors(by_topic)
    figures = {
        "injected": f"veth link down on both ends for {CUT_S:g} s, deploy/split.yaml (sim 2x) "
        "with the robot and base hosts in two network namespaces",
        "sensor_congestion_control": "block" if SENSOR_BLOCK else "drop",
        "link_down_s": round(t_restore - t_cut, 2),
        "services_restarted": 0,
        "reconnect_after_restore_s": round(t_back - t_restore, 2),
        "recorded_robot_gap_s": round(recorded_gap, 2),
        **_zenoh_figures(watch, t_cut, t_restore),
        **{f"{k.replace('/', '_')}_{n}": v for k, f in per_key.items() for n, v in f.items()},
        **_check_localiser(diagnostics[-1], float(np.diff(scan_log).max()), per_key["probe/scan"]),
        **_convergence(log_s, err, t_cut, t_restore),
        "test_wall_s": round(time.monotonic() - started, 1),
    }
    print(figures)
    reliability_figures.update(figures)


_CONNECT = """
import socket, sys
try:
    socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=1.0).close()
except OSError as err:
    sys.exit(f"no connection: {err}")
"""
_LISTEN = """
import socket, sys
with socket.create_server((sys.argv[1], int(sys.argv[2]))) as s:
    print("listening", flush=True)
    while True:
        s.accept()[0].close()
"""


def test_netns_pair_cuts_restores_and_cleans_up():
    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(f"network namespaces unavailable: {reason}")

    def connects(net: NetnsPair) -> bool:
        argv = [sys.executable, "-c", _CONNECT, net.b_ip, str(PORT)]
        return net.popen(net.a, argv, stderr=subprocess.DEVNULL).wait(10) == 0

    with pytest.raises(RuntimeError, match="test failure"), NetnsPair() as net:
        listen = [sys.executable, "-c", _LISTEN, net.b_ip, str(PORT)]
        server = net.popen(net.b, listen, stdout=subprocess.PIPE, text=True)
        assert server.stdout.readline().strip() == "listening"
        stray = net.popen(net.a, ["sh", "-c", "sleep 60 & sleep 60"])  # a grandchild too
        assert connects(net)
        net.cut()
        assert not connects(net)
        net.restore()
        assert connects(net)
        names = (net.a, net.b)
        raise RuntimeError("test failure")  # close() must still clean up
    assert server.poll() is not None and stray.poll() is not None
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(name in listed for name in names), listed


def test_namespaces_unavailable_says_why(monkeypatch):
    import tests.services.netns as netns

    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    assert "need root" in netns.unavailable_reason()
    monkeypatch.setattr(netns.shutil, "which", lambda name: None)
    assert "'ip' command" in netns.unavailable_reason()
