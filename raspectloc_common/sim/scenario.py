"""A simulated run: noisy odometry, a scan schedule and lazily synthesised probe scans.

Randomness. Every random stream derives from the run's seed through ``numpy.random.
SeedSequence(seed, spawn_key=(stream, ...))``: stream 0 the odometry, stream 1 the clutter,
stream 2 the probe with one child per scan (``spawn_key=(2, i)``). Scan i is therefore the
same whether it is generated alone, in any order, or among all scans; the localiser can ask
only for the scans it uses (those at filter updates) and get the results of a full run.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from raspectloc_common.geometry import interpolate_poses, wrap_angle
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.sim.clutter import ClutterObstacle, place_clutter
from raspectloc_common.sim.odometry import simulate_odometry
from raspectloc_common.sim.presets import ScanParams, SimPreset
from raspectloc_common.sim.probe import ProbeReadings, ProbeSimulator
from raspectloc_common.trajectory import Trajectory

__all__ = ["Scenario", "ScanSchedule", "build_schedule"]

_ODOMETRY, _CLUTTER, _PROBE = 0, 1, 2
_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class ScanSchedule:
    """S scans of R readings: stamps (S, R) [s] and bearings (S, R) [rad, robot frame].

    ``scan_stamps`` (S,) is each scan's last reading stamp (when the scan is complete).
    """

    stamps: NDArray[np.float64]
    bearings: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    @property
    def scan_stamps(self) -> NDArray[np.float64]:
        return self.stamps[:, -1] if self.stamps.size else np.empty(0)


def build_schedule(scan: ScanParams, t0: float, t1: float) -> ScanSchedule:
    """Scans whose readings all lie within [t0, t1] [s] (see ``ScanParams``)."""
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 <= t1):
        raise ValueError(f"t0, t1 must be finite with t0 <= t1, got {t0!r}, {t1!r}")
    r = scan.bearings
    if scan.mode == "sweep":
        s = int(math.floor((t1 - t0) * scan.rate_hz + _EPS)) + 1
        scan_t = np.minimum(t0 + np.arange(s) / scan.rate_hz, t1)
        stamps = np.repeat(scan_t[:, None], r, axis=1)
        b = np.radians(np.linspace(scan.bearing_start_deg, scan.bearing_stop_deg, r))
        bearings = np.repeat(b[None, :], s, axis=0)
    else:
        dt = 1.0 / (r * scan.rotation_hz)
        s = int(math.floor(((t1 - t0) / dt + 1.0 + _EPS) / r))
        j = np.arange(s * r).reshape(s, r)
        stamps = np.minimum(t0 + j * dt, t1)
        bearings = np.radians(scan.bearing_start_deg) + (j % r) * (2.0 * math.pi / r)
    return ScanSchedule(stamps, wrap_angle(bearings))


class Scenario:
    """Everything a simulated localisation run needs; build with ``Scenario.build``.

    Attributes: preset, seed, with_ranges, truth (Trajectory), map (the localiser's map),
    world_map (map + clutter: what the probe sees), clutter (placed obstacles), odometry
    (Trajectory, odometry frame), schedule (ScanSchedule).
    """

    def __init__(
        self,
        preset: SimPreset,
        seed: int,
        with_ranges: bool,
        truth: Trajectory,
        material_map: MaterialMap,
        world_map: MaterialMap,
        clutter: tuple[ClutterObstacle, ...],
        odometry: Trajectory,
        schedule: ScanSchedule,
    ) -> None:
        self.preset = preset
        self.seed = seed
        self.with_ranges = with_ranges
        self.truth = truth
        self.map = material_map
        self.world_map = world_map
        self.clutter = clutter
        self.odometry = odometry
        self.schedule = schedule
        self._probe = ProbeSimulator(world_map, preset.probe)

    @classmethod
    def build(
        cls,
        material_map: MaterialMap,
        truth: Trajectory,
        preset: SimPreset,
        seed: int,
        with_ranges: bool = False,
    ) -> Scenario:
        """Simulate odometry, place clutter and plan the scans (probe scans come lazily).

        material_map : the localiser's map (not modified). truth : Trajectory, >= 2 poses.
        seed : int >= 0. with_ranges : whether readings carry ranges.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        if len(truth) < 2:
            raise ValueError(f"truth must have at least 2 poses, got {len(truth)}")
        seed = int(seed)
        odometry = simulate_odometry(truth, preset.odometry, _rng(seed, _ODOMETRY))
        placed = place_clutter(material_map, truth.poses, preset.clutter, _rng(seed, _CLUTTER))
        schedule = build_schedule(preset.scan, float(truth.stamps[0]), float(truth.stamps[-1]))
        return cls(
            preset, seed, bool(with_ranges), truth, material_map, placed.world_map,
            placed.obstacles, odometry, schedule,
        )  # fmt: skip

    def __len__(self) -> int:
        return len(self.schedule)

    def scan(self, i: int) -> ProbeReadings:
        """Synthesise scan ``i`` (0 <= i < len(self)); the same every time it is asked for."""
        if not 0 <= int(i) < len(self):
            raise IndexError(f"scan index {i} out of range 0..{len(self) - 1}")
        i = int(i)
        stamps = self.schedule.stamps[i]
        poses = interpolate_poses(self.truth.stamps, self.truth.poses, stamps)
        return self._probe.read(
            poses, self.schedule.bearings[i], _rng(self.seed, _PROBE, i), self.with_ranges, stamps
        )

    def scans(self) -> Iterator[ProbeReadings]:
        """All scans in order."""
        return (self.scan(i) for i in range(len(self)))

    def report(self) -> dict[str, Any]:
        """Plain-data summary: the preset's report plus what this run did."""
        return {
            "preset": self.preset.report(),
            "seed": self.seed,
            "with_ranges": self.with_ranges,
            "scans": len(self),
            "readings_per_scan": int(self.schedule.stamps.shape[1]),
            "clutter_obstacles_placed": len(self.clutter),
            "odometry_poses": len(self.odometry),
        }


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))
