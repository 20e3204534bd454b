"""The localiser in a ROS 2 graph (rmw_zenoh): what nav2 expects of AMCL, beside our own keys.

With ``ros2.enabled`` the localiser is also a ROS 2 node (``raspectloc_common.ros2``) that

- publishes every filter update's pose on ``pose_topic`` (``/amcl_pose``,
  ``geometry_msgs/msg/PoseWithCovarianceStamped``, reliable, transient local, depth 1: nav2_amcl's
  QoS, so RViz or nav2 started later still get the last pose), in ``global_frame_id``;
- broadcasts ``global_frame_id -> odom_frame_id`` on ``/tf`` (``tf2_msgs/msg/TFMessage``) at every
  odometry sample it accepts once it has a pose (``tf_broadcast``): the transform that takes
  the odometry source's own pose at that sample to the localiser's pose there (so a jump the
  localiser rebased away does not move the robot in the map). An update's new correction goes
  out with the next sample, so stamps only increase (tf2 keeps one transform per stamp). As
  nav2_amcl does, it is stamped ``transform_tolerance`` seconds after the data it comes from, so
  that tf lookups at the newest time succeed until the next one arrives; the robot's driver
  must publish odometry while it stands still (they do) or the transform ages out;
- publishes the particles on ``particle_cloud_topic`` (``geometry_msgs/msg/PoseArray``, best
  effort) whenever it publishes them on our keys (``particles_rate_hz``);
- republishes every probe scan it receives on ``raman_scan_topic`` (``/raman_scan``,
  ``raspectloc_msgs/msg/RamanScan``, best effort), so ``ros2 bag record`` on the robot captures
  what ``raspectloc localise --recording BAG`` needs (with /odom and /scan);
- takes ``initial_pose_topic`` (``/initialpose``, RViz's "2D Pose Estimate") like
  ``srv/loc/set_pose``: a gaussian around the pose with the message's x, y and yaw variances
  (a message in another frame than ``global_frame_id`` is counted and ignored).

Parameter names follow nav2_amcl where it has one. Counters (in ``loc/diagnostics``):
``ros2_<topic>_<counter>`` of the node (``Ros2Node.counters``), ``ros2_initialpose_applied``,
``ros2_initialpose_rejected``.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from raspectloc_common.bus import Bus
from raspectloc_common.geometry import compose, inverse
from raspectloc_common.messages import ParticleCloud, PoseEstimate, ProbeScan
from raspectloc_common.ros2 import (
    QOS_DEFAULT,
    QOS_LATCHED,
    QOS_SENSOR,
    QOS_TF,
    Ros2Node,
    Ros2Params,
)
from raspectloc_common.rosmsgs import (
    RAMAN_SCAN,
    RosMessageError,
    particles_to_ros,
    pose_from_ros,
    pose_to_ros,
    scan_to_ros,
    transform_to_ros,
)

log = logging.getLogger(__name__)

POSE_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"


@dataclass(frozen=True)
class LocaliserRos2Params:
    """The localiser's ROS 2 outputs and inputs (nav2_amcl's names where it has one)."""

    enabled: bool = False
    """Be a ROS 2 node as well (needs the ros2 extra: rosbags); our own keys are unaffected."""
    graph: Ros2Params = field(default_factory=Ros2Params)
    """Domain (null: ROS_DOMAIN_ID), distribution (type hashes), node name, namespace."""
    global_frame_id: str = "map"
    """The map frame: poses' frame and the transform's parent."""
    odom_frame_id: str = "odom"
    """The odometry frame: the transform's child."""
    base_frame_id: str = "base_link"
    """The robot's frame (the odometry's child frame; documented for nav2's sake)."""
    tf_broadcast: bool = True
    """Broadcast global_frame_id -> odom_frame_id on /tf."""
    transform_tolerance: float = 1.0
    """Seconds the transform is post-dated by (nav2_amcl's default 1.0) [s]."""
    pose_topic: str = "/amcl_pose"
    """Where the updates' poses go (nav2_amcl: amcl_pose)."""
    particle_cloud_topic: str = "/particle_cloud"
    """Where the particles go (empty: not published)."""
    initial_pose_topic: str = "/initialpose"
    """Where a pose to restart from comes from (empty: not subscribed)."""
    raman_scan_topic: str = "/raman_scan"
    """Where the probe's scans are republished as raspectloc_msgs/msg/RamanScan (empty: not)."""

    def __post_init__(self) -> None:
        for name in ("global_frame_id", "odom_frame_id", "base_frame_id", "pose_topic"):
            if not getattr(self, name):
                raise ValueError(f"{name}: must not be empty")
        if not (math.isfinite(self.transform_tolerance) and self.transform_tolerance >= 0):
            raise ValueError(
                f"transform_tolerance: must be finite and >= 0, got {self.transform_tolerance}"
            )


class LocaliserRos2:
    """The node and its endpoints; every method is safe to call from the localiser's loop."""

    def __init__(
        self,
        bus: Bus,
        params: LocaliserRos2Params,
        on_initial_pose: Callable[[np.ndarray, np.ndarray], None],
    ) -> None:
        self.params = params
        self.node = Ros2Node(bus, params.graph, "raspectloc_localiser")
        self.store = self.node.store
        self._tolerance_ns = round(params.transform_tolerance * 1e9)
        self._lock = threading.Lock()
        self.counts = {"ros2_initialpose_applied": 0, "ros2_initialpose_rejected": 0}
        self._on_initial_pose = on_initial_pose
        self._pose = self.node.publisher(params.pose_topic, POSE_TYPE, QOS_LATCHED)
        self._tf = (
            self.node.publisher("/tf", "tf2_msgs/msg/TFMessage", QOS_TF)
            if params.tf_broadcast
            else None
        )
        self._particles = (
            self.node.publisher(params.particle_cloud_topic, "geometry_msgs/msg/PoseArray",
                                QOS_SENSOR)  # fmt: skip
            if params.particle_cloud_topic
            else None
        )
        self._scans = (
            self.node.publisher(params.raman_scan_topic, RAMAN_SCAN, QOS_SENSOR)
            if params.raman_scan_topic
            else None
        )
        if params.initial_pose_topic:
            self.node.subscription(params.initial_pose_topic, POSE_TYPE, self._initial_pose,
                                   QOS_DEFAULT)  # fmt: skip

    def publish_pose(self, msg: PoseEstimate) -> None:
        self._pose.publish(pose_to_ros(self.store, msg, self.params.global_frame_id))

    def publish_transform(self, stamp_ns: int, map_pose: Any, odom_pose: Any) -> None:
        """map -> odom such that it takes ``odom_pose`` (the odometry source's, its frame) to
        ``map_pose``, stamped ``stamp_ns`` + transform_tolerance."""
        if self._tf is None:
            return
        transform = compose(np.asarray(map_pose, float), inverse(np.asarray(odom_pose, float)))
        p = self.params
        self._tf.publish(transform_to_ros(
            self.store, stamp_ns + self._tolerance_ns, p.global_frame_id, p.odom_frame_id,
            transform,
        ))  # fmt: skip

    def publish_particles(self, cloud: ParticleCloud) -> None:
        if self._particles is not None:
            self._particles.publish(
                particles_to_ros(self.store, cloud, self.params.global_frame_id)
            )

    def publish_scan(self, scan: ProbeScan) -> None:
        if self._scans is not None:
            self._scans.publish(scan_to_ros(self.store, scan))

    def counters(self) -> dict[str, int]:
        with self._lock:
            out = dict(self.counts)
        out.update(self.node.counters())
        return out

    def _initial_pose(self, msg: Any, _attachment: Any) -> None:
        """A Zenoh thread: check, then hand to the localiser (which applies it in its loop)."""
        try:
            _stamp, pose, cov = pose_from_ros(msg, self.params.global_frame_id)
        except RosMessageError as err:
            with self._lock:
                self.counts["ros2_initialpose_rejected"] += 1
            log.warning("%s ignored: %s", self.params.initial_pose_topic, err)
            return
        with self._lock:
            self.counts["ros2_initialpose_applied"] += 1
        log.info("%s: restarting around %s", self.params.initial_pose_topic, np.round(pose, 3))
        self._on_initial_pose(pose, np.sqrt(np.clip(np.diag(cov), 0.0, None)))
