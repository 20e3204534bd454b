"""raspectloc info: table, JSON, exit status for incomplete files, --recover."""

from __future__ import annotations

import json

import msgpack

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common import recording as rec
from services.cli import main


def make(path, n=100):
    att = [rec.FileAttachment("map.tar", "application/x-tar", b"t" * 2048)]
    with rec.RecordingWriter(path, rec.WriterParams(chunk_size=1024), attachments=att) as w:
        for i in range(n):
            data = codec.encode(m.Clock(header=m.Header(seq=i), sim_time_ns=i))
            w.write(keys.SIM_CLOCK, m.Clock.ENCODING, data, 1_000_000_000 + i * 10_000_000, i)


def test_table_of_a_complete_file(tmp_path, capsys):
    make(tmp_path / "a.mcap")
    assert main(["info", str(tmp_path / "a.mcap")]) == 0
    out = capsys.readouterr().out
    assert "status:      complete" in out and "messages:    100" in out
    assert "duration:    0.990 s" in out
    line = next(x for x in out.splitlines() if x.startswith("sim/clock"))
    assert line.split()[:3] == ["sim/clock", "100", "100.00"] and line.endswith("Clock/1")
    assert "map.tar  application/x-tar  2.0 KiB" in out


def test_json_and_recover_of_a_truncated_file(tmp_path, capsys):
    make(tmp_path / "a.mcap")
    data = (tmp_path / "a.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    code = main(
        ["info", str(tmp_path / "cut.mcap"), "--json", "--recover", str(tmp_path / "ok.mcap")]
    )
    assert code == 1
    captured = capsys.readouterr()
    info = json.loads(captured.out)
    assert not info["complete"] and "truncated" in info["damage"]
    assert 0 < info["messages"] < 100 and info["topics"][0]["count"] == info["messages"]
    assert f"recovered {info['messages']} messages into" in captured.err
    assert main(["info", str(tmp_path / "ok.mcap"), "--json"]) == 0
    clean = json.loads(capsys.readouterr().out)
    assert clean["complete"] and clean["messages"] == info["messages"]
    assert clean["attachments"] == [
        {"name": "map.tar", "media_type": "application/x-tar", "size_bytes": 2048}
    ]


def test_not_a_recording_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "x.mcap").write_text("nope")
    assert main(["info", str(tmp_path / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert (
        err.strip()
        == f"raspectloc info: error: {tmp_path / 'x.mcap'}: not an MCAP file (bad magic bytes at the start)"
    )


def make_with_bad(path):
    """50 Clock messages; 2 of them undecodable, 1 with a field this build does not know."""
    with rec.RecordingWriter(path) as w:
        for i in range(50):
            wire = msgpack.unpackb(codec.encode(m.Clock(header=m.Header(seq=i), sim_time_ns=i)))
            if i == 10:
                wire["body"]["sim_time_ns"] = "ten"
            if i == 20:
                wire["body"]["tick_rate_hz"] = 50  # a newer writer's field: ignored, not bad
            data = msgpack.packb(wire)
            if i == 30:
                data = data[:5]
            w.write(keys.SIM_CLOCK, m.Clock.ENCODING, data, 1_000_000_000 + i * 10_000_000, i)


def test_check_of_a_clean_file_exits_0(tmp_path, capsys):
    make(tmp_path / "a.mcap")
    assert main(["info", str(tmp_path / "a.mcap"), "--check"]) == 0
    out = capsys.readouterr().out
    assert out.rstrip().endswith("check: 100 messages decoded, 0 undecodable")
    assert "undecodable messages:" not in out


def test_check_lists_undecodable_messages_and_exits_1(tmp_path, capsys):
    codec.reset_unknown_field_counts()
    make_with_bad(tmp_path / "a.mcap")
    assert main(["info", str(tmp_path / "a.mcap")]) == 0  # the file itself is intact
    capsys.readouterr()
    assert main(["info", str(tmp_path / "a.mcap"), "--check"]) == 1
    out = capsys.readouterr().out
    assert "status:      complete" in out and "undecodable messages:" in out
    listed = [x for x in out.splitlines() if x.startswith("sim/clock  1970")]
    assert len(listed) == 2
    assert "(1100000000 ns)" in listed[0] and "Clock.sim_time_ns: expected an integer" in listed[0]
    assert "(1300000000 ns)" in listed[1] and "not valid msgpack" in listed[1]
    assert "ignored unknown field Clock.tick_rate_hz in 1 messages" in out
    assert out.rstrip().endswith("check: 48 messages decoded, 2 undecodable (sim/clock 2)")
    assert main(["info", str(tmp_path / "a.mcap"), "--check", "--json"]) == 1
    check = json.loads(capsys.readouterr().out)["check"]
    assert check["decoded"] == 48 and check["undecodable"] == 2
    assert check["by_topic"] == {"sim/clock": 2}
    assert [x["log_time_ns"] for x in check["messages"]] == [1_100_000_000, 1_300_000_000]
    assert check["by_reason"] == [
        {"topic": "sim/clock", "reason": "Clock.sim_time_ns: expected an integer", "count": 1},
        {"topic": "sim/clock", "reason": "payload: not valid msgpack within limits", "count": 1},
    ]
    assert check["unknown_fields"] == [{"type": "Clock", "field": "tick_rate_hz", "count": 1}]


def test_check_of_a_truncated_file_reads_up_to_the_damage(tmp_path, capsys):
    make(tmp_path / "a.mcap")
    data = (tmp_path / "a.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    assert main(["info", str(tmp_path / "cut.mcap"), "--check", "--json"]) == 1
    info = json.loads(capsys.readouterr().out)
    assert not info["complete"] and info["check"]["undecodable"] == 0
    assert info["check"]["decoded"] == info["messages"] > 0
