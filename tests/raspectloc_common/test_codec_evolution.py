"""Schema evolution rules of the codec (docs/data-evolution.md): unknown body fields ignored
(counted, logged once; refused on requests), upgrades from older schema versions applied in
order, and the strictness that stays (types, missing fields, sizes, type names, header)."""

from __future__ import annotations

import hashlib
import logging

import msgpack
import numpy as np
import pytest

from raspectloc_common import codec
from raspectloc_common import messages as m
from raspectloc_common.errors import CodecError
from raspectloc_common.spectra import SpectralAxis

H = m.Header(seq=3, stamp_ns=1_000, frame="map")


def _examples() -> dict[type, m.Message]:
    pose, cov = m.Pose2D(1.0, 2.0, 0.5), np.eye(3) * 0.01
    axis = SpectralAxis.linear(200.0, 2000.0, 4)
    msgs = [
        m.ProbeScan(header=H, stamps_ns=[1, 2], bearings=[0.0, 1.0], ranges=[np.nan, 2.0],
                    spectra=np.ones((2, 4)), has_spectrum=[True, False], axis=axis,
                    integration_time_s=0.1, laser_power_mw=1.0, valid=[True, False]),
        m.LidarScan(header=H, angles=[0.0, 0.1], ranges=[1.0, np.nan], range_min=0.1,
                    range_max=10.0),
        m.Odometry(header=H, pose=pose), m.Truth(header=H, pose=pose),
        m.Clock(header=H, sim_time_ns=5),
        m.PoseEstimate(header=H, pose=pose, covariance=cov, particle_count=1, converged=False,
                       update_stamp_ns=2, from_update=False),
        m.ParticleCloud(header=H, poses=np.zeros((2, 3)), weights=np.ones(2)),
        m.Diagnostics(header=H, service="x", counters={"a": 1}),
        m.SetPoseRequest(header=H, pose=pose, covariance=cov),
        m.GlobalLocaliseRequest(header=H), m.StatusRequest(header=H),
        m.StatusReply(header=H, service="x", state="running"),
        m.ProbeConfigRequest(header=H, laser_power_mw=5.0),
        m.ProbeConfigReply(header=H, probe_id="p", integration_time_s=1.0, laser_power_mw=2.0),
        m.Ack(header=H), m.ErrorReply(header=H, code="bad_request"),
        m.ReplayControlRequest(header=H, command="pause"),
        m.ReplayControlReply(header=H, state="paused", published=1, total=2),
        m.MapRequest(header=H),
        m.MapReply(header=H, source="r.mcap:map.tar", media_type="application/x-tar",
                   archive=b"tar", sha256=hashlib.sha256(b"tar").hexdigest()),
    ]  # fmt: skip
    out = {type(x): x for x in msgs}
    assert set(out) == set(m.MESSAGE_TYPES.values())
    return out


EXAMPLES = _examples()
DATA_TYPES = [c for c in EXAMPLES if c not in codec.MUST_UNDERSTAND]
REQUESTS = sorted(codec.MUST_UNDERSTAND, key=lambda c: c.TYPE_NAME)


def _wire(msg: m.Message) -> dict:
    return msgpack.unpackb(codec.encode(msg))


def _pack(wire: dict) -> bytes:
    return msgpack.packb(wire, use_bin_type=True)


def _with_extra(msg: m.Message, **extra) -> bytes:
    wire = _wire(msg)
    wire["body"] |= extra
    return _pack(wire)


@pytest.fixture(autouse=True)
def _fresh_counts():
    codec.reset_unknown_field_counts()
    yield
    codec.reset_unknown_field_counts()


# ---------------------------------------------------------------- unknown body fields


@pytest.mark.parametrize("cls", DATA_TYPES, ids=lambda c: c.TYPE_NAME)
def test_a_newer_writers_extra_fields_are_ignored_and_counted(cls):
    msg = EXAMPLES[cls]
    payload = _with_extra(msg, zz_future={"nested": [1, 2]}, also_new=b"\x00" * 3)
    out = codec.decode_as(cls, payload)
    assert out == msg
    assert codec.encode(out) == codec.encode(msg)  # the unknown fields are dropped
    assert codec.unknown_field_counts() == {
        (cls.TYPE_NAME, "also_new"): 1, (cls.TYPE_NAME, "zz_future"): 1,
    }  # fmt: skip
    codec.decode(payload)  # without expected_type too
    assert codec.unknown_field_counts()[(cls.TYPE_NAME, "zz_future")] == 2


