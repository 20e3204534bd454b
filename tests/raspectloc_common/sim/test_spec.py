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


def test_spec_world_is_what_the_probe_casts_in(tmp_path):
    """`world:` in a deployment's sim sections: the probe sees the world, the filter the map."""
    import numpy as np

    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.world.perturb import PerturbParams, perturb_world

    grid = MaterialMap.load(HOTEL)
    world, _ = perturb_world(grid, PerturbParams(mislabel_fraction=1.0), np.random.default_rng(0))
    world.save(tmp_path / "world")
    route = RouteParams(waypoints=((2.0, 7.5), (6.0, 7.5)))
    plain = ScenarioSpec(map=HOTEL, route=route).build()
    spec = ScenarioSpec(map=HOTEL, world=str(tmp_path / "world"), route=route).build()
    assert spec.world is not None and plain.world is None
    assert spec.map.source == plain.map.source
    a, b = plain.scan(3), spec.scan(3)
    assert (a.truth_material != b.truth_material).any()  # every wall segment relabelled


def test_spec_world_must_overlap_the_map_and_share_its_axis(tmp_path):
    from raspectloc_common.errors import MapError
    from raspectloc_common.material_map import MaterialMap

    grid = MaterialMap.load(HOTEL)
    far = MaterialMap(grid.resolution, (500.0, 500.0, 0.0), grid.legend_id, grid.materials,
                      grid.spectra, grid.spectrum_names, grid.axis)  # fmt: skip
    far.save(tmp_path / "far")
    route = RouteParams(waypoints=((2.0, 7.5), (6.0, 7.5)))
    with pytest.raises(MapError, match=r"far: the world covers x 500.*less than half"):
        ScenarioSpec(map=HOTEL, world=str(tmp_path / "far"), route=route).build()
