"""Every committed recording fixture (tests/fixtures/recordings/*.mcap, each written by the
version it is named after) reads with the current code: every message decodes, re-encodes
byte for byte while its type is still at the version that wrote it, and the ``mcap`` package's
own reader sees the same messages. Plus what the 0.2 fixture must hold (every message type and
every field added since 0.1.0). test_recording_compat.py checks 0.1.0's in more depth."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.recording import SkippedMessages, iter_messages, iter_raw, read_info

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "recordings"
ALL = sorted(FIXTURES.glob("*.mcap"))
FIXTURE_0_2 = FIXTURES / "0.2-dev-every-type.mcap"
FIXTURE_ADDED = FIXTURES / "0.2-dev-additions.mcap"  # what was added after it

# What make_fixture_0_2.py wrote (it prints these counts; README.md lists them too).
COUNTS_0_2 = {
    ("lidar/scan", "LidarScan"): 15, ("loc/diagnostics", "Diagnostics"): 3,
    ("loc/particles", "ParticleCloud"): 3, ("loc/pose", "PoseEstimate"): 12,
    ("odom", "Odometry"): 60, ("probe/scan", "ProbeScan"): 3, ("sim/clock", "Clock"): 60,
    ("sim/truth", "Truth"): 30, ("srv/loc/global", "GlobalLocaliseRequest"): 1,
    ("srv/loc/global/reply", "ErrorReply"): 1, ("srv/loc/set_pose", "SetPoseRequest"): 1,
    ("srv/loc/set_pose/reply", "Ack"): 1, ("srv/loc/status", "StatusRequest"): 2,
    ("srv/loc/status/reply", "StatusReply"): 2, ("srv/probe/config", "ProbeConfigRequest"): 2,
    ("srv/probe/config/reply", "ProbeConfigReply"): 3,
    ("srv/replay/control", "ReplayControlRequest"): 1,
    ("srv/replay/control/reply", "ReplayControlReply"): 1,
}  # fmt: skip
# Fields added since 0.1.0: each must be on the wire (at a non-default value) somewhere.
ADDED_SINCE_0_1 = {
    "ProbeScan": {"valid", "temperature_c"},
    "ProbeConfigRequest": {"arm_laser", "arm_token"},
    "ProbeConfigReply": {"laser_on", "interlock_closed"},
    "PoseEstimate": {"from_update"},
}


def test_the_fixtures_are_there():
    assert FIXTURES / "0.1.0-hotel-probe36.mcap" in ALL and FIXTURE_0_2 in ALL
    assert FIXTURE_ADDED in ALL


def test_every_message_type_is_pinned_by_a_fixture():
    """A new type gets a fixture written by the version that adds it."""
    seen = {type(d.message) for path in ALL for d in iter_messages(path)}
    assert seen == set(m.MESSAGE_TYPES.values())


def test_the_additions_fixture_carries_a_map_its_reply_and_integer_counts():
    from raspectloc_common.map_archive import attached_map_archive, load_map_archive
    from raspectloc_common.material_map import MaterialMap

    archive = attached_map_archive(FIXTURE_ADDED)
    loaded = load_map_archive(archive, str(FIXTURE_ADDED))
    hotel = MaterialMap.load(FIXTURES.parents[2] / "maps" / "hotel")
    assert loaded.spectrum_names == hotel.spectrum_names
    assert (loaded.material_id == hotel.material_id).all()
    decoded = list(iter_messages(FIXTURE_ADDED))
    assert [(d.topic, type(d.message).TYPE_NAME) for d in decoded] == [
        ("srv/map/get", "MapRequest"), ("srv/map/get/reply", "MapReply"),
        ("srv/map/get", "MapRequest"), ("srv/map/get/reply", "ErrorReply"),
        ("probe/scan", "ProbeScan"),
    ]  # fmt: skip
    assert decoded[1].message.archive == archive
    scan = decoded[4].message
    assert scan.spectra.dtype == np.uint16 and scan.spectra.max() == 65535
    wire = msgpack.unpackb(list(iter_raw(FIXTURE_ADDED))[4].data)["body"]["spectra"]
    assert (wire["dtype"], wire["layout"]) == ("<u2", "byteplanes")


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.name)
def test_every_message_decodes_and_reencodes_byte_for_byte(path):
    info = read_info(path)
    assert info.complete and not info.damage
    skipped = SkippedMessages()
    codec.reset_unknown_field_counts()
    decoded = list(iter_messages(path, skipped=skipped))
    assert skipped.total == 0, skipped.listed[:3]
    assert len(decoded) == skipped.decoded == info.messages
    assert codec.unknown_field_counts() == {}  # nothing written by a version newer than this
    for raw, d in zip(iter_raw(path), decoded, strict=True):
        cls = codec.type_for_encoding(raw.encoding)
        assert type(d.message) is cls and d.topic == raw.topic
        if raw.encoding != cls.ENCODING:
            continue
        again = codec.encode(d.message)
        if in_superseded_counts_form(raw.data):
            # uint16 spectra in 0.2-dev's first layout (plain byte planes) are written in the
            # delta form now (codec.DELTA_PLANES): the values must come back exactly.
            back = codec.decode(again, cls).spectra
            assert back.dtype == np.uint16 and np.array_equal(back, d.message.spectra)
        else:  # still the version that wrote it: the same bytes
            assert again == raw.data, (raw.topic, raw.log_time_ns)


def in_superseded_counts_form(payload: bytes) -> bool:
    """Whether ``payload`` holds ProbeScan spectra in a uint16 layout the codec reads but
    no longer writes (``byteplanes``: 0.2-dev-additions.mcap)."""
    spectra = msgpack.unpackb(payload).get("body", {}).get("spectra")
    return isinstance(spectra, dict) and spectra.get("layout") == codec.BYTE_PLANES


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.name)
def test_the_mcap_library_reads_the_same_messages(path):
    from mcap.reader import make_reader

    ours = [(r.topic, r.log_time_ns, r.publish_time_ns, r.data) for r in iter_raw(path)]
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "raspectloc"
        theirs = [(c.topic, msg.log_time, msg.publish_time, msg.data)
                  for _, c, msg in reader.iter_messages(log_time_order=False)]  # fmt: skip
        summary = reader.get_summary()
    assert theirs == ours
    assert summary.statistics.message_count == len(ours)
    for channel in summary.channels.values():
        cls = codec.type_for_encoding(channel.metadata["zenoh_encoding"])
        assert channel.message_encoding == "msgpack"
        assert summary.schemas[channel.schema_id].name == cls.TYPE_NAME


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.name)
def test_info_check_finds_nothing_undecodable(path, capsys):
    from services.cli import main

    assert main(["info", str(path), "--check", "--json"]) == 0
    check = json.loads(capsys.readouterr().out)["check"]
    assert check["undecodable"] == 0 and check["decoded"] > 0


def test_the_0_2_fixture_holds_every_type_and_every_added_field():
    assert FIXTURE_0_2.stat().st_size < 300 * 1024
    info = read_info(FIXTURE_0_2)
    assert info.metadata["fixture"]["script"].endswith("make_fixture_0_2.py")
    assert info.metadata["recorder_stats"] == {"recorded": "201", "rejected": "0"}
    assert [a[:2] for a in info.attachments] == [("deployment.yaml", "application/yaml")]
    decoded = list(iter_messages(FIXTURE_0_2))
    assert Counter((d.topic, type(d.message).TYPE_NAME) for d in decoded) == COUNTS_0_2
    assert {type(d.message) for d in decoded} == set(m.MESSAGE_TYPES.values()) - {
        m.MapRequest,
        m.MapReply,
    }
    for d in decoded:  # the data keys carry the types the recorder accepts on them
        expected = keys.DATA_TYPES.get(d.topic)
        assert expected is None or type(d.message) is expected, d.topic
    on_wire: dict[str, set[str]] = {name: set() for name in ADDED_SINCE_0_1}
    left_out: dict[str, set[str]] = {name: set() for name in ADDED_SINCE_0_1}
    for raw in iter_raw(FIXTURE_0_2):
        wire = msgpack.unpackb(raw.data)
        added = ADDED_SINCE_0_1.get(wire["type"], set())
        on_wire.get(wire["type"], set()).update(added & set(wire["body"]))
        left_out.get(wire["type"], set()).update(added - set(wire["body"]))
    assert on_wire == ADDED_SINCE_0_1  # each added field written at a non-default value ...
    assert left_out == ADDED_SINCE_0_1  # ... and left out at its default somewhere else
    scans = [d.message for d in decoded if isinstance(d.message, m.ProbeScan)]
    assert [s.valid is None for s in scans] == [True, False, False]
    assert not scans[1].valid.all() and scans[1].temperature_c is not None
    poses = [d.message for d in decoded if isinstance(d.message, m.PoseEstimate)]
    assert {p.from_update for p in poses} == {True, False}
    (armed,) = [d.message for d in decoded
                if isinstance(d.message, m.ProbeConfigRequest) and d.message.arm_laser]  # fmt: skip
    assert armed.arm_token == "fixture-arm-token"
    replies = [d.message for d in decoded if isinstance(d.message, m.ProbeConfigReply)]
    assert [(r.laser_on, r.interlock_closed) for r in replies] == [
        (True, True), (False, False), (None, None),
    ]  # fmt: skip
