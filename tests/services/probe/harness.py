"""Helpers for service tests on real Zenoh over loopback (shared by the probe and odometry tests).

A test opens a router session on tcp/127.0.0.1:<free port> under a unique root, starts
services as subprocesses in client mode connected to it (multicast off), and stops each with
SIGINT, asserting its exit status. Waits poll a condition with a deadline.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

from raspectloc_common.bus import Bus, BusConfig, open_session

REPO = Path(__file__).resolve().parents[3]
HOTEL = REPO / "maps" / "hotel"
STOP_TIMEOUT_S = 10.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def unique_root() -> str:
    return f"test/{uuid.uuid4().hex[:12]}"


@contextmanager
def router() -> Iterator[tuple[Bus, str]]:
    """A router session on a free loopback port: (bus, endpoint)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = open_session(BusConfig(mode="router", listen=(endpoint,), root=unique_root()))
    try:
        yield bus, endpoint
    finally:
        bus.close()


_ROUTER_PROCESS = """
import sys, time
from raspectloc_common.bus import BusConfig, open_session
bus = open_session(BusConfig(mode="router", listen=(sys.argv[1],), root=sys.argv[2]))
print("up", flush=True)
while True:
    time.sleep(1)
"""


@contextmanager
def router_process() -> Iterator[tuple[subprocess.Popen, str, str]]:
    """A router in its own process (so SIGSTOP can freeze it, as a hung host or a radio out of
    range would: its link stays open and nothing comes over it): (process, endpoint, root)."""
    endpoint, root = f"tcp/127.0.0.1:{free_port()}", unique_root()
    proc = subprocess.Popen([sys.executable, "-c", _ROUTER_PROCESS, endpoint, root],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "up"
        yield proc, endpoint, root
    finally:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
        proc.wait(STOP_TIMEOUT_S)
        if proc.stdout is not None:
            proc.stdout.close()


def wait_until(cond: Callable[[], Any], timeout: float, what: str, poll: float = 0.02) -> Any:
    """Poll ``cond`` until it returns a truthy value; AssertionError naming ``what`` on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


class Collector:
    """Thread-safe list of (key, message) received by callbacks, in arrival order."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[str, Any]] = []

    def callback(self, key: str) -> Callable[[Any], None]:
        def on_message(msg: Any) -> None:
            with self._lock:
                self.items.append((key, msg))

        return on_message

    def of(self, key: str) -> list[Any]:
        with self._lock:
            return [m for k, m in self.items if k == key]

    def snapshot(self) -> list[tuple[str, Any]]:
        with self._lock:
            return list(self.items)


class Health:
    """Health token states seen on a bus (service -> alive)."""

    def __init__(self, bus: Bus) -> None:
        self._lock = threading.Lock()
        self.state: dict[str, bool] = {}
        bus.watch_health(self._on_change)

    def _on_change(self, service: str, up: bool) -> None:
        with self._lock:
            self.state[service] = up

    def alive(self, service: str) -> bool:
        with self._lock:
            return self.state.get(service, False)


class Service:
    """A service subprocess (``python -m services.cli KIND --config FILE ...``)."""

    def __init__(self, kind: str, config: dict, tmp: Path, endpoint: str, root: str, name: str):
        path = tmp / f"{name}.yaml"
        path.write_text(yaml.safe_dump(config))
        self.name = name
        cmd = [sys.executable, "-m", "services.cli", kind, "--config", str(path),
               "--connect", endpoint, "--root", root, "--name", name]  # fmt: skip
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.log = tmp / f"{name}.log"  # a file, not a pipe: a full pipe would block the service
        with self.log.open("w") as out:
            self.proc = subprocess.Popen(
                cmd, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT
            )

    def output(self) -> str:
        return self.log.read_text()

    def stop(self, sig: int = signal.SIGINT) -> int:
        """Send ``sig`` (SIGINT), then wait for the exit status (kill and fail if it hangs)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.wait()

    def wait(self, timeout: float = STOP_TIMEOUT_S) -> int:
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"{self.name} did not exit within {timeout} s") from None
        return int(self.proc.returncode)

    def __enter__(self) -> Service:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc.poll() is None:  # a failed test: do not leave the process behind
            self.proc.kill()
            self.proc.wait()


def bus_section() -> dict:
    """The config's bus section; endpoint and root come from the command line."""
    return {"mode": "client", "connect": ["tcp/127.0.0.1:1"], "root": "rsl/unused"}


def write_preset(tmp: Path, **scan: Any) -> Path:
    """A small preset (``base: paper``, 24 bearings unless ``scan`` says otherwise)."""
    path = tmp / "small.yaml"
    path.write_text(yaml.safe_dump({"base": "paper", "scan": {"bearings": 24, **scan}}))
    return path
