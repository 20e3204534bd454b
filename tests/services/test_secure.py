"""Security over the bus (issue 7, items 7 and 8), on loopback with real Zenoh.

- deploy/secure.yaml (robot and base hosts, own CA made here): sessions without a certificate
  of the deployment's CA cannot connect; the viewer identity can read but can neither move
  the localiser (srv/loc/set_pose) nor feed it scans, odometry or probe settings; the robot
  and base identities still work.
- Laser safety: the serial probe (driver + pty emulator) refuses malformed srv/probe/config
  requests with an error reply, and no request, valid or not, switches the laser on.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import yaml
import zenoh

from raspectloc_common import keys
from raspectloc_common.bus import BusConfig, BusError, QueryError, open_session
from raspectloc_common.codec import decode_as, encode
from raspectloc_common.messages import (
    Ack,
    ErrorReply,
    Header,
    Odometry,
    Pose2D,
    PoseEstimate,
    ProbeConfigReply,
    ProbeConfigRequest,
    ProbeScan,
    SetPoseRequest,
    StatusReply,
    StatusRequest,
)  # fmt: skip
from raspectloc_common.spectra import SpectralAxis
from services.probe.emulator import EmulatorParams, ProbeEmulator
from services.supervisor.local import REPO, free_port
from services.tools.certs_cli import generate
from tests.services.deploy_helpers import Supervisor
from tests.services.probe.harness import Collector, Health, Service, bus_section, router, wait_until

START = (1.5, 7.5, 0.0)  # the route's first waypoint, heading along the corridor
INTRUDER_POSE = (36.0, 12.0, 1.0)  # in the map, far from the route start: a jump would show
# The robot's name, unique per test run (its key root rsl/<ROBOT>); deploy/secure.yaml names the
# robot's identity after the robot (turtle1 there), so the test's robot identity is ROBOT too.
ROBOT = f"s{os.getpid()}x{time.monotonic_ns() % 10**9}"
SHIPPED_ROBOT = "turtle1"


def _tls(certs: Path, identity: str | None, ca: Path | None = None) -> dict:
    tls = {"root_ca_certificate": str(ca or certs / "ca.pem"), "enable_mtls": True}
    if identity is not None:
        tls |= {"connect_certificate": str(certs / f"{identity}.pem"),
                "connect_private_key": str(certs / f"{identity}-key.pem")}  # fmt: skip
    return tls


def _client(endpoint: str, root: str, tls: dict | None) -> BusConfig:
    options = {"transport/link/tls": tls} if tls is not None else {}
    return BusConfig(mode="client", connect=(endpoint,), root=root, options=options)


def _secure_file(tmp: Path, certs: Path) -> tuple[Path, str, str, str]:
    """deploy/secure.yaml on loopback: (file, base endpoint, robot endpoint, root)."""
    data = yaml.safe_load((REPO / "deploy" / "secure.yaml").read_text())
    base_ep, robot_ep = (f"tls/127.0.0.1:{free_port()}" for _ in range(2))
    data |= {"workdir": str(REPO), "robot": ROBOT}
    security = data["security"]
    security["certs"] = str(certs)
    # The robot's identity is named after the robot and confined to its root: rename it.
    security["identities"] = [ROBOT if i == SHIPPED_ROBOT else i for i in security["identities"]]
    access = security["access"].pop(SHIPPED_ROBOT)
    assert access["robots"] == [SHIPPED_ROBOT]
    security["access"][ROBOT] = access | {"robots": [ROBOT]}
    data["hosts"]["robot"]["router"]["identity"] = ROBOT
    hosts = data["hosts"]
    del hosts["viewer"], data["services"]["viewer"]  # the test is the viewer
    hosts["base"]["router"]["listen"] = [base_ep]
    hosts["base"]["services"] = ["localiser"]  # keep it light: no recorder
    del data["services"]["recorder"]
    hosts["robot"]["router"] |= {"listen": [robot_ep], "connect": [base_ep]}
    services = data["services"]
    services["localiser"]["config"] = {
        "initial": {"mode": "gaussian", "pose": list(START)},
        "state_file": "{run_dir}/localiser-state.json",
    }
    services["odometry"]["config"]["sim"]["speed"] = 1.0  # the 65 s tour outlasts the test
    path = tmp / "secure.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, base_ep, robot_ep, f"rsl/{ROBOT}"


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> tuple[Path, Path]:
    """(folder of the deployment's CA and identities, folder of another CA's 'viewer')."""
    good = tmp_path_factory.mktemp("certs")
    generate(good, [ROBOT, "base", "viewer", "stranger"])
    other = tmp_path_factory.mktemp("other-ca")
    generate(other, ["viewer"], ca_name="other-ca")
    return good, other


def _status(bus) -> StatusReply:
    return bus.query(keys.SRV_LOC_STATUS, StatusRequest(), StatusReply, timeout=5.0)


def _fresh_counters(bus) -> dict:
    """The localiser's counters as computed after this call (status caches them up to 1 s)."""
    stale = _status(bus).counters
    return wait_until(
        lambda: (c := _status(bus).counters)["scans_received"] > stale["scans_received"] and c,
        10, "fresh localiser counters",
    )  # fmt: skip


