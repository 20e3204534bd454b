"""Typed Zenoh bus: the only library module that imports zenoh.

Open a session from a :class:`BusConfig` (peer, client or router; explicit endpoints;
multicast scouting off unless asked for) and use it through typed helpers::

    with open_session(BusConfig(connect=("tcp/127.0.0.1:7447",), root="rsl/turtle1")) as bus:
        bus.liveliness_token("localiser")
        scans = bus.subscribe_ring(keys.PROBE_SCAN, ProbeScan, capacity=2)
        bus.queryable(keys.SRV_LOC_STATUS, StatusRequest, lambda req: StatusReply(...))
        scan = scans.get(timeout=1.0)
        bus.publish(keys.LOC_POSE, estimate)

Keys are suffixes relative to the bus root (``raspectloc_common.keys``). Callbacks run on Zenoh
threads, concurrently: they receive decoded, validated messages only; a payload that fails to
decode is counted on its subscription and logged once per key (then at most every
``REJECT_LOG_INTERVAL_S``), and no exception ever propagates into Zenoh. Closing the bus
undeclares everything it declared, then closes the session. Do not ``fork()`` after opening a
session (start services as subprocesses): a Bus refuses to work in a forked child.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, TypeVar

import zenoh

from raspectloc_common import keys
from raspectloc_common.codec import decode_as, encode
from raspectloc_common.config import KeyPath, key_error
from raspectloc_common.errors import CodecError, ConfigError, RaSpectLocError
from raspectloc_common.messages import ERR_BAD_REQUEST, ERR_INTERNAL, ErrorReply, Message
from raspectloc_common.watchdog import LoopWatchdog

log = logging.getLogger(__name__)

T = TypeVar("T", bound=Message)
R = TypeVar("R", bound=Message)

REJECT_LOG_INTERVAL_S = 10.0

_ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|vsock|serial)/([^#]+)(#.*)?")
_HOST_PORT = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(\d{1,5})")
_INET = {"tcp", "udp", "tls", "quic", "ws"}


class BusError(RaSpectLocError):
    """The bus failed at run time (session cannot open, query got no reply)."""

    exit_status = 1


class QueryError(BusError):
    """A query got no usable reply.

    ``code``: the service's ErrorReply code when it sent one; ``"no_reply"`` when nothing
    answered; ``"timeout"`` when a service did not answer in time; ``""`` otherwise.
    """

    def __init__(self, message: str, code: str = "") -> None:
        super().__init__(message)
        self.code = code


def _check_endpoint(value: Any, where: KeyPath, listen: bool) -> str:
    match = _ENDPOINT.fullmatch(value) if isinstance(value, str) else None
    if match is None:
        raise key_error(where, f"{value!r} is not an endpoint such as 'tcp/127.0.0.1:7447'")
    proto, address = match.group(1), match.group(2)
    if proto in _INET:
        hp = _HOST_PORT.fullmatch(address)
        lowest = 0 if listen else 1  # port 0 = any free port, only meaningful to listen on
        if hp is None or not lowest <= int(hp.group(2)) <= 65535:
            raise key_error(
                where, f"{value!r} needs host:port with port {lowest}..65535 after '{proto}/'"
            )
    return value


@dataclass(frozen=True)
class BusConfig:
    """How to join the Zenoh network (usually taken from the deployment file)."""

    mode: Literal["peer", "client", "router"] = "peer"
    """Zenoh mode; the supervisor runs the router, services are peers or clients."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to, e.g. 'tcp/10.0.0.2:7447'."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on, e.g. 'tcp/0.0.0.0:7447' (port 0 = any free port)."""
    multicast_scouting: bool = False
    """Discover peers by UDP multicast; off by default (deployments give endpoints)."""
    root: str = keys.root_for(keys.DEFAULT_ROBOT)
    """Key root all keys are relative to, e.g. 'rsl/turtle1'."""
    options: Mapping[str, Any] = field(default_factory=dict)
    """Extra Zenoh config entries, path -> JSON value (e.g. 'transport/link/tls/...')."""

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ConfigError(f"mode: {self.mode!r} is not one of 'peer', 'client', 'router'")
        for name, listen in (("connect", False), ("listen", True)):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, tuple | list):
                raise ConfigError(f"{name}: expected a list of endpoints, got {value!r}")
            checked = tuple(_check_endpoint(e, (name, i), listen) for i, e in enumerate(value))
            object.__setattr__(self, name, checked)
        if not isinstance(self.multicast_scouting, bool):
            raise ConfigError(
                f"multicast_scouting: expected true or false, got {self.multicast_scouting!r}"
            )
        object.__setattr__(self, "root", keys.validate_root(self.root))
        if self.mode == "client" and not self.connect and not self.multicast_scouting:
            raise ConfigError(
                "connect: a client needs at least one endpoint (multicast scouting is off)"
            )
        if self.mode == "router" and not self.listen:
            raise ConfigError("listen: a router needs at least one endpoint to listen on")
        if not isinstance(self.options, Mapping) or not all(
            isinstance(k, str) for k in self.options
        ):
            raise ConfigError(
                f"options: expected a mapping of config path -> value, got {self.options!r}"
            )
        object.__setattr__(self, "options", dict(self.options))

    def zenoh_config(self) -> zenoh.Config:
        """The equivalent ``zenoh.Config``."""
        conf = zenoh.Config()
        entries = {
            "mode": self.mode,
            "connect/endpoints": list(self.connect),
            "listen/endpoints": list(self.listen),
            "scouting/multicast/enabled": self.multicast_scouting,
            # open() waits scouting/delay (500 ms) for multicast replies: pointless when off
            **({} if self.multicast_scouting else {"scouting/delay": 0}),
            # Zenoh 1.x gives every session a 16 MiB shared-memory pool for large messages
            # between processes of one host, which each mapping process keeps resident: 38 MB
            # of the localiser's 267 MB, for no latency gain on loopback (scan to pose p50/p99
            # 16.7-19.5/23.5-25.2 ms without against 15.4-18.4/24.8-26.8 ms with; benchmarks/
            # reports/2026-12-18-bench-speed.md). Off unless ``options`` turn it on.
            "transport/shared_memory/enabled": False,
            **self.options,
        }
        for path, value in entries.items():
            try:
                conf.insert_json5(path, json.dumps(value))
            except Exception as err:  # zenoh raises ZError for unknown paths or bad values
                raise ConfigError(f"zenoh option {path!r} = {value!r} rejected: {err}") from err
        return conf


class _RateLimitedLog:
    """Warn on the first event and then at most once per interval, with a count."""

    def __init__(self, what: str, interval_s: float = REJECT_LOG_INTERVAL_S) -> None:
        self._what, self._interval = what, interval_s
        self._lock = threading.Lock()
        self._last = -float("inf")
        self._pending = 0

    def event(self, detail: str) -> None:
        with self._lock:
            self._pending += 1
            now = time.monotonic()
            if now - self._last < self._interval:
                return
            count, self._pending, self._last = self._pending, 0, now
        suffix = f" ({count} since last report)" if count > 1 else ""
        log.warning("%s: %s%s", self._what, detail, suffix)


class _Handle:
    """A declared Zenoh entity that the bus undeclares on close."""

    def __init__(self, bus: Bus, entity: Any, key: str) -> None:
        self.key = key
        self._bus, self._entity = bus, entity
        self._closed = False

    def close(self) -> None:
        """Undeclare (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._bus._forget(self)
        try:
            self._entity.undeclare()
        except Exception as err:  # the session may already be closed
            log.debug("undeclare %s: %s", self.key, err)


@dataclass(frozen=True)
class RawSample:
    """A payload as it arrived, undecoded: for recording, which must keep the exact bytes."""

    key: str
    """The full key expression it was published on."""
    payload: bytes
    encoding: str


class RawPublisher(_Handle):
    """Publishes bytes as they are (replay of recorded payloads); see ``Bus.raw_publisher``."""

    def put(self, data: bytes) -> None:
        self._entity.put(data)

    @property
    def matched(self) -> bool:
        """Whether any subscriber currently matches the key."""
        return bool(self._entity.matching_status.matching)


@dataclass(frozen=True)
class ForeignSample:
    """A sample on a key outside the root, undecoded: key, payload, attachment (None: none)."""

    key: str
    payload: bytes
    attachment: bytes | None


class ForeignPublisher(_Handle):
    """Publishes bytes with an optional attachment on an absolute key; see
    ``Bus.foreign_publisher``."""

    def put(self, data: bytes, attachment: bytes | None = None) -> None:
        self._entity.put(data, attachment=attachment)


class _CountedHandle(_Handle):
    """A handle with thread-safe counters (Zenoh callbacks count, the service reads)."""

    def __init__(self, bus: Bus, key: str, names: tuple[str, ...]) -> None:
        super().__init__(bus, None, key)
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(names, 0)

    def _count(self, name: str) -> None:
        with self._lock:
            self._counts[name] += 1

    def counters(self) -> dict[str, int]:
        """Snapshot of the counters (for Diagnostics)."""
        with self._lock:
            return dict(self._counts)

    @property
    def rejected(self) -> int:
        return self.counters()["rejected"]


class Subscription(_CountedHandle, Generic[T]):
    """Counters of a typed subscription: received, rejected, callback_errors."""

    def __init__(self, bus: Bus, key: str, msg_type: type[T]) -> None:
        super().__init__(bus, key, ("received", "rejected", "callback_errors"))
        self.msg_type = msg_type
        self._reject_log = _RateLimitedLog(f"rejected payload on {key}")
        self._error_log = _RateLimitedLog(f"subscriber callback failed on {key}")

    @property
    def received(self) -> int:
        return self.counters()["received"]

    def _decode(self, sample: Any, on_reject: Callable[[str, CodecError], None] | None) -> T | None:
        encoding = str(sample.encoding)
        try:
            if encoding != self.msg_type.ENCODING:
                raise CodecError(f"encoding: expected {self.msg_type.ENCODING!r}, got {encoding!r}")
            msg = decode_as(self.msg_type, sample.payload.to_bytes())
        except CodecError as err:
            self._count("rejected")
            self._reject_log.event(str(err))
            if on_reject is not None:
                if not _call_safely(on_reject, self._error_log, str(sample.key_expr), err):
                    self._count("callback_errors")
            return None
        self._count("received")
        return msg


def _call_safely(fn: Callable[..., Any], errors: _RateLimitedLog, *args: Any) -> bool:
    try:
        fn(*args)
    except Exception as err:  # never raise into a Zenoh thread
        errors.event(f"{type(err).__name__}: {err}")
        return False
    return True


class Queryable(_CountedHandle):
    """A declared queryable with counters: served, rejected (request failed to decode: an
    ErrorReply bad_request was sent), handler_errors (ErrorReply internal)."""

    def __init__(self, bus: Bus, key: str) -> None:
        super().__init__(bus, key, ("served", "rejected", "handler_errors"))


class RingSubscription(Subscription[T]):
    """Drop-oldest buffer of decoded messages for sensor streams; ``dropped`` counts losses."""

    def __init__(self, bus: Bus, key: str, msg_type: type[T], capacity: int) -> None:
        super().__init__(bus, key, msg_type)
        self._counts["dropped"] = 0
        self._items: deque[T] = deque()
        self._capacity = capacity
        self._ready = threading.Condition(self._lock)

    def _push(self, msg: T) -> None:
        with self._ready:
            if len(self._items) >= self._capacity:
                self._items.popleft()
                self._counts["dropped"] += 1
            self._items.append(msg)
            self._ready.notify()

    def get(self, timeout: float | None = None) -> T | None:
        """Oldest buffered message; wait up to ``timeout`` s (None = forever); None if none."""
        with self._ready:
            if not self._ready.wait_for(lambda: bool(self._items), timeout):
                return None
            return self._items.popleft()

    def try_get(self) -> T | None:
        """Oldest buffered message, or None without waiting."""
        return self.get(timeout=0.0)

    @property
    def dropped(self) -> int:
        return self.counters()["dropped"]

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)


