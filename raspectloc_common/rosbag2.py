"""rosbag2 bags from recordings, and recordings' messages from rosbag2 bags (docs/rosbag2.md).

Export (``export_rosbag2``): a recording (MCAP of our msgpack payloads) becomes a new rosbag2
folder: ``metadata.yaml`` and one MCAP file (profile ``ros2``, CDR payloads, zstd chunks, each
type's ``ros2msg`` definition embedded) that ``ros2 bag``, Foxglove and rosbags read without our
code. Each message is converted by ``raspectloc_common.rosmsgs`` (``EXPORT_TOPICS``); the map->odom
transform goes to ``/tf`` with every pose, and the map's occupancy to ``/map`` once. Bag times are
the recording's log (receive) times; header stamps stay the messages' own.

Import (``read_rosbag2``): a rosbag2 folder read back as the ``DecodedMessage`` stream that
``recording.iter_messages`` gives for a recording, so the offline runner treats both alike.
Topics are chosen by message type (``IMPORT_TYPES``), so bags recorded by ROS 2 tools work too;
frames are taken from the messages, not checked against ours.
"""

from __future__ import annotations

import bisect
import logging
import os
import shutil
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from raspectloc_common import __version__, codec, keys, rosmsgs
from raspectloc_common import messages as m
from raspectloc_common.errors import CodecError, RaSpectLocError
from raspectloc_common.geometry import compose, inverse
from raspectloc_common.map_archive import MAP_ATTACHMENT, attached_map_archive, load_map_archive
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.recording import (
    DecodedMessage,
    RecordedMessage,
    ScanState,
    iter_raw,
    key_matches,
    split_paths,
)

log = logging.getLogger(__name__)

__all__ = [
    "EXPORT_TOPICS",
    "IMPORT_TYPES",
    "ExportResult",
    "RosbagError",
    "attached_map",
    "describe_skipped",
    "export_rosbag2",
    "is_rosbag2",
    "occupancy_grid",
    "read_rosbag2",
]

BAG_VERSION = 9
"""rosbag2 metadata version written (QoS profiles as lists: what Jazzy and Kilted write)."""
METADATA = "metadata.yaml"

ODOMETRY = "nav_msgs/msg/Odometry"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"

EXPORT_TOPICS: Mapping[str, tuple[str, str]] = MappingProxyType(
    {
        keys.ODOM: ("/odom", ODOMETRY),
        keys.LOC_POSE: ("/amcl_pose", POSE_COV),
        keys.LOC_PARTICLES: ("/particle_cloud", POSE_ARRAY),
        keys.PROBE_SCAN: ("/raman_scan", rosmsgs.RAMAN_SCAN),
        keys.LIDAR_SCAN: ("/scan", LASER_SCAN),
        keys.SIM_TRUTH: ("/sim/truth", POSE_STAMPED),
    }
)
"""Recording key -> (ROS topic, ROS type) of the messages exported one for one."""
TF_TOPIC = "/tf"
MAP_TOPIC = "/map"
MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"

IMPORT_TYPES: Mapping[str, str] = MappingProxyType(
    {ODOMETRY: keys.ODOM, rosmsgs.RAMAN_SCAN: keys.PROBE_SCAN, LASER_SCAN: keys.LIDAR_SCAN}
)
"""ROS type -> recording key, for import. PoseStamped is too generic to go by type: only the
topic ``TRUTH_TOPIC`` becomes ``sim/truth``."""
TRUTH_TOPIC = "/sim/truth"
_DEFAULT_TOPIC = {key: topic for key, (topic, _) in EXPORT_TOPICS.items()}
_PROGRESS_EVERY = 200


class RosbagError(RaSpectLocError):
    """A rosbag2 bag cannot be written or read (names the folder and the cause)."""


# ---------------------------------------------------------------- export


