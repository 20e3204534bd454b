"""Process faults in a whole sim deployment (issue 7, item 2), all in one supervised run.

deploy/sim.yaml (made local, route extended so the run outlasts the faults) under `raspectloc
up`. In turn: SIGKILL odometry, probe, recorder and viewer (each restarted within 2 s, its
health token back); SIGSTOP the probe (hung: its token lapses with the children's Zenoh lease,
the supervisor SIGKILLs and restarts it); SIGKILL the converged localiser (it resumes from its
saved pose carried by odometry, not a global start, and stays converged); then SIGKILL the
viewer until its restart limit is used up: the supervisor gives up naming it and the limit,
stops the rest and exits 1 with no process left.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from raspectloc_common import keys
from raspectloc_common import recording as rec
from raspectloc_common.bus import BusConfig, open_session
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import Header, Odometry, Pose2D, PoseEstimate, ProbeScan, Truth
from services.supervisor.local import REPO, free_port, local_sim_deployment
from services.supervisor.runner import CHILD_LEASE_MS, HUNG_GRACE_S
from tests.services.deploy_helpers import Supervisor

pytestmark = [pytest.mark.reliability, pytest.mark.slow]

RESTART_BOUND_S = 2.0
"""Kill -> new process (issue 7: restarted within 2 s; the first backoff is 0.5 s)."""
HEALTH_BOUND_S = 15.0
"""Kill -> health token back: the bound above plus the service's own start (0.5-1.5 s here,
the viewer about 3.5 s: importing rerun); the margin is for the shared 2-core machine."""
RECORDINGS = ("recording.mcap", "recording.restart1.mcap")


class TimedSupervisor(Supervisor):
    """The Supervisor helper, each output line with its arrival time (time.monotonic)."""

    def __init__(self, deployment: Path, log_dir: Path) -> None:
        self.timed: list[tuple[float, str]] = []
        super().__init__(deployment, log_dir)

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.timed.append((time.monotonic(), line.rstrip("\n")))
            self.lines.append(line.rstrip("\n"))

    def line_after(self, t0: float, pattern: str, timeout: float) -> tuple[float, re.Match]:
        """(arrival time, match) of the first line after ``t0`` matching ``pattern``."""
        regex, deadline = re.compile(pattern), time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, line in list(self.timed):
                if t >= t0 and (m := regex.search(line)):
                    return t, m
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.02)
        raise AssertionError(f"no {pattern!r} within {timeout} s:\n" + "\n".join(self.lines[-40:]))


class Watch:
    """The test's own client: health token changes, poses and truth, each with arrival time."""

    def __init__(self, bus) -> None:
        self.health: list[tuple[float, str, bool]] = []
        self.poses: list[tuple[float, int, float, float]] = []
        self.updates: list[tuple[float, int, float, float]] = []
        self.truth: list[tuple[int, float, float]] = []
        self._lock = threading.Lock()
        bus.watch_health(self._on_health)
        bus.subscribe(keys.LOC_POSE, PoseEstimate, self._on_pose)
        bus.subscribe(keys.SIM_TRUTH, Truth, self._on_truth)

    def _on_health(self, service: str, up: bool) -> None:
        with self._lock:
            self.health.append((time.monotonic(), service, up))

    def _on_pose(self, m: PoseEstimate) -> None:
        self.poses.append((time.monotonic(), m.header.stamp_ns, m.pose.x, m.pose.y))
        if m.from_update:  # the filter's own updates (not the odometry-rate poses between)
            self.updates.append((time.monotonic(), m.header.stamp_ns, m.pose.x, m.pose.y))

    def _on_truth(self, m: Truth) -> None:
        self.truth.append((m.header.stamp_ns, m.pose.x, m.pose.y))

    def up_after(self, service: str, t0: float, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                for t, name, up in self.health:
                    if t >= t0 and name == service and up:
                        return t
            time.sleep(0.02)
        raise AssertionError(f"{service}: no health token within {timeout} s of the fault")

    def errors(self, poses) -> list[float]:
        """Position error [m] of each (arrival, stamp, x, y) against the interpolated truth."""
        t = np.array(sorted(self.truth), dtype=np.float64)
        out = []
        for _, stamp, x, y in poses:
            if len(t) < 2 or not t[0, 0] <= stamp <= t[-1, 0]:
                continue
            tx, ty = np.interp(stamp, t[:, 0], t[:, 1]), np.interp(stamp, t[:, 0], t[:, 2])
            out.append(float(np.hypot(x - tx, y - ty)))
        return out

    def converged(self, tolerance: float = 0.3) -> bool:
        # The last few updates: poses between updates keep coming from odometry alone while
        # the filter waits (e.g. for a restarted probe), so they do not show convergence.
        errors = self.errors(self.updates[-6:])[-3:]
        return len(errors) == 3 and max(errors) < tolerance


def _deployment(tmp_path: Path) -> tuple[Path, str, str]:
    robot = f"pf{os.getpid()}x{time.monotonic_ns() % 10**9}"
    data, endpoint = local_sim_deployment(robot, viewer=True, speed=2.0)
    # there and back: the faults take about 40 s of wall time; the run ends when we give up
    data["scenario"]["route"]["waypoints"] += [[30.0, 7.5], [5.0, 7.5]]
    path = tmp_path / "deployment.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, endpoint, f"rsl/{robot}"


def _alive(pid: int) -> bool:
    status = Path(f"/proc/{pid}/status")
    try:
        return "zombie" not in status.read_text().lower()
    except OSError:
        return False


def _kill(sup: TimedSupervisor, watch: Watch, name: str, pid: int) -> tuple[int, dict]:
    """SIGKILL ``pid`` (service ``name``): (new pid, {to_new_pid_s, to_health_s})."""
    t0 = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    t_pid, m = sup.line_after(t0, rf"\[supervisor\] {name} restarted \(pid (\d+)\)", 10)
    t_up = watch.up_after(name, t_pid, 30)
    return int(m.group(1)), {
        "to_new_pid_s": round(t_pid - t0, 3),
        "to_health_s": round(t_up - t0, 3),
    }


def _pid(sup: TimedSupervisor, name: str) -> int:
    return int(sup.line_after(0, rf"\[supervisor\] {name} started \(pid (\d+)\)", 60)[1].group(1))


def test_kill_each_hang_resume_and_give_up(tmp_path, reliability_figures):
    path, endpoint, root = _deployment(tmp_path)
    figures = reliability_figures
    figures["injected"] = "SIGKILL odometry, probe, recorder, viewer, localiser; SIGSTOP probe"
    sup = TimedSupervisor(path, tmp_path / "run")
    try:
        pids = {n: _pid(sup, n) for n in ("localiser", "recorder", "probe", "viewer", "odometry")}
        with open_session(BusConfig(mode="client", connect=(endpoint,), root=root)) as bus:
            watch = Watch(bus)
            sup.line_after(0, r"\[supervisor\] odometry ready", 60)
            time.sleep(1.5)  # odometry driving; killed early, its tour (and clock) restart
            restart = {}
            for name in ("odometry", "probe", "recorder", "viewer"):
                pids[name], restart[name] = _kill(sup, watch, name, pids[name])
                time.sleep(0.5)
            figures["hung_injected"] = "SIGSTOP probe"
            t0 = time.monotonic()
            os.kill(pids["probe"], signal.SIGSTOP)
            t_hung, _ = sup.line_after(t0, r"\[supervisor\] probe: health token lost.*hung", 20)
            t_new, m = sup.line_after(t0, r"\[supervisor\] probe restarted \(pid (\d+)\)", 10)
            assert not _alive(pids["probe"]), "the hung probe was not killed"
            pids["probe"] = int(m.group(1))
            watch.up_after("probe", t_new, 30)
            figures["hung_detection_s"] = round(t_hung - t0, 3)
            figures["hung_to_restarted_s"] = round(t_new - t0, 3)
            figures["child_lease_s"] = CHILD_LEASE_MS / 1000

            _resume_localiser(sup, watch, pids, restart, figures, tmp_path / "run")
            figures["restart_s"] = restart
            for name, r in restart.items():
                assert r["to_new_pid_s"] <= RESTART_BOUND_S, (name, r)
                assert r["to_health_s"] <= HEALTH_BOUND_S, (name, r)
            # A token lapses within the lease, then HUNG_GRACE_S; 2 s of slack for the machine.
            assert figures["hung_detection_s"] <= CHILD_LEASE_MS / 1000 + HUNG_GRACE_S + 2.0

            for _ in range(2):  # the viewer's restarts 2 and 3 of its limit of 3
                pids["viewer"], _r = _kill(sup, watch, "viewer", pids["viewer"])
            t0 = time.monotonic()
            os.kill(pids["viewer"], signal.SIGKILL)
            _, m = sup.line_after(t0, r"\[supervisor\] (viewer .*gave up.*)", 15)
            status = sup.proc.wait(60)
    finally:
        sup.stop()
    message = m.group(1)
    figures["give_up_message"] = message
    figures["exit_status"] = status
    assert "limit 3" in message and "stopping the deployment" in message
    assert status == 1, "\n".join(sup.lines[-30:])
    assert any("stopped (gave up on viewer); exit 1" in line for line in sup.lines)
    left = [p for p in sup.pids() if _alive(p)]
    figures["processes_left"] = len(left)
    assert not left, f"processes left behind: {left}"
    # The killed recorder's file stays readable; its restart wrote the next file, complete.
    first, second = (rec.read_info(tmp_path / "run" / n) for n in RECORDINGS)
    figures["recorder_messages_kept_from_killed_run"] = first.messages
    figures["recorder_messages_after_restart"] = second.messages
    assert first.messages > 0 and not first.complete
    assert second.messages > 0 and second.complete


def _resume_localiser(sup, watch, pids, restart, figures, run_dir: Path) -> None:
    """Wait for convergence and a saved pose, SIGKILL the localiser, check how it resumes."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not watch.converged():
        time.sleep(0.1)
    assert watch.converged(), f"no convergence: {len(watch.updates)} updates"
    # The localiser saves only poses its own mode analysis calls converged; that can lag the
    # error seen here by an update or two (a CI run saved at 21.0 s, not at the 22.8 s pose):
    # a pose saved within 5 s (sim time) of the one that showed convergence will do.
    converged_stamp = watch.updates[-1][1] - 5_000_000_000
    state = run_dir / "localiser-state.json"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and _saved_stamp(state) < converged_stamp:
        time.sleep(0.1)
    assert _saved_stamp(state) >= converged_stamp, "the converged pose was never saved"
    t_kill = time.monotonic()
    pids["localiser"], restart["localiser"] = _kill(sup, watch, "localiser", pids["localiser"])
    _, m = sup.line_after(t_kill, r"\[localiser\].*(initial pose: .*)", 30)
    figures["localiser_initial_after_restart"] = m.group(1)
    assert "saved" in m.group(1) and "falling back" not in m.group(1), m.group(1)
    # Poses (updates and the odometry-rate ones between) until five can be scored against
    # the truth (the newest may be a tick ahead of the newest truth received).
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        after = [p for p in watch.poses if p[0] > t_kill]
        errors = watch.errors(after)
        if len(errors) >= 5:
            break
        time.sleep(0.1)
    truth_span = (watch.truth[0][0], watch.truth[-1][0]) if watch.truth else None
    assert len(errors) >= 5, (
        f"{len(after)} poses after the localiser restart, {len(errors)} within the truth "
        f"{truth_span}; stamps {[p[1] for p in after[:10]]}; "
        + "\n".join(line for line in sup.lines[-400:] if "[localiser]" in line)
    )
    figures["localiser_error_first_pose_after_resume_m"] = round(errors[0], 3)
    figures["localiser_error_max_first_5_after_resume_m"] = round(max(errors[:5]), 3)
    figures["localiser_first_pose_after_kill_s"] = round(after[0][0] - t_kill, 3)
    # A global start would be metres off for many updates; the saved pose is within the
    # filter's error at once (converged_std_m is 0.3 m).
    assert errors[0] < 0.5 and max(errors[:5]) < 0.5, _resume_report(errors, watch, state, sup)
    assert watch.converged(), "the restarted localiser lost the pose"


def _resume_report(errors, watch, state: Path, sup) -> str:
    """What a failed resume check needs: the saved state against the truth at its stamp."""
    import json

    saved = json.loads(state.read_text())
    t = np.array(sorted(watch.truth), dtype=np.float64)
    at = [float(np.interp(saved["stamp_ns"], t[:, 0], t[:, k])) for k in (1, 2)]
    lines = [line for line in sup.lines[-400:] if "[localiser]" in line or "[odometry]" in line]
    return (f"errors {errors[:5]}; saved {saved}; truth at the saved stamp {at}; "
            + "\n".join(lines[-40:]))


def _saved_stamp(path: Path) -> int:
    import json

    try:
        return int(json.loads(path.read_text())["stamp_ns"])
    except (OSError, ValueError, KeyError):
        return -1


def _stuck_deployment(tmp_path: Path, stall_s: float) -> tuple[Path, str, str]:
    """Only a localiser, whose first start hangs in its first update (stuck_localiser)."""
    robot = f"st{os.getpid()}x{time.monotonic_ns() % 10**9}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    localiser = {
        "kind": "localiser",
        "command": ["{python}", "-m", "tests.services.localiser.stuck_localiser"],
        "health_timeout_s": 60,
        "restart": {"policy": "on-failure", "limit": 2, "backoff_s": 0.5},
        "config": {
            "map": "maps/hotel", "filter": {"particles": 200}, "watchdog_stall_s": stall_s,
            "initial": {"mode": "gaussian", "pose": [3.0, 7.5, 0.0], "sigma": [0.2, 0.2, 0.2]},
        },
    }  # fmt: skip
    data = {"deployment": "stuck", "robot": robot, "workdir": str(REPO),
            "router": {"listen": [endpoint]}, "services": {"localiser": localiser}}  # fmt: skip
    path = tmp_path / "deployment.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, endpoint, f"rsl/{robot}"


def _trigger_update(bus, axis) -> None:
    """Odometry over 0..1 s and one scan inside it: the localiser runs one update."""
    for j, t in enumerate(np.arange(0.0, 1.0 + 1e-9, 0.02)):
        header = Header(seq=j, stamp_ns=int(round(t * 1e9)), frame="odom")
        bus.publish(keys.ODOM, Odometry(header=header, pose=Pose2D(3.0, 7.5, 0.0)), block=True)
    stamps = np.rint(np.linspace(0.4, 0.6, 5) * 1e9).astype(np.int64)
    scan = ProbeScan(
        header=Header(seq=0, stamp_ns=int(stamps[-1]), frame="robot"), stamps_ns=stamps,
        bearings=np.linspace(-1.0, 1.0, 5), ranges=np.full(5, np.nan),
        spectra=np.zeros((5, axis.n)), has_spectrum=np.zeros(5, dtype=bool), axis=axis,
        integration_time_s=0.01, laser_power_mw=100.0,
    )  # fmt: skip
    bus.publish(keys.PROBE_SCAN, scan, block=True)


def test_a_stuck_main_loop_is_detected_and_restarted(tmp_path, reliability_figures):
    """The real localiser under the real supervisor, its engine hung in an update (patched in
    by the test's wrapper): the watchdog withdraws the token after watchdog_stall_s and the
    supervisor's hung handling SIGKILLs and restarts it."""
    stall_s = 1.0  # short for the test; the default is 5 s (LocaliserParams.watchdog_stall_s)
    path, endpoint, root = _stuck_deployment(tmp_path, stall_s)
    axis = MaterialMap.load(REPO / "maps" / "hotel").axis
    sup = TimedSupervisor(path, tmp_path / "run")
    try:
        pid = _pid(sup, "localiser")
        with open_session(BusConfig(mode="client", connect=(endpoint,), root=root)) as bus:
            watch = Watch(bus)
            sup.line_after(0, r"\[supervisor\] localiser ready", 60)
            watch.up_after("localiser", 0, 10)
            t0 = time.monotonic()
            _trigger_update(bus, axis)
            t_hang, _ = sup.line_after(t0, r"process_scan hangs", 10)
            t_lost, _ = sup.line_after(t0, r"main loop stuck for \d+\.\d s", 10)
            t_hung, _ = sup.line_after(
                t0, r"\[supervisor\] localiser: health token lost while the process runs "
                r"\(hung\): killing it", 10,
            )  # fmt: skip
            t_new, m = sup.line_after(t0, r"\[supervisor\] localiser restarted \(pid (\d+)\)", 10)
            assert not _alive(pid), "the stuck localiser was not killed"
            watch.up_after("localiser", t_new, 60)
        # The token lapses after stall_s (checked every 0.1 s), then HUNG_GRACE_S; 2 s of slack.
        assert t_hung - t_hang <= stall_s + 0.1 + HUNG_GRACE_S + 2.0, t_hung - t_hang
        reliability_figures.update(
            injected="localiser engine update hung (real process under the supervisor)",
            stall_s=stall_s,
            hang_to_token_withdrawn_s=round(t_lost - t_hang, 3),
            hang_to_hung_detected_s=round(t_hung - t_hang, 3),
            hang_to_restarted_s=round(t_new - t_hang, 3),
            hung_grace_s=HUNG_GRACE_S,
        )
    finally:
        sup.stop()
