"""A stand-in service for supervisor tests: joins the bus, declares its health token, and can be
told to crash, hang, finish or spawn a grandchild; with ``watch_supervisor`` it records the
supervisor's events on ``<root>/@supervisor/<name>`` (on_dependency_restart: notify).

Run as ``python -m tests.services.supervisor.fake_service --config FILE --name NAME``. FILE holds
the ``bus:`` section and one more section (any name) with the fields of ``FakeParams``. Every
start and clean stop is appended to ``events`` as ``<name> <event> <pid> <monotonic ns>``
(a supervisor event as ``<name> notified:<event> ...``; the start as ``start`` or, when
``RASPECTLOC_RESTART`` > 0, also ``restart<n>``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from raspectloc_common.bus import BusConfig, open_session
from raspectloc_common.config import from_mapping, load_yaml


@dataclass(frozen=True)
class FakeParams:
    events: str = ""
    """File the start/stop events are appended to."""
    start_delay_s: float = 0.0
    """Wait before declaring the health token [s]."""
    crash_starts: int = 0
    """Crash (exit ``exit_status``) on each of the first N starts; -1 = every start."""
    crash_after_s: float = 0.2
    exit_status: int = 3
    hang_after_s: float = -1.0
    """>= 0: undeclare the token after this long but keep running (a hung service)."""
    hang_starts: int = 1
    """Hang only on the first N starts."""
    exit_after_s: float = -1.0
    """>= 0: exit 0 after this long (a finished job)."""
    ignore_sigint: bool = False
    grandchild: bool = False
    """Start a long ``sleep`` grandchild (its pid is recorded as event 'grandchild')."""
    watch_supervisor: bool = False
    """Record the supervisor's events on ``@supervisor/<name>`` as ``notified:<event>``."""


def _event(params: FakeParams, name: str, what: str, pid: int | None = None) -> None:
    if params.events:
        line = f"{name} {what} {pid or os.getpid()} {time.monotonic_ns()}\n"
        fd = os.open(params.events, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)


def _starts(params: FakeParams, name: str) -> int:
    if not params.events or not Path(params.events).exists():
        return 0
    lines = Path(params.events).read_text().splitlines()
    return sum(1 for line in lines if line.split()[:2] == [name, "start"])


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", required=True)
    parser.add_argument("--name", required=True)
    args = parser.parse_args()
    doc = load_yaml(args.config)
    bus_cfg = from_mapping(BusConfig, doc.pop("bus"), "bus")
    (section,) = doc.values()
    params = from_mapping(FakeParams, section, "fake")
    stop = threading.Event()
    if params.ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    else:
        signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    start_no = _starts(params, args.name) + 1
    _event(params, args.name, "start")
    if (restart := os.environ.get("RASPECTLOC_RESTART", "0")) != "0":
        _event(params, args.name, f"restart{restart}")
    print(f"fake {args.name} start {start_no}", flush=True)
    if params.grandchild:
        kid = subprocess.Popen(["sleep", "300"])
        _event(params, args.name, "grandchild", kid.pid)
    with open_session(bus_cfg) as bus:
        if params.watch_supervisor:
            bus.subscribe_raw(
                f"@supervisor/{args.name}",
                lambda s: _event(params, args.name, "notified:" + json.loads(s.payload)["event"]),
            )
        if stop.wait(params.start_delay_s):
            return 0
        token = bus.liveliness_token(args.name)
        t0 = time.monotonic()
        crash = params.crash_starts < 0 or start_no <= params.crash_starts
        hang = params.hang_after_s >= 0 and start_no <= params.hang_starts
        while not stop.wait(0.02):
            age = time.monotonic() - t0
            if crash and age >= params.crash_after_s:
                print(f"fake {args.name} crashing", file=sys.stderr, flush=True)
                os._exit(params.exit_status)
            if hang and age >= params.hang_after_s and token is not None:
                token.close()
                token = None
            if 0 <= params.exit_after_s <= age:
                break
    _event(params, args.name, "stop")
    return 0


if __name__ == "__main__":
    sys.exit(main())
