"""Recordings: MCAP files of raw bus payloads, written crash-safely and read with recovery.

File layout (written by :class:`RecordingWriter`)::

    Header (profile "raspectloc")
    Metadata "raspectloc"   software version, root, start time, ... (str -> str)
    Attachments             e.g. "deployment.yaml", "map.tar" (written first: they survive a crash)
    Chunk, MessageIndex...  zstd chunks of Schema / Channel / Message records
    Metadata "recorder_stats"  counters at close (absent after a crash)
    DataEnd, summary, Footer

- one channel per key: topic = key suffix relative to the root (``probe/scan``), message
  encoding ``msgpack``, channel metadata ``zenoh_key``, ``zenoh_encoding``, ``schema_name``,
  ``schema_version``; schema = a small JSON Schema (encoding ``jsonschema``) named after the
  message type;
- message data = the payload bytes exactly as received; log time = receive time [ns, Unix],
  nondecreasing through the file (so file order is log-time order); publish time = the payload
  header's ``stamp_ns``.

Reading decoded messages (:func:`iter_messages`) skips a message whose payload does not
decode (a bug in its writer, a type or version this build cannot read) instead of ending the
read: it is counted per topic and reason in a :class:`SkippedMessages` the caller passes (and
logged once per topic), so one bad message never hides the rest of a file. Body fields this
build does not know are ignored (``codec.decode(..., unknown="ignore")``); docs/data-evolution.md.

Crash safety: records go straight to the OS (no user-space buffer), a chunk is closed when it
exceeds ``chunk_size`` bytes or is older than ``flush_interval_s``, so a killed writer loses at
most the open chunk. Reading goes record by record with its own framing, not through the
summary, so a file without footer (killed writer, full disk) or with a damaged chunk yields every
message before the damage; :func:`recover` rewrites such a file as a clean one.
"""

from __future__ import annotations

import fnmatch
import io
import json
import logging
import os
import re
import struct
import time
from collections import Counter, deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from raspectloc_common import __version__, codec
from raspectloc_common import messages as m
from raspectloc_common.errors import CodecError, RaSpectLocError

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "raspectloc"
MESSAGE_ENCODING = "msgpack"
MAX_RECORD_BYTES = 1 << 30  # far above any payload (ProbeScan.MAX_BYTES = 32 MiB) + chunking
_SPLIT_NAME = "{stem}_{index:04d}{suffix}"


class RecordingError(RaSpectLocError):
    """A recording cannot be read or written (names the file and what was recovered)."""


class DiskFullError(RecordingError):
    """Writing a recording failed with an OS error (no space, quota, I/O error)."""

    exit_status = 1


@dataclass(frozen=True)
class WriterParams:
    """How recordings are written."""

    chunk_size: int = 1024 * 1024
    """Uncompressed bytes per chunk [B]; a chunk closes once it exceeds this (1 KiB..256 MiB)."""
    compression: str = "zstd"
    """Chunk compression: 'zstd' or 'none'."""
    flush_interval_s: float = 1.0
    """A chunk open longer than this is closed at the next poll [s] (> 0): bounds crash loss."""
    split_size: int = 0
    """Start a new file once this many bytes are written [B] (0 = never; else >= 64 KiB)."""
    split_duration_s: float = 0.0
    """Start a new file once it spans this much log time [s] (0 = never)."""
    overwrite: bool = False
    """Replace existing output files instead of refusing."""

    def __post_init__(self) -> None:
        if not 1024 <= self.chunk_size <= 256 * 1024 * 1024:
            raise ValueError(f"chunk_size: expected 1024..268435456 bytes, got {self.chunk_size}")
        if self.compression not in ("zstd", "none"):
            raise ValueError(f"compression: expected 'zstd' or 'none', got {self.compression!r}")
        if not self.flush_interval_s > 0:
            raise ValueError(f"flush_interval_s: expected > 0, got {self.flush_interval_s}")
        if self.split_size != 0 and self.split_size < 64 * 1024:
            raise ValueError(f"split_size: expected 0 or >= 65536 bytes, got {self.split_size}")
        if self.split_duration_s < 0:
            raise ValueError(f"split_duration_s: expected >= 0, got {self.split_duration_s}")

    @property
    def splits(self) -> bool:
        return self.split_size > 0 or self.split_duration_s > 0


