"""raspectloc fleet generate: N robots, each its own key root and route, behind one router.

The generated file is loaded by the supervisor's own loader (what ``raspectloc up`` and
``--dry-run`` use): every robot's services get that robot's root in their ``bus:`` section,
no two robots share a root or a route, every route stays in the hotel's free space, and bad
arguments fail with the field and value named. The shipped deploy/fleet.yaml is the
generator's output for 4 robots (so the two cannot drift apart).
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from raspectloc_common import keys
from raspectloc_common.errors import ConfigError
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.sim.route import RouteParams, load_route
from services import cli
from services.supervisor.cli import plan_lines
from services.supervisor.deployment import load_deployment
from services.supervisor.local import REPO
from services.tools.fleet_cli import MAX_ROBOTS, FleetParams, render, route_for, write_fleet


@pytest.mark.parametrize("n", [1, 4, 8])
def test_generated_fleet_validates_with_one_root_and_route_per_robot(tmp_path, n) -> None:
    params = FleetParams(robots=n, workdir=str(REPO))
    dep = load_deployment(write_fleet(params, tmp_path))
    robots = params.robot_names()
    assert len(dep.routers) == 1 and dep.root == "rsl/base"
    assert len(dep.services) == 3 * n
    roots, routes = {}, {}
    for robot in robots:
        specs = {s.kind: s for s in dep.services.values() if s.name.startswith(f"{robot}-")}
        assert set(specs) == {"localiser", "probe", "odometry"}
        for spec in specs.values():
            assert dep.client_bus(None, spec.name)["root"] == keys.root_for(robot)
        probe, odom = specs["probe"].config["sim"], specs["odometry"].config["sim"]
        assert probe["route"] == odom["route"], "probe and odometry must drive the same route"
        assert probe["seed"] == odom["seed"] == specs["localiser"].config["seed"]
        roots[robot] = keys.root_for(robot)
        routes[robot] = tuple(map(tuple, odom["route"]["waypoints"]))
        assert specs["probe"].after == (f"{robot}-localiser",)
        assert specs["odometry"].after == (f"{robot}-probe",)
    assert len(set(roots.values())) == n and dep.root not in roots.values()
    assert len(set(routes.values())) == n
    assert set(dep.roots) == {dep.root, *roots.values()}
    # --dry-run's plan shows every service's own root.
    text = "\n".join(plan_lines(dep, [None], tmp_path / "RUN"))
    assert all(f"root: {keys.root_for(r)}" in text for r in robots)


def test_every_route_is_distinct_and_in_free_space() -> None:
    grid = MaterialMap.load(REPO / "maps" / "hotel")
    rooms = set()
    for k in range(1, MAX_ROBOTS + 1):
        route = route_for(k)
        rooms.add(tuple(route["waypoints"][2]))
        truth = load_route(RouteParams(waypoints=tuple(map(tuple, route["waypoints"])),
                                       speed_m_s=route["speed_m_s"]))  # fmt: skip
        free = grid.is_free_at(truth.poses[:, :2])
        assert free.all(), f"robot {k}: {np.count_nonzero(~free)} route samples not in free space"
        assert truth.duration > 60.0, f"robot {k}: route only {truth.duration:.0f} s"
    assert len(rooms) == MAX_ROBOTS


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"robots": 0}, r"robots: 0 is not in 1\.\.16"),
        ({"robots": 17}, r"robots: 17 is not in 1\.\.16"),
        ({"robots": -3}, r"robots: -3"),
        ({"robots": 2.5}, r"robots: expected a whole number, got 2\.5"),
        ({"robots": 2, "prefix": "a/b"}, r"prefix: 'a/b' is not a valid key chunk"),
        ({"robots": 2, "base": "robot2"}, r"base: 'robot2' is also a robot's name"),
        ({"robots": 2, "particles": 0}, r"particles: must be >= 1, got 0"),
        ({"robots": 2, "speed": 0.0}, r"speed: must be finite and > 0"),
        ({"robots": 2, "listen": "127.0.0.1:7447"}, r"listen: expected an endpoint"),
    ],
)
def test_bad_arguments_name_the_field(kwargs, match) -> None:
    with pytest.raises(ConfigError, match=match):
        FleetParams(**kwargs)


def test_cli_writes_the_file_and_refuses_a_bad_n(tmp_path, capsys) -> None:
    assert cli.main(["fleet", "generate", "3", str(tmp_path), "--particles", "500",
                     "--listen", "tcp/127.0.0.1:7555"]) == 0  # fmt: skip
    data = yaml.safe_load((tmp_path / "fleet.yaml").read_text())
    assert data["router"]["listen"] == ["tcp/127.0.0.1:7555"]
    assert data["services"]["robot3-localiser"]["config"]["filter"] == {"threads": 1, "particles": 500}
    assert "--particles 500" in (tmp_path / "fleet.yaml").read_text().splitlines()[2]
    assert cli.main(["fleet", "generate", "0", str(tmp_path / "x")]) == 2
    assert "robots: 0 is not in 1..16" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_shipped_fleet_is_the_generators_output_for_four_robots() -> None:
    shipped = (REPO / "deploy" / "fleet.yaml").read_text()
    assert shipped == render(FleetParams(robots=4)), (
        "deploy/fleet.yaml differs from the generator: raspectloc fleet generate 4 deploy"
    )
    dep = load_deployment(REPO / "deploy" / "fleet.yaml")
    assert len({dep.client_bus(None, s)["root"] for s in dep.services}) == 4


def test_a_service_robot_must_be_one_chunk(tmp_path) -> None:
    data = yaml.safe_load(render(FleetParams(robots=1, workdir=str(REPO))))
    data["services"]["robot1-probe"]["robot"] = "a/b"
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError, match=r"services\.robot1-probe\.robot: .*'a/b'"):
        load_deployment(path)
