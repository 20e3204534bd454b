"""Versioned msgpack codec for ``raspectloc_common.messages``.

Wire format (one msgpack map, string keys)::

    {"type": "<TypeName>",
     "header": {"v": <schema version>, "seq": int, "stamp_ns": int, "frame": str},
     "body": {<field>: <value>, ...}}

Values: int, float (ints accepted for floats), bool, str, nil for an absent optional; a pose
as ``[x, y, yaw]``, a twist as ``[vx, vy, wz]``; counters as a map str -> number; a numpy array
as ``{"dtype": "<f8", "shape": [..], "data": <bin, little-endian, C order>}`` with dtypes from
a per-field whitelist (``<f4``, ``<f8``, ``<i8``, ``|b1``); a spectral axis as its float64
wavenumbers array.

Decoding trusts nothing: the payload size is checked against the type's ``MAX_BYTES`` before
msgpack runs, msgpack runs with strict limits, the envelope and the header must hold exactly
their keys, every body field its expected wire type, and the message is then built through its
validating constructor (shapes, finiteness). Any failure raises ``CodecError`` naming the type,
the field, what was expected and what came; no other exception escapes :func:`decode`.

Schema evolution (docs/data-evolution.md):

- a field is added as optional with a default (``_ADDED``): a payload without it decodes to the
  default, and the encoder leaves it out at its default, so old payloads re-encode byte for byte;
- a body field this build does not know (a payload from a newer writer) is ignored: dropped,
  counted in :func:`unknown_field_counts` and logged once per type and field; the message is
  still validated. Requests (``MUST_UNDERSTAND``) are the exception: a service must not carry
  out a command other than the one sent, so their unknown fields are refused unless the caller
  passes ``unknown="ignore"`` (as the recording readers do: reading is not obeying);
- an incompatible change bumps the type's ``VERSION``, and an upgrade function from every older
  version stays in ``UPGRADES`` for ever: ``UPGRADES[(type name, v)]`` maps a body of version
  ``v`` (plain msgpack data) to one of version ``v + 1``; they are applied in order before the
  body is decoded. A version newer than the build, or one without an upgrade path, is refused.
"""

from __future__ import annotations

import logging
import math
import re
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any, TypeVar

import msgpack
import numpy as np

from raspectloc_common import messages as m
from raspectloc_common.errors import CodecError
from raspectloc_common.spectra import SpectralAxis

T = TypeVar("T", bound=m.Message)

log = logging.getLogger(__name__)

MAX_STR_LEN = 64 * 1024
MAX_ARRAY_LEN = 16  # msgpack arrays hold poses and shapes only; bulk data travels as bin
MAX_MAP_LEN = 2 * m.MAX_COUNTERS
MAX_PAYLOAD_BYTES = max(t.MAX_BYTES for t in m.MESSAGE_TYPES.values())

_ENCODING_RE = re.compile(r"application/msgpack;raspectloc\.([A-Za-z0-9_]+)/(\d+)")


def _fail(where: str, expected: str, got: Any) -> CodecError:
    """Error for a wire value ``got`` (described by type and a short repr)."""
    return _fail_text(where, expected, f"{type(got).__name__} {_short(got)}")


def _fail_text(where: str, expected: str, got: str) -> CodecError:
    return CodecError(f"{where}: expected {expected}, got {got}")


def _short(value: Any) -> str:
    # Describe containers by size: a rejected payload may be megabytes long.
    if isinstance(value, bytes | bytearray):
        return f"of {len(value)} bytes"
    if isinstance(value, dict):
        keys = sorted(map(str, value))
        return f"with keys {keys[:8]}{' ...' if len(keys) > 8 else ''}"
    if isinstance(value, list | str) and len(value) > 40:
        return f"of length {len(value)}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_num(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


# ---------------------------------------------------------------- field kinds
# Each kind is a pair (encode, decode): encode maps a message value to plain msgpack data,
# decode checks the wire value's type and returns what the message constructor takes.

Kind = tuple[Callable[[Any], Any], Callable[[Any, str], Any]]


def _scalar(check: Callable[[Any], bool], expected: str, conv: Callable[[Any], Any]) -> Kind:
    def decode(value: Any, where: str) -> Any:
        if not check(value):
            raise _fail(where, expected, value)
        return conv(value)

    return (lambda v: v), decode


