"""Zenoh key layout: every key expression the services use, as named constants.

All keys live under a root, ``rsl/<robot>`` by default (tests use a unique root each). The
constants below are *suffixes* relative to that root; :func:`join` puts them together::

    join(root_for("turtle1"), PROBE_SCAN)   # -> "rsl/turtle1/probe/scan"

Data (publish/subscribe), with the message type each carries (see ``DATA_TYPES``):

    probe/scan        ProbeScan       one rotation (or one reading) of the Raman probe
    odom              Odometry        wheel/visual odometry, odom frame
    sim/truth         Truth           simulated ground-truth pose, map frame
    sim/clock         Clock           simulation time
    lidar/scan        LidarScan       one planar lidar scan, sensor frame
    loc/pose          PoseEstimate    localiser output, map frame
    loc/particles     ParticleCloud   localiser particles (rate-limited)
    loc/diagnostics   Diagnostics     counters of a service

Services (queryables), with their request and reply types (see ``SERVICE_TYPES``):

    srv/loc/set_pose      SetPoseRequest -> Ack
    srv/loc/global        GlobalLocaliseRequest -> Ack
    srv/loc/status        StatusRequest -> StatusReply
    srv/probe/config      ProbeConfigRequest -> ProbeConfigReply
    srv/map/get           MapRequest -> MapReply (replay --serve-map)
    srv/replay/control    ReplayControlRequest -> ReplayControlReply

Health: one liveliness token per service at ``<root>/@health/<service>``. A chunk starting with
``@`` is never matched by ``*`` or ``**``, so a recorder subscribed to ``<root>/**`` does not
pick health tokens up; :func:`health_pattern` matches them explicitly.

Supervisor events: ``<root>/@supervisor/<service>`` carries JSON messages from ``raspectloc
up`` to a service that declared ``on_dependency_restart: notify`` (services/supervisor/runner.py).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from types import MappingProxyType

from raspectloc_common import messages as m
from raspectloc_common.errors import ConfigError

ROOT_PREFIX = "rsl"
DEFAULT_ROBOT = "robot"

PROBE_SCAN = "probe/scan"
ODOM = "odom"
SIM_TRUTH = "sim/truth"
SIM_CLOCK = "sim/clock"
LIDAR_SCAN = "lidar/scan"
LOC_POSE = "loc/pose"
LOC_PARTICLES = "loc/particles"
LOC_DIAGNOSTICS = "loc/diagnostics"

SRV_LOC_SET_POSE = "srv/loc/set_pose"
SRV_LOC_GLOBAL = "srv/loc/global"
SRV_LOC_STATUS = "srv/loc/status"
SRV_PROBE_CONFIG = "srv/probe/config"
SRV_MAP_GET = "srv/map/get"
SRV_REPLAY_CONTROL = "srv/replay/control"

HEALTH = "@health"
SUPERVISOR = "@supervisor"

DATA_TYPES: Mapping[str, type] = MappingProxyType(
    {
        PROBE_SCAN: m.ProbeScan,
        ODOM: m.Odometry,
        SIM_TRUTH: m.Truth,
        SIM_CLOCK: m.Clock,
        LIDAR_SCAN: m.LidarScan,
        LOC_POSE: m.PoseEstimate,
        LOC_PARTICLES: m.ParticleCloud,
        LOC_DIAGNOSTICS: m.Diagnostics,
    }
)
"""Data key suffix -> message type it carries."""

SERVICE_TYPES: Mapping[str, tuple[type, type]] = MappingProxyType(
    {
        SRV_LOC_SET_POSE: (m.SetPoseRequest, m.Ack),
        SRV_LOC_GLOBAL: (m.GlobalLocaliseRequest, m.Ack),
        SRV_LOC_STATUS: (m.StatusRequest, m.StatusReply),
        SRV_PROBE_CONFIG: (m.ProbeConfigRequest, m.ProbeConfigReply),
        SRV_REPLAY_CONTROL: (m.ReplayControlRequest, m.ReplayControlReply),
        SRV_MAP_GET: (m.MapRequest, m.MapReply),
    }
)
"""Service key suffix -> (request type, reply type). A failed call replies ``ErrorReply``."""

SERVICE_KEYS = (
    SRV_LOC_SET_POSE,
    SRV_LOC_GLOBAL,
    SRV_LOC_STATUS,
    SRV_PROBE_CONFIG,
    SRV_MAP_GET,
    SRV_REPLAY_CONTROL,
)

# A chunk is safe when it holds no key-expression syntax (* $ ? # / and a leading @ are
# special to Zenoh), no whitespace, and nothing a shell or file name would trip over.
_CHUNK = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*")


def validate_chunk(value: str, what: str = "name") -> str:
    """Return ``value`` if it is one key-expression-safe chunk, else raise ``ConfigError``.

    Safe: starts with a letter, digit or ``_``; then letters, digits, ``_``, ``.`` or ``-``.
    """
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise ConfigError(
            f"{what}: {value!r} is not a valid key chunk (expected letters, digits, '_', '.', '-', "
            "not starting with '.' or '-', no '/', '*', '$', '?', '#', '@' or spaces)"
        )
    return value


def validate_root(root: str) -> str:
    """Return the normalised root (no trailing ``/``); raise ``ConfigError`` if unsafe.

    A root is one or more safe chunks separated by ``/``, for example ``rsl/turtle1`` or
    ``test/4f2a``. One trailing ``/`` is accepted and removed.
    """
    if not isinstance(root, str) or not root:
        raise ConfigError(f"root: expected a non-empty key such as 'rsl/robot', got {root!r}")
    norm = root[:-1] if root.endswith("/") else root
    for chunk in norm.split("/"):
        if not isinstance(chunk, str) or not _CHUNK.fullmatch(chunk):
            raise ConfigError(
                f"root: {root!r} has an invalid chunk {chunk!r} (chunks hold letters, digits, "
                "'_', '.', '-', separated by single '/', no wildcards or '@')"
            )
    return norm


def root_for(robot: str = DEFAULT_ROBOT) -> str:
    """The root ``rsl/<robot>`` for robot name ``robot`` (one safe chunk)."""
    return f"{ROOT_PREFIX}/{validate_chunk(robot, 'robot')}"


def join(root: str, suffix: str) -> str:
    """Full key ``<root>/<suffix>``; both parts are validated (the suffix may use wildcards)."""
    root = validate_root(root)
    if not isinstance(suffix, str) or not suffix or suffix.startswith("/") or "//" in suffix:
        raise ConfigError(
            f"key suffix: expected a relative key such as 'probe/scan', got {suffix!r}"
        )
    if suffix.endswith("/"):
        raise ConfigError(f"key suffix: {suffix!r} must not end with '/'")
    return f"{root}/{suffix}"


def health_key(root: str, service: str) -> str:
    """Liveliness token key of ``service``: ``<root>/@health/<service>``."""
    return join(root, f"{HEALTH}/{validate_chunk(service, 'service')}")


def health_pattern(root: str) -> str:
    """Key expression matching every service's health token under ``root``."""
    return join(root, f"{HEALTH}/*")


def service_from_health_key(root: str, key: str) -> str:
    """Inverse of :func:`health_key`: the service name in ``key``; ``ConfigError`` if foreign."""
    prefix = join(root, HEALTH) + "/"
    if not key.startswith(prefix):
        raise ConfigError(f"health key: {key!r} is not under {prefix!r}")
    return validate_chunk(key[len(prefix) :], "service")
