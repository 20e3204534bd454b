"""The replayer: MCAP recording -> bus, with the recorded timing scaled by a rate.

Every message is published with the payload bytes and Zenoh encoding exactly as recorded, on
``<root>/<topic>`` (topic after remapping). Message i goes out at
``t0 + (log_time_i - log_time_0) / rate`` of the wall clock (rate 0 = no waiting); after a
pause, a step or a loop the timing restarts from the next message. Publishers block under
congestion (replay never drops). ``clock: true`` publishes ``sim/clock`` (Clock, sim_time_ns =
the log time reached) whenever the log time advanced by ``clock_period_s``, and leaves out a
recorded ``sim/clock``.

Control (queryable ``srv/replay/control``, ReplayControlRequest -> ReplayControlReply):
"status", "pause", "resume", "step" (publish ``count`` messages, stay paused).

With ``serve_map: true`` the replayer also answers ``srv/map/get`` (MapRequest -> MapReply)
with the map the recording carries (its ``map.tar`` attachment, read once at the start; a
recording without one is refused then), so a localiser with ``map_source: service`` runs on a
replay without a map folder of its own. It serves for as long as the replay runs (``hold``
keeps it up after the end).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from raspectloc_common import keys
from raspectloc_common import messages as m
from raspectloc_common.bus import Bus, BusConfig, open_session
from raspectloc_common.errors import ConfigError
from raspectloc_common.map_archive import (
    MAP_ATTACHMENT,
    MAP_MEDIA_TYPE,
    attached_map_archive,
    sha256_hex,
)
from raspectloc_common.recording import (
    RecordedMessage,
    ScanState,
    channel_summary,
    iter_raw,
    key_matches,
    split_paths,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayParams:
    """The replayer's settings (YAML section ``replay``)."""

    input: str = ""
    """Recording to replay (or the base name of split files: run.mcap -> run_0000.mcap, ...)."""
    rate: float = 1.0
    """Speed factor on the recorded timing (2 = twice as fast; 0 = as fast as possible)."""
    loop: bool = False
    """Start again at the end, until stopped."""
    start_offset_s: float = 0.0
    """Skip the first S seconds (log time, from the first selected message) [s]."""
    keys: tuple[str, ...] = ()
    """Key expressions (relative, '*'/'**' wildcards) to replay; empty = all."""
    remap: tuple[str, ...] = ()
    """'OLD=NEW' topic prefixes: 'sim/truth=truth' publishes sim/truth on truth."""
    clock: bool = False
    """Publish sim/clock from the log time (and drop a recorded sim/clock)."""
    clock_period_s: float = 0.01
    """Log-time step between two published clocks [s]."""
    paused: bool = False
    """Start paused (waiting for 'resume' or 'step')."""
    hold: bool = False
    """At the end stay up (serving control) until stopped instead of exiting."""
    wait_subscribers_s: float = 2.0
    """Before the first message, wait up to this long for every key to have a subscriber [s]."""
    serve_map: bool = False
    """Answer srv/map/get with the map the recording carries (its map.tar attachment)."""

    def __post_init__(self) -> None:
        for name in ("rate", "start_offset_s", "wait_subscribers_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: expected >= 0, got {getattr(self, name)}")
        if not self.clock_period_s > 0:
            raise ValueError(f"clock_period_s: expected > 0, got {self.clock_period_s}")
        self.remap_table()

    def remap_table(self) -> tuple[tuple[str, str], ...]:
        out = []
        for rule in self.remap:
            old, sep, new = rule.partition("=")
            if not sep or not old or not new:
                raise ValueError(f"remap: expected 'OLD=NEW', got {rule!r}")
            keys.join("r", old), keys.join("r", new)  # both must be valid relative keys
            out.append((old.rstrip("/"), new.rstrip("/")))
        return tuple(out)


def remap_topic(topic: str, table: tuple[tuple[str, str], ...]) -> str:
    """The first rule whose OLD equals the topic or is a prefix of it (at a '/') applies."""
    for old, new in table:
        if topic == old or topic.startswith(old + "/"):
            return new + topic[len(old) :]
    return topic