@dataclass
class ExportResult:
    """What ``export_rosbag2`` wrote and left out."""

    path: Path
    distribution: str
    read: int = 0
    """Messages read from the recording (every key)."""
    counts: dict[str, int] = field(default_factory=dict)
    """ROS topic -> messages written, in the order the topics first appeared."""
    types: dict[str, str] = field(default_factory=dict)
    """ROS topic -> ROS type."""
    skipped: Counter[tuple[str, str]] = field(default_factory=Counter)
    """(recording key, reason) -> messages that could not be decoded or converted."""
    not_exported: Counter[str] = field(default_factory=Counter)
    """Recording key -> messages with no ROS 2 counterpart here (sim/clock, diagnostics)."""
    map_source: str = ""
    """Where /map came from ('' = no map: neither --map nor a map.tar attachment)."""
    damage: str = ""
    """The recording's damage ('' = read to its end): the bag holds what came before it."""
    poses_without_tf: int = 0
    """Poses exported without a /tf: no odometry at or before them yet."""

    @property
    def written(self) -> int:
        return sum(self.counts.values())


def export_rosbag2(
    recording: str | Path,
    out: str | Path,
    *,
    distribution: str = "jazzy",
    grid_map: MaterialMap | None = None,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> ExportResult:
    """Write the recording (or its split files) as a new rosbag2 folder ``out``.

    grid_map : published on /map; None = the map attached to the recording (map.tar), if any.
    force : replace an existing ``out`` (only a file, an empty folder or a rosbag2 folder: a
        mistyped path must not delete an unrelated folder). The bag is written beside ``out``
        first and moved into place at the end, so a failed export leaves ``out`` as it was.
    progress : called as ``progress(messages read, messages in the recording)``.
    Messages that cannot be decoded or converted are counted in the result, never raised.
    """
    paths = split_paths(recording)
    out = Path(out)
    _check_out(out, paths, force)
    if distribution not in rosmsgs.DISTRIBUTIONS:
        raise RosbagError(
            f"distribution: {distribution!r} is not one of {', '.join(rosmsgs.DISTRIBUTIONS)}"
        )
    result = ExportResult(out, distribution)
    if grid_map is None:
        grid_map = attached_map(paths[0])
        result.map_source = f"{MAP_ATTACHMENT} attached to {paths[0].name}" if grid_map else ""
    else:
        result.map_source = str(grid_map.source or "the given map")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        bag = staging / out.name
        _write_bag(bag, paths, result, grid_map, progress)
        _replace(out, bag)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return result


def _check_out(out: Path, inputs: list[Path], force: bool) -> None:
    """Refuse an existing ``out`` unless ``force``, and even then one that is not a bag."""
    if any(out.resolve() == p.resolve() for p in inputs):
        raise RosbagError(f"{out}: is the recording itself; choose another output folder")
    if not (out.exists() or out.is_symlink()):
        return
    if not force:
        raise RosbagError(f"{out}: exists already (use --force to replace it)")
    if out.is_dir() and not out.is_symlink():
        if not (out / METADATA).is_file() and any(out.iterdir()):
            raise RosbagError(
                f"{out}: is a folder but not a rosbag2 bag (no {METADATA}); --force replaces "
                "only a bag, a file or an empty folder, so it is left alone"
            )


def _replace(out: Path, bag: Path) -> None:
    """Move the finished bag to ``out``, removing what was there (checked by _check_out)."""
    if out.is_dir() and not out.is_symlink():
        shutil.rmtree(out)
    elif out.exists() or out.is_symlink():
        out.unlink()
    os.replace(bag, out)


class _Bag:
    """The open rosbags Writer, its connections by topic and the counts of the result."""

    def __init__(self, writer: Any, store: Any, result: ExportResult) -> None:
        self.writer = writer
        self.store = store
        self.result = result
        self.connections: dict[str, Any] = {}

    def write(self, topic: str, msgtype: str, msg: Any, log_time_ns: int) -> None:
        conn = self.connections.get(topic) or self._connect(topic, msgtype)
        self.writer.write(conn, int(log_time_ns), self.store.serialize_cdr(msg, msgtype))
        self.result.counts[topic] += 1

    def _connect(self, topic: str, msgtype: str) -> Any:
        msgdef, digest = _definition(self.store, msgtype)
        qos = [_latched_qos()] if topic == MAP_TOPIC else []
        conn = self.writer.add_connection(
            topic, msgtype, msgdef=msgdef, rihs01=digest, offered_qos_profiles=qos
        )
        self.connections[topic] = conn
        self.result.counts[topic] = 0
        self.result.types[topic] = msgtype
        return conn


def _latched_qos() -> Any:
    """Reliable, transient-local, depth 1: how map servers publish /map, so that ``ros2 bag
    play`` offers it to late subscribers (RViz's map display asks for transient-local)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    unset = QosTime(0, 0)  # rmw's "unspecified": the default (infinite) duration
    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
               unset, unset, QosLiveliness.AUTOMATIC, unset, False)  # fmt: skip


def _definition(store: Any, msgtype: str) -> tuple[str, str]:
    """(ros2msg definition, RIHS01 hash). Ours carries RAMAN_SCAN_MSG with its comments (the
    units and meanings are what a reader of the bag needs); others as the typestore makes them."""
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    if msgtype == rosmsgs.RAMAN_SCAN:
        sep = "=" * 80 + "\n"
        _, found, deps = text.partition(sep)
        text = rosmsgs.RAMAN_SCAN_MSG + (sep + deps if found else "")
    return text, store.hash_rihs01(msgtype)


def _write_bag(
    bag: Path,
    paths: list[Path],
    result: ExportResult,
    grid_map: MaterialMap | None,
    progress: Callable[[int, int], None] | None,
) -> None:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.rosbag2 import WriterError as RosbagsWriterError

    store = rosmsgs.typestore(result.distribution)
    total = _message_total(paths)
    try:
        writer = Writer(bag, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.set_custom_data("raspectloc.software_version", __version__)
        writer.set_custom_data("raspectloc.recording", ", ".join(p.name for p in paths))
        writer.set_custom_data("raspectloc.distribution", result.distribution)
        with writer:
            converter = _Converter(_Bag(writer, store, result), grid_map)
            for path in paths:
                state = ScanState(path)
                for raw in iter_raw(path, allow_damaged=True, state=state):
                    result.read += 1
                    converter.add(raw)
                    if progress is not None and result.read % _PROGRESS_EVERY == 0:
                        progress(result.read, max(total, result.read))
                if state.damage:
                    result.damage = state.describe()
                    break  # later split files would leave a gap in time: stop at the damage
    except RosbagsWriterError as err:
        raise RosbagError(f"{result.path}: cannot write the bag: {err}") from err
    except OSError as err:
        raise RosbagError(f"{result.path}: cannot write the bag: {err.strerror or err}") from err
    if progress is not None:
        progress(result.read, max(total, result.read))


def _message_total(paths: list[Path]) -> int:
    """Messages in the recording from the files' summaries (0 when one has none: crashed)."""
    from raspectloc_common.recording import channel_summary

    total = 0
    for p in paths:
        counts = channel_summary(p)
        if counts is None:
            return 0
        total += sum(counts.values())
    return total


class _Converter:
    """Recorded payloads -> ROS messages on the bag, with the state the /tf and /map need."""

    def __init__(self, bag: _Bag, grid_map: MaterialMap | None) -> None:
        self.bag = bag
        self.store = bag.store
        self.grid_map = grid_map
        self.map_written = grid_map is None
        self.odom_stamps: list[int] = []
        self.odom_poses: list[np.ndarray] = []
        self.odom_frame = ODOM_FRAME

    def add(self, raw: RecordedMessage) -> None:
        topic, log_time_ns, result = raw.topic, raw.log_time_ns, self.bag.result
        if not self.map_written:  # publish time = the payload's header stamp (recording.writer)
            self._write_map(raw.publish_time_ns, log_time_ns)
        if topic not in EXPORT_TOPICS:
            result.not_exported[topic] += 1
            return
        try:
            msg = codec.decode(raw.data, codec.type_for_encoding(raw.encoding))
        except CodecError as err:
            result.skipped[(topic, f"undecodable: {_short(err)}")] += 1
            return
        expected = keys.DATA_TYPES[topic]
        if type(msg) is not expected:
            name = type(msg).__name__
            result.skipped[(topic, f"a {name}, not the {expected.__name__} of this key")] += 1
            return
        try:
            self._convert(topic, msg, log_time_ns)
        except (rosmsgs.RosMessageError, ValueError, TypeError) as err:
            result.skipped[(topic, f"not convertible: {_short(err)}")] += 1

    def _convert(self, topic: str, msg: m.Message, log_time_ns: int) -> None:
        ros_topic, msgtype = EXPORT_TOPICS[topic]
        store = self.store
        if topic == keys.ODOM:
            ros = rosmsgs.odometry_to_ros(store, msg, ODOM_FRAME, BASE_FRAME)
            self._remember_odometry(msg)
        elif topic == keys.LOC_POSE:
            ros = rosmsgs.pose_to_ros(store, msg, MAP_FRAME)
        elif topic == keys.LOC_PARTICLES:
            ros = rosmsgs.particles_to_ros(store, msg, MAP_FRAME)
        elif topic == keys.PROBE_SCAN:
            ros = rosmsgs.scan_to_ros(store, msg)
        elif topic == keys.LIDAR_SCAN:
            ros = rosmsgs.lidar_to_ros(store, msg)
        else:
            ros = truth_to_ros(store, msg)
        self.bag.write(ros_topic, msgtype, ros, log_time_ns)
        if topic == keys.LOC_POSE:
            self._write_correction(msg, log_time_ns)

    def _remember_odometry(self, msg: m.Odometry) -> None:
        """Keep odometry sorted by stamp (it may arrive slightly out of order)."""
        stamp = msg.header.stamp_ns
        i = bisect.bisect_right(self.odom_stamps, stamp)
        self.odom_stamps.insert(i, stamp)
        self.odom_poses.insert(i, np.array([msg.pose.x, msg.pose.y, msg.pose.yaw]))
        self.odom_frame = msg.header.frame or ODOM_FRAME

    def _write_correction(self, msg: m.PoseEstimate, log_time_ns: int) -> None:
        """map -> odom = pose ⊕ odom(t)^-1 with the newest odometry at or before the pose's
        stamp, received before it (what the localiser itself had); none before any odometry."""
        i = bisect.bisect_right(self.odom_stamps, msg.header.stamp_ns)
        if i == 0:
            self.bag.result.poses_without_tf += 1
            return
        pose = np.array([msg.pose.x, msg.pose.y, msg.pose.yaw])
        correction = compose(pose, inverse(self.odom_poses[i - 1]))
        tf = rosmsgs.transform_to_ros(
            self.store, msg.header.stamp_ns, MAP_FRAME, self.odom_frame, correction
        )
        self.bag.write(TF_TOPIC, TF_MESSAGE, tf, log_time_ns)

    def _write_map(self, stamp_ns: int, log_time_ns: int) -> None:
        """/map once, before the first message (stamped in that message's clock)."""
        assert self.grid_map is not None
        self.bag.write(MAP_TOPIC, OCCUPANCY_GRID,
                       occupancy_grid(self.store, self.grid_map, stamp_ns), log_time_ns)  # fmt: skip
        self.map_written = True


def _short(err: Exception, limit: int = 120) -> str:
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def truth_to_ros(store: Any, msg: m.Truth, frame: str = MAP_FRAME) -> Any:
    """Our Truth as ``geometry_msgs/msg/PoseStamped`` (its own frame, else ``frame``)."""
    return store.types[POSE_STAMPED](
        header=rosmsgs.ros_header(store, msg.header.stamp_ns, msg.header.frame or frame),
        pose=rosmsgs.ros_pose(store, msg.pose.x, msg.pose.y, msg.pose.yaw),
    )


def occupancy_grid(store: Any, grid_map: MaterialMap, stamp_ns: int, frame: str = MAP_FRAME) -> Any:
    """The map's occupancy as ``nav_msgs/msg/OccupancyGrid``: 100 occupied, 0 free, -1 unknown.

    Both sides agree on the layout, so no flip is needed: MaterialMap rows grow with y from the
    origin (row 0 at the bottom, ``occupied[row, col]``), and ROS's data is row-major from cell
    (0, 0) at ``info.origin`` (the lower-left corner of that cell), x along a row, y across rows.
    """
    t = store.types
    grid = np.zeros(grid_map.occupied.shape, dtype=np.int8)
    grid[grid_map.unknown] = -1
    grid[grid_map.occupied] = 100
    ox, oy, oyaw = grid_map.origin
    info = t["nav_msgs/msg/MapMetaData"](
        map_load_time=rosmsgs.ros_time(store, stamp_ns),
        resolution=float(grid_map.resolution),
        width=int(grid_map.width),
        height=int(grid_map.height),
        origin=rosmsgs.ros_pose(store, ox, oy, oyaw),
    )
    return t[OCCUPANCY_GRID](
        header=rosmsgs.ros_header(store, stamp_ns, frame), info=info, data=grid.reshape(-1)
    )


def attached_map(path: str | Path) -> MaterialMap | None:
    """The material map a recording carries as ``map.tar`` (``raspectloc record --map``), or
    None (``map_archive``: unpacked with tarfile's 'data' filter)."""
    data = attached_map_archive(path)
    if data is None:
        return None
    return load_map_archive(data, f"{path}: attachment {MAP_ATTACHMENT}")


# ---------------------------------------------------------------- import


def is_rosbag2(path: str | Path) -> bool:
    """A rosbag2 bag is a folder holding ``metadata.yaml``."""
    p = Path(path)
    return p.is_dir() and (p / METADATA).is_file()


def read_rosbag2(
    path: str | Path,
    wanted: Iterable[str] | None = None,
    *,
    lidar_mount: tuple[float, float, float] = (0.0, 0.0, 0.0),
    distribution: str = "jazzy",
    topics: Mapping[str, str] | None = None,
    skipped: Counter[tuple[str, str]] | None = None,
) -> Iterator[DecodedMessage]:
    """Messages of a rosbag2 bag as ``(key, bag time, our message)``, in bag-time order.

    wanted : recording keys to keep (as ``recording.iter_raw``'s ``keys``); None = all four.
    lidar_mount : the mount our LidarScan gets (a LaserScan does not carry it; the localiser's
        own ``FilterParams.lidar_mount`` is what it casts with anyway).
    distribution : typestore for bags without embedded definitions (ours always have them).
    topics : key -> ROS topic, to choose when a type is on several topics.
    skipped : counts (key, reason) of messages that could not be converted (else logged).
    Header seq is the message's index on its key. Raises ``RosbagError`` naming ``path`` when
    the folder is no readable bag, or a type is on several topics and none is the default.
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    _check_bag_folder(path)
    counts: Counter[tuple[str, str]] = Counter() if skipped is None else skipped
    try:
        reader = AnyReader([path], default_typestore=rosmsgs.typestore(distribution))
        reader.open()
    except Exception as err:  # rosbags raises its own, yaml, OS and struct errors here
        raise RosbagError(f"{path}: not a readable rosbag2 bag: {_short(err, 300)}") from err
    try:
        plan = _import_plan(reader, path, wanted, topics, lidar_mount)
        yield from _messages(reader, path, plan, counts)
    finally:
        reader.close()
    if skipped is None and counts:
        log.warning("%s: skipped %s", path, describe_skipped(counts))


def _check_bag_folder(path: Path) -> None:
    if not path.exists():
        raise RosbagError(f"{path}: no such rosbag2 bag")
    if not path.is_dir():
        raise RosbagError(f"{path}: not a rosbag2 bag (a bag is a folder with {METADATA})")
    if not (path / METADATA).is_file():
        raise RosbagError(f"{path}: not a rosbag2 bag (the folder has no {METADATA})")


Convert = Callable[[Any, int], m.Message]


def _import_plan(
    reader: Any,
    path: Path,
    wanted: Iterable[str] | None,
    topics: Mapping[str, str] | None,
    lidar_mount: tuple[float, float, float],
) -> dict[str, tuple[str, Convert]]:
    """ROS topic -> (key, converter) for the topics read."""
    patterns = None if wanted is None else list(wanted)
    by_key: dict[str, list[str]] = {}
    for name, info in reader.topics.items():
        is_truth = name == TRUTH_TOPIC and info.msgtype == POSE_STAMPED
        key = keys.SIM_TRUTH if is_truth else IMPORT_TYPES.get(info.msgtype or "")
        if key is not None and (patterns is None or any(key_matches(p, key) for p in patterns)):
            by_key.setdefault(key, []).append(name)
    mount = m.Pose2D(*(float(v) for v in lidar_mount))
    converters: dict[str, Convert] = {
        keys.ODOM: _odometry,
        keys.PROBE_SCAN: _scan,
        keys.LIDAR_SCAN: lambda msg, seq: rosmsgs.lidar_from_ros(msg, mount, seq=seq),
        keys.SIM_TRUTH: _truth,
    }
    plan = {}
    for key, names in by_key.items():
        topic = _choose_topic(path, key, sorted(names), (topics or {}).get(key))
        plan[topic] = (key, converters[key])
    return plan


def _choose_topic(path: Path, key: str, names: list[str], asked: str | None) -> str:
    """The one topic of a type; of several, the asked-for one or our export's default."""
    if asked is not None:
        if asked not in names:
            raise RosbagError(f"{path}: topic {asked!r} for {key} is not in the bag ({names})")
        return asked
    if len(names) == 1:
        return names[0]
    if _DEFAULT_TOPIC[key] in names:
        return _DEFAULT_TOPIC[key]
    raise RosbagError(
        f"{path}: several topics could be {key} ({', '.join(names)}); none is "
        f"{_DEFAULT_TOPIC[key]}, so it is not clear which to read"
    )


def _messages(
    reader: Any, path: Path, plan: dict[str, tuple[str, Convert]], skipped: Counter
) -> Iterator[DecodedMessage]:
    connections = [c for c in reader.connections if c.topic in plan]
    if not connections:
        return  # an empty selection would read every connection
    seq: Counter[str] = Counter()
    stream = reader.messages(connections=connections)
    done = 0
    while True:
        try:
            conn, stamp, raw = next(stream)
        except StopIteration:
            return
        except Exception as err:  # a damaged file: rosbags, zstd and struct errors
            raise RosbagError(
                f"{path}: reading the bag failed after {done} messages: {_short(err, 300)}"
            ) from err
        done += 1
        key, convert = plan[conn.topic]
        try:
            msg = convert(reader.deserialize(raw, conn.msgtype), seq[key])
        except Exception as err:  # rosbags' deserialiser errors, our checks
            skipped[(key, f"{conn.topic}: {_short(err)}")] += 1
            continue
        seq[key] += 1
        yield DecodedMessage(key, int(stamp), msg)


def _odometry(msg: Any, seq: int) -> m.Odometry:
    """Frames as the message names them (odometry_from_ros checks against what we pass)."""
    return rosmsgs.odometry_from_ros(msg, msg.header.frame_id, msg.child_frame_id, seq=seq)


def _scan(msg: Any, seq: int) -> m.ProbeScan:
    scan = rosmsgs.scan_from_ros(msg)
    return replace(scan, header=replace(scan.header, seq=seq))


def _truth(msg: Any, seq: int) -> m.Truth:
    p = msg.pose
    return m.Truth(
        header=m.Header(seq=seq, stamp_ns=rosmsgs.stamp_of(msg.header), frame=msg.header.frame_id),
        pose=m.Pose2D(p.position.x, p.position.y, rosmsgs.yaw_of(p.orientation)),
    )


def describe_skipped(skipped: Mapping[tuple[str, str], int]) -> str:
    """One line: ``N key (reason); ...``."""
    return "; ".join(f"{n} {key} ({reason})" for (key, reason), n in sorted(skipped.items()))