INT = _scalar(_is_int, "an integer", int)
FLOAT = _scalar(_is_num, "a number", float)
BOOL = _scalar(lambda v: isinstance(v, bool), "true or false", bool)
STR = _scalar(lambda v: isinstance(v, str), "a string", str)
BYTES = _scalar(lambda v: isinstance(v, bytes), "bytes", bytes)


def _triple(cls: type, names: tuple[str, str, str]) -> Kind:
    def decode(value: Any, where: str) -> Any:
        if not (isinstance(value, list) and len(value) == 3 and all(map(_is_num, value))):
            raise _fail(where, f"a list of 3 numbers {list(names)}", value)
        return cls(*(float(v) for v in value))

    return (lambda v: [getattr(v, n) for n in names]), decode


POSE = _triple(m.Pose2D, ("x", "y", "yaw"))
TWIST = _triple(m.Twist2D, ("vx", "vy", "wz"))


def optional(kind: Kind) -> Kind:
    enc, dec = kind
    return (lambda v: None if v is None else enc(v)), (
        lambda v, where: None if v is None else dec(v, where)
    )


def _encode_array(arr: np.ndarray, allowed: tuple[str, ...]) -> dict[str, Any]:
    little = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))
    if little.dtype.str not in allowed:
        raise CodecError(f"array dtype {arr.dtype} is not one of {', '.join(allowed)}")
    return {"dtype": little.dtype.str, "shape": list(little.shape), "data": little.tobytes()}


def _decode_array(value: Any, where: str, allowed: tuple[str, ...], ndim: int) -> np.ndarray:
    if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
        raise _fail(where, "an array map with keys dtype, shape, data", value)
    dtype, shape, data = value["dtype"], value["shape"], value["data"]
    if dtype not in allowed:
        raise _fail(f"{where}.dtype", f"one of {', '.join(allowed)}", dtype)
    if not (
        isinstance(shape, list) and len(shape) == ndim and all(_is_int(s) and s >= 0 for s in shape)
    ):
        raise _fail(f"{where}.shape", f"a list of {ndim} non-negative integers", shape)
    if not isinstance(data, bytes):
        raise _fail(f"{where}.data", "binary data", data)
    item = np.dtype(dtype).itemsize
    if math.prod(shape) * item != len(data):
        raise _fail_text(
            f"{where}.data",
            f"{math.prod(shape) * item} bytes for shape {shape} {dtype}",
            f"{len(data)} bytes",
        )
    arr = np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape)
    if arr.dtype.kind == "b" and arr.size and int(arr.view(np.uint8).max()) > 1:
        raise _fail_text(where, "bool bytes 0 or 1", f"byte {int(arr.view(np.uint8).max())}")
    return arr


def _encode_counts(arr: np.ndarray) -> dict[str, Any]:
    """ProbeScan spectra: floats as any array; uint16 counts as ``delta16-byteplanes``.

    Counts change little from pixel to pixel, so each row is sent as its first count and then
    the differences to the previous pixel (modulo 2^16, zigzag-folded so that small negative
    steps are small numbers too), all low bytes first, then all high bytes: the high bytes are
    then nearly all zero. The demo's recording is 11 % smaller than with plain ``byteplanes``
    (0.2's first form, still read; benchmarks/reports/2026-12-17-recording-size-delta.md) and
    42 % smaller than with float32 spectra (with 2026-12-17-recording-size.md). Lossless by
    construction.
    """
    if arr.dtype != np.uint16:
        return _encode_array(arr, FLOATS)
    counts = np.ascontiguousarray(arr, dtype="<u2")
    steps = counts.copy()
    if steps.ndim == 2 and steps.shape[1] > 1:
        steps[:, 1:] -= counts[:, :-1]  # wraps modulo 2^16: uint16 arithmetic
    signed = steps.view("<i2")
    folded = ((signed << 1) ^ (signed >> 15)).view("<u2")  # zigzag: 0, -1, 1, -2 -> 0, 1, 2, 3
    planes = folded.view(np.uint8).reshape(-1, 2).T.tobytes()
    return {"dtype": "<u2", "shape": list(counts.shape), "data": planes, "layout": DELTA_PLANES}


