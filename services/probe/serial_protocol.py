"""The RaSpectLoc serial probe protocol: frames, CRC, message types (byte layout: PROTOCOL.md).

A frame is, little endian::

    AA 55 | version u8 | type u8 | seq u16 | length u16 | payload (length bytes) | crc u16

``crc`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, xorout 0) over the
bytes from ``version`` to the end of the payload. ``length <= MAX_PAYLOAD``. A reply carries
the sequence number of the command it answers. ``FrameDecoder`` drops whatever does not
make a valid frame (garbage, CRC errors, impossible headers), counts it and resynchronises on
the next sync pair, so one corrupt byte costs at most the frames it touches.

Messages are frozen dataclasses; ``encode(msg, seq)`` gives the frame bytes and
``decode(frame)`` the message. A payload that does not match its type's layout raises
``ProtocolError`` (a ``CodecError``, so also a ``ValueError``).

Only the standard library and numpy: the probe board's install needs nothing else.
"""

from __future__ import annotations

import binascii
import enum
import struct
from dataclasses import dataclass, field

import numpy as np

from raspectloc_common.errors import CodecError

__all__ = [
    "MAX_PAYLOAD",
    "SYNC",
    "VERSION",
    "Abort",
    "Ack",
    "Acquire",
    "ErrorCode",
    "Frame",
    "FrameDecoder",
    "GetStatus",
    "Hello",
    "Info",
    "LaserBits",
    "LaserEnable",
    "MsgType",
    "Nak",
    "ProtocolError",
    "SetIntegration",
    "SetLaserPower",
    "Spectrum",
    "Status",
    "crc16_ccitt_false",
    "decode",
    "encode",
]

SYNC = b"\xaa\x55"
VERSION = 1
HEADER = struct.Struct("<2sBBHH")  # sync, version, type, seq, length
CRC = struct.Struct("<H")
MAX_PAYLOAD = 32 * 1024
"""Largest payload [bytes]: 8160 pixels as uint32 plus the SPECTRUM header."""
MAX_TEXT = 64  # NAK text [bytes]
MAX_COEFFS = 6  # calibration polynomial terms


