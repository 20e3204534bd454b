"""Recordings: MCAP writing, reading with recovery, statistics, splitting, disk errors."""

from __future__ import annotations

import errno
import os

import pytest
from mcap.reader import make_reader

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common import recording as rec
from raspectloc_common.recording import (
    DiskFullError,
    FileAttachment,
    RecordingError,
    RecordingWriter,
    WriterParams,
)


def clock(i: int) -> bytes:
    return codec.encode(m.Clock(header=m.Header(seq=i, stamp_ns=10 * i), sim_time_ns=i))


def odom(i: int) -> bytes:
    return codec.encode(m.Odometry(header=m.Header(seq=i, stamp_ns=7 * i), pose=m.Pose2D(i, 0, 0)))


SMALL_CHUNKS = WriterParams(chunk_size=2048)


def write_file(path, n=200, params=SMALL_CHUNKS, **kwargs):
    """n messages alternating sim/clock and odom, log time 1000 + i ns; returns the list."""
    sent = []
    with RecordingWriter(path, params, root="rsl/t", **kwargs) as w:
        for i in range(n):
            if i % 2:
                topic, enc, data, stamp = keys.ODOM, m.Odometry.ENCODING, odom(i), 7 * i
            else:
                topic, enc, data, stamp = keys.SIM_CLOCK, m.Clock.ENCODING, clock(i), 10 * i
            w.write(topic, enc, data, 1000 + i, stamp)
            sent.append(rec.RecordedMessage(topic, enc, 1000 + i, stamp, data))
    return sent


def test_round_trip_bytes_times_channels_and_summary(tmp_path):
    path = tmp_path / "a.mcap"
    att = FileAttachment("deployment.yaml", "application/yaml", b"services: {}\n")
    sent = write_file(path, attachments=[att], metadata={"extra": {"k": "v"}})
    assert list(rec.iter_raw(path)) == sent
    assert [r.topic for r in rec.iter_raw(path, [keys.ODOM])] == [keys.ODOM] * 100
    decoded = list(rec.iter_messages(path, ["sim/*"]))
    assert decoded[1] == rec.DecodedMessage(keys.SIM_CLOCK, 1002, codec.decode(clock(2)))
    with open(path, "rb") as f:  # the official reader agrees, through the summary
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 200 and summary.statistics.chunk_count > 5
        assert {c.topic: c.message_encoding for c in summary.channels.values()} == {
            keys.SIM_CLOCK: "msgpack",
            keys.ODOM: "msgpack",
        }
        channel = next(c for c in summary.channels.values() if c.topic == keys.ODOM)
        assert channel.metadata == {
            "zenoh_encoding": m.Odometry.ENCODING,
            "zenoh_key": "rsl/t/odom",
            "schema_name": "Odometry",
            "schema_version": "1",
        }
        assert summary.schemas[channel.schema_id].name == "Odometry"
        assert summary.schemas[channel.schema_id].encoding == "jsonschema"
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert rec.channel_summary(path) == {
        (keys.SIM_CLOCK, m.Clock.ENCODING): 100,
        (keys.ODOM, m.Odometry.ENCODING): 100,
    }


def test_info_statistics(tmp_path):
    path = tmp_path / "a.mcap"
    sent = write_file(path, attachments=[FileAttachment("map.tar", "application/x-tar", b"x" * 9)])
    info = rec.read_info(path)
    assert info.complete and not info.damage and info.messages == 200
    assert (info.start_ns, info.end_ns) == (1000, 1199)
    odom_stats = next(t for t in info.topics if t.topic == keys.ODOM)
    assert odom_stats.count == 100
    assert odom_stats.payload_bytes == sum(len(s.data) for s in sent if s.topic == keys.ODOM)
    assert odom_stats.rate_hz == pytest.approx(99 / (198e-9))
    assert info.attachments == (("map.tar", "application/x-tar", 9),)
    assert info.metadata["raspectloc"]["root"] == "rsl/t"
    assert info.to_dict()["topics"][0]["mean_bytes"] > 0


