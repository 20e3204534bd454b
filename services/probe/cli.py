"""Run the Raman probe service: publish probe scans on <root>/probe/scan.

Also: `raspectloc probe list` (USB spectrometers found) and `raspectloc probe check --driver
wasatch|seabreeze [--serial SN] [--laser-nm NM] [--lit] [--json]` (open one, read, report).

The config file (YAML) has two sections: `bus` (how to join Zenoh: BusConfig fields mode,
connect, listen, root, ...) and `probe` (driver, publish mode, and the driver's own
sub-section named after it). Unknown keys are errors. Relative paths are taken from the
working directory. --root, --connect and --name override the file.

Example (the simulated probe on the embedded hotel map; the odometry sim must get the same
map, route, preset and seed):

  bus:
    mode: client
    connect: [tcp/127.0.0.1:7447]
    root: rsl/robot
  probe:
    driver: sim                  # drivers: sim, serial, wasatch, seabreeze (docs/instruments.md)
    publish: per_rotation        # or per_reading (one message per reading)
    block: true                  # wait on congestion instead of dropping a scan
    sim:
      map: maps/hotel
      route:                     # or: tum: route.tum
        waypoints: [[2.0, 7.5], [10.0, 7.5]]
        speed_m_s: 0.5
        turn_rate_rad_s: 0.5
      preset: paper              # built-in name or a preset YAML file
      seed: 0
      with_ranges: false
      max_integration_time_s: 10.0   # limits of srv/probe/config
      max_laser_power_mw: 500.0

A real instrument over a serial line (protocol: services/probe/PROTOCOL.md; try it with
`raspectloc probe-emulator --pty`, which prints the device path):

  probe:
    driver: serial
    serial:
      port: /dev/ttyACM0         # or a pyserial URL
      baudrate: 921600
      readings_per_scan: 8       # readings (head bearings) grouped into one ProbeScan
      integration_time_s: 0.01
      laser_power_mw: 100.0
      arm_laser_at_start: false  # the laser is only ever enabled on an explicit request
      axis_map: maps/hotel       # resample spectra onto this map's axis
    laser_arm_token_file: state/arm-token   # optional: allow arming over srv/probe/config

The laser stays off after a reconnect or a watchdog trip. With ``laser_arm_token_file`` set,
a ProbeConfigRequest with ``arm_laser: true`` and the file's secret in ``arm_token`` switches
it on again, when the head's interlock is closed (else ErrorReply ``refused`` naming
INTERLOCK_OPEN; a wrong or missing token, or no token file: ``refused`` as well, and nothing
of the request is applied). Without the file the laser can only be armed at the probe itself.

Keys (under the root): publishes probe/scan (ProbeScan); subscribes sim/clock (Clock, sim
driver: scan i is published once the clock reaches its last reading's stamp); serves
srv/probe/config (ProbeConfigRequest -> ProbeConfigReply, ErrorReply naming the field when a
value is out of range; laser power 0 = laser off, scans carry no spectra); health token
@health/<name>. Stops cleanly on SIGINT or SIGTERM (exit 0).
"""

from __future__ import annotations

import argparse
import logging

from raspectloc_common import keys
from raspectloc_common.errors import ConfigError
from services._service_cli import add_bus_arguments, load_service_config, stop_on_signals

SECTION = "probe"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "action", nargs="?", choices=("list", "check"),
        help="list: USB spectrometers found (wasatch, seabreeze); check: open one, read a dark "
        "(and with --lit a lit) reading and report it. Without: run the probe service (--config)",
    )  # fmt: skip
    add_bus_arguments(parser, SECTION, config_required=False)
    tools = parser.add_argument_group("list / check")
    tools.add_argument("--driver", help="check: wasatch or seabreeze")
    tools.add_argument("--serial", default="", help="check: the instrument's serial number "
                       "(default: the only one found)")  # fmt: skip
    tools.add_argument("--laser-nm", type=float, help="check: excitation wavelength [nm] "
                       "(default: the instrument's own, Wasatch; required for Ocean)")  # fmt: skip
    tools.add_argument("--integration-s", type=float, default=0.1,
                       help="check: integration time [s] (default 0.1)")  # fmt: skip
    tools.add_argument("--lit", action="store_true", help="check: also take one reading with the "
                       "laser on, if the instrument has one and the interlock allows it")  # fmt: skip
    tools.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    if args.action is not None:
        from services.probe import device_tools

        if args.action == "list":
            return device_tools.print_list(args.json)
        if not args.driver:
            raise ConfigError("probe check: --driver is required (wasatch or seabreeze)")
        return device_tools.print_check(args.driver, args.serial, args.laser_nm, args.lit,
                                        args.json, args.integration_s)  # fmt: skip
    if args.config is None:
        raise ConfigError("probe: --config FILE is required to run the service "
                          "(or: probe list / probe check --driver NAME)")  # fmt: skip
    stop = stop_on_signals()
    from services.probe.service import main, parse_section

    name = keys.validate_chunk(args.name, "--name")
    bus_config, section = load_service_config(args, SECTION)
    params, driver_params = parse_section(section, f"{args.config}: {SECTION}")
    logging.getLogger(__name__).info("starting %s (driver %s)", name, params.driver)
    return main(params, driver_params, bus_config, name, stop)
