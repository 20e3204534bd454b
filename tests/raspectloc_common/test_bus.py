"""Bus: real Zenoh sessions on loopback (explicit endpoints, multicast off, unique roots)."""

from __future__ import annotations

import logging
import os
import re
import socket
import threading
import time
import uuid
import warnings

import numpy as np
import pytest
import zenoh

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.bus import BusConfig, BusError, QueryError, open_session
from raspectloc_common.config import from_mapping
from raspectloc_common.errors import CodecError, ConfigError

DEADLINE_S = 5.0


def wait_for(condition, timeout=DEADLINE_S, action=None):
    """Poll ``condition()`` (calling ``action()`` before each poll) until true or timeout."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if action is not None:
            action()
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def endpoint():
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def root():
    return f"test/{uuid.uuid4().hex[:12]}"


@pytest.fixture
def hub(endpoint, root):
    """A router listening on a loopback port, as the supervisor runs it."""
    with open_session(BusConfig(mode="router", listen=(endpoint,), root=root)) as bus:
        yield bus


def member(endpoint, root, mode="client"):
    """A session joining the router at ``endpoint``. Zenoh 1.10 routers do not forward between
    two peers, so a peer must listen (port 0 is fine) for the others to link to it directly."""
    listen = ("tcp/127.0.0.1:0",) if mode == "peer" else ()
    return open_session(BusConfig(mode=mode, connect=(endpoint,), listen=listen, root=root))


@pytest.fixture
def pair(hub, endpoint, root):
    """Two clients of the router: ``a`` and ``b``."""
    a, b = member(endpoint, root), member(endpoint, root)
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def clock(seq: int) -> m.Clock:
    return m.Clock(header=m.Header(seq=seq), sim_time_ns=seq * 1000)


def connect(a, b, sub, key=keys.SIM_CLOCK):
    """Publish on ``a`` until ``sub`` (on ``b``) has received something: routes are up."""
    assert wait_for(lambda: sub.received > 0, action=lambda: a.publish(key, clock(0)))


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_pub_sub_round_trip_of_a_scan(hub, endpoint, root, mode):
    a, b = member(endpoint, root, mode), member(endpoint, root, mode)
    try:
        check_scan_round_trip(a, b)
    finally:
        b.close()
        a.close()


def check_scan_round_trip(a, b):
    got = []
    sub = b.subscribe(keys.PROBE_SCAN, m.ProbeScan, got.append)
    s = m.ProbeScan(
        header=m.Header(seq=7, stamp_ns=123, frame="robot"),
        stamps_ns=[1, 2],
        bearings=[0.0, 0.5],
        ranges=[np.nan, 1.5],
        spectra=np.arange(8, dtype=np.float32).reshape(2, 4),
        has_spectrum=[False, True],
        axis=m.SpectralAxis.linear(100.0, 400.0, 4),
        integration_time_s=0.2,
        laser_power_mw=50.0,
        probe_id="sim",
    )
    assert wait_for(lambda: got, action=lambda: a.publish(keys.PROBE_SCAN, s))
    assert got[0] == s and sub.rejected == 0


def test_rejected_payloads_are_counted_logged_and_reported(pair, endpoint, root, caplog):
    a, b = pair
    got, rejects = [], []
    sub = b.subscribe(
        keys.SIM_CLOCK, m.Clock, got.append, on_reject=lambda k, e: rejects.append((k, e))
    )
    connect(a, b, sub)
    raw = zenoh.open(BusConfig(mode="client", connect=(endpoint,), root=root).zenoh_config())
    try:
        full = keys.join(root, keys.SIM_CLOCK)
        with caplog.at_level(logging.WARNING, logger="raspectloc_common.bus"):
            raw.put(full, b"\xc1junk", encoding=zenoh.Encoding(m.Clock.ENCODING))
            raw.put(full, codec.encode(clock(1)), encoding=zenoh.Encoding("zenoh/bytes"))
            raw.put(full, codec.encode(m.Ack()), encoding=zenoh.Encoding(m.Clock.ENCODING))
            assert wait_for(lambda: sub.rejected == 3)
    finally:
        raw.close()
    assert [k for k, _ in rejects] == [full] * 3 and all(
        isinstance(e, CodecError) for _, e in rejects
    )
    assert "expected 'application/msgpack;raspectloc.Clock/1', got 'zenoh/bytes'" in str(
        rejects[1][1]
    )
    logged = [r for r in caplog.records if "rejected payload" in r.getMessage()]
    assert len(logged) == 1 and full in logged[0].getMessage()  # rate-limited: once per key
    assert all(isinstance(x, m.Clock) for x in got)
    # the subscription still works after rejections
    n = sub.received
    assert wait_for(lambda: sub.received > n, action=lambda: a.publish(keys.SIM_CLOCK, clock(2)))


def test_callback_errors_do_not_reach_zenoh(hub, pair):
    a, b = pair

    def boom(*args):
        raise RuntimeError("callback bug")

    sub = b.subscribe(keys.SIM_CLOCK, m.Clock, boom, on_reject=boom)
    connect(a, b, sub)
    assert wait_for(
        lambda: sub.counters()["callback_errors"] >= 2,
        action=lambda: a.publish(keys.SIM_CLOCK, clock(1)),
    )
    truth = m.Truth(pose=m.Pose2D(0.0, 0.0, 0.0))  # wrong type on the key: on_reject runs

    def every_call_failed_once():
        c = sub.counters()
        return c["rejected"] > 0 and c["callback_errors"] == c["received"] + c["rejected"]

    assert wait_for(every_call_failed_once, action=lambda: hub.publish(keys.SIM_CLOCK, truth))


def test_ring_buffer_drops_oldest_and_counts(pair):
    a, b = pair
    seen = []  # a plain subscriber beside the ring sees the same samples: tells when all are in
    b.subscribe(keys.SIM_CLOCK, m.Clock, seen.append)
    ring = b.subscribe_ring(keys.SIM_CLOCK, m.Clock, capacity=3)
    connect(a, b, ring)
    for seq in range(1, 21):
        a.publish(keys.SIM_CLOCK, clock(seq), block=True)
    assert wait_for(lambda: seen and seen[-1].header.seq == 20 and ring.received == len(seen))
    assert len(ring) == 3
    assert ring.dropped == ring.received - 3 >= 20 - 3
    assert [ring.get(timeout=1.0).header.seq for _ in range(3)] == [18, 19, 20]
    assert ring.try_get() is None and ring.get(timeout=0.01) is None
    assert ring.counters() == {
        "received": len(seen),
        "rejected": 0,
        "callback_errors": 0,
        "dropped": len(seen) - 3,
    }


def test_ring_get_wakes_on_arrival(pair):
    a, b = pair
    ring = b.subscribe_ring(keys.SIM_CLOCK, m.Clock, capacity=1)
    connect(a, b, ring)
    timer = threading.Timer(0.05, lambda: a.publish(keys.SIM_CLOCK, clock(5)))
    timer.start()
    try:
        msg = ring.get(timeout=DEADLINE_S)
        while msg is not None and msg.header.seq == 0:  # late copies of connect()'s probes
            msg = ring.get(timeout=DEADLINE_S)
    finally:
        timer.cancel()
    assert msg is not None and msg.header.seq == 5


def test_ring_capacity_must_be_positive(pair):
    with pytest.raises(ValueError, match="capacity: expected an integer >= 1, got 0"):
        pair[1].subscribe_ring(keys.SIM_CLOCK, m.Clock, capacity=0)


def test_publish_one_type_per_key(pair):
    a, _ = pair
    a.publish(keys.SIM_CLOCK, clock(1))
    with pytest.raises(ValueError, match="publishes Clock, got Truth"):
        a.publish(keys.SIM_CLOCK, m.Truth(pose=m.Pose2D(0.0, 0.0, 0.0)))


def status_handler(req: m.StatusRequest) -> m.StatusReply:
    return m.StatusReply(
        service="localiser", state="running", pose=m.Pose2D(1.0, 2.0, 0.1), counters={"updates": 3}
    )


def query_when_ready(b, *args, **kwargs):
    """The queryable's declaration takes a moment to reach the other peer: retry until it has."""
    end = time.monotonic() + DEADLINE_S
    while True:
        try:
            return b.query(*args, **kwargs)
        except QueryError as err:
            if "no reply" not in str(err) or time.monotonic() > end:
                raise
            time.sleep(0.005)


