"""The supervisor running stand-in services on real Zenoh (loopback, multicast off).

Each test writes a deployment of ``fake_service`` processes in tmp_path with a unique root and
a free port, runs ``raspectloc up`` as a subprocess, and reads the events the fakes append to
a file (start, stop, grandchild pids with monotonic stamps). Waits poll with deadlines.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import yaml

from services.supervisor.runner import CHILD_LEASE_MS

REPO = Path(__file__).resolve().parents[3]
FAKE = ["{python}", "-m", "tests.services.supervisor.fake_service"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_gone(pid: int) -> bool:
    """True if ``pid`` no longer runs (a zombie waiting for init counts as gone)."""
    try:
        import psutil

        try:
            return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True
    except ImportError:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except FileNotFoundError:
            return True
        return stat.rsplit(")", 1)[1].split()[0] == "Z"


class Up:
    """``raspectloc up`` in a subprocess, its output collected line by line."""

    def __init__(self, tmp_path: Path, services: dict, port: int | None = None, **top) -> None:
        self.events = tmp_path / "events.txt"
        self.port = port or free_port()
        for spec in services.values():
            spec.setdefault("command", FAKE)
            spec.setdefault("config", {})["events"] = str(self.events)
        doc = {
            "deployment": "test",
            "root": f"test/sup-{uuid.uuid4().hex[:10]}",
            "workdir": str(REPO),
            "router": {"listen": [f"tcp/127.0.0.1:{self.port}"]},
            "services": services,
            **top,
        }
        self.file = tmp_path / f"deploy-{self.port}.yaml"
        self.file.write_text(yaml.safe_dump(doc, sort_keys=False))
        self.lines: list[str] = []
        self.proc: subprocess.Popen | None = None
        self.run_dir = tmp_path / f"run-{self.port}"

    def start(self, *extra: str) -> Up:
        argv = [sys.executable, "-m", "services.cli", "up", str(self.file), "--log-dir"]
        self.proc = subprocess.Popen(
            [*argv, str(self.run_dir), *extra],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        threading.Thread(target=self._read, daemon=True).start()
        return self

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if re.search(pattern, self.output()):
                return
            if self.proc.poll() is not None and not re.search(pattern, self.output()):
                time.sleep(0.2)  # let the reader drain
                if re.search(pattern, self.output()):
                    return
                break
            time.sleep(0.05)
        raise AssertionError(f"{pattern!r} not seen; output:\n{self.output()}")

    def wait_exit(self, timeout: float = 15.0) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise AssertionError(f"supervisor did not exit; output:\n{self.output()}") from None

    def stop(self, sig: int = signal.SIGINT) -> int:
        self.proc.send_signal(sig)
        return self.wait_exit()

    def event_list(self) -> list[tuple[str, str, int, int]]:
        if not self.events.exists():
            return []
        rows = [line.split() for line in self.events.read_text().splitlines()]
        return [(n, what, int(pid), int(t)) for n, what, pid, t in rows]

    def starts(self, name: str) -> list[tuple[int, int]]:
        return [(pid, t) for n, what, pid, t in self.event_list() if (n, what) == (name, "start")]

    def assert_nothing_left(self) -> None:
        pids = {pid for *_, pid, _t in self.event_list()}  # children and grandchildren
        pids |= {int(p) for p in re.findall(r"(?:started|restarted) \(pid (\d+)\)", self.output())}
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not all(process_gone(p) for p in pids):
            time.sleep(0.05)
        left = [p for p in pids if not process_gone(p)]
        assert pids and not left, f"processes left behind: {left}"

    def cleanup(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for *_, pid, _t in self.event_list():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_dependency_order_health_gating_and_exit_with(up) -> None:
    u = up(
        {
            "c": {"after": ["b"], "exit_with": True, "config": {"exit_after_s": 0.5}},
            "a": {"config": {"start_delay_s": 0.6}},  # token only after 0.6 s
            "b": {"after": ["a"]},
        }
    ).start()
    assert u.wait_exit() == 0, u.output()
    a_t, b_t, c_t = (u.starts(n)[0][1] for n in "abc")
    assert a_t + 0.6e9 <= b_t < c_t  # b waited for a's token, c for b's
    stopped = {n for n, what, *_ in u.event_list() if what == "stop"}
    assert stopped == {"a", "b", "c"}  # a and b were stopped cleanly by SIGINT
    assert "c ended (exit 0), stopping the deployment (exit_with)" in u.output()
    assert re.search(r"^\[a\] +fake a start 1$", u.output(), re.M)  # prefixed output
    assert (u.run_dir / "a.log").read_text().startswith("fake a start 1")
    cfg = yaml.safe_load((u.run_dir / "config" / "b.yaml").read_text())
    assert cfg["bus"] == {"mode": "client", "connect": [f"tcp/127.0.0.1:{u.port}"],
                          "root": cfg["bus"]["root"],
                          "options": {"transport/link/tx/lease": CHILD_LEASE_MS}}  # fmt: skip
    u.assert_nothing_left()


def test_crash_is_restarted_within_two_seconds_then_sigint_stops_all(up) -> None:
    u = up(
        {
            "steady": {"config": {"grandchild": True}},
            "crashy": {
                "config": {"crash_starts": 1, "crash_after_s": 0.2},
                "restart": {"limit": 2, "backoff_s": 0.2},
            },
        }  # fmt: skip
    ).start()
    u.wait_for(r"crashy restarted[\s\S]*crashy ready", timeout=10)
    (_, first), (_, second) = u.starts("crashy")
    assert second - first < 2e9 + 0.2e9  # crash after 0.2 s, restarted within 2 s of it
    assert "crashy ended: exit 3; restart 1/2" in u.output()
    assert u.stop(signal.SIGINT) == 0, u.output()
    assert "stopped (SIGINT received); exit 0" in u.output()
    assert any(what == "grandchild" for _, what, *_ in u.event_list())
    u.assert_nothing_left()  # includes the grandchild 'sleep'


def test_gives_up_after_the_limit_and_stops_the_rest(up) -> None:
    u = up(
        {
            "other": {},
            "bad": {
                "after": ["other"],
                "config": {"crash_starts": -1, "crash_after_s": 0.05},
                "restart": {"limit": 2, "backoff_s": 0.05},
            },
        }  # fmt: skip
    ).start()
    assert u.wait_exit() == 1, u.output()
    assert len(u.starts("bad")) == 3
    assert "gave up after 2 restart(s) (limit 2): stopping the deployment" in u.output()
    assert ("other", "stop") in [(n, w) for n, w, *_ in u.event_list()]
    u.assert_nothing_left()


def test_bad_input_exit_is_not_restarted(up) -> None:
    u = up({"bad": {"config": {"crash_starts": -1, "exit_status": 2, "crash_after_s": 0.0}}})
    assert u.start().wait_exit() == 1
    assert len(u.starts("bad")) == 1
    assert "bad input: restarting cannot help" in u.output()


def test_hung_service_is_detected_and_restarted(up) -> None:
    # Drops its token after 0.3 s but keeps running and ignores SIGINT: it is SIGKILLed.
    u = up(
        {
            "hung": {
                "config": {"hang_after_s": 0.3, "ignore_sigint": True},
                "stop_timeout_s": 0.5,
                "restart": {"backoff_s": 0.1},
            },
        }  # fmt: skip
    ).start()
    u.wait_for(r"hung restarted[\s\S]*hung ready", timeout=10)
    assert "health token lost while the process runs (hung)" in u.output()
    assert len(u.starts("hung")) == 2
    assert u.stop(signal.SIGTERM) == 0, u.output()
    u.assert_nothing_left()


def test_health_timeout_counts_as_failure(up) -> None:
    u = up(
        {
            "slow": {
                "config": {"start_delay_s": 30},
                "health_timeout_s": 1.0,
                "restart": {"policy": "never"},
            }
        }  # fmt: skip
    ).start()
    assert u.wait_exit() == 1, u.output()
    assert "no health token after 1 s" in u.output()
    u.assert_nothing_left()


def test_split_hosts_share_health_through_connected_routers(up, tmp_path: Path) -> None:
    base_port, robot_port = free_port(), free_port()
    services = {"loc": {}, "probe": {"after": ["loc"], "health_timeout_s": 20}}
    hosts = {
        "robot": {"router": {"listen": [f"tcp/127.0.0.1:{robot_port}"],
                             "connect": [f"tcp/127.0.0.1:{base_port}"]}, "services": ["probe"]},
        "base": {"router": {"listen": [f"tcp/127.0.0.1:{base_port}"]}, "services": ["loc"]},
    }  # fmt: skip
    robot = up(services, port=robot_port, hosts=hosts)
    doc = yaml.safe_load(robot.file.read_text())
    del doc["router"]
    robot.file.write_text(yaml.safe_dump(doc, sort_keys=False))
    base = up({}, port=base_port)
    base.file, base.events = robot.file, robot.events  # same deployment file, other host
    robot.start("--host", "robot")
    time.sleep(0.5)  # the robot waits for the base's loc token before starting probe
    assert robot.starts("probe") == []
    base.start("--host", "base")
    robot.wait_for(r"probe ready", timeout=15)
    assert robot.starts("loc") == [] or robot.starts("loc")[0][1] < robot.starts("probe")[0][1]
    assert robot.stop() == 0 and base.stop() == 0
    robot.assert_nothing_left()
