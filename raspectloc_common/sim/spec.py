"""A simulated run named by its inputs, and the check that a truth fits a map.

The offline runner, the odometry sim and the probe sim each build their ``Scenario`` from the
same five values (map, route, preset, seed, ranges); the same values give the same scenario
everywhere, which is what makes the distributed run equal the offline one. Importing this
module costs only numpy: the map and simulation modules load in ``build``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from raspectloc_common.errors import TrajectoryError
from raspectloc_common.sim.route import RouteParams

if TYPE_CHECKING:
    from raspectloc_common.material_map import MaterialMap
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.trajectory import Trajectory


@dataclass(frozen=True)
class ScenarioSpec:
    """What a simulated run is made of (the same values in every service that simulates it)."""

    map: str = "maps/hotel"
    """Material map folder (relative to the working directory)."""
    route: RouteParams | None = None
    """The truth route (required): ``tum: FILE`` or ``waypoints`` with ``speed_m_s``."""
    preset: str = "paper"
    """Simulation preset: a built-in name or a YAML file."""
    seed: int = 0
    """Seed of every random stream (the offline path's seed)."""
    with_ranges: bool = False
    """Readings carry simulated ranges."""

    def __post_init__(self) -> None:
        if self.route is None:
            raise ValueError("route: required (tum: FILE, or waypoints: [[x, y], ...])")
        if isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")

    def build(self) -> Scenario:
        """Load the map, route and preset, check the route fits the map, build the scenario."""
        from raspectloc_common.material_map import MaterialMap
        from raspectloc_common.sim.presets import load_preset
        from raspectloc_common.sim.route import load_route
        from raspectloc_common.sim.scenario import Scenario

        assert self.route is not None  # checked in __post_init__
        grid_map = MaterialMap.load(self.map)
        truth = load_route(self.route)
        check_truth(truth, grid_map, self.route.tum or "route.waypoints")
        return Scenario.build(
            grid_map, truth, load_preset(self.preset), self.seed, self.with_ranges
        )


def check_truth(truth: Trajectory, grid_map: MaterialMap, source: str) -> None:
    """A truth the map cannot hold is an error naming the file and the first bad pose."""
    if len(truth) < 2:
        raise TrajectoryError(f"{source}: needs at least 2 poses, got {len(truth)}")
    cells = grid_map.world_to_cell(truth.poses[:, :2])
    inside = grid_map.in_bounds(cells)
    if not inside.all():
        i = int(np.argmin(inside))
        raise TrajectoryError(
            f"{source}: pose {i} (t={truth.stamps[i]:.3f}, x={truth.poses[i, 0]:.3f}, "
            f"y={truth.poses[i, 1]:.3f}) lies outside the map"
        )
    free = grid_map.is_free_at(truth.poses[:, :2])
    if free.mean() < 0.95:
        raise TrajectoryError(
            f"{source}: only {100 * free.mean():.1f} % of poses lie in free cells of the map "
            "(expected at least 95 %): is it the right map or frame?"
        )
