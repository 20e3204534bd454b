"""The supervisor's run loop: router session, start in dependency order, health, restarts, stop.

One thread (the caller's) owns every child; the Zenoh health watch only records which tokens
are up and wakes the loop. Each service moves through the states::

    pending -> starting -> ready            (token seen within health_timeout_s)
    starting/ready -> backoff -> starting   (died, hung or never became healthy; restarts left)
    ... -> done                             (exited 0 and not restarted)
    ... -> given_up                         (restart budget used up, policy never, or exit 2)
    ready -> pending -> starting            (a dependency restarts; on_dependency_restart: restart)

A dependant starts once everything in its ``after`` list is ready (or done). Giving up on a
service, a signal (``request_stop``) or the end of an ``exit_with`` service stops everything,
stage by stage (``Deployment.stop_stages``: sources, then the localiser, the viewer, the
recorder last, ``DRAIN_GRACE_S`` after the others exited); within a stage every service gets
SIGINT at once and its own ``stop_timeout_s`` before SIGTERM, then SIGKILL.

Restarts are counted over a sliding window (``restarts.RestartBudget``). When a service fails
and is restarted, its dependants (``after``, on this host) act on ``on_dependency_restart``:
``restart`` ones are stopped and started again once it is ready (not counted against their
own budget), ``notify`` ones get a log line and a JSON message on ``<root>/@supervisor/<name>``
(``{"event": "dependency_restarting" | "dependency_ready", "service", "dependency",
"dependency_restarts", "time_ns"}``); no service acts on it by itself today.

Timing (measured in tests/services/test_process_faults.py): a killed child is noticed within
one ``TICK_S`` and restarted after its backoff (0.5 s by default); a frozen child (SIGSTOP, a
hung host) loses its token when its Zenoh link lease (``CHILD_LEASE_MS``, which the
supervisor gives every child) runs out, and is then SIGKILLed at once: a hung process would
not act on SIGINT. Each child gets ``RASPECTLOC_RESTART`` = how often it has been restarted
(0 at the first start), so a restarted service can keep what its crashed run wrote.
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from raspectloc_common import keys
from raspectloc_common.bus import Bus, RawPublisher, open_session
from services.supervisor.deployment import Deployment, ServiceSpec
from services.supervisor.process import ChildProcess, LineSink, describe_status
from services.supervisor.restarts import RestartBudget

log = logging.getLogger(__name__)

HUNG_GRACE_S = 0.5
"""A ready service whose token stays gone this long while its process runs is hung [s]."""
TOKEN_GONE_WAIT_S = 3.0
"""Before a restart, wait up to this long for the old token to vanish [s]."""
TICK_S = 0.05
"""Longest sleep of the loop between checks [s]."""
CHILD_LEASE_MS = 3000
"""Zenoh link lease of the children's sessions [ms] (Zenoh's default is 10 s): the router drops
a frozen child's session, and so its health token, after this long without a keep-alive.
Keep-alives go out four times per lease from Zenoh's own threads, so a busy Python program
(GIL held) still renews it; only a stopped or starved process lets it lapse."""
DRAIN_GRACE_S = 0.3
"""At a stop, the recorder's stage waits this long after the earlier stages exited, so what they
published last (still in the routers' queues) reaches it [s]."""
EXIT_BAD_INPUT = 2


@dataclass
class _Slot:
    spec: ServiceSpec
    state: str = "pending"
    child: ChildProcess | None = None
    restarts: int = 0
    """Starts after the first (RASPECTLOC_RESTART), dependency restarts included."""
    deadline: float = 0.0
    lost_since: float | None = None
    ready_at: float | None = None
    held_for: str | None = None
    """Dependency whose restart stopped this service (on_dependency_restart: restart)."""

    def __post_init__(self) -> None:
        self.budget = RestartBudget(self.spec.restart)


class Supervisor:
    """Runs the services of ``deployment`` on ``host`` (None: the file has no hosts)."""

    def __init__(
        self, deployment: Deployment, host: str | None, run_dir: Path, sink: LineSink
    ) -> None:
        self.deployment, self.host, self.run_dir, self.sink = deployment, host, run_dir, sink
        self.slots = {s.name: _Slot(s) for s in deployment.on_host(host)}
        self._alive: dict[str, bool] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop_reason: str | None = None
        self._status = 0
        self._bus: Bus | None = None
        self._event_pubs: dict[str, RawPublisher] = {}
        sink.width([*self.slots, "supervisor"])
        self._placeholders = {
            "{run_dir}": str(run_dir),
            "{deployment_file}": str(deployment.path.resolve()),
        }
        self._env = {
            **os.environ,
            "RASPECTLOC_DEPLOYMENT": str(deployment.path.resolve()),
            "RASPECTLOC_RUN_DIR": str(run_dir),
        }

    # ------------------------------------------------------------------ public

    def request_stop(self, reason: str) -> None:
        """Ask the loop to stop everything (safe from a signal handler or another thread)."""
        if self._stop_reason is None:
            self._stop_reason = reason
        self._wake.set()

    def run(self) -> int:
        """Open the router, run until stopped, stop all children. 0 = clean stop, 1 = gave up."""
        # A missing TLS key is named here, not left to a long Zenoh error from the router.
        self.deployment.check_files(self.host)
        (self.run_dir / "config").mkdir(parents=True, exist_ok=True)
        with open_session(self.deployment.routers[self.host]) as bus:
            self._bus = bus
            # One watch per key root: a fleet's services may each use their robot's (robot:).
            watches = [bus.watch_health(self._on_health, r) for r in self.deployment.roots]
            try:
                self._loop()
            finally:
                self._stop_all()
                for watch in watches:
                    watch.close()
        self.say(f"stopped ({self._stop_reason}); exit {self._status}")
        return self._status

    def say(self, message: str) -> None:
        self.sink.write("supervisor", message)

    # ------------------------------------------------------------------ health

    def _on_health(self, service: str, up: bool) -> None:
        with self._lock:
            self._alive[service] = up
        self._wake.set()

    def alive(self, service: str) -> bool:
        with self._lock:
            return self._alive.get(service, False)

    # ------------------------------------------------------------------ loop

    def _loop(self) -> None:
        while self._stop_reason is None:
            self._wake.clear()
            for slot in self.slots.values():
                if self._stop_reason is not None:
                    break
                self._step(slot, time.monotonic())
            self._wake.wait(TICK_S)

    def _step(self, slot: _Slot, now: float) -> None:
        name = slot.spec.name
        if slot.state == "pending" and all(self._dep_ready(d) for d in slot.spec.after):
            if slot.held_for is None or not self.alive(name) or now >= slot.deadline:
                self._start(slot, now)
        elif slot.state == "backoff" and now >= slot.deadline:
            if not self.alive(name) or now >= slot.deadline + TOKEN_GONE_WAIT_S:
                self._start(slot, now)
        elif slot.state in ("starting", "ready"):
            status = slot.child.poll()
            if status is not None:
                self._ended(slot, status, now)
            elif slot.state == "starting":
                if self.alive(name):
                    slot.state, slot.lost_since, slot.ready_at = "ready", None, now
                    self.say(f"{name} ready ({now - slot.child.started_at:.1f} s)")
                    if slot.restarts:
                        self._tell_dependants(slot, "dependency_ready")
                elif now >= slot.deadline:
                    self._kill_and_fail(slot, f"no health token after "
                                        f"{slot.spec.health_timeout_s:g} s", now)  # fmt: skip
            elif self.alive(name):
                slot.lost_since = None
            elif slot.lost_since is None:
                slot.lost_since = now
            elif now - slot.lost_since >= HUNG_GRACE_S:
                why = "health token lost while the process runs (hung)"
                self._kill_and_fail(slot, why, now, first=signal.SIGKILL)

    def _dep_ready(self, dep: str) -> bool:
        slot = self.slots.get(dep)
        if slot is None:  # on another host, or skipped: its token decides
            return dep in self.deployment.skipped or self.alive(dep)
        return slot.state in ("ready", "done")

    def _start(self, slot: _Slot, now: float) -> None:
        spec = slot.spec
        because = ""
        if slot.held_for is not None:
            slot.restarts += 1
            because, slot.held_for = f" after dependency {slot.held_for} restarted", None
        cfg = self.run_dir / "config" / f"{spec.name}.yaml"
        section = substitute(spec.config, self._placeholders)
        bus = self.deployment.client_bus(self.host, spec.name)
        bus["options"] = {**bus.get("options", {}), "transport/link/tx/lease": CHILD_LEASE_MS}
        text = yaml.safe_dump({"bus": bus, spec.kind: section}, sort_keys=False)
        cfg.write_text(text, encoding="utf-8")
        child = ChildProcess(
            spec.name, command_for(spec, cfg), self.sink, self.deployment.workdir,
            log_file=self.run_dir / f"{spec.name}.log",
            env={**self._env, "RASPECTLOC_RESTART": str(slot.restarts)},
        )  # fmt: skip
        try:
            child.run()
        except OSError as err:
            slot.state = "given_up"
            self._give_up(slot, f"cannot start {child.argv[0]!r}: {err}")
            return
        slot.child, slot.state = child, "starting"
        slot.deadline, slot.lost_since, slot.ready_at = now + spec.health_timeout_s, None, None
        what = "restarted" if slot.restarts else "started"
        self.say(f"{spec.name} {what} (pid {child.pid}){because}")

    def _kill_and_fail(self, slot: _Slot, why: str, now: float, first: int = signal.SIGINT) -> None:
        how = "killing" if first == signal.SIGKILL else "stopping"
        self.say(f"{slot.spec.name}: {why}: {how} it")
        status = slot.child.stop(slot.spec.stop_timeout_s, first=first)
        self._failed(slot, f"{why}; {describe_status(status)}", status, now)

    def _ended(self, slot: _Slot, status: int, now: float) -> None:
        spec = slot.spec
        slot.child.stop(0.1)  # reap the group and the output threads
        if status == 0:
            if spec.exit_with:
                slot.state = "done"
                self.say(f"{spec.name} ended (exit 0), stopping the deployment (exit_with)")
                self.request_stop(f"{spec.name} ended")
                return
            if spec.restart.policy != "always":
                slot.state = "done"
                self.say(f"{spec.name} finished (exit 0)")
                return
        self._failed(slot, f"ended: {describe_status(status)}", status, now)

    def _failed(self, slot: _Slot, why: str, status: int | None, now: float) -> None:
        spec = slot.spec
        if status == EXIT_BAD_INPUT:
            return self._give_up(slot, f"{why} (bad input: restarting cannot help)")
        if spec.restart.policy == "never":
            return self._give_up(slot, f"{why} (restart policy never)")
        healthy_for = 0.0 if slot.ready_at is None else now - slot.ready_at
        verdict = slot.budget.failure(now, healthy_for)
        window = "" if math.isinf(spec.restart.interval_s) else (
            f" within {spec.restart.interval_s:g} s")  # fmt: skip
        if verdict.delay_s is None:
            return self._give_up(slot, f"{why}; gave up after {verdict.in_window} restart(s)"
                                 f"{window} ({slot.budget.describe()})")  # fmt: skip
        slot.restarts += 1
        slot.state, slot.deadline = "backoff", now + verdict.delay_s
        self.say(f"{spec.name} {why}; restart {verdict.in_window}/{spec.restart.burst}{window} "
                 f"in {verdict.delay_s:.2g} s")  # fmt: skip
        self._dependency_restarting(slot)

    def _dependency_restarting(self, dep: _Slot) -> None:
        """``dep`` failed and will be restarted: stop its ``restart`` dependants, tell the
        ``notify`` ones (recursively: a stopped dependant's dependants follow)."""
        self._tell_dependants(dep, "dependency_restarting")
        for slot in self._dependants(dep, "restart"):
            if slot.state not in ("starting", "ready"):
                continue  # not started yet, in its own backoff, or finished
            name = slot.spec.name
            self.say(f"{name}: dependency {dep.spec.name} is restarting: stopping {name} until "
                     "it is ready again (on_dependency_restart: restart)")  # fmt: skip
            status = slot.child.stop(slot.spec.stop_timeout_s)
            self.say(f"{name} stopped ({describe_status(status)})")
            slot.state, slot.held_for = "pending", dep.spec.name
            slot.deadline = time.monotonic() + TOKEN_GONE_WAIT_S  # for its old token to go
            self._dependency_restarting(slot)

    def _dependants(self, dep: _Slot, mode: str) -> list[_Slot]:
        return [
            s for s in self.slots.values()
            if dep.spec.name in s.spec.after and s.spec.on_dependency_restart == mode
        ]  # fmt: skip

    def _tell_dependants(self, dep: _Slot, event: str) -> None:
        """Log ``event`` for each ``notify`` dependant of ``dep`` and publish it on its key."""
        for slot in self._dependants(dep, "notify"):
            if slot.child is None or slot.child.poll() is not None:
                continue
            name = slot.spec.name
            what = "is restarting" if event == "dependency_restarting" else "is ready again"
            self.say(f"{name}: dependency {dep.spec.name} {what} (notified on "
                     f"{keys.SUPERVISOR}/{name})")  # fmt: skip
            self._publish_event(name, {
                "event": event, "service": name, "dependency": dep.spec.name,
                "dependency_restarts": dep.restarts, "time_ns": time.time_ns(),
            })  # fmt: skip

    def _publish_event(self, service: str, body: dict[str, Any]) -> None:
        if self._bus is None:
            return
        pub = self._event_pubs.get(service)
        if pub is None:
            key = f"{keys.SUPERVISOR}/{service}"
            pub = self._event_pubs[service] = self._bus.raw_publisher(
                key, "application/json", block=False
            )
        pub.put(json.dumps(body).encode())

    def _give_up(self, slot: _Slot, why: str) -> None:
        slot.state = "given_up"
        self.say(f"{slot.spec.name} {why}: stopping the deployment")
        self._status = 1
        self.request_stop(f"gave up on {slot.spec.name}")

    def _stop_all(self) -> None:
        """Stop the running children stage by stage (``Deployment.stop_stages``)."""
        stopped_some = False
        for stage in self.deployment.stop_stages(self.host):
            running = [self.slots[s.name] for s in stage if s.name in self.slots]
            running = [s for s in running if s.child and s.child.poll() is None]
            if not running:
                continue
            if stopped_some and any(s.spec.kind == "recorder" for s in running):
                time.sleep(DRAIN_GRACE_S)  # the last messages of the others reach it
            self._stop_stage(running)
            stopped_some = True
        for slot in self.slots.values():  # exited ones: reap leftovers of their groups
            if slot.child is not None:
                slot.child.stop(0.1)

    def _stop_stage(self, running: list[_Slot]) -> None:
        """SIGINT all of ``running`` at once; each escalates after its own stop_timeout_s."""
        for slot in running:
            slot.child.send(signal.SIGINT)  # to the whole group

        def stop(slot: _Slot) -> None:
            status = slot.child.stop(slot.spec.stop_timeout_s, first=None)
            self.say(f"{slot.spec.name} stopped ({describe_status(status)})")

        threads = [threading.Thread(target=stop, args=(s,), name=f"stop-{s.spec.name}")
                   for s in running]  # fmt: skip
        for t in threads:
            t.start()
        for t in threads:
            t.join()


def command_for(spec: ServiceSpec, config_file: Path) -> list[str]:
    """The argv that starts ``spec``: its ``command`` override or ``python -P -m services.cli``.

    ``-P``: the service runs in the deployment's workdir, which must not shadow the installed
    package (a folder there named ``services`` would otherwise be imported instead).
    """
    if spec.command is not None:
        base = [sys.executable if part == "{python}" else part for part in spec.command]
    else:
        base = [sys.executable, "-P", "-m", "services.cli", spec.kind]
    return [*base, "--config", str(config_file), "--name", spec.name]


def substitute(value: Any, table: dict[str, str]) -> Any:
    """``value`` with each key of ``table`` replaced in every string inside it (recursively)."""
    if isinstance(value, str):
        for key, text in table.items():
            value = value.replace(key, text)
        return value
    if isinstance(value, dict):
        return {k: substitute(v, table) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [substitute(v, table) for v in value]
    return value