@dataclass(frozen=True)
class FileAttachment:
    """An attachment to store in every output file."""

    name: str
    media_type: str
    data: bytes


class RecordedMessage(NamedTuple):
    """One raw message of a recording. Times in ns; data = the payload bytes as recorded."""

    topic: str
    encoding: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class DecodedMessage(NamedTuple):
    """One decoded message: topic (key suffix), log time [ns] and the validated message."""

    topic: str
    log_time_ns: int
    message: m.Message


def key_matches(pattern: str, topic: str) -> bool:
    """Zenoh-style match of a key expression against a topic: ``*`` = one chunk, ``**`` = any
    number of chunks (also none), other chunks may hold ``*`` as a wildcard within the chunk."""
    return _match(pattern.split("/"), topic.split("/"))


def _match(pat: list[str], parts: list[str]) -> bool:
    if not pat:
        return not parts
    if pat[0] == "**":
        plain = next((i for i, c in enumerate(parts) if c.startswith("@")), len(parts))
        return any(_match(pat[1:], parts[i:]) for i in range(plain + 1))
    if not parts or parts[0].startswith("@"):
        return False  # like Zenoh: wildcards never match '@' chunks
    return fnmatch.fnmatchcase(parts[0], pat[0]) and _match(pat[1:], parts[1:])


# ---------------------------------------------------------------- writing


class _DirectFile:
    """Unbuffered output: every write reaches the OS at once (a SIGKILL loses nothing written)."""

    def __init__(self, path: Path, overwrite: bool) -> None:
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        try:
            self._fd = os.open(path, flags, 0o644)
        except FileExistsError as err:
            raise RecordingError(
                f"{path}: exists already (choose another name or overwrite)"
            ) from err
        except OSError as err:
            raise RecordingError(f"{path}: cannot create: {err.strerror}") from err
        self.path = path
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            done = os.write(self._fd, view)
            self._pos += done
            view = view[done:]
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        os.close(self._fd)


def _json_schema(cls: type[m.Message]) -> bytes:
    """A small JSON Schema of the msgpack map (field names; values follow the codec's rules)."""
    body = {name: {} for name in codec.body_fields(cls)}
    schema = {
        "title": f"{cls.TYPE_NAME} v{cls.VERSION} (raspectloc_common.codec)",
        "type": "object",
        "required": ["type", "header", "body"],
        "properties": {
            "type": {"const": cls.TYPE_NAME},
            "header": {"type": "object", "required": ["v", "seq", "stamp_ns", "frame"]},
            "body": {"type": "object", "required": list(body), "properties": body},
        },
    }
    return json.dumps(schema, separators=(",", ":")).encode()


class _McapFile:
    """One output file: its Writer, channels by (topic, encoding), sizes and times."""

    def __init__(self, path: Path, params: WriterParams) -> None:
        self.file = _DirectFile(path, params.overwrite)
        compression = CompressionType.ZSTD if params.compression == "zstd" else CompressionType.NONE
        self.writer = Writer(self.file, chunk_size=params.chunk_size, compression=compression)
        self.channels: dict[tuple[str, str], int] = {}
        self.schemas: dict[str, int] = {}
        self.first_log_ns: int | None = None
        self.chunk_opened: float | None = None
        self.messages = 0


