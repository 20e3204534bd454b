"""ChildProcess: prefixed output, stop escalation, the whole process group dies."""

from __future__ import annotations

import io
import sys
import time
from pathlib import Path

import pytest

from services.supervisor import process
from services.supervisor.process import ChildProcess, LineSink, describe_status
from tests.services.supervisor.test_runner import process_gone

STUBBORN = """
import signal, subprocess, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
kid = subprocess.Popen(["sleep", "60"])
print("grandchild", kid.pid, flush=True)
print("to stderr", file=sys.stderr, flush=True)
time.sleep(60)
"""

POLITE = """
import signal, sys, time
signal.signal(signal.SIGINT, lambda *a: sys.exit(0))
print("ready", flush=True)
time.sleep(60)
"""


def wait_until(cond, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


def test_stubborn_child_is_killed_with_its_grandchild(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(process, "SIGTERM_GRACE_S", 0.2)
    out = io.StringIO()
    sink = LineSink(out)
    sink.width(["kid", "supervisor"])
    child = ChildProcess(
        "kid", [sys.executable, "-c", STUBBORN], sink, tmp_path, tmp_path / "k.log"
    )
    child.run()
    wait_until(lambda: "to stderr" in out.getvalue() and "grandchild" in out.getvalue())
    grandchild = int(out.getvalue().split("grandchild ")[1].split()[0])
    assert child.poll() is None
    status = child.stop(0.2)
    assert status == -9 and describe_status(status) == "killed by SIGKILL"
    wait_until(lambda: process_gone(grandchild))
    text = out.getvalue()
    assert "[kid]        to stderr" in text
    assert "kid did not stop on SIGINT within 0.2 s: escalating" in text
    assert "kid did not stop on SIGTERM" in text
    wait_until(lambda: "to stderr" in (tmp_path / "k.log").read_text())


def test_polite_child_stops_on_sigint(tmp_path: Path) -> None:
    out = io.StringIO()
    child = ChildProcess("p", [sys.executable, "-c", POLITE], LineSink(out), tmp_path)
    child.run()
    wait_until(lambda: "ready" in out.getvalue())
    assert child.stop(5.0) == 0
    assert "escalating" not in out.getvalue()


def test_missing_executable_raises_oserror(tmp_path: Path) -> None:
    child = ChildProcess("x", [str(tmp_path / "nope")], LineSink(io.StringIO()), tmp_path)
    with pytest.raises(OSError):
        child.run()
    assert child.poll() is None and child.stop(0.1) is None


@pytest.mark.parametrize(
    ("status", "text"), [(None, "running"), (3, "exit 3"), (-15, "killed by SIGTERM")]
)
def test_describe_status(status, text) -> None:
    assert describe_status(status) == text
