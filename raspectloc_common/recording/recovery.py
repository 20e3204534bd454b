"""Recovery: rewrite a truncated or damaged recording as a clean, complete one."""

from __future__ import annotations

from pathlib import Path

from mcap.records import Attachment, Metadata

from raspectloc_common.recording._base import RecordingError
from raspectloc_common.recording.reader import ScanState, iter_raw, iter_records
from raspectloc_common.recording.writer import FileAttachment, RecordingWriter, WriterParams

_DEFAULTS = WriterParams()


def recover(src: str | Path, dst: str | Path, params: WriterParams = _DEFAULTS) -> ScanState:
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
