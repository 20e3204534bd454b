"""Two Linux network namespaces joined by a veth pair, for partition tests.

``NetnsPair`` makes two namespaces with unique names (so tests side by side do not collide),
a veth pair between them with the addresses ``a_ip``/``b_ip`` (a /30), and loopback up in each.
``cut`` takes the link down on both ends (the carrier goes, like a radio out of range: packets
are lost, no TCP reset is sent); ``restore`` brings it back. ``popen`` starts a command inside a
namespace (``ip netns exec``); ``close`` kills every process still inside either namespace
(``ip netns pids``, so grandchildren too) and deletes both, even after a failure.

Needs root and iproute2; ``unavailable_reason`` says why not where they are missing.
"""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import time
from typing import Any

_COUNTER = itertools.count()


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


def unavailable_reason() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "the 'ip' command (iproute2) is not installed"
    if os.geteuid() != 0:
        return f"network namespaces need root (this test runs as uid {os.geteuid()})"
    name = f"rslprobe{os.getpid()}x{next(_COUNTER)}"
    try:
        made = _ip("netns", "add", name, check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"'ip netns add' cannot run: {err}"
    if made.returncode != 0:
        return f"'ip netns add' failed: {made.stderr.strip() or made.returncode}"
    _ip("netns", "del", name, check=False)
    return None


class NetnsPair:
    """Namespaces ``a`` and ``b`` joined by a veth pair (see the module docstring)."""

    def __init__(self, label: str = "rsl") -> None:
        tag = f"{os.getpid() % 100000}x{next(_COUNTER)}"
        self.a, self.b = f"{label}{tag}a", f"{label}{tag}b"
        self.a_dev, self.b_dev = f"va{tag}"[:15], f"vb{tag}"[:15]
        octet = 1 + (os.getpid() + next(_COUNTER)) % 250  # the addresses live only in here
        self.a_ip, self.b_ip = f"10.231.{octet}.1", f"10.231.{octet}.2"
        self._procs: list[subprocess.Popen] = []
        self._made: list[str] = []

    def __enter__(self) -> NetnsPair:
        try:
            self.create()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def create(self) -> None:
        for ns in (self.a, self.b):
            _ip("netns", "add", ns)
            self._made.append(ns)
            _ip("-n", ns, "link", "set", "dev", "lo", "up")
        _ip("link", "add", self.a_dev, "netns", self.a, "type", "veth",
            "peer", "name", self.b_dev, "netns", self.b)  # fmt: skip
        for ns, dev, addr in ((self.a, self.a_dev, self.a_ip), (self.b, self.b_dev, self.b_ip)):
            _ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", ns, "link", "set", "dev", dev, "up")

    def cut(self) -> None:
        """Take the link down on both ends (packets in flight are lost, no reset is sent)."""
        _ip("-n", self.a, "link", "set", "dev", self.a_dev, "down")
        _ip("-n", self.b, "link", "set", "dev", self.b_dev, "down")

    def restore(self) -> None:
        """Bring the link back up on both ends (addresses and routes return with it)."""
        _ip("-n", self.a, "link", "set", "dev", self.a_dev, "up")
        _ip("-n", self.b, "link", "set", "dev", self.b_dev, "up")

    def popen(self, ns: str, argv: list[str], **kwargs: Any) -> subprocess.Popen:
        """Start ``argv`` inside namespace ``ns`` (its own process group); killed by close."""
        proc = subprocess.Popen(
            ["ip", "netns", "exec", ns, *argv], start_new_session=True, **kwargs
        )
        self._procs.append(proc)
        return proc

    def pids(self, ns: str) -> list[int]:
        """Every process running inside ``ns``."""
        out = _ip("netns", "pids", ns, check=False).stdout
        return [int(p) for p in out.split()]

    def close(self) -> None:
        """Kill every process inside the namespaces, then delete them (never raises)."""
        for proc in self._procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for ns in self._made:
            for _ in range(50):
                pids = self.pids(ns)
                if not pids:
                    break
                for pid in pids:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
                time.sleep(0.05)
        for proc in self._procs:
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                pass
        for ns in self._made:
            _ip("netns", "del", ns, check=False)
        self._made.clear()