class RecordingWriter:
    """Write raw payloads to ``path`` (or ``<stem>_0000<suffix>``, ... when splitting).

    metadata : name -> (str -> str) records written at the start of every file
    attachments : written at the start of every file
    root : the bus root, stored per channel as ``zenoh_key`` = ``<root>/<topic>``
    Raises ``RecordingError`` if a file exists (unless ``params.overwrite``), ``DiskFullError``
    on any OS write error (the file written so far stays readable up to the last chunk).
    """

    def __init__(
        self,
        path: str | Path,
        params: WriterParams = WriterParams(),
        *,
        root: str = "",
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        attachments: Sequence[FileAttachment] = (),
    ) -> None:
        self.params = params
        self.root = root
        self._base = Path(path)
        self._metadata = {"raspectloc": {"software_version": __version__, "root": root}}
        self._metadata.update({k: dict(v) for k, v in (metadata or {}).items()})
        self._attachments = tuple(attachments)
        self.paths: list[Path] = []
        self.messages_written = 0
        self._last_log_ns = 0
        self._failed = False
        self._file: _McapFile | None = None
        self._open_next()

    def _open_next(self) -> None:
        index = len(self.paths)
        path = self._base
        if self.params.splits:
            name = _SPLIT_NAME.format(stem=self._base.stem, index=index, suffix=self._base.suffix)
            path = self._base.with_name(name)
        f = _McapFile(path, self.params)
        self._file = f
        self.paths.append(path)
        with self._guard():
            f.writer.start(profile=PROFILE, library=f"raspectloc {__version__}")
            for name, data in self._metadata.items():
                f.writer.add_metadata(name, {**data, "split_index": str(index)})
            now = time.time_ns()
            for a in self._attachments:
                f.writer.add_attachment(now, now, a.name, a.media_type, a.data)
        log.info("recording to %s", path)

    def _guard(self) -> _Guard:
        return _Guard(self)

    def write(
        self, topic: str, encoding: str, data: bytes, log_time_ns: int, publish_time_ns: int
    ) -> None:
        """Append one message. Log times must not decrease (``ValueError`` naming both)."""
        if self._failed:
            raise RecordingError(f"{self.paths[-1]}: writer stopped after an earlier error")
        if log_time_ns < self._last_log_ns:
            raise ValueError(
                f"log_time_ns: {log_time_ns} is before the previous {self._last_log_ns}"
            )
        f = self._roll_if_due(log_time_ns)
        channel = f.channels.get((topic, encoding)) or self._channel(f, topic, encoding)
        with self._guard():
            f.writer.add_message(
                channel, log_time_ns, data, publish_time_ns, f.messages & 0xFFFFFFFF
            )
        if f.chunk_opened is None:
            f.chunk_opened = time.monotonic()
        if f.first_log_ns is None:
            f.first_log_ns = log_time_ns
        f.messages += 1
        self.messages_written += 1
        self._last_log_ns = log_time_ns

    def _roll_if_due(self, log_time_ns: int) -> _McapFile:
        f = self._file
        assert f is not None
        p = self.params
        if f.messages and (
            (p.split_size and f.file.tell() >= p.split_size)
            or (p.split_duration_s and log_time_ns - f.first_log_ns >= p.split_duration_s * 1e9)
        ):
            self._finish(f, {})
            self._open_next()
            f = self._file
        return f

    def _channel(self, f: _McapFile, topic: str, encoding: str) -> int:
        try:
            cls: type[m.Message] | None = codec.type_for_encoding(encoding)
        except CodecError:
            cls = None  # kept, without a schema (e.g. a newer message version)
        if cls is not None and encoding != cls.ENCODING:
            cls = None  # an older version (read through an upgrade): no schema of this one
        with self._guard():
            schema_id = 0
            if cls is not None:
                schema_id = f.schemas.get(cls.TYPE_NAME) or f.writer.register_schema(
                    cls.TYPE_NAME, "jsonschema", _json_schema(cls)
                )
                f.schemas[cls.TYPE_NAME] = schema_id
            meta = {"zenoh_encoding": encoding}
            if self.root:
                meta["zenoh_key"] = f"{self.root}/{topic}"
            if cls is not None:
                meta.update(schema_name=cls.TYPE_NAME, schema_version=str(cls.VERSION))
            cid = f.writer.register_channel(topic, MESSAGE_ENCODING, schema_id, meta)
        f.channels[(topic, encoding)] = cid
        return cid

    def poll(self) -> None:
        """Close the open chunk if it is older than ``flush_interval_s`` (call regularly)."""
        f = self._file
        if self._failed or f is None or f.chunk_opened is None:
            return
        if time.monotonic() - f.chunk_opened >= self.params.flush_interval_s:
            with self._guard():
                f.writer.flush()
            f.chunk_opened = None

    def close(
        self, final_metadata: Mapping[str, str] | None = None, name: str = "recorder_stats"
    ) -> None:
        """Finish the current file (``final_metadata`` as metadata ``name``, summary, footer).
        After a write error, just close the file."""
        f, self._file = self._file, None
        if f is None:
            return
        if self._failed:
            f.file.close()
            return
        self._finish(f, final_metadata or {}, name)

    def _finish(self, f: _McapFile, final_metadata: Mapping[str, str], name: str = "") -> None:
        try:
            with self._guard():
                if final_metadata:
                    f.writer.add_metadata(name, dict(final_metadata))
                f.writer.finish()
        finally:
            f.file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Guard:
    """Turn OS errors while writing into ``DiskFullError`` and mark the writer failed."""

    def __init__(self, writer: RecordingWriter) -> None:
        self._w = writer

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> bool:
        if isinstance(exc, OSError):
            self._w._failed = True
            raise DiskFullError(
                f"{self._w.paths[-1]}: write failed ({exc.strerror or exc}) after "
                f"{self._w.messages_written} messages; the file is readable up to its last "
                "complete chunk"
            ) from exc
        return False


