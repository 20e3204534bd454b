"""The restart window and backoff of ``restarts.RestartBudget`` (pure logic, no processes)."""

from __future__ import annotations

import math

import pytest

from services.supervisor.deployment import RestartSpec
from services.supervisor.restarts import RestartBudget


def budget(**kw) -> RestartBudget:
    return RestartBudget(RestartSpec(**{"backoff_s": 1.0, "backoff_max_s": 100.0, **kw}))


def test_a_service_crashing_once_an_hour_is_restarted_forever() -> None:
    b = budget(burst=5, interval_s=60.0)
    for hour in range(1, 200):
        verdict = b.failure(hour * 3600.0)
        assert verdict.delay_s is not None and verdict.in_window == 1


def test_more_than_burst_restarts_within_the_interval_give_up() -> None:
    b = budget(burst=3, interval_s=10.0)
    assert [b.failure(t).in_window for t in (0.0, 1.0, 2.0)] == [1, 2, 3]
    refused = b.failure(9.9)  # 3 restarts within the last 10 s already
    assert refused.delay_s is None and refused.in_window == 3
    # The window slides: at t = 10 the restart of t = 0 has left it (>= interval_s old).
    assert b.failure(10.0).in_window == 3
    assert b.failure(10.5).delay_s is None
    assert b.in_window(11.5) == 2 and b.in_window(100.0) == 0


def test_limit_alone_counts_over_the_whole_run() -> None:
    b = budget(burst=2)  # what `limit: 2` maps to: interval_s = inf
    assert math.isinf(b.spec.interval_s) and b.spec.limit == 2
    assert b.failure(0.0).delay_s is not None
    assert b.failure(1e9).delay_s is not None
    assert b.failure(2e9).delay_s is None
    assert b.describe() == "limit 2"
    assert budget(burst=5, interval_s=60).describe() == "burst 5 per 60 s"


def test_zero_burst_never_restarts() -> None:
    assert budget(burst=0, interval_s=1.0).failure(0.0).delay_s is None


def test_backoff_doubles_up_to_the_cap_and_resets_after_a_healthy_run() -> None:
    b = budget(burst=100, interval_s=1e6, backoff_s=0.5, backoff_max_s=3.0, reset_after_s=30.0)
    delays = [b.failure(t, healthy_for_s=1.0).delay_s for t in range(6)]
    assert delays == [0.5, 1.0, 2.0, 3.0, 3.0, 3.0]
    assert b.failure(10.0, healthy_for_s=29.9).delay_s == 3.0  # not healthy long enough
    assert b.failure(50.0, healthy_for_s=30.0).delay_s == 0.5  # healthy for a while: reset
    assert b.failure(51.0, healthy_for_s=0.5).delay_s == 1.0


@pytest.mark.parametrize("burst", [1, 4])
def test_the_window_holds_at_most_burst_entries(burst: int) -> None:
    b = budget(burst=burst, interval_s=5.0)
    granted = [b.failure(t * 0.1).delay_s is not None for t in range(100)]
    # 0 .. 9.9 s: the first `burst` at once, then one each time the oldest leaves the window.
    assert sum(granted) == 2 * burst
    assert len(b._times) == burst
