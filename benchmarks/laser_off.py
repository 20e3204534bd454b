"""Benchmark: how soon the probe's laser goes off when its router dies or goes silent.

The probe service (`services.probe.service.main`, in a thread) runs a USB backend through the
vendor's own code behind the test suite's USB fakes (wasatch: the instrument's laser latch;
seabreeze: a GPIO enable line), as a client of a Zenoh router in its own process. Once the
laser is on, the router is either killed (SIGKILL: the kernel closes its sockets, the link
drops at once) or frozen (SIGSTOP: a hung host or a radio out of range; the link stays open and
nothing comes over it). Measured: the time from that event to the laser reading off [s], and
the reason the service or driver logged. Each run is a new process whose code comes from one
of ``--trees`` (another checkout, e.g. `git worktree add /tmp/base <commit>`); trees alternate
run by run. Publishing blocking (the default, lock-step needs it) and dropping are both run:
a blocking publish into a frozen link stalls the loop once the socket buffers fill, and the
driver's stuck-loop watch (consumer_timeout_s) acts then.

Run:  .venv/bin/python benchmarks/laser_off.py [--trees . /tmp/base] [--repeats 3]
          [--report benchmarks/reports/YYYY-MM-DD-laser-off.md]
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Its own router script, not tests.services.probe.harness.router_process: the trees compared
# (86c3e7d for the report) may predate that helper, and the child runs a tree's own code.
ROUTER = """
import sys, time
from raspectloc_common.bus import BusConfig, open_session
bus = open_session(BusConfig(mode="router", listen=(sys.argv[1],), root=sys.argv[2]))
print("up", flush=True)
while True:
    time.sleep(1)
