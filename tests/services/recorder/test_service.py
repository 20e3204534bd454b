"""Recorder as a subprocess on a loopback router: clean stop, SIGKILL, rejects, full disk."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest
import zenoh

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common import recording as rec
from services.recorder.service import RecorderParams
from tests.services.recorder.helpers import (
    client,
    odom,
    scan,
    start,
    stop,
    wait_for,
)


def recorder(net, *args):
    endpoint, root, hub = net
    proc = start("record", *args, endpoint=endpoint, root=root)
    if not wait_for(lambda: hub.alive("recorder", timeout=0.2) or proc.poll() is not None, 15):
        stop(proc, signal.SIGKILL)
        raise AssertionError("recorder did not come up")
    return proc


def raw_put(bus, key, data, encoding):
    bus._session.put(bus.key(key), data, encoding=zenoh.Encoding(encoding))


def test_records_valid_payloads_counts_rejects_and_excludes(net, tmp_path):
    out = tmp_path / "run.mcap"
    proc = recorder(net, str(out), "--exclude", "^sim/", "--deployment", __file__)
    endpoint, root, _ = net
    with client(endpoint, root) as bus:
        for i in range(20):
            bus.publish(keys.ODOM, odom(i), block=True)
            bus.publish(keys.SIM_CLOCK, m.Clock(sim_time_ns=i), block=True)
        bus.publish(keys.PROBE_SCAN, scan(0), block=True)
        raw_put(bus, keys.ODOM, b"\x93garbage", m.Odometry.ENCODING)
        raw_put(bus, keys.ODOM, codec.encode(odom(99)), "text/plain")
        bus.publish(keys.ODOM, odom(20), block=True)
        time.sleep(0.3)  # let the last samples arrive; then a clean stop must keep them all
    code, err = stop(proc)
    assert code == 0, err
    info = rec.read_info(out)
    assert info.complete
    assert {t.topic: t.count for t in info.topics} == {keys.ODOM: 21, keys.PROBE_SCAN: 1}
    assert info.metadata["recorder_stats"]["rejected"] == "2"
    assert info.attachments[0][0] == "deployment.yaml"
    sent = [codec.encode(odom(i)) for i in range(21)]
    got = list(rec.iter_raw(out, [keys.ODOM]))
    assert [r.data for r in got] == sent
    assert [r.publish_time_ns for r in got] == [1000 + i for i in range(21)]
    assert all(a.log_time_ns <= b.log_time_ns for a, b in zip(got, got[1:], strict=False))


def test_sigkill_loses_at_most_the_open_chunk(net, tmp_path):
    out = tmp_path / "killed.mcap"
    # ~111-byte odometry payloads, 4 KiB chunks: <= ~37 messages per chunk; no time flush
    proc = recorder(net, str(out), "--chunk-size", "4096", "--flush-interval", "100")
    endpoint, root, _ = net
    n, period = 400, 0.002
    with client(endpoint, root) as bus:
        for i in range(n):
            bus.publish(keys.ODOM, odom(i), block=True)
            time.sleep(period)
        time.sleep(0.3)
        code, _ = stop(proc, signal.SIGKILL)
    assert code == -signal.SIGKILL
    info = rec.read_info(out)
    lost = n - info.messages
    per_chunk = 4096 // len(codec.encode(odom(0))) + 1
    print(f"SIGKILL: {info.messages} of {n} recovered, {lost} lost ({per_chunk} per chunk)")
    assert not info.complete and "footer" in info.damage
    assert 0 <= lost <= per_chunk
    assert [r.data for r in rec.iter_raw(out, allow_damaged=True)] == [
        codec.encode(odom(i)) for i in range(info.messages)
    ]


def test_bad_config_exits_2_with_one_line(tmp_path):
    cfg = tmp_path / "rec.yaml"
    cfg.write_text("bus: {mode: client, connect: ['tcp/127.0.0.1:9']}\nrecorder: {bogus: 1}\n")
    argv = ["recorder", "--config", str(cfg), "--name", "rec1"]
    proc = start(*argv, endpoint="tcp/127.0.0.1:9", root="test/x")
    _, err = proc.communicate(timeout=20)
    code = proc.returncode
    assert code == 2 and "unknown key 'bogus'" in err and len(err.strip().splitlines()) == 1


def test_params_validation():
    with pytest.raises(ValueError, match="exclude"):
        RecorderParams(exclude="(")
    with pytest.raises(ValueError, match="chunk_size"):
        RecorderParams(chunk_size=1)


@pytest.fixture
def tiny_disk(tmp_path):
    mount = tmp_path / "tiny"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_full_disk_stops_with_an_error_and_a_readable_file(net, tiny_disk):
    out = tiny_disk / "full.mcap"
    proc = recorder(net, str(out), "--chunk-size", "8192")
    endpoint, root, _ = net
    with client(endpoint, root) as bus:
        for i in range(400):  # ~8.6 KiB scans of random doubles: 256 KiB fill in ~30 scans
            if proc.poll() is not None:
                break
            bus.publish(keys.PROBE_SCAN, scan(i, readings=32, bins=32), block=True)
            time.sleep(0.005)
        wait_for(lambda: proc.poll() is not None, 10)
    code, err = stop(proc)
    assert code == 1, err
    assert "full.mcap: write failed (No space left on device)" in err
    info = rec.read_info(out)
    assert info.messages > 0 and not info.complete


def test_service_kind_from_config_stops_on_sigterm(net, tmp_path):
    endpoint, root, hub = net
    out = tmp_path / "svc.mcap"
    cfg = tmp_path / "rec.yaml"
    cfg.write_text(
        f"bus: {{mode: client, connect: ['{endpoint}'], root: '{root}'}}\n"
        f"recorder: {{output: '{out}', keys: [odom], split_duration_s: 3600}}\n"
    )
    proc = start("recorder", "--config", str(cfg), "--name", "rec7", endpoint=endpoint, root=root)
    assert wait_for(lambda: hub.alive("rec7", timeout=0.2) or proc.poll() is not None, 15)
    with client(endpoint, root) as bus:
        bus.publish(keys.ODOM, odom(1), block=True)
        bus.publish(keys.SIM_CLOCK, m.Clock(sim_time_ns=1), block=True)
        time.sleep(0.3)
    code, err = stop(proc, signal.SIGTERM)
    assert code == 0, err
    info = rec.read_info(tmp_path / "svc_0000.mcap")
    assert info.complete and [(t.topic, t.count) for t in info.topics] == [(keys.ODOM, 1)]
    assert info.metadata["recorder"]["name"] == "rec7"


class _ListWriter:
    """Stands in for RecordingWriter: keeps what the recorder writes."""

    def __init__(self) -> None:
        self.written: list[tuple[str, str, bytes]] = []

    def write(self, topic, encoding, data, log_ns, publish_ns) -> None:
        self.written.append((topic, encoding, data))

    def poll(self) -> None:
        pass


def test_a_valid_message_of_the_wrong_type_on_a_known_key_is_rejected(caplog):
    from raspectloc_common.bus import RawSample
    from services.recorder.service import Recorder

    writer, root = _ListWriter(), "test/types"
    recorder = Recorder(writer, root, RecorderParams())
    truth = m.Truth(header=m.Header(seq=1, stamp_ns=7), pose=m.Pose2D(1.0, 2.0, 0.0))
    samples = [
        (keys.PROBE_SCAN, truth),  # valid Truth, wrong key: rejected
        (keys.ODOM, scan(0)),  # likewise
        (keys.PROBE_SCAN, scan(1)),  # right type: recorded
        (keys.SIM_TRUTH, truth),  # right type: recorded
        ("custom/thing", truth),  # a key of no known type: any valid message is recorded
    ]
    recorder.start()
    for key, msg in samples:
        recorder.on_sample(RawSample(f"{root}/{key}", codec.encode(msg), msg.ENCODING))
    recorder.stop(5.0)
    assert [(t, e) for t, e, _ in writer.written] == [
        (keys.PROBE_SCAN, m.ProbeScan.ENCODING),
        (keys.SIM_TRUTH, m.Truth.ENCODING),
        ("custom/thing", m.Truth.ENCODING),
    ]
    stats = recorder.stats()
    assert stats["recorded"] == "3" and stats["rejected"] == "2"
    assert stats[f"rejected/{keys.PROBE_SCAN}"] == "1" and stats[f"rejected/{keys.ODOM}"] == "1"
    assert "probe/scan carries ProbeScan, got Truth" in caplog.text