def cut(path, size, out):
    out.write_bytes(path.read_bytes()[:size])
    return out


def test_truncated_anywhere_yields_a_prefix_and_names_the_count(tmp_path):
    path = tmp_path / "a.mcap"
    sent = write_file(path)
    size = path.stat().st_size
    for k, at in enumerate(range(40, size - 1, max(1, size // 37))):
        part = cut(path, at, tmp_path / f"cut{k}.mcap")
        state = rec.ScanState(part)
        got = []
        with pytest.raises(RecordingError, match=r"cut\d+\.mcap: .* messages recovered before it"):
            for r in rec.iter_raw(part, state=state):
                got.append(r)
        assert got == sent[: len(got)] and state.messages == len(got) and not state.complete
        assert rec.read_info(part).messages == len(got)
    # chunks of 2 KiB hold ~20 messages: a cut just before the summary loses nothing
    info = rec.read_info(cut(path, size - 200, tmp_path / "tail.mcap"))
    assert info.messages == 200 and not info.complete


def test_recover_rewrites_a_clean_file(tmp_path):
    path = tmp_path / "a.mcap"
    att = FileAttachment("deployment.yaml", "application/yaml", b"d")
    sent = write_file(path, attachments=[att])
    part = cut(path, path.stat().st_size // 2, tmp_path / "half.mcap")
    state = rec.recover(part, tmp_path / "clean.mcap")
    assert 0 < state.messages < 200 and "truncated" in state.damage
    info = rec.read_info(tmp_path / "clean.mcap")
    assert info.complete and info.messages == state.messages
    assert info.attachments == (("deployment.yaml", "application/yaml", 1),)
    assert info.metadata["recovered"]["messages"] == str(state.messages)
    assert info.metadata["raspectloc"]["root"] == "rsl/t"
    assert list(rec.iter_raw(tmp_path / "clean.mcap")) == sent[: state.messages]
    with pytest.raises(RecordingError, match="other than its input"):
        rec.recover(part, part)


def test_a_corrupt_chunk_stops_reading_there(tmp_path):
    path = tmp_path / "a.mcap"
    sent = write_file(path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside some chunk's compressed data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    info = rec.read_info(bad)
    assert not info.complete and "corrupt chunk" in info.damage
    got = list(rec.iter_raw(bad, allow_damaged=True))
    assert 0 < len(got) < 200 and got == sent[: len(got)]


def test_not_mcap_and_missing_files(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"hello world, not mcap")
    with pytest.raises(RecordingError, match=r"x\.mcap: not an MCAP file"):
        rec.read_info(tmp_path / "x.mcap")
    with pytest.raises(RecordingError, match="cannot open"):
        list(rec.iter_raw(tmp_path / "none.mcap"))
    with pytest.raises(RecordingError, match="no such recording"):
        rec.split_paths(tmp_path / "none.mcap")


def test_refuses_to_overwrite_and_decreasing_log_times(tmp_path):
    path = tmp_path / "a.mcap"
    write_file(path, n=2)
    with pytest.raises(RecordingError, match="exists already"):
        RecordingWriter(path)
    with RecordingWriter(path, WriterParams(overwrite=True)) as w:
        w.write(keys.ODOM, m.Odometry.ENCODING, odom(1), 10, 0)
        with pytest.raises(ValueError, match="log_time_ns: 9 is before the previous 10"):
            w.write(keys.ODOM, m.Odometry.ENCODING, odom(1), 9, 0)
    assert rec.read_info(path).messages == 1


def test_split_by_duration(tmp_path):
    params = WriterParams(chunk_size=2048, split_duration_s=50e-9)  # 50 ns of log time per file
    sent = write_file(tmp_path / "d.mcap", n=200, params=params)
    paths = rec.split_paths(tmp_path / "d.mcap")
    assert [p.name for p in paths] == [f"d_{i:04d}.mcap" for i in range(4)]
    assert not (tmp_path / "d.mcap").exists()
    assert all(rec.read_info(p).complete for p in paths)
    assert [r for p in paths for r in rec.iter_raw(p)] == sent


def test_size_split_really_splits(tmp_path):
    big = b"\x00" * 1  # payload content does not matter to the writer
    params = WriterParams(chunk_size=1024, compression="none", split_size=65536)
    with RecordingWriter(tmp_path / "b.mcap", params) as w:
        for i in range(300):
            w.write("x", "application/octet-stream", big * 1000, i, i)
    paths = rec.split_paths(tmp_path / "b.mcap")
    sizes = [p.stat().st_size for p in paths]
    # a file closes at the first message past the limit: + one chunk + its summary
    assert len(paths) >= 4 and all(size < 65536 + 1024 + 16384 for size in sizes), sizes
    assert sum(rec.read_info(p).messages for p in paths) == 300


def test_flush_interval_closes_old_chunks(tmp_path):
    path = tmp_path / "a.mcap"
    w = RecordingWriter(path, WriterParams(flush_interval_s=1e-6))
    w.write(keys.ODOM, m.Odometry.ENCODING, odom(1), 1, 1)
    w.poll()  # the chunk is older than 1 us: closed and on disk, before close()
    assert rec.read_info(path).messages == 1
    w.close()


def test_disk_full_raises_and_leaves_a_readable_file(tmp_path, monkeypatch):
    path = tmp_path / "a.mcap"
    w = RecordingWriter(path, WriterParams(chunk_size=2048))
    for i in range(100):
        w.write(keys.ODOM, m.Odometry.ENCODING, odom(i), i, i)
    real_write = os.write

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", full)
    with pytest.raises(DiskFullError, match=r"a\.mcap: write failed \(No space left on device\)"):
        for i in range(100, 400):
            w.write(keys.ODOM, m.Odometry.ENCODING, odom(i), i, i)
    monkeypatch.setattr(os, "write", real_write)
    with pytest.raises(RecordingError, match="stopped after an earlier error"):
        w.write(keys.ODOM, m.Odometry.ENCODING, odom(0), 999, 0)
    w.close()
    info = rec.read_info(path)
    assert 50 <= info.messages < 400 and not info.complete


def test_unknown_encodings_are_kept_without_schema(tmp_path):
    path = tmp_path / "a.mcap"
    with RecordingWriter(path) as w:
        w.write("raw", "text/plain", b"hello", 5, 5)
    assert list(rec.iter_raw(path)) == [rec.RecordedMessage("raw", "text/plain", 5, 5, b"hello")]
    skipped = rec.SkippedMessages()
    assert list(rec.iter_messages(path, skipped=skipped)) == []  # skipped, not fatal
    reason = "encoding: expected application/msgpack;raspectloc.<Type>/<version>"
    assert skipped.counts == {("raw", reason): 1}
    assert skipped.listed[0].topic == "raw" and skipped.listed[0].log_time_ns == 5


@pytest.mark.parametrize(
    ("pattern", "topic", "expected"),
    [
        ("**", "probe/scan", True),
        ("probe/*", "probe/scan", True),
        ("*", "probe/scan", False),
        ("**/scan", "probe/scan", True),
        ("sim/**", "sim", True),
        ("odom", "odom", True),
        ("od*", "odom", True),
        ("**", "@health/x", False),
    ],
)
def test_key_matches(pattern, topic, expected):
    assert rec.key_matches(pattern, topic) is expected


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"chunk_size": 10}, "chunk_size"),
        ({"compression": "lz4"}, "compression"),
        ({"flush_interval_s": 0}, "flush_interval_s"),
        ({"split_size": 100}, "split_size"),
        ({"split_duration_s": -1}, "split_duration_s"),
    ],
)
def test_writer_params_reject(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WriterParams(**kwargs)
