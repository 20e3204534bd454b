"""Codec: round trips of every message type, and every kind of bad payload -> CodecError."""

from __future__ import annotations

import dataclasses
import hashlib

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from raspectloc_common import codec
from raspectloc_common import messages as m
from raspectloc_common.errors import CodecError
from raspectloc_common.spectra import SpectralAxis

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TYPES = list(m.MESSAGE_TYPES.values())

finite = st.floats(-1e6, 1e6, allow_nan=False)
i64 = st.integers(0, 2**63 - 1)
names = st.text(max_size=64)
headers = st.builds(m.Header, seq=i64, stamp_ns=i64, frame=names)
poses = st.builds(m.Pose2D, finite, finite, finite)
twists = st.builds(m.Twist2D, finite, finite, finite)
counters = st.dictionaries(
    st.text(min_size=1, max_size=64),
    st.one_of(st.integers(-(2**63), 2**63 - 1), finite),
    max_size=8,
)


@st.composite
def covariances(draw):
    a = draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(-1e3, 1e3)))
    return a @ a.T  # symmetric, non-negative diagonal


@st.composite
def scans(draw):
    r, n = draw(st.integers(0, 5)), draw(st.integers(2, 6))
    steps = draw(hnp.arrays(np.float64, n - 1, elements=st.floats(0.5, 50.0)))
    axis = SpectralAxis(100.0 + np.concatenate([[0.0], np.cumsum(steps)]))
    dtype = draw(st.sampled_from([np.float32, np.float64, np.uint16]))
    width = 32 if dtype is np.float32 else 64
    values = (st.integers(0, 65535) if dtype is np.uint16
              else st.floats(-1e6, 1e6, width=width))  # fmt: skip
    rng_elems = st.one_of(st.just(float("nan")), st.floats(0.0, 1e3))
    return m.ProbeScan(
        header=draw(headers),
        stamps_ns=draw(hnp.arrays(np.int64, r, elements=i64)),
        bearings=draw(hnp.arrays(np.float64, r, elements=finite)),
        ranges=draw(hnp.arrays(np.float64, r, elements=rng_elems)),
        spectra=draw(hnp.arrays(dtype, (r, n), elements=values)),
        has_spectrum=draw(hnp.arrays(np.bool_, r)),
        axis=axis,
        integration_time_s=draw(st.floats(1e-6, 100.0)),
        laser_power_mw=draw(st.floats(0.0, 1e3)),
        probe_id=draw(names),
    )


@st.composite
def clouds(draw):
    n = draw(st.integers(0, 8))
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    w = 32 if dtype is np.float32 else 64
    return m.ParticleCloud(
        header=draw(headers),
        poses=draw(hnp.arrays(dtype, (n, 3), elements=st.floats(-1e3, 1e3, width=w))),
        weights=draw(hnp.arrays(dtype, n, elements=st.floats(0.0, 1.0, width=w))),
    )


@st.composite
def lidar_scans(draw):
    b = draw(st.integers(0, 8))
    lo = draw(st.floats(0.0, 10.0))
    return m.LidarScan(
        header=draw(headers),
        angles=draw(hnp.arrays(np.float64, b, elements=finite)),
        ranges=draw(hnp.arrays(np.float64, b, elements=st.one_of(st.just(float("nan")), st.floats(0.0, 1e3)))),
        range_min=lo,
        range_max=lo + draw(st.floats(1e-3, 100.0)),
        mount=draw(poses),
        sensor_id=draw(names),
    )


@st.composite
def map_replies(draw):
    archive = draw(st.binary(min_size=1, max_size=2000))
    return m.MapReply(header=draw(headers), source=draw(st.text(min_size=1, max_size=100)),
                      media_type="application/x-tar", archive=archive,
                      sha256=hashlib.sha256(archive).hexdigest())  # fmt: skip


