"""rmw_zenoh's formats (raspectloc_common.ros2) and the ROS 2 message conversions (rosmsgs),
against values documented by rmw_zenoh and against code we did not write (rosbags, zenoh-ext's
serialiser, scipy's rotations)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rosbags")

import zenoh.ext as zext  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from raspectloc_common import ros2, rosmsgs  # noqa: E402
from raspectloc_common.errors import ConfigError  # noqa: E402
from raspectloc_common.messages import (  # noqa: E402
    Header,
    LidarScan,
    Odometry,
    Pose2D,
    PoseEstimate,
    ProbeScan,
    Twist2D,
)
from raspectloc_common.spectra import SpectralAxis  # noqa: E402

# The values seen in rmw_zenoh keys for Jazzy (../shared/notes/ros2-rmw-zenoh.md); recomputed
# here from the message definitions by rosbags for every supported distribution.
DOCUMENTED = {
    "nav_msgs/msg/Odometry":
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "geometry_msgs/msg/PoseWithCovarianceStamped":
        "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    "tf2_msgs/msg/TFMessage":
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}  # fmt: skip


@pytest.mark.parametrize("distribution", rosmsgs.DISTRIBUTIONS)
def test_type_hashes_are_computed_from_the_definitions(distribution):
    store = rosmsgs.typestore(distribution)
    for typename, documented in DOCUMENTED.items():
        assert store.hash_rihs01(typename) == documented
    raman = store.hash_rihs01(rosmsgs.RAMAN_SCAN)
    assert raman.startswith("RIHS01_") and len(raman) == 7 + 64


def test_data_keys_as_design_md_writes_them():
    h = DOCUMENTED["nav_msgs/msg/Odometry"]
    assert ros2.topic_key(0, "/odom", "nav_msgs/msg/Odometry", h) == (
        f"0/odom/nav_msgs::msg::dds_::Odometry_/{h}"
    )
    assert ros2.topic_key(7, "/robot1/odom/", "nav_msgs/msg/Odometry", h).startswith(
        "7/robot1/odom/nav_msgs::msg::dds_::Odometry_/"
    )
    assert ros2.dds_type("tf2_msgs/msg/TFMessage") == "tf2_msgs::msg::dds_::TFMessage_"


def test_attachment_is_zenoh_ext_serialisation_of_seq_stamp_gid():
    gid = bytes(range(16))
    ours = ros2.Attachment(3, 1_700_000_000_123_456_789, gid).encode()
    reference = zext.z_serialize(
        (zext.Int64(3), zext.Int64(1_700_000_000_123_456_789), gid)
    ).to_bytes()
    assert ours == reference and len(ours) == 33
    assert ros2.Attachment.decode(reference) == ros2.Attachment(3, 1_700_000_000_123_456_789, gid)
    with pytest.raises(ros2.AttachmentError, match="33 bytes"):
        ros2.Attachment.decode(b"sequence_number=1")
    with pytest.raises(ros2.AttachmentError, match="length byte 15"):
        ros2.Attachment.decode(reference[:16] + b"\x0f" + reference[17:])
    with pytest.raises(ValueError, match="16 bytes"):
        ros2.Attachment(1, 0, b"short").encode()


@pytest.mark.parametrize(
    ("qos", "text"),
    [
        (ros2.Qos(depth=10), "::,10:,:,:,,"),
        (ros2.Qos(reliable=False, depth=5), "2::,5:,:,:,,"),
        (ros2.Qos(transient_local=True, depth=1), ":1:,1:,:,:,,"),
        (ros2.Qos(depth=42), "::,:,:,:,,"),  # every policy at rmw_zenoh's default
        (ros2.Qos(keep_all=True, depth=42), "::2,:,:,:,,"),
    ],
)
def test_qos_strings(qos, text):
    assert qos.keyexpr() == text


def test_liveliness_tokens():
    assert ros2.node_token(0, "abc123", 4, "/", "/", "loc") == "@ros2_lv/0/abc123/4/4/NN/%/%/loc"
    token = ros2.entity_token(
        2, "abc123", 4, 9, "MP", "/", "/robot1", "loc", "/robot1/amcl_pose",
        "geometry_msgs/msg/PoseWithCovarianceStamped", "RIHS01_x", ros2.QOS_LATCHED,
    )  # fmt: skip
    assert token == (
        "@ros2_lv/2/abc123/4/9/MP/%/%robot1/loc/%robot1%amcl_pose/"
        "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/RIHS01_x/:1:,1:,:,:,,"
    )
    with pytest.raises(ValueError, match="MP"):
        ros2.entity_token(0, "z", 1, 2, "XX", "/", "/", "n", "/t", "a/msg/B", "h", ros2.QOS_DEFAULT)
    with pytest.raises(ValueError, match="empty"):
        ros2.node_token(0, "z", 1, "", "/", "n")


def test_domain_and_parameters(monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert ros2.Ros2Params().domain == 0
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert ros2.Ros2Params().domain == 42 and ros2.Ros2Params(domain_id=3).domain == 3
    monkeypatch.setenv("ROS_DOMAIN_ID", "many")
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID"):
        ros2.domain_from_env()
    monkeypatch.setenv("ROS_DOMAIN_ID", "300")
    with pytest.raises(ConfigError, match="0..232"):
        ros2.domain_from_env()
    with pytest.raises(ValueError, match="distribution"):
        ros2.Ros2Params(distribution="humble")
    with pytest.raises(ValueError, match="node"):
        ros2.Ros2Params(node="my node")
    with pytest.raises(ConfigError, match="namespace"):
        ros2.Ros2Params(namespace="robot1")
    with pytest.raises(ConfigError, match="not a ROS name"):
        ros2.check_topic("/odom/2d")


def test_yaw_of_a_quaternion_matches_scipy():
    rng = np.random.default_rng(0)
    for q in Rotation.random(50, random_state=rng).as_quat():  # x, y, z, w
        quat = rosmsgs.typestore().types["geometry_msgs/msg/Quaternion"](*q)
        expected = Rotation.from_quat(q).as_euler("ZYX")[0]
        assert rosmsgs.yaw_of(quat) == pytest.approx(expected, abs=1e-9)
    assert rosmsgs.yaw_of(rosmsgs.quaternion(rosmsgs.typestore(), 3.0)) == pytest.approx(3.0)


def test_covariance_layout_is_x_y_yaw_of_the_6x6():
    cov3 = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    full = rosmsgs.full_covariance(cov3).reshape(6, 6)
    assert full[0, 0] == 1.0 and full[1, 1] == 2.0 and full[5, 5] == 3.0 and full[0, 5] == 0.2
    assert full[2, 2] == full[3, 3] == full[4, 4] == 0.0
    np.testing.assert_array_equal(rosmsgs.planar_covariance(full.reshape(36)), cov3)


def _cdr(store, msg, typename):
    data = bytes(store.serialize_cdr(msg, typename))
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
    return store.deserialize_cdr(data, typename)


def test_odometry_and_pose_round_trips_and_frames():
    store = rosmsgs.typestore()
    ours = Odometry(header=Header(stamp_ns=12_345_678_901_234, frame="odom"),
                    pose=Pose2D(1.5, -2.0, 0.7), twist=Twist2D(0.3, 0.0, 0.1),
                    covariance=np.diag([0.01, 0.02, 0.03]))  # fmt: skip
    back = rosmsgs.odometry_from_ros(_cdr(store, rosmsgs.odometry_to_ros(store, ours),
                                          "nav_msgs/msg/Odometry"))  # fmt: skip
    assert back.header.stamp_ns == ours.header.stamp_ns
    assert (back.pose.x, back.pose.y) == (1.5, -2.0)
    assert back.pose.yaw == pytest.approx(0.7, abs=1e-15)
    np.testing.assert_array_equal(back.covariance, ours.covariance)
    assert back.twist == ours.twist
    with pytest.raises(rosmsgs.FrameMismatch, match="child_frame_id: frame 'base_link'"):
        rosmsgs.odometry_from_ros(rosmsgs.odometry_to_ros(store, ours), base_frame="base_footprint")
    est = PoseEstimate(header=Header(stamp_ns=5, frame="map"), pose=Pose2D(1.0, 2.0, -3.0),
                       covariance=np.diag([0.1, 0.2, 0.3]), particle_count=10, converged=True,
                       update_stamp_ns=6)  # fmt: skip
    stamp, pose, cov = rosmsgs.pose_from_ros(
        _cdr(store, rosmsgs.pose_to_ros(store, est), "geometry_msgs/msg/PoseWithCovarianceStamped")
    )
    assert stamp == 5 and pose == pytest.approx([1.0, 2.0, -3.0])
    np.testing.assert_array_equal(cov, est.covariance)
    with pytest.raises(rosmsgs.FrameMismatch):
        rosmsgs.pose_from_ros(rosmsgs.pose_to_ros(store, est, frame="odom"))


def test_laser_scan_to_lidar_scan():
    store = rosmsgs.typestore()
    msg = store.types["sensor_msgs/msg/LaserScan"](
        header=rosmsgs.ros_header(store, 7, "laser"), angle_min=-math.pi / 2, angle_max=math.pi / 2,
        angle_increment=math.pi / 2, time_increment=0.0, scan_time=0.1, range_min=0.2,
        range_max=10.0, ranges=np.array([0.1, 3.0, np.inf], dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )  # fmt: skip
    scan = rosmsgs.lidar_from_ros(_cdr(store, msg, "sensor_msgs/msg/LaserScan"),
                                  Pose2D(0.1, 0.0, 0.0), frame="laser")  # fmt: skip
    np.testing.assert_allclose(scan.angles, [-math.pi / 2, 0.0, math.pi / 2])
    assert np.isnan(scan.ranges[0]) and scan.ranges[1] == 3.0 and np.isnan(scan.ranges[2])
    assert scan.header.stamp_ns == 7 and scan.mount == Pose2D(0.1, 0.0, 0.0)
    back = rosmsgs.lidar_to_ros(store, scan)
    assert back.angle_increment == pytest.approx(math.pi / 2) and np.isinf(back.ranges[0])
    uneven = LidarScan(header=Header(), angles=np.array([0.0, 0.1, 0.3]),
                       ranges=np.ones(3), range_min=0.0, range_max=5.0)  # fmt: skip
    with pytest.raises(rosmsgs.RosMessageError, match="evenly"):
        rosmsgs.lidar_to_ros(store, uneven)
    msg.range_min = 20.0
    with pytest.raises(rosmsgs.RosMessageError, match="range_min"):
        rosmsgs.lidar_from_ros(msg, Pose2D(0, 0, 0))


def test_raman_scan_round_trip_is_exact():
    store = rosmsgs.typestore()
    rng = np.random.default_rng(1)
    scan = ProbeScan(
        header=Header(seq=3, stamp_ns=9, frame="robot"), stamps_ns=np.array([4, 9]),
        bearings=np.array([0.0, 1.0]), ranges=np.array([1.0, np.nan]),
        spectra=rng.random((2, 5)).astype(np.float32), has_spectrum=np.array([True, False]),
        axis=SpectralAxis.linear(200.0, 1800.0, 5), integration_time_s=0.05,
        laser_power_mw=80.0, probe_id="sim", valid=np.array([True, False]),
    )  # fmt: skip
    back = rosmsgs.scan_from_ros(_cdr(store, rosmsgs.scan_to_ros(store, scan), rosmsgs.RAMAN_SCAN))
    assert back.header.stamp_ns == 9 and back.probe_id == "sim"
    np.testing.assert_array_equal(back.spectra, scan.spectra)
    np.testing.assert_array_equal(back.valid, scan.valid)
    np.testing.assert_array_equal(back.ranges, scan.ranges)
    none_valid = rosmsgs.scan_from_ros(rosmsgs.scan_to_ros(
        store, ProbeScan(**{**scan.__dict__, "valid": None})))  # fmt: skip
    assert none_valid.valid is None
    msg = rosmsgs.scan_to_ros(store, scan)
    msg.spectra = msg.spectra[:-1]
    with pytest.raises(rosmsgs.RosMessageError, match="spectra holds 9 values, expected 2 x 5"):
        rosmsgs.scan_from_ros(msg)