@pytest.mark.parametrize("cls", REQUESTS, ids=lambda c: c.TYPE_NAME)
def test_requests_refuse_unknown_fields_unless_told_to_ignore(cls):
    payload = _with_extra(EXAMPLES[cls], laser_enable=True)
    with pytest.raises(CodecError, match=rf"{cls.TYPE_NAME}.body: unknown fields \['laser_enable'\]"):
        codec.decode_as(cls, payload)
    assert codec.unknown_field_counts() == {}
    assert codec.decode_as(cls, payload, unknown="ignore") == EXAMPLES[cls]  # e.g. a recording
    assert codec.unknown_field_counts() == {(cls.TYPE_NAME, "laser_enable"): 1}


def test_data_can_be_read_strictly_and_the_policy_is_checked():
    payload = _with_extra(EXAMPLES[m.Clock], extra=1)
    with pytest.raises(CodecError, match=r"Clock.body: unknown fields \['extra'\]"):
        codec.decode(payload, unknown="reject")
    with pytest.raises(CodecError, match="unknown must be 'ignore', 'reject' or None"):
        codec.decode(payload, unknown="drop")


def test_each_unknown_field_is_logged_once(caplog):
    payload = _with_extra(EXAMPLES[m.Truth], quality=0.5)
    with caplog.at_level(logging.WARNING, logger="raspectloc_common.codec"):
        for _ in range(5):
            codec.decode_as(m.Truth, payload)
        codec.decode_as(m.Truth, _with_extra(EXAMPLES[m.Truth], quality=1, source="gps"))
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2 and "'quality'" in lines[0] and "'source'" in lines[1]
    assert codec.unknown_field_counts() == {("Truth", "quality"): 6, ("Truth", "source"): 1}


def test_the_unknown_field_counter_is_bounded(monkeypatch):
    monkeypatch.setattr(codec, "MAX_UNKNOWN_KEYS", 4)
    for i in range(10):  # a hostile sender inventing a new name every time
        codec.decode_as(m.Clock, _with_extra(EXAMPLES[m.Clock], **{f"f{i}" * 40: i}))
    counts = codec.unknown_field_counts()
    assert len(counts) == 5 and counts[("Clock", "<other fields>")] == 6
    assert all(len(f) <= 64 for _, f in counts)


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        ({"pose": [1.0, "x", 0.0]}, "Truth.pose: expected a list of 3 numbers"),  # a wrong type
        ({"pose": [1.0, float("nan"), 0.0]}, "pose.y: expected a finite number"),
        ({"pose": None}, "Truth.pose: expected a list of 3 numbers"),
    ],
)
def test_known_fields_are_still_checked_beside_unknown_ones(change, pattern):
    wire = _wire(EXAMPLES[m.Truth])
    wire["body"] |= {"new": 1, **change}
    with pytest.raises(CodecError, match=pattern):
        codec.decode_as(m.Truth, _pack(wire))
    assert codec.unknown_field_counts() == {}  # counted only on a message that decodes


def test_the_strictness_that_matters_stays():
    wire = _wire(EXAMPLES[m.Truth])
    del wire["body"]["pose"]
    wire["body"]["posture"] = [1.0, 2.0, 0.0]  # a renamed field is a missing one
    with pytest.raises(CodecError, match=r"^Truth.body: missing fields \['pose'\]$"):
        codec.decode(_pack(wire))
    wire = _wire(EXAMPLES[m.Truth])
    wire["header"]["priority"] = 1  # the header is fixed: a change there is a version bump
    with pytest.raises(CodecError, match="Truth.header: expected a map with keys v, seq"):
        codec.decode(_pack(wire))
    wire = _wire(EXAMPLES[m.Truth])
    wire["trailer"] = {}  # so is the envelope
    with pytest.raises(CodecError, match="payload: expected a map with keys type, header, body"):
        codec.decode(_pack(wire))
    wire = _wire(EXAMPLES[m.Truth])
    wire["type"] = "Truth2"
    with pytest.raises(CodecError, match="payload.type: expected a known message type"):
        codec.decode(_pack(wire))
    # a payload over the type's limit is refused before msgpack, however it would decode
    big = _with_extra(EXAMPLES[m.Truth], padding=b"\x00" * m.Truth.MAX_BYTES)
    with pytest.raises(CodecError, match="Truth: payload of .* exceeds the limit of 65536"):
        codec.decode_as(m.Truth, big)
    with pytest.raises(CodecError, match="Truth: payload of .* exceeds the limit of 65536"):
        codec.decode(big)


# ---------------------------------------------------------------- version upgrades


def _clock_v0(seq: int = 1, us: int = 7) -> bytes:
    """A 'version 0' Clock, as a made-up older writer would have written it: the time in us."""
    header = {"v": 0, "seq": seq, "stamp_ns": 10, "frame": ""}
    return _pack({"type": "Clock", "header": header, "body": {"sim_time_us": us}})