class Player:
    """Playback state shared by the main loop and the control queryable (guarded by a lock)."""

    def __init__(self, params: ReplayParams, total: int) -> None:
        self.params = params
        self.total = total
        self.cond = threading.Condition()
        self.paused = params.paused
        self.steps = 0
        self.stopping = False
        self.finished = False
        self.published = 0
        self.position_ns = 0
        self.rebase = True

    def control(self, req: m.ReplayControlRequest) -> m.ReplayControlReply:
        with self.cond:
            if req.command == "pause":
                self.paused = True
            elif req.command == "resume":
                self.paused, self.steps, self.rebase = False, 0, True
            elif req.command == "step":
                self.paused, self.rebase = True, True
                self.steps += req.count
            self.cond.notify_all()
            return self._reply()

    def _reply(self) -> m.ReplayControlReply:
        state = "finished" if self.finished else "paused" if self.paused else "playing"
        return m.ReplayControlReply(
            state=state, published=self.published, total=self.total, position_ns=self.position_ns
        )

    def stop(self) -> None:
        with self.cond:
            self.stopping = True
            self.cond.notify_all()

    def wait_turn(self, log_ns: int, anchor: list[float]) -> bool:
        """Block until message at ``log_ns`` is due; False if stopping. ``anchor`` = [wall0,
        log0] of the current timing base, reset after pause/step/loop."""
        with self.cond:
            while not self.stopping:
                if self.paused and self.steps == 0:
                    self.cond.wait(0.1)
                    continue
                if self.paused:
                    self.steps -= 1
                    return True
                if self.rebase:
                    anchor[:] = [time.monotonic(), float(log_ns)]
                    self.rebase = False
                rate = self.params.rate
                if rate == 0:
                    return True
                delay = anchor[0] + (log_ns - anchor[1]) * 1e-9 / rate - time.monotonic()
                if delay <= 0:
                    return True
                self.cond.wait(min(delay, 0.1))
            return False

    def done(self, log_ns: int) -> None:
        with self.cond:
            self.published += 1
            self.position_ns = log_ns