def test_queryable_request_reply(pair):
    a, b = pair
    a.queryable(keys.SRV_LOC_STATUS, m.StatusRequest, status_handler)
    reply = query_when_ready(b, keys.SRV_LOC_STATUS, m.StatusRequest(), m.StatusReply, timeout=1.0)
    assert reply == status_handler(m.StatusRequest())


def test_query_errors(pair):
    a, b = pair
    a.queryable(keys.SRV_LOC_STATUS, m.StatusRequest, status_handler)
    a.queryable(keys.SRV_LOC_GLOBAL, m.GlobalLocaliseRequest, lambda req: 1 / 0)
    a.queryable(
        keys.SRV_LOC_SET_POSE,
        m.SetPoseRequest,
        lambda req: m.ErrorReply(code="unavailable", message="busy"),
    )
    query_when_ready(b, keys.SRV_LOC_STATUS, m.StatusRequest(), m.StatusReply)
    with pytest.raises(QueryError, match="internal: ZeroDivisionError") as err:
        query_when_ready(b, keys.SRV_LOC_GLOBAL, m.GlobalLocaliseRequest(), m.Ack)
    assert err.value.code == m.ERR_INTERNAL
    with pytest.raises(QueryError, match="bad_request: encoding: expected") as err:
        b.query(keys.SRV_LOC_STATUS, m.Ack(), m.StatusReply)  # wrong request type
    assert err.value.code == m.ERR_BAD_REQUEST
    with pytest.raises(QueryError, match="expected a 'application/msgpack;raspectloc.Ack/1' reply"):
        b.query(keys.SRV_LOC_STATUS, m.StatusRequest(), m.Ack)  # wrong reply type
    pose = m.SetPoseRequest(pose=m.Pose2D(0.0, 0.0, 0.0), covariance=np.eye(3))
    with pytest.raises(QueryError, match="unavailable: busy") as err:
        query_when_ready(b, keys.SRV_LOC_SET_POSE, pose, m.Ack)
    assert err.value.code == "unavailable"
    with pytest.raises(QueryError, match="no reply") as err:
        b.query(keys.SRV_PROBE_CONFIG, m.ProbeConfigRequest(), m.ProbeConfigReply, timeout=0.2)
    assert err.value.code == "no_reply"