_OPEN: weakref.WeakSet[Bus] = weakref.WeakSet()


def _before_fork() -> None:
    if any(not b.closed for b in list(_OPEN)):
        log.error("fork() with an open Zenoh session: the child cannot use it (use subprocesses)")


os.register_at_fork(before=_before_fork)


def open_session(config: BusConfig) -> Bus:
    """Open a Zenoh session as described by ``config``; use the result as a context manager."""
    try:
        session = zenoh.open(config.zenoh_config())
    except ConfigError:
        raise
    except Exception as err:  # ZError: endpoint in use, unreachable router in client mode, ...
        raise BusError(
            f"cannot open Zenoh session ({config.mode}, connect={list(config.connect)}, "
            f"listen={list(config.listen)}): {err}"
        ) from err
    return Bus(session, config)


class Bus:
    """An open Zenoh session with typed helpers. Build it with :func:`open_session`."""

    def __init__(self, session: zenoh.Session, config: BusConfig) -> None:
        self.config = config
        self.root = config.root
        self._session = session
        self._pid = os.getpid()
        self._lock = threading.Lock()
        self._handles: list[_Handle] = []
        self._publishers: dict[tuple[str, bool], tuple[Any, type[Message]]] = {}
        self._closed = False
        self._callback_log = _RateLimitedLog("bus callback failed")
        _OPEN.add(self)

    # ------------------------------------------------------------ lifecycle

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Undeclare every subscriber, queryable, token and publisher, then close the session."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = list(self._handles), []
            publishers, self._publishers = list(self._publishers.values()), {}
        if os.getpid() != self._pid:
            return  # a forked child must not touch the parent's session
        for handle in reversed(handles):
            handle.close()
        for publisher, _type in publishers:
            try:
                publisher.undeclare()
            except Exception as err:
                log.debug("undeclare publisher: %s", err)
        try:
            self._session.close()
        except Exception as err:
            log.warning("closing the Zenoh session failed: %s", err)

    def _usable(self) -> None:
        if self._closed:
            raise BusError("the bus is closed")
        if os.getpid() != self._pid:
            raise BusError("this bus was opened in another process (no fork after open)")

    def _track(self, handle: _Handle) -> None:
        with self._lock:
            self._handles.append(handle)

    def _forget(self, handle: _Handle) -> None:
        with self._lock:
            if handle in self._handles:
                self._handles.remove(handle)

    def key(self, suffix: str) -> str:
        """Full key of ``suffix`` under this bus's root."""
        return keys.join(self.root, suffix)

    # ------------------------------------------------------------ publish / subscribe

    def publish(self, key: str, msg: Message, *, block: bool = False) -> None:
        """Publish ``msg`` on ``key`` (a suffix), encoding set from its type.

        block : wait when the network is congested instead of dropping (commands, recording).
        A key publishes one message type; another type on the same key is a ``ValueError``.
        """
        self._usable()
        data = encode(msg)
        full = self.key(key)
        with self._lock:
            entry = self._publishers.get((full, block))
            if entry is None:
                congestion = (
                    zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
                )
                publisher = self._session.declare_publisher(
                    full, encoding=zenoh.Encoding(msg.ENCODING), congestion_control=congestion
                )
                entry = self._publishers[(full, block)] = (publisher, type(msg))
        if entry[1] is not type(msg):
            raise ValueError(
                f"key {full!r} publishes {entry[1].__name__}, got {type(msg).__name__}"
            )
        entry[0].put(data)

    def subscribe(
        self,
        key: str,
        msg_type: type[T],
        callback: Callable[[T], None],
        *,
        on_reject: Callable[[str, CodecError], None] | None = None,
    ) -> Subscription[T]:
        """Call ``callback(msg)`` (on a Zenoh thread) for each valid ``msg_type`` on ``key``.

        A payload that fails to decode increments ``rejected``, is logged (rate-limited) and is
        passed to ``on_reject(key, error)`` if given; exceptions from either callback are
        counted in ``callback_errors`` and logged, never raised into Zenoh.
        """
        sub: Subscription[T] = Subscription(self, self.key(key), msg_type)

        def on_sample(sample: Any) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            msg = sub._decode(sample, on_reject)
            if msg is not None and not _call_safely(callback, sub._error_log, msg):
                sub._count("callback_errors")

        return self._declare_subscriber(sub, on_sample)

    def subscribe_ring(self, key: str, msg_type: type[T], capacity: int = 1) -> RingSubscription[T]:
        """Buffer the latest ``capacity`` valid ``msg_type`` messages of ``key``, drop-oldest.

        Read with ``get(timeout)``; ``dropped`` counts messages pushed out unread.
        """
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity: expected an integer >= 1, got {capacity!r}")
        ring: RingSubscription[T] = RingSubscription(self, self.key(key), msg_type, capacity)

        def on_sample(sample: Any) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            msg = ring._decode(sample, None)
            if msg is not None:
                ring._push(msg)

        return self._declare_subscriber(ring, on_sample)

    def subscribe_raw(self, key: str, callback: Callable[[RawSample], None]) -> _Handle:
        """Call ``callback(RawSample)`` (on a Zenoh thread) for every put on ``key``, undecoded.

        For the recorder, which stores bytes exactly as received. Exceptions from the callback
        are logged (rate-limited), never raised into Zenoh.
        """
        self._usable()
        errors = _RateLimitedLog(f"raw subscriber {self.key(key)}")

        def on_sample(sample: Any) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            raw = RawSample(str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding))
            _call_safely(callback, errors, raw)

        handle = _Handle(
            self, self._session.declare_subscriber(self.key(key), on_sample), self.key(key)
        )
        self._track(handle)
        return handle

    def raw_publisher(self, key: str, encoding: str, *, block: bool = True) -> RawPublisher:
        """A publisher of bytes that are already encoded (replay); ``block`` under congestion."""
        self._usable()
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        entity = self._session.declare_publisher(
            self.key(key), encoding=zenoh.Encoding(encoding), congestion_control=congestion
        )
        handle = RawPublisher(self, entity, self.key(key))
        self._track(handle)
        return handle

    def _declare_subscriber(self, sub: Subscription[T], on_sample: Callable[[Any], None]) -> Any:
        self._usable()

        def guarded(sample: Any) -> None:
            _call_safely(on_sample, sub._error_log, sample)

        sub._entity = self._session.declare_subscriber(sub.key, guarded)
        self._track(sub)
        return sub

    # ------------------------------------------------------------ services

    def queryable(
        self, key: str, request_type: type[T], handler: Callable[[T], Message]
    ) -> Queryable:
        """Serve ``key``: decode each query as ``request_type``, reply ``handler(request)``.

        A request that fails to decode gets an ``ErrorReply(code="bad_request")``; a handler
        that raises gets ``ErrorReply(code="internal")`` (logged with its traceback). Error
        replies are sent as Zenoh error replies carrying the encoded ErrorReply. The handler
        runs on a Zenoh thread: keep it short (hand long work to the service's own thread).
        The returned handle counts served, rejected and failed requests (``counters()``).
        """
        self._usable()
        full = self.key(key)
        rejects = _RateLimitedLog(f"rejected request on {full}")
        handle = Queryable(self, full)

        def on_query(query: Any) -> None:
            try:
                _answer(query, request_type, handler, rejects, handle._count)
            except Exception as err:  # e.g. the querier went away mid-reply
                self._callback_log.event(f"queryable {full}: {type(err).__name__}: {err}")
            finally:
                query.drop()

        handle._entity = self._session.declare_queryable(full, on_query)
        self._track(handle)
        return handle

    def query(self, key: str, request: Message, reply_type: type[R], timeout: float = 2.0) -> R:
        """Send ``request`` to the queryable on ``key`` and return its ``reply_type`` reply.

        Raises ``QueryError`` when nothing replies within ``timeout`` s, the service replies
        with an ErrorReply (``code`` set), or the reply fails to decode. Do not call this from
        a Zenoh callback (it blocks).
        """
        self._usable()
        full = self.key(key)
        replies = self._session.get(
            full,
            payload=encode(request),
            encoding=zenoh.Encoding(request.ENCODING),
            timeout=timeout,
        )
        for reply in replies:
            sample = reply.ok if reply.ok is not None else reply.err
            return _reply_value(full, sample, reply.ok is not None, reply_type)
        raise QueryError(f"{full}: no reply (is the service running?)", code="no_reply")

    # ------------------------------------------------------------ keys outside the root
    # Other systems' key layouts (ROS 2's rmw_zenoh: ``raspectloc_common.ros2``) are absolute,
    # carry their own payload format and per-sample attachments: bytes in, bytes out.

    @property
    def zid(self) -> str:
        """This session's Zenoh id as lowercase hex (as ``zenoh::Id::to_string`` writes it)."""
        return str(self._session.zid())

    def foreign_publisher(
        self,
        key: str,
        *,
        reliable: bool = True,
        block: bool = False,
        cache_depth: int = 0,
        heartbeat_s: float | None = None,
    ) -> ForeignPublisher:
        """A publisher of bytes on the absolute ``key`` (not under the root).

        ``cache_depth`` > 0: a zenoh-ext advanced publisher that keeps the last samples for late
        subscribers and announces itself (publisher detection); ``heartbeat_s`` adds sporadic
        heartbeats for sample-miss detection. Otherwise a plain publisher.
        """
        self._usable()
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        reliability = zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT
        if cache_depth > 0:
            import zenoh.ext as zext

            miss = None if heartbeat_s is None else zext.MissDetectionConfig(
                sporadic_heartbeat=heartbeat_s
            )  # fmt: skip
            entity = zext.declare_advanced_publisher(
                self._session, key, congestion_control=congestion, reliability=reliability,
                cache=zext.CacheConfig(cache_depth), publisher_detection=True,
                sample_miss_detection=miss,
            )  # fmt: skip
        else:
            entity = self._session.declare_publisher(
                key, congestion_control=congestion, reliability=reliability
            )
        handle = ForeignPublisher(self, entity, key)
        self._track(handle)
        return handle

    def subscribe_foreign(
        self, key: str, callback: Callable[[ForeignSample], None], *, history: bool = False
    ) -> _Handle:
        """Call ``callback(ForeignSample)`` (on a Zenoh thread) for every put on the absolute
        key expression ``key``. ``history``: a zenoh-ext advanced subscriber that also fetches
        what matching advanced publishers cached (a transient-local subscription). Exceptions
        from the callback are logged (rate-limited), never raised into Zenoh."""
        self._usable()
        errors = _RateLimitedLog(f"subscriber {key}")

        def on_sample(sample: Any) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            attachment = sample.attachment
            raw = ForeignSample(
                str(sample.key_expr),
                sample.payload.to_bytes(),
                None if attachment is None else attachment.to_bytes(),
            )
            _call_safely(callback, errors, raw)

        if history:
            import zenoh.ext as zext

            entity = zext.declare_advanced_subscriber(
                self._session, key, on_sample,
                history=zext.HistoryConfig(detect_late_publishers=True),
            )  # fmt: skip
        else:
            entity = self._session.declare_subscriber(key, on_sample)
        handle = _Handle(self, entity, key)
        self._track(handle)
        return handle

    def foreign_token(self, key: str) -> _Handle:
        """A liveliness token on the absolute ``key`` (graph entries of other layouts)."""
        self._usable()
        handle = _Handle(self, self._session.liveliness().declare_token(key), key)
        self._track(handle)
        return handle

    def linked(self) -> bool:
        """Whether this session reaches the network now: a client is linked while it has a
        router; peers and routers count as linked (they serve others themselves)."""
        if self.config.mode != "client":
            return True
        try:
            return any(True for _ in self._session.info.routers_zid())
        except Exception:  # a closing session
            return False

    def router_watch(self, silence_s: float) -> RouterWatch:
        """A :class:`RouterWatch` on this session: linked while its router answers."""
        self._usable()
        return RouterWatch(self, silence_s)

    # ------------------------------------------------------------ health

    def liveliness_token(self, service: str) -> _Handle:
        """Declare ``<root>/@health/<service>``: alive while the token (or session) lives."""
        self._usable()
        full = keys.health_key(self.root, service)
        handle = _Handle(self, self._session.liveliness().declare_token(full), full)
        self._track(handle)
        return handle

    def loop_watchdog(
        self, service: str, stall_s: float, check_s: float | None = None
    ) -> LoopWatchdog:
        """Declare ``service``'s health token, withdrawn while the main loop does not call
        ``tick()`` for ``stall_s`` s (see :class:`LoopWatchdog`); ``check_s``: how often the
        watchdog looks (default ``min(0.1, stall_s / 10)``)."""
        self._usable()
        return LoopWatchdog(self, service, stall_s, check_s)

    def alive(self, service: str, timeout: float = 1.0) -> bool:
        """True if ``service``'s health token is currently declared anywhere on the network.

        A point-in-time query: right after a token appears it can still answer False for a
        short while (seen on loopback with a router); to wait for a service use :meth:`wait_alive`.
        """
        self._usable()
        full = keys.health_key(self.root, service)
        replies = self._session.liveliness().get(full, timeout=timeout)
        return any(reply.ok is not None for reply in replies)

    def watch_health(
        self, callback: Callable[[str, bool], None], root: str | None = None
    ) -> _Handle:
        """Call ``callback(service, alive)`` as health tokens appear (True) and vanish (False);
        tokens that exist already are reported at once. Only changes are reported (Zenoh can
        deliver a token twice, from the history query and live). ``root``: watch the tokens
        under another key root than the session's (a fleet's robots, docs/fleet.md)."""
        self._usable()
        root = self.root if root is None else keys.validate_root(root)
        pattern = keys.health_pattern(root)
        state: dict[str, bool] = {}
        lock = threading.Lock()

        def on_sample(sample: Any) -> None:
            service = keys.service_from_health_key(root, str(sample.key_expr))
            up = sample.kind == zenoh.SampleKind.PUT
            with lock:  # held while calling back, so reports keep the order of the changes
                if state.get(service, False) != up:
                    state[service] = up
                    callback(service, up)

        def guarded(sample: Any) -> None:
            _call_safely(on_sample, self._callback_log, sample)

        entity = self._session.liveliness().declare_subscriber(pattern, guarded, history=True)
        handle = _Handle(self, entity, pattern)
        self._track(handle)
        return handle

    def wait_alive(self, service: str, timeout: float) -> bool:
        """Wait up to ``timeout`` s for ``service``'s health token; True once it is seen."""
        seen = threading.Event()
        watch = self.watch_health(lambda name, up: seen.set() if name == service and up else None)
        try:
            return seen.wait(timeout)
        finally:
            watch.close()


