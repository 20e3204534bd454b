"""The localiser service on a real loopback Zenoh: offline == distributed, services, state."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from raspectloc_common import keys
from raspectloc_common.bus import QueryError
from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import (
    Ack,
    Diagnostics,
    GlobalLocaliseRequest,
    Header,
    Odometry,
    ParticleCloud,
    Pose2D,
    PoseEstimate,
    ProbeScan,
    SetPoseRequest,
    StatusReply,
    StatusRequest,
    Truth,
)
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.spectra import PreprocessingParams
from raspectloc_common.trajectory import Trajectory
from services.localiser.feeder import s_to_ns
from services.localiser.params import load_config
from services.localiser.service import LocaliserService
from services.localiser.state import SavedPose, load_state, save_state
from tests.services.localiser.conftest import HOTEL, wait_for, write_config

SEED = 3
SIGMA = (0.3, 0.3, 0.3)
PARTICLES = 200


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    """A 6 s corridor run along y = 7.5 m from x = 2 m, 61 bearings, the paper's physics."""
    preset_path = tmp_path_factory.mktemp("preset") / "small.yaml"
    preset_path.write_text("base: paper\nscan:\n  bearings: 61\n")
    t = np.arange(0.0, 6.0 + 1e-9, 1 / 30)
    poses = np.column_stack([2.0 + 0.5 * t, np.full_like(t, 7.5), np.zeros_like(t)])
    preset = load_preset(preset_path)
    built = Scenario.build(MaterialMap.load(HOTEL), Trajectory(t, poses), preset, SEED)
    return built, preset_path


@pytest.fixture(scope="module")
def offline(scenario):
    built, preset_path = scenario
    params = filter_params_for(load_preset(preset_path), particles=PARTICLES)
    return run_scenario(built, params, PreprocessingParams(), InitialPose(SIGMA))


def _body(preset_path, tmp_path, **extra):
    body = {
        "map": str(HOTEL), "preset": str(preset_path), "filter": {"particles": PARTICLES},
        "seed": SEED, "initial": {"mode": "truth_offset", "sigma": list(SIGMA)},
        "state_file": str(tmp_path / "state" / "pose.json"), "lockstep": True,
        "odometry_timeout_s": 5.0, "particles_rate_hz": 100.0,
    }  # fmt: skip
    body.update(extra)
    return body


def _scan_message(built: Scenario, i: int) -> ProbeScan:
    r = built.scan(i)
    has = np.asarray(r.has_spectrum, dtype=bool)
    spectra = np.where(has[:, None], np.nan_to_num(r.spectra), 0.0)
    stamps_ns = np.array([s_to_ns(t) for t in r.stamps], dtype=np.int64)
    return ProbeScan(
        header=Header(seq=i, stamp_ns=int(stamps_ns.max()), frame="robot"),
        stamps_ns=stamps_ns, bearings=r.bearings, ranges=r.ranges, spectra=spectra,
        has_spectrum=has, axis=r.axis, integration_time_s=0.01, laser_power_mw=100.0,
    )  # fmt: skip


def _publish_scenario(bus, built: Scenario) -> None:
    """Truth's first pose, then odometry and scans in stamp order (a scan after the odometry
    up to its last reading), all reliable, as fast as the bus takes them."""
    p0 = built.truth.poses[0]
    truth = Truth(header=Header(stamp_ns=s_to_ns(built.truth.stamps[0]), frame="map"),
                  pose=Pose2D(*map(float, p0)))  # fmt: skip
    bus.publish(keys.SIM_TRUTH, truth, block=True)
    odom = built.odometry
    j = 0
    for i in range(len(built)):
        t_end = built.schedule.stamps[i].max()
        while j < len(odom) and odom.stamps[j] <= t_end:
            _publish_odometry(bus, odom, j)
            j += 1
        bus.publish(keys.PROBE_SCAN, _scan_message(built, i), block=True)
    while j < len(odom):
        _publish_odometry(bus, odom, j)
        j += 1


