"""What every service's command line shares: the bus flags, the config file, the stop signal.

A service config file is YAML with a ``bus:`` section (``BusConfig`` fields) and one section
named after the service. ``--root`` and ``--connect`` override the file's bus settings.
"""

from __future__ import annotations

import argparse
import signal
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from raspectloc_common.bus import BusConfig
from raspectloc_common.config import from_mapping, load_yaml
from raspectloc_common.errors import ConfigError

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
"""The router a service connects to when neither the file nor --connect says (deploy/sim.yaml's)."""


def add_bus_arguments(
    parser: argparse.ArgumentParser, name: str, config_required: bool = True
) -> None:
    """--config, --root, --connect and --name (the health token's service name)."""
    parser.add_argument(
        "--config", required=config_required, type=Path, metavar="FILE",
        help="service config (YAML with 'bus:' and a service section)",
    )  # fmt: skip
    parser.add_argument("--root", help="key root, e.g. rsl/robot (overrides bus.root)")
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; overrides bus.connect)",
    )  # fmt: skip
    parser.add_argument(
        "--name", default=name, help=f"service name for the health token (default {name})"
    )


def load_service_config(args: argparse.Namespace, section: str) -> tuple[BusConfig, dict[str, Any]]:
    """(BusConfig, raw service section) from ``args.config`` (if given) and the bus flags.

    Without a file the bus is a client of ``DEFAULT_CONNECT``. An unknown top-level section or
    a non-mapping is a ConfigError naming the file.
    """
    bus: dict[str, Any] = {"mode": "client", "connect": [DEFAULT_CONNECT]}
    body: dict[str, Any] = {}
    path = args.config
    if path is not None:
        doc = load_yaml(path)
        doc = {} if doc is None else doc
        if not isinstance(doc, Mapping):
            raise ConfigError(f"{path}: expected a mapping with 'bus' and '{section}' sections")
        unknown = sorted(set(doc) - {"bus", section})
        if unknown:
            raise ConfigError(f"{path}: unknown key {unknown[0]!r} (known: bus, {section})")
        file_bus = doc.get("bus") or {}
        if not isinstance(file_bus, Mapping):
            raise ConfigError(f"{path}: bus: expected a mapping, got {type(file_bus).__name__}")
        bus.update(file_bus)
        body = doc.get(section) or {}
    if args.root:
        bus["root"] = args.root
    if args.connect:
        bus["connect"] = list(args.connect)
    where = path if path is not None else "command line"
    return from_mapping(BusConfig, bus, f"{where}: bus"), body


def parse_backend_section(
    section: Mapping[str, Any] | None,
    where: str,
    params_cls: type,
    backends: Mapping[str, Any],
    field: str,
) -> tuple[Any, Any]:
    """A service section whose ``field`` names a backend (a probe driver, an odometry source)
    from ``backends`` (name -> spec with ``.params``), with that backend's settings in a
    sub-section of the same name: (service params, backend params), strictly checked."""
    if not isinstance(section, Mapping | None):
        raise ConfigError(f"{where}: expected a mapping, got {type(section).__name__}")
    data = dict(section or {})
    sub_sections = {name: data.pop(name) for name in backends if name in data}
    params = from_mapping(params_cls, data, where)
    chosen = getattr(params, field)
    for name in sub_sections:
        if name != chosen:
            raise ConfigError(f"{where}.{name}: given, but the {field} is {chosen!r}")
    backend_params = from_mapping(
        backends[chosen].params, sub_sections.get(chosen), f"{where}.{chosen}"
    )
    return params, backend_params


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (call from the main thread)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop
