"""ROS 2 message types and conversions to and from ours (no Zenoh, no ROS installation).

The ROS 2 types come from the ``rosbags`` typestore of a distribution (``typestore(name)``):
its message classes, CDR (de)serialisation and REP-2016 type hashes. Our Raman scan travels as
``raspectloc_msgs/msg/RamanScan`` (``RAMAN_SCAN_MSG``, registered in every typestore built
here), so a bag or a ROS 2 node can carry it and tools that read embedded definitions
(Foxglove, ``ros2 bag``) decode it.

Conventions (as ROS REP-103/105 and nav2_amcl):
- stamps: ``builtin_interfaces/Time`` (sec, nanosec) <-> integer nanoseconds since the epoch of
  the clock that made them (exact);
- planar poses: yaw <-> the quaternion (0, 0, sin(yaw/2), cos(yaw/2)); from a quaternion, the
  yaw of its rotation about z (``yaw_of``), roll and pitch ignored;
- covariances: our 3x3 (x, y, yaw) <-> the 6x6 row-major (x, y, z, roll, pitch, yaw) of
  ``PoseWithCovariance``/``TwistWithCovariance``: rows and columns 0, 1 and 5; the others are
  zero when we write them (nav2_amcl writes the same layout).
- ``sensor_msgs/LaserScan``: beam i at ``angle_min + i * angle_increment``; a range outside
  [range_min, range_max], or not finite, is no return (NaN in ``LidarScan``). ``time_increment``
  is not used: the whole scan is taken at its header stamp (a 10 Hz lidar moves at most
  5 cm during a sweep at 0.5 m/s; the filter takes one lidar scan per update).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from raspectloc_common.errors import RaSpectLocError
from raspectloc_common.messages import (
    Header,
    LidarScan,
    Odometry,
    ParticleCloud,
    Pose2D,
    PoseEstimate,
    ProbeScan,
    Twist2D,
)
from raspectloc_common.spectra import SpectralAxis

__all__ = [
    "DISTRIBUTIONS",
    "RAMAN_SCAN",
    "RAMAN_SCAN_MSG",
    "FrameMismatch",
    "RosMessageError",
    "typestore",
]

DISTRIBUTIONS = ("jazzy", "kilted")
"""ROS 2 distributions whose type descriptions we take from rosbags (their hashes for the types
used here agree; Humble's rmw_zenoh puts a placeholder where the hash goes, not supported)."""

RAMAN_SCAN = "raspectloc_msgs/msg/RamanScan"
RAMAN_SCAN_MSG = """\
# One rotation (or one reading) of a Raman probe: N readings of K spectral bins
# (raspectloc's ProbeScan v1, field for field).
std_msgs/Header header            # stamp: the scan's last reading; frame_id: the robot frame
int64[] stamps_ns                 # acquisition time of each reading [ns]
float64[] bearings                # probe bearing of each reading, robot frame [rad]
float64[] ranges                  # distance along the beam [m]; NaN = none
float64[] axis                    # Raman shift of each bin [cm^-1], strictly increasing (K)
float64[] spectra                 # raw counts, N x K row-major
bool[] has_spectrum               # false: that reading has no spectrum (its row is zeros)
bool[] valid                      # empty: all valid; else false = flagged bad by the driver
float64[] temperature_c           # empty: none; else the detector's [degC] per reading, NaN = n/a
float64 integration_time_s        # [s]
float64 laser_power_mw            # [mW]
string probe_id                   # which probe
"""


class RosMessageError(RaSpectLocError):
    """A ROS 2 message that cannot become one of ours (wrong frame, bad values)."""

    exit_status = 2


class FrameMismatch(RosMessageError):
    """A ROS 2 message in another frame than the one configured."""


@functools.cache
def typestore(distribution: str = "jazzy") -> Any:
    """The rosbags typestore of ``distribution`` (one of ``DISTRIBUTIONS``) with
    ``raspectloc_msgs/msg/RamanScan`` registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if distribution not in DISTRIBUTIONS:
        raise ValueError(
            f"distribution: {distribution!r} is not one of {', '.join(DISTRIBUTIONS)}"
        )
    store = get_typestore(getattr(Stores, f"ROS2_{distribution.upper()}"))
    store.register(get_types_from_msg(RAMAN_SCAN_MSG, RAMAN_SCAN))
    return store


# ---------------------------------------------------------------- small pieces


def stamp_of(header: Any) -> int:
    """Nanoseconds of a ``std_msgs/Header`` (or ``builtin_interfaces/Time``)."""
    t = getattr(header, "stamp", header)
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def ros_time(store: Any, stamp_ns: int) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def ros_header(store: Any, stamp_ns: int, frame: str) -> Any:
    return store.types["std_msgs/msg/Header"](stamp=ros_time(store, stamp_ns), frame_id=frame)


def yaw_of(q: Any) -> float:
    """Yaw [rad] of a ``geometry_msgs/Quaternion`` (rotation about z, ZYX convention)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion(store: Any, yaw: float) -> Any:
    return store.types["geometry_msgs/msg/Quaternion"](
        x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw)
    )


_PLANAR = (0, 1, 5)  # x, y, yaw in the 6x6 (x, y, z, roll, pitch, yaw)


def planar_covariance(cov6: Any) -> np.ndarray:
    """Our 3x3 (x, y, yaw) from a 36-element row-major 6x6 covariance."""
    c = np.asarray(cov6, dtype=np.float64).reshape(6, 6)
    return c[np.ix_(_PLANAR, _PLANAR)].copy()


def full_covariance(cov3: np.ndarray) -> np.ndarray:
    """The 36-element row-major 6x6 with ``cov3`` in rows/columns x, y, yaw, zeros elsewhere."""
    c = np.zeros((6, 6))
    c[np.ix_(_PLANAR, _PLANAR)] = np.asarray(cov3, dtype=np.float64)
    return c.reshape(36)


def ros_pose(store: Any, x: float, y: float, yaw: float) -> Any:
    t = store.types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=quaternion(store, float(yaw)),
    )


def check_frame(what: str, got: str, expected: str) -> None:
    """Raise ``RosMessageError`` unless ``got`` names ``expected`` (a leading '/' is allowed,
    as tf2 strips it)."""
    if got.lstrip("/") != expected.lstrip("/"):
        raise FrameMismatch(f"{what}: frame {got!r}, expected {expected!r}")


# ---------------------------------------------------------------- ROS -> ours


def odometry_from_ros(
    msg: Any, odom_frame: str = "odom", base_frame: str = "base_link", seq: int = 0
) -> Odometry:
    """A ``nav_msgs/msg/Odometry`` as our Odometry (pose, twist, planar covariance); the
    frames are checked (``RosMessageError`` names the one that differs)."""
    check_frame("header.frame_id", msg.header.frame_id, odom_frame)
    check_frame("child_frame_id", msg.child_frame_id, base_frame)
    p, tw = msg.pose.pose, msg.twist.twist
    cov = planar_covariance(msg.pose.covariance)
    try:
        return Odometry(
            header=Header(seq=seq, stamp_ns=stamp_of(msg.header), frame=odom_frame),
            pose=Pose2D(p.position.x, p.position.y, yaw_of(p.orientation)),
            twist=Twist2D(tw.linear.x, tw.linear.y, tw.angular.z),
            covariance=cov if np.any(cov) and np.all(np.isfinite(cov)) else None,
        )
    except (TypeError, ValueError) as err:
        raise RosMessageError(f"nav_msgs/msg/Odometry: {err}") from err


def lidar_from_ros(
    msg: Any, mount: Pose2D, frame: str | None = None, seq: int = 0
) -> LidarScan:
    """A ``sensor_msgs/msg/LaserScan`` as our LidarScan with the lidar's ``mount`` (its pose on
    the robot); ``frame``: the expected header.frame_id (None: any)."""
    if frame is not None:
        check_frame("header.frame_id", msg.header.frame_id, frame)
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    n = ranges.shape[0]
    if not (math.isfinite(msg.angle_min) and math.isfinite(msg.angle_increment)):
        raise RosMessageError("sensor_msgs/msg/LaserScan: angle_min or angle_increment not finite")
    angles = msg.angle_min + msg.angle_increment * np.arange(n, dtype=np.float64)
    lo, hi = float(msg.range_min), float(msg.range_max)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
        raise RosMessageError(
            f"sensor_msgs/msg/LaserScan: range_min {lo} / range_max {hi} not 0 <= min < max"
        )
    with np.errstate(invalid="ignore"):
        ranges = np.where(np.isfinite(ranges) & (ranges >= lo) & (ranges <= hi), ranges, np.nan)
    try:
        return LidarScan(
            header=Header(seq=seq, stamp_ns=stamp_of(msg.header), frame=msg.header.frame_id),
            angles=angles, ranges=ranges, range_min=lo, range_max=hi, mount=mount,
            sensor_id=msg.header.frame_id,
        )  # fmt: skip
    except (TypeError, ValueError) as err:
        raise RosMessageError(f"sensor_msgs/msg/LaserScan: {err}") from err


def pose_from_ros(msg: Any, frame: str = "map") -> tuple[int, np.ndarray, np.ndarray]:
    """A ``geometry_msgs/msg/PoseWithCovarianceStamped`` (RViz's /initialpose, /amcl_pose):
    (stamp_ns, pose (x, y, yaw), 3x3 covariance); the frame is checked."""
    check_frame("header.frame_id", msg.header.frame_id, frame)
    p = msg.pose.pose
    pose = np.array([p.position.x, p.position.y, yaw_of(p.orientation)])
    cov = planar_covariance(msg.pose.covariance)
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))):
        raise RosMessageError("geometry_msgs/msg/PoseWithCovarianceStamped: non-finite values")
    return stamp_of(msg.header), pose, cov


def scan_from_ros(msg: Any) -> ProbeScan:
    """A ``raspectloc_msgs/msg/RamanScan`` as our ProbeScan (exact: every field as written)."""
    n = len(msg.stamps_ns)
    axis = np.asarray(msg.axis, dtype=np.float64)
    spectra = np.asarray(msg.spectra, dtype=np.float64)
    if axis.size == 0 or spectra.size != n * axis.size:
        raise RosMessageError(
            f"{RAMAN_SCAN}: spectra holds {spectra.size} values, expected {n} x {axis.size}"
        )
    valid = np.asarray(msg.valid, dtype=bool)
    temperature = np.asarray(msg.temperature_c, dtype=np.float64)
    try:
        return ProbeScan(
            header=Header(stamp_ns=stamp_of(msg.header), frame=msg.header.frame_id),
            stamps_ns=np.asarray(msg.stamps_ns, dtype=np.int64),
            bearings=np.asarray(msg.bearings, dtype=np.float64),
            ranges=np.asarray(msg.ranges, dtype=np.float64),
            spectra=spectra.reshape(n, axis.size),
            has_spectrum=np.asarray(msg.has_spectrum, dtype=bool),
            axis=SpectralAxis(axis),
            integration_time_s=float(msg.integration_time_s),
            laser_power_mw=float(msg.laser_power_mw),
            probe_id=msg.probe_id,
            valid=valid if valid.size else None,
            temperature_c=temperature if temperature.size else None,
        )
    except (TypeError, ValueError) as err:
        raise RosMessageError(f"{RAMAN_SCAN}: {err}") from err


# ---------------------------------------------------------------- ours -> ROS


def odometry_to_ros(
    store: Any, msg: Odometry, odom_frame: str = "odom", base_frame: str = "base_link"
) -> Any:
    t = store.types
    cov = np.zeros(36) if msg.covariance is None else full_covariance(msg.covariance)
    tw = msg.twist or Twist2D(0.0, 0.0, 0.0)
    vector = t["geometry_msgs/msg/Vector3"]
    return t["nav_msgs/msg/Odometry"](
        header=ros_header(store, msg.header.stamp_ns, msg.header.frame or odom_frame),
        child_frame_id=base_frame,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=ros_pose(store, msg.pose.x, msg.pose.y, msg.pose.yaw), covariance=cov
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=vector(x=tw.vx, y=tw.vy, z=0.0), angular=vector(x=0.0, y=0.0, z=tw.wz)
            ),
            covariance=np.zeros(36),
        ),
    )


def pose_to_ros(store: Any, msg: PoseEstimate, frame: str = "map") -> Any:
    """Our PoseEstimate as ``geometry_msgs/msg/PoseWithCovarianceStamped`` (nav2's /amcl_pose)."""
    t = store.types
    return t["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=ros_header(store, msg.header.stamp_ns, frame),
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=ros_pose(store, msg.pose.x, msg.pose.y, msg.pose.yaw),
            covariance=full_covariance(msg.covariance),
        ),
    )


def transform_to_ros(
    store: Any, stamp_ns: int, parent: str, child: str, pose: np.ndarray
) -> Any:
    """A ``tf2_msgs/msg/TFMessage`` holding the one transform parent -> child = ``pose``."""
    t = store.types
    x, y, yaw = (float(v) for v in pose)
    transform = t["geometry_msgs/msg/TransformStamped"](
        header=ros_header(store, stamp_ns, parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
            rotation=quaternion(store, yaw),
        ),
    )
    return t["tf2_msgs/msg/TFMessage"](transforms=[transform])


def particles_to_ros(store: Any, msg: ParticleCloud, frame: str = "map") -> Any:
    """Our ParticleCloud as ``geometry_msgs/msg/PoseArray`` (poses only, as RViz shows them)."""
    t = store.types
    poses = [ros_pose(store, x, y, yaw) for x, y, yaw in np.asarray(msg.poses, dtype=float)]
    return t["geometry_msgs/msg/PoseArray"](
        header=ros_header(store, msg.header.stamp_ns, frame), poses=poses
    )


def scan_to_ros(store: Any, msg: ProbeScan) -> Any:
    """Our ProbeScan as ``raspectloc_msgs/msg/RamanScan`` (lossless: spectra as float64)."""
    return store.types[RAMAN_SCAN](
        header=ros_header(store, msg.header.stamp_ns, msg.header.frame),
        stamps_ns=np.asarray(msg.stamps_ns, dtype=np.int64),
        bearings=np.asarray(msg.bearings, dtype=np.float64),
        ranges=np.asarray(msg.ranges, dtype=np.float64),
        axis=np.asarray(msg.axis.wavenumbers, dtype=np.float64),
        spectra=np.asarray(msg.spectra, dtype=np.float64).reshape(-1),
        has_spectrum=np.asarray(msg.has_spectrum, dtype=bool),
        valid=np.zeros(0, dtype=bool) if msg.valid is None else np.asarray(msg.valid, bool),
        temperature_c=np.zeros(0) if msg.temperature_c is None else np.asarray(msg.temperature_c),
        integration_time_s=float(msg.integration_time_s),
        laser_power_mw=float(msg.laser_power_mw),
        probe_id=msg.probe_id,
    )


def lidar_to_ros(store: Any, msg: LidarScan) -> Any:
    """Our LidarScan as ``sensor_msgs/msg/LaserScan`` (evenly spaced angles required)."""
    angles = np.asarray(msg.angles, dtype=np.float64)
    n = angles.shape[0]
    step = float((angles[-1] - angles[0]) / (n - 1)) if n > 1 else 0.0
    if n > 2 and not np.allclose(np.diff(angles), step, rtol=0, atol=1e-9):
        raise RosMessageError("LidarScan: beam angles are not evenly spaced (LaserScan needs it)")
    ranges = np.where(np.isnan(msg.ranges), np.inf, msg.ranges).astype(np.float32)
    return store.types["sensor_msgs/msg/LaserScan"](
        header=ros_header(store, msg.header.stamp_ns, msg.header.frame or msg.sensor_id),
        angle_min=float(angles[0]) if n else 0.0, angle_max=float(angles[-1]) if n else 0.0,
        angle_increment=step, time_increment=0.0, scan_time=0.0,
        range_min=float(msg.range_min), range_max=float(msg.range_max),
        ranges=ranges, intensities=np.zeros(0, dtype=np.float32),
    )  # fmt: skip