class ProtocolError(CodecError):
    """A frame or payload that does not follow the protocol."""


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (``b"123456789"`` -> 0x29B1).

    binascii.crc_hqx is the non-reflected poly-0x1021 CRC with a caller-given start value, so
    init 0xFFFF makes it CCITT-FALSE; it runs in C (a 2 KiB spectrum costs microseconds).
    """
    return binascii.crc_hqx(data, crc)


class MsgType(enum.IntEnum):
    """Frame types: commands (host -> device) below 0x80, replies (device -> host) above."""

    HELLO = 0x01
    SET_INTEGRATION = 0x02
    SET_LASER_POWER = 0x03
    LASER_ENABLE = 0x04
    ACQUIRE = 0x05
    GET_STATUS = 0x06
    ABORT = 0x07
    ACK = 0x80
    NAK = 0x81
    INFO = 0x82
    STATUS = 0x83
    SPECTRUM = 0x84


class ErrorCode(enum.IntEnum):
    """NAK codes."""

    UNKNOWN_COMMAND = 0x01
    BAD_PAYLOAD = 0x02
    OUT_OF_RANGE = 0x03
    BUSY = 0x04
    INTERLOCK_OPEN = 0x05
    LASER_FAULT = 0x06
    NOT_READY = 0x07
    INTERNAL = 0x7F

    @classmethod
    def name_of(cls, code: int) -> str:
        try:
            return cls(code).name
        except ValueError:
            return f"UNKNOWN_0x{code:02X}"


class LaserBits(enum.IntFlag):
    """Laser state bits (ACK of LASER_ENABLE, STATUS, SPECTRUM flags)."""

    EMITTING = 0x01
    """The laser is on."""
    INTERLOCK_CLOSED = 0x02
    """The interlock allows emission (open = laser forced off)."""
    SATURATED = 0x04
    """SPECTRUM only: at least one pixel at full scale."""
    WATCHDOG_TRIPPED = 0x08
    """The watchdog turned the laser off since the last LASER_ENABLE."""


# ----------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class Hello:
    """Ask for the device description (reply: INFO)."""


@dataclass(frozen=True)
class SetIntegration:
    """Set the integration time (reply: ACK, arg = applied time [us])."""

    integration_us: int


@dataclass(frozen=True)
class SetLaserPower:
    """Set the laser power set point [mW]; does not switch the laser on (reply: ACK, arg [uW])."""

    power_mw: float


@dataclass(frozen=True)
class LaserEnable:
    """Switch the laser on (True) or off (reply: ACK, arg = LaserBits incl. the interlock)."""

    enable: bool


@dataclass(frozen=True)
class Acquire:
    """Take one spectrum (reply: ACK, arg = acquisition id; then SPECTRUM, same seq)."""


@dataclass(frozen=True)
class GetStatus:
    """Ask for the device status (reply: STATUS)."""


@dataclass(frozen=True)
class Abort:
    """Cancel a pending acquisition; no SPECTRUM follows (reply: ACK)."""


@dataclass(frozen=True)
class Ack:
    """Success. command: the MsgType answered; arg: command-specific u32 (see PROTOCOL.md)."""

    command: int
    arg: int = 0


@dataclass(frozen=True)
class Nak:
    """Refusal: the command, an ErrorCode and a short ASCII/UTF-8 text (<= 64 bytes)."""

    command: int
    code: int
    text: str = ""

    def describe(self) -> str:
        cmd = MsgType(self.command).name if self.command in MsgType._value2member_map_ else "?"
        detail = f": {self.text}" if self.text else ""
        return f"NAK 0x{self.code:02X} {ErrorCode.name_of(self.code)} to {cmd}{detail}"


@dataclass(frozen=True)
class Info:
    """The device description (reply to HELLO).

    coeffs : wavelength calibration, lambda(p) = sum_k coeffs[k] * p**k [nm], p = pixel index.
    """

    model: str
    serial_number: str
    firmware: str
    pixel_count: int
    pixel_bytes: int
    excitation_nm: float
    coeffs: tuple[float, ...]
    min_integration_us: int
    max_integration_us: int
    max_laser_power_mw: float


@dataclass(frozen=True)
class Status:
    """The device status (reply to GET_STATUS); device_time_us is sampled when it is sent."""

    busy: bool
    laser: int
    last_error: int
    device_time_us: int
    detector_temp_c: float
    integration_us: int
    laser_power_mw: float
    acquisitions: int
    watchdog_trips: int
    rx_errors: int


@dataclass(frozen=True, eq=False)
class Spectrum:
    """One acquisition. device_time_us: end of the integration; bearing_rad: head bearing.

    pixels : ndarray uint16 or uint32, shape (pixel_count,), raw counts.
    """

    acquisition_id: int
    device_time_us: int
    integration_us: int
    laser_power_mw: float
    detector_temp_c: float
    bearing_rad: float
    laser: int
    pixels: np.ndarray = field(repr=False)


_INFO = struct.Struct("<16s16s16sHBBdLLf")  # + n_coeffs * f64
_STATUS = struct.Struct("<BBBxQfLfLHH")
_SPECTRUM = struct.Struct("<LQLfffBBH")  # + pixels
_ACK = struct.Struct("<BxL")
_NAK = struct.Struct("<BB")
_U32 = struct.Struct("<L")
_F32 = struct.Struct("<f")
_U8 = struct.Struct("<B")
_EMPTY = {MsgType.HELLO: Hello, MsgType.ACQUIRE: Acquire, MsgType.GET_STATUS: GetStatus,
          MsgType.ABORT: Abort}  # fmt: skip
_TYPE_OF = {cls: t for t, cls in _EMPTY.items()} | {
    SetIntegration: MsgType.SET_INTEGRATION, SetLaserPower: MsgType.SET_LASER_POWER,
    LaserEnable: MsgType.LASER_ENABLE, Ack: MsgType.ACK, Nak: MsgType.NAK, Info: MsgType.INFO,
    Status: MsgType.STATUS, Spectrum: MsgType.SPECTRUM,
}  # fmt: skip
Message = (Hello | SetIntegration | SetLaserPower | LaserEnable | Acquire | GetStatus | Abort
           | Ack | Nak | Info | Status | Spectrum)  # fmt: skip


def _text(value: str, size: int, name: str) -> bytes:
    raw = value.encode("utf-8")
    if len(raw) > size:
        raise ValueError(f"{name}: {value!r} is longer than {size} bytes")
    return raw


def _untext(raw: bytes) -> str:
    return raw.rstrip(b"\x00").decode("utf-8", errors="replace")


def _payload(msg: Message) -> bytes:
    """The payload bytes of ``msg`` (struct.error on a value that does not fit its field)."""
    if isinstance(msg, SetIntegration):
        return _U32.pack(msg.integration_us)
    if isinstance(msg, SetLaserPower):
        return _F32.pack(msg.power_mw)
    if isinstance(msg, LaserEnable):
        return _U8.pack(1 if msg.enable else 0)
    if isinstance(msg, Ack):
        return _ACK.pack(msg.command, msg.arg)
    if isinstance(msg, Nak):
        return _NAK.pack(msg.command, msg.code) + _text(msg.text, MAX_TEXT, "nak.text")
    if isinstance(msg, Info):
        return _info_payload(msg)
    if isinstance(msg, Status):
        return _STATUS.pack(
            int(msg.busy), msg.laser, msg.last_error, msg.device_time_us, msg.detector_temp_c,
            msg.integration_us, msg.laser_power_mw, msg.acquisitions, msg.watchdog_trips,
            msg.rx_errors,
        )  # fmt: skip
    if isinstance(msg, Spectrum):
        return _spectrum_payload(msg)
    return b""


def _info_payload(msg: Info) -> bytes:
    if not 1 <= len(msg.coeffs) <= MAX_COEFFS:
        raise ValueError(f"info.coeffs: expected 1..{MAX_COEFFS} terms, got {len(msg.coeffs)}")
    if msg.pixel_bytes not in (2, 4):
        raise ValueError(f"info.pixel_bytes: expected 2 or 4, got {msg.pixel_bytes}")
    head = _INFO.pack(
        _text(msg.model, 16, "info.model"), _text(msg.serial_number, 16, "info.serial_number"),
        _text(msg.firmware, 16, "info.firmware"), msg.pixel_count, msg.pixel_bytes,
        len(msg.coeffs), msg.excitation_nm, msg.min_integration_us, msg.max_integration_us,
        msg.max_laser_power_mw,
    )  # fmt: skip
    return head + struct.pack(f"<{len(msg.coeffs)}d", *msg.coeffs)


def _spectrum_payload(msg: Spectrum) -> bytes:
    px = np.asarray(msg.pixels)
    if px.dtype not in (np.uint16, np.uint32) or px.ndim != 1:
        raise ValueError(
            f"spectrum.pixels: expected 1-D uint16 or uint32, got {px.dtype} {px.shape}"
        )
    head = _SPECTRUM.pack(
        msg.acquisition_id, msg.device_time_us, msg.integration_us, msg.laser_power_mw,
        msg.detector_temp_c, msg.bearing_rad, msg.laser, px.dtype.itemsize, px.size,
    )  # fmt: skip
    return head + px.astype(px.dtype.newbyteorder("<"), copy=False).tobytes()


def encode(msg: Message, seq: int) -> bytes:
    """The frame carrying ``msg`` with sequence number ``seq`` (0..65535)."""
    try:
        payload = _payload(msg)
    except struct.error as err:
        raise ValueError(f"{type(msg).__name__}: a value does not fit its field ({err})") from err
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"{type(msg).__name__}: payload {len(payload)} B > {MAX_PAYLOAD} B")
    head = HEADER.pack(SYNC, VERSION, _TYPE_OF[type(msg)], seq & 0xFFFF, len(payload))
    body = head[2:] + payload
    return head[:2] + body + CRC.pack(crc16_ccitt_false(body))


@dataclass(frozen=True)
class Frame:
    """A frame that passed its CRC: type (MsgType), seq and the raw payload."""

    type: MsgType
    seq: int
    payload: bytes


def _need(payload: bytes, size: int, what: str, exact: bool = True) -> None:
    if len(payload) < size or (exact and len(payload) != size):
        raise ProtocolError(f"{what}: payload of {len(payload)} B, expected {size} B")


def decode(frame: Frame) -> Message:
    """The message in ``frame``; ProtocolError if its payload does not fit its type."""
    t, p = frame.type, frame.payload
    name = t.name
    if t in _EMPTY:
        _need(p, 0, name)
        return _EMPTY[t]()
    if t is MsgType.SET_INTEGRATION:
        _need(p, 4, name)
        return SetIntegration(_U32.unpack(p)[0])
    if t is MsgType.SET_LASER_POWER:
        _need(p, 4, name)
        return SetLaserPower(_F32.unpack(p)[0])
    if t is MsgType.LASER_ENABLE:
        _need(p, 1, name)
        if p[0] not in (0, 1):  # anything but an exact 1 must never mean "on"
            raise ProtocolError(f"LASER_ENABLE: value {p[0]} is not 0 or 1")
        return LaserEnable(p[0] == 1)
    if t is MsgType.ACK:
        _need(p, _ACK.size, name)
        return Ack(*_ACK.unpack(p))
    if t is MsgType.NAK:
        _need(p, _NAK.size, name, exact=False)
        if len(p) > _NAK.size + MAX_TEXT:
            raise ProtocolError(f"NAK: text longer than {MAX_TEXT} B")
        return Nak(*_NAK.unpack(p[:2]), _untext(p[2:]))
    if t is MsgType.INFO:
        return _decode_info(p)
    if t is MsgType.STATUS:
        _need(p, _STATUS.size, name)
        f = _STATUS.unpack(p)
        return Status(bool(f[0]), *f[1:])
    return _decode_spectrum(p)


def _decode_info(p: bytes) -> Info:
    _need(p, _INFO.size, "INFO", exact=False)
    model, serial, fw, npx, nbytes, ncoef, ex, tmin, tmax, pmax = _INFO.unpack(p[: _INFO.size])
    _need(p, _INFO.size + 8 * ncoef, "INFO")
    if not 1 <= ncoef <= MAX_COEFFS or nbytes not in (2, 4) or npx < 2:
        raise ProtocolError(
            f"INFO: bad layout (coeffs {ncoef}, pixel bytes {nbytes}, pixels {npx})"
        )
    coeffs = struct.unpack(f"<{ncoef}d", p[_INFO.size :])
    return Info(_untext(model), _untext(serial), _untext(fw), npx, nbytes, ex, coeffs, tmin, tmax,
                pmax)  # fmt: skip


def _decode_spectrum(p: bytes) -> Spectrum:
    _need(p, _SPECTRUM.size, "SPECTRUM", exact=False)
    acq, t_us, integ, power, temp, bearing, laser, nbytes, npx = _SPECTRUM.unpack(
        p[: _SPECTRUM.size]
    )
    if nbytes not in (2, 4):
        raise ProtocolError(f"SPECTRUM: pixel size {nbytes} B, expected 2 or 4")
    _need(p, _SPECTRUM.size + nbytes * npx, "SPECTRUM")
    dtype = np.dtype("<u2" if nbytes == 2 else "<u4")
    pixels = np.frombuffer(p, dtype=dtype, offset=_SPECTRUM.size).astype(dtype.newbyteorder("="))
    return Spectrum(acq, t_us, integ, power, temp, bearing, laser, pixels)


# ----------------------------------------------------------------------------- decoder
@dataclass
class DecoderCounters:
    """What a FrameDecoder dropped: bytes outside frames, CRC failures, impossible headers."""

    frames: int = 0
    garbage_bytes: int = 0
    crc_errors: int = 0
    header_errors: int = 0


class FrameDecoder:
    """Splits a byte stream into CRC-checked frames, resynchronising on ``SYNC`` after errors."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counters = DecoderCounters()

    def reset(self) -> None:
        """Forget buffered bytes (after a reconnect); counters are kept."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[Frame]:
        """Append ``data``; return every complete valid frame, in order."""
        self._buf += data
        out: list[Frame] = []
        while True:
            frame, done = self._next()
            if frame is not None:
                out.append(frame)
            if done:
                return out

    def _next(self) -> tuple[Frame | None, bool]:
        """(a frame or None, whether more bytes are needed)."""
        buf, c = self._buf, self.counters
        start = buf.find(SYNC)
        if start < 0:
            keep = 1 if buf.endswith(SYNC[:1]) else 0  # a sync may straddle two reads
            c.garbage_bytes += len(buf) - keep
            del buf[: len(buf) - keep]
            return None, True
        if start:
            c.garbage_bytes += start
            del buf[:start]
        if len(buf) < HEADER.size:
            return None, True
        _, version, typ, seq, length = HEADER.unpack_from(buf)
        if version != VERSION or typ not in MsgType._value2member_map_ or length > MAX_PAYLOAD:
            # Not trusting the length of an impossible header keeps one bad byte from making
            # the decoder wait for up to MAX_PAYLOAD bytes that belong to later frames.
            c.header_errors += 1
            c.garbage_bytes += 1
            del buf[:1]
            return None, False
        end = HEADER.size + length
        if len(buf) < end + CRC.size:
            return None, True
        body = bytes(buf[2:end])
        if CRC.unpack_from(buf, end)[0] != crc16_ccitt_false(body):
            c.crc_errors += 1
            c.garbage_bytes += 1
            del buf[:1]  # resynchronise: the next sync may lie inside this bad frame
            return None, False
        del buf[: end + CRC.size]
        c.frames += 1
        return Frame(MsgType(typ), seq, body[HEADER.size - 2 :]), False