# ---------------------------------------------------------------- reading


@dataclass
class ScanState:
    """What a read of one file found: completeness, damage, offset reached, messages read."""

    path: Path
    complete: bool = False
    damage: str = ""
    offset: int = 0
    messages: int = 0
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)

    def describe(self) -> str:
        return (
            f"{self.path}: {self.damage} at byte {self.offset}; "
            f"{self.messages} messages recovered before it"
        )


def _open(path: Path) -> BinaryIO:
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed by the caller's generator
    except OSError as err:
        raise RecordingError(f"{path}: cannot open: {err.strerror}") from err
    if f.read(len(MAGIC)) != MAGIC:
        f.close()
        raise RecordingError(f"{path}: not an MCAP file (bad magic bytes at the start)")
    return f


_OPCODE_NAMES = {int(op): op.name.lower() for op in Opcode}


def _raw_records(f: BinaryIO, state: ScanState) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of each top-level record; sets ``state.damage`` where reading stops."""
    state.offset = len(MAGIC)
    while True:
        head = f.read(9)
        if len(head) < 9:
            state.damage = (
                "file ends without a footer (truncated)"
                if not head
                else ("truncated inside a record header")
            )
            return
        opcode, length = struct.unpack("<BQ", head)
        name = _OPCODE_NAMES.get(opcode, f"opcode {opcode:#x}")
        if length > MAX_RECORD_BYTES:
            state.damage = f"corrupt {name} record (length {length})"
            return
        body = f.read(length)
        if len(body) < length:
            state.damage = f"truncated inside a {name} record ({len(body)} of {length} bytes)"
            return
        yield opcode, body
        state.offset += 9 + length
        if opcode == Opcode.FOOTER:
            state.complete = f.read(len(MAGIC)) == MAGIC
            state.damage = "" if state.complete else "no closing magic after the footer"
            return


_PARSERS = {
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.MESSAGE: McapMessage.read,
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.METADATA: Metadata.read,
}


def iter_records(
    path: str | Path, state: ScanState | None = None, *, chunks: bool = True, workers: int = 1
) -> Iterator[Any]:
    """Schema, Channel, Message, Attachment and Metadata records of ``path`` in file order.

    chunks : False = skip chunks unopened (fast; attachments and metadata only).
    workers : threads decompressing chunks ahead of the consumer (zstd releases the GIL;
        decompression is most of the cost: benchmarks/reports/2026-12-14-replay.md).
    Stops at the first damage (recorded in ``state``; nothing is raised for damage). Raises
    ``RecordingError`` when the file cannot be opened or is not MCAP.
    """
    state = state if state is not None else ScanState(Path(path))
    pending: deque[tuple[int, int, Future[list[Any]]]] = deque()
    with _open(Path(path)) as f:
        pool = ThreadPoolExecutor(max(1, workers), thread_name_prefix="mcap-read")
        try:
            for opcode, body in _raw_records(f, state):
                if opcode not in _PARSERS or (opcode == Opcode.CHUNK and not chunks):
                    continue  # indexes, statistics, data end, footer: not needed to read
                pending.append((opcode, state.offset, pool.submit(_parse, opcode, body)))
                while len(pending) > 2 * workers:
                    if not (yield from _take(pending.popleft(), state)):
                        return
            while pending:
                if not (yield from _take(pending.popleft(), state)):
                    return
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _parse(opcode: int, body: bytes) -> list[Any]:
    if opcode == Opcode.MESSAGE:
        return [McapMessage.read(_stream(body), len(body))]
    if opcode == Opcode.CHUNK:
        return breakup_chunk(Chunk.read(_stream(body)), validate_crc=True)
    return [_PARSERS[opcode](_stream(body))]


def _take(item: tuple[int, int, Future[list[Any]]], state: ScanState) -> Iterator[Any]:
    """Yield one parsed record's contents, updating ``state``; return False on damage."""
    opcode, offset, future = item
    try:
        records = future.result()
    except Exception as err:  # zstd, CRC, struct, unicode errors: the record is damaged
        state.damage = f"corrupt {_OPCODE_NAMES.get(opcode, opcode)} record ({err})"
        state.offset, state.complete = offset, False
        return False
    for record in records:
        if isinstance(record, Channel):
            state.channels[record.id] = record
        elif isinstance(record, Schema):
            state.schemas[record.id] = record
        elif isinstance(record, McapMessage):
            state.messages += 1
        yield record
    return True


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def iter_raw(
    path: str | Path,
    keys: Iterable[str] | None = None,
    *,
    allow_damaged: bool = False,
    state: ScanState | None = None,
) -> Iterator[RecordedMessage]:
    """Raw messages of ``path`` in file order (= log-time order for files written here).

    keys : key expressions (relative to the recording root, ``*``/``**`` wildcards) to keep;
        None = all. A damaged or truncated file yields every message before the damage, then
        raises ``RecordingError`` naming the file, the damage and the count recovered (or only
        logs a warning with ``allow_damaged``).
    """
    patterns = None if keys is None else list(keys)
    state = state if state is not None else ScanState(Path(path))
    wanted: dict[int, bool] = {}
    for record in iter_records(path, state):
        if not isinstance(record, McapMessage):
            continue
        channel = state.channels.get(record.channel_id)
        if channel is None:
            state.damage = f"message on unknown channel {record.channel_id}"
            break
        keep = wanted.get(record.channel_id)
        if keep is None:
            keep = patterns is None or any(key_matches(p, channel.topic) for p in patterns)
            wanted[record.channel_id] = keep
        if keep:
            enc = channel.metadata.get("zenoh_encoding", "")
            yield RecordedMessage(
                channel.topic, enc, record.log_time, record.publish_time, record.data
            )
    if state.damage:
        if not allow_damaged:
            raise RecordingError(state.describe())
        log.warning("%s", state.describe())


