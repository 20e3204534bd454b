"""Run the odometry service: publish odometry on <root>/odom (and, simulated, truth and clock).

The config file (YAML) has two sections: `bus` (how to join Zenoh: BusConfig fields mode,
connect, listen, root, ...) and `odometry` (source, block, and the source's own sub-section
named after it). Unknown keys are errors. Relative paths are taken from the working
directory. --root, --connect and --name override the file.

Example 1, the simulated robot (the probe sim must get the same map, route, preset and seed):

  bus:
    mode: client
    connect: [tcp/127.0.0.1:7447]
    root: rsl/robot
  odometry:
    source: sim                  # sources: sim, tum
    block: true                  # wait on congestion instead of dropping a message
    sim:
      map: maps/hotel
      route:                     # or: tum: route.tum (a truth trajectory, map frame)
        waypoints: [[2.0, 7.5], [10.0, 7.5]]
        speed_m_s: 0.5           # driving speed [m/s]
        turn_rate_rad_s: 0.5     # turning in place at the corners [rad/s]
      preset: paper              # built-in name or a preset YAML file
      seed: 0
      with_ranges: false         # accepted for symmetry with the probe; unused here
      speed: 4.0                 # sim time per wall time
      lockstep: false            # true: hold the clock after each scan until the
                                 # localiser's Diagnostics report scans_processed
      lockstep_timeout_s: 60.0   # lock-step: exit 1 after this long without progress
      lockstep_service: ""       # count only Diagnostics from this service (empty = any)
      start_delay_s: 1.0         # wall time between ready and the first tick
      wait_for: []               # services whose health tokens must be up first
      end_hold_s: 0.5            # stay up this long after the final clock
      time_base: sim             # or wall: stamps in host time (for the serial probe; speed 1)

Example 2, replaying a TUM file as odometry:

  odometry:
    source: tum
    tum:
      file: odom.tum
      rate: 1.0                  # file time per wall time
      frame: odom                # frame name written in the headers

Keys (under the root): publishes odom (Odometry), sim/truth (Truth) and sim/clock (Clock,
sim only); lock-step subscribes loc/diagnostics; health token @health/<name>. The sim source
publishes odometry up to a stamp (plus one sample) before the clock tick for that stamp, and
exits 0 after the final clock; SIGINT or SIGTERM also stop it cleanly (exit 0).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Mapping
from typing import Any

from raspectloc_common import keys
from services._service_cli import add_bus_arguments, load_service_config, stop_on_signals

SECTION = "odometry"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser, SECTION)


def validate_config(section: Mapping[str, Any]) -> None:
    """Check a deployment's ``odometry`` section early (the supervisor calls this)."""
    from services.odometry.service import parse_section

    parse_section(section, SECTION)


def run(args: argparse.Namespace) -> int:
    stop = stop_on_signals()
    from services.odometry.service import main, parse_section

    name = keys.validate_chunk(args.name, "--name")
    bus_config, section = load_service_config(args, SECTION)
    params, source_params = parse_section(section, f"{args.config}: {SECTION}")
    logging.getLogger(__name__).info("starting %s (source %s)", name, params.source)
    return main(params, source_params, bus_config, name, stop)