class RouterWatch:
    """Whether a client session's router still answers, sooner than Zenoh's own lease says.

    A router that goes silent without closing its link (its host frozen, a cable pulled, a
    radio out of range) stays in the session's router list until the lease *the router*
    announced runs out: 10 s by default, and a client cannot shorten it (each side expires the
    other by the other's lease; checked by hand with zenoh 1.10: a client lease of 2 s still
    took 10 s, a router lease of 3 s 2.7 s; the probe's laser figures are in
    benchmarks/reports/2026-12-18-laser-off.md). So :meth:`linked` also keeps one query in
    flight on ``<root>/@ping``, a verbatim key no wildcard matches and nobody declares: the
    router ends it at once with no reply, or stays silent and the query times out.
    """

    def __init__(self, bus: Bus, silence_s: float) -> None:
        if not (math.isfinite(silence_s) and silence_s > 0):
            raise ValueError(f"silence_s: must be finite and > 0, got {silence_s}")
        self._bus, self.silence_s = bus, silence_s
        self._key = bus.key("@ping")
        self._answered_at = time.monotonic()
        self._in_flight = False

    @property
    def silent_s(self) -> float:
        """How long since the router last answered [s]."""
        return time.monotonic() - self._answered_at

    def linked(self) -> bool:
        """The session has a router and it answered within ``silence_s``; peers and routers
        count as linked (they serve others themselves). Call it periodically (it sends the
        next query once the last one ended) at a period well under ``silence_s``."""
        if self._bus.config.mode != "client":
            return True
        if not self._bus.linked():
            return False
        if not self._in_flight:
            self._ask()
        return self.silent_s <= self.silence_s

    def _ask(self) -> None:
        timed_out = False

        def on_reply(reply: Any) -> None:
            nonlocal timed_out
            timed_out = True  # nobody serves the key: any reply is zenoh's "Timeout" error

        def on_end() -> None:
            if not timed_out:
                self._answered_at = time.monotonic()
            self._in_flight = False

        self._in_flight = True
        try:
            # Never blocks the caller: a query waits for room in a full queue by default
            # (a frozen link fills it, and the probe's loop stalled in this call); at a
            # priority of its own it does not wait behind the scans of a busy, live link.
            self._bus._session.get(self._key, zenoh.handlers.Callback(on_reply, on_end),
                                   timeout=self.silence_s,
                                   congestion_control=zenoh.CongestionControl.DROP,
                                   priority=zenoh.Priority.INTERACTIVE_HIGH,
                                   express=True)  # fmt: skip
        except Exception as err:  # a closing session: not answered
            self._in_flight = False
            log.debug("%s: router ping not sent: %s", self._key, err)


