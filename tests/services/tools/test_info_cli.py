"""raspectloc info: table, JSON, exit status for incomplete files, --recover."""

from __future__ import annotations

import json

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
