"""Generate a fleet deployment: N simulated robots on the hotel map behind one router.

    raspectloc fleet generate 4 deploy              # writes deploy/fleet.yaml
    raspectloc up deploy/fleet.yaml --log-dir runs/fleet

One deployment file, one supervisor, one router (the base station's): for each robot
``<prefix><k>`` (k = 1..N) a localiser, a simulated probe and simulated odometry, each service
with ``robot: <prefix><k>`` so that robot's traffic lives under its own key root
``rsl/<prefix><k>`` (``probe/scan``, ``odom``, ``loc/pose``, ... and the health tokens). The
deployment's own root ``rsl/<base>`` carries only the supervisor's events. No viewer; with
``--recorders`` one recorder per robot (``{run_dir}/<robot>.mcap``).

Routes: robot k starts at one end of the corridor, drives to the door of its own room (one of
the sixteen, ``raspectloc_common.hotel``), 1.5 m into it, back out, and back to where it
started: 41-73 m, 90-155 s at 0.5 m/s with the turns. No two robots share a room, so at most 16 robots; each
robot's seed (probe noise, odometry noise, filter) is ``seed + k - 1``. The odometry services
end with their routes (exit 0) and are not restarted; the localisers keep running until the
deployment is stopped (Ctrl-C). How a larger fleet spreads over several sites: docs/fleet.md.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from raspectloc_common import hotel, keys
from raspectloc_common.errors import ConfigError

MAX_ROBOTS = 16
"""One room each: the hotel has sixteen (eight each side of the corridor)."""
SPEED_M_S = 0.5
"""Driving speed of every route [m/s] (deploy/sim.yaml's)."""
INTO_ROOM_M = 1.5
"""How far past the corridor wall a route goes into its room [m]."""
_CORRIDOR_END_M = 1.0
"""Distance of a route's start from the end of the room rows [m]."""


@dataclass(frozen=True)
class FleetParams:
    """What ``generate`` writes: N robots with these settings."""

    robots: int
    """Number of robots N (1..MAX_ROBOTS)."""
    prefix: str = "robot"
    """Robot k is ``<prefix><k>``, key root ``rsl/<prefix><k>``."""
    base: str = "base"
    """The deployment's own key root is ``rsl/<base>`` (the supervisor's events only)."""
    name: str = "fleet"
    """Deployment name (also the file name ``<name>.yaml``)."""
    listen: str = "tcp/127.0.0.1:7447"
    """The base station's router endpoint (every service connects to it)."""
    particles: int | None = None
    """Particles per localiser (None: the preset's)."""
    speed: float = 1.0
    """Simulated time per wall time of every robot's odometry (1: real time)."""
    seed: int = 0
    """Robot k's seed is seed + k - 1."""
    recorders: bool = False
    """One recorder per robot (``{run_dir}/<robot>.mcap``)."""
    preset: str = "paper"
    """Simulation preset (probe and filter settings)."""
    workdir: str | None = None
    """The deployment's workdir (None: the folder ``raspectloc up`` starts in)."""

    def __post_init__(self) -> None:
        if isinstance(self.robots, bool) or not isinstance(self.robots, int):
            raise ConfigError(f"robots: expected a whole number, got {self.robots!r}")
        if not 1 <= self.robots <= MAX_ROBOTS:
            raise ConfigError(
                f"robots: {self.robots} is not in 1..{MAX_ROBOTS} (one hotel room per robot; "
                "a larger fleet spreads over several base stations: docs/fleet.md)"
            )
        for what in ("prefix", "base", "name"):
            keys.validate_chunk(getattr(self, what), what)
        keys.validate_chunk(f"{self.prefix}{self.robots}", "robot name")
        if self.base in self.robot_names():
            raise ConfigError(f"base: {self.base!r} is also a robot's name; choose another")
        if self.particles is not None and self.particles < 1:
            raise ConfigError(f"particles: must be >= 1, got {self.particles}")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ConfigError(f"speed: must be finite and > 0, got {self.speed}")
        if self.seed < 0:
            raise ConfigError(f"seed: must be >= 0, got {self.seed}")
        if not self.listen.startswith(("tcp/", "tls/", "quic/", "udp/")) or ":" not in self.listen:
            raise ConfigError(f"listen: expected an endpoint such as tcp/127.0.0.1:7447, "
                              f"got {self.listen!r}")  # fmt: skip

    def robot_names(self) -> list[str]:
        return [f"{self.prefix}{k}" for k in range(1, self.robots + 1)]


def room_of(k: int) -> tuple[str, int]:
    """Robot k's (1-based) room: (side "S" or "N", column 0..7), all sixteen distinct."""
    if not 1 <= k <= MAX_ROBOTS:
        raise ValueError(f"k: expected 1..{MAX_ROBOTS}, got {k}")
    i = k - 1
    # Alternate sides; step the column by 3 (coprime with 8) so neighbours in the list
    # drive to rooms far apart: columns 0, 3, 6, 1, 4, 7, 2, 5.
    return ("S" if i % 2 == 0 else "N"), (3 * (i // 2)) % 8


def route_for(k: int) -> dict[str, Any]:
    """Robot k's route (``RouteParams`` YAML form): corridor end -> its room -> back.

    Waypoints in the hotel map frame [m]: start ``_CORRIDOR_END_M`` inside the end of the
    room rows farther from the room, along the corridor's centre line to the room's doorway,
    ``INTO_ROOM_M`` past the corridor wall into the room, and back the same way.
    """
    side, col = room_of(k)
    res = hotel.RESOLUTION
    x_door = (hotel.ROOMS_X0 + col * hotel.ROOM_W + sum(hotel.DOORWAY) / 2) * res
    y_mid = sum(hotel.CORRIDOR) / 2 * res
    y_room = (hotel.CORRIDOR[0] * res - INTO_ROOM_M if side == "S"
              else hotel.CORRIDOR[1] * res + INTO_ROOM_M)  # fmt: skip
    west = hotel.ROOMS_X0 * res + _CORRIDOR_END_M
    east = (hotel.ROOMS_X0 + 8 * hotel.ROOM_W) * res - _CORRIDOR_END_M
    x_start = east if col < 4 else west
    points = [(x_start, y_mid), (x_door, y_mid), (x_door, y_room), (x_door, y_mid),
              (x_start, y_mid)]  # fmt: skip
    return {"waypoints": [[round(x, 3), round(y, 3)] for x, y in points], "speed_m_s": SPEED_M_S}


def fleet_deployment(params: FleetParams) -> dict[str, Any]:
    """The deployment mapping (deploy/README.md schema) of ``params``'s fleet."""
    data: dict[str, Any] = {"deployment": params.name, "robot": params.base}
    if params.workdir is not None:
        data["workdir"] = params.workdir
    data["router"] = {"listen": [params.listen]}
    data["scenario"] = {"map": "maps/hotel", "preset": params.preset, "seed": params.seed}
    services: dict[str, Any] = {}
    for k, robot in enumerate(params.robot_names(), 1):
        services.update(_robot_services(params, k, robot))
    data["services"] = services
    return data


def _robot_services(params: FleetParams, k: int, robot: str) -> dict[str, Any]:
    seed, route = params.seed + k - 1, route_for(k)
    loc: dict[str, Any] = {
        "initial": {"mode": "saved", "fallback": {"mode": "global"}},
        "state_file": f"{{run_dir}}/{robot}-localiser-state.json",
        "seed": seed,
    }
    # One thread per localiser: N localisers and their sims share the base station's cores,
    # and a parallel kernel waits for its slowest thread (deploy/sim.yaml measured the same).
    loc["filter"] = {"threads": 1}
    if params.particles is not None:
        loc["filter"]["particles"] = params.particles
    out: dict[str, Any] = {
        f"{robot}-localiser": {
            "kind": "localiser", "robot": robot,
            "health_timeout_s": 120,  # N localisers compile / load at once on a shared host
            "restart": {"policy": "on-failure", "burst": 3, "interval_s": 600, "backoff_s": 0.5},
            "config": loc,
        },
    }  # fmt: skip
    first = [f"{robot}-localiser"]
    if params.recorders:
        out[f"{robot}-recorder"] = {
            "kind": "recorder", "robot": robot, "optional": True,
            "config": {"output": f"{{run_dir}}/{robot}.mcap", "deployment": "{deployment_file}"},
        }  # fmt: skip
        first.append(f"{robot}-recorder")
    out[f"{robot}-probe"] = {
        "kind": "probe", "robot": robot, "after": first,
        "config": {"driver": "sim", "sim": {"route": route, "seed": seed}},
    }  # fmt: skip
    out[f"{robot}-odometry"] = {
        "kind": "odometry", "robot": robot, "after": [f"{robot}-probe"],
        "config": {"source": "sim", "sim": {"route": route, "seed": seed, "speed": params.speed,
                                            "start_delay_s": 1.0}},
    }  # fmt: skip
    return out


def render(params: FleetParams) -> str:
    """The YAML text of the fleet deployment, with a header saying how it was made."""
    cmd = f"raspectloc fleet generate {params.robots} OUTDIR" + "".join(
        f" --{flag} {value}" for flag, value in _non_default_flags(params)
    )
    header = (
        f"# A fleet of {params.robots} simulated robot(s) on the hotel map behind one router (the\n"
        "# base station's). Generated, do not edit by hand; regenerate with\n"
        f"#   {cmd}\n"
        "# Each service's robot: is its key root rsl/<robot>; docs/fleet.md explains the layout.\n"
        f"#   raspectloc up {params.name} [--log-dir runs/{params.name}]\n"
    )
    body = yaml.dump(fleet_deployment(params), Dumper=_Dumper, sort_keys=False,
                     default_flow_style=None, width=100)  # fmt: skip
    return header + body


class _Dumper(yaml.SafeDumper):
    """Writes a route shared by a robot's probe and odometry out twice (no YAML anchors)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _non_default_flags(params: FleetParams) -> list[tuple[str, Any]]:
    defaults = FleetParams(robots=1)
    flags = []
    for name in ("prefix", "base", "name", "listen", "particles", "speed", "seed", "preset",
                 "workdir"):  # fmt: skip
        if getattr(params, name) != getattr(defaults, name):
            flags.append((name, getattr(params, name)))
    if params.recorders:
        flags.append(("recorders", ""))
    return flags


def write_fleet(params: FleetParams, outdir: Path) -> Path:
    """Write ``<outdir>/<name>.yaml``; returns its path."""
    outdir = Path(outdir)
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        path = outdir / f"{params.name}.yaml"
        path.write_text(render(params), encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"OUTDIR: cannot write into {outdir}: {err}") from err
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True)
    gen = sub.add_parser("generate", help="write OUTDIR/<name>.yaml for N robots")
    gen.add_argument("robots", type=int, metavar="N", help=f"number of robots (1..{MAX_ROBOTS})")
    gen.add_argument("outdir", type=Path, metavar="OUTDIR", help="folder to write into")
    gen.add_argument("--name", default="fleet", help="deployment and file name (default fleet)")
    gen.add_argument("--prefix", default="robot", help="robot k is PREFIXk (default robot)")
    gen.add_argument("--base", default="base", help="the deployment's own root rsl/BASE")
    gen.add_argument("--listen", default="tcp/127.0.0.1:7447", help="the router's endpoint")
    gen.add_argument("--particles", type=int, default=None, help="particles per localiser")
    gen.add_argument("--speed", type=float, default=1.0, help="sim time per wall time (1)")
    gen.add_argument("--seed", type=int, default=0, help="robot k's seed is SEED + k - 1")
    gen.add_argument("--preset", default="paper", help="simulation preset (default paper)")
    gen.add_argument("--workdir", default=None, help="the deployment's workdir (default none)")
    gen.add_argument("--recorders", action="store_true", help="one recorder per robot")


def params_from_args(args: argparse.Namespace) -> FleetParams:
    return FleetParams(
        robots=args.robots, prefix=args.prefix, base=args.base, name=args.name,
        listen=args.listen, particles=args.particles, speed=args.speed, seed=args.seed,
        recorders=args.recorders, preset=args.preset, workdir=args.workdir,
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    path = write_fleet(params, args.outdir)
    print(f"wrote {path}: {params.robots} robot(s) ({', '.join(params.robot_names())}), "
          f"router {params.listen}; run it with: raspectloc up {path}")  # fmt: skip
    return 0
