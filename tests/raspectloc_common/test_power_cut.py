"""What a recording holds after a power cut (issue 17, durability), and what is read back.

A power cut leaves a file that is a prefix of what was written, possibly followed by a tail of
garbage: pages the kernel had not written back read as zeros (delayed allocation) or as stale
bytes, and pages after the cut may or may not have reached the disk, in any mixture. With the
recorder's default ``fsync='chunk'`` everything up to the last closed chunk is on the disk, so
the cut falls somewhere after it.

One recording of several chunks (odometry, clock and probe scans larger than a chunk) is cut
at every top-level record boundary (every chunk's start and end, its message indexes, the
start records and the summary: a cut while finishing) and at seeded random offsets inside
chunk data, inside record headers and anywhere (the last with a tail of random bytes, of
zeros, or of 4 KiB pages each kept, zeroed or randomised). Each state is read with the
project's reader (``iter_raw`` / ``iter_messages`` with ``allow_damaged``, ``read_info``,
``recover`` on the boundary cuts) and with the ``mcap`` package's own stream reader. Asserted:

- every message of a chunk that lies wholly before the cut is recovered, byte for byte;
- what is read is a prefix of what was written (nothing invented, nothing reordered);
- no exception escapes the project's reader (without ``allow_damaged`` only a
  ``RecordingError`` naming the file), and ``read_info`` counts what ``iter_raw`` yields.
"""

from __future__ import annotations

import io
import struct
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.recording import (
    MAGIC,
    RecordingError,
    RecordingWriter,
    WriterParams,
    iter_messages,
    iter_raw,
    read_info,
    recover,
)
from raspectloc_common.spectra import SpectralAxis

pytestmark = pytest.mark.reliability

CHUNK_OPCODE = 0x06
PAGE = 4096
SEED = 17


@dataclass(frozen=True)
class Layout:
    """The complete file and where its records lie (parsed here from the MCAP framing)."""

    data: bytes
    written: list[tuple[str, int, bytes]]  # (topic, log time, payload) in write order
    boundaries: list[int]  # offset after each top-level record
    headers: list[tuple[int, int]]  # [start, end) of each record's header (opcode, length,
    # and for a chunk its fixed fields before the compressed records)
    chunks: list[tuple[int, int, int, int]]
    """(start, start of the compressed records, end, messages up to its end) of each chunk."""

    def guaranteed(self, cut: int) -> int:
        """Messages of the chunks that lie wholly before ``cut``."""
        return max((n for _start, _body, end, n in self.chunks if end <= cut), default=0)

    def started(self, cut: int) -> int:
        """Messages of the chunks that begin before ``cut`` (had started to reach the file)."""
        return max((n for start, _body, _end, n in self.chunks if start < cut), default=0)


def _scan(i: int, rng: np.random.Generator) -> m.ProbeScan:
    readings, bins = 4, 256
    return m.ProbeScan(
        header=m.Header(seq=i, stamp_ns=1000 * i, frame="robot"),
        stamps_ns=np.arange(readings, dtype=np.int64) + 1000 * i,
        bearings=np.linspace(-np.pi, np.pi, readings),
        ranges=np.full(readings, np.nan),
        spectra=rng.uniform(0, 1000, (readings, bins)),
        has_spectrum=np.ones(readings, dtype=bool),
        axis=SpectralAxis.linear(200.0, 2000.0, bins),
        integration_time_s=0.01,
        laser_power_mw=100.0,
    )


def _messages(rng: np.random.Generator) -> list[tuple[str, m.Message]]:
    out: list[tuple[str, m.Message]] = []
    for i in range(120):
        pose = m.Pose2D(0.01 * i, 0.0, 0.0)
        out.append((keys.ODOM, m.Odometry(header=m.Header(seq=i, stamp_ns=1000 * i), pose=pose)))
        if i % 3 == 0:
            out.append((keys.SIM_CLOCK, m.Clock(header=m.Header(seq=i), sim_time_ns=1000 * i)))
        if i % 30 == 7:
            out.append((keys.PROBE_SCAN, _scan(i, rng)))  # ~8 KiB: a chunk of its own
    return out


