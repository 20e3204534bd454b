"""Key layout: constants, joining, validation, health keys."""

from __future__ import annotations

import pytest

from raspectloc_common import keys
from raspectloc_common import messages as m
from raspectloc_common.errors import ConfigError

ALL_SUFFIXES = (
    keys.PROBE_SCAN,
    keys.ODOM,
    keys.SIM_TRUTH,
    keys.SIM_CLOCK,
    keys.LIDAR_SCAN,
    keys.LOC_POSE,
    keys.LOC_PARTICLES,
    keys.LOC_DIAGNOSTICS,
    *keys.SERVICE_KEYS,
)


def test_layout_matches_design():
    assert keys.join(keys.root_for("turtle1"), keys.PROBE_SCAN) == "rsl/turtle1/probe/scan"
    assert keys.join("rsl/r", keys.SRV_REPLAY_CONTROL) == "rsl/r/srv/replay/control"
    assert keys.health_key("rsl/r", "localiser") == "rsl/r/@health/localiser"
    assert keys.health_pattern("rsl/r") == "rsl/r/@health/*"
    assert set(keys.DATA_TYPES) | set(keys.SERVICE_TYPES) <= set(ALL_SUFFIXES)
    assert len(set(ALL_SUFFIXES)) == len(ALL_SUFFIXES) == 14


def test_type_tables_name_registered_messages():
    registered = set(m.MESSAGE_TYPES.values())
    assert set(keys.DATA_TYPES.values()) <= registered
    for request, reply in keys.SERVICE_TYPES.values():
        assert {request, reply} <= registered
    assert keys.DATA_TYPES[keys.PROBE_SCAN] is m.ProbeScan
    assert keys.DATA_TYPES[keys.LIDAR_SCAN] is m.LidarScan
    assert keys.join("rsl/r", keys.LIDAR_SCAN) == "rsl/r/lidar/scan"


def test_every_full_key_is_a_canonical_zenoh_key():
    zenoh = pytest.importorskip("zenoh")
    root = keys.root_for("r-1.a_b")
    for suffix in ALL_SUFFIXES:
        full = keys.join(root, suffix)
        assert str(zenoh.KeyExpr(full)) == full
    assert str(zenoh.KeyExpr(keys.health_key(root, "probe"))) == f"{root}/@health/probe"


def test_root_normalises_one_trailing_slash():
    assert keys.validate_root("rsl/robot/") == "rsl/robot"
    assert keys.join("test/abc/", "odom") == "test/abc/odom"


@pytest.mark.parametrize(
    "root",
    [
        "",
        "/rsl/r",
        "rsl//r",
        "rsl/*",
        "rsl/**",
        "rsl/$x",
        "rsl/a b",
        "rsl/@h",
        "rsl/r//",
        "rsl/a?b",
        "rsl/a#b",
        "rsl/-x",
    ],
)
def test_bad_root_names_the_value(root):
    with pytest.raises(ConfigError, match="root"):
        keys.validate_root(root)


def test_bad_root_type():
    with pytest.raises(ConfigError, match="root: expected a non-empty key"):
        keys.validate_root(None)  # type: ignore[arg-type]


@pytest.mark.parametrize("robot", ["", "a/b", "*", "@x", "a b", ".hidden", "r$"])
def test_bad_robot_name(robot):
    with pytest.raises(ConfigError, match=r"robot: .* is not a valid key chunk"):
        keys.root_for(robot)


@pytest.mark.parametrize("suffix", ["", "/odom", "a//b", "odom/"])
def test_bad_suffix(suffix):
    with pytest.raises(ConfigError, match="key suffix"):
        keys.join("rsl/r", suffix)


def test_bad_service_name():
    with pytest.raises(ConfigError, match="service: 'a/b'"):
        keys.health_key("rsl/r", "a/b")


def test_service_from_health_key_round_trip_and_foreign_key():
    assert keys.service_from_health_key("rsl/r", keys.health_key("rsl/r", "probe")) == "probe"
    with pytest.raises(ConfigError, match="not under 'rsl/r/@health/'"):
        keys.service_from_health_key("rsl/r", "rsl/other/@health/probe")