"""
BACKENDS = ("wasatch", "seabreeze")
EVENTS = ("killed", "frozen")
DEADLINE_S = 20.0
# The log lines that say why the laser went off, first match wins (both trees' wordings).
REASONS = (
    ("has not answered", "router silent"),
    ("lost its router", "link lost"),
    ("has not read for", "stuck loop"),
)


def child(backend: str, event: str, block: bool) -> dict:
    """One run in this process (its code is the tree on sys.path): the result as a dict."""
    import logging
    import threading

    import pytest

    from raspectloc_common.bus import BusConfig
    from raspectloc_common.config import from_mapping
    from services.probe import service
    from services.probe.drivers import DRIVERS
    from tests.services.probe.harness import free_port, unique_root
    from tests.services.probe.test_usb_laser_safety import Rig

    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    logging.getLogger("services.probe").addHandler(Keep())
    logging.getLogger("services.probe").setLevel(logging.INFO)
    endpoint, root = f"tcp/127.0.0.1:{free_port()}", unique_root()
    router = subprocess.Popen([sys.executable, "-c", ROUTER, endpoint, root],
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    stop = threading.Event()
    thread = None
    with pytest.MonkeyPatch.context() as monkeypatch:
        try:
            assert router.stdout is not None and router.stdout.readline().strip() == "up"
            rig = Rig(backend, monkeypatch)
            params = service.ProbeServiceParams(driver=backend, block=block)
            silence = getattr(params, "router_silence_s", None)
            driver_params = from_mapping(DRIVERS[backend].params, rig.section, backend)
            bus = BusConfig(mode="client", connect=(endpoint,), root=root)
            thread = threading.Thread(target=service.main,
                                      args=(params, driver_params, bus, "probe", stop))  # fmt: skip
            thread.start()
            # The driver arms the laser before the service's session opens: wait for both.
            end = time.monotonic() + DEADLINE_S
            linked = lambda: any("publishing on" in ln for ln in lines)  # noqa: E731
            while not (rig.laser_on and linked()) and time.monotonic() < end:
                time.sleep(0.005)
            if not (rig.laser_on and linked()):
                raise RuntimeError(f"{backend}: the laser never came on, or no session")
            time.sleep(0.5)  # publishing for a while, as in service
            router.send_signal(signal.SIGKILL if event == "killed" else signal.SIGSTOP)
            at = time.monotonic()
            while rig.laser_on and time.monotonic() < at + DEADLINE_S:
                time.sleep(0.005)
            off_s = time.monotonic() - at if not rig.laser_on else None
            reason = next((name for text, name in REASONS if any(text in ln for ln in lines)),
                          "none logged")  # fmt: skip
            return {"off_s": off_s, "reason": reason, "router_silence_s": silence}
        finally:
            stop.set()
            if thread is not None:
                thread.join(15.0)
            router.send_signal(signal.SIGCONT)
            router.kill()
            router.wait(10.0)


def one_run(tree: Path, backend: str, event: str, block: bool) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree.resolve())}
    done = subprocess.run([sys.executable, "-P", str(Path(__file__).resolve()), "--child",
                           backend, event, str(int(block))], cwd=tree, env=env,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    if done.returncode != 0:
        raise RuntimeError(f"{tree} {backend} {event}: exit {done.returncode}: "
                           f"{done.stderr[-2000:]}")  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        print(json.dumps(child(sys.argv[2], sys.argv[3], sys.argv[4] == "1")), flush=True)
        return 0
    sys.path.insert(0, str(REPO))
    from services.bench.report import (
        Report,
        default_report_path,
        source_commit,
        tree_arguments,
        tree_commit,
    )

    args = tree_arguments(__doc__.split("\n\n")[0], REPO, 3, "runs per tree and configuration",
                          "services/probe/service.py")  # fmt: skip
    report_path = args.report or default_report_path("laser-off", REPO / "benchmarks" / "reports")
    source_commit()  # pin the code this run measures
    rows = []
    configs = [(b, e, blk) for b in BACKENDS for e in EVENTS for blk in (True, False)]
    for repeat in range(args.repeats):
        for backend, event, block in configs:
            for tree in args.trees:
                run = one_run(tree, backend, event, block)
                rows.append({"tree": str(tree), "commit": tree_commit(tree), "repeat": repeat,
                             "backend": backend, "event": event, "block": block, **run})  # fmt: skip
                off = "still on" if run["off_s"] is None else f"{run['off_s']:.2f} s"
                print(f"laser_off: {tree} {backend} {event} block={block}: {off} "
                      f"({run['reason']})", file=sys.stderr, flush=True)  # fmt: skip
    raw = report_path.with_suffix(".jsonl")
    raw.parent.mkdir(parents=True, exist_ok=True)
    raw.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")

    command = shlex.join([".venv/bin/python", "benchmarks/laser_off.py", *sys.argv[1:]])
    report = Report("Laser off when the probe's router dies or goes silent", command)
    report.add("Setup", [
        "The probe service in a thread, a USB backend through the vendor's code behind the test "
        "suite's fakes (integration 5 ms, 4 readings per scan, consumer_timeout_s 0.5), a client "
        "of a Zenoh router in its own process, default lease (10 s). Once the laser is on and "
        "0.5 s of scans went out, the router is killed (SIGKILL: the link drops at once) or "
        "frozen (SIGSTOP: the link stays open, silent). Time from then to the laser reading "
        f"off, up to {DEADLINE_S:.0f} s. `block`: the service's publish setting.",
        f"Runs per tree and configuration: {args.repeats}; trees alternate run by run; "
        "medians (min-max).",
    ])  # fmt: skip
    table = ["| tree | backend | event | block | laser off after [s] | reasons logged |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for tree in args.trees:
        commit = tree_commit(tree)
        for backend, event, block in configs:
            mine = [r for r in rows if r["tree"] == str(tree) and r["backend"] == backend
                    and r["event"] == event and r["block"] == block]  # fmt: skip
            offs = [r["off_s"] for r in mine if r["off_s"] is not None]
            still = len(mine) - len(offs)
            cell = "-" if not offs else (f"{statistics.median(offs):.2f} "
                                         f"({min(offs):.2f}-{max(offs):.2f})")  # fmt: skip
            if still:
                cell += f"; {still} still on after {DEADLINE_S:.0f} s"
            reasons = ", ".join(sorted({r["reason"] for r in mine}))
            table.append(f"| {tree} ({commit}) | {backend} | {event} | {block} | {cell} | "
                         f"{reasons} |")  # fmt: skip
    report.add("Results", table)
    report.add("Raw", [f"One JSON line per run: `{raw.name}` beside this report."])
    print(report.write(report_path))
    return 0


if __name__ == "__main__":
    sys.exit(main())
