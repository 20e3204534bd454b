"""The recorder keeps LidarScans on lidar/scan (and only those), readable by our reader and mcap's."""

from __future__ import annotations

import signal
import time

import numpy as np
import zenoh
from mcap.reader import make_reader

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common import recording as rec
from tests.services.recorder.helpers import client, odom, start, stop, wait_for


def lidar_scan(i: int, beams: int = 90) -> m.LidarScan:
    rng = np.random.default_rng(i)
    ranges = rng.uniform(0.2, 11.0, beams)
    ranges[rng.random(beams) < 0.1] = np.nan
    return m.LidarScan(
        header=m.Header(seq=i, stamp_ns=2_000_000_000 + i * 100_000_000, frame="lidar"),
        angles=np.linspace(-np.pi, np.pi, beams, endpoint=False),
        ranges=ranges,
        range_min=0.12,
        range_max=12.0,
        mount=m.Pose2D(0.1, 0.0, 0.0),
        sensor_id="sim-lidar",
    )


def test_lidar_scans_are_recorded_and_read_back(net, tmp_path):
    endpoint, root, hub = net
    out = tmp_path / "lidar.mcap"
    proc = start("record", str(out), endpoint=endpoint, root=root)
    if not wait_for(lambda: hub.alive("recorder", timeout=0.2) or proc.poll() is not None, 15):
        stop(proc, signal.SIGKILL)
        raise AssertionError("recorder did not come up")
    sent = [lidar_scan(i) for i in range(6)]
    with client(endpoint, root) as bus:
        for msg in sent:
            bus.publish(keys.LIDAR_SCAN, msg, block=True)
        # A valid message of the wrong type (the bus itself refuses to publish one).
        wrong = codec.encode(odom(0))
        bus._session.put(
            bus.key(keys.LIDAR_SCAN), wrong, encoding=zenoh.Encoding(m.Odometry.ENCODING)
        )
        bus.publish(keys.ODOM, odom(1), block=True)
        # No signal tells when the recorder has them (as in test_service.py): a short grace.
        time.sleep(0.3)
    code, err = stop(proc)
    assert code == 0, err

    info = rec.read_info(out)
    assert info.complete
    assert {t.topic: t.count for t in info.topics} == {keys.LIDAR_SCAN: 6, keys.ODOM: 1}
    assert info.metadata["recorder_stats"]["rejected/lidar/scan"] == "1"
    got = [d for d in rec.iter_messages(out, [keys.LIDAR_SCAN])]
    assert [d.message for d in got] == sent  # NaN ranges compare equal
    assert all(type(d.message) is m.LidarScan for d in got)

    with out.open("rb") as f:  # the mcap library's own reader, through the summary
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        lidar = channels[keys.LIDAR_SCAN]
        assert summary.statistics.channel_message_counts[lidar.id] == 6
        assert summary.schemas[lidar.schema_id].name == "LidarScan"
        assert lidar.metadata["zenoh_encoding"] == m.LidarScan.ENCODING
        records = list(reader.iter_messages(topics=[keys.LIDAR_SCAN]))
    assert len(records) == 6
    assert [r[2].data for r in records] == [codec.encode(s) for s in sent]
    assert [r[2].publish_time for r in records] == [s.header.stamp_ns for s in sent]
