"""Run the localiser service: the particle filter behind Zenoh.

Subscribes probe/scan (ProbeScan) and odom (Odometry) [and sim/truth for initial mode
truth_offset]; publishes loc/pose (PoseEstimate, after every filter update and, between
updates, one per odometry sample up to pose_rate_hz), loc/particles (ParticleCloud,
rate-limited) and loc/diagnostics (Diagnostics, after every scan and periodically); serves
srv/loc/set_pose, srv/loc/global and srv/loc/status. Declares the health token @health/NAME
when ready; SIGINT or SIGTERM saves the pose and exits 0.

Config file (YAML; unknown keys are errors; relative paths are from the working directory):

  bus:                          # BusConfig
    mode: client
    connect: [tcp/127.0.0.1:7447]
    root: rsl/robot
  localiser:
    map: maps/hotel             # material map folder (required unless map_source: service)
    # map_source: service       # instead: ask srv/map/get at start (replay --serve-map), for
    # map_timeout_s: 30         # up to this long
    preset: paper               # its `filter` section gives the filter defaults
    filter:                     # FilterParams overrides (any field)
      particles: 1000
      function: modl2
    preprocessing: {}           # PreprocessingParams
    seed: 0                     # filter stream SeedSequence(seed, spawn_key=(4,))
    initial:                    # gaussian | global | saved | truth_offset
      mode: saved
      sigma: [0.3, 0.3, 0.3]    # saved: least spread used around the saved pose
      fallback: {mode: gaussian, pose: [2.0, 7.5, 0.0], sigma: [0.5, 0.5, 0.5]}
    #   truth_offset: {mode: truth_offset, sigma: [2, 2, 2], seed: 0} = first Truth + N(0, sigma)
    state_file: state/localiser.json   # last pose, written atomically
    state_period_s: 2.0
    particles_rate_hz: 2.0      # 0 = never publish particles
    diagnostics_period_s: 1.0
    scan_capacity: 2            # scans buffered before the oldest is dropped
    lockstep: false             # true: no scan dropped, exact offline feeding, reliable
    odometry_timeout_s: 1.0     # a scan waits this long for odometry past its last reading
    converged_std_m: 0.3        # converged: heaviest cluster's position std below this,
    converged_min_weight: 0.95  # its share of the weight at least this,
    converged_yaw_std_rad: 0.35 # its circular heading std below this
    pose_rate_hz: 50.0          # poses between updates, up to this rate; 0 = only at updates
    latency_window: 1000
    ros2:                       # ROS 2 over rmw_zenoh (services/localiser/ros2_io.py); off
      enabled: false            # true: also a ROS 2 node: /amcl_pose, /tf, /particle_cloud out,
      graph: {domain_id: null, distribution: jazzy, node: raspectloc_localiser}  # /initialpose in
      global_frame_id: map      # nav2_amcl's names: frames, tf_broadcast, transform_tolerance
      odom_frame_id: odom
      tf_broadcast: true
      transform_tolerance: 1.0
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from raspectloc_common.errors import ConfigError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, type=Path, help="YAML config (see above)")
    parser.add_argument("--root", help="key root, overrides bus.root (e.g. rsl/turtle1)")
    parser.add_argument("--connect", help="endpoint to connect to, overrides bus.connect")
    parser.add_argument("--name", default="localiser", help="service name for the health token")


def validate_config(section: Mapping[str, Any]) -> None:
    """Check a deployment's ``localiser`` section early (the supervisor calls this); the
    ``filter:`` overrides are checked when the service loads its preset."""
    from raspectloc_common.config import from_mapping
    from services.localiser.params import LocaliserParams

    if not isinstance(section, Mapping):
        raise ConfigError(f"localiser: expected a mapping, got {type(section).__name__}")
    body = {k: v for k, v in section.items() if k != "filter"}
    # A missing map is reported when the service starts (the supervisor may fill it in from the
    # scenario); every other key is checked now.
    body.setdefault("map", "(map)")
    from_mapping(LocaliserParams, body, "localiser")


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in _SIGNALS}
    try:
        from raspectloc_common.keys import validate_chunk
        from services.localiser.params import load_config
        from services.localiser.service import LocaliserService

        name = validate_chunk(args.name, "--name")
        config = load_config(args.config, root=args.root, connect=args.connect)
        if stop.is_set():
            return 0
        service = LocaliserService(config, name=name)
        if not stop.is_set():
            service.run(stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


_SIGNALS = (signal.SIGINT, signal.SIGTERM)
