"""Odometry sources behind one Protocol, chosen by name from ``SOURCES``.

- ``sim`` (``services.odometry.sim``): drives a route on the map, publishes noisy odometry,
  the truth and the sim clock, optionally in lock-step with the localiser.
- ``ros2`` (``services.odometry.ros2_source``): a ROS 2 robot's odometry and, optionally, its
  lidar scans, received over rmw_zenoh and republished as ours.
- ``tum``: replays a TUM file as odometry. The poses are published as they are (the odom
  frame is the file's frame, named ``frame`` in the header), stamped with the file's stamps
  [ns], each at wall time ``start + (t - t0) / rate``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Protocol

from raspectloc_common import keys
from raspectloc_common.bus import Bus
from raspectloc_common.errors import TrajectoryError
from raspectloc_common.messages import Header, Odometry, Pose2D
from services.odometry.ros2_source import Ros2Source, Ros2SourceParams
from services.odometry.sim import SimSource, SimSourceParams, no_tick, to_ns, wait_ticking

log = logging.getLogger(__name__)

__all__ = ["SOURCES", "OdometrySource", "SourceSpec", "TumSource", "TumSourceParams"]


class OdometrySource(Protocol):
    """What the odometry service runs: declare inputs, then publish until done or stopped."""

    def declare(self, bus: Bus) -> None:
        """Declare the subscriptions the source needs (before the health token)."""
        ...

    def run(
        self,
        bus: Bus,
        stop: threading.Event,
        block: bool,
        watchdog_tick: Callable[[], None] = no_tick,
    ) -> None:
        """Publish until the source ends or ``stop`` is set; ``block``: wait on congestion;
        ``watchdog_tick``: the service's loop watchdog, called at least every ``TICK_EVERY_S`` (also
        inside waits) while the source works.

        Raises ``RaSpectLocError`` for a fault (the service exits 1 or 2).
        """
        ...


@dataclass(frozen=True)
class TumSourceParams:
    """The ``tum`` source: which file, how fast."""

    file: str = ""
    """TUM trajectory file (required; relative to the working directory)."""
    rate: float = 1.0
    """File time per wall time (2.0 = twice as fast as recorded)."""
    frame: str = "odom"
    """Frame name written in each Odometry header (the file's frame)."""
    start_delay_s: float = 0.0
    """Wall time between ready and the first sample [s]."""
    end_hold_s: float = 0.5
    """Wall time to stay up after the last sample [s]."""

    def __post_init__(self) -> None:
        if not self.file:
            raise ValueError("file: required (a TUM trajectory)")
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"rate must be finite and > 0, got {self.rate!r}")
        for name in ("start_delay_s", "end_hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not self.frame:
            raise ValueError("frame: must not be empty")


class TumSource:
    """Replays a TUM file as odometry (see the module docstring)."""

    def __init__(self, params: TumSourceParams) -> None:
        from raspectloc_common.trajectory import read_tum

        self.params = params
        self.trajectory = read_tum(Path(params.file))
        if self.trajectory.stamps[0] < 0:
            raise TrajectoryError(
                f"{params.file}: stamps must be >= 0 s, got {self.trajectory.stamps[0]!r}"
            )
        self.stamps_ns = to_ns(self.trajectory.stamps)

    def declare(self, bus: Bus) -> None:
        """Nothing to subscribe."""

    def run(
        self,
        bus: Bus,
        stop: threading.Event,
        block: bool,
        watchdog_tick: Callable[[], None] = no_tick,
    ) -> None:
        prm = self.params
        if wait_ticking(stop, prm.start_delay_s, watchdog_tick):
            return
        traj, stamps = self.trajectory, self.stamps_ns
        log.info("replaying %d poses (%.1f s) from %s at rate %g",
                 len(traj), traj.duration, prm.file, prm.rate)  # fmt: skip
        start, t0 = time.monotonic(), int(stamps[0])
        for j, stamp in enumerate(stamps.tolist()):
            due = start + (stamp - t0) * 1e-9 / prm.rate
            if wait_ticking(stop, due - time.monotonic(), watchdog_tick):
                return
            header = Header(seq=j, stamp_ns=stamp, frame=prm.frame)
            msg = Odometry(header=header, pose=Pose2D(*traj.poses[j]))
            bus.publish(keys.ODOM, msg, block=block)
        log.info("replay finished")
        wait_ticking(stop, prm.end_hold_s, watchdog_tick)


@dataclass(frozen=True)
class SourceSpec:
    """One entry of ``SOURCES``: its parameter class, a factory and a one-line summary."""

    params: type
    build: Callable[[Any], OdometrySource]
    summary: str


SOURCES: Mapping[str, SourceSpec] = MappingProxyType(
    {
        "sim": SourceSpec(
            SimSourceParams, SimSource, "simulated robot on a route: odometry, truth, clock"
        ),
        "tum": SourceSpec(TumSourceParams, TumSource, "replay a TUM file as odometry"),
        "ros2": SourceSpec(
            Ros2SourceParams, Ros2Source,
            "a ROS 2 robot's nav_msgs/Odometry (and LaserScan) over rmw_zenoh",
        ),  # fmt: skip
    }
)
"""Source name -> spec."""