class _Publishers:
    """Raw Zenoh publishers per (topic, encoding), blocking under congestion."""

    def __init__(self, bus: Bus) -> None:
        self._bus = bus
        self._pubs: dict[tuple[str, str], Any] = {}

    def get(self, topic: str, encoding: str) -> Any:
        pub = self._pubs.get((topic, encoding))
        if pub is None:
            pub = self._bus.raw_publisher(topic, encoding, block=True)
            self._pubs[(topic, encoding)] = pub
        return pub

    def wait_matched(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        pending = dict(self._pubs)
        while pending and time.monotonic() < end:
            pending = {k: p for k, p in pending.items() if not p.matched}
            time.sleep(0.01)
        if pending:
            log.info("no subscriber yet for %s", ", ".join(sorted(t for t, _ in pending)))

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.close()
        self._pubs.clear()


_END = object()


def prefetch(items: Iterator[Any], batch: int = 64, depth: int = 16) -> Iterator[Any]:
    """Run ``items`` on a reader thread, ``depth`` batches ahead: chunk decompression (which
    releases the GIL) overlaps publishing (benchmarks/reports/2026-12-14-replay.md). An
    exception in the reader is raised here; closing the generator stops the reader."""
    q: queue.Queue[Any] = queue.Queue(maxsize=depth)
    cancel = threading.Event()

    def put(item: Any) -> bool:
        while not cancel.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def reader() -> None:
        buf: list[Any] = []
        try:
            for item in items:
                buf.append(item)
                if len(buf) >= batch:
                    if not put(buf):
                        return
                    buf = []
            put(buf)
            put(_END)
        except BaseException as err:  # handed to the consumer, raised there
            put(err)

    thread = threading.Thread(target=reader, name="replay-reader", daemon=True)
    thread.start()
    try:
        while True:
            got = q.get()
            if got is _END:
                return
            if isinstance(got, BaseException):
                raise got
            yield from got
    finally:
        cancel.set()


def _selection(params: ReplayParams, path: Any) -> Iterator[RecordedMessage]:
    """Messages of one pass: selected keys, after the start offset, without sim/clock if the
    clock is generated here. A damaged file plays up to the damage (with a warning)."""
    start: int | None = None
    for raw in iter_raw(path, params.keys or None, allow_damaged=True, state=ScanState(path)):
        if params.clock and raw.topic == keys.SIM_CLOCK:
            continue
        if start is None:
            start = raw.log_time_ns + round(params.start_offset_s * 1e9)
        if raw.log_time_ns >= start:
            yield raw


def _expected(params: ReplayParams, paths: list[Any]) -> tuple[int, list[tuple[str, str]]]:
    """Message total (0 if unknown) and the channels known in advance (from the summaries)."""
    total, channels = 0, []
    for path in paths:
        summary = channel_summary(path)
        if summary is None:
            return 0, channels
        for (topic, enc), count in summary.items():
            if params.keys and not any(key_matches(p, topic) for p in params.keys):
                continue
            if params.clock and topic == keys.SIM_CLOCK:
                continue
            total += count
            channels.append((topic, enc))
    return (0 if params.start_offset_s else total), channels


def recorded_map_reply(path: Any) -> m.MapReply:
    """The MapReply for the map recording ``path`` carries; ``ConfigError`` if it has none."""
    data = attached_map_archive(path)
    if data is None:
        raise ConfigError(
            f"serve_map: {path} carries no {MAP_ATTACHMENT} attachment (record with a map: "
            "the recorder's 'map' setting, or `raspectloc record --map DIR`)"
        )
    return m.MapReply(source=f"{path}:{MAP_ATTACHMENT}", media_type=MAP_MEDIA_TYPE,
                      archive=data, sha256=sha256_hex(data))  # fmt: skip


def run_replay(
    params: ReplayParams, bus_config: BusConfig, name: str, stop: threading.Event
) -> int:
    """Replay until the end (or ``stop``); 0 on success. Missing input: ``RecordingError``."""
    paths = split_paths(params.input)
    total, channels = _expected(params, paths)
    player = Player(params, total)
    table = params.remap_table()
    map_reply = recorded_map_reply(paths[0]) if params.serve_map else None
    threading.Thread(target=lambda: (stop.wait(), player.stop()), daemon=True).start()
    with open_session(bus_config) as bus:
        pubs = _Publishers(bus)
        control = bus.queryable(keys.SRV_REPLAY_CONTROL, m.ReplayControlRequest, player.control)
        if map_reply is not None:
            served = bus.queryable(keys.SRV_MAP_GET, m.MapRequest, lambda _request: map_reply)
            log.info("serving %s (%d bytes) on srv/map/get", map_reply.source,
                     len(map_reply.archive))  # fmt: skip
        try:
            for topic, enc in channels:
                pubs.get(remap_topic(topic, table), enc)
            bus.liveliness_token(name)
            pubs.wait_matched(params.wait_subscribers_s)
            _play(player, pubs, bus, paths, table)
            if params.hold and not player.stopping:
                stop.wait()
        finally:
            pubs.close()
            # Its only diagnostics: how many control requests were served / rejected.
            log.info("control counters %s", control.counters())
            if map_reply is not None:
                log.info("map requests %s", served.counters())
    log.info("replayed %d messages", player.published)
    return 0


def _play(player: Player, pubs: _Publishers, bus: Bus, paths: list[Any], table: Any) -> None:
    params = player.params
    anchor = [0.0, 0.0]
    next_clock = -1
    seq = 0
    while True:
        for path in paths:
            for raw in prefetch(_selection(params, path)):
                if not player.wait_turn(raw.log_time_ns, anchor):
                    return
                if params.clock and raw.log_time_ns >= next_clock:
                    clock = m.Clock(
                        header=m.Header(seq=seq, stamp_ns=raw.log_time_ns),
                        sim_time_ns=raw.log_time_ns,
                    )
                    bus.publish(keys.SIM_CLOCK, clock, block=True)
                    seq += 1
                    next_clock = raw.log_time_ns + round(params.clock_period_s * 1e9)
                pubs.get(remap_topic(raw.topic, table), raw.encoding).put(raw.data)
                player.done(raw.log_time_ns)
        if not params.loop or player.stopping:
            break
        with player.cond:
            player.rebase, player.published = True, 0
        next_clock = -1
    with player.cond:
        player.finished = True
