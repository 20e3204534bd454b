"""What a recorded run achieved: the estimate against the truth, convergence, scans, latency.

Reads a recording (``recording.iter_messages``) of a simulated deployment: ``loc/pose`` (the
estimates), ``sim/truth`` (the true poses), ``probe/scan`` and ``loc/diagnostics``. The
end-to-end latency is measured on the recorder's clock, a third process: from the arrival of a
scan to the arrival of the pose stamped with that scan's stamp.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from raspectloc_common import keys
from raspectloc_common.errors import TrajectoryError
from raspectloc_common.metrics import ate, rpe
from raspectloc_common.recording import iter_messages
from raspectloc_common.trajectory import Trajectory

CONVERGED_M = 0.5
"""An estimate within this of the truth, and staying so, counts as converged [m]."""


@dataclass(frozen=True)
class RunSummary:
    estimate: Trajectory
    truth: Trajectory
    errors: np.ndarray
    """Position error [m] of each estimate against the truth interpolated at its stamp."""
    converged_at_s: float | None
    """Sim time from the first estimate until the error stays under CONVERGED_M (None: never)."""
    distance_to_converge_m: float | None
    latency_s: np.ndarray
    """Scan arrival -> pose arrival on the recorder's clock [s], one per estimate."""
    diagnostics: dict[str, Any]
    """The localiser's last Diagnostics counters."""
    metrics: dict[str, Any]

    @property
    def final_error_m(self) -> float:
        return float(self.errors[-1])


def summarise(path: str | Path) -> RunSummary:
    """Summarise the recording at ``path`` (ValueError if it holds no estimate or no truth)."""
    wanted = (keys.LOC_POSE, keys.SIM_TRUTH, keys.PROBE_SCAN, keys.LOC_DIAGNOSTICS)
    poses, truth, scan_arrival, diagnostics = [], [], {}, {}
    update_arrival: dict[int, int] = {}
    for item in iter_messages(path, keys=wanted):
        msg = item.message
        if item.topic == keys.LOC_POSE:
            poses.append(
                (msg.header.stamp_ns, msg.pose.x, msg.pose.y, msg.pose.yaw, item.log_time_ns)
            )
            if msg.from_update:
                update_arrival.setdefault(msg.header.stamp_ns, item.log_time_ns)
        elif item.topic == keys.SIM_TRUTH:
            truth.append((msg.header.stamp_ns, msg.pose.x, msg.pose.y, msg.pose.yaw))
        elif item.topic == keys.PROBE_SCAN:
            scan_arrival.setdefault(msg.header.stamp_ns, item.log_time_ns)
        elif item.topic == keys.LOC_DIAGNOSTICS and msg.service.startswith("localiser"):
            diagnostics = dict(msg.counters)
    if not poses or len(truth) < 2:
        raise ValueError(
            f"{path}: needs loc/pose and sim/truth messages (got {len(poses)} poses, {len(truth)} truth)"
        )
    est = np.array(poses, dtype=np.float64)
    # A pose for a scan processed late is published after poses of later odometry stamps:
    # order by stamp, and of several poses for one stamp keep the last published.
    est = est[est.shape[0] - 1 - np.unique(est[::-1, 0], return_index=True)[1]]
    tru = np.unique(np.array(truth, dtype=np.float64), axis=0)
    truth_traj = Trajectory(tru[:, 0] * 1e-9, tru[:, 1:4], "truth")
    inside = (est[:, 0] * 1e-9 >= truth_traj.stamps[0]) & (
        est[:, 0] * 1e-9 <= truth_traj.stamps[-1]
    )
    est = est[inside]
    estimate = Trajectory(est[:, 0] * 1e-9, est[:, 1:4], "estimate")
    truth_at = truth_traj.interpolate(estimate.stamps)
    errors = np.hypot(*(estimate.poses[:, :2] - truth_at.poses[:, :2]).T)
    converged_at = distance = None
    bad = np.flatnonzero(errors >= CONVERGED_M)
    first_good = 0 if bad.size == 0 else int(bad[-1]) + 1
    if first_good < errors.size:
        converged_at = float(estimate.stamps[first_good] - estimate.stamps[0])
        travelled = truth_traj.between(truth_traj.stamps[0], estimate.stamps[first_good])
        distance = travelled.path_length() if len(travelled) > 1 else 0.0
    # Latency of the filter's updates only: a pose between updates (the odometry rate) may
    # carry the same stamp as a scan and go out before the scan is even received.
    latency = np.array(
        [
            (t - scan_arrival[s]) * 1e-9
            for s, t in sorted(update_arrival.items())
            if s in scan_arrival
        ]
    )
    metrics: dict[str, Any] = {"ate": ate(truth_at, estimate).to_dict()}
    try:
        metrics["rpe"] = rpe(truth_at, estimate, delta=1.0, unit="m").to_dict()
    except (ValueError, TrajectoryError):  # a run too short for the 1 m pairs
        metrics["rpe"] = None
    return RunSummary(
        estimate, truth_traj, errors, converged_at, distance, latency, diagnostics, metrics
    )


def format_summary(summary: RunSummary) -> str:
    """A short human-readable table."""
    ate_t = summary.metrics["ate"]["translation_m"]
    rpe_m = summary.metrics["rpe"]
    d = summary.diagnostics
    conv = (
        "never"
        if summary.converged_at_s is None
        else f"{summary.converged_at_s:.1f} s after the first update, {summary.distance_to_converge_m:.1f} m driven"
    )
    lat = summary.latency_s
    rows = [
        ("estimates", f"{len(summary.estimate)}"),
        ("ATE (unaligned)", f"rmse {ate_t['rmse']:.3f} m, mean {ate_t['mean']:.3f} m, max {ate_t['max']:.3f} m"),
        ("RPE per metre", "n/a" if rpe_m is None else
            f"{rpe_m['translation_m']['rmse']:.3f} m, {np.degrees(rpe_m['rotation_rad']['rmse']):.2f} deg"),
        ("final error", f"{summary.final_error_m:.3f} m"),
        (f"converged (< {CONVERGED_M} m)", conv),
        ("scans", f"{d.get('scans_received', '?')} received, {d.get('scans_processed', '?')} processed, "
                  f"{d.get('scans_dropped', '?')} dropped, {d.get('updates', '?')} filter updates"),
        ("latency scan -> pose", "n/a" if lat.size == 0 else
            f"p50 {1e3 * np.percentile(lat, 50):.0f} ms, p99 {1e3 * np.percentile(lat, 99):.0f} ms"
            f" over {lat.size} filter updates"),
    ]  # fmt: skip
    if lat.size > 1:
        # The first update brings the start in by tempering (annealing.py): on a global start
        # it casts panoramas over the whole floor, 0.55-0.6 s on the hotel demo against ~12 ms
        # per update after it. With the demo's ~100 updates the p99 above lies between the two
        # slowest, that one and the next (which waited for it). Listed apart, as `raspectloc
        # bench speed` lists it.
        rest = lat[1:]
        rows.append(("  after the first", f"p50 {1e3 * np.percentile(rest, 50):.0f} ms, p99 "
                     f"{1e3 * np.percentile(rest, 99):.0f} ms, max {1e3 * rest.max():.0f} ms "
                     f"(the first: {1e3 * lat[0]:.0f} ms, the tempered start)"))  # fmt: skip
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)
