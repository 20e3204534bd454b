from pathlib import Path

import pytest

from raspectloc_common.errors import TrajectoryError
from raspectloc_common.sim.route import RouteParams
from raspectloc_common.sim.spec import ScenarioSpec

HOTEL = str(Path(__file__).resolve().parents[3] / "maps" / "hotel")


def test_spec_builds_the_same_scenario_twice():
    spec = ScenarioSpec(map=HOTEL, route=RouteParams(waypoints=((2.0, 7.5), (4.0, 7.5))), seed=3)
    a, b = spec.build(), spec.build()
    assert a.seed == b.seed == 3 and len(a) == len(b) > 0
    assert (a.odometry.poses == b.odometry.poses).all()


def test_spec_checks():
    with pytest.raises(ValueError, match="route: required"):
        ScenarioSpec()
    with pytest.raises(ValueError, match="seed"):
        ScenarioSpec(route=RouteParams(waypoints=((2.0, 7.5), (4.0, 7.5))), seed=-1)
    outside = ScenarioSpec(map=HOTEL, route=RouteParams(waypoints=((2.0, 7.5), (90.0, 7.5))))
    with pytest.raises(TrajectoryError, match="route.waypoints: pose .* outside the map"):
        outside.build()
