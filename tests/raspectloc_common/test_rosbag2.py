"""rosbag2 export and import: what ROS 2 tools (rosbags, the mcap reader) see in an exported bag,
the map's orientation, the refusals, and reading a bag back as a recording's message stream."""

from __future__ import annotations

import io
import tarfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from raspectloc_common import codec, keys, rosbag2, rosmsgs
from raspectloc_common import messages as m
from raspectloc_common.geometry import compose, wrap_angle
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.recording import FileAttachment, RecordingWriter, WriterParams
from raspectloc_common.spectra import SpectralAxis

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "recordings" / "0.1.0-hotel-probe36.mcap"
T0 = 1_767_225_600_000_000_000  # receive clock base [ns]
AXIS = SpectralAxis(np.array([400.0, 800.0, 1200.0, 1600.0]))

# The small map: 6 x 4 cells of 0.5 m from (-1, 2); one wall cell at (col 4, row 1), whose
# mirror images (col 1 or row 2) are free, so a flipped grid cannot pass.
WALL = (4, 1)
WALL_XY = (-1.0 + 4.5 * 0.5, 2.0 + 1.5 * 0.5)  # its centre: (1.25, 2.75)
FREE_XY = (-1.0 + 1.5 * 0.5, 2.0 + 2.5 * 0.5)  # cell (1, 2): (-0.25, 3.25)


def small_map() -> MaterialMap:
    legend = np.full((4, 6), -1)
    legend[WALL[1], WALL[0]] = 0
    return MaterialMap(0.5, (-1.0, 2.0, 0.0), legend, [Material("wall", (200, 30, 30), 0)],
                       np.ones((1, AXIS.n)), ["wall"], AXIS)  # fmt: skip


def map_tar(folder: Path) -> FileAttachment:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(folder, arcname=folder.name)
    return FileAttachment("map.tar", "application/x-tar", buf.getvalue())


def odom(i: int) -> m.Odometry:
    cov = np.diag([0.01, 0.02, 0.003]) * (i + 1)
    return m.Odometry(header=m.Header(seq=i, stamp_ns=i * 100_000_000, frame="odom"),
                      pose=m.Pose2D(0.1 * i, 0.05 * i, 0.3 * i),
                      twist=m.Twist2D(0.5, 0.0, 0.1), covariance=cov)  # fmt: skip


def pose(i: int, stamp_ns: int) -> m.PoseEstimate:
    return m.PoseEstimate(header=m.Header(seq=i, stamp_ns=stamp_ns, frame="map"),
                          pose=m.Pose2D(1.0 + 0.1 * i, 2.0, 0.2 - 0.05 * i),
                          covariance=np.diag([0.04, 0.05, 0.01]), particle_count=100,
                          converged=True, update_stamp_ns=stamp_ns + 5)  # fmt: skip


def scan(i: int) -> m.ProbeScan:
    stamps = np.array([0, 1, 2]) * 10_000_000 + i * 1_000_000_000 + 300_000_000
    return m.ProbeScan(header=m.Header(seq=i, stamp_ns=int(stamps[-1]), frame="robot"),
                       stamps_ns=stamps, bearings=np.array([0.0, 1.0, -2.0]),
                       ranges=np.array([0.5, np.nan, 1.25]),
                       spectra=np.arange(12.0).reshape(3, 4) * (i + 1),
                       has_spectrum=np.array([True, False, True]), axis=AXIS,
                       integration_time_s=0.01, laser_power_mw=100.0 * i, probe_id="sim:t",
                       valid=None if i == 0 else np.array([True, True, False]))  # fmt: skip


def lidar(i: int, even: bool = True) -> m.LidarScan:
    angles = np.linspace(-1.0, 1.0, 5) if even else np.array([-1.0, -0.5, 0.1, 0.5, 1.0])
    return m.LidarScan(header=m.Header(seq=i, stamp_ns=i * 100_000_000 + 50, frame="lidar"),
                       angles=angles, ranges=np.array([1.0, np.nan, 2.5, 3.0 + i, 0.7]),
                       range_min=0.1, range_max=10.0, mount=m.Pose2D(0.1, 0.0, 0.0),
                       sensor_id="sim-lidar")  # fmt: skip


