"""Shared by the recorder and replay tests: a loopback router, clients, service subprocesses."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from raspectloc_common import messages as m
from raspectloc_common.bus import BusConfig, open_session
from raspectloc_common.spectra import SpectralAxis

REPO = Path(__file__).resolve().parents[3]


def wait_for(condition, timeout=10.0, interval=0.01):
    """Poll ``condition()`` until true or ``timeout`` s; the last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(interval)
    return condition()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def new_network() -> tuple[str, str]:
    return f"tcp/127.0.0.1:{free_port()}", f"test/{uuid.uuid4().hex[:12]}"


def router(endpoint: str, root: str):
    return open_session(BusConfig(mode="router", listen=(endpoint,), root=root))


def client(endpoint: str, root: str):
    return open_session(BusConfig(mode="client", connect=(endpoint,), root=root))


def start(command: str, *args: str, endpoint: str, root: str) -> subprocess.Popen:
    """``raspectloc <command> ...`` as a subprocess on the test network (stderr captured)."""
    argv = [sys.executable, "-m", "services.cli", command, *args]
    argv += ["--connect", endpoint, "--root", root]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(argv, cwd=REPO, env=env, stderr=subprocess.PIPE, text=True)


def stop(
    proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 15.0
) -> tuple[int, str]:
    """Send ``sig``, wait; (exit code, stderr). Kills the process if it does not stop."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"process did not stop on {sig}: {err}") from None
    return proc.returncode, err


def odom(i: int) -> m.Odometry:
    return m.Odometry(
        header=m.Header(seq=i, stamp_ns=1000 + i, frame="odom"), pose=m.Pose2D(i, 0, 0)
    )


def scan(i: int, readings: int = 8, bins: int = 16) -> m.ProbeScan:
    rng = np.random.default_rng(i)
    return m.ProbeScan(
        header=m.Header(seq=i, stamp_ns=5000 + i, frame="robot"),
        stamps_ns=np.arange(readings, dtype=np.int64) + i,
        bearings=np.linspace(-np.pi, np.pi, readings),
        ranges=np.full(readings, np.nan),
        spectra=rng.uniform(0, 1000, (readings, bins)),
        has_spectrum=np.ones(readings, dtype=bool),
        axis=SpectralAxis.linear(200.0, 2000.0, bins),
        integration_time_s=0.01,
        laser_power_mw=100.0,
    )
