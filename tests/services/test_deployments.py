"""Whole deployments through the supervisor (`raspectloc up`) on loopback.

- deploy/sim.yaml (made faster): the pose converges from global localisation, the localiser
  killed with SIGKILL mid-run is restarted and resumes from its saved pose, nothing is left
  running afterwards.
- A lock-step deployment gives exactly the offline engine's estimates with the same seed.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from raspectloc_common import keys
from raspectloc_common.bus import BusConfig, open_session
from raspectloc_common.messages import PoseEstimate, Truth
from services.supervisor.local import local_sim_deployment
from tests.services.deploy_helpers import Supervisor

REPO = Path(__file__).resolve().parents[2]


def _deployment(
    tmp_path: Path, *, speed: float, lockstep: bool, route=None, initial=None, extra_loc=None
) -> tuple[Path, str, str]:
    robot = f"t{os.getpid()}x{time.monotonic_ns() % 10**9}"
    data, endpoint = local_sim_deployment(robot, viewer=False, speed=speed)
    if route is not None:
        data["scenario"]["route"] = route
    services = data["services"]
    services["odometry"]["config"]["sim"]["lockstep"] = lockstep
    loc = services["localiser"]["config"]
    loc["lockstep"] = lockstep
    if initial is not None:
        loc["initial"] = initial
    loc.update(extra_loc or {})
    path = tmp_path / "deployment.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, endpoint, f"rsl/{robot}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return (
        Path(f"/proc/{pid}").exists()
        and "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()
    )


@pytest.mark.slow
def test_sim_deployment_converges_survives_a_localiser_kill_and_cleans_up(tmp_path):
    path, endpoint, root = _deployment(tmp_path, speed=3.0, lockstep=False)
    poses, truth = [], []
    sup = Supervisor(path, tmp_path / "run")
    try:
        sup.wait_for_line(r"\[supervisor\] localiser started", 60)
        with open_session(BusConfig(mode="client", connect=(endpoint,), root=root)) as bus:
            bus.subscribe(
                keys.LOC_POSE,
                PoseEstimate,
                lambda m: poses.append((m.header.stamp_ns, m.pose.x, m.pose.y)),
            )
            bus.subscribe(
                keys.SIM_TRUTH,
                Truth,
                lambda m: truth.append((m.header.stamp_ns, m.pose.x, m.pose.y)),
            )
            pid = int(
                sup.wait_for_line(r"\[supervisor\] localiser started \(pid (\d+)\)", 60).group(1)
            )
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not _converged(poses, truth):
                time.sleep(0.1)
            assert _converged(poses, truth), f"no convergence: {len(poses)} poses"
            converged_stamp = poses[-1][0]
            state = tmp_path / "run" / "localiser-state.json"
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and _saved_stamp(state) < converged_stamp:
                time.sleep(0.1)
            assert _saved_stamp(state) >= converged_stamp, "the converged pose was never saved"
            os.kill(pid, signal.SIGKILL)
            # Generous: the supervisor notices within a tick, but a loaded 2-core CI machine
            # once took longer than 10 s to show the line.
            sup.wait_for_line(r"\[supervisor\] .*localiser.*(restart|died|exit)", 30)
            sup.wait_for_line(r"\[localiser\].*initial pose: (saved|resum)", 30)
            n_before = len(poses)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and len(poses) < n_before + 5:
                time.sleep(0.1)
            assert len(poses) >= n_before + 5, "no poses after the restart"
            # Poses at the odometry rate can be stamped past the newest truth received (the
            # odometry runs one sample ahead), which _converged cannot judge yet: poll.
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and not _converged(poses, truth):
                time.sleep(0.1)
            # The message tells a wrong pose from a stream that stopped (the newest truth
            # stamp, the counts): a CI run once had the poses right but none newer than 25.2 s.
            assert _converged(poses, truth), "the restarted localiser lost the pose:\n" + "\n".join(
                [str(p) for p in poses[-6:]]
                + [f"{len(poses)} poses, {len(truth)} truths, newest {max(truth, default=None)}"]
                + sup.lines[-30:]
            )
        assert sup.stop(timeout=90) == 0, "\n".join(sup.lines[-30:])
    finally:
        sup.stop()
    left = [p for p in sup.pids() if _alive(p)]
    assert not left, f"processes left behind: {left}"


def _saved_stamp(path: Path) -> int:
    import json

    try:
        return int(json.loads(path.read_text())["stamp_ns"])
    except (OSError, ValueError, KeyError):
        return -1


def _converged(poses, truth, tolerance=0.3) -> bool:
    if len(poses) < 3 or len(truth) < 2:
        return False
    t = np.array(truth, dtype=np.float64)
    t = t[np.argsort(t[:, 0])]
    for stamp, x, y in poses[-3:]:
        if stamp < t[0, 0] or stamp > t[-1, 0]:
            return False
        tx, ty = np.interp(stamp, t[:, 0], t[:, 1]), np.interp(stamp, t[:, 0], t[:, 2])
        if np.hypot(x - tx, y - ty) > tolerance:
            return False
    return True


@pytest.mark.slow
def test_lockstep_deployment_equals_the_offline_engine(tmp_path):
    from raspectloc_common.experiment import InitialPose, filter_params_for, run_scenario
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.route import waypoint_route
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams

    waypoints, speed_m_s, seed, sigma = [[2.0, 7.5], [7.0, 7.5]], 0.5, 4, [0.5, 0.5, 0.3]
    path, endpoint, root = _deployment(
        tmp_path, speed=20.0, lockstep=True,
        route={"waypoints": waypoints, "speed_m_s": speed_m_s},
        initial={"mode": "truth_offset", "sigma": sigma, "seed": seed},
        # No odometry-rate poses: the offline engine has poses only at filter updates.
        extra_loc={"filter": {"particles": 300}, "pose_rate_hz": 0.0},
    )  # fmt: skip
    data = yaml.safe_load(path.read_text())
    data["scenario"]["seed"] = seed
    path.write_text(yaml.safe_dump(data, sort_keys=False))

    preset = load_preset("paper")
    scenario = Scenario.build(
        MaterialMap.load(REPO / "maps" / "hotel"),
        waypoint_route(waypoints, speed_m_s),
        preset,
        seed,
    )
    offline = run_scenario(
        scenario,
        filter_params_for(preset, particles=300),
        PreprocessingParams(),
        InitialPose(tuple(sigma)),
    )

    poses = []
    sup = Supervisor(path, tmp_path / "run")
    try:
        sup.wait_for_line(r"\[supervisor\] localiser started", 60)
        with open_session(BusConfig(mode="client", connect=(endpoint,), root=root)) as bus:
            bus.subscribe(
                keys.LOC_POSE,
                PoseEstimate,
                lambda m: poses.append((m.header.stamp_ns, m.pose.x, m.pose.y, m.pose.yaw)),
            )
            assert sup.proc.wait(120) == 0, "\n".join(sup.lines[-30:])
    finally:
        sup.stop()
    distributed = np.array(poses, dtype=np.float64)
    assert len(distributed) == len(offline.estimate) > 5
    np.testing.assert_array_equal(distributed[:, 0] / 1e9, offline.estimate.stamps)
    np.testing.assert_allclose(
        distributed[:, 1:3], offline.estimate.poses[:, :2], rtol=0, atol=1e-12
    )
    yaw_diff = (distributed[:, 3] - offline.estimate.poses[:, 2] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(yaw_diff, 0.0, atol=1e-12)