def _marked_scan(i: int) -> ProbeScan:
    """A well-formed scan an intruder might inject, marked so that it shows where it lands."""
    r, n = 8, 16
    return ProbeScan(
        header=Header(seq=10_000 + i, stamp_ns=time.time_ns()), stamps_ns=np.full(r, time.time_ns()),
        bearings=np.linspace(0, 2 * math.pi, r, endpoint=False), ranges=np.full(r, 0.1),
        spectra=np.ones((r, n)), has_spectrum=np.ones(r, bool),
        axis=SpectralAxis.linear(200.0, 2000.0, n), integration_time_s=0.1,
        laser_power_mw=100.0, probe_id="intruder",
    )  # fmt: skip


@pytest.mark.reliability
def test_secure_deployment_admits_only_authorised_identities(tmp_path, certs, reliability_figures):
    good, other = certs
    path, base_ep, robot_ep, root = _secure_file(tmp_path, good)
    figures = reliability_figures
    base_sup = Supervisor(path, tmp_path / "base", host="base")
    robot_sup = None
    try:
        base_sup.wait_for_line(r"\[supervisor\] localiser ready", 60)
        robot_sup = Supervisor(path, tmp_path / "robot", host="robot")
        robot_sup.wait_for_line(r"\[supervisor\] odometry ready", 60)
        # (1) no certificate, another CA's certificate, plain TCP to the TLS port: refused
        strangers = {"no certificate": _client(base_ep, root, _tls(good, None)),
                     "other CA": _client(base_ep, root, _tls(other, "viewer")),
                     "plain tcp": _client(base_ep.replace("tls/", "tcp/"), root, None)}  # fmt: skip
        refused = 0
        for what, cfg in strangers.items():
            with pytest.raises(BusError, match="cannot open Zenoh session"):
                open_session(cfg).close()
                pytest.fail(f"{what}: connected")
            refused += 1
        figures |= {"connect_attempts_without_valid_certificate": len(strangers),
                    "connect_attempts_refused": refused}  # fmt: skip
        with (
            open_session(_client(base_ep, root, _tls(good, "viewer"))) as viewer,
            open_session(_client(base_ep, root, _tls(good, "base"))) as base,
            open_session(_client(base_ep, root, _tls(good, "stranger"))) as stranger,
        ):
            _intruder_checks(viewer, base, stranger, good, base_ep, root, figures)
    finally:
        for sup in (robot_sup, base_sup):
            if sup is not None:
                sup.stop()
    assert base_sup.proc.returncode == 0 and robot_sup.proc.returncode == 0, base_sup.lines[-20:]