def _answer(
    query: Any,
    request_type: type[T],
    handler: Callable[[T], Message],
    rejects: _RateLimitedLog,
    count: Callable[[str], None],
) -> None:
    """Decode one query, run the handler and send its (or an error) reply; ``count`` the
    outcome (a ``Queryable`` counter name) before replying, so a caller that got the reply
    sees it counted."""
    payload = query.payload
    encoding = str(query.encoding) if query.encoding is not None else ""
    try:
        if encoding != request_type.ENCODING:
            raise CodecError(f"encoding: expected {request_type.ENCODING!r}, got {encoding!r}")
        request = decode_as(request_type, payload.to_bytes() if payload is not None else b"")
    except CodecError as err:
        count("rejected")
        rejects.event(str(err))
        _reply_error(query, ERR_BAD_REQUEST, str(err))
        return
    try:
        reply = handler(request)
        data = encode(reply)  # CodecError if the handler returned a non-message
    except Exception as err:
        count("handler_errors")
        log.exception("handler for %s failed", query.key_expr)
        _reply_error(query, ERR_INTERNAL, f"{type(err).__name__}: {err}")
        return
    count("served")
    if isinstance(reply, ErrorReply):
        query.reply_err(data, encoding=zenoh.Encoding(reply.ENCODING))
    else:
        query.reply(query.key_expr, data, encoding=zenoh.Encoding(reply.ENCODING))


def _reply_error(query: Any, code: str, message: str) -> None:
    err = ErrorReply(code=code, message=message[:4000])
    query.reply_err(encode(err), encoding=zenoh.Encoding(ErrorReply.ENCODING))


def _reply_value(key: str, sample: Any, ok: bool, reply_type: type[R]) -> R:
    encoding = str(sample.encoding)
    data = sample.payload.to_bytes()
    if ok and encoding == reply_type.ENCODING:
        try:
            return decode_as(reply_type, data)
        except CodecError as err:
            raise QueryError(f"{key}: invalid {reply_type.TYPE_NAME} reply: {err}") from err
    if encoding == ErrorReply.ENCODING:
        try:
            err_reply = decode_as(ErrorReply, data)
        except CodecError as err:
            raise QueryError(f"{key}: invalid error reply: {err}") from err
        raise QueryError(f"{key}: {err_reply.code}: {err_reply.message}", code=err_reply.code)
    if not ok:  # an error from Zenoh itself, e.g. "Timeout"
        text = data[:200].decode("utf-8", "replace")
        raise QueryError(f"{key}: {text}", code="timeout" if text == "Timeout" else "")
    raise QueryError(f"{key}: expected a {reply_type.ENCODING!r} reply, got encoding {encoding!r}")
