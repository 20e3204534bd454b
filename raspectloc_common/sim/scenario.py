"""A simulated run: noisy odometry, a scan schedule and lazily synthesised probe scans.

Randomness. Every random stream derives from the run's seed through ``numpy.random.
SeedSequence(seed, spawn_key=(stream, ...))``: stream 0 the odometry, stream 1 the clutter,
stream 2 the probe with one child per scan (``spawn_key=(2, i)``). Scan i is therefore the
same whether it is generated alone, in any order, or among all scans; the localiser can ask
only for the scans it uses (those at filter updates) and get the results of a full run.

Kidnapped robot (``Scenario.build_kidnapped``). The truth is two route segments end to end: the
robot drives the first, is carried to the start of the second (a teleport ``KIDNAP_GAP_S``
after the first ends) and drives on. The wheels feel only the driving, so the odometry of
each segment is simulated on its own (the second from stream ``(0, 1)``) and the second is
chained onto the end of the first: the truth jumps, the odometry does not.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from raspectloc_common.geometry import compose, interpolate_poses, relative, wrap_angle
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.sim.clutter import ClutterObstacle, place_clutter
from raspectloc_common.sim.odometry import simulate_odometry
from raspectloc_common.sim.presets import ScanParams, SimPreset
from raspectloc_common.sim.probe import ProbeReadings, ProbeSimulator
from raspectloc_common.trajectory import Trajectory

__all__ = ["KIDNAP_GAP_S", "Scenario", "ScanSchedule", "build_schedule"]

_ODOMETRY, _CLUTTER, _PROBE = 0, 1, 2
_EPS = 1e-9
KIDNAP_GAP_S = 1e-6
"""Time between the last pose before a kidnap and the first after it [s]. A reading stamped
inside the gap would see a pose between the two places; at 1 us that needs a reading rate near
1 MHz to be likely (sweeps carry the scan stamp, on a 5 Hz grid in the presets)."""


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
    (Trajectory, odometry frame), schedule (ScanSchedule), kidnap_stamps (tuple of the first
    truth stamp after each teleport [s]; empty unless built by ``build_kidnapped``).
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
        kidnap_stamps: tuple[float, ...] = (),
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
        self.kidnap_stamps = tuple(float(t) for t in kidnap_stamps)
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

    @classmethod
    def build_kidnapped(
        cls,
        material_map: MaterialMap,
        before: Trajectory,
        after: Trajectory,
        preset: SimPreset,
        seed: int,
        with_ranges: bool = False,
    ) -> Scenario:
        """A kidnapped robot: drives ``before``, is teleported, drives ``after`` (module doc).

        before, after : Trajectory, >= 2 poses each, map frame. ``after`` is retimed to start
        ``KIDNAP_GAP_S`` after ``before`` ends (its own durations are kept). The truth is the
        concatenation; the odometry integrates each segment's motion only, so it has no jump.
        ``kidnap_stamps`` holds the first stamp after the teleport.
        """
        if len(before) < 2 or len(after) < 2:
            raise ValueError(
                f"before and after must have at least 2 poses each, got {len(before)} and {len(after)}"
            )
        t_jump = float(before.stamps[-1]) + KIDNAP_GAP_S
        after = Trajectory(after.stamps - after.stamps[0] + t_jump, after.poses, after.name)
        truth = Trajectory(
            np.concatenate([before.stamps, after.stamps]),
            np.concatenate([before.poses, after.poses]),
            f"kidnap({before.name} -> {after.name})",
        )
        base = cls.build(material_map, truth, preset, seed, with_ranges)
        seed = base.seed
        odo_a = simulate_odometry(before, preset.odometry, _rng(seed, _ODOMETRY))
        odo_b = simulate_odometry(after, preset.odometry, _rng(seed, _ODOMETRY, 1))
        # The second segment's motion, expressed from where the first left the odometry.
        chained = compose(odo_a.poses[-1], relative(odo_b.poses[0], odo_b.poses))
        odometry = Trajectory(
            np.concatenate([odo_a.stamps, odo_b.stamps]),
            np.concatenate([odo_a.poses, chained]),
            f"odometry({truth.name})",
        )
        return cls(
            preset, seed, base.with_ranges, truth, material_map, base.world_map, base.clutter,
            odometry, base.schedule, (t_jump,),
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
            "kidnap_stamps": list(self.kidnap_stamps),
        }


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))
