"""Replay an MCAP recording onto the bus (``raspectloc replay``; also the ``replay`` kind).

Republishes every recorded payload, byte for byte, with the recorded spacing scaled by 1/rate
(--rate 0: as fast as possible). A truncated recording plays up to the damage (a warning says
how many messages were recovered). Pause, resume and step through srv/replay/control.

Examples:
  raspectloc replay run.mcap --connect tcp/127.0.0.1:7447 --root rsl/turtle1 --rate 2
  raspectloc replay run.mcap --keys odom probe/scan --remap sim/truth=truth --clock --loop
  raspectloc replay run.mcap --keys odom probe/scan --serve-map   (a localiser with
        map_source: service gets the recording's own map from it)
  raspectloc replay --config replay.yaml --name replay      (as the supervisor runs it)
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

from raspectloc_common.config import from_mapping
from raspectloc_common.errors import ConfigError
from services._service_cli import add_bus_arguments, load_service_config, stop_on_signals
from services.replay.service import ReplayParams, run_replay

_FLAGS = {
    "rate": "rate",
    "loop": "loop",
    "start_offset": "start_offset_s",
    "keys": "keys",
    "remap": "remap",
    "clock": "clock",
    "paused": "paused",
    "hold": "hold",
    "wait_subscribers": "wait_subscribers_s",
    "serve_map": "serve_map",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", nargs="?", help="recording IN.mcap")
    add_bus_arguments(parser, "replay", config_required=False)
    parser.add_argument("--rate", type=float, help="speed factor (1; 0 = as fast as possible)")
    parser.add_argument("--loop", action="store_true", default=None, help="repeat until stopped")
    parser.add_argument("--start-offset", type=float, metavar="S", help="skip the first S s")
    parser.add_argument("--keys", nargs="+", metavar="EXPR", help="replay only these keys")
    parser.add_argument("--remap", nargs="+", metavar="OLD=NEW", help="rename key prefixes")
    parser.add_argument("--clock", action="store_true", default=None, help="publish sim/clock")
    parser.add_argument("--paused", action="store_true", default=None, help="start paused")
    parser.add_argument("--hold", action="store_true", default=None, help="stay up at the end")
    parser.add_argument(
        "--wait-subscribers", type=float, metavar="S", help="wait for subscribers first (2 s)"
    )
    parser.add_argument(
        "--serve-map",
        action="store_true",
        default=None,
        help="answer srv/map/get with the recording's attached map.tar (for a localiser with "
        "map_source: service)",
    )


# The three helpers below repeat services/recorder/cli.py's (services do not import each
# other); a shared services helper module would hold them once.


def validate_config(section: Mapping[str, Any]) -> None:
    """Check a deployment's ``replay`` section early (the supervisor calls this)."""
    from_mapping(ReplayParams, section, "replay")


def run(args: argparse.Namespace) -> int:
    bus, body = load_service_config(args, "replay")
    if args.input:
        body["input"] = args.input
    for flag, name in _FLAGS.items():
        if getattr(args, flag) is not None:
            body[name] = getattr(args, flag)
    if not body.get("input"):
        raise ConfigError("input: give IN.mcap (or 'input' in the replay section)")
    params = from_mapping(ReplayParams, body, f"{args.config or 'command line'}: replay")
    return run_replay(params, bus, args.name or "replay", stop_on_signals())
