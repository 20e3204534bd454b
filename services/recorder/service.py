"""The recorder: Zenoh subscriptions -> queue -> writer thread -> MCAP (raspectloc_common.recording).

Zenoh callbacks only stamp the receive time and queue the raw payload; one writer thread
validates, writes and closes chunks on time. Decisions:

- Only payloads that decode and validate (``codec.decode`` with the type named by the sample's
  encoding) are stored, byte for byte as received; the stamp of their header becomes the MCAP
  publish time. On a key of ``keys.DATA_TYPES`` the message must moreover be that key's type
  (a valid Truth sent on probe/scan is rejected: no service would accept it there). Rejected payloads are counted per key (``rejected`` in the stats) and logged
  (rate-limited): a recording should replay into services that would reject them anyway.
- Log time = ``time.time_ns()`` at the callback, forced nondecreasing across keys (taken under
  the queue lock), so the file is in log-time order and per-key order is kept.
- The queue is bounded in bytes (``max_queue_bytes``); beyond it samples are dropped and
  counted rather than blocking Zenoh's threads (which would stall the whole session).
- Where a message is on its way to the disk: the open chunk is in this process's memory
  (mcap's chunk builder: up to ``chunk_size`` bytes, at most ``flush_interval_s`` old); a
  closed chunk is written at once with ``os.write`` (no user-space buffer after the chunk
  builder) and, with ``fsync: chunk`` (the default), fsynced before the next message is
  written. So a killed recorder and a power cut both lose at most the open chunk (a power cut
  mid-write: also the chunk being written); ``fsync: none`` leaves closed chunks to the
  kernel's writeback (a power cut loses up to its expiry, 30 s by default on Linux).
  docs/durability.md has the numbers.
- A write or fsync error (full disk, I/O error) stops the recorder at once with exit status 1;
  the file keeps everything up to the last complete chunk.
- Restarted by the supervisor (``RASPECTLOC_RESTART`` = n > 0), it records to
  ``<stem>.restart<n><suffix>`` instead: the crashed run's file is kept as it is (readable up
  to its last chunk) and a restart does not fail on it with "exists already".
"""

from __future__ import annotations

import logging
import os
import re
import socket
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from raspectloc_common import codec, embedded, keys
from raspectloc_common.bus import BusConfig, RawSample, open_session
from raspectloc_common.errors import CodecError, ConfigError
from raspectloc_common.map_archive import MAP_ATTACHMENT, MAP_MEDIA_TYPE, pack_map_folder
from raspectloc_common.recording import (
    FileAttachment,
    RecordingError,
    RecordingWriter,
    WriterParams,
)

log = logging.getLogger(__name__)

MiB = 1024 * 1024