opt_pos = st.one_of(st.none(), st.floats(1e-6, 10.0))
STRATEGIES = {
    m.ProbeScan: scans(),
    m.Odometry: st.builds(
        m.Odometry,
        header=headers,
        pose=poses,
        twist=st.one_of(st.none(), twists),
        covariance=st.one_of(st.none(), covariances()),
    ),
    m.Truth: st.builds(m.Truth, header=headers, pose=poses),
    m.Clock: st.builds(m.Clock, header=headers, sim_time_ns=i64),
    m.PoseEstimate: st.builds(
        m.PoseEstimate,
        header=headers,
        pose=poses,
        covariance=covariances(),
        particle_count=st.integers(0, 10**6),
        converged=st.booleans(),
        update_stamp_ns=i64,
    ),
    m.ParticleCloud: clouds(),
    m.LidarScan: lidar_scans(),
    m.Diagnostics: st.builds(
        m.Diagnostics, header=headers, service=st.text(min_size=1, max_size=64), counters=counters
    ),
    m.SetPoseRequest: st.builds(
        m.SetPoseRequest, header=headers, pose=poses, covariance=covariances()
    ),
    m.GlobalLocaliseRequest: st.builds(m.GlobalLocaliseRequest, header=headers),
    m.StatusRequest: st.builds(m.StatusRequest, header=headers),
    m.StatusReply: st.builds(
        m.StatusReply,
        header=headers,
        service=st.just("localiser"),
        state=st.sampled_from(["running", "global"]),
        converged=st.booleans(),
        pose=st.one_of(st.none(), poses),
        counters=counters,
    ),
    m.ProbeConfigRequest: st.builds(
        m.ProbeConfigRequest, header=headers, integration_time_s=opt_pos, laser_power_mw=opt_pos
    ),
    m.ProbeConfigReply: st.builds(
        m.ProbeConfigReply,
        header=headers,
        probe_id=names,
        integration_time_s=st.floats(1e-6, 10.0),
        laser_power_mw=st.floats(0.0, 10.0),
    ),
    m.Ack: st.builds(m.Ack, header=headers, message=st.text(max_size=200)),
    m.ReplayControlRequest: st.builds(
        m.ReplayControlRequest,
        header=headers,
        command=st.sampled_from(m.REPLAY_COMMANDS),
        count=st.integers(1, 2**31),
    ),  # fmt: skip
    m.ReplayControlReply: st.builds(
        m.ReplayControlReply,
        header=headers,
        state=st.sampled_from(("playing", "paused", "finished")),
        published=st.integers(0, 2**40),
        total=st.integers(0, 2**40),
        position_ns=st.integers(0, 2**62),
    ),  # fmt: skip
    m.ErrorReply: st.builds(
        m.ErrorReply,
        header=headers,
        code=st.sampled_from([m.ERR_BAD_REQUEST, m.ERR_INTERNAL]),
        message=st.text(max_size=200),
    ),
    m.MapRequest: st.builds(m.MapRequest, header=headers),
    m.MapReply: map_replies(),
}
any_message = st.one_of(*STRATEGIES.values())


def test_every_type_has_a_strategy_and_a_wire_spec():
    assert set(STRATEGIES) == set(TYPES)
    for cls in TYPES:
        body = {f.name for f in dataclasses.fields(cls)} - {"header"}
        assert set(codec.body_fields(cls)) == body, cls.TYPE_NAME


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.TYPE_NAME)
@FAST
@given(data=st.data())
def test_round_trip(cls, data):
    msg = data.draw(STRATEGIES[cls])
    payload = codec.encode(msg)
    out = codec.decode_as(cls, payload)
    assert type(out) is cls and out == msg
    assert codec.decode(payload) == msg
    assert codec.encode(out) == payload  # canonical: re-encoding gives the same bytes


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.TYPE_NAME)
@FAST
@given(data=st.binary(max_size=300))
def test_random_bytes_raise_codec_error(cls, data):
    with pytest.raises(CodecError):
        codec.decode_as(cls, data)


@settings(max_examples=60, deadline=None)
@given(msg=any_message, data=st.data())
def test_truncated_payloads_raise_codec_error(msg, data):
    payload = codec.encode(msg)
    cut = data.draw(st.integers(0, len(payload) - 1))
    with pytest.raises(CodecError):
        codec.decode_as(type(msg), payload[:cut])
    with pytest.raises(CodecError):
        codec.decode(payload[:cut])