def _decode_counts(value: Any, where: str) -> np.ndarray:
    if not (isinstance(value, dict) and "layout" in value):
        return _decode_array(value, where, FLOATS, 2)
    if value["layout"] not in (BYTE_PLANES, DELTA_PLANES):
        raise _fail(f"{where}.layout", f"{BYTE_PLANES!r} or {DELTA_PLANES!r}", value["layout"])
    if set(value) != {"dtype", "shape", "data", "layout"}:
        raise _fail(where, "a byte-planar array map with keys dtype, shape, data, layout", value)
    plain = _decode_array({k: value[k] for k in ("dtype", "shape", "data")}, where, ("<u2",), 2)
    shape = plain.shape
    planes = np.frombuffer(value["data"], dtype=np.uint8).reshape(2, -1)
    # The two planes joined by whole-array shifts: a transposing copy (planes.T) moves one
    # byte at a time (the whole decode of a 361 x 512 scan 1.5 -> 0.65 ms with this and the
    # in-place zigzag; benchmarks/reports/2026-12-18-hot-paths-messages.md).
    words = planes[1].astype("<u2")
    words <<= 8
    words |= planes[0]
    words = words.reshape(shape)
    if value["layout"] == BYTE_PLANES:
        return words
    sign = words & 1
    np.negative(sign, out=sign)  # 0 or 0xFFFF (uint16 arithmetic)
    words >>= 1
    words ^= sign  # zigzag undone
    return np.cumsum(words, axis=1, dtype="<u2", out=words)  # modulo 2^16, as encoded


BYTE_PLANES = "byteplanes"
"""uint16 counts, all low bytes then all high bytes (0.2's first integer form)."""
DELTA_PLANES = "delta16-byteplanes"
"""uint16 counts as per-row zigzag-folded pixel-to-pixel differences, byte-planar."""
COUNTS: Kind = (_encode_counts, _decode_counts)


def array(allowed: tuple[str, ...], ndim: int) -> Kind:
    return (lambda v: _encode_array(v, allowed)), (lambda v, w: _decode_array(v, w, allowed, ndim))


def _decode_axis(value: Any, where: str) -> SpectralAxis:
    wn = _decode_array(value, where, ("<f8",), 1)
    try:
        return SpectralAxis(wn)
    except ValueError as err:
        raise CodecError(f"{where}: {err}") from err


AXIS: Kind = (lambda v: _encode_array(v.wavenumbers, ("<f8",)), _decode_axis)


def _decode_counters(value: Any, where: str) -> dict[str, int | float]:
    if not isinstance(value, dict):
        raise _fail(where, "a map of name -> number", value)
    for key, number in value.items():
        if not isinstance(key, str):
            raise _fail(f"{where} key", "a string", key)
        if not _is_num(number):
            raise _fail(f"{where}[{key!r}]", "a number", number)
    return dict(value)


COUNTERS: Kind = (dict, _decode_counters)
COV = array(("<f8",), 2)
FLOATS = ("<f4", "<f8")

_BODIES: dict[type, dict[str, Kind]] = {
    m.ProbeScan: {
        "stamps_ns": array(("<i8",), 1),
        "bearings": array(("<f8",), 1),
        "ranges": array(("<f8",), 1),
        "spectra": COUNTS,
        "has_spectrum": array(("|b1",), 1),
        "axis": AXIS,
        "integration_time_s": FLOAT,
        "laser_power_mw": FLOAT,
        "probe_id": STR,
        "valid": optional(array(("|b1",), 1)),
        "temperature_c": optional(array(("<f8",), 1)),
    },
    m.LidarScan: {
        "angles": array(("<f8",), 1),
        "ranges": array(("<f8",), 1),
        "range_min": FLOAT,
        "range_max": FLOAT,
        "mount": POSE,
        "sensor_id": STR,
    },
    m.Odometry: {"pose": POSE, "twist": optional(TWIST), "covariance": optional(COV)},
    m.Truth: {"pose": POSE},
    m.Clock: {"sim_time_ns": INT},
    m.PoseEstimate: {
        "pose": POSE,
        "covariance": COV,
        "particle_count": INT,
        "converged": BOOL,
        "update_stamp_ns": INT,
        "from_update": BOOL,
    },
    m.ParticleCloud: {"poses": array(FLOATS, 2), "weights": array(FLOATS, 1)},
    m.Diagnostics: {"service": STR, "counters": COUNTERS},
    m.SetPoseRequest: {"pose": POSE, "covariance": COV},
    m.GlobalLocaliseRequest: {},
    m.StatusRequest: {},
    m.StatusReply: {
        "service": STR,
        "state": STR,
        "converged": BOOL,
        "pose": optional(POSE),
        "counters": COUNTERS,
    },
    m.ProbeConfigRequest: {
        "integration_time_s": optional(FLOAT),
        "laser_power_mw": optional(FLOAT),
        "arm_laser": BOOL,
        "arm_token": STR,
    },
    m.ProbeConfigReply: {
        "probe_id": STR,
        "integration_time_s": FLOAT,
        "laser_power_mw": FLOAT,
        "laser_on": optional(BOOL),
        "interlock_closed": optional(BOOL),
    },
    m.Ack: {"message": STR},
    m.ReplayControlRequest: {"command": STR, "count": INT},
    m.ReplayControlReply: {"state": STR, "published": INT, "total": INT, "position_ns": INT},
    m.ErrorReply: {"code": STR, "message": STR},
    m.MapRequest: {},
    m.MapReply: {"source": STR, "media_type": STR, "archive": BYTES, "sha256": STR},
}
_HEADER_KEYS = {"v", "seq", "stamp_ns", "frame"}
# Body fields added after a type's first release, with the value a payload written before them
# decodes to (the additive rule: a new field is optional with a default, so everything ever
# written still decodes; the schema version stays). Every other field must be present. The
# encoder leaves an added field out while it holds its default.
_ADDED: dict[type, dict[str, Any]] = {
    m.ProbeScan: {"valid": None, "temperature_c": None},
    m.ProbeConfigRequest: {"arm_laser": False, "arm_token": ""},
    m.ProbeConfigReply: {"laser_on": None, "interlock_closed": None},
    m.PoseEstimate: {"from_update": True},
}

