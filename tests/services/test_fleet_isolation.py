"""Fleet isolation (issue 17): two robots on one secure router cannot touch each other's keys.

deploy/secure.yaml made into a two-robot fleet: robots A and B each have their own identity
(certificate CN = the robot's name) confined to their own key root (``access.<robot>.robots``,
``keys.root_for(robot)``); the base identity serves both roots. The base host's router is built
from that file by the deployment loader (TLS and the access control of
``services.supervisor.security``) and run in-process; the test's sessions connect with each
identity's TLS settings as the supervisor would hand them to a service.

Robot A's certificate then tries, on B's keys: to publish scans and odometry (nothing reaches
B's subscriber while B's own scans do), to call B's services (no reply, the handler never
runs), to serve one of B's services (the base's query gets no reply from the impostor), to read
B's poses (none arrive while B's own subscriber gets them all) and to declare a health token
of B's (never seen). The same operations on A's own keys all work, and B is refused on A's keys
likewise.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import yaml

from raspectloc_common import keys
from raspectloc_common.bus import Bus, BusConfig, QueryError, open_session
from raspectloc_common.messages import (
    Ack,
    GlobalLocaliseRequest,
    Header,
    Odometry,
    Pose2D,
    PoseEstimate,
    ProbeConfigReply,
    ProbeConfigRequest,
    ProbeScan,
    StatusReply,
    StatusRequest,
)
from raspectloc_common.spectra import SpectralAxis
from services.supervisor.deployment import Deployment, load_deployment
from services.supervisor.local import REPO, free_port
from services.tools.certs_cli import generate

N = 20  # messages per attempt
DENIED_QUERY_S = 1.0  # a refused query waits this long for a reply that must not come
GRACE_S = 0.5  # after the control message arrived, for anything refused that might still come


def _fleet_file(tmp: Path, certs: Path, a: str, b: str) -> Path:
    """deploy/secure.yaml as a fleet of robots ``a`` and ``b`` on the base's router."""
    data = yaml.safe_load((REPO / "deploy" / "secure.yaml").read_text())
    security = data["security"]
    robot_access = security["access"].pop("turtle1")
    assert robot_access["robots"] == ["turtle1"], "deploy/secure.yaml: robot not confined"
    security |= {"certs": str(certs), "identities": [a, b, "base"]}
    for name in (a, b):  # each robot may also ask its own localiser's status
        security["access"][name] = robot_access | {"robots": [name], "call": ["srv/loc/status"]}
    security["access"]["base"]["robots"] = [a, b]
    del security["access"]["viewer"], data["hosts"]["viewer"]
    del data["services"]["viewer"], data["services"]["recorder"]
    data |= {"workdir": str(REPO), "robot": a}
    base_ep, robot_ep = (f"tls/127.0.0.1:{free_port()}" for _ in range(2))
    data["hosts"]["base"]["router"]["listen"] = [base_ep]
    data["hosts"]["base"]["services"] = ["localiser"]
    data["hosts"]["robot"]["router"] |= {"listen": [robot_ep], "connect": [base_ep],
                                         "identity": a}  # fmt: skip
    path = tmp / "fleet.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _client(dep: Deployment, identity: str, robot: str) -> Bus:
    """A session of ``identity`` on the base router, its keys under robot ``robot``'s root."""
    endpoint = dep.routers["base"].listen[0]
    tls = dep.security.tls(identity, router=False)
    return open_session(BusConfig(mode="client", connect=(endpoint,), root=keys.root_for(robot),
                                  options={"transport/link/tls": tls}))  # fmt: skip