@settings(max_examples=150, deadline=None)
@given(msg=any_message, data=st.data())
def test_corrupted_bytes_give_a_message_or_codec_error(msg, data):
    payload = bytearray(codec.encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        payload[data.draw(st.integers(0, len(payload) - 1))] = data.draw(st.integers(0, 255))
    try:
        out = codec.decode(bytes(payload))
    except CodecError:
        return
    assert isinstance(out, m.Message)


wire_values = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**64), 2**64 - 1),
        st.floats(),
        st.text(max_size=8),
        st.binary(max_size=16),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=10,
)


@settings(max_examples=200, deadline=None)
@given(msg=any_message, value=wire_values, data=st.data())
def test_any_wrong_field_value_gives_a_message_or_codec_error(msg, value, data):
    wire = msgpack.unpackb(codec.encode(msg))
    section = data.draw(st.sampled_from(["header", "body"] if wire["body"] else ["header"]))
    wire[section][data.draw(st.sampled_from(sorted(wire[section])))] = value
    try:
        packed = msgpack.packb(wire, use_bin_type=True)
    except (OverflowError, ValueError):
        return  # not representable in msgpack at all
    try:
        out = codec.decode(packed)
    except CodecError:
        return
    assert type(out) is type(msg)


def _wire(msg):
    return msgpack.unpackb(codec.encode(msg))


def _pack(wire):
    return msgpack.packb(wire, use_bin_type=True)


def _scan(**kw):
    args = dict(
        stamps_ns=[1, 2],
        bearings=[0.0, 1.0],
        ranges=[np.nan, 2.0],
        spectra=np.ones((2, 3)),
        has_spectrum=[True, False],
        axis=SpectralAxis.linear(100.0, 300.0, 3),
        integration_time_s=0.1,
        laser_power_mw=10.0,
    )
    return m.ProbeScan(**{**args, **kw})


def test_nan_ranges_survive_and_big_endian_input_is_written_little_endian():
    s = _scan(spectra=np.ones((2, 3), dtype=">f8"), ranges=np.array([np.nan, 2.0], dtype=">f8"))
    out = codec.decode_as(m.ProbeScan, codec.encode(s))
    assert np.isnan(out.ranges[0]) and out.ranges[1] == 2.0
    assert _wire(s)["body"]["spectra"]["dtype"] == "<f8"


@pytest.mark.parametrize(
    ("path", "value", "pattern"),
    [
        (
            ("header", "v"),
            2,
            r"ProbeScan.header.v: schema version 2 not supported \(this build reads 1\)",
        ),
        (("header", "v"), "1", "header.v: expected an integer schema version, got str"),
        (("header", "seq"), True, "header.seq: expected an integer, got bool"),
        (("header", "seq"), -1, r"header.seq: expected an integer in \[0"),
        (
            ("body", "spectra", "dtype"),
            "<f2",
            "ProbeScan.spectra.dtype: expected one of <f4, <f8, got str '<f2'",
        ),
        (
            ("body", "spectra", "dtype"),
            ">f8",
            "ProbeScan.spectra.dtype: expected one of <f4, <f8, got str '>f8'",
        ),
        (("body", "bearings", "dtype"), "<f4", "ProbeScan.bearings.dtype: expected one of <f8"),
        (("body", "spectra", "shape"), [3, 2], r"ProbeScan: spectra: expected shape \(2, 3\)"),
        (
            ("body", "spectra", "shape"),
            [2, 3, 1],
            "ProbeScan.spectra.shape: expected a list of 2 non-negative",
        ),
        (("body", "spectra", "shape"), [2**40, 2**40], "ProbeScan.spectra.data: expected .* bytes"),
        (
            ("body", "spectra", "data"),
            b"\x00" * 8,
            "ProbeScan.spectra.data: expected 48 bytes .* got 8 bytes",
        ),
        (
            ("body", "spectra", "data"),
            np.full(6, np.nan).tobytes(),
            "ProbeScan: spectra: expected finite values, got nan",
        ),
        (
            ("body", "has_spectrum", "data"),
            b"\x01\x02",
            "ProbeScan.has_spectrum: expected bool bytes 0 or 1, got byte 2",
        ),
        (
            ("body", "ranges", "data"),
            np.array([np.inf, 1.0]).tobytes(),
            "ranges: expected finite values >= 0 or NaN",
        ),
        (
            ("body", "axis", "data"),
            np.array([3.0, 2.0, 1.0]).tobytes(),
            "ProbeScan.axis: wavenumbers: not strictly increasing",
        ),
        (
            ("body", "integration_time_s"),
            "0.1",
            "ProbeScan.integration_time_s: expected a number, got str",
        ),
        (("body", "integration_time_s"), 1, None),  # an int is a valid number
        (
            ("body", "stamps_ns"),
            [1, 2],
            "ProbeScan.stamps_ns: expected an array map with keys dtype, shape, data",
        ),
        (("type",), "Nope", "payload.type: expected a known message type, got str 'Nope'"),
    ],
)
def test_specific_rejections(path, value, pattern):
    wire = _wire(_scan())
    target = wire
    for part in path[:-1]:
        target = target[part]
    target[path[-1]] = value
    if pattern is None:
        assert isinstance(codec.decode(_pack(wire)), m.ProbeScan)
        return
    with pytest.raises(CodecError, match=pattern):
        codec.decode(_pack(wire))