def _clock_0_to_1(body: dict) -> dict:
    body["sim_time_ns"] = body.pop("sim_time_us") * 1000
    return body


def test_every_older_version_of_every_type_has_an_upgrade():
    # The rule, for ever: a type at version n keeps upgrades from 1 .. n-1 (0 is the tests').
    for cls in m.MESSAGE_TYPES.values():
        assert all(codec.reads_version(cls, v) for v in range(1, cls.VERSION + 1)), cls
    for name, version in codec.UPGRADES:
        assert version < m.MESSAGE_TYPES[name].VERSION, (name, version)


def test_a_registered_upgrade_is_applied_before_decoding(monkeypatch):
    with pytest.raises(
        CodecError,
        match=r"Clock.header.v: schema version 0 not supported \(this build reads 1, "
        r"with no upgrade from version 0\)",
    ):
        codec.decode(_clock_v0())
    with pytest.raises(CodecError, match="Clock version 0 not supported"):
        codec.type_for_encoding("application/msgpack;raspectloc.Clock/0")
    monkeypatch.setitem(codec.UPGRADES, ("Clock", 0), _clock_0_to_1)
    out = codec.decode_as(m.Clock, _clock_v0(seq=4, us=7))
    assert out == m.Clock(header=m.Header(seq=4, stamp_ns=10), sim_time_ns=7000)
    assert codec.encode(out) == codec.encode(m.Clock(header=out.header, sim_time_ns=7000))
    assert codec.type_for_encoding("application/msgpack;raspectloc.Clock/0") is m.Clock
    # the upgraded body is checked like any other
    with pytest.raises(CodecError, match="Clock.sim_time_ns: expected an integer, got float"):
        codec.decode(_clock_v0(us=0.5))  # type: ignore[arg-type]
    # a version newer than the build is never upgraded
    wire = _wire(EXAMPLES[m.Clock])
    wire["header"]["v"] = 2
    with pytest.raises(CodecError, match=r"schema version 2 not supported \(this build reads 1\)"):
        codec.decode(_pack(wire))
    monkeypatch.undo()  # removed again: version 0 is refused as before
    assert ("Clock", 0) not in codec.UPGRADES
    with pytest.raises(CodecError, match="no upgrade from version 0"):
        codec.decode(_clock_v0())


def test_upgrades_chain_in_order_and_a_missing_step_refuses(monkeypatch):
    # Pretend Clock is at version 2 (v1 -> v2 renamed nothing but doubled a field).
    monkeypatch.setattr(m.Clock, "VERSION", 2)
    monkeypatch.setattr(m.Clock, "ENCODING", "application/msgpack;raspectloc.Clock/2")
    v1 = _wire(m.Clock(header=H, sim_time_ns=3))
    assert v1["header"]["v"] == 2
    v1["header"]["v"] = 1
    steps: list[str] = []

    def one_to_two(body: dict) -> dict:
        steps.append("1->2")
        return {"sim_time_ns": body["sim_time_ns"] * 2}

    def zero_to_one(body: dict) -> dict:
        steps.append("0->1")
        return _clock_0_to_1(body)

    monkeypatch.setitem(codec.UPGRADES, ("Clock", 1), one_to_two)
    with pytest.raises(CodecError, match="no upgrade from version 0"):
        codec.decode(_clock_v0())  # 1 -> 2 alone does not reach back to 0
    assert codec.decode_as(m.Clock, _pack(v1)).sim_time_ns == 6
    monkeypatch.setitem(codec.UPGRADES, ("Clock", 0), zero_to_one)
    steps.clear()
    assert codec.decode_as(m.Clock, _clock_v0(us=1)).sim_time_ns == 2000
    assert steps == ["0->1", "1->2"]
    for v in (0, 1, 2):
        assert codec.type_for_encoding(f"application/msgpack;raspectloc.Clock/{v}") is m.Clock


def test_a_failing_upgrade_is_a_codec_error(monkeypatch):
    monkeypatch.setitem(codec.UPGRADES, ("Clock", 0), lambda body: body["missing"])
    with pytest.raises(CodecError, match=r"Clock.body: upgrade from version 0 failed \(KeyError"):
        codec.decode(_clock_v0())
    monkeypatch.setitem(codec.UPGRADES, ("Clock", 0), lambda body: [body])
    with pytest.raises(CodecError, match="Clock.body: expected a map, got list"):
        codec.decode(_clock_v0())
    wire = msgpack.unpackb(_clock_v0())
    wire["body"] = "text"
    with pytest.raises(CodecError, match=r"Clock.body \(version 0\): expected a map, got str"):
        codec.decode(_pack(wire))
