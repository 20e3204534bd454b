"""A stand-in ROS 2 node written from rmw_zenoh's documented formats, NOT through our adapter.

What a ROS 2 node on rmw_zenoh puts on Zenoh (ros2/rmw_zenoh docs/design.md, and the notes in
../shared/notes/ros2-rmw-zenoh.md): data keys ``<domain>/<topic>/<pkg>::msg::dds_::<Msg>_/<hash>``,
CDR payloads (rosbags' own serialiser here), the 33-byte attachment (struct here), and
liveliness tokens for its node and endpoints. Written independently of
``raspectloc_common.ros2`` / ``rosmsgs`` so a shared mistake cannot hide: only rosbags (the ROS
type definitions, hashes and CDR) and zenoh are used.
"""

from __future__ import annotations

import hashlib
import math
import struct
import threading
import time
from dataclasses import dataclass

import zenoh
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types


def dds(typename: str) -> str:
    pkg, _msg, name = typename.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def data_key(topic: str, typename: str, domain: int = 0, type_hash: str | None = None) -> str:
    return f"{domain}/{topic.strip('/')}/{dds(typename)}/{type_hash or STORE.hash_rihs01(typename)}"


def parse_attachment(raw: bytes) -> tuple[int, int, bytes]:
    """(sequence, source stamp ns, gid) of a 33-byte attachment; AssertionError otherwise."""
    assert raw is not None and len(raw) == 33, raw
    seq, stamp, length = struct.unpack_from("<qqB", raw)
    assert length == 16
    return seq, stamp, raw[17:]


def parse_token(key: str) -> dict:
    """The parts of an rmw_zenoh liveliness key (liveliness_utils.cpp's layout)."""
    parts = key.split("/")
    assert parts[0] == "@ros2_lv", key
    assert all(parts), f"empty part in {key}"
    names = ["admin", "domain", "zid", "nid", "id", "entity", "enclave", "namespace", "node"]
    out = dict(zip(names, parts, strict=False))
    assert out["entity"] in ("NN", "MP", "MS", "SS", "SC"), key
    if out["entity"] == "NN":
        assert len(parts) == 9 and out["id"] == out["nid"], key
    else:
        assert len(parts) == 13, key
        out.update(topic=parts[9].replace("%", "/"), type=parts[10], hash=parts[11], qos=parts[12])
        qos = parts[12].split(":")
        assert len(qos) == 6 and len(qos[2].split(",")) == 2, parts[12]
    for k in ("enclave", "namespace", "node"):
        out[k] = out[k].replace("%", "/")
    int(out["domain"]), int(out["nid"]), int(out["id"])
    assert len(out["zid"]) >= 2 and int(out["zid"], 16) >= 0
    return out


@dataclass
class Received:
    key: str
    payload: bytes
    attachment: bytes | None


class StandInNode:
    """A ROS 2 node: publishes Odometry, LaserScan and /initialpose; subscribes /amcl_pose, /tf.

    A client of ``endpoint`` (the router), multicast scouting off, as ROS nodes reach rmw_zenohd.
    """

    def __init__(self, endpoint: str, name: str = "standin", domain: int = 0) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", f'["{endpoint}"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.domain = domain
        self.zid = str(self.session.zid())
        self.lock = threading.Lock()
        self.received: dict[str, list[Received]] = {
            "/amcl_pose": [], "/tf": [], "/particle_cloud": [], "/raman_scan": []}  # fmt: skip
        self.tokens: list[str] = []
        self._seq: dict[str, int] = {}
        self._entities = []
        lv = self.session.liveliness()
        self._entities.append(lv.declare_token(f"@ros2_lv/{domain}/{self.zid}/0/0/NN/%/%/{name}"))
        self._entities.append(lv.declare_subscriber("@ros2_lv/**", self._on_token, history=True))
        for topic in self.received:
            key = f"{domain}/{topic.strip('/')}/**"
            self._entities.append(self.session.declare_subscriber(key, self._collector(topic)))
        self._pubs: dict[str, zenoh.Publisher] = {}

    def _on_token(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            with self.lock:
                self.tokens.append(str(sample.key_expr))

    def _collector(self, topic: str):
        def on_sample(sample) -> None:
            att = sample.attachment
            with self.lock:
                self.received[topic].append(Received(
                    str(sample.key_expr), sample.payload.to_bytes(),
                    None if att is None else att.to_bytes(),
                ))  # fmt: skip

        return on_sample

    def put_raw(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )
        pub.put(payload, attachment=attachment)

    def publish(self, topic: str, typename: str, msg, *, type_hash: str | None = None,
                attach: bool = True) -> None:  # fmt: skip
        key = data_key(topic, typename, self.domain, type_hash)
        seq = self._seq[key] = self._seq.get(key, 0) + 1
        gid = hashlib.md5(key.encode()).digest()
        attachment = struct.pack("<qqB", seq, time.time_ns(), 16) + gid if attach else None
        self.put_raw(key, bytes(STORE.serialize_cdr(msg, typename)), attachment)

    def close(self) -> None:
        for e in reversed(self._entities):
            e.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self.session.close()


# ---- messages, built from rosbags' classes directly


def header(stamp_ns: int, frame: str):
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                    frame_id=frame)  # fmt: skip


def pose(x: float, y: float, yaw: float):
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                     w=math.cos(yaw / 2)),
    )  # fmt: skip


def odometry(stamp_ns: int, x: float, y: float, yaw: float, frame="odom", child="base_link"):
    import numpy as np

    v3 = T["geometry_msgs/msg/Vector3"]
    return T["nav_msgs/msg/Odometry"](
        header=header(stamp_ns, frame), child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(x, y, yaw), covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=v3(x=0.0, y=0.0, z=0.0),
                                               angular=v3(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36)),
    )  # fmt: skip


def initial_pose(x: float, y: float, yaw: float, sigma=(0.2, 0.2, 0.1), frame="map"):
    import numpy as np

    cov = np.zeros(36)
    cov[0], cov[7], cov[35] = sigma[0] ** 2, sigma[1] ** 2, sigma[2] ** 2
    return T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=header(0, frame),
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(x, y, yaw), covariance=cov),
    )


def yaw(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2))