def test_missing_and_unknown_fields_are_named():
    # Unknown fields are ignored on data (test_codec_evolution.py), so only the missing one is
    # named; where they are refused (a request, or unknown="reject") both are.
    wire = _wire(m.Clock(sim_time_ns=1))
    wire["body"]["extra"] = 1
    del wire["body"]["sim_time_ns"]
    with pytest.raises(CodecError, match=r"^Clock.body: missing fields \['sim_time_ns'\]$"):
        codec.decode(_pack(wire))
    with pytest.raises(
        CodecError,
        match=r"Clock.body: missing fields \['sim_time_ns'\], unknown fields \['extra'\]",
    ):
        codec.decode(_pack(wire), unknown="reject")
    wire = _wire(m.ReplayControlRequest(command="step", count=2))
    wire["body"]["extra"] = 1
    with pytest.raises(CodecError, match=r"^ReplayControlRequest.body: unknown fields \['extra'\]$"):
        codec.decode(_pack(wire))
    with pytest.raises(
        CodecError, match="payload: expected a map with keys type, header, body, got list"
    ):
        codec.decode(_pack([1, 2]))


def test_wrong_type_is_refused():
    payload = codec.encode(m.Truth(pose=m.Pose2D(1.0, 2.0, 0.5)))
    with pytest.raises(CodecError, match="payload.type: expected Odometry, got Truth"):
        codec.decode_as(m.Odometry, payload)
    with pytest.raises(CodecError, match="is not a raspectloc message type"):
        codec.decode(payload, dict)  # type: ignore[arg-type]


def test_oversized_payload_refused_before_msgpack(monkeypatch):
    calls = []
    monkeypatch.setattr(codec.msgpack, "unpackb", lambda *a, **k: calls.append(1))
    big = b"\x00" * (m.Odometry.MAX_BYTES + 1)
    with pytest.raises(
        CodecError,
        match=r"Odometry: payload of 65537 bytes exceeds the limit of 65536 \(refused before decoding\)",
    ):
        codec.decode_as(m.Odometry, big)
    with pytest.raises(CodecError, match="exceeds the limit"):
        codec.decode(b"\x00" * (codec.MAX_PAYLOAD_BYTES + 1))
    assert calls == []


def test_per_type_limit_applies_without_expected_type():
    cloud = m.ParticleCloud(poses=np.zeros((3000, 3)), weights=np.ones(3000))
    payload = codec.encode(cloud)
    wire = _wire(cloud)
    wire["type"] = "Truth"  # a small type claiming a large payload
    assert len(_pack(wire)) > m.Truth.MAX_BYTES
    with pytest.raises(CodecError, match="Truth: payload of .* exceeds the limit of 65536"):
        codec.decode(_pack(wire))
    assert codec.decode(payload) == cloud


def test_unpacker_limits_reject_long_lists_and_ext_types():
    wire = _wire(m.Clock(sim_time_ns=1))
    wire["body"]["sim_time_ns"] = list(range(1000))
    with pytest.raises(CodecError, match="not valid msgpack within limits"):
        codec.decode(_pack(wire))
    ext = msgpack.packb({"type": "Clock", "header": msgpack.ExtType(5, b"x"), "body": {}})
    with pytest.raises(CodecError, match="not valid msgpack within limits"):
        codec.decode(ext)
    with pytest.raises(CodecError, match="not valid msgpack"):
        codec.decode(_pack({1: 2}))  # strict_map_key: int keys refused
    with pytest.raises(CodecError, match="payload: expected bytes, got str"):
        codec.decode("text")  # type: ignore[arg-type]


