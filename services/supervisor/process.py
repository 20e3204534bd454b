"""Child processes of the supervisor: start, forward output with a prefix, stop with escalation.

Each child is started with ``subprocess.Popen(start_new_session=True)``: it leads its own
process group, so signals reach its grandchildren too, and a Ctrl-C on the terminal reaches
only the supervisor, which then stops the children in order. ``Popen`` without ``preexec_fn``
forks (or vforks) and immediately execs in C, running no Python in the child, so it is safe
after the supervisor has opened its Zenoh session (the at-fork guard in ``bus.py`` is not
triggered: it only runs for ``os.fork`` and ``preexec_fn``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

SIGTERM_GRACE_S = 2.0
"""How long a child gets after SIGTERM before SIGKILL [s]."""


class LineSink:
    """Thread-safe writer of ``[name] line`` to a stream and, optionally, a per-child log file."""

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream
        self._lock = threading.Lock()
        self._width = 0

    def width(self, names: Sequence[str]) -> None:
        """Pad prefixes to the longest of ``names`` so columns line up."""
        self._width = max((len(n) for n in names), default=0)

    def write(self, name: str, line: str) -> None:
        with self._lock:
            self._stream.write(f"[{name}]{' ' * (self._width - len(name))} {line}\n")
            self._stream.flush()


class ChildProcess:
    """One run of a service's command; ``run()`` once, then ``poll()`` / ``stop()``."""

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        sink: LineSink,
        cwd: Path,
        log_file: Path | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.name = name
        self.argv = list(argv)
        self._sink, self._cwd, self._log_file = sink, cwd, log_file
        self._env = dict(os.environ if env is None else env)
        # A child's Python must not buffer its log lines: we forward them as they come.
        self._env.setdefault("PYTHONUNBUFFERED", "1")
        self._popen: subprocess.Popen[str] | None = None
        self._readers: list[threading.Thread] = []
        self.started_at = 0.0

    @property
    def pid(self) -> int | None:
        return None if self._popen is None else self._popen.pid

    def run(self) -> None:
        """Start the command (``OSError`` if it cannot be executed)."""
        self._popen = subprocess.Popen(
            self.argv,
            cwd=self._cwd,
            env=self._env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            errors="replace",
            bufsize=1,
            start_new_session=True,
        )
        self.started_at = time.monotonic()
        log_fh = open(self._log_file, "a", encoding="utf-8") if self._log_file else None  # noqa: SIM115
        lock = threading.Lock()
        for stream in (self._popen.stdout, self._popen.stderr):
            t = threading.Thread(
                target=self._forward, args=(stream, log_fh, lock), daemon=True,
                name=f"out-{self.name}",
            )  # fmt: skip
            t.start()
            self._readers.append(t)
        if log_fh is not None:
            threading.Thread(target=self._close_after, args=(log_fh,), daemon=True).start()

    def _forward(self, stream: IO[str], log_fh: IO[str] | None, lock: threading.Lock) -> None:
        for line in stream:
            line = line.rstrip("\n")
            self._sink.write(self.name, line)
            if log_fh is not None:
                with lock:
                    log_fh.write(line + "\n")
                    log_fh.flush()
        stream.close()

    def _close_after(self, log_fh: IO[str]) -> None:
        for t in self._readers:
            t.join()
        log_fh.close()

    def poll(self) -> int | None:
        """Exit status, or None while running (negative: killed by that signal)."""
        return None if self._popen is None else self._popen.poll()

    def send(self, sig: int) -> None:
        """Send ``sig`` to the child's whole process group (ignored if already gone)."""
        if self._popen is None:
            return
        try:
            os.killpg(self._popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, timeout_s: float, first: int | None = signal.SIGINT) -> int | None:
        """SIGINT (or ``first``; None: already sent), wait ``timeout_s``; SIGTERM, wait; SIGKILL.

        Returns the exit status. Whatever is left of the process group afterwards (a grandchild that ignored the
        signals) is killed too, so nothing is left behind.
        """
        if self._popen is None:
            return None
        for sig, wait_s in ((first, timeout_s), (signal.SIGTERM, SIGTERM_GRACE_S)):
            if self._popen.poll() is None:
                if sig is not None:
                    self.send(sig)
                if self._wait(wait_s):
                    break
                sent = "SIGINT" if sig is None else signal.Signals(sig).name
                self._sink.write("supervisor", f"{self.name} did not stop on {sent} within "
                                 f"{wait_s:.3g} s: escalating")  # fmt: skip
        if self._popen.poll() is None:
            self.send(signal.SIGKILL)
            self._popen.wait()
        self.send(signal.SIGKILL)  # stragglers of the group
        for t in self._readers:
            t.join(timeout=1.0)
        return self._popen.returncode

    def _wait(self, timeout_s: float) -> bool:
        try:
            self._popen.wait(timeout=timeout_s)
            return True
        except subprocess.TimeoutExpired:
            return False


def describe_status(status: int | None) -> str:
    """'exit 3' / 'killed by SIGKILL' / 'running'."""
    if status is None:
        return "running"
    if status < 0:
        try:
            return f"killed by {signal.Signals(-status).name}"
        except ValueError:
            return f"killed by signal {-status}"
    return f"exit {status}"