def make_recording(path: Path, attachments=()) -> dict[str, list]:
    """A small recording with every exported key (plus what is left out); returns what was
    written per key as (log time, message)."""
    events: list[tuple[int, str, m.Message]] = [(T0 + 1, keys.LOC_POSE, pose(0, 0))]  # no odom yet
    for i in range(20):
        events.append((T0 + i * 100_000_000 + 10, keys.ODOM, odom(i)))
        events.append((T0 + i * 100_000_000 + 20, keys.SIM_TRUTH,
                       m.Truth(header=m.Header(seq=i, stamp_ns=i * 100_000_000, frame="map"),
                               pose=m.Pose2D(0.1 * i, 7.5, -3.0 + 0.3 * i))))  # fmt: skip
        events.append((T0 + i * 100_000_000 + 30, keys.SIM_CLOCK,
                       m.Clock(header=m.Header(seq=i), sim_time_ns=i * 100_000_000)))  # fmt: skip
    for i in range(1, 4):
        events.append((T0 + i * 500_000_000 + 40, keys.LOC_POSE, pose(i, i * 500_000_000 + 7)))
    for i in range(2):
        events.append((T0 + i * 1_000_000_000 + 350_000_000, keys.PROBE_SCAN, scan(i)))
        cloud = m.ParticleCloud(header=m.Header(seq=i, stamp_ns=i * 1_000_000_000, frame="map"),
                                poses=np.array([[1.0, 2.0, 0.5], [1.5, 2.5, -3.0]]) + i,
                                weights=np.array([0.25, 0.75]))  # fmt: skip
        events.append((T0 + i * 1_000_000_000 + 360_000_000, keys.LOC_PARTICLES, cloud))
    for i in range(3):
        events.append((T0 + i * 100_000_000 + 60, keys.LIDAR_SCAN, lidar(i, even=i != 1)))
    events.sort(key=lambda e: e[0])
    sent: dict[str, list] = {}
    with RecordingWriter(path, WriterParams(), root="rsl/robot", attachments=attachments) as w:
        for t, key, msg in events:
            w.write(key, msg.ENCODING, codec.encode(msg), t, msg.header.stamp_ns)
            sent.setdefault(key, []).append((t, msg))
        w.write(keys.ODOM, m.Odometry.ENCODING, b"\xc1 not msgpack", T0 + 3_000_000_000, 0)
    return sent


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(recording's messages by key, export result, bag folder, map folder)."""
    tmp = tmp_path_factory.mktemp("bag")
    map_dir = small_map().save(tmp / "small_map")
    sent = make_recording(tmp / "rec.mcap", attachments=[map_tar(map_dir)])
    result = rosbag2.export_rosbag2(tmp / "rec.mcap", tmp / "bag")
    return sent, result, tmp / "bag", map_dir


def read_bag(bag: Path) -> dict[str, list]:
    """topic -> [(bag time, decoded message)] through rosbags alone (the embedded types)."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def xyyaw(p) -> np.ndarray:
    return np.array([p.position.x, p.position.y, rosmsgs.yaw_of(p.orientation)])


def test_result_counts_what_was_written_and_left_out(exported):
    sent, result, bag, _ = exported
    assert result.counts == {
        "/map": 1, "/amcl_pose": 4, "/odom": 20, "/sim/truth": 20, "/scan": 2, "/tf": 3,
        "/raman_scan": 2, "/particle_cloud": 2,
    }  # fmt: skip
    assert result.read == sum(len(v) for v in sent.values()) + 1
    assert result.not_exported == Counter({keys.SIM_CLOCK: 20})
    assert result.poses_without_tf == 1
    skipped = {key: reason for key, reason in result.skipped}
    assert set(skipped) == {keys.ODOM, keys.LIDAR_SCAN} and sum(result.skipped.values()) == 2
    assert skipped[keys.ODOM].startswith("undecodable")
    assert "not evenly spaced" in skipped[keys.LIDAR_SCAN]
    assert result.map_source == "map.tar attached to rec.mcap" and not result.damage
    assert sorted(p.name for p in bag.iterdir()) == ["bag.mcap", "metadata.yaml"]
    assert not [p for p in bag.parent.iterdir() if p.name.startswith(".bag.")]  # staging gone


def test_rosbags_reads_every_topic_with_the_recorded_values(exported):
    sent, result, bag, _ = exported
    got = read_bag(bag)
    assert {t: len(v) for t, v in got.items()} == result.counts
    log_times = {key: [t for t, _ in v] for key, v in sent.items()}

    for (t, ros), (log, ours) in zip(got["/odom"], sent[keys.ODOM], strict=True):
        assert t == log and rosmsgs.stamp_of(ros.header) == ours.header.stamp_ns
        assert (ros.header.frame_id, ros.child_frame_id) == ("odom", "base_link")
        want = [ours.pose.x, ours.pose.y, float(wrap_angle(ours.pose.yaw))]
        np.testing.assert_allclose(xyyaw(ros.pose.pose), want, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rosmsgs.planar_covariance(ros.pose.covariance),
                                   ours.covariance, rtol=0, atol=1e-15)  # fmt: skip
        assert (ros.twist.twist.linear.x, ros.twist.twist.angular.z) == (0.5, 0.1)

    for (t, ros), (log, ours) in zip(got["/amcl_pose"], sent[keys.LOC_POSE], strict=True):
        assert t == log and rosmsgs.stamp_of(ros.header) == ours.header.stamp_ns
        want = [ours.pose.x, ours.pose.y, ours.pose.yaw]
        np.testing.assert_allclose(xyyaw(ros.pose.pose), want, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(
            rosmsgs.planar_covariance(ros.pose.covariance), ours.covariance
        )

    # /tf: map -> odom such that correction ⊕ odom(newest at or before the stamp) = the pose
    odoms = [o for _, o in sent[keys.ODOM]]
    poses = [p for _, p in sent[keys.LOC_POSE]][1:]  # the first came before any odometry
    assert [t for t, _ in got["/tf"]] == log_times[keys.LOC_POSE][1:]
    for (_, tf), ours in zip(got["/tf"], poses, strict=True):
        (tr,) = tf.transforms
        assert (tr.header.frame_id, tr.child_frame_id) == ("map", "odom")
        assert rosmsgs.stamp_of(tr.header) == ours.header.stamp_ns
        base = max((o for o in odoms if o.header.stamp_ns <= ours.header.stamp_ns),
                   key=lambda o: o.header.stamp_ns)  # fmt: skip
        correction = [tr.transform.translation.x, tr.transform.translation.y,
                      rosmsgs.yaw_of(tr.transform.rotation)]  # fmt: skip
        back = compose(correction, [base.pose.x, base.pose.y, base.pose.yaw])
        want = [ours.pose.x, ours.pose.y, ours.pose.yaw]
        np.testing.assert_allclose(back, want, rtol=0, atol=1e-12)

    for (t, ros), (log, ours) in zip(got["/raman_scan"], sent[keys.PROBE_SCAN], strict=True):
        assert t == log
        assert rosmsgs.scan_from_ros(ros) == m.ProbeScan(**{
            **{f: getattr(ours, f) for f in ours.__dataclass_fields__},
            "header": m.Header(stamp_ns=ours.header.stamp_ns, frame="robot"),
        })  # fmt: skip

    for (t, ros), (log, ours) in zip(got["/particle_cloud"], sent[keys.LOC_PARTICLES], strict=True):
        assert t == log and ros.header.frame_id == "map"
        poses_back = np.array([xyyaw(p) for p in ros.poses])
        np.testing.assert_allclose(poses_back, np.c_[ours.poses[:, :2], wrap_angle(ours.poses[:, 2])],
                                   rtol=0, atol=1e-12)  # fmt: skip

    even = [(t, s) for t, s in sent[keys.LIDAR_SCAN] if s.header.seq != 1]
    for (t, ros), (log, ours) in zip(got["/scan"], even, strict=True):
        assert t == log and rosmsgs.stamp_of(ros.header) == ours.header.stamp_ns
        back = rosmsgs.lidar_from_ros(ros, ours.mount)
        np.testing.assert_allclose(back.angles, ours.angles, rtol=0, atol=1e-12)
        np.testing.assert_allclose(back.ranges, ours.ranges, rtol=1e-7)  # float32 in LaserScan
        assert np.isnan(back.ranges[1]) and ros.header.frame_id == "lidar"

    for (t, ros), (log, ours) in zip(got["/sim/truth"], sent[keys.SIM_TRUTH], strict=True):
        assert t == log and rosmsgs.stamp_of(ros.header) == ours.header.stamp_ns
        want = [ours.pose.x, ours.pose.y, float(wrap_angle(ours.pose.yaw))]
        np.testing.assert_allclose(xyyaw(ros.pose), want, rtol=0, atol=1e-12)

    ((t_map, grid),) = got["/map"]
    assert t_map == min(min(v) for v in log_times.values())  # before everything else


def test_the_occupancy_grid_has_the_wall_where_the_map_has_it(exported):
    _, _, bag, map_dir = exported
    ((_, grid),) = read_bag(bag)["/map"]
    info = grid.info
    assert (info.width, info.height) == (6, 4) and info.resolution == pytest.approx(0.5)
    assert (info.origin.position.x, info.origin.position.y) == (-1.0, 2.0)
    assert grid.header.frame_id == "map"
    data = np.asarray(grid.data)

    def at(x: float, y: float) -> int:  # ROS's rule: row-major from cell (0, 0) at the origin
        col = int(np.floor((x - info.origin.position.x) / info.resolution))
        row = int(np.floor((y - info.origin.position.y) / info.resolution))
        return int(data[row * info.width + col])

    assert at(*WALL_XY) == 100 and at(*FREE_XY) == 0
    assert int((data == 100).sum()) == 1 and int((data == 0).sum()) == 23
    loaded = MaterialMap.load(map_dir)  # the map's own lookup agrees (through its PNG)
    assert not loaded.is_free_at(np.array([WALL_XY]))[0]
    assert loaded.is_free_at(np.array([FREE_XY]))[0]


def test_the_mcap_reader_sees_a_ros2_bag(exported):
    from mcap.reader import make_reader

    _, result, bag, _ = exported
    with open(bag / "bag.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(result.counts)
        assert {c.message_encoding for c in channels.values()} == {"cdr"}
        schemas = {summary.schemas[c.schema_id].name: summary.schemas[c.schema_id]
                   for c in channels.values()}  # fmt: skip
        assert {s.encoding for s in schemas.values()} == {"ros2msg"}
        assert set(schemas) == set(result.types.values())
        raman = schemas[rosmsgs.RAMAN_SCAN].data.decode()
        assert raman.startswith(rosmsgs.RAMAN_SCAN_MSG) and "MSG: std_msgs/Header" in raman
        stats = summary.statistics.channel_message_counts
        assert {c.topic: stats[cid] for cid, c in summary.channels.items()} == result.counts
        assert sum(1 for _ in reader.iter_messages()) == result.written


def test_the_0_1_0_fixture_exports(tmp_path):
    result = rosbag2.export_rosbag2(FIXTURE, tmp_path / "bag", distribution="kilted")
    assert result.counts == {"/sim/truth": 211, "/odom": 351, "/raman_scan": 7,
                             "/amcl_pose": 5, "/tf": 5}  # fmt: skip
    assert result.not_exported == Counter({keys.SIM_CLOCK: 358, keys.LOC_DIAGNOSTICS: 1})
    assert not result.skipped and result.map_source == ""  # 0.1.0 attached no map
    got = read_bag(tmp_path / "bag")
    assert {t: len(v) for t, v in got.items()} == result.counts
    scans = [s for _, s in got["/raman_scan"]]
    assert all(len(s.spectra) == 36 * 512 and s.probe_id == "sim:probe36" for s in scans)


def test_an_existing_out_is_refused_unless_forced(tmp_path):
    make_recording(tmp_path / "rec.mcap")
    out = tmp_path / "bag"
    out.mkdir()
    (out / "metadata.yaml").write_text("old\n")
    (out / "stale.mcap").write_text("old\n")
    with pytest.raises(rosbag2.RosbagError, match=r"bag: exists already \(use --force"):
        rosbag2.export_rosbag2(tmp_path / "rec.mcap", out)
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "stale.mcap"]
    rosbag2.export_rosbag2(tmp_path / "rec.mcap", out, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["bag.mcap", "metadata.yaml"]
    assert "/odom" in read_bag(out)
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("x")
    with pytest.raises(rosbag2.RosbagError, match="not a rosbag2 bag.*left alone"):
        rosbag2.export_rosbag2(tmp_path / "rec.mcap", precious, force=True)
    assert (precious / "thesis.tex").read_text() == "x"
    with pytest.raises(rosbag2.RosbagError, match="is the recording itself"):
        rosbag2.export_rosbag2(tmp_path / "rec.mcap", tmp_path / "rec.mcap", force=True)


def test_a_damaged_recording_exports_what_came_before_the_damage(tmp_path):
    make_recording(tmp_path / "rec.mcap")
    data = (tmp_path / "rec.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) - 200])  # summary and footer gone
    result = rosbag2.export_rosbag2(tmp_path / "cut.mcap", tmp_path / "bag")
    assert "cut.mcap" in result.damage and result.read > 0
    assert {t: len(v) for t, v in read_bag(tmp_path / "bag").items()} == result.counts


def test_read_back_gives_the_recordings_messages(exported):
    sent, _, bag, _ = exported
    skipped: Counter = Counter()
    back = list(rosbag2.read_rosbag2(bag, lidar_mount=(0.1, 0.0, 0.0), skipped=skipped))
    assert not skipped
    by: dict[str, list] = {}
    for d in back:
        by.setdefault(d.topic, []).append(d)
    assert set(by) == {keys.ODOM, keys.PROBE_SCAN, keys.LIDAR_SCAN, keys.SIM_TRUTH}
    for d, (log, ours) in zip(by[keys.ODOM], sent[keys.ODOM], strict=True):
        assert d.log_time_ns == log and d.message.header == ours.header  # seq: index on key
        assert d.message.twist == ours.twist
        np.testing.assert_allclose(d.message.covariance, ours.covariance, rtol=0, atol=1e-15)
    for d, (_, ours) in zip(by[keys.PROBE_SCAN], sent[keys.PROBE_SCAN], strict=True):
        assert d.message == ours
    lidar_sent = [s for _, s in sent[keys.LIDAR_SCAN] if s.header.seq != 1]
    for d, ours in zip(by[keys.LIDAR_SCAN], lidar_sent, strict=True):
        assert d.message.mount == ours.mount and d.message.header.frame == "lidar"
        np.testing.assert_allclose(d.message.ranges, ours.ranges, rtol=1e-7)
    for d, (_, ours) in zip(by[keys.SIM_TRUTH], sent[keys.SIM_TRUTH], strict=True):
        assert d.message.header == ours.header
        np.testing.assert_allclose(d.message.pose.yaw, wrap_angle(ours.pose.yaw), atol=1e-12)
    only = list(rosbag2.read_rosbag2(bag, [keys.SIM_TRUTH]))
    assert [d.topic for d in only] == [keys.SIM_TRUTH] * 20


def _bag_with_two_odometry_topics(path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = rosmsgs.typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, x in (("/wheel/odom", 1.0), ("/odometry/filtered", 2.0)):
            conn = w.add_connection(topic, rosbag2.ODOMETRY, typestore=store)
            msg = m.Odometry(header=m.Header(stamp_ns=5, frame="odom"), pose=m.Pose2D(x, 0, 0))
            ros = rosmsgs.odometry_to_ros(store, msg, base_frame="base_footprint")
            w.write(conn, 10, store.serialize_cdr(ros, rosbag2.ODOMETRY))


def test_a_type_on_several_topics_needs_a_choice(tmp_path):
    bag = tmp_path / "two"
    _bag_with_two_odometry_topics(bag)
    with pytest.raises(rosbag2.RosbagError, match="several topics could be odom"):
        list(rosbag2.read_rosbag2(bag))
    (d,) = rosbag2.read_rosbag2(bag, topics={keys.ODOM: "/wheel/odom"})
    assert d.message.pose.x == 1.0 and d.message.header.frame == "odom"  # frames as given


def test_bad_bag_folders_name_the_path(tmp_path, exported):
    _, _, bag, _ = exported
    with pytest.raises(rosbag2.RosbagError, match=r"none: no such rosbag2 bag"):
        list(rosbag2.read_rosbag2(tmp_path / "none"))
    (tmp_path / "plain").mkdir()
    with pytest.raises(rosbag2.RosbagError, match=r"plain: not a rosbag2 bag \(the folder has no"):
        list(rosbag2.read_rosbag2(tmp_path / "plain"))
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "metadata.yaml").write_bytes((bag / "metadata.yaml").read_bytes())
    data = (bag / "bag.mcap").read_bytes()
    (cut / "bag.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(rosbag2.RosbagError, match=rf"{cut}: not a readable rosbag2 bag"):
        list(rosbag2.read_rosbag2(cut))


def test_the_docs_show_the_current_raman_scan_definition():
    text = (REPO / "docs" / "rosbag2.md").read_text()
    assert f"```\n{rosmsgs.RAMAN_SCAN_MSG}```" in text