def _publish_odometry(bus, odom: Trajectory, j: int) -> None:
    msg = Odometry(header=Header(seq=j, stamp_ns=s_to_ns(odom.stamps[j]), frame="odom"),
                   pose=Pose2D(*map(float, odom.poses[j])))  # fmt: skip
    bus.publish(keys.ODOM, msg, block=True)


class Collector:
    """Everything the localiser publishes, gathered on the router session."""

    def __init__(self, bus) -> None:
        self.lock = threading.Lock()
        self.poses: list[PoseEstimate] = []
        self.diagnostics: list[Diagnostics] = []
        self.clouds = 0
        bus.subscribe(keys.LOC_POSE, PoseEstimate, self._pose)
        bus.subscribe(keys.LOC_DIAGNOSTICS, Diagnostics, self._diag)
        bus.subscribe(keys.LOC_PARTICLES, ParticleCloud, self._cloud)

    def _pose(self, msg):
        with self.lock:
            self.poses.append(msg)

    def _diag(self, msg):
        with self.lock:
            self.diagnostics.append(msg)

    def _cloud(self, msg):
        with self.lock:
            self.clouds += 1

    def counter(self, name: str, default=0):
        with self.lock:
            return self.diagnostics[-1].counters.get(name, default) if self.diagnostics else default


def _wait_ready(bus, timeout=40.0) -> StatusReply:
    """The health token, then a status reply: every declaration has reached the router."""
    assert bus.wait_alive("localiser", timeout)
    replies = []

    def ask():
        try:
            replies.append(bus.query(keys.SRV_LOC_STATUS, StatusRequest(), StatusReply, 1.0))
        except QueryError:
            pass

    assert wait_for(lambda: bool(replies), 10.0, action=ask)
    return replies[-1]


def test_lockstep_service_reproduces_the_offline_estimates(
    scenario, offline, router, endpoint, root, tmp_path, services
):
    built, preset_path = scenario
    collector = Collector(router)
    # pose_rate_hz 0: the offline runner has poses only at updates (no odometry-rate poses).
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser",
                       _body(preset_path, tmp_path, pose_rate_hz=0.0))  # fmt: skip
    service = services("localiser", cfg)
    _wait_ready(router)
    _publish_scenario(router, built)
    done = wait_for(lambda: collector.counter("scans_processed") == len(built), 40.0, every=0.05)
    assert done, service.log()
    with collector.lock:
        poses = sorted(collector.poses, key=lambda m: m.header.seq)
    got = np.array([[p.pose.x, p.pose.y, p.pose.yaw] for p in poses])
    stamps = np.array([p.header.stamp_ns / 1e9 for p in poses])
    assert len(got) == len(offline.estimate) > 5
    # Through the same Trajectory type as the offline result (it wraps yaw to [-pi, pi)).
    distributed = Trajectory(stamps, got)
    np.testing.assert_array_equal(distributed.stamps, offline.estimate.stamps)
    np.testing.assert_array_equal(distributed.poses, offline.estimate.poses)  # bit for bit
    assert collector.counter("scans_dropped") == 0
    assert collector.counter("updates") == offline.report["updates"]
    assert collector.counter("latency_receipt_to_pose_count") == len(got)
    assert collector.clouds >= 1
    assert service.stop() == 0
    saved = load_state(tmp_path / "state" / "pose.json")
    np.testing.assert_array_equal(saved.pose, got[-1])
    assert saved.stamp_ns == poses[-1].header.stamp_ns


def _in_process(config_path, **kw):
    """A LocaliserService on a thread; returns (service, stop, thread)."""
    service = LocaliserService(load_config(config_path), **kw)
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=service.run, args=(stop, ready.set), daemon=True)
    thread.start()
    assert ready.wait(30.0)
    return service, stop, thread


