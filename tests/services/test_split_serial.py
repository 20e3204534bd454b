"""deploy/split.yaml with the serial driver against the instrument emulator (issue 5).

Two supervisors on loopback (the robot host: probe with the serial driver + simulated odometry
in host time; the base host: localiser + recorder), the emulator producing spectra from the
simulated probe physics at the robot's true pose (taken from sim/truth), and the localiser
converging as it does with the simulated probe.
"""

from __future__ import annotations

import threading
import time
from bisect import bisect_left

import numpy as np
import pytest
import yaml

from raspectloc_common import keys
from raspectloc_common.bus import BusConfig, open_session
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.messages import PoseEstimate, Truth
from services.probe.emulator import EmulatorParams, MapScene, ProbeEmulator
from tests.services.deploy_helpers import REPO, Supervisor, free_port


class TruthBuffer:
    """The true poses seen on sim/truth, for the emulator: pose at a host time."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.stamps: list[float] = []
        self.poses: list[np.ndarray] = []

    def add(self, msg: Truth) -> None:
        with self._lock:
            self.stamps.append(msg.header.stamp_ns * 1e-9)
            self.poses.append(np.array([msg.pose.x, msg.pose.y, msg.pose.yaw]))

    def at(self, t_s: float) -> np.ndarray:
        with self._lock:
            if not self.stamps:
                return np.array([2.0, 7.5, 0.0])
            i = min(bisect_left(self.stamps, t_s), len(self.stamps) - 1)
            return self.poses[i]


def _split_deployment(tmp_path, port):
    data = yaml.safe_load((REPO / "deploy" / "split.yaml").read_text())
    base, robot = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    data["workdir"] = str(REPO)
    data["robot"] = f"split{free_port()}"
    data["hosts"]["base"]["router"] = {"listen": [base]}
    data["hosts"]["robot"]["router"] = {"listen": [robot], "connect": [base]}
    data["hosts"]["base"]["services"] = [
        s for s in data["hosts"]["base"]["services"] if s != "viewer"
    ]
    services = data["services"]
    services.pop("viewer")
    data["scenario"]["route"] = {"waypoints": [[2.0, 7.5], [13.0, 7.5]], "speed_m_s": 0.5}
    services["localiser"]["config"]["initial"] = {"mode": "truth_offset", "sigma": [0.3, 0.3, 0.3]}
    services["probe"]["config"] = {"driver": "serial", "serial": {
        "port": port, "readings_per_scan": 8, "axis_map": "maps/hotel", "arm_laser_at_start": True}}  # fmt: skip
    services["odometry"]["config"]["sim"].update(
        {"speed": 1.0, "time_base": "wall", "start_delay_s": 1.0}
    )
    path = tmp_path / "split.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, base, f"rsl/{data['robot']}"


@pytest.mark.slow
def test_split_deployment_with_the_serial_driver_converges(tmp_path):
    truth = TruthBuffer()
    scene = MapScene(
        MaterialMap.load(REPO / "maps" / "hotel"), lambda _device_t: truth.at(time.time())
    )
    with ProbeEmulator(
        EmulatorParams(watchdog_ms=1000.0), scene=scene, link=tmp_path / "probe"
    ) as emulator:
        path, base_endpoint, root = _split_deployment(tmp_path, emulator.port)
        poses = []
        base = Supervisor(path, tmp_path / "base", host="base")
        robot = None
        try:
            base.wait_for_line(r"\[supervisor\] localiser ready", 90)
            with open_session(BusConfig(mode="client", connect=(base_endpoint,), root=root)) as bus:
                bus.subscribe(keys.SIM_TRUTH, Truth, truth.add)
                bus.subscribe(
                    keys.LOC_POSE,
                    PoseEstimate,
                    # The filter's updates only (not the odometry-rate poses between them).
                    lambda m: m.from_update
                    and poses.append((m.header.stamp_ns * 1e-9, m.pose.x, m.pose.y)),
                )
                robot = Supervisor(path, tmp_path / "robot", host="robot")
                assert robot.proc.wait(120) == 0, "\n".join(robot.lines[-40:])
                time.sleep(1.0)
        finally:
            if robot is not None:
                robot.stop()
            base.stop()
    assert len(poses) >= 10, "\n".join(base.lines[-40:])
    errors = [np.hypot(x - truth.at(t)[0], y - truth.at(t)[1]) for t, x, y in poses]
    print(f"{len(poses)} poses; errors [m]: {np.round(errors, 3).tolist()}")
    assert np.median(errors[-10:]) < 0.3, f"errors {np.round(errors, 2)}"
