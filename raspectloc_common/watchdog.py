"""The loop watchdog: a service's health token withdrawn while its main loop is stuck.

Built with ``Bus.loop_watchdog`` (raspectloc_common/bus.py); its own module so the bus module
stays about sessions, publishers, subscriptions and queries.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

from raspectloc_common import keys

if TYPE_CHECKING:
    from raspectloc_common.bus import Bus, _Handle

log = logging.getLogger(__name__)


class LoopWatchdog:
    """A service's health token that is withdrawn while the service's main loop is stuck.

    Zenoh renews a liveliness token from its own threads, so a process whose main loop hangs
    (an engine that never returns, a blocking call) would keep its token and look healthy. The
    main loop calls :meth:`tick` on every pass (and inside every wait); a daemon thread checks
    every ``check_s`` and undeclares the token, logging an error, once ``stall_s`` s pass
    without a tick (the supervisor then takes the service for hung and restarts it). A tick
    after that declares the token again. Build it with :meth:`Bus.loop_watchdog`; closing it
    (or the bus) stops and joins the thread and undeclares the token.

    Limit: the thread needs the GIL, so a loop stuck in native code that holds the GIL freezes
    the watchdog too (the token stays); Python code, sleeps and GIL-releasing calls are caught.
    """

    def __init__(self, bus: Bus, service: str, stall_s: float, check_s: float | None) -> None:
        if (
            isinstance(stall_s, bool)
            or not isinstance(stall_s, int | float)
            or not (0 < stall_s < float("inf"))
        ):
            raise ValueError(f"stall_s: expected a finite number > 0, got {stall_s!r}")
        # Checking ten times per stall_s bounds the detection delay at 1.1 stall_s.
        check = min(0.1, stall_s / 10) if check_s is None else check_s
        if not (isinstance(check, int | float) and 0 < check <= stall_s):
            raise ValueError(f"check_s: expected a number in (0, stall_s], got {check_s!r}")
        self.service, self.stall_s, self.check_s = service, float(stall_s), float(check)
        self.key = keys.health_key(bus.root, service)
        self.stalls = 0
        """How often the loop was found stuck (the token withdrawn)."""
        self._bus = bus
        self._last_tick = time.monotonic()
        self._stuck_since: float | None = None
        self._stop = threading.Event()
        self._token: _Handle | None = bus.liveliness_token(service)
        self._thread = threading.Thread(target=self._run, name=f"watchdog-{service}", daemon=True)
        bus._track(self)  # type: ignore[arg-type]  # closed with the bus, like a _Handle
        self._thread.start()

    def tick(self) -> None:
        """The main loop is alive (cheap: one clock read; call it on every pass)."""
        self._last_tick = time.monotonic()

    @property
    def stalled(self) -> bool:
        """True while the token is withdrawn because the loop is stuck."""
        return self._stuck_since is not None

    def _run(self) -> None:
        while not self._stop.wait(self.check_s):
            try:
                self._check(time.monotonic())
            except Exception as err:  # e.g. the bus closing under us: keep watching
                log.debug("watchdog %s: %s", self.service, err)

    def _check(self, now: float) -> None:
        last = self._last_tick
        quiet = now - last
        if self._stuck_since is None and quiet > self.stall_s:
            self._stuck_since = last
            self.stalls += 1
            if self._token is not None:
                self._token.close()
                self._token = None
            log.error("%s: main loop stuck for %.1f s (no tick; limit %g s): health token %s "
                      "withdrawn", self.service, quiet, self.stall_s, self.key)  # fmt: skip
        elif self._stuck_since is not None and quiet <= self.stall_s:
            stuck_for = last - self._stuck_since
            self._token = self._bus.liveliness_token(self.service)
            self._stuck_since = None
            log.warning("%s: main loop ticked again after %.1f s stuck: health token declared "
                        "again", self.service, stuck_for)  # fmt: skip

    def close(self) -> None:
        """Stop and join the thread, undeclare the token (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(max(1.0, 2 * self.check_s))
        self._bus._forget(self)  # type: ignore[arg-type]
        token, self._token = self._token, None
        if token is not None:
            token.close()