@dataclass(frozen=True)
class SkippedMessage:
    """One message a read skipped: topic, log time [ns], short reason, the codec's full text."""

    topic: str
    log_time_ns: int
    reason: str
    detail: str


_REASON_TAIL = re.compile(r", got .*$| \(.*$", re.DOTALL)


def skip_reason(err: Exception) -> str:
    """A short reason for counting: the codec's message without the offending value (``got
    ...``) or detail in parentheses, so alike failures count together."""
    text = _REASON_TAIL.sub("", str(err)).strip()
    return text[:120] or type(err).__name__


@dataclass
class SkippedMessages:
    """What a read of decoded messages skipped, for the caller to report.

    Pass one to :func:`iter_messages` (``skipped=``) and look at it once the iteration is done
    (or while it runs). ``counts`` is (topic, reason) -> number of messages; ``listed`` holds
    the first ``max_listed`` of them with their log times; ``decoded`` counts the messages that
    were yielded. Each topic's first skip is logged as a warning (with the file, the log time
    and the codec's message), and the end of a read that skipped any logs a summary.
    """

    max_listed: int = 10_000
    decoded: int = 0
    counts: Counter[tuple[str, str]] = field(default_factory=Counter)
    listed: list[SkippedMessage] = field(default_factory=list)
    _logged: set[str] = field(default_factory=set, repr=False)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def by_topic(self) -> dict[str, int]:
        out: Counter[str] = Counter()
        for (topic, _reason), n in self.counts.items():
            out[topic] += n
        return dict(sorted(out.items()))

    def add(self, path: str | Path, topic: str, log_time_ns: int, err: Exception) -> None:
        reason = skip_reason(err)
        self.counts[(topic, reason)] += 1
        if len(self.listed) < self.max_listed:
            self.listed.append(SkippedMessage(topic, log_time_ns, reason, str(err)))
        if topic not in self._logged:
            self._logged.add(topic)
            log.warning(
                "%s: skipping undecodable %s message at log time %d ns (further ones on this "
                "topic are counted, not logged): %s",
                path, topic, log_time_ns, err,
            )  # fmt: skip

    def summary(self) -> str:
        """One line: decoded and skipped counts, skipped per topic."""
        line = f"{self.decoded} messages decoded, {self.total} undecodable"
        if self.total:
            line += " (" + ", ".join(f"{t} {n}" for t, n in self.by_topic().items()) + ")"
        return line

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``raspectloc info --check --json`` prints it as ``check``)."""
        return {
            "decoded": self.decoded,
            "undecodable": self.total,
            "by_topic": self.by_topic(),
            "by_reason": [
                {"topic": t, "reason": r, "count": n} for (t, r), n in sorted(self.counts.items())
            ],
            "messages": [
                {"topic": s.topic, "log_time_ns": s.log_time_ns, "reason": s.reason,
                 "detail": s.detail}
                for s in self.listed
            ],  # fmt: skip
            "listed_all": len(self.listed) == self.total,
        }


def iter_messages(
    path: str | Path,
    keys: Iterable[str] | None = None,
    *,
    allow_damaged: bool = False,
    skipped: SkippedMessages | None = None,
) -> Iterator[DecodedMessage]:
    """Decoded messages of ``path`` in log-time order (see :func:`iter_raw` for ``keys`` and
    damage: a damaged file still raises at the damage unless ``allow_damaged``).

    A message whose payload does not decode (or whose encoding names no type this build reads)
    is skipped, counted in ``skipped`` (a :class:`SkippedMessages`; None = counted only in the
    log) and the read goes on. Body fields unknown to this build are ignored, for every type
    (reading a recorded request is not obeying it).
    """
    skipped = skipped if skipped is not None else SkippedMessages(max_listed=0)
    before = skipped.total
    for raw in iter_raw(path, keys, allow_damaged=allow_damaged):
        try:
            msg = codec.decode(raw.data, codec.type_for_encoding(raw.encoding), unknown="ignore")
        except CodecError as err:
            skipped.add(path, raw.topic, raw.log_time_ns, err)
            continue
        skipped.decoded += 1
        yield DecodedMessage(raw.topic, raw.log_time_ns, msg)
    if skipped.total > before:
        log.warning("%s: skipped %d undecodable messages", path, skipped.total - before)


def split_paths(path: str | Path) -> list[Path]:
    """``path`` itself if it exists, else the split files ``<stem>_NNNN<suffix>`` in order."""
    p = Path(path)
    if p.exists():
        return [p]
    pattern = re.compile(re.escape(p.stem) + r"_(\d{4})" + re.escape(p.suffix))
    found = sorted(q for q in p.parent.glob(f"{p.stem}_*{p.suffix}") if pattern.fullmatch(q.name))
    if not found:
        raise RecordingError(f"{p}: no such recording (nor split files {p.stem}_0000{p.suffix})")
    return found


# ---------------------------------------------------------------- statistics and recovery


@dataclass(frozen=True)
class TopicStats:
    """Per-channel statistics: message count, payload bytes, first and last log time [ns]."""

    topic: str
    encoding: str
    count: int
    payload_bytes: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        """Mean rate [Hz] over the channel's own span (0 for fewer than two messages)."""
        span = (self.last_ns - self.first_ns) * 1e-9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass(frozen=True)
