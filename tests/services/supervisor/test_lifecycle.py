"""Lifecycle of `raspectloc up` with stand-in services: the restart window, dependants
restarted or notified when a dependency restarts, and the ordered stop.

Same machinery as test_runner.py (``Up``: fake_service processes on real Zenoh, loopback,
unique root, events with monotonic stamps appended to a file).
"""

from __future__ import annotations

import os
import re
import signal

import pytest

from services.supervisor.runner import DRAIN_GRACE_S


@pytest.mark.reliability
def test_crashes_spread_over_time_are_restarted_beyond_the_burst(up, reliability_figures) -> None:
    # burst 1 per 0.3 s: each crash comes > 0.3 s after the previous restart (a start takes
    # longer than that), so all 3 are restarted; `limit: 1` would give up at the second.
    u = up(
        {
            "flaky": {
                "config": {"crash_starts": 3, "crash_after_s": 0.3},
                "restart": {"burst": 1, "interval_s": 0.3, "backoff_s": 0.05},
            }
        }
    ).start()
    u.wait_for(r"fake flaky start 4", timeout=15)
    u.wait_for(r"flaky ready[\s\S]*flaky ready[\s\S]*flaky ready[\s\S]*flaky ready", 10)
    assert u.output().count("restart 1/1 within 0.3 s") == 3, u.output()
    assert "gave up" not in u.output()
    assert u.stop() == 0, u.output()
    reliability_figures.update(
        injected="a service crashing 0.3 s after each of its first 3 starts",
        restart_policy="burst 1 within 0.3 s (restart: {burst: 1, interval_s: 0.3})",
        crashes=3, restarts=u.output().count("restart 1/1 within 0.3 s"), gave_up=False,
        note="with `limit: 1` (a burst over the whole run) the supervisor gives up at the second",
    )  # fmt: skip
    u.assert_nothing_left()


def test_dependants_are_restarted_or_notified_when_a_dependency_restarts(up) -> None:
    u = up(
        {
            "dep": {"restart": {"backoff_s": 0.1}},  # SIGKILLed below, once all are ready
            "follower": {
                "after": ["dep"],
                "on_dependency_restart": "restart",
                "restart": {"burst": 0},
            },  # a failure of its own would give up
            "listener": {
                "after": ["dep"],
                "on_dependency_restart": "notify",
                "config": {"watch_supervisor": True},
            },
            "bystander": {"after": ["dep"]},
        }  # fmt: skip
    ).start()
    for name in ("follower", "listener", "bystander"):
        u.wait_for(rf"{name} ready", 15)
    os.kill(u.starts("dep")[0][0], signal.SIGKILL)
    u.wait_for(r"follower restarted \(pid \d+\) after dependency dep restarted", 15)
    u.wait_for(r"follower ready[\s\S]*follower ready", 10)
    u.wait_for(r"listener: dependency dep is ready again", 5)
    events = u.event_list()
    ((_, dep_second),) = [(p, t) for n, w, p, t in events if (n, w) == ("dep", "restart1")]
    follower = [(w, t) for n, w, _p, t in events if n == "follower"]
    kinds = [w for w, _t in follower]
    assert kinds == ["start", "stop", "start", "restart1"], follower  # stopped cleanly, once
    assert follower[2][1] > dep_second  # started again after the dependency's restart
    assert len(u.starts("bystander")) == 1 and len(u.starts("listener")) == 1
    notified = [w for n, w, *_ in u.event_list() if n == "listener" and w.startswith("notified")]
    assert notified == ["notified:dependency_restarting", "notified:dependency_ready"], notified
    assert not re.search(r"follower .*restart \d+/", u.output())  # not counted as a failure
    assert u.stop() == 0, u.output()
    u.assert_nothing_left()


def test_stop_goes_sources_then_localiser_then_recorder_after_a_grace(up) -> None:
    u = up(
        {
            "rec": {"kind": "recorder"},
            "loc": {"kind": "localiser", "after": ["rec"]},
            "odo": {"kind": "odometry", "after": ["loc"]},
            "probe": {"kind": "probe", "after": ["loc"]},
            "late": {"after": ["odo"], "stop_after": ["rec"]},  # explicitly after the recorder
        }
    ).start()
    u.wait_for(r"late ready", 15)
    assert u.stop(signal.SIGINT) == 0, u.output()
    stop = {n: t for n, w, _p, t in u.event_list() if w == "stop"}
    assert set(stop) == {"rec", "loc", "odo", "probe", "late"}
    assert max(stop["odo"], stop["probe"]) < stop["loc"] < stop["rec"] < stop["late"]
    assert stop["rec"] - stop["loc"] >= DRAIN_GRACE_S * 1e9 * 0.9
    said = re.findall(r"\[supervisor\] +(\w+) stopped \(exit 0\)", u.output())
    assert said.index("loc") > max(said.index("odo"), said.index("probe"))
    assert said[-2:] == ["rec", "late"]
    u.assert_nothing_left()
