"""Ask a running localiser how it is doing (``srv/loc/status``): state, pose and counters.

The counters are those of the Diagnostics on ``loc/diagnostics``, grouped: scans (received,
processed, dropped and why), rejected payloads and requests, odometry, input gaps, latency.
The policy behind each counter is in ``services/localiser/service.py``'s docstring; the README's
"Running on a real robot" says which fault shows up where.

Exit status 0 with a reply, 1 when nothing answers within --timeout (the localiser is not
running, or the router is not reachable), 2 for a bad option or config file.

Examples:
  raspectloc status                                   # router on tcp/127.0.0.1:7447, root rsl/robot
  raspectloc status --connect tcp/base-station.local:7447 --root rsl/turtle1
  raspectloc status --config runs/x/config/viewer.yaml --watch 2   # that bus section (e.g. TLS)
  raspectloc status --json
"""

from __future__ import annotations

import argparse
import json
import time

from raspectloc_common import keys
from raspectloc_common.bus import open_session
from raspectloc_common.errors import ConfigError
from raspectloc_common.messages import StatusReply, StatusRequest
from services._service_cli import add_bus_arguments, load_service_config

# Counter name prefix -> group heading, in the order shown; the rest go under "other".
GROUPS = (
    ("scans_", "scans"),
    ("payloads_", "rejected payloads"),
    ("requests_", "rejected requests"),
    ("odometry_", "odometry"),
    ("scan_gap", "input gaps"),
    ("last_", "input gaps"),
    ("input_", "input gaps"),
    ("latency_", "latency"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser, "status", config_required=False)
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a reply")
    parser.add_argument("--watch", type=float, metavar="S", help="ask again every S seconds")
    parser.add_argument("--json", action="store_true", help="print the reply as JSON")


def run(args: argparse.Namespace) -> int:
    if args.timeout <= 0 or (args.watch is not None and args.watch <= 0):
        raise ConfigError(
            f"--timeout and --watch must be positive, got {args.timeout}, {args.watch}"
        )
    bus_config, _ = load_service_config(args, "status")
    with open_session(bus_config) as bus:
        while True:
            reply = bus.query(keys.SRV_LOC_STATUS, StatusRequest(), StatusReply, args.timeout)
            print(json.dumps(as_dict(reply)) if args.json else "\n".join(render(reply)))
            if args.watch is None:
                return 0
            time.sleep(args.watch)


def as_dict(reply: StatusReply) -> dict:
    pose = None if reply.pose is None else [reply.pose.x, reply.pose.y, reply.pose.yaw]
    return {"service": reply.service, "state": reply.state, "converged": reply.converged,
            "pose": pose, "counters": dict(reply.counters)}  # fmt: skip


def render(reply: StatusReply) -> list[str]:
    """Human-readable lines: a headline, then the counters by group."""
    pose = "none yet" if reply.pose is None else (
        f"x {reply.pose.x:.3f} m, y {reply.pose.y:.3f} m, yaw {reply.pose.yaw:.3f} rad")  # fmt: skip
    lines = [f"{reply.service}: {reply.state}, {'converged' if reply.converged else 'not converged'}",
             f"  pose        {pose}"]  # fmt: skip
    grouped: dict[str, list[str]] = {}
    for name, value in sorted(reply.counters.items()):
        group = next((g for prefix, g in GROUPS if name.startswith(prefix)), "other")
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        grouped.setdefault(group, []).append(f"    {name:<36} {shown}")
    for group in [*dict.fromkeys(g for _, g in GROUPS), "other"]:
        if group in grouped:
            lines += [f"  {group}", *grouped[group]]
    return lines