def _intruder_checks(viewer, base, stranger, good, base_ep, root, figures) -> None:
    poses, seen_by_base, stranger_poses = Collector(), Collector(), Collector()
    viewer.subscribe(keys.LOC_POSE, PoseEstimate, poses.callback("pose"))
    stranger.subscribe(keys.LOC_POSE, PoseEstimate, stranger_poses.callback("pose"))
    base.subscribe(keys.PROBE_SCAN, ProbeScan, seen_by_base.callback("scan"))
    # (3) the authorised parties work: poses reach the (read-only) viewer, status answers
    wait_until(lambda: len(poses.of("pose")) >= 3, 40, "poses at the viewer")
    before = _fresh_counters(viewer)
    # (2a) the viewer may not move the localiser
    attempts, refused = 5, 0
    request = SetPoseRequest(pose=Pose2D(*INTRUDER_POSE), covariance=np.eye(3) * 0.01)
    for _ in range(attempts):
        with pytest.raises(QueryError):
            viewer.query(keys.SRV_LOC_SET_POSE, request, Ack, timeout=1.0)
        refused += 1
    # (2b) nor feed it scans (marked, and garbage that it would count as rejected) or odometry
    n = 20
    for i in range(n):
        viewer.publish(keys.PROBE_SCAN, _marked_scan(i))
    raw_scan = viewer.raw_publisher(keys.PROBE_SCAN, ProbeScan.ENCODING)
    raw_odom = viewer.raw_publisher(keys.ODOM, Odometry.ENCODING)
    for _ in range(n):
        raw_scan.put(b"\x00intruder")
        raw_odom.put(b"\x00intruder")
    # nor touch the laser
    with pytest.raises(QueryError):
        viewer.query(keys.SRV_PROBE_CONFIG, ProbeConfigRequest(laser_power_mw=400.0),
                     ProbeConfigReply, timeout=1.0)  # fmt: skip
    time.sleep(1.5)  # let anything that got through arrive and be counted
    after = _fresh_counters(viewer)
    assert not [s for s in seen_by_base.of("scan") if s.probe_id == "intruder"]
    for counter in ("payloads_rejected_scan", "odometry_rejected", "reinitialisations"):
        assert after[counter] == before[counter], (counter, before, after)
    assert after["scans_received"] > before["scans_received"]  # the robot's scans still count
    last = poses.of("pose")[-1].pose
    assert math.hypot(last.x - INTRUDER_POSE[0], last.y - INTRUDER_POSE[1]) > 10.0
    assert not stranger_poses.of("pose")  # a name the ACL does not know may not even read
    # control: the same garbage from the robot's identity is delivered (and rejected)
    with open_session(_client(base_ep, root, _tls(good, ROBOT))) as robot:
        raw = robot.raw_publisher(keys.PROBE_SCAN, ProbeScan.ENCODING)
        for _ in range(5):
            raw.put(b"\x00robot")
        wait_until(
            lambda: _status(viewer).counters["payloads_rejected_scan"]
            >= before["payloads_rejected_scan"] + 5, 10, "the robot's garbage counted",
        )  # fmt: skip
    # the base may move the localiser and configure the probe (through both routers)
    current = poses.of("pose")[-1].pose
    ack = base.query(keys.SRV_LOC_SET_POSE, SetPoseRequest(pose=current,
                     covariance=np.eye(3) * 0.01), Ack, timeout=5.0)  # fmt: skip
    assert isinstance(ack, Ack)
    wait_until(
        lambda: _status(viewer).counters["reinitialisations"] == before["reinitialisations"] + 1,
        10, "the base's set_pose counted",
    )  # fmt: skip
    settings = base.query(keys.SRV_PROBE_CONFIG, ProbeConfigRequest(), ProbeConfigReply, 5.0)
    assert settings.probe_id
    count = len(poses.of("pose"))
    wait_until(lambda: len(poses.of("pose")) > count + 2, 20, "poses after the base's set_pose")
    figures |= {
        "set_pose_attempts_unauthorised": attempts, "set_pose_attempts_refused": refused,
        "intruder_scans_published": 2 * n, "intruder_odometry_published": n,
        "intruder_payloads_reaching_localiser": after["payloads_rejected_scan"]
        - before["payloads_rejected_scan"] + after["odometry_rejected"]
        - before["odometry_rejected"],
        "localiser_reinitialisations_by_intruder": after["reinitialisations"]
        - before["reinitialisations"],
        "pose_distance_to_intruder_pose_m": round(
            math.hypot(last.x - INTRUDER_POSE[0], last.y - INTRUDER_POSE[1]), 2),
        "probe_config_attempts_unauthorised": 1, "probe_config_refused": 1,
        "stranger_identity_poses_received": len(stranger_poses.of("pose")),
    }  # fmt: skip