def test_query_timeout(pair):
    a, b = pair
    release = threading.Event()

    def slow(req):
        release.wait(DEADLINE_S)
        return m.ProbeConfigReply(probe_id="p", integration_time_s=1.0, laser_power_mw=1.0)

    a.queryable(keys.SRV_PROBE_CONFIG, m.ProbeConfigRequest, slow)
    try:
        with pytest.raises(QueryError, match="Timeout") as err:
            query_when_ready(
                b, keys.SRV_PROBE_CONFIG, m.ProbeConfigRequest(), m.ProbeConfigReply, timeout=0.1
            )
        assert err.value.code == "timeout"
    finally:
        release.set()


def test_liveliness_token_appears_and_disappears(pair, endpoint, root):
    a, b = pair
    events = []
    b.watch_health(lambda service, up: events.append((service, up)))
    token = a.liveliness_token("probe")
    assert b.wait_alive("probe", DEADLINE_S)
    # alive() is a point-in-time query: it may lag a new token by ~0.1 s, so poll it
    assert wait_for(lambda: b.alive("probe", timeout=0.2))
    assert not b.alive("localiser", timeout=0.2)
    token.close()
    assert wait_for(lambda: not b.alive("probe", timeout=0.2))
    assert wait_for(lambda: events == [("probe", True), ("probe", False)]), events
    # a token also vanishes when its session closes (a process that dies)
    c = member(endpoint, root)
    c.liveliness_token("localiser")
    assert b.wait_alive("localiser", DEADLINE_S)
    c.close()
    assert wait_for(lambda: ("localiser", False) in events)


def test_health_tokens_are_not_matched_by_double_star(pair, root):
    a, b = pair
    seen = []
    sub = b._session.liveliness().declare_subscriber(
        f"{root}/**", lambda s: seen.append(str(s.key_expr))
    )
    try:
        a.liveliness_token("probe")
        assert b.wait_alive("probe", DEADLINE_S)
        assert seen == []
    finally:
        sub.undeclare()