@dataclass(frozen=True)
class RecorderParams:
    """The recorder's settings (YAML section ``recorder``)."""

    output: str = "recording.mcap"
    """Output file; with splitting, <stem>_0000.mcap, <stem>_0001.mcap, ..."""
    keys: tuple[str, ...] = ("**",)
    """Key expressions to record, relative to the root ('**' = all data keys, no '@' keys)."""
    exclude: str = ""
    """Regular expression: keys (relative to the root) it matches (re.search) are not recorded."""
    chunk_size: int = 1 * MiB
    """Uncompressed bytes per MCAP chunk [B], held in memory until closed: at most this much
    is lost when killed (or on a power cut, with fsync 'chunk')."""
    compression: str = "zstd"
    """Chunk compression: 'zstd' or 'none'."""
    flush_interval_s: float = 1.0
    """Close a chunk at latest this long after its first message [s]."""
    fsync: Literal["chunk", "interval", "none"] = "chunk"
    """Force closed chunks to the disk: 'chunk' after each, 'interval' at most every
    fsync_interval_s, 'none' never (a power cut loses the kernel's unwritten cache)."""
    fsync_interval_s: float = 1.0
    """fsync 'interval': least time between two fsyncs [s] (> 0)."""
    split_size: int = 0
    """Roll to a new file after this many bytes [B] (0 = one file)."""
    split_duration_s: float = 0.0
    """Roll to a new file after this much recorded time [s] (0 = one file)."""
    overwrite: bool = False
    """Replace existing output files."""
    map: str = ""
    """Material map folder to attach as map.tar ('' = none)."""
    deployment: str = ""
    """Deployment file to attach as deployment.yaml ('' = none)."""
    max_queue_bytes: int = 256 * MiB
    """Payload bytes waiting for the writer before new samples are dropped [B]."""
    duration_s: float = 0.0
    """Stop by itself after this long [s] (0 = until SIGINT/SIGTERM)."""

    def __post_init__(self) -> None:
        if not self.output:
            raise ValueError("output: expected a file name, got ''")
        if not self.keys:
            raise ValueError("keys: expected at least one key expression")
        try:
            re.compile(self.exclude)
        except re.error as err:
            raise ValueError(
                f"exclude: {self.exclude!r} is not a regular expression: {err}"
            ) from None
        if self.max_queue_bytes < MiB:
            raise ValueError(f"max_queue_bytes: expected >= {MiB}, got {self.max_queue_bytes}")
        if self.duration_s < 0:
            raise ValueError(f"duration_s: expected >= 0, got {self.duration_s}")
        self.writer_params()  # range checks of the writer's fields

    def writer_params(self) -> WriterParams:
        return WriterParams(
            chunk_size=self.chunk_size,
            compression=self.compression,
            flush_interval_s=self.flush_interval_s,
            split_size=self.split_size,
            split_duration_s=self.split_duration_s,
            overwrite=self.overwrite,
            fsync=self.fsync,
            fsync_interval_s=self.fsync_interval_s,
        )


def attachments_for(params: RecorderParams) -> list[FileAttachment]:
    """map.tar and deployment.yaml as configured; a missing path is a ``ConfigError``."""
    out = []
    if params.map:
        folder = embedded.locate(params.map)
        if not folder.is_dir():
            raise ConfigError(f"map: {folder} is not a folder")
        out.append(FileAttachment(MAP_ATTACHMENT, MAP_MEDIA_TYPE, pack_map_folder(folder)))
    if params.deployment:
        try:
            data = Path(params.deployment).read_bytes()
        except OSError as err:
            raise ConfigError(f"deployment: {params.deployment}: {err.strerror}") from err
        out.append(FileAttachment("deployment.yaml", "application/yaml", data))
    return out


class Recorder:
    """Queue between Zenoh callbacks and the writer thread, plus the counters."""

    def __init__(self, writer: RecordingWriter, root: str, params: RecorderParams) -> None:
        self.writer = writer
        self._prefix = root + "/"
        self._exclude = re.compile(params.exclude) if params.exclude else None
        self._max_bytes = params.max_queue_bytes
        self._cond = threading.Condition()
        self._queue: deque[tuple[int, str, str, bytes]] = deque()
        self._queued_bytes = 0
        self._last_ns = 0
        self._stopping = False
        self.error: RecordingError | None = None
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self._last_reject_log = -float("inf")
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)

    def on_sample(self, sample: RawSample) -> None:
        """Bus callback: stamp, filter by key, queue (never raises)."""
        try:
            key = sample.key
            topic = key[len(self._prefix) :] if key.startswith(self._prefix) else key
            if self._exclude is not None and self._exclude.search(topic):
                return
            self._enqueue(topic, sample.encoding, sample.payload)
        except Exception as err:  # never raise into Zenoh
            log.error("recorder callback failed: %s: %s", type(err).__name__, err)

    def _enqueue(self, topic: str, encoding: str, data: bytes) -> None:
        with self._cond:
            if self._queued_bytes + len(data) > self._max_bytes:
                self.counts["dropped_queue_full"] += 1
                return
            now = max(time.time_ns(), self._last_ns)  # wall clock may step back: keep order
            self._last_ns = now
            self._queue.append((now, topic, encoding, data))
            self._queued_bytes += len(data)
            self._cond.notify()

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 30.0) -> None:
        """Let the writer drain the queue, then end its thread."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        if self._thread.ident is not None:  # started (the session may have failed to open)
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._queue or self._stopping, timeout=0.1)
                    if not self._queue and self._stopping:
                        return
                    batch, self._queue = self._queue, deque()
                    self._queued_bytes = 0
                for item in batch:
                    self._write(*item)
                self.writer.poll()
        except RecordingError as err:  # raised by run_recorder once the bus is closed
            self.error = err

    def _write(self, log_ns: int, topic: str, encoding: str, data: bytes) -> None:
        try:
            msg = codec.decode(data, codec.type_for_encoding(encoding))
            expected = keys.DATA_TYPES.get(topic)
            if expected is not None and type(msg) is not expected:
                raise CodecError(f"{topic} carries {expected.TYPE_NAME}, got {type(msg).TYPE_NAME}")
        except CodecError as err:
            self.rejected[topic] += 1
            now = time.monotonic()
            if now - self._last_reject_log > 10.0:
                self._last_reject_log = now
                log.warning("not recorded: invalid payload on %s: %s", topic, err)
            return
        self.writer.write(topic, encoding, data, log_ns, msg.header.stamp_ns)
        self.counts["recorded"] += 1

    def stats(self) -> dict[str, str]:
        """Counters for the file's closing metadata and the exit log line."""
        out = {k: str(v) for k, v in self.counts.items()}
        out["rejected"] = str(sum(self.rejected.values()))
        out.update({f"rejected/{k}": str(v) for k, v in self.rejected.items()})
        return out


