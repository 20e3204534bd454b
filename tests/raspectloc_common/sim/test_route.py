"""Waypoint routes: straight driving at the set speed, turns in place, 30 Hz, deterministic."""

from __future__ import annotations

import math

import numpy as np
import pytest

from raspectloc_common.config import from_mapping
from raspectloc_common.errors import ConfigError
from raspectloc_common.geometry import wrap_angle
from raspectloc_common.sim.route import RouteParams, load_route, waypoint_route
from raspectloc_common.trajectory import Trajectory, write_tum


def expected_pose(t: float, pts: list, speed: float, turn: float) -> tuple[float, float, float]:
    """The pose at time t written from the definition, one phase after the other."""
    for k in range(len(pts) - 1):
        (x0, y0), (x1, y1) = pts[k], pts[k + 1]
        heading = math.atan2(y1 - y0, x1 - x0)
        if k > 0:
            prev = math.atan2(y0 - pts[k - 1][1], x0 - pts[k - 1][0])
            delta = float(wrap_angle(heading - prev))
            dur = abs(delta) / turn
            if t <= dur:
                return x0, y0, prev + math.copysign(min(t, dur) * turn, delta)
            t -= dur
        dur = math.hypot(x1 - x0, y1 - y0) / speed
        if t <= dur or k == len(pts) - 2:
            f = min(t / dur, 1.0)
            return x0 + f * (x1 - x0), y0 + f * (y1 - y0), heading
        t -= dur
    raise AssertionError("unreachable")


def test_corridor_route_matches_the_definition() -> None:
    pts = [[1.0, 7.5], [3.0, 7.5], [3.0, 8.0], [1.5, 8.0]]
    route = waypoint_route(pts, 0.5, turn_rate_rad_s=1.0)
    duration = 2.0 / 0.5 + (math.pi / 2) / 1.0 + 0.5 / 0.5 + (math.pi / 2) / 1.0 + 1.5 / 0.5
    assert route.stamps[-1] == pytest.approx(duration, abs=1e-12)
    assert np.allclose(np.diff(route.stamps[:-1]), 1.0 / 30.0)
    assert 0 < route.stamps[-1] - route.stamps[-2] <= 1.0 / 30.0 + 1e-12
    for t, pose in zip(route.stamps, route.poses, strict=True):
        ex = expected_pose(float(t), pts, 0.5, 1.0)
        assert pose[:2] == pytest.approx(ex[:2], abs=1e-9)
        assert float(wrap_angle(pose[2] - ex[2])) == pytest.approx(0.0, abs=1e-9)
    assert route.poses[-1, :2] == pytest.approx([1.5, 8.0], abs=1e-12)
    assert abs(route.poses[-1, 2]) == pytest.approx(math.pi, abs=1e-12)


def test_turns_in_place_the_shorter_way_and_keeps_speed() -> None:
    route = waypoint_route([[0.0, 0.0], [1.0, 0.0], [1.0, -1.0]], 0.25, turn_rate_rad_s=0.5)
    turning = (route.stamps > 4.0) & (route.stamps < 4.0 + math.pi)
    assert turning.sum() > 80 and np.allclose(route.poses[turning, :2], [1.0, 0.0])
    assert np.all(np.diff(route.poses[turning, 2]) < 0)  # clockwise: -pi/2, not +3pi/2
    step = np.hypot(*np.diff(route.poses[route.stamps <= 4.0, :2], axis=0).T)
    assert step == pytest.approx(0.25 / 30.0)


def test_collinear_waypoints_do_not_stop_and_start_time_shifts() -> None:
    a = waypoint_route([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], 1.0, start_time_s=5.0)
    assert a.stamps[0] == 5.0 and a.stamps[-1] == pytest.approx(7.0)
    assert np.all(a.poses[:, 2] == 0.0)
    b = waypoint_route([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], 1.0, start_time_s=5.0)
    assert np.array_equal(a.stamps, b.stamps) and np.array_equal(a.poses, b.poses)


def test_rate_is_configurable() -> None:
    route = waypoint_route([[0.0, 0.0], [1.0, 0.0]], 1.0, rate_hz=10.0)
    assert route.stamps == pytest.approx(np.arange(11) / 10.0)


@pytest.mark.parametrize(
    ("waypoints", "kwargs", "match"),
    [
        ([[0.0, 0.0]], {}, "shape"),
        ([[0.0, 0.0], [0.0, 0.0]], {}, "coincide"),
        ([[0.0, 0.0], [float("nan"), 1.0]], {}, "finite"),
        ([[0.0, 0.0], [1.0, 0.0]], {"speed_m_s": 0.0}, "speed_m_s"),
        ([[0.0, 0.0], [1.0, 0.0]], {"turn_rate_rad_s": -1.0}, "turn_rate_rad_s"),
        ([[0.0, 0.0], [1.0, 0.0]], {"rate_hz": 0.0}, "rate_hz"),
    ],
)
def test_bad_waypoints_are_rejected(waypoints: list, kwargs: dict, match: str) -> None:
    args = {"speed_m_s": 1.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        waypoint_route(waypoints, **args)


def test_params_need_exactly_one_route_kind() -> None:
    with pytest.raises(ConfigError, match="either tum"):
        from_mapping(RouteParams, {}, "route")
    with pytest.raises(ConfigError, match="either tum"):
        from_mapping(RouteParams, {"tum": "a.tum", "waypoints": [[0, 0], [1, 0]]}, "route")
    with pytest.raises(ConfigError, match="route: unknown key 'speed'"):
        from_mapping(RouteParams, {"waypoints": [[0, 0], [1, 0]], "speed": 1.0}, "route")


def test_load_route_from_waypoints_and_tum(tmp_path) -> None:
    params = from_mapping(
        RouteParams, {"waypoints": [[2, 7.5], [4, 7.5]], "speed_m_s": 0.5}, "route"
    )
    route = load_route(params)
    assert route.stamps[-1] == pytest.approx(4.0) and route.poses[-1, 0] == pytest.approx(4.0)
    path = tmp_path / "truth.tum"
    write_tum(path, Trajectory(route.stamps, route.poses, "r"))
    again = load_route(RouteParams(tum=str(path)))
    assert np.array_equal(again.stamps, route.stamps)
    assert np.allclose(again.poses, route.poses, atol=1e-12)
