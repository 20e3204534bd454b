"""The sim odometry source publishes the scenario's lidar scans on lidar/scan."""

from __future__ import annotations

import math
import threading

import numpy as np
import yaml

from raspectloc_common import keys
from raspectloc_common.messages import Clock, LidarScan, Pose2D
from raspectloc_common.sim.route import RouteParams
from services.odometry.service import parse_section
from services.odometry.sim import LIDAR_SENSOR_ID, SimSource, SimSourceParams, plan, to_ns
from tests.services.probe.harness import (
    HOTEL,
    Collector,
    Health,
    Service,
    bus_section,
    router,
    wait_until,
)

START_S = 20.0  # generous: services may start at once on a shared 2-core machine
ROUTE = {"waypoints": [[2.0, 7.5], [3.5, 7.5]], "speed_m_s": 0.5}
MOUNT = [0.15, -0.05, 0.1]


def lidar_preset(tmp_path, **lidar) -> str:
    path = tmp_path / "lidar.yaml"
    body = {"enabled": True, "mount": MOUNT, **lidar}
    path.write_text(yaml.safe_dump({"base": "paper", "scan": {"bearings": 24}, "lidar": body}))
    return str(path)


class FakeBus:
    """Records what a source publishes, in order (the ordering contract, without Zenoh)."""

    root = "test/fake"

    def __init__(self) -> None:
        self.published: list[tuple[str, object]] = []

    def publish(self, key: str, msg: object, block: bool = False) -> None:
        self.published.append((key, msg))

    def key(self, suffix: str) -> str:
        return f"{self.root}/{suffix}"

    def wait_alive(self, service: str, timeout: float) -> bool:
        return True


def test_plan_releases_each_lidar_scan_at_the_first_tick_at_or_after_its_stamp():
    odom = np.arange(0.0, 1.01, 0.1)
    lidar = [0.0, 0.05, 0.1, 0.42, 1.0]
    p = plan(odom, odom, [0.5], lidar)
    assert np.array_equal(p.lidar_ns, to_ns(lidar))
    for k, tick in enumerate(p.ticks.tolist()):
        want = sum(1 for t in to_ns(lidar).tolist() if t <= tick)  # loop from the rule
        assert p.lidar_upto[k] == want
    assert p.lidar_upto[-1] == len(lidar)
    assert plan(odom, odom, [0.5]).lidar_upto.tolist() == [0] * p.ticks.size  # no lidar


def test_run_publishes_every_lidar_scan_before_the_tick_that_passes_it(tmp_path):
    route = RouteParams(waypoints=((2.0, 7.5), (2.6, 7.5)), speed_m_s=0.5)
    params = SimSourceParams(
        map=str(HOTEL), route=route, preset=lidar_preset(tmp_path), seed=3, speed=1000.0,
        end_hold_s=0.0,
    )  # fmt: skip
    source = SimSource(params)
    sc = source.scenario
    bus = FakeBus()
    source.run(bus, threading.Event(), block=True)  # type: ignore[arg-type]
    lidar_ns = to_ns(sc.lidar_stamps)
    assert lidar_ns.size == len(sc.lidar_stamps) > 5
    sent, last_tick = 0, -1
    for key, msg in bus.published:
        if key == keys.LIDAR_SCAN:
            assert isinstance(msg, LidarScan)
            assert msg.header.stamp_ns == lidar_ns[sent] and msg.header.seq == sent
            assert msg.header.stamp_ns > last_tick  # not held back past a tick
            want = sc.lidar_scan(sent)
            assert np.array_equal(msg.ranges, want.ranges, equal_nan=True)
            assert np.array_equal(msg.angles, want.angles)
            sent += 1
        elif key == keys.SIM_CLOCK:
            assert isinstance(msg, Clock)
            last_tick = msg.sim_time_ns
            assert sent == np.searchsorted(lidar_ns, last_tick, side="right")
    assert sent == lidar_ns.size


def test_service_publishes_decodable_lidar_scans(tmp_path):
    preset = lidar_preset(tmp_path)
    section = {"map": str(HOTEL), "route": ROUTE, "preset": preset, "seed": 4, "speed": 10.0,
               "start_delay_s": 0.2}  # fmt: skip
    sc = SimSource(parse_section({"sim": section}, "odometry")[1]).scenario
    prm = sc.preset.lidar
    with router() as (bus, endpoint):
        col, health = Collector(), Health(bus)
        bus.subscribe(keys.LIDAR_SCAN, LidarScan, col.callback(keys.LIDAR_SCAN))
        config = {"bus": bus_section(), "odometry": {"sim": section}}
        with Service("odometry", config, tmp_path, endpoint, bus.root, "odo") as svc:
            assert svc.wait(START_S + 5) == 0, svc.output()  # exits 0 at the end of the route
        wait_until(lambda: not health.alive("odo"), 5.0, "the health token to vanish")
        scans = col.of(keys.LIDAR_SCAN)
    assert len(scans) == len(sc.lidar_stamps) > 20  # 3 s of route at 10 Hz
    assert [s.header.stamp_ns for s in scans] == to_ns(sc.lidar_stamps).tolist()
    for i, s in enumerate(scans):
        assert s.header.frame == "lidar" and s.sensor_id == LIDAR_SENSOR_ID
        assert s.mount == Pose2D(*MOUNT)
        assert (s.range_min, s.range_max) == (prm.range_min_m, prm.max_range_m)
        assert s.n_beams == prm.beams == 360
        assert np.array_equal(s.ranges, sc.lidar_scan(i).ranges, equal_nan=True)
        known = s.ranges[np.isfinite(s.ranges)]
        assert known.size > 0.5 * s.n_beams  # a hotel corridor: most beams hit a wall
        assert np.all((known >= prm.range_min_m) & (known <= prm.max_range_m))
    # Plausible geometry: the nearest wall from a corridor is closer than half the max range,
    # and the scans differ as the robot drives.
    assert all(np.nanmin(s.ranges) < prm.max_range_m / 2 for s in scans)
    assert not np.array_equal(scans[0].ranges, scans[-1].ranges, equal_nan=True)
    assert math.isclose(np.diff(sc.lidar_stamps).mean(), 1.0 / prm.rate_hz)
