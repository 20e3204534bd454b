"""Reading decoded messages skips and counts an undecodable payload instead of aborting
(recording.iter_messages with a SkippedMessages); damaged MCAP records still stop the read."""

from __future__ import annotations

import json
import logging

import msgpack
import pytest

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common import recording as rec
from raspectloc_common.recording import RecordingError

BASE_NS = 1_767_225_600_000_000_000


def _clock(i: int) -> bytes:
    return codec.encode(m.Clock(header=m.Header(seq=i, stamp_ns=i), sim_time_ns=i))


def _truth(i: int, **extra) -> bytes:
    wire = msgpack.unpackb(codec.encode(m.Truth(header=m.Header(seq=i), pose=m.Pose2D(i, 0, 0))))
    wire["body"] |= extra
    return msgpack.packb(wire, use_bin_type=True)


def _bad_version(i: int) -> bytes:
    wire = msgpack.unpackb(_clock(i))
    wire["header"]["v"] = 2
    return msgpack.packb(wire, use_bin_type=True)


def _nan_truth(i: int) -> bytes:
    wire = msgpack.unpackb(_truth(i))
    wire["body"]["pose"][1] = float("nan")
    return msgpack.packb(wire, use_bin_type=True)


def write(path, n: int = 60) -> dict[int, str]:
    """n Clock and n Truth messages; some payloads broken. Returns log time -> what broke."""
    broken: dict[int, str] = {}
    with rec.RecordingWriter(path, rec.WriterParams(chunk_size=1024)) as w:
        for i in range(n):
            t = BASE_NS + i * 1_000_000
            clock = _clock(i)
            if i % 10 == 3:
                clock, broken[t] = clock[:-3], "truncated"
            elif i % 10 == 7:
                clock, broken[t] = _bad_version(i), "version"
            w.write(keys.SIM_CLOCK, m.Clock.ENCODING, clock, t, i)
            truth = _truth(i, quality=0.5) if i % 2 else _truth(i)  # a newer writer's field
            if i == 41:
                truth, broken[t + 1] = _nan_truth(i), "nan"
            w.write(keys.SIM_TRUTH, m.Truth.ENCODING, truth, t + 1, i)
    return broken


@pytest.fixture(autouse=True)
def _fresh_counts():
    codec.reset_unknown_field_counts()
    yield


def test_undecodable_messages_are_skipped_and_counted(tmp_path, caplog):
    path = tmp_path / "a.mcap"
    broken = write(path)
    skipped = rec.SkippedMessages()
    with caplog.at_level(logging.WARNING, logger="raspectloc_common.recording"):
        got = list(rec.iter_messages(path, skipped=skipped))
    assert len(got) == 120 - len(broken) == skipped.decoded == 107
    assert {d.log_time_ns for d in got}.isdisjoint(broken)
    assert skipped.total == 13 and skipped.by_topic() == {"sim/clock": 12, "sim/truth": 1}
    assert skipped.counts == {
        ("sim/clock", "payload: not valid msgpack within limits"): 6,
        ("sim/clock", "Clock.header.v: schema version 2 not supported"): 6,
        ("sim/truth", "Truth: payload rejected"): 1,
    }
    assert [s.log_time_ns for s in skipped.listed] == sorted(broken)
    nan = next(s for s in skipped.listed if s.topic == "sim/truth")
    assert "pose.y: expected a finite number, got nan" in nan.detail
    assert skipped.summary() == (
        "107 messages decoded, 13 undecodable (sim/clock 12, sim/truth 1)"
    )
    # logged once per topic, plus one summary at the end of the read
    warnings = [r.getMessage() for r in caplog.records if r.name == rec.log.name]
    assert len(warnings) == 3, warnings
    assert sum("skipping undecodable sim/clock message" in w for w in warnings) == 1
    assert "skipped 13 undecodable messages" in warnings[-1]
    # the newer writer's extra field on sim/truth was ignored and counted by the codec
    assert codec.unknown_field_counts() == {("Truth", "quality"): 29}  # 30 less the NaN one
    json.dumps(skipped.to_dict())  # JSON-ready
    assert skipped.to_dict()["listed_all"]


