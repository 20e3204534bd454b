"""Replay on a loopback router: record -> replay -> record byte for byte, control, timing."""

from __future__ import annotations

import threading
import time

import pytest

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common import recording as rec
from raspectloc_common.bus import QueryError
from services.replay.service import ReplayParams, remap_topic
from tests.services.recorder.helpers import (
    client,
    odom,
    scan,
    start,
    stop,
    wait_for,
)


def up(net, command, *args, name):
    endpoint, root, hub = net
    proc = start(command, *args, "--name", name, endpoint=endpoint, root=root)
    if not wait_for(lambda: hub.alive(name, timeout=0.2) or proc.poll() is not None, 15):
        stop(proc)
        raise AssertionError(f"{name} did not come up")
    assert proc.poll() is None, proc.communicate()[1]
    return proc


def per_key(path):
    out: dict[str, list[bytes]] = {}
    for r in rec.iter_raw(path):
        out.setdefault(r.topic, []).append(r.data)
    return out


def test_record_replay_record_is_byte_for_byte(net, tmp_path):
    endpoint, root, _ = net
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    proc = up(net, "record", str(first), name="rec1")
    with client(endpoint, root) as bus:
        for i in range(60):
            bus.publish(keys.ODOM, odom(i), block=True)
            if i % 10 == 0:
                bus.publish(keys.PROBE_SCAN, scan(i), block=True)
            bus.publish(keys.SIM_CLOCK, m.Clock(header=m.Header(seq=i), sim_time_ns=i), block=True)
        time.sleep(0.3)
    assert stop(proc)[0] == 0
    proc = up(net, "record", str(second), name="rec2")
    with client(endpoint, root) as bus:
        seen = [collect(bus, k, t) for k, t in keys.DATA_TYPES.items()]
        replay = start("replay", str(first), "--rate", "0", endpoint=endpoint, root=root)
        code, err = stop(replay, sig=0, timeout=30)  # runs to its end by itself
        assert code == 0, err
        assert wait_for(lambda: sum(map(len, seen)) == 126, 5)  # all arrived here, so there
    original = per_key(first)
    assert stop(proc)[0] == 0
    assert per_key(second) == original
    assert {k: len(v) for k, v in original.items()} == {
        keys.ODOM: 60,
        keys.PROBE_SCAN: 6,
        keys.SIM_CLOCK: 60,
    }
    a, b = list(rec.iter_raw(first)), list(rec.iter_raw(second))
    assert [r.publish_time_ns for r in a] == [r.publish_time_ns for r in b]


def write_recording(path, n=50, spacing_ns=20_000_000):
    with rec.RecordingWriter(path) as w:
        for i in range(n):
            t = 1_000_000_000 + i * spacing_ns
            w.write(keys.ODOM, m.Odometry.ENCODING, codec.encode(odom(i)), t, t)


def collect(bus, key, msg_type):
    got, lock = [], threading.Lock()

    def on(msg):
        with lock:
            got.append((time.monotonic(), msg))

    bus.subscribe(key, msg_type, on)
    return got


def test_timing_rate_remap_and_clock(net, tmp_path):
    endpoint, root, _ = net
    path = tmp_path / "in.mcap"
    write_recording(path, n=50, spacing_ns=20_000_000)  # 0.98 s of log time
    with client(endpoint, root) as bus:
        got = collect(bus, "moved/odom", m.Odometry)
        clocks = collect(bus, keys.SIM_CLOCK, m.Clock)
        args = ["--rate", "2", "--remap", "odom=moved/odom", "--clock"]
        proc = start("replay", str(path), *args, endpoint=endpoint, root=root)
        code, err = stop(proc, sig=0, timeout=30)
        assert code == 0, err
        assert wait_for(lambda: len(got) == 50, 5)
    span = got[-1][0] - got[0][0]
    assert 0.45 < span < 0.8  # 0.98 s at rate 2 = 0.49 s
    assert [msg for _, msg in got] == [odom(i) for i in range(50)]
    times = [c.sim_time_ns for _, c in clocks]
    assert times[0] == 1_000_000_000 and times == sorted(times) and len(times) == 50


def control(bus, command, count=1):
    req = m.ReplayControlRequest(command=command, count=count)
    return bus.query(keys.SRV_REPLAY_CONTROL, req, m.ReplayControlReply, timeout=2.0)


def test_pause_step_resume_through_the_control_service(net, tmp_path):
    endpoint, root, _ = net
    path = tmp_path / "in.mcap"
    write_recording(path, n=30, spacing_ns=1_000_000)
    with client(endpoint, root) as bus:
        got = collect(bus, keys.ODOM, m.Odometry)
        proc = up(net, "replay", str(path), "--paused", "--hold", "--rate", "0", name="replay")
        reply = control(bus, "status")
        assert (reply.state, reply.published, reply.total) == ("paused", 0, 30)
        time.sleep(0.2)
        assert got == []
        reply = control(bus, "step", count=5)
        assert wait_for(lambda: len(got) == 5, 5)
        time.sleep(0.1)
        assert len(got) == 5 and control(bus, "status").published == 5
        control(bus, "resume")
        assert wait_for(lambda: len(got) == 30, 5)
        assert wait_for(lambda: control(bus, "status").state == "finished", 5)
        with pytest.raises(QueryError, match="bad_request"):
            bus.query(keys.SRV_REPLAY_CONTROL, m.StatusRequest(), m.ReplayControlReply)
        assert stop(proc)[0] == 0
    assert [msg for _, msg in got] == [odom(i) for i in range(30)]


def test_truncated_input_plays_its_prefix_and_missing_input_fails(net, tmp_path):
    endpoint, root, _ = net
    path = tmp_path / "in.mcap"
    with rec.RecordingWriter(path, rec.WriterParams(chunk_size=1024)) as w:
        for i in range(100):
            w.write(keys.ODOM, m.Odometry.ENCODING, codec.encode(odom(i)), i, i)
    part = tmp_path / "part.mcap"
    part.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    expected = rec.read_info(part).messages
    with client(endpoint, root) as bus:
        got = collect(bus, keys.ODOM, m.Odometry)
        proc = start("replay", str(part), "--rate", "0", endpoint=endpoint, root=root)
        code, err = stop(proc, sig=0, timeout=30)
        assert code == 0 and f"{expected} messages recovered" in err
        assert wait_for(lambda: len(got) == expected, 5)
    proc = start("replay", str(tmp_path / "none.mcap"), endpoint=endpoint, root=root)
    code, err = stop(proc, sig=0, timeout=30)
    assert code == 2 and "no such recording" in err


def test_params_and_remap():
    table = ReplayParams(remap=("sim=old/sim",)).remap_table()
    assert remap_topic("sim/truth", table) == "old/sim/truth"
    assert remap_topic("simulator", table) == "simulator"
    with pytest.raises(ValueError, match="remap: expected 'OLD=NEW'"):
        ReplayParams(remap=("nonsense",))
    with pytest.raises(ValueError, match="rate"):
        ReplayParams(rate=-1)
