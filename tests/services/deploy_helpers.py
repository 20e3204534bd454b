"""Running whole deployments (`raspectloc up`) from tests."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from services.supervisor.local import REPO, free_port  # noqa: F401 (re-exported for tests)


class Supervisor:
    """`raspectloc up FILE` as a subprocess, its output lines collected by a thread."""

    def __init__(self, deployment: Path, log_dir: Path, host: str | None = None):
        command = [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            str(deployment),
            "--log-dir",
            str(log_dir),
        ]
        if host:
            command += ["--host", host]
        self.proc = subprocess.Popen(
            command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for_line(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        regex = re.compile(pattern)
        while time.monotonic() < deadline:
            for line in list(self.lines):
                match = regex.search(line)
                if match:
                    return match
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(
            f"no line matching {pattern!r} within {timeout} s:\n" + "\n".join(self.lines[-40:])
        )

    def pids(self) -> list[int]:
        return [
            int(m.group(1))
            for line in self.lines
            if (m := re.search(r"started \(pid (\d+)\)", line))
        ]

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
            self._reader.join(5)