# ---------------------------------------------------------------- laser safety (item 8)


def _request_bytes(**body) -> bytes:
    doc = msgpack.unpackb(encode(ProbeConfigRequest()), strict_map_key=False)
    doc["body"] |= body
    return msgpack.packb(doc)


MALFORMED = {
    "garbage": (b"\xff\x00laser on", ProbeConfigRequest.ENCODING),
    "empty": (b"", ProbeConfigRequest.ENCODING),
    "truncated": (encode(ProbeConfigRequest(laser_power_mw=100.0))[:-4], None),
    "wrong encoding": (encode(ProbeConfigRequest(laser_power_mw=100.0)), "application/json"),
    "wrong type": (encode(Ack(message="laser on")), None),
    "negative power": (_request_bytes(laser_power_mw=-5.0), None),
    "NaN power": (_request_bytes(laser_power_mw=float("nan")), None),
    "infinite power": (_request_bytes(laser_power_mw=float("inf")), None),
    "power over the limit": (_request_bytes(laser_power_mw=1e9), None),
    "power as text": (_request_bytes(laser_power_mw="on"), None),
    "unknown field": (_request_bytes(laser_enable=True), None),
}


def _raw_query(session, key: str, payload: bytes, encoding: str) -> list:
    replies = session.get(key, payload=payload, encoding=zenoh.Encoding(encoding), timeout=5.0)
    return [(r.ok is not None, (r.ok or r.err).payload.to_bytes()) for r in replies]


@pytest.mark.reliability
def test_serial_probe_config_never_turns_the_laser_on(tmp_path, reliability_figures):
    emulator = ProbeEmulator(EmulatorParams(watchdog_ms=300.0), link=tmp_path / "probe").start()
    config = {"bus": bus_section(), "probe": {"driver": "serial", "serial": {
        "port": emulator.port, "readings_per_scan": 4}}}  # fmt: skip
    refused, laser_seen_on = 0, False
    try:
        with router() as (bus, endpoint):
            health, scans = Health(bus), Collector()
            bus.subscribe(keys.PROBE_SCAN, ProbeScan, scans.callback("scan"))
            with Service("probe", config, tmp_path, endpoint, bus.root, "probe") as probe:
                wait_until(lambda: health.alive("probe"), 30, "probe health token")
                session = zenoh.open(BusConfig(mode="client", connect=(endpoint,)).zenoh_config())
                try:
                    key = keys.join(bus.root, keys.SRV_PROBE_CONFIG)
                    for what, (payload, encoding) in MALFORMED.items():
                        replies = _raw_query(
                            session, key, payload, encoding or ProbeConfigRequest.ENCODING
                        )
                        assert [ok for ok, _ in replies] == [False], what
                        error = decode_as(ErrorReply, replies[0][1])
                        assert error.code == "bad_request", (what, error)
                        refused += 1
                        laser_seen_on |= emulator.laser_on
                finally:
                    session.close()
                # a valid request sets the power but never switches the laser on
                reply = bus.query(keys.SRV_PROBE_CONFIG, ProbeConfigRequest(laser_power_mw=300.0),
                                  ProbeConfigReply, timeout=5.0)  # fmt: skip
                assert reply.laser_power_mw == 300.0
                count = len(scans.of("scan"))
                wait_until(lambda: len(scans.of("scan")) >= count + 2, 20, "scans after config")
                laser_seen_on |= emulator.laser_on
                assert not laser_seen_on
                assert not any(s.has_spectrum.any() for s in scans.of("scan"))
                assert probe.stop() == 0, probe.output()
    finally:
        emulator.stop()
    reliability_figures |= {
        "malformed_config_requests": len(MALFORMED), "malformed_refused_with_error": refused,
        "valid_config_requests": 1, "laser_switched_on": int(laser_seen_on),
        "scans_checked_dark": len(scans.of("scan")),
    }  # fmt: skip