def _parse_layout(data: bytes, written: list[tuple[str, int, bytes]]) -> Layout:
    summary = make_reader(io.BytesIO(data)).get_summary()
    log_times = [t for _topic, t, _data in written]
    ends = {c.chunk_start_offset: c.message_end_time for c in summary.chunk_indexes}
    boundaries, headers, chunks = [len(MAGIC)], [], []
    pos = len(MAGIC)
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        head = 9
        if opcode == CHUNK_OPCODE:  # start, end, uncompressed size, crc, compression, length
            (clen,) = struct.unpack_from("<I", data, pos + 9 + 28)
            head = 9 + 28 + 4 + clen + 8
            n = sum(1 for t in log_times if t <= ends[pos])
            chunks.append((pos, pos + head, pos + 9 + length, n))
        headers.append((pos, pos + head))
        pos += 9 + length
        boundaries.append(pos)
    assert boundaries[-1] == len(data) - len(MAGIC), "the test's framing parse is wrong"
    return Layout(data, written, boundaries, headers, chunks)


@pytest.fixture(scope="module")
def layout(tmp_path_factory: pytest.TempPathFactory) -> Layout:
    path = tmp_path_factory.mktemp("power_cut") / "full.mcap"
    rng = np.random.default_rng(SEED)
    written = []
    with RecordingWriter(path, WriterParams(chunk_size=2048), root="rsl/pc") as w:
        for k, (topic, msg) in enumerate(_messages(rng)):
            data = codec.encode(msg)
            log_ns = 1_000_000 + 1000 * k
            w.write(topic, msg.ENCODING, data, log_ns, msg.header.stamp_ns)
            written.append((topic, log_ns, data))
    out = _parse_layout(path.read_bytes(), written)
    assert len(out.chunks) >= 12 and out.chunks[-1][3] == len(written)
    return out


