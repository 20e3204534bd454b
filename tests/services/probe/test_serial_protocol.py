"""Frames, CRC and message layouts of the serial probe protocol."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from services.probe import serial_protocol as sp


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE written out from its definition (poly 0x1021, init 0xFFFF)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


@pytest.mark.parametrize(
    ("data", "expected"),
    [(b"123456789", 0x29B1), (b"", 0xFFFF), (b"A", 0xB915), (b"\x00" * 4, 0x84C0)],
)
def test_crc_known_vectors(data, expected):
    assert sp.crc16_ccitt_false(data) == expected
    assert crc_bitwise(data) == expected


def test_crc_matches_bitwise_on_random_data():
    rng = np.random.default_rng(1)
    for n in (1, 7, 100, 2048):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert sp.crc16_ccitt_false(data) == crc_bitwise(data)


def test_frame_layout_is_little_endian_with_crc_over_version_to_payload():
    frame = sp.encode(sp.SetIntegration(0x01020304), seq=0x0A0B)
    assert frame[:2] == b"\xaa\x55"
    assert frame[2] == sp.VERSION and frame[3] == sp.MsgType.SET_INTEGRATION
    assert frame[4:6] == b"\x0b\x0a" and frame[6:8] == b"\x04\x00"
    assert frame[8:12] == b"\x04\x03\x02\x01"
    assert struct.unpack("<H", frame[12:])[0] == crc_bitwise(frame[2:12])


MESSAGES = [
    sp.Hello(),
    sp.SetIntegration(12_345),
    sp.SetLaserPower(150.5),
    sp.LaserEnable(True),
    sp.LaserEnable(False),
    sp.Acquire(),
    sp.GetStatus(),
    sp.Abort(),
    sp.Ack(sp.MsgType.ACQUIRE, 77),
    sp.Nak(sp.MsgType.SET_INTEGRATION, sp.ErrorCode.OUT_OF_RANGE, "20000000 us"),
    sp.Info("RSL", "SN1", "1.2", 1024, 2, 785.0, (790.0, 0.12, -1e-6), 1000, 10_000_000, 450.0),
    sp.Status(True, 3, 0, 2**40, -9.5, 10_000, 100.0, 5, 1, 2),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    frames = sp.FrameDecoder().feed(sp.encode(msg, 42))
    assert len(frames) == 1 and frames[0].seq == 42
    out = sp.decode(frames[0])
    if isinstance(msg, sp.SetLaserPower):
        assert out.power_mw == pytest.approx(msg.power_mw)  # float32 on the wire
    else:
        assert out == msg


@pytest.mark.parametrize("dtype", [np.uint16, np.uint32])
def test_spectrum_round_trip(dtype):
    px = np.array([0, 1, np.iinfo(dtype).max, 1234], dtype=dtype)
    msg = sp.Spectrum(9, 123_456_789, 10_000, 100.0, -10.0, 1.25, 3, px)
    out = sp.decode(sp.FrameDecoder().feed(sp.encode(msg, 1))[0])
    assert out.pixels.dtype == dtype and np.array_equal(out.pixels, px)
    assert (out.acquisition_id, out.device_time_us, out.integration_us) == (9, 123_456_789, 10_000)
    assert out.bearing_rad == pytest.approx(1.25)


def test_oversized_payload_refused():
    px = np.zeros(sp.MAX_PAYLOAD // 2, dtype=np.uint16)
    with pytest.raises(ValueError, match="payload"):
        sp.encode(sp.Spectrum(1, 0, 1, 0.0, 0.0, 0.0, 0, px), 0)


def test_value_out_of_field_range_is_value_error():
    with pytest.raises(ValueError, match="SetIntegration"):
        sp.encode(sp.SetIntegration(-1), 0)


def test_decoder_split_reads_and_garbage():
    frames = [sp.encode(sp.Ack(1, i), i) for i in range(5)]
    stream = b"\x00\xaa" + frames[0] + b"junk\xaa" + frames[1] + frames[2] + b"\x55" + frames[3]
    stream += frames[4]
    dec = sp.FrameDecoder()
    got = []
    for i in range(0, len(stream), 3):  # every frame arrives in pieces
        got += dec.feed(stream[i : i + 3])
    assert [f.seq for f in got] == [0, 1, 2, 3, 4]
    assert dec.counters.garbage_bytes == 2 + 5 + 1


def test_decoder_drops_crc_error_and_resyncs_on_next_frame():
    good = sp.encode(sp.Ack(1, 1), 1)
    bad = bytearray(sp.encode(sp.Ack(1, 2), 2))
    bad[9] ^= 0xFF
    dec = sp.FrameDecoder()
    got = dec.feed(bytes(bad) + good)
    assert [f.seq for f in got] == [1]
    assert dec.counters.crc_errors == 1


def test_decoder_impossible_length_does_not_swallow_later_frames():
    bogus = b"\xaa\x55\x01\x80\x00\x00\xff\xff"  # length 65535 > MAX_PAYLOAD
    good = sp.encode(sp.Ack(1, 1), 7)
    dec = sp.FrameDecoder()
    assert [f.seq for f in dec.feed(bogus + good)] == [7]
    assert dec.counters.header_errors == 1


def test_decoder_random_noise_never_raises_and_recovers():
    rng = np.random.default_rng(3)
    dec = sp.FrameDecoder()
    for _ in range(50):
        dec.feed(rng.integers(0, 256, 200, dtype=np.uint8).tobytes())
    dec.reset()
    assert [f.seq for f in dec.feed(sp.encode(sp.Hello(), 5))] == [5]


@pytest.mark.parametrize(
    ("typ", "payload", "match"),
    [
        (sp.MsgType.SET_INTEGRATION, b"\x01\x02", "SET_INTEGRATION: payload of 2 B"),
        (sp.MsgType.HELLO, b"\x00", "HELLO"),
        (sp.MsgType.LASER_ENABLE, b"\x02", "not 0 or 1"),
        (sp.MsgType.LASER_ENABLE, b"\xff", "not 0 or 1"),
        (sp.MsgType.SPECTRUM, b"\x00" * 10, "SPECTRUM"),
        (sp.MsgType.INFO, b"\x00" * 20, "INFO"),
    ],
)
def test_malformed_payloads_raise_protocol_error(typ, payload, match):
    with pytest.raises(sp.ProtocolError, match=match):
        sp.decode(sp.Frame(typ, 0, payload))


def test_nak_describe_names_the_code():
    nak = sp.Nak(sp.MsgType.LASER_ENABLE, sp.ErrorCode.INTERLOCK_OPEN, "interlock open")
    assert nak.describe() == "NAK 0x05 INTERLOCK_OPEN to LASER_ENABLE: interlock open"
    assert "UNKNOWN_0x42" in sp.Nak(sp.MsgType.ACQUIRE, 0x42).describe()