def test_deeply_nested_payload_is_a_codec_error():
    nested = b"\x91" * 100_000 + b"\xc0"  # 100k nested one-element arrays
    with pytest.raises(CodecError):
        codec.decode(nested)


def test_encode_refuses_non_messages_and_oversize(monkeypatch):
    with pytest.raises(CodecError, match="encode: expected a raspectloc message, got dict"):
        codec.encode({"type": "Clock"})  # type: ignore[arg-type]
    monkeypatch.setattr(m.Clock, "MAX_BYTES", 10)
    with pytest.raises(CodecError, match="Clock: encoded size .* exceeds the limit of 10"):
        codec.encode(m.Clock(sim_time_ns=1))


def test_encoding_strings_round_trip():
    for cls in TYPES:
        assert codec.encoding_of(cls) == cls.ENCODING
        assert codec.type_for_encoding(cls.ENCODING) is cls
    with pytest.raises(CodecError, match="ProbeScan version 2 not supported"):
        codec.type_for_encoding("application/msgpack;raspectloc.ProbeScan/2")
    with pytest.raises(CodecError, match="unknown message type 'Nope'"):
        codec.type_for_encoding("application/msgpack;raspectloc.Nope/1")
    with pytest.raises(
        CodecError, match="encoding: expected application/msgpack;raspectloc.*got 'zenoh/bytes'"
    ):
        codec.type_for_encoding("zenoh/bytes")


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.TYPE_NAME)
def test_each_type_refuses_an_oversized_payload_before_decoding(cls, monkeypatch):
    """Per message type: one byte over MAX_BYTES is refused without running msgpack, as bytes,
    bytearray or memoryview (Zenoh hands out all three); at MAX_BYTES msgpack does run."""
    calls = []
    real = msgpack.unpackb

    def spy(*args, **kwargs):
        calls.append(len(args[0]))
        return real(*args, **kwargs)

    monkeypatch.setattr(codec.msgpack, "unpackb", spy)
    # A valid-looking start (a map header), then padding: decoding it would be work.
    big = b"\x83" + b"\x00" * cls.MAX_BYTES
    assert len(big) == cls.MAX_BYTES + 1
    for data in (big, bytearray(big), memoryview(big)):
        with pytest.raises(CodecError, match=rf"{cls.TYPE_NAME}: payload of .*refused before"):
            codec.decode_as(cls, data)
    assert calls == []
    with pytest.raises(CodecError, match="not valid msgpack"):
        codec.decode_as(cls, big[:-1])
    assert calls == [cls.MAX_BYTES]


def _lidar(beams=360):
    return m.LidarScan(
        header=m.Header(seq=3, stamp_ns=10**9, frame="lidar"),
        angles=np.linspace(-np.pi, np.pi, beams, endpoint=False),
        ranges=np.where(np.arange(beams) % 7 == 0, np.nan, 2.5),
        range_min=0.12,
        range_max=12.0,
        mount=m.Pose2D(0.1, -0.05, 0.3),
        sensor_id="sim-lidar",
    )


def test_lidar_scan_round_trip_keeps_nan_and_its_wire_names():
    s = _lidar()
    payload = codec.encode(s)
    out = codec.decode_as(m.LidarScan, payload)
    assert out == s and np.isnan(out.ranges[0]) and out.header.frame == "lidar"
    assert out.mount == m.Pose2D(0.1, -0.05, 0.3)
    wire = _wire(s)
    assert wire["type"] == "LidarScan" and wire["header"]["v"] == 1
    assert set(wire["body"]) == {"angles", "ranges", "range_min", "range_max", "mount", "sensor_id"}
    assert wire["body"]["mount"] == [0.1, -0.05, 0.3] and wire["body"]["ranges"]["dtype"] == "<f8"
    assert codec.type_for_encoding(m.LidarScan.ENCODING) is m.LidarScan
    assert len(payload) < 7_000  # 360 beams: about 16 bytes each