class Inbox:
    """Messages received by a subscriber, thread-safe."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list = []

    def __call__(self, msg) -> None:
        with self.lock:
            self.items.append(msg)

    def count(self, pred=lambda m: True) -> int:
        with self.lock:
            return sum(1 for m in self.items if pred(m))


def _wait(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def _scan(sender: str, i: int) -> ProbeScan:
    r, n = 4, 8
    return ProbeScan(
        header=Header(seq=i, stamp_ns=time.time_ns()), stamps_ns=np.full(r, time.time_ns()),
        bearings=np.linspace(0.0, math.pi, r), ranges=np.full(r, 0.5), spectra=np.ones((r, n)),
        has_spectrum=np.ones(r, bool), axis=SpectralAxis.linear(200.0, 2000.0, n),
        integration_time_s=0.1, laser_power_mw=100.0, probe_id=sender,
    )  # fmt: skip


def _odom(sender: str, i: int) -> Odometry:
    return Odometry(header=Header(seq=i, stamp_ns=time.time_ns(), frame=sender),
                    pose=Pose2D(float(i), 0.0, 0.0))  # fmt: skip


def _pose(i: int) -> PoseEstimate:
    return PoseEstimate(header=Header(seq=i, stamp_ns=time.time_ns(), frame="map"),
                        pose=Pose2D(1.0, 2.0, 0.0), covariance=np.eye(3) * 0.01,
                        particle_count=10, converged=True,
                        update_stamp_ns=time.time_ns())  # fmt: skip


class RobotSide:
    """What the base runs for one robot: its localiser's subscribers and services."""

    def __init__(self, base: Bus, robot: str) -> None:
        self.robot = robot
        self.scans, self.odom, self.calls = Inbox(), Inbox(), Inbox()
        base.subscribe(keys.PROBE_SCAN, ProbeScan, self.scans)
        base.subscribe(keys.ODOM, Odometry, self.odom)
        base.queryable(keys.SRV_LOC_STATUS, StatusRequest, self._status)
        base.queryable(keys.SRV_LOC_SET_POSE, StatusRequest, self._status)

    def _status(self, request) -> StatusReply:
        self.calls(request)
        return StatusReply(service=f"localiser-{self.robot}", state="running")


def _publish_as(intruder: Bus, owner: Bus, side: RobotSide, name: str, figures: dict) -> None:
    """``intruder`` publishes N scans and N odometry samples on ``side``'s keys; then the
    rightful ``owner`` sends one marker scan: once it has arrived (and a grace period), none of
    the intruder's may have."""
    for i in range(N):
        intruder.publish(keys.PROBE_SCAN, _scan(name, i), block=True)
        intruder.publish(keys.ODOM, _odom(name, i), block=True)
    owner.publish(keys.PROBE_SCAN, _scan("owner", 0), block=True)
    _wait(lambda: side.scans.count(lambda m: m.probe_id == "owner") >= 1, 10, "the owner's scan")
    time.sleep(GRACE_S)
    delivered = side.scans.count(lambda m: m.probe_id == name)
    delivered += side.odom.count(lambda m: m.header.frame == name)
    figures[f"{name}_on_other_robot_published"] = 2 * N
    figures[f"{name}_on_other_robot_delivered"] = delivered
    assert delivered == 0, f"{name}'s messages reached robot {side.robot}'s subscribers"