def restart_output(output: str, restarts: int) -> str:
    """The output file of the ``restarts``-th restart: ``<stem>.restart<n><suffix>`` (0: as is)."""
    if restarts <= 0:
        return output
    path = Path(output)
    return str(path.with_name(f"{path.stem}.restart{restarts}{path.suffix}"))


def _restarts() -> int:
    """How often the supervisor has restarted this service (``RASPECTLOC_RESTART``; 0 if unset)."""
    value = os.environ.get("RASPECTLOC_RESTART", "")
    return int(value) if value.isdigit() else 0


def run_recorder(
    params: RecorderParams, bus_config: BusConfig, name: str, stop: threading.Event
) -> int:
    """Record until ``stop`` is set (or ``duration_s``); 0 on a clean stop. A write error (full
    disk) stops at once and is raised (``DiskFullError``, exit status 1) after cleanup."""
    if (restarts := _restarts()) and not params.overwrite:
        params = replace(params, output=restart_output(params.output, restarts))
        log.info("restart %d: recording to %s (the earlier files are kept)", restarts,
                 params.output)  # fmt: skip
    metadata = {
        "recorder": {
            "name": name,
            "host": socket.gethostname(),
            "keys": " ".join(params.keys),
            "exclude": params.exclude,
            "started_ns": str(time.time_ns()),
        }
    }
    writer = RecordingWriter(
        params.output,
        params.writer_params(),
        root=bus_config.root,
        metadata=metadata,
        attachments=attachments_for(params),
    )
    rec = Recorder(writer, bus_config.root, params)
    try:
        with open_session(bus_config) as bus:
            rec.start()
            subs = [bus.subscribe_raw(k, rec.on_sample) for k in params.keys]
            bus.liveliness_token(name)
            log.info("recording %s under %s", ", ".join(params.keys), bus_config.root)
            _wait(stop, rec, params.duration_s)
            for sub in subs:
                sub.close()
            rec.stop()
    finally:
        rec.stop()
        writer.close(None if rec.error else rec.stats())
    log.info("stopped: %s messages in %s; %s", writer.messages_written,
             ", ".join(map(str, writer.paths)), rec.stats())  # fmt: skip
    if rec.error is not None:
        raise rec.error
    return 0


def _wait(stop: threading.Event, rec: Recorder, duration_s: float) -> None:
    end = time.monotonic() + duration_s if duration_s > 0 else float("inf")
    while not stop.wait(0.05):
        if rec.error is not None or not rec.alive or time.monotonic() >= end:
            return