def test_a_key_selection_and_no_counter_object(tmp_path):
    path = tmp_path / "a.mcap"
    write(path)
    assert len(list(rec.iter_messages(path, ["sim/truth"]))) == 59  # the NaN one is skipped
    skipped = rec.SkippedMessages(max_listed=2)
    assert len(list(rec.iter_messages(path, ["sim/clock"], skipped=skipped))) == 48
    assert skipped.total == 12 and len(skipped.listed) == 2
    assert not skipped.to_dict()["listed_all"]


def test_damage_still_stops_the_read_after_the_skips(tmp_path):
    path = tmp_path / "a.mcap"
    write(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    skipped = rec.SkippedMessages()
    got = []
    with pytest.raises(RecordingError, match="messages recovered before it"):
        for d in rec.iter_messages(cut, skipped=skipped):
            got.append(d)
    assert 0 < len(got) == skipped.decoded < 107 and skipped.total > 0
    again = rec.SkippedMessages()
    assert len(list(rec.iter_messages(cut, allow_damaged=True, skipped=again))) == len(got)
    assert again.counts == skipped.counts


def test_a_recording_of_an_older_version_reads_through_an_upgrade(tmp_path, monkeypatch):
    # Channel encoding Clock/0 and version-0 payloads: refused (skipped) until an upgrade exists.
    old_enc = "application/msgpack;raspectloc.Clock/0"
    path = tmp_path / "old.mcap"
    with rec.RecordingWriter(path) as w:
        for i in range(3):
            body = {"sim_time_us": i}
            header = {"v": 0, "seq": i, "stamp_ns": i, "frame": ""}
            payload = msgpack.packb({"type": "Clock", "header": header, "body": body})
            w.write(keys.SIM_CLOCK, old_enc, payload, BASE_NS + i, i)
    skipped = rec.SkippedMessages()
    assert list(rec.iter_messages(path, skipped=skipped)) == []
    assert skipped.total == 3 and "Clock version 0 not supported" in skipped.listed[0].reason

    def upgrade(body):
        return {"sim_time_ns": body["sim_time_us"] * 1000}

    monkeypatch.setitem(codec.UPGRADES, ("Clock", 0), upgrade)
    assert [d.message.sim_time_ns for d in rec.iter_messages(path)] == [0, 1000, 2000]


def test_localise_over_a_recording_with_undecodable_messages(tmp_path, capsys):
    # The 0.1.0 fixture with 3 odometry payloads broken: the offline run goes on without them
    # and says what it skipped (before, the first one aborted the whole read).
    from pathlib import Path

    from services.cli import main

    repo = Path(__file__).resolve().parents[2]
    src = repo / "tests" / "fixtures" / "recordings" / "0.1.0-hotel-probe36.mcap"
    path = tmp_path / "bad.mcap"
    odom = 0
    with rec.RecordingWriter(path, root="rsl/robot") as w:
        for r in rec.iter_raw(src):
            data = r.data
            if r.topic == keys.ODOM:
                odom += 1
                if odom in (100, 200, 300):
                    data = data[:-1]
            w.write(r.topic, r.encoding, data, r.log_time_ns, r.publish_time_ns)
    report = tmp_path / "report.json"
    code = main([
        "localise", "--map", str(repo / "maps" / "hotel"), "--recording", str(path),
        "--preset", "probe36", "--init-sigma", "0.3", "0.3", "0.3", "--quiet",
        "--report", str(report),
    ])  # fmt: skip
    assert code == 0
    captured = capsys.readouterr()
    assert "updates 7 from 7 scans" in captured.out
    assert "skipped 3 undecodable messages (odom 3)" in captured.err
    data = json.loads(report.read_text())
    assert data["skipped_messages"] == {"undecodable": 3, "by_topic": {"odom": 3}}
    assert data["final_error_m"] < 0.3