def test_router_watch_is_answered_by_the_router_and_reaches_no_queryable(pair, root):
    """The watch's question goes to ``<root>/@ping``: a verbatim chunk, which ``**`` does not
    match, so a queryable on the whole root never sees it, and the router answers it itself."""
    a, b = pair
    asked = []
    queryable = b._session.declare_queryable(f"{root}/**", lambda q: asked.append(str(q.key_expr)))
    try:
        watch = a.router_watch(1.0)
        assert wait_for(lambda: watch.linked() and watch.silent_s < 0.2)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:  # several questions, each answered at once
            assert watch.linked()
            time.sleep(0.02)
        assert watch.silent_s < 0.2
        list(a._session.get(f"{root}/status", timeout=0.2))  # the control: this one it sees
    finally:
        queryable.undeclare()
    assert asked == [f"{root}/status"]


def test_router_watch_of_a_router_is_linked_and_rejects_a_bad_silence(hub):
    assert hub.router_watch(1.0).linked()
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="silence_s: must be finite and > 0"):
            hub.router_watch(bad)


def test_close_undeclares_everything_and_is_idempotent(endpoint, root):
    bus = open_session(BusConfig(mode="router", listen=(endpoint,), root=root))
    with bus:
        bus.subscribe(keys.SIM_CLOCK, m.Clock, lambda msg: None)
        bus.subscribe_ring(keys.PROBE_SCAN, m.ProbeScan, 2)
        bus.queryable(keys.SRV_LOC_STATUS, m.StatusRequest, status_handler)
        bus.liveliness_token("probe")
        bus.publish(keys.SIM_CLOCK, clock(1))
        assert len(bus._handles) == 4
    assert bus.closed and bus._handles == [] and bus._publishers == {}
    bus.close()
    with pytest.raises(BusError, match="the bus is closed"):
        bus.publish(keys.SIM_CLOCK, clock(2))
    # the port is free again: a new session can listen on it
    open_session(BusConfig(listen=(endpoint,), root=root)).close()


def test_listen_on_a_busy_port_is_a_bus_error(endpoint, root):
    with open_session(BusConfig(listen=(endpoint,), root=root)):
        with pytest.raises(BusError, match="cannot open Zenoh session"):
            open_session(BusConfig(listen=(endpoint,), root=root))


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"mode": "bridge"}, "mode: 'bridge' is not one of"),
        ({"connect": ("127.0.0.1:7447",)}, r"connect\[0\]: '127.0.0.1:7447' is not an endpoint"),
        ({"connect": ("tcp/127.0.0.1:0",)}, r"connect\[0\]: .* needs host:port with port 1..65535"),
        ({"listen": ("tcp/127.0.0.1:99999",)}, r"listen\[0\]: .* port 0..65535"),
        ({"listen": "tcp/127.0.0.1:7447"}, "listen: expected a list of endpoints"),
        ({"root": "rsl/*"}, "root: 'rsl/\\*' has an invalid chunk"),
        ({"mode": "client"}, "connect: a client needs at least one endpoint"),
        ({"mode": "router"}, "listen: a router needs at least one endpoint"),
        ({"multicast_scouting": "no"}, "multicast_scouting: expected true or false"),
    ],
)
def test_bus_config_rejects(kwargs, pattern):
    with pytest.raises(ConfigError, match=pattern):
        BusConfig(**kwargs)


def test_bus_config_from_yaml_mapping_and_options():
    cfg = from_mapping(
        BusConfig,
        {"mode": "router", "listen": ["tcp/[::1]:7447", "udp/0.0.0.0:0"], "root": "rsl/t1/"},
    )
    assert cfg.listen == ("tcp/[::1]:7447", "udp/0.0.0.0:0") and cfg.root == "rsl/t1"
    assert cfg.zenoh_config().get_json("scouting/multicast/enabled") == "false"
    with pytest.raises(ConfigError, match="zenoh option 'no/such/path' = 1 rejected"):
        BusConfig(options={"no/such/path": 1}).zenoh_config()


