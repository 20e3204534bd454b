"""The ``ros2`` odometry source: a ROS 2 robot's odometry (and lidar) onto our keys.

A ROS 2 node (``raspectloc_common.ros2``, rmw_zenoh on the same Zenoh session) subscribes to
``nav_msgs/msg/Odometry`` on ``odom_topic`` and, when ``scan_topic`` is set, to
``sensor_msgs/msg/LaserScan`` (the range source for the filter's lidar range model), and
publishes each as our Odometry on ``odom`` and LidarScan on ``lidar/scan``: stamps from the
message headers, frame ids checked (``odom_frame_id`` -> ``base_frame_id`` for odometry,
``scan_frame_id`` for scans when set), the scan with the lidar's ``lidar_mount`` on the robot
(the localiser casts from its own ``filter.lidar_mount``; give both the same value: it counts
``lidar_mount_mismatch`` otherwise). The recorder records the converted messages like any
others, so a ROS-fed run replays without ROS.

Counted (``counters()``; logged every ``report_every_s`` when they changed and at the end;
the first of each kind logged at once): everything the node's subscriptions count (wrong type
hash, no or bad attachment, undecodable CDR, lost and reordered samples, see
``raspectloc_common.ros2``) plus ``odom_frame_mismatch`` / ``scan_frame_mismatch`` and
``odom_invalid`` / ``scan_invalid`` (values our messages refuse), and ``odom_published`` /
``scan_published``. A rejected message is never published.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from raspectloc_common import keys
from raspectloc_common.bus import Bus
from raspectloc_common.messages import Pose2D
from raspectloc_common.ros2 import QOS_DEFAULT, QOS_SENSOR, Ros2Node, Ros2Params, check_topic
from raspectloc_common.rosmsgs import (
    FrameMismatch,
    RosMessageError,
    lidar_from_ros,
    odometry_from_ros,
)
from services.odometry.sim import no_tick

log = logging.getLogger(__name__)

_TICK_S = 0.25


@dataclass(frozen=True)
class Ros2SourceParams:
    """The ``ros2`` source: which topics and frames, and the ROS 2 graph to join."""

    graph: Ros2Params = field(default_factory=Ros2Params)
    """Domain (null: ROS_DOMAIN_ID), distribution (type hashes), node name, namespace."""
    odom_topic: str = "/odom"
    """nav_msgs/msg/Odometry topic (a name without '/' is under graph.namespace)."""
    odom_frame_id: str = "odom"
    """The odometry's header.frame_id (nav2: odom_frame_id); another is counted, not used."""
    base_frame_id: str = "base_link"
    """The odometry's child_frame_id (nav2: base_frame_id)."""
    odom_best_effort: bool = False
    """Announce the subscription as best effort (SensorDataQoS) in the ROS graph; over
    rmw_zenoh samples arrive either way, this only changes what the graph shows."""
    scan_topic: str = ""
    """sensor_msgs/msg/LaserScan topic feeding the lidar range model (nav2: scan_topic, '/scan');
    empty: no lidar."""
    scan_frame_id: str = ""
    """The scans' header.frame_id to accept (empty: any)."""
    lidar_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Pose of the lidar on the robot, base frame [m, m, rad] (the base_link -> laser transform)."""
    report_every_s: float = 30.0
    """Log the counters this often when they changed [s]."""

    def __post_init__(self) -> None:
        check_topic(self.odom_topic if self.odom_topic.startswith("/") else "/" + self.odom_topic,
                    "odom_topic")  # fmt: skip
        if self.scan_topic:
            check_topic(
                self.scan_topic if self.scan_topic.startswith("/") else "/" + self.scan_topic,
                "scan_topic",
            )
        for name in ("odom_frame_id", "base_frame_id"):
            if not getattr(self, name):
                raise ValueError(f"{name}: must not be empty")
        if len(self.lidar_mount) != 3 or not all(math.isfinite(v) for v in self.lidar_mount):
            raise ValueError(f"lidar_mount: expected 3 finite numbers, got {self.lidar_mount!r}")
        if not (math.isfinite(self.report_every_s) and self.report_every_s > 0):
            raise ValueError(f"report_every_s: must be finite and > 0, got {self.report_every_s}")


class Ros2Source:
    """Relays a ROS 2 robot's odometry and scans onto our keys (see the module docstring)."""

    def __init__(self, params: Ros2SourceParams) -> None:
        self.params = params
        self.node: Ros2Node | None = None
        self._bus: Bus | None = None
        self._block = True
        self._lock = threading.Lock()
        self.counts = dict.fromkeys(
            ("odom_published", "odom_frame_mismatch", "odom_invalid", "scan_published",
             "scan_frame_mismatch", "scan_invalid"), 0)  # fmt: skip
        self._logged: set[str] = set()
        self._mount = Pose2D(*params.lidar_mount)

    def declare(self, bus: Bus) -> None:
        """Join the ROS 2 graph and subscribe (before the health token)."""
        p = self.params
        self._bus = bus
        self.node = Ros2Node(bus, p.graph, "raspectloc_odometry")
        qos = QOS_SENSOR if p.odom_best_effort else QOS_DEFAULT
        self.node.subscription(p.odom_topic, "nav_msgs/msg/Odometry", self._on_odometry, qos)
        if p.scan_topic:
            self.node.subscription(p.scan_topic, "sensor_msgs/msg/LaserScan", self._on_scan,
                                   QOS_SENSOR)  # fmt: skip

    def counters(self) -> dict[str, int]:
        with self._lock:
            out = dict(self.counts)
        if self.node is not None:
            out.update(self.node.counters())
        return out

    def _reject(self, kind: str, err: Exception) -> None:
        with self._lock:
            self.counts[kind] += 1
            first = kind not in self._logged
            self._logged.add(kind)
        if first:
            log.warning("ROS 2 message not used (%s): %s; further ones only counted", kind, err)

    def _on_odometry(self, msg: Any, _attachment: Any) -> None:
        p = self.params
        try:
            odom = odometry_from_ros(msg, p.odom_frame_id, p.base_frame_id)
        except RosMessageError as err:
            self._reject(_kind("odom", err), err)
            return
        self._bus.publish(keys.ODOM, odom, block=self._block)
        with self._lock:
            self.counts["odom_published"] += 1

    def _on_scan(self, msg: Any, _attachment: Any) -> None:
        p = self.params
        try:
            scan = lidar_from_ros(msg, self._mount, p.scan_frame_id or None)
        except RosMessageError as err:
            self._reject(_kind("scan", err), err)
            return
        self._bus.publish(keys.LIDAR_SCAN, scan, block=self._block)
        with self._lock:
            self.counts["scan_published"] += 1

    def run(
        self,
        bus: Bus,
        stop: threading.Event,
        block: bool,
        watchdog_tick: Callable[[], None] = no_tick,
    ) -> None:
        """Relay until ``stop``; the work happens in the subscriptions' callbacks."""
        self._block = block
        p = self.params
        log.info("relaying ROS 2 %s%s to %s", p.odom_topic,
                 f" and {p.scan_topic}" if p.scan_topic else "", bus.key(keys.ODOM))  # fmt: skip
        last, next_report = self.counters(), time.monotonic() + p.report_every_s
        while not stop.wait(_TICK_S):
            watchdog_tick()
            if time.monotonic() >= next_report:
                next_report = time.monotonic() + p.report_every_s
                now = self.counters()
                if now != last:
                    log.info("ROS 2 input: %s", _nonzero(now))
                    last = now
        log.info("ROS 2 input at stop: %s", _nonzero(self.counters()))


def _kind(stream: str, err: RosMessageError) -> str:
    return f"{stream}_frame_mismatch" if isinstance(err, FrameMismatch) else f"{stream}_invalid"


def _nonzero(counts: dict[str, int]) -> dict[str, int]:
    return {k: v for k, v in counts.items() if v}