@pytest.mark.parametrize(
    ("path", "value", "pattern"),
    [
        (("body", "ranges", "data"), np.full(360, -1.0).tobytes(), "LidarScan: ranges: expected finite values >= 0"),
        (("body", "ranges", "shape"), [2], r"LidarScan.ranges.data: expected 16 bytes"),
        (("body", "angles", "data"), np.full(360, np.nan).tobytes(), "LidarScan: angles: expected finite"),
        (("body", "range_min"), 12.0, r"LidarScan: range_max: expected a number > range_min"),
        (("body", "mount"), [0.0, 0.0], "LidarScan.mount: expected a list of 3 numbers"),
        (("body", "angles", "dtype"), "<f4", "LidarScan.angles.dtype: expected one of <f8"),
        (("header", "v"), 2, "LidarScan.header.v: schema version 2 not supported"),
    ],
)
def test_lidar_scan_rejections(path, value, pattern):
    wire = _wire(_lidar())
    target = wire
    for part in path[:-1]:
        target = target[part]
    target[path[-1]] = value
    with pytest.raises(CodecError, match=pattern):
        codec.decode(_pack(wire))


def test_lidar_scan_size_limit_is_checked_both_ways():
    assert m.LidarScan.MAX_BYTES == m.MiB
    big = _lidar(beams=70_000)  # 2 x 70,000 x 8 bytes > 1 MiB
    with pytest.raises(CodecError, match=r"LidarScan: encoded size \d+ bytes exceeds the limit of 1048576"):
        codec.encode(big)
    with pytest.raises(CodecError, match="LidarScan: payload of 1048577 bytes exceeds the limit"):
        codec.decode_as(m.LidarScan, b"\x00" * (m.MiB + 1))
    assert codec.decode_as(m.LidarScan, codec.encode(_lidar(beams=60_000))).n_beams == 60_000


def test_fields_added_later_decode_to_their_defaults_from_older_payloads():
    # A ProbeConfigRequest / Reply as 0.1.0 wrote them (no arm_laser, arm_token, laser_on).
    wire = _wire(m.ProbeConfigRequest(laser_power_mw=50.0))
    # At their defaults the added fields are left out: the payload is 0.1.0's exactly.
    assert set(wire["body"]) == {"integration_time_s", "laser_power_mw"}
    old = codec.decode(_pack(wire))
    assert old == m.ProbeConfigRequest(laser_power_mw=50.0)
    assert old.arm_laser is False and old.arm_token == ""
    reply = _wire(m.ProbeConfigReply(probe_id="p", integration_time_s=0.1, laser_power_mw=1.0))
    assert "laser_on" not in reply["body"]
    assert codec.decode(_pack(reply)).laser_on is None
    lit = m.ProbeConfigReply(probe_id="p", integration_time_s=0.1, laser_power_mw=1.0, laser_on=False)
    assert _wire(lit)["body"]["laser_on"] is False and codec.decode(codec.encode(lit)) == lit
    # A field that was always there is still required.
    del wire["body"]["laser_power_mw"]
    with pytest.raises(CodecError, match=r"missing fields \['laser_power_mw'\]"):
        codec.decode(_pack(wire))
    # New payloads round-trip the new fields.
    armed = m.ProbeConfigRequest(arm_laser=True, arm_token="t")
    assert codec.decode(codec.encode(armed)) == armed
    with pytest.raises(ValueError, match="arm_laser: cannot arm the laser and set laser_power_mw 0"):
        m.ProbeConfigRequest(arm_laser=True, laser_power_mw=0.0)


def test_probe_scan_validity_flags_round_trip_and_older_scans_have_none():
    flagged = _scan(valid=[True, False])
    out = codec.decode_as(m.ProbeScan, codec.encode(flagged))
    np.testing.assert_array_equal(out.valid, [True, False])
    wire = _wire(_scan())
    assert "valid" not in wire["body"]  # as 0.1.0 wrote it
    assert codec.decode_as(m.ProbeScan, _pack(wire)).valid is None
    with pytest.raises(ValueError, match="valid: expected 2 readings"):
        _scan(valid=[True])


