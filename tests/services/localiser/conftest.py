"""Loopback Zenoh fixtures for the localiser tests: a router per test, services as clients."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
import yaml

from raspectloc_common.bus import BusConfig, open_session

REPO = Path(__file__).resolve().parents[3]
HOTEL = REPO / "maps" / "hotel"


def wait_for(condition, timeout: float, action=None, every: float = 0.01) -> bool:
    """Poll ``condition()`` (after ``action()``) until true or ``timeout`` s; the last result."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if action is not None:
            action()
        if condition():
            return True
        time.sleep(every)
    return bool(condition())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def root() -> str:
    return f"test/{uuid.uuid4().hex[:12]}"


@pytest.fixture
def router(endpoint, root):
    """The test's own session: a router on a loopback port, as the supervisor runs it."""
    with open_session(BusConfig(mode="router", listen=(endpoint,), root=root)) as bus:
        yield bus


def write_config(path: Path, endpoint: str, root: str, section: str, body: dict) -> Path:
    bus = {"mode": "client", "connect": [endpoint], "root": root}
    path.write_text(yaml.safe_dump({"bus": bus, section: body}, sort_keys=False))
    return path


class Service:
    """A service subprocess (``python -m services.cli KIND --config FILE``), stderr to a file."""

    def __init__(self, kind: str, config: Path, *extra: str) -> None:
        self.log_path = config.with_suffix(".log")
        self._log = self.log_path.open("wb")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        cmd = [sys.executable, "-m", "services.cli", kind, "--config", str(config), *extra]
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self._log, stderr=self._log)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 15.0, sig: int = signal.SIGINT) -> int:
        """Send ``sig``, wait; the exit code (the process is killed if it does not stop)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"service did not stop on SIGINT:\n{self.log()}") from None
        finally:
            self._log.close()


@pytest.fixture
def services():
    """Start services with ``services(kind, config)``; all are stopped (SIGINT) at the end."""
    started: list[Service] = []

    def start(kind: str, config: Path, *extra: str) -> Service:
        service = Service(kind, config, *extra)
        started.append(service)
        return service

    yield start
    for service in started:
        if service.proc.poll() is None:
            service.stop()
