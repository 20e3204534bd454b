"""The recorder's fsync policy (issue 17, durability): what is forced to the disk, and when.

The writer's system calls are traced at the ``os`` boundary (``os.open``, ``os.write``,
``os.fsync``): with ``fsync='chunk'`` no write() returns with bytes of a closed chunk that are
not yet fsynced, and the folder is fsynced once the new file is in it; 'none' never syncs;
'interval' syncs at most that often. An fsync error stops the writer (and the recorder) as a
write error does, with the file readable up to its last complete chunk.
"""

from __future__ import annotations

import argparse
import errno
import os
from pathlib import Path

import pytest
from mcap.reader import make_reader

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.bus import RawSample
from raspectloc_common.config import from_mapping
from raspectloc_common.recording import (
    DiskFullError,
    RecordingError,
    RecordingWriter,
    WriterParams,
    iter_raw,
)
from services.recorder import cli
from services.recorder.service import Recorder, RecorderParams


def odom(i: int) -> bytes:
    msg = m.Odometry(header=m.Header(seq=i, stamp_ns=i), pose=m.Pose2D(float(i), 0.0, 0.0))
    return codec.encode(msg)


class Trace:
    """Every os.open / os.write / os.fsync of the process while installed, in order."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.events: list[tuple[str, str, int]] = []  # (call, path, bytes)
        self.paths: dict[int, str] = {}
        real_open, real_write, real_fsync = os.open, os.write, os.fsync

        def traced_open(path, flags, *args, **kwargs):
            fd = real_open(path, flags, *args, **kwargs)
            self.paths[fd] = str(path)
            return fd

        def traced_write(fd, data):
            done = real_write(fd, data)
            self.events.append(("write", self.paths.get(fd, "?"), done))
            return done

        def traced_fsync(fd):
            real_fsync(fd)
            self.events.append(("fsync", self.paths.get(fd, "?"), 0))

        monkeypatch.setattr(os, "open", traced_open)
        monkeypatch.setattr(os, "write", traced_write)
        monkeypatch.setattr(os, "fsync", traced_fsync)

    def unsynced(self, path: Path) -> int:
        """Bytes written to ``path`` after its last fsync."""
        n = 0
        for call, p, size in self.events:
            if p == str(path):
                n = 0 if call == "fsync" else n + size
        return n

    def count(self, call: str, path: Path) -> int:
        return sum(1 for c, p, _ in self.events if c == call and p == str(path))


def chunks(path: Path) -> int:
    with open(path, "rb") as f:
        return len(make_reader(f).get_summary().chunk_indexes)


def write_messages(w: RecordingWriter, n: int, trace: Trace | None = None, path=None) -> None:
    for i in range(n):
        w.write(keys.ODOM, m.Odometry.ENCODING, odom(i), 1000 + i, i)
        if trace is not None:
            assert trace.unsynced(path) == 0, f"message {i}: a closed chunk is not fsynced"


def test_chunk_policy_syncs_every_chunk_the_start_and_the_folder(tmp_path, monkeypatch):
    path = tmp_path / "a.mcap"
    trace = Trace(monkeypatch)
    w = RecordingWriter(path, WriterParams(chunk_size=2048))  # fsync='chunk' is the default
    start = trace.events.index(("fsync", str(path), 0))
    assert ("fsync", str(tmp_path), 0) in trace.events[start:], "the folder is not fsynced"
    write_messages(w, 300, trace, path)
    w.close()
    assert trace.unsynced(path) == 0  # the summary and footer too
    n = chunks(path)
    # The start, each chunk closed while writing (all but the last), the close (the last
    # chunk, the summary and the footer together).
    assert n > 10 and trace.count("fsync", path) == 1 + (n - 1) + 1
    assert len(list(iter_raw(path))) == 300


def test_a_chunk_closed_by_poll_is_synced(tmp_path, monkeypatch):
    path = tmp_path / "a.mcap"
    trace = Trace(monkeypatch)
    w = RecordingWriter(path, WriterParams(flush_interval_s=1e-6))
    w.write(keys.ODOM, m.Odometry.ENCODING, odom(1), 1, 1)
    written = trace.count("write", path)
    w.poll()  # the chunk is older than 1 us: written and fsynced before poll returns
    assert trace.count("write", path) > written and trace.unsynced(path) == 0
    w.close()


def test_rolled_files_are_synced_at_the_roll(tmp_path, monkeypatch):
    trace = Trace(monkeypatch)
    params = WriterParams(chunk_size=4096, split_size=64 * 1024)
    with RecordingWriter(tmp_path / "s.mcap", params) as w:
        write_messages(w, 3000)
        paths = list(w.paths)
    assert len(paths) >= 2
    for p in paths:  # a file rolls once a chunk took it past split_size: its chunks all synced
        closing = 1 if p == paths[-1] else 2  # the last one's close writes its last chunk too
        assert trace.unsynced(p) == 0 and trace.count("fsync", p) == chunks(p) + closing, p
    assert trace.count("fsync", tmp_path) == len(paths)  # the folder, once per new file


def test_none_never_syncs_and_writes_the_same_messages(tmp_path, monkeypatch):
    trace = Trace(monkeypatch)
    for name, policy in (("none.mcap", "none"), ("chunk.mcap", "chunk")):
        with RecordingWriter(tmp_path / name, WriterParams(chunk_size=2048, fsync=policy)) as w:
            write_messages(w, 200)
    assert trace.count("fsync", tmp_path / "none.mcap") == 0
    assert trace.count("fsync", tmp_path / "chunk.mcap") == chunks(tmp_path / "chunk.mcap") + 1
    assert trace.count("fsync", tmp_path) == 1  # the folder: for chunk.mcap only
    assert list(iter_raw(tmp_path / "none.mcap")) == list(iter_raw(tmp_path / "chunk.mcap"))


def test_interval_syncs_at_most_that_often(tmp_path, monkeypatch):
    trace = Trace(monkeypatch)
    long, short = tmp_path / "long.mcap", tmp_path / "short.mcap"
    with RecordingWriter(long, WriterParams(chunk_size=2048, fsync="interval",
                                            fsync_interval_s=3600.0)) as w:  # fmt: skip
        write_messages(w, 200)
        w.poll()
        assert trace.unsynced(long) > 0  # closed chunks wait for the interval
    assert trace.count("fsync", long) == 2 and trace.unsynced(long) == 0  # start and close
    params = WriterParams(chunk_size=2048, fsync="interval", fsync_interval_s=1e-9)
    with RecordingWriter(short, params) as w:
        write_messages(w, 200, trace, short)  # an interval shorter than a chunk: each synced


def test_an_fsync_error_stops_the_writer_and_keeps_the_synced_chunks(tmp_path, monkeypatch):
    path = tmp_path / "a.mcap"
    real_fsync, calls = os.fsync, []

    def failing(fd):
        calls.append(fd)
        if len(calls) > 4:  # the start, then three chunks
            raise OSError(errno.EIO, "Input/output error")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", failing)
    w = RecordingWriter(path, WriterParams(chunk_size=2048))
    with pytest.raises(DiskFullError, match=r"a\.mcap: fsync failed \(Input/output error\)"):
        write_messages(w, 1000)
    with pytest.raises(RecordingError, match="stopped after an earlier error"):
        w.write(keys.ODOM, m.Odometry.ENCODING, odom(0), 10**6, 0)
    w.close()
    kept = list(iter_raw(path, allow_damaged=True))  # the failed chunk was written, not synced
    assert 0 < len(kept) < 1000
    assert [r.data for r in kept] == [odom(i) for i in range(len(kept))]


def test_the_recorder_stops_on_an_fsync_error_with_status_1(tmp_path, monkeypatch):
    path, root = tmp_path / "r.mcap", "test/fsync"
    params = RecorderParams(output=str(path), chunk_size=2048)
    writer = RecordingWriter(path, params.writer_params(), root=root)
    real_fsync, calls = os.fsync, []

    def failing(fd):
        calls.append(fd)
        if len(calls) > 3:
            raise OSError(errno.EIO, "Input/output error")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", failing)
    recorder = Recorder(writer, root, params)
    recorder.start()
    for i in range(2000):
        if not recorder.alive:
            break
        recorder.on_sample(RawSample(f"{root}/{keys.ODOM}", odom(i), m.Odometry.ENCODING))
    recorder.stop(10.0)
    writer.close(None)
    assert isinstance(recorder.error, DiskFullError) and recorder.error.exit_status == 1
    assert "r.mcap: fsync failed (Input/output error)" in str(recorder.error)
    kept = list(iter_raw(path, allow_damaged=True))
    assert 0 < len(kept) < 2000 and [r.data for r in kept] == [odom(i) for i in range(len(kept))]


def test_a_folder_that_cannot_be_synced_is_left_as_it_is(tmp_path, monkeypatch):
    real_fsync = os.fsync

    def no_dirs(fd):
        if os.path.isdir(f"/proc/self/fd/{fd}"):
            raise OSError(errno.EINVAL, "Invalid argument")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", no_dirs)
    with RecordingWriter(tmp_path / "a.mcap") as w:
        write_messages(w, 3)
    assert len(list(iter_raw(tmp_path / "a.mcap"))) == 3


def test_policy_params_are_checked_and_reach_the_writer():
    with pytest.raises(ValueError, match="fsync: expected 'chunk', 'interval' or 'none', got 'x'"):
        WriterParams(fsync="x")
    with pytest.raises(ValueError, match="fsync_interval_s: expected > 0"):
        RecorderParams(fsync_interval_s=0.0)
    p = RecorderParams(fsync="interval", fsync_interval_s=2.5).writer_params()
    assert (p.fsync, p.fsync_interval_s) == ("interval", 2.5)
    assert RecorderParams().writer_params().fsync == "chunk"
    yaml_params = from_mapping(RecorderParams, {"fsync": "none"}, "recorder")
    assert yaml_params.fsync == "none"
    with pytest.raises(Exception, match="fsync"):
        from_mapping(RecorderParams, {"fsync": "always"}, "recorder")
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(["out.mcap", "--fsync", "interval", "--fsync-interval", "0.5"])
    built = cli.build_params(args, {})
    assert (built.fsync, built.fsync_interval_s) == ("interval", 0.5)


def test_the_chunk_timer_restarts_when_a_chunk_closes_on_size(tmp_path, monkeypatch):
    # flush_interval_s bounds the age of the open chunk from its own first message: a chunk
    # closed on size must not leave its timer to close the next one early.
    import time
    import types

    from raspectloc_common.recording import writer as writer_module

    now = [0.0]
    clock = types.SimpleNamespace(monotonic=lambda: now[0], time_ns=time.time_ns)
    monkeypatch.setattr(writer_module, "time", clock)
    path = tmp_path / "a.mcap"
    w = RecordingWriter(path, WriterParams(chunk_size=2048, flush_interval_s=1.0, fsync="none"))
    size, i = path.stat().st_size, 0
    while path.stat().st_size == size:  # at t = 0, until a chunk closes on size
        w.write(keys.ODOM, m.Odometry.ENCODING, odom(i), 1000 + i, i)
        i += 1
    now[0] = 0.5
    w.write(keys.ODOM, m.Odometry.ENCODING, odom(i), 1000 + i, i)  # opens the next chunk
    size = path.stat().st_size
    now[0] = 1.2
    w.poll()
    assert path.stat().st_size == size, "a chunk 0.7 s old was closed (flush_interval_s 1 s)"
    now[0] = 1.6
    w.poll()
    assert path.stat().st_size > size
    w.close()
    assert len(list(iter_raw(path))) == i + 1