# Incompatible changes: (type name, version v) -> function turning a body of version v (plain
# msgpack data, as unpacked) into a body of version v + 1. A type at VERSION n keeps one entry
# for every v < n for ever, so every payload ever written still decodes. Empty today: every
# type is at version 1 (tests register a synthetic 0 -> 1 upgrade to exercise the mechanism).
Upgrade = Callable[[dict[str, Any]], dict[str, Any]]
UPGRADES: dict[tuple[str, int], Upgrade] = {}

# Requests are commands: a service that ignored a field it does not know would carry out a
# different command than the one sent (and reply success), so unknown fields are refused here
# by default. Everything else (data, replies) ignores them.
MUST_UNDERSTAND: frozenset[type[m.Message]] = frozenset(
    {
        m.SetPoseRequest,
        m.GlobalLocaliseRequest,
        m.StatusRequest,
        m.ProbeConfigRequest,
        m.ReplayControlRequest,
        m.MapRequest,
    }
)
UNKNOWN_POLICIES = ("ignore", "reject")

# Unknown fields seen, by (type name, field name); bounded, as names come from the wire.
MAX_UNKNOWN_KEYS = 256
_OTHER_FIELDS = "<other fields>"
_unknown_lock = threading.Lock()
_unknown_counts: Counter[tuple[str, str]] = Counter()


def unknown_field_counts() -> dict[tuple[str, str], int]:
    """(type name, field name) -> number of decoded payloads in which that body field was
    unknown to this build and ignored (since start or :func:`reset_unknown_field_counts`).
    At most ``MAX_UNKNOWN_KEYS`` names are kept; later ones count under ``"<other fields>"``."""
    with _unknown_lock:
        return dict(_unknown_counts)


def reset_unknown_field_counts() -> None:
    with _unknown_lock:
        _unknown_counts.clear()


def _count_unknown(cls: type[m.Message], names: list[str]) -> None:
    new = []
    with _unknown_lock:
        for name in names:
            key = (cls.TYPE_NAME, name[:64])
            if key not in _unknown_counts and len(_unknown_counts) >= MAX_UNKNOWN_KEYS:
                key = (cls.TYPE_NAME, _OTHER_FIELDS)
            if key not in _unknown_counts:
                new.append(key[1])
            _unknown_counts[key] += 1
    if new:  # once per (type, field): a newer writer sends it in every message
        log.warning(
            "%s: ignoring body fields this build does not know: %s (a newer writer?)",
            cls.TYPE_NAME,
            ", ".join(map(repr, new)),
        )


def reads_version(cls: type[m.Message], version: int) -> bool:
    """Whether a ``cls`` body of schema ``version`` decodes here (the current version, or an
    older one with an upgrade registered for every step)."""
    if version == cls.VERSION:
        return True
    return 0 <= version < cls.VERSION and all(
        (cls.TYPE_NAME, v) in UPGRADES for v in range(version, cls.VERSION)
    )


