"""Run an emulated serial Raman head on a pseudo-terminal (protocol: services/probe/PROTOCOL.md).

Prints the pty slave path (the port to give the `serial` driver) on the first line of stdout,
then serves until SIGINT or SIGTERM (exit 0). With --link PATH the path is also kept as a
symlink that survives emulated unplugs. With --map the spectra come from the simulated probe
physics on that material map, the robot standing at --pose; otherwise a fixed sequence of
synthetic materials, one per head position.

  raspectloc probe-emulator --pty --link /tmp/rsl-probe --map maps/hotel --pose 2.0 7.5 0.0
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from raspectloc_common.errors import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pty", action="store_true", required=True,
                        help="serve on a new pseudo-terminal pair (the only transport)")  # fmt: skip
    parser.add_argument("--link", type=Path, help="keep a symlink to the slave at this path")
    parser.add_argument("--map", help="material map folder (simulated probe physics)")
    parser.add_argument("--pose", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=("X", "Y", "YAW"), help="robot pose on the map [m, m, rad]")  # fmt: skip
    parser.add_argument("--pixels", type=int, default=512, help="pixels without a map")
    parser.add_argument("--bearings", type=int, default=8, help="head positions per rotation")
    parser.add_argument("--watchdog-ms", type=float, default=500.0, help="laser watchdog [ms]")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    from services.probe.emulator import EmulatorParams, MapScene, ProbeEmulator, SyntheticScene

    try:
        params = EmulatorParams(bearings=args.bearings, watchdog_ms=args.watchdog_ms,
                                seed=args.seed)  # fmt: skip
        if args.map:
            from raspectloc_common.material_map import MaterialMap

            pose = np.array(args.pose, dtype=np.float64)
            scene = MapScene(MaterialMap.load(args.map), lambda _t: pose)
        else:
            scene = SyntheticScene(n=args.pixels, seed=args.seed)
    except ValueError as err:
        raise ConfigError(str(err)) from err
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with ProbeEmulator(params, scene, link=args.link) as emulator:
        print(emulator.slave_path, flush=True)
        if args.link:
            print(f"link: {args.link}", file=sys.stderr, flush=True)
        while not stop.wait(0.2):
            pass
    return 0
