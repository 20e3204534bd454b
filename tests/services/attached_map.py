"""A recording that carries its map: the 0.1.0 fixture rewritten with the hotel map attached."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "recordings" / "0.1.0-hotel-probe36.mcap"
HOTEL = REPO / "maps" / "hotel"


def recording_with_map(tmp_path: Path) -> Path:
    """``tmp_path/with_map.mcap``: the 0.1.0 fixture's messages, the hotel map attached as the
    recorder attaches it (``map.tar``)."""
    from raspectloc_common.recording import RecordingWriter, iter_raw
    from services.recorder.service import RecorderParams, attachments_for

    out = tmp_path / "with_map.mcap"
    with RecordingWriter(out, attachments=attachments_for(RecorderParams(map=str(HOTEL)))) as w:
        for r in iter_raw(FIXTURE):
            w.write(r.topic, r.encoding, r.data, r.log_time_ns, r.publish_time_ns)
    return out
