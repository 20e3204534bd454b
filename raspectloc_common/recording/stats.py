"""Statistics of recordings: ``read_info`` (a full scan, damage reported) and
``channel_summary`` (from the summary section only)."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Metadata
from mcap.records import Message as McapMessage

from raspectloc_common.recording.reader import ScanState, iter_records

log = logging.getLogger(__package__)  # one logger for the recording package, as before the split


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
