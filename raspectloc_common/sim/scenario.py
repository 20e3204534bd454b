"""A simulated run: noisy odometry, a scan schedule and lazily synthesised probe scans.

World and map. ``map`` is what the filter believes; ``world_map`` is what the probe and the
lidar cast rays in: the ``world`` given to ``build`` (a world folder: a Gazebo import, a
perturbed map) or, by default, the map itself (the self-consistent case), plus any clutter.

Randomness. Every random stream derives from the run's seed through ``numpy.random.
SeedSequence(seed, spawn_key=(stream, ...))``: stream 0 the odometry, stream 1 the clutter,
stream 2 the probe with one child per scan (``spawn_key=(2, i)``), stream 5 the instrument's
per-run calibration error, stream 6 the lidar with one child per lidar scan (streams 3 and 4
belong to the offline runner). Scan i is therefore the same whether it is generated alone, in
any order, or among all scans; the localiser can ask only for the scans it uses (those at
filter updates) and get the results of a full run.

Timing and mounting (``SimPreset``: ``scan.timing``, ``clock``, ``mount``). The schedule's
``stamps`` are the true acquisition times, at which the truth is interpolated; the readings
carry the probe's own clock (``probe_stamps``). Rays start at the truth pose composed with
the ACTUAL mount and run along the probe's motor angle plus the actual mount's yaw; the readings'
bearings are the motor angle plus the NOMINAL mount's yaw (what the robot's description says).

Kidnapped robot (``Scenario.build_kidnapped``). The truth is two route segments end to end: the
robot drives the first, is carried to the start of the second (a teleport ``KIDNAP_GAP_S``
after the first ends) and drives on. The wheels feel only the driving, so the odometry of
each segment is simulated on its own (the second from stream ``(0, 1)``) and the second is
chained onto the end of the first: the truth jumps, the odometry does not.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from raspectloc_common.errors import ConfigError
from raspectloc_common.geometry import compose, interpolate_poses, relative, wrap_angle
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.sim.clutter import ClutterObstacle, place_clutter
from raspectloc_common.sim.lidar import LidarReadings, LidarSimulator, lidar_stamps
from raspectloc_common.sim.odometry import simulate_odometry
from raspectloc_common.sim.presets import ProbeClockParams, ScanParams, SimPreset
from raspectloc_common.sim.probe import ProbePhysicsParams, ProbeReadings, ProbeSimulator
from raspectloc_common.trajectory import Trajectory

__all__ = ["KIDNAP_GAP_S", "Scenario", "ScanSchedule", "build_schedule", "probe_clock"]

_ODOMETRY, _CLUTTER, _PROBE, _INSTRUMENT, _LIDAR = 0, 1, 2, 5, 6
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


def build_schedule(
    scan: ScanParams, t0: float, t1: float, integration_time_s: float = 0.0
) -> ScanSchedule:
    """Scans whose readings all lie within [t0, t1] [s] (see ``ScanParams``).

    With physical timing each reading takes ``integration_time_s`` + ``scan.dead_time_s`` and is
    stamped at the middle of its integration; a sweep's readings follow one another from the
    scan's start, a rotating probe's sit at their bearing's slot.
    """
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 <= t1):
        raise ValueError(f"t0, t1 must be finite with t0 <= t1, got {t0!r}, {t1!r}")
    if not (math.isfinite(integration_time_s) and integration_time_s >= 0):
        raise ValueError(f"integration_time_s must be finite and >= 0, got {integration_time_s!r}")
    if scan.timing == "physical":
        return _physical_schedule(scan, t0, t1, integration_time_s)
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


def _physical_schedule(scan: ScanParams, t0: float, t1: float, integ: float) -> ScanSchedule:
    r = scan.bearings
    per = integ + scan.dead_time_s
    if scan.mode == "sweep":
        period = 1.0 / scan.rate_hz
        span = (r - 1) * per + integ  # first reading's start to the last one's end
        s = int(math.floor((t1 - t0 - span) / period + _EPS)) + 1 if t1 - t0 >= span else 0
        start = t0 + np.arange(s) * period
        stamps = start[:, None] + np.arange(r)[None, :] * per + integ / 2.0
        b = np.radians(np.linspace(scan.bearing_start_deg, scan.bearing_stop_deg, r))
        bearings = np.repeat(b[None, :], s, axis=0)
    else:
        dt = 1.0 / (r * scan.rotation_hz)
        s = int(math.floor(((t1 - t0 - integ) / dt + 1.0 + _EPS) / r)) if t1 - t0 >= integ else 0
        j = np.arange(s * r).reshape(s, r)
        stamps = t0 + j * dt + integ / 2.0
        bearings = np.radians(scan.bearing_start_deg) + (j % r) * (2.0 * math.pi / r)
    return ScanSchedule(stamps.reshape(s, r), wrap_angle(bearings).reshape(s, r))


def probe_clock(clock: ProbeClockParams, stamps: NDArray, t_start: float) -> NDArray:
    """True times ``stamps`` [s] as the probe's clock reads them (``ProbeClockParams``)."""
    if clock.offset_s == 0.0 and clock.drift_ppm == 0.0:
        return stamps
    return stamps + clock.offset_s + clock.drift_ppm * 1e-6 * (stamps - t_start)