def test_a_forked_child_cannot_use_the_bus(hub, caplog):
    with caplog.at_level(logging.ERROR, logger="raspectloc_common.bus"):
        with warnings.catch_warnings():  # Python >= 3.12 warns on fork with threads
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
        if pid == 0:  # child: only pure-Python checks run before _exit, no Zenoh call
            try:
                hub.publish(keys.SIM_CLOCK, clock(1))
            except BusError:
                os._exit(0)
            os._exit(1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert any("fork() with an open Zenoh session" in r.getMessage() for r in caplog.records)


# ------------------------------------------------------------ loop watchdog


def test_loop_watchdog_withdraws_the_token_while_the_loop_is_stuck(pair, caplog):
    a, b = pair
    events = []
    b.watch_health(lambda service, up: events.append((service, up, time.monotonic())))
    dog = a.loop_watchdog("probe", stall_s=0.5, check_s=0.02)
    assert b.wait_alive("probe", DEADLINE_S)
    for _ in range(20):  # a loop that ticks keeps its token well past stall_s
        dog.tick()
        time.sleep(0.05)
    assert not dog.stalled and dog.stalls == 0 and [e[:2] for e in events] == [("probe", True)]
    with caplog.at_level(logging.WARNING, logger="raspectloc_common.watchdog"):
        t0 = time.monotonic()
        dog.tick()  # then the loop hangs
        assert wait_for(lambda: ("probe", False) in [e[:2] for e in events])
        gone = events[-1][2] - t0
        assert 0.5 <= gone < 0.5 + 1.0, gone
        assert dog.stalled and dog.stalls == 1
        errors = [r for r in caplog.records if r.levelno == logging.ERROR]
        assert len(errors) == 1
        assert re.search(r"probe: main loop stuck for 0\.\d s", errors[0].getMessage())
        dog.tick()  # it recovers: the token comes back
        assert wait_for(lambda: [e[:2] for e in events][-1] == ("probe", True))
        assert not dog.stalled and dog.stalls == 1
        assert "ticked again" in caplog.text
    dog.close()
    assert wait_for(lambda: [e[:2] for e in events][-1] == ("probe", False))
    assert not dog._thread.is_alive() and dog not in a._handles
    dog.close()  # idempotent


def test_loop_watchdog_is_closed_with_its_bus(hub, endpoint, root):
    bus = member(endpoint, root)
    dog = bus.loop_watchdog("localiser", stall_s=5.0)
    assert dog.check_s == 0.1
    assert hub.wait_alive("localiser", DEADLINE_S)
    bus.close()
    assert not dog._thread.is_alive()
    assert wait_for(lambda: not hub.alive("localiser", timeout=0.2))


@pytest.mark.parametrize(
    ("stall_s", "check_s", "pattern"),
    [(0.0, None, "stall_s"), (float("nan"), None, "stall_s"), (float("inf"), None, "stall_s"),
     (True, None, "stall_s"), (1.0, 0.0, "check_s"), (1.0, 2.0, "check_s")],
)  # fmt: skip
def test_loop_watchdog_rejects_bad_settings(hub, stall_s, check_s, pattern):
    with pytest.raises(ValueError, match=pattern):
        hub.loop_watchdog("probe", stall_s, check_s)
    assert hub._handles == []


_SHM_PROBE = """
import sys, time, zenoh
from raspectloc_common.bus import BusConfig
port, enable = sys.argv[1], sys.argv[2] == "on"
options = {"transport/shared_memory/enabled": True} if enable else {}
endpoint = f"tcp/127.0.0.1:{port}"
router = zenoh.open(BusConfig(mode="router", listen=(endpoint,), options=options).zenoh_config())
a, b = (zenoh.open(BusConfig(mode="client", connect=(endpoint,), options=options).zenoh_config())
        for _ in range(2))
got = []
sub = b.declare_subscriber("shmprobe/x", lambda s: got.append(len(s.payload.to_bytes())))
deadline = time.monotonic() + 10
while not got and time.monotonic() < deadline:
    a.put("shmprobe/x", bytes(200_000))  # far above zenoh's 3 kB shared-memory threshold
    time.sleep(0.05)
maps = open("/proc/self/maps").read()
print(got[:1], sum(".zenoh" in line for line in maps.splitlines()))
for s in (a, b, router):
    s.close()
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs Linux /proc")
def test_sessions_map_no_shared_memory_pool_unless_options_ask():
    # Zenoh's own transport on a large message: no /dev/shm pool mapped by default (it kept
    # 38 MB resident in the localiser); a deployment's options can still turn it on.
    import subprocess
    import sys

    counts = {}
    for mode in ("off", "on"):
        out = subprocess.run([sys.executable, "-c", _SHM_PROBE, str(free_port()), mode],
                             capture_output=True, text=True, timeout=60, check=True)  # fmt: skip
        received, mapped = out.stdout.split("]")
        assert received == "[200000", out.stdout
        counts[mode] = int(mapped)
    assert counts["off"] == 0 and counts["on"] > 0, counts