@pytest.mark.reliability
def test_a_robot_cannot_touch_another_robots_keys(tmp_path, reliability_figures):
    a, b = (f"f{x}{uuid.uuid4().hex[:8]}" for x in "ab")
    certs = tmp_path / "certs"
    generate(certs, [a, b, "base"])
    dep = load_deployment(_fleet_file(tmp_path, certs, a, b))
    figures = reliability_figures
    with (
        open_session(dep.routers["base"]),
        _client(dep, "base", a) as base_a,
        _client(dep, "base", b) as base_b,
        _client(dep, a, a) as a_own,
        _client(dep, a, b) as a_on_b,
        _client(dep, b, b) as b_own,
        _client(dep, b, a) as b_on_a,
    ):
        side_a, side_b = RobotSide(base_a, a), RobotSide(base_b, b)
        # The rightful parties work: each robot asks its own localiser's status.
        for bus, robot in ((a_own, a), (b_own, b)):
            _wait(lambda bus=bus: _status_or_none(bus) is not None, 10, f"{robot}'s status")
            assert _status_or_none(bus).service == f"localiser-{robot}"
        calls_before = side_b.calls.count()
        # (1) A publishes on B's keys (nothing arrives), and on its own (everything arrives).
        _publish_as(a_on_b, b_own, side_b, "robot_a", figures)
        for i in range(N):
            a_own.publish(keys.PROBE_SCAN, _scan("a-own", i), block=True)
            a_own.publish(keys.ODOM, _odom("a-own", i), block=True)
        _wait(lambda: side_a.scans.count(lambda m: m.probe_id == "a-own") == N
              and side_a.odom.count(lambda m: m.header.frame == "a-own") == N, 10,
              "A's own scans and odometry")  # fmt: skip
        # ... and B is refused on A's keys likewise.
        _publish_as(b_on_a, a_own, side_a, "robot_b", figures)
        # (2) A calls B's services: no reply, B's handlers never run.
        refused = 0
        for key in (keys.SRV_LOC_STATUS, keys.SRV_LOC_SET_POSE):
            with pytest.raises(QueryError) as err:
                a_on_b.query(key, StatusRequest(), StatusReply, timeout=DENIED_QUERY_S)
            assert err.value.code == "no_reply"
            refused += 1
        assert side_b.calls.count() == calls_before
        # (3) A serves one of B's services: the base's query on B's key gets no reply from it;
        # A may serve its own srv/probe/config, and the base's query there is answered.
        a_on_b.queryable(keys.SRV_LOC_GLOBAL, GlobalLocaliseRequest, lambda r: Ack(message="A"))
        a_own.queryable(keys.SRV_PROBE_CONFIG, ProbeConfigRequest,
                        lambda r: ProbeConfigReply(probe_id="a-probe", integration_time_s=0.1,
                                                   laser_power_mw=0.0))  # fmt: skip
        _wait(lambda: _probe_config_or_none(base_a) is not None, 10, "A's own service")
        with pytest.raises(QueryError) as err:
            base_b.query(keys.SRV_LOC_GLOBAL, GlobalLocaliseRequest(), Ack, DENIED_QUERY_S)
        assert err.value.code == "no_reply"
        # (4) A reads B's poses: none arrive, while B and A (on its own root) get all of them.
        spies = {"a_on_b": Inbox(), "b_own": Inbox(), "a_own": Inbox()}
        a_on_b.subscribe(keys.LOC_POSE, PoseEstimate, spies["a_on_b"])
        b_own.subscribe(keys.LOC_POSE, PoseEstimate, spies["b_own"])
        a_own.subscribe(keys.LOC_POSE, PoseEstimate, spies["a_own"])
        time.sleep(GRACE_S)  # the subscriptions reach the router
        for i in range(N):
            base_b.publish(keys.LOC_POSE, _pose(i), block=True)
            base_a.publish(keys.LOC_POSE, _pose(i), block=True)
        _wait(lambda: spies["b_own"].count() == N and spies["a_own"].count() == N, 10,
              "the poses at their own robots")  # fmt: skip
        time.sleep(GRACE_S)
        assert spies["a_on_b"].count() == 0, "A read B's poses"
        # (5) A declares a health token of B's: never seen; its own is.
        a_on_b.liveliness_token("probe")
        assert not base_b.wait_alive("probe", GRACE_S * 2)
        a_own.liveliness_token("probe")
        assert base_a.wait_alive("probe", 10.0)
    figures |= {
        "robot_a_queries_on_other_robot": 2, "robot_a_queries_refused": refused,
        "robot_a_impostor_service_replies": 0, "robot_a_poses_read_on_other_robot": 0,
        "robot_a_own_messages_published": 2 * N, "robot_a_own_messages_delivered": 2 * N,
        "robot_a_health_token_on_other_robot_seen": 0,
    }  # fmt: skip


def _status_or_none(bus: Bus) -> StatusReply | None:
    try:
        return bus.query(keys.SRV_LOC_STATUS, StatusRequest(), StatusReply, timeout=1.0)
    except QueryError:
        return None


def _probe_config_or_none(bus: Bus) -> ProbeConfigReply | None:
    try:
        return bus.query(keys.SRV_PROBE_CONFIG, ProbeConfigRequest(), ProbeConfigReply, 1.0)
    except QueryError:
        return None