class Scenario:
    """Everything a simulated localisation run needs; build with ``Scenario.build``.

    Attributes: preset, seed, with_ranges, truth (Trajectory), map (the localiser's map),
    world (the world given to ``build``, None when the world is the map), world_map (world or
    map, plus clutter: what the probe and lidar see), clutter (placed obstacles), odometry
    (Trajectory, odometry frame), schedule (ScanSchedule, true times), kidnap_stamps (tuple of
    the first truth stamp after each teleport [s]; empty unless built by ``build_kidnapped``),
    raw_spectra (name -> raw reference spectrum, for the instrument), lidar_stamps (L,) [s].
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
        world: MaterialMap | None = None,
        raw_spectra: Mapping[str, Any] | None = None,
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
        self.world = world
        self.raw_spectra = dict(raw_spectra or {})
        if preset.spectra == "instrument":
            try:
                self._probe = ProbeSimulator(
                    world_map, preset.probe, instrument=preset.instrument,
                    raw_spectra=self.raw_spectra, instrument_rng=_rng(seed, _INSTRUMENT),
                )  # fmt: skip
            except ValueError as err:
                raise ConfigError(
                    f"preset {preset.name}: instrument: {err} (the instrument's pixel axis, "
                    "instrument.wavelength_coeffs, must cover the world's library axis)"
                ) from err
        else:
            self._probe = ProbeSimulator(world_map, preset.probe)
        t0 = float(truth.stamps[0])
        self._t_start = t0
        self.lidar_stamps = lidar_stamps(preset.lidar, t0, float(truth.stamps[-1]))
        self._lidar = LidarSimulator(world_map, preset.lidar) if len(self.lidar_stamps) else None

    @property
    def instrument(self) -> Any:
        """The simulated instrument (None unless the preset's spectra come from one)."""
        return getattr(self._probe, "instrument", None)

    def _calibration_report(self) -> dict[str, float] | None:
        inst = self.instrument
        if inst is None:
            return None
        return {"offset_cm": float(inst.true_offset_cm), "stretch": float(inst.true_stretch)}

    def with_probe(self, probe: ProbePhysicsParams) -> Scenario:
        """This scenario with other probe physics (laser power, integration): same streams."""
        if probe == self.preset.probe:
            return self
        return Scenario(
            replace(self.preset, probe=probe), self.seed, self.with_ranges, self.truth,
            self.map, self.world_map, self.clutter, self.odometry, self.schedule,
            self.kidnap_stamps, self.world, self.raw_spectra,
        )  # fmt: skip

    @classmethod
    def build(
        cls,
        material_map: MaterialMap,
        truth: Trajectory,
        preset: SimPreset,
        seed: int,
        with_ranges: bool = False,
        world: MaterialMap | None = None,
    ) -> Scenario:
        """Simulate odometry, place clutter and plan the scans (probe scans come lazily).

        material_map : the localiser's map (not modified). truth : Trajectory, >= 2 poses.
        seed : int >= 0. with_ranges : whether readings carry ranges. world : what the probe
        casts rays in (None: the map itself). With ``spectra: instrument`` the raw reference
        spectra are read from the world's folder (or the map's) when it has them.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        if len(truth) < 2:
            raise ValueError(f"truth must have at least 2 poses, got {len(truth)}")
        seed = int(seed)
        odometry = simulate_odometry(truth, preset.odometry, _rng(seed, _ODOMETRY))
        seen = material_map if world is None else world
        placed = place_clutter(seen, truth.poses, preset.clutter, _rng(seed, _CLUTTER))
        schedule = build_schedule(
            preset.scan, float(truth.stamps[0]), float(truth.stamps[-1]),
            preset.probe.integration_time_s,
        )  # fmt: skip
        raw = {}
        if preset.spectra == "instrument" and seen.source is not None:
            from raspectloc_common.raw_spectra import read_raw_spectra

            raw = read_raw_spectra(seen.source)
        return cls(
            preset, seed, bool(with_ranges), truth, material_map, placed.world_map,
            placed.obstacles, odometry, schedule, world=world, raw_spectra=raw,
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
        world: MaterialMap | None = None,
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
        base = cls.build(material_map, truth, preset, seed, with_ranges, world)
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
            odometry, base.schedule, (t_jump,), world, base.raw_spectra,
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
        motor = self.schedule.bearings[i]
        mount = self.preset.mount
        if any(mount.actual):
            poses = compose(poses, np.asarray(mount.actual))
        reported = self.probe_stamps(i)
        readings = self._probe.read(
            poses, motor, _rng(self.seed, _PROBE, i), self.with_ranges, reported
        )
        if mount.nominal[2] != 0.0:
            # The ray followed the true mount; the robot reports bearings against the nominal one.
            readings = replace(readings, bearings=wrap_angle(motor + mount.nominal[2]))
        return readings

    def probe_stamps(self, i: int) -> NDArray[np.float64]:
        """Scan ``i``'s reading stamps in the probe's clock (what its readings carry) [s]."""
        return probe_clock(self.preset.clock, self.schedule.stamps[int(i)], self._t_start)

    def lidar_scan(self, i: int) -> LidarReadings:
        """Lidar scan ``i`` (0 <= i < len(lidar_stamps)), cast in the world; repeatable."""
        if self._lidar is None or not 0 <= int(i) < len(self.lidar_stamps):
            raise IndexError(f"lidar scan index {i} out of range 0..{len(self.lidar_stamps) - 1}")
        t = float(self.lidar_stamps[int(i)])
        pose = interpolate_poses(self.truth.stamps, self.truth.poses, np.array([t]))[0]
        return self._lidar.scan(pose, t, _rng(self.seed, _LIDAR, int(i)))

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
            "world": self._world_report(),
            "lidar_scans": len(self.lidar_stamps),
            "instrument_calibration_error": self._calibration_report(),
        }

    def _world_report(self) -> dict[str, Any]:
        src = None if self.world is None else self.world.source
        free = self.world_map.is_free_at(self.truth.poses[:, :2]) if len(self.truth) else []
        return {
            "source": str(src) if src is not None else None,
            "world_is_map": self.world is None,
            "raw_spectra": sorted(self.raw_spectra),
            "truth_free_fraction": float(np.mean(free)) if len(free) else None,
        }


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))
