"""Reading recordings record by record with their own framing (not through the summary), so a
file without footer or with a damaged chunk yields every message before the damage."""

from __future__ import annotations

import io
import logging
import re
import struct
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk

from raspectloc_common import codec
from raspectloc_common.errors import CodecError
from raspectloc_common.recording._base import (
    MAGIC,
    MAX_RECORD_BYTES,
    DecodedMessage,
    RecordedMessage,
    RecordingError,
    key_matches,
)
from raspectloc_common.recording.skipped import SkippedMessages

log = logging.getLogger(__package__)  # one logger for the recording package, as before the split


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
