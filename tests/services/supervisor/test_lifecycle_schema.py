"""The lifecycle fields of a deployment (restart window, on_dependency_restart, stop order):
defaults, the older ``limit``, errors naming file, line and key, and the stop stages of every
shipped deployment."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from services.supervisor import deployment as dep_mod
from services.supervisor.deployment import load_deployment
from tests.services.supervisor.test_deployment import GOOD, REPO, assert_refused_at, write


@pytest.fixture(autouse=True)
def _all_kinds_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(dep_mod, "installed", lambda kind: True)


def test_defaults_keep_the_old_behaviour(tmp_path: Path) -> None:
    b = load_deployment(write(tmp_path, GOOD)).services["b"]
    assert (b.restart.burst, b.restart.limit) == (3, 3) and math.isinf(b.restart.interval_s)
    assert b.restart.reset_after_s == 60.0
    assert b.on_dependency_restart == "ignore" and b.stop_after == ()


def test_window_and_the_older_limit(tmp_path: Path) -> None:
    text = GOOD + "    restart: {burst: 5, interval_s: 60, reset_after_s: 10}\n"
    r = load_deployment(write(tmp_path, text)).services["b"].restart
    assert (r.burst, r.interval_s, r.reset_after_s) == (5, 60.0, 10.0)
    r = load_deployment(write(tmp_path, GOOD + "    restart: {limit: 2}\n", "old.yaml"))
    assert r.services["b"].restart.burst == 2 and math.isinf(r.services["b"].restart.interval_s)


def test_dependency_reaction_and_stop_after(tmp_path: Path) -> None:
    text = GOOD + "    on_dependency_restart: restart\n    stop_after: [a]\n"
    dep = load_deployment(write(tmp_path, text))
    assert dep.services["b"].on_dependency_restart == "restart"
    # a localiser (stage 1) and b, a viewer (stage 2) that must wait for a anyway
    assert [[s.name for s in st] for st in dep.stop_stages(None)] == [["a"], ["b"]]
    flipped = GOOD.replace("  a:\n    kind: localiser\n", "  a:\n    kind: localiser\n"
                           "    stop_after: [b]\n")  # fmt: skip
    dep = load_deployment(write(tmp_path, flipped, "flipped.yaml"))
    assert [[s.name for s in st] for st in dep.stop_stages(None)] == [["b"], ["a"]]


BAD = {
    "burst and limit": (GOOD + "    restart: {burst: 2, limit: 2}\n", 11,
                        r"restart\.limit: give 'burst' or its older name 'limit', not both"),
    "negative burst": (GOOD + "    restart: {burst: -1}\n", 11,
                       r"restart\.burst: expected an integer >= 0"),
    "zero interval": (GOOD + "    restart: {interval_s: 0}\n", 11,
                      r"restart\.interval_s: expected a number > 0 \[s\], got 0"),
    "text interval": (GOOD + "    restart: {interval_s: soon}\n", 11,
                      r"restart\.interval_s: expected a number, got 'soon'"),
    "bad reaction": (GOOD + "    on_dependency_restart: reboot\n", 11,
                     r"on_dependency_restart: 'reboot' is not one of 'ignore', 'notify', 'restart'"),
    "reaction without after": (
        GOOD.replace("  a:\n", "  a:\n    on_dependency_restart: notify\n"), 7,
        r"services\.a\.on_dependency_restart: needs an 'after' list"),
    "unknown stop_after": (GOOD + "    stop_after: [c]\n", 11,
                           r"services\.b\.stop_after\[0\]: no service named 'c'"),
    "stop cycle": (
        GOOD.replace("    kind: localiser\n", "    kind: localiser\n    stop_after: [b]\n")
        + "    stop_after: [a]\n", 8, r"services\.a\.stop_after: stop cycle: a -> b -> a"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_lifecycle_field_names_line_and_key(tmp_path: Path, case: str) -> None:
    assert_refused_at(tmp_path, *BAD[case])


STOP_ORDER = {
    ("sim", None): [["odometry", "probe"], ["localiser"], ["viewer"], ["recorder"]],
    ("split", "base"): [["localiser"], ["viewer"], ["recorder"]],
    ("split", "robot"): [["odometry", "probe"]],
    ("replay", None): [["replay"], ["localiser"], ["viewer"]],
    ("ros2", None): [["odometry", "probe"], ["localiser"], ["recorder"]],
}


@pytest.mark.parametrize(("name", "host"), sorted(STOP_ORDER, key=str))
def test_shipped_deployments_stop_sources_first_and_the_recorder_last(name, host) -> None:
    dep = load_deployment(REPO / "deploy" / f"{name}.yaml")
    stages = [sorted(s.name for s in stage) for stage in dep.stop_stages(host)]
    assert stages == STOP_ORDER[(name, host)]
