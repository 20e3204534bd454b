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

Crash safety: the open chunk is held in memory (mcap's chunk builder) until it exceeds
``chunk_size`` bytes or is older than ``flush_interval_s``; then it is written straight to the
OS (an unbuffered descriptor: no user-space buffer after the chunk builder), so a killed writer
loses at most the open chunk. Power-cut safety: by default (``WriterParams.fsync = 'chunk'``)
every closed chunk is fsynced, so a power cut too loses at most the open chunk (and the chunk
being written, when it strikes mid-write); see ``writer`` and docs/durability.md. Reading goes
record by record with its own framing, not through the summary, so a file without footer
(killed writer, full disk, power cut) or with a damaged chunk yields every message before the
damage; :func:`recover` rewrites such a file as a clean one.

Members (every public name is importable from ``raspectloc_common.recording`` itself):

- ``writer``: :class:`RecordingWriter`, :class:`WriterParams`, :class:`FileAttachment`;
- ``reader``: :func:`iter_records`, :func:`iter_raw`, :func:`iter_messages`,
  :func:`split_paths`, :class:`ScanState` (what a read found: damage, offset, counts);
- ``skipped``: :class:`SkippedMessages` (undecodable messages a read skipped, counted);
- ``recovery``: :func:`recover`;
- ``stats``: :func:`read_info` (:class:`RecordingInfo`, :class:`TopicStats`),
  :func:`channel_summary`;
- ``_base``: the constants, :class:`RecordingError` / :class:`DiskFullError`,
  :class:`RecordedMessage`, :class:`DecodedMessage`, :func:`key_matches`.
"""

from __future__ import annotations

import logging

from raspectloc_common.recording._base import (
    MAGIC,
    MAX_RECORD_BYTES,
    MESSAGE_ENCODING,
    PROFILE,
    DecodedMessage,
    DiskFullError,
    RecordedMessage,
    RecordingError,
    key_matches,
)
from raspectloc_common.recording.reader import (
    ScanState,
    iter_messages,
    iter_raw,
    iter_records,
    split_paths,
)
from raspectloc_common.recording.recovery import recover
from raspectloc_common.recording.skipped import SkippedMessage, SkippedMessages, skip_reason
from raspectloc_common.recording.stats import (
    RecordingInfo,
    TopicStats,
    channel_summary,
    read_info,
)
from raspectloc_common.recording.writer import FileAttachment, RecordingWriter, WriterParams

log = logging.getLogger(__name__)

__all__ = [
    "MAGIC",
    "MAX_RECORD_BYTES",
    "MESSAGE_ENCODING",
    "PROFILE",
    "DecodedMessage",
    "DiskFullError",
    "FileAttachment",
    "RecordedMessage",
    "RecordingError",
    "RecordingInfo",
    "RecordingWriter",
    "ScanState",
    "SkippedMessage",
    "SkippedMessages",
    "TopicStats",
    "WriterParams",
    "channel_summary",
    "iter_messages",
    "iter_raw",
    "iter_records",
    "key_matches",
    "read_info",
    "recover",
    "skip_reason",
    "split_paths",
]
