"""ROS 2 over rmw_zenoh, from Python without ROS: a node on our bus.

A :class:`Ros2Node` makes the services that use it ROS 2 nodes: their publishers and
subscriptions are rmw_zenoh's, on the same Zenoh session as our own keys (a client of our router,
which connects to the ROS router ``rmw_zenohd``; or a client of ``rmw_zenohd`` itself). The engine
never sees it: services convert with ``raspectloc_common.rosmsgs``.

Every format below is rmw_zenoh's as its design document states it (ros2/rmw_zenoh,
docs/design.md; the source it points to in rmw_zenoh_cpp/src/detail/):

- Data keys (design.md, "Topic and Service name mapping to Zenoh key expressions"):
  ``<domain_id>/<fully qualified topic, leading and trailing '/' stripped>/<type>/<type hash>``,
  the type as the DDS-mangled name ``<pkg>::msg::dds_::<Msg>_`` and the hash REP-2016's
  ``RIHS01_<sha256 hex>`` of the type description (``topic_key``; computed by rosbags'
  ``hash_rihs01`` for the distribution, never written by hand).
- Payload (design.md, "Serialization"): CDR, little-endian, with the 4-byte encapsulation
  header ``00 01 00 00`` (rosbags ``serialize_cdr``); no Zenoh encoding is set.
- Attachment (design.md, "Publishers" / attachment_helpers.cpp; the form of rmw_zenoh >= 0.2.4
  for Jazzy, ros2/rmw_zenoh#600 and #601, spring 2025): on every sample, 33 bytes little-endian:
  int64 sequence number (1, 2, ... per publisher), int64 source timestamp [ns since the Unix
  epoch], a length byte 16, the 16-byte publisher GID (``Attachment``). rmw_zenoh drops a sample
  without one; the older form with string labels is not supported.
- Liveliness tokens (design.md, "Graph Cache" / liveliness_utils.cpp): node
  ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>``, publisher and
  subscription ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP|MS/<enclave>/<namespace>/<node>/
  <topic>/<type>/<hash>/<qos>``; every '/' inside a part becomes '%' (so the root namespace
  '/' is '%', '/odom' is '%odom'); the QoS as ``Qos.keyexpr`` writes it (qos.cpp defaults left
  empty). They put our node, publishers and subscriptions in the ROS graph (``ros2 node list``,
  ``ros2 topic info``); data flows without them, but a ROS publisher that waits for subscribers
  waits for them.
- Durability (design.md, "Publishers" / rmw_publisher_data.cpp): a transient-local publisher is
  a zenoh-ext advanced publisher with a cache of ``depth`` samples and publisher detection, and
  for a reliable one sporadic heartbeats every 0.5 s; a transient-local subscription is an
  advanced subscriber that fetches the publishers' caches.
- Connecting (design.md, "Router"): ROS nodes reach each other through ``rmw_zenohd`` on
  ``tcp/localhost:7447``; from Python, a client with multicast scouting off
  (zenoh-python in peer mode against rmw_zenohd receives nothing: ros2/rmw_zenoh#929).

What a subscription receives is checked before any conversion, and each outcome counted
(``Ros2Subscription.counts``; the first of each kind logged): a type hash other than ours
(another distribution) ``wrong_type_hash``; no attachment ``no_attachment``; an attachment of
another form ``bad_attachment``; CDR that does not decode as the type (truncated, another type)
``undecodable``; a sequence number jump per publisher GID ``lost`` (by the size of the gap) and
one not above the last ``reordered``. Only then does the callback see the message.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import os
import re
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from raspectloc_common.bus import Bus, ForeignSample
from raspectloc_common.errors import ConfigError
from raspectloc_common.rosmsgs import DISTRIBUTIONS, typestore

log = logging.getLogger(__name__)

__all__ = [
    "Attachment",
    "Qos",
    "Ros2Node",
    "Ros2Params",
    "domain_from_env",
    "dds_type",
    "node_token",
    "entity_token",
    "topic_key",
]

ADMIN_SPACE = "@ros2_lv"
ATTACHMENT_SIZE = 33
_ATTACHMENT = struct.Struct("<qqB16s")
_GID_LEN = 16
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


# ---------------------------------------------------------------- names and keys


def domain_from_env(default: int = 0) -> int:
    """``ROS_DOMAIN_ID`` as ROS reads it (0..232), ``default`` when unset or empty."""
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not raw:
        return default
    try:
        value = int(raw)
    except ValueError:
        raise ConfigError(f"ROS_DOMAIN_ID: {raw!r} is not an integer") from None
    if not 0 <= value <= 232:
        raise ConfigError(f"ROS_DOMAIN_ID: {value} is outside 0..232")
    return value


def check_topic(topic: str, where: str = "topic") -> str:
    """A fully qualified topic name ('/odom', '/robot1/scan'): '/'-separated ROS names."""
    if not isinstance(topic, str) or not topic.startswith("/") or topic.endswith("/"):
        raise ConfigError(f"{where}: {topic!r} is not a fully qualified ROS topic such as '/odom'")
    for part in topic[1:].split("/"):
        if not _NAME.fullmatch(part):
            raise ConfigError(f"{where}: {topic!r}: {part!r} is not a ROS name")
    return topic


def dds_type(typename: str) -> str:
    """'nav_msgs/msg/Odometry' -> 'nav_msgs::msg::dds_::Odometry_' (rmw_zenoh's type part)."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def topic_key(domain: int, topic: str, typename: str, type_hash: str) -> str:
    """The data key of ``topic`` (design.md: domain / topic stripped of '/' / type / hash)."""
    return f"{domain}/{topic.strip('/')}/{dds_type(typename)}/{type_hash}"


def mangle(name: str) -> str:
    """A name as one liveliness-token part: '/' -> '%' (liveliness_utils.cpp mangle_name)."""
    if not name:
        raise ValueError("an empty name cannot be a token part (rmw_zenoh uses '/' for none)")
    return name.replace("/", "%")


@dataclass(frozen=True)
class Qos:
    """The QoS policies rmw_zenoh puts in a token (deadline, lifespan, liveliness: defaults).

    rmw_zenoh's defaults (qos.cpp) are reliable, volatile, keep last, depth 42; ``keyexpr`` leaves
    a policy empty when it has its default, as rmw_zenoh does.
    """

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10
    keep_all: bool = False

    def keyexpr(self) -> str:
        reliability = "" if self.reliable else "2"  # RMW_QOS_POLICY_RELIABILITY_BEST_EFFORT
        durability = "1" if self.transient_local else ""  # _DURABILITY_TRANSIENT_LOCAL
        history = "2" if self.keep_all else ""  # RMW_QOS_POLICY_HISTORY_KEEP_ALL
        depth = "" if self.depth == 42 else str(self.depth)
        return f"{reliability}:{durability}:{history},{depth}:,:,:,,"


QOS_DEFAULT = Qos()  # rclcpp's default: reliable, volatile, keep last 10
QOS_SENSOR = Qos(reliable=False, depth=5)  # rclcpp::SensorDataQoS
QOS_LATCHED = Qos(transient_local=True, depth=1)  # nav2_amcl's /amcl_pose
QOS_TF = Qos(depth=100)  # tf2_ros::DynamicBroadcasterQoS


def node_token(
    domain: int, zid: str, nid: int, enclave: str, namespace: str, node: str
) -> str:
    """A node's liveliness key (liveliness_utils.cpp: the node's id is its nid)."""
    return "/".join(
        (ADMIN_SPACE, str(domain), zid, str(nid), str(nid), "NN", mangle(enclave),
         mangle(namespace), mangle(node))
    )  # fmt: skip


def entity_token(
    domain: int, zid: str, nid: int, eid: int, kind: str, enclave: str, namespace: str,
    node: str, topic: str, typename: str, type_hash: str, qos: Qos,
) -> str:  # fmt: skip
    """A publisher's (``kind`` 'MP') or subscription's ('MS') liveliness key."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"kind: expected 'MP' or 'MS', got {kind!r}")
    return "/".join(
        (ADMIN_SPACE, str(domain), zid, str(nid), str(eid), kind, mangle(enclave),
         mangle(namespace), mangle(node), mangle(topic), dds_type(typename), type_hash,
         qos.keyexpr())
    )  # fmt: skip


# ---------------------------------------------------------------- attachment


class AttachmentError(ValueError):
    """An attachment that is not rmw_zenoh's 33-byte form."""


@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh's per-sample attachment (see the module docstring)."""

    sequence: int
    source_stamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != _GID_LEN:
            raise ValueError(f"gid: expected {_GID_LEN} bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(self.sequence, self.source_stamp_ns, _GID_LEN, self.gid)

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        if len(data) != ATTACHMENT_SIZE:
            raise AttachmentError(f"expected {ATTACHMENT_SIZE} bytes, got {len(data)}")
        sequence, stamp, length, gid = _ATTACHMENT.unpack(data)
        if length != _GID_LEN:
            raise AttachmentError(f"GID length byte {length}, expected {_GID_LEN}")
        return cls(sequence, stamp, gid)


# ---------------------------------------------------------------- parameters


@dataclass(frozen=True)
class Ros2Params:
    """Which ROS 2 graph to join and as which node."""

    domain_id: int | None = None
    """ROS domain (0..232); None: ``ROS_DOMAIN_ID`` from the environment, else 0."""
    distribution: str = "jazzy"
    """Whose message definitions give the type hashes in the keys: jazzy or kilted."""
    node: str = ""
    """Node name in the ROS graph; empty: the service's own (raspectloc_localiser,
    raspectloc_odometry)."""
    namespace: str = "/"
    """Node namespace ('/' = none); topic names given as absolute are not prefixed with it."""
    enclave: str = "/"
    """SROS2 enclave ('/' = none, as rcl passes it)."""

    def __post_init__(self) -> None:
        if self.domain_id is not None and not (
            isinstance(self.domain_id, int) and 0 <= self.domain_id <= 232
        ):
            raise ValueError(f"domain_id: expected 0..232 or null, got {self.domain_id!r}")
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(
                f"distribution: {self.distribution!r} is not one of {', '.join(DISTRIBUTIONS)}"
            )
        if not (isinstance(self.node, str) and (not self.node or _NAME.fullmatch(self.node))):
            raise ValueError(f"node: {self.node!r} is not a ROS node name")
        if self.namespace != "/":
            check_topic(self.namespace, "namespace")
        if not (isinstance(self.enclave, str) and self.enclave.startswith("/")):
            raise ValueError(f"enclave: {self.enclave!r} must start with '/'")

    @property
    def domain(self) -> int:
        return domain_from_env() if self.domain_id is None else self.domain_id


# ---------------------------------------------------------------- node, publisher, subscription


class _LogOnce:
    """Log the first event of each kind (then only count it)."""

    def __init__(self, where: str) -> None:
        self._where, self._seen, self._lock = where, set(), threading.Lock()

    def __call__(self, kind: str, detail: str) -> None:
        with self._lock:
            if kind in self._seen:
                return
            self._seen.add(kind)
        log.warning("%s: %s (%s; further ones only counted)", self._where, detail, kind)


class Ros2Publisher:
    """Publishes one ROS 2 type on one topic, with rmw_zenoh's attachment on every sample."""

    def __init__(self, node: Ros2Node, topic: str, typename: str, qos: Qos, eid: int) -> None:
        self.topic, self.typename, self.qos = topic, typename, qos
        self.type_hash = node.store.hash_rihs01(typename)
        self.key = topic_key(node.domain, topic, typename, self.type_hash)
        self.token_key = entity_token(
            node.domain, node.bus.zid, node.nid, eid, "MP", node.params.enclave,
            node.params.namespace, node.name, topic, typename, self.type_hash, qos,
        )  # fmt: skip
        # Any stable 16 bytes per publisher do (rmw_zenoh hashes its token key the same way).
        self.gid = hashlib.sha256(self.token_key.encode()).digest()[:_GID_LEN]
        self._store = node.store
        self._lock = threading.Lock()
        self._sequence = 0
        self._publisher = node.bus.foreign_publisher(
            self.key, reliable=qos.reliable, block=qos.keep_all,
            cache_depth=qos.depth if qos.transient_local else 0,
            heartbeat_s=0.5 if qos.transient_local and qos.reliable else None,
        )  # fmt: skip
        self._token = node.bus.foreign_token(self.token_key)

    @property
    def sent(self) -> int:
        return self._sequence

    def publish(self, msg: Any) -> None:
        """Serialise ``msg`` (a rosbags message of this publisher's type) and send it."""
        payload = bytes(self._store.serialize_cdr(msg, self.typename))
        with self._lock:
            self._sequence += 1
            attachment = Attachment(self._sequence, time.time_ns(), self.gid).encode()
            self._publisher.put(payload, attachment)


class Ros2Subscription:
    """Receives one ROS 2 type on one topic, checked as the module docstring says."""

    COUNTERS = ("received", "wrong_type_hash", "no_attachment", "bad_attachment", "undecodable",
                "lost", "reordered", "callback_errors")  # fmt: skip

    def __init__(
        self, node: Ros2Node, topic: str, typename: str, qos: Qos, eid: int,
        callback: Callable[[Any, Attachment], None],
    ) -> None:  # fmt: skip
        self.topic, self.typename, self.qos = topic, typename, qos
        self.type_hash = node.store.hash_rihs01(typename)
        self.key = topic_key(node.domain, topic, typename, self.type_hash)
        self._store, self._callback = node.store, callback
        self._lock = threading.Lock()
        self.counts = dict.fromkeys(self.COUNTERS, 0)
        self._last_seq: dict[bytes, int] = {}
        self._log = _LogOnce(f"ROS 2 {topic} ({typename})")
        # Any hash in the key, so that a publisher of another distribution is seen and counted
        # instead of silently missed.
        pattern = self.key.rsplit("/", 1)[0] + "/*"
        self._sub = node.bus.subscribe_foreign(pattern, self._on_sample, history=qos.transient_local)
        self._token = node.bus.foreign_token(
            entity_token(node.domain, node.bus.zid, node.nid, eid, "MS", node.params.enclave,
                         node.params.namespace, node.name, topic, typename, self.type_hash, qos)
        )  # fmt: skip

    def counters(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def _count(self, kind: str, n: int = 1) -> None:
        with self._lock:
            self.counts[kind] += n

    def _on_sample(self, sample: ForeignSample) -> None:
        hash_part = sample.key.rsplit("/", 1)[-1]
        if hash_part != self.type_hash:
            self._count("wrong_type_hash")
            self._log("wrong_type_hash", f"type hash {hash_part}, expected {self.type_hash} "
                      "(a publisher of another ROS 2 distribution?)")  # fmt: skip
            return
        if sample.attachment is None:
            self._count("no_attachment")
            self._log("no_attachment", "a sample without rmw_zenoh's attachment")
            return
        try:
            attachment = Attachment.decode(sample.attachment)
        except AttachmentError as err:
            self._count("bad_attachment")
            self._log("bad_attachment", f"attachment: {err} (rmw_zenoh before 0.2.4?)")
            return
        try:
            msg = self._store.deserialize_cdr(sample.payload, self.typename)
        except Exception as err:  # rosbags raises several types on bad CDR
            self._count("undecodable")
            self._log("undecodable", f"CDR payload not a {self.typename}: {err}")
            return
        with self._lock:
            last = self._last_seq.get(attachment.gid)
            if last is not None and attachment.sequence <= last:
                self.counts["reordered"] += 1
            else:
                if last is not None and attachment.sequence > last + 1:
                    self.counts["lost"] += attachment.sequence - last - 1
                self._last_seq[attachment.gid] = attachment.sequence
            self.counts["received"] += 1
        try:
            self._callback(msg, attachment)
        except Exception as err:  # a conversion failure: counted by kind, never raised
            self._count("callback_errors")
            self._log(f"callback:{type(err).__name__}", f"{type(err).__name__}: {err}")


class Ros2Node:
    """A ROS 2 node (rmw_zenoh) on an open :class:`Bus`: its token, publishers, subscriptions.

    Everything it declares lives on the bus and is undeclared when the bus closes.
    """

    _nids = itertools.count(1)

    def __init__(self, bus: Bus, params: Ros2Params, default_name: str = "raspectloc") -> None:
        self.bus, self.params = bus, params
        self.name = params.node or default_name
        if not _NAME.fullmatch(self.name):
            raise ConfigError(f"node: {self.name!r} is not a ROS node name")
        self.domain = params.domain
        self.store = typestore(params.distribution)
        self.nid = next(self._nids)
        self._eids = itertools.count(1)
        self.publishers: dict[str, Ros2Publisher] = {}
        self.subscriptions: dict[str, Ros2Subscription] = {}
        self.token_key = node_token(
            self.domain, bus.zid, self.nid, params.enclave, params.namespace, self.name
        )
        self._token = bus.foreign_token(self.token_key)
        log.info("ROS 2 node %s%s on domain %d (%s type hashes)",
                 params.namespace.rstrip("/") + "/", self.name, self.domain,
                 params.distribution)  # fmt: skip

    def resolve(self, topic: str) -> str:
        """A topic name as ROS resolves it: absolute as is, relative under the namespace."""
        if topic.startswith("/"):
            return check_topic(topic)
        return check_topic(self.params.namespace.rstrip("/") + "/" + topic)

    def publisher(self, topic: str, typename: str, qos: Qos = QOS_DEFAULT) -> Ros2Publisher:
        pub = Ros2Publisher(self, self.resolve(topic), typename, qos, next(self._eids))
        self.publishers[pub.topic] = pub
        return pub

    def subscription(
        self, topic: str, typename: str, callback: Callable[[Any, Attachment], None],
        qos: Qos = QOS_DEFAULT,
    ) -> Ros2Subscription:  # fmt: skip
        sub = Ros2Subscription(self, self.resolve(topic), typename, qos, next(self._eids), callback)
        self.subscriptions[sub.topic] = sub
        return sub

    def counters(self, prefix: str = "ros2") -> dict[str, int]:
        """Every subscription's counters and every publisher's sent count, flat, for Diagnostics:
        ``<prefix>_<topic>_<counter>`` with the topic's '/' as '_'."""
        out: dict[str, int] = {}
        for topic, sub in self.subscriptions.items():
            name = topic.strip("/").replace("/", "_")
            out.update({f"{prefix}_{name}_{k}": v for k, v in sub.counters().items()})
        for topic, pub in self.publishers.items():
            out[f"{prefix}_{topic.strip('/').replace('/', '_')}_sent"] = pub.sent
        return out