def _upgrade(cls: type[m.Message], version: int, body: Any) -> Any:
    for v in range(version, cls.VERSION):
        if not isinstance(body, dict):
            raise _fail(f"{cls.TYPE_NAME}.body (version {v})", "a map", body)
        try:
            body = UPGRADES[(cls.TYPE_NAME, v)](dict(body))
        except Exception as err:  # an old payload the upgrade cannot handle: refuse it
            raise CodecError(
                f"{cls.TYPE_NAME}.body: upgrade from version {v} failed "
                f"({type(err).__name__}: {err})"
            ) from err
    return body


def _is_default(value: Any, default: Any) -> bool:
    """Whether an added field holds its default, so the payload leaves it out: a message that
    does not use a field added later encodes exactly as before it existed (and older readers
    still read it)."""
    if default is None:
        return value is None
    return type(value) is type(default) and value == default


def body_fields(cls: type[m.Message]) -> tuple[str, ...]:
    """Names of the body fields of message type ``cls`` on the wire."""
    return tuple(_BODIES[cls])


# ---------------------------------------------------------------- public API


def encode(msg: m.Message) -> bytes:
    """Serialise ``msg``; ``CodecError`` if it is not a message or exceeds its MAX_BYTES."""
    cls = type(msg)
    spec = _BODIES.get(cls)
    if spec is None:
        raise CodecError(f"encode: expected a raspectloc message, got {cls.__name__}")
    h = msg.header
    header = {"v": cls.VERSION, "seq": h.seq, "stamp_ns": h.stamp_ns, "frame": h.frame}
    added = _ADDED.get(cls, {})
    body = {
        name: enc(getattr(msg, name))
        for name, (enc, _dec) in spec.items()
        if not (name in added and _is_default(getattr(msg, name), added[name]))
    }
    data = msgpack.packb({"type": cls.TYPE_NAME, "header": header, "body": body}, use_bin_type=True)
    if len(data) > cls.MAX_BYTES:
        raise CodecError(
            f"{cls.TYPE_NAME}: encoded size {len(data)} bytes exceeds the limit of {cls.MAX_BYTES}"
        )
    return data


def decode(
    data: bytes | bytearray | memoryview,
    expected_type: type[m.Message] | None = None,
    *,
    unknown: str | None = None,
) -> m.Message:
    """Parse and validate a payload; ``expected_type`` (if given) must match its type.

    unknown : what to do with body fields this build does not know: "ignore" (drop, count in
        :func:`unknown_field_counts`), "reject" (``CodecError``), or None = the type's rule
        (reject for ``MUST_UNDERSTAND`` requests, ignore for everything else).
    Raises ``CodecError`` on any failure (and nothing else).
    """
    if expected_type is not None and expected_type not in _BODIES:
        raise CodecError(
            f"decode: expected_type {expected_type!r} is not a raspectloc message type"
        )
    if unknown is not None and unknown not in UNKNOWN_POLICIES:
        raise CodecError(f"decode: unknown must be 'ignore', 'reject' or None, got {unknown!r}")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise _fail("payload", "bytes", data)
    limit = expected_type.MAX_BYTES if expected_type is not None else MAX_PAYLOAD_BYTES
    name = expected_type.TYPE_NAME if expected_type is not None else "payload"
    size = memoryview(data).nbytes
    if size > limit:
        raise CodecError(
            f"{name}: payload of {size} bytes exceeds the limit of {limit} (refused before decoding)"
        )
    try:
        return _decode(data, expected_type, size, unknown)
    except CodecError:
        raise
    except Exception as err:  # safety net: the contract is "CodecError only"; keep the cause
        raise CodecError(f"{name}: payload rejected ({type(err).__name__}: {err})") from err


def decode_as(
    cls: type[T], data: bytes | bytearray | memoryview, *, unknown: str | None = None
) -> T:
    """Typed :func:`decode`: the payload must hold a ``cls`` message."""
    return decode(data, cls, unknown=unknown)  # type: ignore[return-value]


def encoding_of(cls: type[m.Message]) -> str:
    """Zenoh encoding string of message type ``cls``."""
    return cls.ENCODING