def test_probe_scan_detector_temperatures_round_trip_and_older_scans_have_none():
    warm = _scan(temperature_c=[-9.5, np.nan])
    out = codec.decode_as(m.ProbeScan, codec.encode(warm))
    np.testing.assert_array_equal(out.temperature_c, [-9.5, np.nan])
    wire = _wire(_scan())
    assert "temperature_c" not in wire["body"]  # as 0.1.0 wrote it
    assert codec.decode_as(m.ProbeScan, _pack(wire)).temperature_c is None
    with pytest.raises(ValueError, match="temperature_c: expected 2 readings"):
        _scan(temperature_c=[1.0])
    with pytest.raises(ValueError, match="temperature_c: expected finite values or NaN"):
        _scan(temperature_c=[1.0, np.inf])


def test_integer_counts_go_byte_planar_and_come_back_exactly():
    counts = np.array([[0, 1, 255, 256, 65535], [7, 300, 4096, 2, 9]], dtype=np.float32)
    packed = m.integer_counts(counts)
    assert packed.dtype == np.uint16 and np.array_equal(packed, counts)
    # Not lossless as uint16: left as they are.
    for bad in (counts + 0.5, counts - 1, counts * 2, np.where(counts > 0, counts, np.nan)):
        assert m.integer_counts(bad).dtype == np.float32
    scan = m.ProbeScan(stamps_ns=[1, 2], bearings=[0.0, 1.0], ranges=[1.0, np.nan],
                       spectra=packed, has_spectrum=[True, False],
                       axis=SpectralAxis.linear(200.0, 300.0, 5), integration_time_s=0.1,
                       laser_power_mw=1.0)  # fmt: skip
    wire = msgpack.unpackb(codec.encode(scan))["body"]["spectra"]
    assert wire["dtype"] == "<u2" and wire["layout"] == "delta16-byteplanes"
    # Row 0: 0, +1, +254, +1, +65279 = -257 (mod 2^16) zigzag-folded -> 0, 2, 508, 2, 513;
    # row 1: 7, +293, +3796, -4094, +7 -> 14, 586, 7592, 8187, 14. Low bytes, then high.
    folded = [0, 2, 508, 2, 513, 14, 586, 7592, 8187, 14]
    assert wire["data"] == bytes([f & 255 for f in folded] + [f >> 8 for f in folded])
    back = codec.decode_as(m.ProbeScan, codec.encode(scan))
    assert back.spectra.dtype == np.uint16 and np.array_equal(back.spectra, counts)


def test_both_integer_layouts_decode_exactly_at_every_edge():
    # Plain byte planes (0.2's first form, in tests/fixtures/recordings/0.2-dev-additions.mcap)
    # and the delta form, including the wrap-around steps 0 -> 65535 -> 0.
    rng = np.random.default_rng(4)
    rows = [rng.integers(0, 65536, (6, 33), dtype=np.uint16),
            np.array([[0, 65535, 0, 65535, 1]], np.uint16), np.zeros((3, 1), np.uint16),
            np.zeros((2, 0), np.uint16)]  # fmt: skip
    for counts in rows:
        wire = codec._encode_counts(counts)
        assert wire["layout"] == "delta16-byteplanes"
        assert np.array_equal(codec._decode_counts(wire, "spectra"), counts)
        plain = {**wire, "layout": "byteplanes",
                 "data": counts.astype("<u2").view(np.uint8).reshape(-1, 2).T.tobytes()}  # fmt: skip
        assert np.array_equal(codec._decode_counts(plain, "spectra"), counts)


def test_a_byte_planar_array_with_a_bad_layout_or_size_is_refused():
    scan = m.ProbeScan(stamps_ns=[1], bearings=[0.0], ranges=[1.0],
                       spectra=np.array([[1, 2, 3]], np.uint16), has_spectrum=[True],
                       axis=SpectralAxis.linear(200.0, 300.0, 3), integration_time_s=0.1,
                       laser_power_mw=1.0)  # fmt: skip
    wire = msgpack.unpackb(codec.encode(scan))
    for change, match in (({"layout": "zigzag"}, "layout.*zigzag"), ({"data": b"\x00" * 5}, "bytes"),
                          ({"dtype": "<f4"}, "dtype")):  # fmt: skip
        bad = {**wire, "body": {**wire["body"], "spectra": {**wire["body"]["spectra"], **change}}}
        with pytest.raises(CodecError, match=match):
            codec.decode_as(m.ProbeScan, msgpack.packb(bad, use_bin_type=True))
