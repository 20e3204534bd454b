"""Restart budget of one service: restarts counted over a sliding window, and the backoff.

As systemd's StartLimitBurst / StartLimitIntervalSec: a failure is restarted while fewer than
``burst`` restarts happened within the last ``interval_s``; otherwise the supervisor gives up. A
service that crashes once an hour with ``{burst: 5, interval_s: 60}`` is restarted forever; the
older ``limit: N`` alone is ``burst: N`` over an infinite window (N restarts per run). The wait
before a restart doubles from ``backoff_s`` up to ``backoff_max_s`` with each failure in a row;
a run that stayed healthy (ready) ``reset_after_s`` starts the doubling again. Pure logic, no
clock of its own: the caller passes ``now`` (monotonic seconds).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from services.supervisor.deployment import RestartSpec


@dataclass(frozen=True)
class Verdict:
    """What to do after a failure: restart after ``delay_s`` or give up (``delay_s`` None)."""

    delay_s: float | None
    in_window: int
    """Restarts within the window, this one included when it is granted."""


class RestartBudget:
    """The restarts granted to one service within ``spec.interval_s`` and its backoff streak."""

    def __init__(self, spec: RestartSpec) -> None:
        self.spec = spec
        self._times: deque[float] = deque()  # at most spec.burst entries
        self._streak = 0

    def in_window(self, now: float) -> int:
        """Restarts granted within the last ``interval_s`` before ``now``."""
        while self._times and now - self._times[0] >= self.spec.interval_s:
            self._times.popleft()
        return len(self._times)

    def failure(self, now: float, healthy_for_s: float = 0.0) -> Verdict:
        """A failure at ``now`` after ``healthy_for_s`` seconds ready: restart or give up."""
        if healthy_for_s >= self.spec.reset_after_s:
            self._streak = 0
        count = self.in_window(now)
        if count >= self.spec.burst:
            return Verdict(None, count)
        self._times.append(now)
        self._streak += 1
        delay = min(self.spec.backoff_s * 2 ** (self._streak - 1), self.spec.backoff_max_s)
        return Verdict(delay, count + 1)

    def describe(self) -> str:
        """'limit 3' (whole run) or 'burst 5 per 60 s'."""
        spec = self.spec
        if spec.interval_s == float("inf"):
            return f"limit {spec.burst}"
        return f"burst {spec.burst} per {spec.interval_s:g} s"
