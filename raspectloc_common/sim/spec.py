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
    """Material map folder (relative to the working directory): what the filter believes."""
    world: str = ""
    """World folder the simulator casts rays in (raspectloc world ...); empty: the map itself."""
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
        world = MaterialMap.load(self.world) if self.world else None
        truth = load_route(self.route)
        check_truth(truth, grid_map, self.route.tum or "route.waypoints")
        if world is not None:
            check_world(world, grid_map, self.world)
        return Scenario.build(
            grid_map, truth, load_preset(self.preset), self.seed, self.with_ranges, world
        )


def check_world(world: MaterialMap, grid_map: MaterialMap, source: str) -> None:
    """A world must share the map's spectral axis and overlap its extent (MapError otherwise)."""
    from raspectloc_common.errors import MapError

    if not world.axis.same_as(grid_map.axis):
        raise MapError(
            f"{source}: the world's spectral axis ({world.axis.n} points, {world.axis.min:g}-"
            f"{world.axis.max:g} cm^-1) differs from the map's ({grid_map.axis.n} points, "
            f"{grid_map.axis.min:g}-{grid_map.axis.max:g}): make the world from this map"
        )
    wx0, wy0 = world.origin[:2]
    wx1, wy1 = wx0 + world.width * world.resolution, wy0 + world.height * world.resolution
    mx0, my0 = grid_map.origin[:2]
    mx1, my1 = mx0 + grid_map.width * grid_map.resolution, my0 + grid_map.height * grid_map.resolution
    overlap = max(0.0, min(wx1, mx1) - max(wx0, mx0)) * max(0.0, min(wy1, my1) - max(wy0, my0))
    if overlap < 0.5 * (mx1 - mx0) * (my1 - my0):
        raise MapError(
            f"{source}: the world covers x {wx0:g}..{wx1:g}, y {wy0:g}..{wy1:g} m, which overlaps "
            f"less than half of the map's x {mx0:g}..{mx1:g}, y {my0:g}..{my1:g} m: wrong frame?"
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
