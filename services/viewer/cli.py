"""Run the viewer service: log the map, particles, poses, paths and spectra to rerun.

Subscribes loc/pose, loc/particles, loc/diagnostics, sim/truth and probe/scan (latest only).
Writes an .rrd file (--rrd PATH; open it with `rerun PATH`) and/or serves live (--serve: a
gRPC server on grpc_port and the web viewer on http://localhost:<web_port>). Declares the
health token @health/NAME when ready; SIGINT or SIGTERM finishes the file and exits 0.

Config file (YAML; unknown keys are errors; relative paths are from the working directory):

  bus:
    mode: client
    connect: [tcp/127.0.0.1:7447]
    root: rsl/robot
  viewer:
    map: maps/hotel         # material map folder (required)
    rrd: out/run.rrd        # or null; --rrd overrides
    serve: false            # --serve overrides
    bind_ip: 127.0.0.1
    grpc_port: 9876
    web_port: 9090
    open_browser: false
    application_id: raspectloc
    max_particles: 2000     # drawn at most (subsampled)
    max_path_points: 20000
    truth_rate_hz: 10.0
    max_range: 12.0         # ray cast from the estimate for the map's spectrum [m]
"""

from __future__ import annotations

import argparse
import signal
import threading
from dataclasses import replace
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, type=Path, help="YAML config (see above)")
    parser.add_argument("--root", help="key root, overrides bus.root (e.g. rsl/turtle1)")
    parser.add_argument("--connect", help="endpoint to connect to, overrides bus.connect")
    parser.add_argument("--name", default="viewer", help="service name for the health token")
    parser.add_argument("--rrd", type=Path, help="write the recording to this .rrd file")
    parser.add_argument("--serve", action="store_true", help="serve live (gRPC + web viewer)")


def load_config(path: Path, args: argparse.Namespace):
    """(BusConfig, ViewerParams) from ``path`` with the command line's overrides."""
    from raspectloc_common.bus import BusConfig
    from raspectloc_common.config import from_mapping, load_yaml
    from raspectloc_common.errors import ConfigError
    from services.viewer.service import ViewerParams

    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping with sections 'bus' and 'viewer'")
    unknown = sorted(set(data) - {"bus", "viewer"})
    if unknown:
        raise ConfigError(f"{path}: unknown section {unknown[0]!r} (known: bus, viewer)")
    bus = from_mapping(BusConfig, data.get("bus"), f"{path}: bus")
    params = from_mapping(ViewerParams, data.get("viewer"), f"{path}: viewer")
    try:
        if args.root is not None:
            bus = replace(bus, root=args.root)
        if args.connect is not None:
            bus = replace(bus, connect=(args.connect,))
    except ConfigError as err:
        raise ConfigError(f"{path}: bus (command line): {err}") from err
    if args.rrd is not None:
        params = replace(params, rrd=str(args.rrd))
    if args.serve:
        params = replace(params, serve=True)
    if not params.rrd and not params.serve:
        raise ConfigError(f"{path}: viewer: nothing to do: give --rrd PATH and/or --serve")
    return bus, params


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in _SIGNALS}
    try:
        from raspectloc_common.keys import validate_chunk
        from services.viewer.service import run_viewer

        name = validate_chunk(args.name, "--name")
        bus, params = load_config(args.config, args)
        if params.rrd:
            Path(params.rrd).parent.mkdir(parents=True, exist_ok=True)
        if not stop.is_set():
            run_viewer(bus, params, stop, name=name)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


_SIGNALS = (signal.SIGINT, signal.SIGTERM)