def _states(layout: Layout) -> list[tuple[str, int, bytes]]:
    """(offset class, cut offset, file contents) of every simulated power cut."""
    rng = np.random.default_rng(SEED)
    data, states = layout.data, []
    for cut in layout.boundaries:
        states.append(("boundary", cut, data[:cut]))
    for _ in range(24):
        _start, lo, hi, _n = layout.chunks[rng.integers(len(layout.chunks))]
        cut = int(rng.integers(lo + 1, hi))
        states.append(("mid-chunk", cut, data[:cut]))
    for _ in range(16):
        lo, hi = layout.headers[rng.integers(len(layout.headers))]
        cut = int(rng.integers(lo + 1, hi)) if hi - lo > 1 else lo
        states.append(("in-header", cut, data[:cut]))
    for k in range(30):
        cut = int(rng.integers(len(MAGIC), len(data)))
        tail = len(data) - cut
        if k % 3 == 0:
            garbage = rng.bytes(tail)
        elif k % 3 == 1:
            garbage = bytes(tail)
        else:  # page by page: reached the disk, lost (zeros) or stale (random)
            out = bytearray(data[cut:])
            first = (cut // PAGE + 1) * PAGE - cut
            for p in range(0, tail, PAGE):
                a, b = (0, first) if p == 0 else (first + p - PAGE, first + p)
                if a >= tail:
                    break
                kind = rng.integers(3)
                if kind == 1:
                    out[a:b] = bytes(len(out[a:b]))
                elif kind == 2:
                    out[a:b] = rng.bytes(len(out[a:b]))
            garbage = bytes(out)
        states.append(("garbage tail", cut, data[:cut] + garbage))
    return states


def _mcap_reader_count(contents: bytes, written: list[tuple[str, int, bytes]]) -> int:
    """Messages the mcap package's stream reader yields before it stops (prefix checked; in
    file order, as its log-time order holds everything back until the end of the file)."""
    n = 0
    try:
        reader = NonSeekingReader(io.BytesIO(contents), validate_crcs=True)
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            assert (channel.topic, msg.log_time, msg.data) == written[n], "mcap: not a prefix"
            n += 1
    except AssertionError:
        raise
    except Exception:  # truncated or damaged: the mcap reader stops with its own error
        pass
    return n


def test_every_cut_recovers_every_complete_chunk_and_invents_nothing(
    layout, tmp_path, reliability_figures
):
    path = tmp_path / "cut.mcap"
    figures: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    recovered_boundaries = 0
    for kind, cut, contents in _states(layout):
        path.write_bytes(contents)
        where = f"{kind} cut at byte {cut} of {len(layout.data)}"
        raw = [(r.topic, r.log_time_ns, r.data) for r in iter_raw(path, allow_damaged=True)]
        assert raw == layout.written[: len(raw)], f"{where}: not a prefix of what was written"
        guaranteed = layout.guaranteed(cut)
        assert len(raw) >= guaranteed, f"{where}: {len(raw)} of {guaranteed} complete-chunk msgs"
        if kind != "garbage tail":
            assert len(raw) == guaranteed, where  # a truncated chunk yields nothing
        decoded = list(iter_messages(path, allow_damaged=True))
        assert [(d.topic, d.log_time_ns, codec.encode(d.message)) for d in decoded] == raw, where
        try:
            assert len(list(iter_raw(path))) == len(layout.written), where  # complete only
        except RecordingError as err:
            assert str(path) in str(err) and f"{len(raw)} messages recovered" in str(err), where
        info = read_info(path)
        assert info.messages == len(raw) and info.complete == (contents == layout.data), where
        by_mcap = _mcap_reader_count(contents, layout.written)
        if kind != "garbage tail":  # on a plain truncation both readers get as far
            assert by_mcap == len(raw), f"{where}: mcap reader {by_mcap}, ours {len(raw)}"
        if kind == "boundary" and recovered_boundaries < 12:  # recover() on some (it writes)
            recovered_boundaries += 1
            fixed = tmp_path / "fixed.mcap"
            recover(path, fixed, WriterParams(fsync="none", overwrite=True))
            with open(fixed, "rb") as f:
                again = [(c.topic, msg.log_time, msg.data)
                         for _s, c, msg in make_reader(f).iter_messages()]  # fmt: skip
            assert again == raw, f"{where}: recover() lost or changed messages"
        f = figures[kind]
        f["cuts"] += 1
        f["written_before_cut"] += layout.started(cut)
        f["in_complete_chunks"] += guaranteed
        f["recovered"] += len(raw)
        f["recovered_by_mcap_reader"] += by_mcap
        f["cuts_fully_recovered"] += int(len(raw) == layout.started(cut))
    reliability_figures.update(
        injected="power cut: truncation at every record boundary and seeded random offsets "
        f"(seed {SEED}), garbage tails (random, zeros, 4 KiB page mixtures)",
        file_bytes=len(layout.data), chunks=len(layout.chunks), messages=len(layout.written),
        per_offset_class={k: dict(v) for k, v in figures.items()},
        lost_from_complete_chunks=0,
    )  # fmt: skip
    assert figures["boundary"]["cuts"] >= 2 * len(layout.chunks)
    assert all(figures[k]["cuts"] >= 16 for k in ("mid-chunk", "in-header", "garbage tail"))


def test_a_cut_inside_the_magic_or_an_empty_file_is_a_clear_error(layout, tmp_path):
    path = tmp_path / "cut.mcap"
    for cut in range(len(MAGIC)):
        path.write_bytes(layout.data[:cut])
        with pytest.raises(RecordingError, match=r"cut\.mcap: not an MCAP file"):
            list(iter_raw(path, allow_damaged=True))
    path.write_bytes(layout.data[: len(MAGIC)])  # the magic only: no message, no exception
    assert list(iter_raw(path, allow_damaged=True)) == []
    assert read_info(path).messages == 0


def test_the_layout_parse_agrees_with_the_mcap_summary(layout):
    # The test's own framing parse (the boundaries it cuts at) against the mcap package.
    summary = make_reader(io.BytesIO(layout.data)).get_summary()
    starts = [c.chunk_start_offset for c in summary.chunk_indexes]
    assert [c[0] for c in layout.chunks] == starts
    assert [c[2] - c[0] for c in layout.chunks] == [c.chunk_length for c in summary.chunk_indexes]
    assert [c[2] - c[1] for c in layout.chunks] == [
        c.compressed_size for c in summary.chunk_indexes
    ]