def test_set_pose_global_status_and_rejected_payloads(scenario, router, endpoint, root, tmp_path):
    built, preset_path = scenario
    body = _body(preset_path, tmp_path, initial={"mode": "gaussian", "pose": [3.0, 7.5, 0.0],
                 "sigma": [0.2, 0.2, 0.2]}, lockstep=False, odometry_timeout_s=0.3)  # fmt: skip
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser", body)
    service, stop, thread = _in_process(cfg)
    try:
        status = _wait_ready(router)
        assert status.state == "running" and status.pose is None
        cov = np.diag([0.01, 0.01, 0.01])
        ack = router.query(keys.SRV_LOC_SET_POSE,
                           SetPoseRequest(pose=Pose2D(4.0, 7.0, 1.0), covariance=cov), Ack)  # fmt: skip
        assert "reinitialised" in ack.message
        mean = service.engine.poses.mean(axis=0)  # read after the Ack: the loop applied it
        assert abs(mean[0] - 4.0) < 0.05 and abs(mean[1] - 7.0) < 0.05
        with pytest.raises(QueryError, match="outside the map") as err:
            router.query(keys.SRV_LOC_SET_POSE,
                         SetPoseRequest(pose=Pose2D(-50.0, 7.0, 0.0), covariance=cov), Ack)  # fmt: skip
        assert err.value.code == "bad_request"
        assert "global" in router.query(keys.SRV_LOC_GLOBAL, GlobalLocaliseRequest(), Ack).message
        assert np.ptp(service.engine.poses[:, 0]) > 10.0  # spread over the hotel
        # Garbage on the scan key is counted, never reaches the filter.
        router._session.put(router.key(keys.PROBE_SCAN), b"\x00garbage",
                            encoding=ProbeScan.ENCODING)  # fmt: skip
        assert wait_for(lambda: service._diagnostic_counters()["payloads_rejected"] == 1, 5.0)
        assert service._diagnostic_counters()["payloads_rejected_scan"] == 1
        # A malformed request gets an ErrorReply bad_request and is counted per queryable.
        replies = list(router._session.get(router.key(keys.SRV_LOC_SET_POSE), payload=b"\x93",
                                           encoding=SetPoseRequest.ENCODING, timeout=5.0))  # fmt: skip
        assert len(replies) == 1 and replies[0].ok is None
        counters = service._diagnostic_counters()
        assert counters["requests_rejected_set_pose"] == counters["requests_rejected"] == 1
        # A scan whose odometry never comes is dropped after the timeout and counted.
        router.publish(keys.PROBE_SCAN, _scan_message(built, 5), block=True)
        assert wait_for(lambda: service.counts["scans_dropped_odometry"] == 1, 5.0)
        _publish_scenario(router, built)
        assert wait_for(lambda: service.counts["scans_processed"] > 0, 20.0)
        reply = router.query(keys.SRV_LOC_STATUS, StatusRequest(), StatusReply)
        assert reply.counters["reinitialisations"] == 2 and reply.counters["scans_received"] >= 1
    finally:
        stop.set()
        thread.join(10.0)
    assert not thread.is_alive()


def test_saved_start_and_fallbacks(scenario, tmp_path, endpoint, root, router, caplog):
    _, preset_path = scenario
    state = tmp_path / "state" / "pose.json"
    body = _body(preset_path, tmp_path, initial={"mode": "saved", "sigma": [0.05, 0.05, 0.05],
                 "fallback": {"mode": "gaussian", "pose": [9.0, 7.5, 0.0]}})  # fmt: skip
    cfg = write_config(tmp_path / "loc.yaml", endpoint, root, "localiser", body)
    config = load_config(cfg)
    save_state(state, SavedPose(np.array([5.0, 7.0, 0.5]), np.diag([1e-4] * 3), 123))
    service = LocaliserService(config)
    service._initialise_from_config()
    assert np.allclose(service.engine.poses.mean(axis=0), [5.0, 7.0, 0.5], atol=0.02)
    state.write_text("{not json")
    service = LocaliserService(config)
    service._initialise_from_config()
    assert np.allclose(service.engine.poses.mean(axis=0)[:2], [9.0, 7.5], atol=0.1)
    assert "not valid JSON" in caplog.text and "falling back to gaussian" in caplog.text
    state.unlink()
    service._initialise_from_config()
    assert "file missing" in caplog.text
