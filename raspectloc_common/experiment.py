"""Offline localisation runs: a simulated scenario (or a recording) through the filter, scored
against the truth.

This is the fast, deterministic path for tests and benchmarks (``raspectloc localise``). The
filter is fed exactly as the localiser service feeds it: odometry samples up to each scan's
last reading, the lidar scans up to it, then the scan. Scans the filter's update gate would
skip are not synthesised unless the filter accumulates readings (scan i's noise depends only
on (seed, i), so skipping them changes nothing); of the lidar scans only the one an update
uses is synthesised (the engine would drop the others, see ``mcl.lidar``). The time spent
synthesising is counted apart from the filter's own time.

Random streams (all from ``SeedSequence(seed, spawn_key=...)``): the scenario uses keys 0-2,
the initial-pose offset key 3, the filter key 4.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from raspectloc_common import __version__
from raspectloc_common.config import from_mapping, to_mapping
from raspectloc_common.errors import ConfigError, TrajectoryError
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl.filter import MaterialMcl, Scan
from raspectloc_common.mcl.lidar import LidarSweep
from raspectloc_common.mcl.params import FilterParams
from raspectloc_common.metrics import ate, rpe
from raspectloc_common.sim.presets import SimPreset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.spectra import PreprocessingParams, Preprocessor
from raspectloc_common.trajectory import Trajectory

if TYPE_CHECKING:
    from raspectloc_common.recording import DecodedMessage, SkippedMessages

_INIT_STREAM, _FILTER_STREAM = 3, 4
_MOTION_KEYS = ("alpha1", "alpha2", "alpha3", "alpha4")


@dataclass(frozen=True)
class InitialPose:
    """How the filter starts: ``sigma`` (3,) [m, m, rad] around an offset truth, or global."""

    sigma: tuple[float, float, float] | None = (2.0, 2.0, 2.0)
    """None: global localisation (uniform over free space)."""


@dataclass(frozen=True)
class RunResult:
    """An offline run: the estimate at every filter update and the JSON-ready report."""

    estimate: Trajectory
    report: dict[str, Any]
    errors: np.ndarray
    """Unaligned position error [m] at each update (against the interpolated truth)."""


def filter_params_for(preset: SimPreset, **overrides: Any) -> FilterParams:
    """FilterParams from the preset's ``filter`` section, its probe range, then ``overrides``.

    The preset section may give alpha1..alpha4 flat (they go to ``motion``). Unless the section
    or ``overrides`` set them: ``probe_mount`` is the preset's nominal probe mount (what the
    robot's description says), ``lidar_mount`` and ``lidar_max_range`` the preset's lidar's (a
    lidar's mount is known exactly), and ``accumulate_readings`` is on for a rotating probe
    (its readings trickle in between updates) and off for sweeps (AMCL's gating).
    """
    section = dict(preset.filter)
    motion = {k: section.pop(k) for k in _MOTION_KEYS if k in section}
    base = from_mapping(FilterParams, section, f"preset {preset.name}: filter")
    if motion:
        base = replace(
            base, motion=from_mapping(type(base.motion), motion, f"preset {preset.name}: filter")
        )
    derived: dict[str, Any] = {
        "max_range": preset.probe.max_range_m,
        "probe_mount": tuple(preset.mount.nominal),
        "lidar_mount": tuple(preset.lidar.mount),
        "lidar_max_range": preset.lidar.max_range_m,
        "accumulate_readings": preset.scan.mode == "rotating",
    }
    base = replace(
        base, **{k: v for k, v in derived.items() if k == "max_range" or k not in section}
    )
    known = {f.name for f in fields(FilterParams)}
    for key in overrides:
        if key not in known:
            raise ConfigError(f"filter override: unknown key {key!r}")
    try:
        return replace(base, **overrides)
    except ValueError as err:
        raise ConfigError(f"filter: {err}") from err


def run_scenario(
    scenario: Scenario,
    params: FilterParams,
    preprocessing: PreprocessingParams,
    init: InitialPose,
    progress: Callable[[int, int], None] | None = None,
    scenario_build_s: float = 0.0,
) -> RunResult:
    """Run the filter over ``scenario`` and score it; ``progress(done, total)`` per scan.

    ``scenario_build_s``: the caller's time to build the scenario, added to the simulation time.
    """
    seed = scenario.seed
    t0 = time.perf_counter()
    preprocessor = Preprocessor(preprocessing, scenario.map.axis)
    mcl = MaterialMcl(
        scenario.map,
        params,
        preprocessor,
        np.random.SeedSequence(seed, spawn_key=(_FILTER_STREAM,)),
    )
    setup_s = time.perf_counter() - t0
    truth = scenario.truth
    if init.sigma is None:
        mcl.initialise_global()
        start = None
    else:
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_INIT_STREAM,)))
        start = truth.poses[0] + rng.standard_normal(3) * np.asarray(init.sigma)
        mcl.initialise_gaussian(start, np.asarray(init.sigma))
    odom = scenario.odometry
    schedule = scenario.schedule
    stamps, poses, stds, covs, ess = [], [], [], [], []
    sim_s = filter_s = 0.0
    fed = 0
    lidar = _LidarFeed(scenario, mcl)
    total = len(schedule)
    for i in range(total):
        # The readings carry the probe's clock, which may run ahead of the odometry's.
        t_end = float(scenario.probe_stamps(i).max())
        upto = min(int(np.searchsorted(odom.stamps, t_end, side="right")) + 1, len(odom))
        if upto > fed:
            mcl.add_odometry(odom.stamps[fed:upto], odom.poses[fed:upto])
            fed = upto
        if progress is not None:
            progress(i + 1, total)
        update = mcl.needs_update(t_end)
        if not update and not params.accumulate_readings:
            mcl.skip_gated_scan()
            continue
        t1 = time.perf_counter()
        if update:
            lidar.feed_upto(t_end)
        readings = scenario.scan(i)
        t2 = time.perf_counter()
        result = mcl.process_scan(
            Scan(
                readings.stamps,
                readings.bearings,
                readings.ranges,
                readings.spectra,
                readings.has_spectrum,
                valid=None if readings.saturated is None else ~readings.saturated,
            )
        )
        t3 = time.perf_counter()
        sim_s += t2 - t1
        filter_s += t3 - t2
        if result is not None:
            stamps.append(result.stamp)
            poses.append(result.estimate.pose)
            stds.append(result.estimate.position_std)
            covs.append(result.estimate.covariance[:2, :2])
            ess.append(result.ess / result.particles)
    if not stamps:
        raise TrajectoryError(f"{truth.name}: the robot never moved enough for a filter update")
    estimate = Trajectory(np.array(stamps), np.array(poses), f"estimate({truth.name})")
    errors = np.hypot(*(estimate.poses[:, :2] - truth.interpolate(estimate.stamps).poses[:, :2]).T)
    scenario_report = scenario.report()
    report = {
        "software": {"raspectloc": __version__},
        "seed": seed,
        "truth": {"name": truth.name, "poses": len(truth), "duration_s": truth.duration,
                  "path_length_m": truth.path_length()},
        "map": str(scenario.map.source) if scenario.map.source else None,
        # The full resolved preset, with the world it ran in (a run input, not a preset field).
        "preset": {**scenario.preset.report(), "world": scenario_report["world"]},
        "scenario": scenario_report,
        "filter": to_mapping(params),
        "preprocessing": to_mapping(preprocessing),
        "init": {"mode": "global" if init.sigma is None else "gaussian",
                 "sigma": None if init.sigma is None else list(init.sigma),
                 "start": None if start is None else start.tolist()},
        "metrics": _metrics(truth, estimate),
        "updates": int(mcl.counters["updates"]),
        "final_error_m": float(errors[-1]),
        "consistency": consistency(
            estimate.poses[:, :2] - truth.interpolate(estimate.stamps).poses[:, :2],
            np.array(covs), np.array(ess),
        ),
        "counters": {**mcl.counters, "lidar_scans_synthesised": lidar.synthesised},
        "timing": {
            "filter_wall_s": filter_s,
            "filter_setup_s": setup_s,
            "simulation_wall_s": sim_s + scenario_build_s,
            "real_time_s": truth.duration,
            "real_time_factor": truth.duration / filter_s if filter_s > 0 else None,
            "filter_breakdown_s": dict(mcl.timing),
            "panorama_cells": mcl.cache.cells_filled,
            "panorama_bytes": mcl.cache.nbytes,
        },
    }  # fmt: skip
    return RunResult(estimate, report, errors)


def consistency(errors_xy: np.ndarray, covariances: np.ndarray, ess_ratio: np.ndarray) -> dict:
    """Filter consistency over the updates of a run.

    errors_xy (K, 2) [m]: estimate - truth; covariances (K, 2, 2) [m^2]: the estimate's x-y
    covariance; ess_ratio (K,): effective sample size / particles before resampling. The 2-D
    NEES e^T C^-1 e of a consistent filter averages 2 (chi-square with 2 degrees of freedom);
    far above, the filter is over-confident, far below, under-confident. ``*_converged`` leave
    out the first tenth of the updates (the convergence from the coarse start).
    """
    k = errors_xy.shape[0]
    if k == 0:
        return {"updates": 0}
    nees = np.array([float(e @ np.linalg.solve(c + 1e-12 * np.eye(2), e))
                     for e, c in zip(errors_xy, covariances, strict=True)])  # fmt: skip
    tail = nees[k // 10:]
    return {
        "updates": k,
        "nees_2d_mean": float(np.mean(nees)),
        "nees_2d_median": float(np.median(nees)),
        "nees_2d_mean_converged": float(np.mean(tail)),
        "nees_2d_median_converged": float(np.median(tail)),
        "ess_ratio_median": float(np.median(ess_ratio)),
        "ess_below_half_fraction": float(np.mean(ess_ratio < 0.5)),
    }


class _LidarFeed:
    """The scenario's lidar scans to the engine, in time order: at an update, the newest scan
    at or before its stamp is synthesised and added (the engine would use no other)."""

    def __init__(self, scenario: Scenario, mcl: MaterialMcl) -> None:
        self.scenario = scenario
        self.mcl = mcl
        self.stamps = scenario.lidar_stamps if mcl.lidar_range_model is not None else np.empty(0)
        self.next = 0
        self.synthesised = 0

    def feed_upto(self, t_end: float) -> None:
        upto = int(np.searchsorted(self.stamps, t_end, side="right"))
        if upto <= self.next:
            return
        self.next = upto
        scan = self.scenario.lidar_scan(upto - 1)
        self.synthesised += 1
        lidar = self.scenario.preset.lidar
        self.mcl.add_lidar(
            LidarSweep(scan.stamp, scan.angles, scan.ranges, lidar.range_min_m, lidar.max_range_m)
        )


def _metrics(truth: Trajectory, estimate: Trajectory) -> dict[str, Any]:
    # The truth is known continuously here, so it is interpolated at the estimate's stamps
    # rather than associated by nearest stamp (which would drop or shift pairs).
    truth = truth.interpolate(estimate.stamps)
    out: dict[str, Any] = {"ate": ate(truth, estimate).to_dict()}
    try:
        out["ate_aligned"] = ate(truth, estimate, align=True).to_dict()
    except (ValueError, TrajectoryError) as err:
        out["ate_aligned"] = None
        out["ate_aligned_note"] = str(err)
    try:
        out["rpe"] = rpe(truth, estimate, delta=1.0, unit="m").to_dict()
    except (ValueError, TrajectoryError) as err:  # e.g. a run shorter than the 1 m step
        out["rpe"] = None
        out["rpe_note"] = str(err)
    return out


def run_recording(
    path: str | Path,
    grid_map: MaterialMap,
    params: FilterParams,
    preprocessing: PreprocessingParams,
    init: InitialPose,
    seed: int = 0,
    start_pose: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RunResult:
    """Run the filter over a recording's ``odom``, ``probe/scan`` and ``lidar/scan`` messages.

    ``path``: an MCAP recording, or a rosbag2 bag folder (``rosbag2.read_rosbag2``: topics by
    type, the lidar with ``params.lidar_mount``), read into the same message stream.
    Scored against the recording's ``sim/truth`` when it has one. The filter starts from
    ``start_pose`` (3,) with ``init.sigma``, else from the truth's first pose plus a seeded
    offset (as ``run_scenario``), else globally. Scans are fed like the localiser service
    feeds them: odometry up to each scan's last reading plus one sample, then the scan.
    """
    from raspectloc_common import keys
    from raspectloc_common.recording import SkippedMessages

    odom_t, odom_p, truth_t, truth_p, scans, lidar = [], [], [], [], [], []
    topics = (keys.ODOM, keys.PROBE_SCAN, keys.SIM_TRUTH, keys.LIDAR_SCAN)
    skipped = SkippedMessages(max_listed=100)
    for item in recorded_messages(path, topics, params.lidar_mount, skipped):
        msg = item.message
        if item.topic == keys.ODOM:
            odom_t.append(msg.header.stamp_ns / 1e9)
            odom_p.append((msg.pose.x, msg.pose.y, msg.pose.yaw))
        elif item.topic == keys.SIM_TRUTH:
            truth_t.append(msg.header.stamp_ns / 1e9)
            truth_p.append((msg.pose.x, msg.pose.y, msg.pose.yaw))
        elif item.topic == keys.LIDAR_SCAN:
            lidar.append(msg)
        else:
            scans.append(msg)
    if len(odom_t) < 2 or not scans:
        raise TrajectoryError(
            f"{path}: needs odom and probe/scan messages (got {len(odom_t)} odometry, {len(scans)} scans)"
        )
    odom = _increasing(np.array(odom_t), np.array(odom_p), f"{path}: odom")
    truth = (
        _increasing(np.array(truth_t), np.array(truth_p), f"{path}: sim/truth")
        if len(truth_t) > 1
        else None
    )
    preprocessor = Preprocessor(preprocessing, grid_map.axis)
    mcl = MaterialMcl(
        grid_map, params, preprocessor, np.random.SeedSequence(seed, spawn_key=(_FILTER_STREAM,))
    )
    start = _recording_start(mcl, init, seed, start_pose, truth)
    stamps, poses, filter_s, fed = [], [], 0.0, 0
    scans.sort(key=lambda s: int(s.stamps_ns.max()))
    lidar.sort(key=lambda s: s.header.stamp_ns)
    lidar_next = 0
    for i, msg in enumerate(scans):
        stamps_s = msg.stamps_ns / 1e9
        while lidar_next < len(lidar) and lidar[lidar_next].header.stamp_ns <= msg.stamps_ns.max():
            sweep = lidar[lidar_next]
            mcl.add_lidar(LidarSweep(sweep.header.stamp_ns / 1e9, sweep.angles, sweep.ranges,
                                     sweep.range_min, sweep.range_max))  # fmt: skip
            lidar_next += 1
        upto = min(int(np.searchsorted(odom.stamps, stamps_s.max(), side="right")) + 1, len(odom))
        if upto > fed:
            mcl.add_odometry(odom.stamps[fed:upto], odom.poses[fed:upto])
            fed = upto
        t0 = time.perf_counter()
        result = mcl.process_scan(
            Scan(stamps_s, msg.bearings, msg.ranges, msg.spectra, msg.has_spectrum,
                 laser_on=msg.laser_power_mw > 0)
        )  # fmt: skip
        filter_s += time.perf_counter() - t0
        if result is not None:
            stamps.append(result.stamp)
            poses.append(result.estimate.pose)
        if progress is not None:
            progress(i + 1, len(scans))
    if not stamps:
        raise TrajectoryError(
            f"{path}: no filter update (the robot never moved enough, or odometry never covered a scan)"
        )
    estimate = Trajectory(np.array(stamps), np.array(poses), f"estimate({Path(path).name})")
    report: dict[str, Any] = {
        "software": {"raspectloc": __version__}, "seed": seed, "recording": str(path),
        "map": str(grid_map.source) if grid_map.source else None,
        "filter": to_mapping(params), "preprocessing": to_mapping(preprocessing),
        "init": {"mode": "global" if start is None else "gaussian",
                 "sigma": None if init.sigma is None else list(init.sigma),
                 "start": None if start is None else start.tolist()},
        "scans": len(scans), "updates": int(mcl.counters["updates"]), "counters": dict(mcl.counters),
        "skipped_messages": {"undecodable": skipped.total, "by_topic": skipped.by_topic()},
        "timing": {"filter_wall_s": filter_s, "real_time_s": float(odom.stamps[-1] - odom.stamps[0]),
                   "filter_breakdown_s": dict(mcl.timing)},
    }  # fmt: skip
    errors = np.full(len(estimate), np.nan)
    if truth is not None:
        inside = (estimate.stamps >= truth.stamps[0]) & (estimate.stamps <= truth.stamps[-1])
        scored = estimate.subset(np.flatnonzero(inside))
        if len(scored):
            errors[inside] = np.hypot(
                *(scored.poses[:, :2] - truth.interpolate(scored.stamps).poses[:, :2]).T
            )
            report["metrics"] = _metrics(truth, scored)
            report["final_error_m"] = float(errors[inside][-1])
    return RunResult(estimate, report, errors)


def recorded_messages(
    path: str | Path,
    topics: tuple[str, ...],
    lidar_mount: tuple[float, float, float],
    skipped: SkippedMessages | None = None,
) -> Iterator[DecodedMessage]:
    """The decoded ``topics`` of an MCAP recording, or of a rosbag2 bag (any folder is taken
    for one, so a folder that is not a bag says so rather than "cannot open"). An MCAP
    message that does not decode is skipped and counted in ``skipped``
    (``recording.iter_messages``); a bag counts its own skips."""
    if Path(path).is_dir():
        from raspectloc_common.rosbag2 import read_rosbag2

        return read_rosbag2(path, topics, lidar_mount=lidar_mount)
    from raspectloc_common.recording import iter_messages

    return iter_messages(path, keys=topics, skipped=skipped)


def _increasing(stamps: np.ndarray, poses: np.ndarray, what: str) -> Trajectory:
    """Drop repeated or out-of-order samples (a replayed or restarted source may repeat)."""
    keep = np.ones(stamps.size, dtype=bool)
    keep[1:] = stamps[1:] > np.maximum.accumulate(stamps)[:-1]
    if keep.sum() < 2:
        raise TrajectoryError(f"{what}: fewer than 2 increasing stamps")
    return Trajectory(stamps[keep], poses[keep], what)


def _recording_start(
    mcl: MaterialMcl, init: InitialPose, seed: int, start_pose, truth
) -> np.ndarray | None:
    if init.sigma is None:
        mcl.initialise_global()
        return None
    sigma = np.asarray(init.sigma)
    if start_pose is not None:
        start = np.asarray(start_pose, dtype=np.float64)
    elif truth is not None:
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_INIT_STREAM,)))
        start = truth.poses[0] + rng.standard_normal(3) * sigma
    else:
        raise TrajectoryError(
            "the recording has no sim/truth: give --init-pose X Y YAW, or --init global"
        )
    mcl.initialise_gaussian(start, sigma)
    return start