class RecordingInfo:
    """What :func:`read_info` found in one file (times in ns since the Unix epoch)."""

    path: Path
    size_bytes: int
    complete: bool
    damage: str
    messages: int
    start_ns: int
    end_ns: int
    topics: tuple[TopicStats, ...]
    attachments: tuple[tuple[str, str, int], ...]
    """(name, media type, size in bytes) of each attachment."""
    metadata: Mapping[str, Mapping[str, str]]

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9 if self.messages else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (what ``raspectloc info --json`` prints)."""
        return {
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "complete": self.complete,
            "damage": self.damage,
            "messages": self.messages,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "topics": [
                {
                    "topic": t.topic,
                    "encoding": t.encoding,
                    "count": t.count,
                    "payload_bytes": t.payload_bytes,
                    "mean_bytes": t.payload_bytes / t.count if t.count else 0.0,
                    "rate_hz": t.rate_hz,
                }
                for t in self.topics
            ],
            "attachments": [
                {"name": n, "media_type": mt, "size_bytes": s} for n, mt, s in self.attachments
            ],
            "metadata": {k: dict(v) for k, v in self.metadata.items()},
        }


def read_info(path: str | Path) -> RecordingInfo:
    """Scan the whole file (every chunk is decompressed and CRC-checked): statistics and
    whether it is complete. Damage is reported in the result, not raised."""
    p = Path(path)
    state = ScanState(p)
    stats: dict[int, list[int]] = {}  # channel id -> [count, bytes, first, last]
    attachments: list[tuple[str, str, int]] = []
    metadata: dict[str, dict[str, str]] = {}
    for record in iter_records(p, state):
        if isinstance(record, McapMessage):
            s = stats.get(record.channel_id)
            if s is None:
                stats[record.channel_id] = [1, len(record.data), record.log_time, record.log_time]
            else:
                s[0] += 1
                s[1] += len(record.data)
                s[2] = min(s[2], record.log_time)
                s[3] = max(s[3], record.log_time)
        elif isinstance(record, Attachment):
            attachments.append((record.name, record.media_type, len(record.data)))
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
    topics = []
    for cid, (count, size, first, last) in stats.items():
        channel = state.channels[cid]
        enc = channel.metadata.get("zenoh_encoding", "")
        topics.append(TopicStats(channel.topic, enc, count, size, first, last))
    topics.sort(key=lambda t: t.topic)
    return RecordingInfo(
        path=p,
        size_bytes=p.stat().st_size,
        complete=state.complete,
        damage=state.damage,
        messages=state.messages,
        start_ns=min((t.first_ns for t in topics), default=0),
        end_ns=max((t.last_ns for t in topics), default=0),
        topics=tuple(topics),
        attachments=tuple(attachments),
        metadata=metadata,
    )


def recover(src: str | Path, dst: str | Path, params: WriterParams = WriterParams()) -> ScanState:
    """Rewrite every readable message, attachment and metadata record of ``src`` into a clean,
    complete ``dst``; metadata ``recovered`` notes the source and what was lost. Returns what
    the read of ``src`` found (``.messages`` recovered, ``.damage``, ``.complete``)."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise RecordingError(f"{dst}: recover needs an output file other than its input")
    if params.splits:
        raise ValueError("params: recover writes one file; split_size/split_duration_s must be 0")
    meta: dict[str, dict[str, str]] = {}
    attachments: list[FileAttachment] = []
    for r in iter_records(src, ScanState(src), chunks=False):  # first pass: no decompression
        if isinstance(r, Metadata) and r.name != "recorder_stats":
            meta[r.name] = dict(r.metadata)
        elif isinstance(r, Attachment):
            attachments.append(FileAttachment(r.name, r.media_type, r.data))
    root = meta.get("raspectloc", {}).get("root", "")
    state = ScanState(src)
    with RecordingWriter(dst, params, root=root, metadata=meta, attachments=attachments) as w:
        for r in iter_raw(src, state=state, allow_damaged=True):
            w.write(r.topic, r.encoding, r.data, r.log_time_ns, r.publish_time_ns)
        w.close(
            {
                "source": str(src),
                "messages": str(state.messages),
                "damage": state.damage or "none (the source was complete)",
            },
            name="recovered",
        )
    return state


def channel_summary(path: str | Path) -> dict[tuple[str, str], int] | None:
    """(topic, zenoh encoding) -> message count from the file's summary section (cheap: no
    chunk is read); None when the file has no readable summary (incomplete or damaged)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception as err:  # no footer, bad offsets: the caller falls back to scanning
        log.debug("%s: no summary: %s", path, err)
        return None
    if summary is None or summary.statistics is None:
        return None
    counts = summary.statistics.channel_message_counts
    return {
        (c.topic, c.metadata.get("zenoh_encoding", "")): counts.get(cid, 0)
        for cid, c in summary.channels.items()
    }