def type_for_encoding(encoding: str) -> type[m.Message]:
    """Message type named by a Zenoh encoding string; ``CodecError`` if unknown or a wrong version."""
    match = _ENCODING_RE.fullmatch(str(encoding))
    if match is None:
        raise _fail_text(
            "encoding", "application/msgpack;raspectloc.<Type>/<version>", repr(str(encoding))
        )
    cls = m.MESSAGE_TYPES.get(match.group(1))
    if cls is None:
        raise CodecError(f"encoding: unknown message type {match.group(1)!r}")
    if not reads_version(cls, int(match.group(2))):
        raise CodecError(
            f"encoding: {cls.TYPE_NAME} version {match.group(2)} not supported (reads {cls.VERSION})"
        )
    return cls


def _unpack(data: bytes | bytearray | memoryview, limit: int) -> Any:
    try:
        return msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_bin_len=limit,
            max_str_len=MAX_STR_LEN,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
            max_ext_len=0,
        )
    except Exception as err:  # msgpack raises ValueError, FormatError, StackError, ExtraData, ...
        raise CodecError(
            f"payload: not valid msgpack within limits ({type(err).__name__}: {err})"
        ) from err


def _decode(
    data: bytes | bytearray | memoryview,
    expected: type[m.Message] | None,
    size: int,
    unknown: str | None,
) -> m.Message:
    top = _unpack(data, size)
    if not isinstance(top, dict) or set(top) != {"type", "header", "body"}:
        raise _fail("payload", "a map with keys type, header, body", top)
    cls = m.MESSAGE_TYPES.get(top["type"]) if isinstance(top["type"], str) else None
    if cls is None:
        raise _fail("payload.type", "a known message type", top["type"])
    if expected is not None and cls is not expected:
        raise CodecError(f"payload.type: expected {expected.TYPE_NAME}, got {cls.TYPE_NAME}")
    if size > cls.MAX_BYTES:
        raise CodecError(
            f"{cls.TYPE_NAME}: payload of {size} bytes exceeds the limit of {cls.MAX_BYTES}"
        )
    header, version = _decode_header(cls, top["header"])
    body = _upgrade(cls, version, top["body"])
    spec = _BODIES[cls]
    if not isinstance(body, dict):
        raise _fail(f"{cls.TYPE_NAME}.body", "a map", body)
    added = _ADDED.get(cls, {})
    missing = sorted(set(spec) - set(body) - set(added))
    extra = sorted(map(str, set(body) - set(spec)))  # str, or bytes (strict_map_key allows them)
    policy = unknown or ("reject" if cls in MUST_UNDERSTAND else "ignore")
    refused = extra if policy == "reject" else []
    if missing or refused:
        what = [f"missing fields {missing}"] if missing else []
        what += [f"unknown fields {refused}"] if refused else []
        raise CodecError(f"{cls.TYPE_NAME}.body: {', '.join(what)}")
    kwargs = {
        name: dec(body[name], f"{cls.TYPE_NAME}.{name}") if name in body else added[name]
        for name, (_enc, dec) in spec.items()
    }
    try:
        msg = cls(header=header, **kwargs)
    except (ValueError, TypeError) as err:
        raise CodecError(f"{cls.TYPE_NAME}: {err}") from err
    if extra:  # counted only once the message is valid: a rejected payload counts elsewhere
        _count_unknown(cls, extra)
    return msg


def _decode_header(cls: type[m.Message], value: Any) -> tuple[m.Header, int]:
    where = f"{cls.TYPE_NAME}.header"
    if not isinstance(value, dict) or set(value) != _HEADER_KEYS:
        raise _fail(where, "a map with keys v, seq, stamp_ns, frame", value)
    if not _is_int(value["v"]):
        raise _fail(f"{where}.v", "an integer schema version", value["v"])
    version = value["v"]
    if not reads_version(cls, version):
        why = "" if version > cls.VERSION else f", with no upgrade from version {version}"
        raise CodecError(
            f"{where}.v: schema version {version} not supported "
            f"(this build reads {cls.VERSION}{why})"
        )
    for key, check, expected in (
        ("seq", _is_int, "an integer"),
        ("stamp_ns", _is_int, "an integer"),
    ):
        if not check(value[key]):
            raise _fail(f"{where}.{key}", expected, value[key])
    if not isinstance(value["frame"], str):
        raise _fail(f"{where}.frame", "a string", value["frame"])
    try:
        header = m.Header(seq=value["seq"], stamp_ns=value["stamp_ns"], frame=value["frame"])
    except (ValueError, TypeError) as err:
        raise CodecError(f"{where}: {err}") from err
    return header, version
