"""Writing recordings: ``RecordingWriter`` and its ``WriterParams`` (chunking, compression,
file rolling, fsync policy).

Where a message is on its way to the disk, and what each fault loses (docs/durability.md):

1. the open chunk: in this process's memory (mcap's chunk builder), up to ``chunk_size``
   bytes or ``flush_interval_s`` of messages. Lost by a killed process, like everything after.
2. closed chunks: written with ``os.write`` on an unbuffered descriptor (no user-space buffer
   after the chunk builder), so they are in the kernel's page cache at once and survive a
   killed process. A power cut or a kernel panic loses what is not yet on the disk.
3. on the disk: after ``os.fsync``. ``fsync='chunk'`` (default) syncs after every closed chunk,
   after the file's first records (and the folder, so the new file's name survives) and at a
   file roll and close; ``'interval'`` at most every ``fsync_interval_s``; ``'none'`` leaves it
   to the kernel's writeback (Linux: ``vm.dirty_expire_centisecs``, 30 s by default).

An fsync error is handled as a write error (``DiskFullError`` "<file>: fsync failed (<reason>)
..."; the writer stops). On a disk that fails under the open file it is usually the first
error seen: the kernel reports at fsync that written pages could not be stored.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from mcap.writer import CompressionType, Writer

from raspectloc_common import __version__, codec
from raspectloc_common import messages as m
from raspectloc_common.errors import CodecError
from raspectloc_common.recording._base import (
    MESSAGE_ENCODING,
    PROFILE,
    DiskFullError,
    RecordingError,
)

log = logging.getLogger(__package__)  # one logger for the recording package, as before the split

_SPLIT_NAME = "{stem}_{index:04d}{suffix}"
FSYNC_POLICIES = ("chunk", "interval", "none")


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
    fsync: Literal["chunk", "interval", "none"] = "chunk"
    """When written data is forced to the disk (fsync): 'chunk' after every chunk (and at file
    start, roll and close), 'interval' at most every fsync_interval_s, 'none' never."""
    fsync_interval_s: float = 1.0
    """fsync 'interval': least time between two fsyncs [s] (> 0); bounds power-cut loss."""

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
        if self.fsync not in FSYNC_POLICIES:
            raise ValueError(f"fsync: expected 'chunk', 'interval' or 'none', got {self.fsync!r}")
        if not self.fsync_interval_s > 0:
            raise ValueError(f"fsync_interval_s: expected > 0, got {self.fsync_interval_s}")

    @property
    def splits(self) -> bool:
        return self.split_size > 0 or self.split_duration_s > 0


@dataclass(frozen=True)
class FileAttachment:
    """An attachment to store in every output file."""

    name: str
    media_type: str
    data: bytes


class _DirectFile:
    """Unbuffered output: every write reaches the OS at once (a SIGKILL loses nothing written);
    ``sync`` forces it to the disk (a power cut loses nothing synced)."""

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
        self.synced = 0
        """Bytes known to be on the disk (up to the last ``sync``)."""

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
        pass  # nothing buffered here

    def sync(self) -> None:
        """``os.fsync``: everything written so far is on the disk when it returns."""
        os.fsync(self._fd)
        self.synced = self._pos

    def close(self) -> None:
        os.close(self._fd)


def _sync_folder(folder: Path) -> None:
    """fsync a folder, so that a file just created in it keeps its name after a power cut. A
    file system that cannot open or sync folders (EINVAL, ENOTSUP...) is left as it is."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as err:
        log.debug("%s: cannot open the folder to fsync it: %s", folder, err)
        return
    try:
        os.fsync(fd)
    except OSError as err:
        if err.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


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
        self.synced_at = time.monotonic()
        self.messages = 0


class RecordingWriter:
    """Write raw payloads to ``path`` (or ``<stem>_0000<suffix>``, ... when splitting).

    metadata : name -> (str -> str) records written at the start of every file
    attachments : written at the start of every file
    root : the bus root, stored per channel as ``zenoh_key`` = ``<root>/<topic>``
    Raises ``RecordingError`` if a file exists (unless ``params.overwrite``), ``DiskFullError``
    on any OS write or fsync error (the file written so far stays readable up to the last
    chunk). ``params.fsync`` says when closed chunks are forced to the disk (module docstring).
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
        if self.params.fsync != "none":  # the file's first records, then its name
            with self._guard("fsync"):
                f.file.sync()
                _sync_folder(path.parent)
            f.synced_at = time.monotonic()
        log.info("recording to %s", path)

    def _guard(self, action: str = "write") -> _Guard:
        return _Guard(self, action)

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
        written = f.file.tell()
        with self._guard():
            f.writer.add_message(
                channel, log_time_ns, data, publish_time_ns, f.messages & 0xFFFFFFFF
            )
        if f.file.tell() != written:  # the chunk, with this message, closed on size
            f.chunk_opened = None
        elif f.chunk_opened is None:
            f.chunk_opened = time.monotonic()
        if f.first_log_ns is None:
            f.first_log_ns = log_time_ns
        f.messages += 1
        self.messages_written += 1
        self._last_log_ns = log_time_ns
        self._sync_if_due(f)  # a closed chunk (this message's, or a channel's) to the disk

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
        written = f.file.tell()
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
        if f.file.tell() != written:  # the schema or channel record closed the chunk on size
            f.chunk_opened = None
        f.channels[(topic, encoding)] = cid
        return cid

    def _sync_if_due(self, f: _McapFile, final: bool = False) -> None:
        """fsync what was written since the last fsync, as ``params.fsync`` says (``final``:
        the file is being finished, so 'interval' syncs too)."""
        policy = self.params.fsync
        if policy == "none" or f.file.synced == f.file.tell():
            return
        now = time.monotonic()
        if policy == "interval" and not final and now - f.synced_at < self.params.fsync_interval_s:
            return
        with self._guard("fsync"):
            f.file.sync()
        f.synced_at = now

    def poll(self) -> None:
        """Close the open chunk if it is older than ``flush_interval_s``, fsync if due (call
        regularly)."""
        f = self._file
        if self._failed or f is None:
            return
        if (
            f.chunk_opened is not None
            and time.monotonic() - f.chunk_opened >= self.params.flush_interval_s
        ):
            with self._guard():
                f.writer.flush()
            f.chunk_opened = None
        self._sync_if_due(f)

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
            self._sync_if_due(f, final=True)
        finally:
            f.file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Guard:
    """Turn OS errors while writing (or fsyncing: ``action``) into ``DiskFullError`` and mark
    the writer failed."""

    def __init__(self, writer: RecordingWriter, action: str) -> None:
        self._w = writer
        self._action = action

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> bool:
        if isinstance(exc, OSError):
            self._w._failed = True
            raise DiskFullError(
                f"{self._w.paths[-1]}: {self._action} failed ({exc.strerror or exc}) after "
                f"{self._w.messages_written} messages; the file is readable up to its last "
                "complete chunk"
            ) from exc
        return False
