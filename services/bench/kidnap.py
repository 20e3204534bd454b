"""The kidnapped robot for ``raspectloc bench global``: recovery with and without injection.

The filter starts tracking (a Gaussian of ``START_SIGMA`` around a seeded offset of the true
start); mid-tour the robot is teleported (``Scenario.build_kidnapped``: the truth jumps, the
odometry integrates only the driving, so it shows nothing). Recovery = the error is back under
0.5 m after the jump and stays under it to the end; the record gives the time and the distance
driven from the jump until then. Each mode runs with augmented-MCL injection off and with the
two settings of ``INJECTIONS``: nav2_amcl's recommended recovery_alpha_slow / _fast (0.001 /
0.1) and a faster pair (0.05 / 0.5). With 0.001 the slow average remembers the good tracking
for about 1000 updates, so injection goes on long after a cluster forms at the right place and
keeps breaking it; a pilot on two hotel seeds recovered 0 of 2 with it, 2 of 2 with 0.05 / 0.5.

Kidnaps:
- hotel: east along the corridor (y = 7.5 m) from x = 2.5 to 21.5 m, then carried 9 m west to
  x = 12.5 m (two rooms back, same heading) and on east to x = 30.5 m. The corridor repeats
  every room (4.5 m), so the new place looks the same to a range sensor (it differs only at
  the edge of the probe's 12 m range, where the lobby opens west of x = 2 m); the doors and
  wall panels beside it have other materials.
- cvssp: tour 0 from its start for 60 s (to about (21.9, 39.6) m), then its stretch from
  150 s to 230 s (from about (41.3, 32) m): a teleport of about 20 m to a different corridor.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from services.bench.global_loc import (
    MODES,
    SPEED_M_S,
    curve,
    place_check,
    settle_index,
    setup,
    travelled,
)

START_SIGMA = (0.5, 0.5, 0.2)
"""Initial spread before the kidnap [m, m, rad]: the filter is tracking, not searching."""
INJECTIONS: dict[str, dict[str, float]] = {
    "off": {"alpha_slow": 0.0, "alpha_fast": 0.0},
    "nav2": {"alpha_slow": 0.001, "alpha_fast": 0.1},
    "fast": {"alpha_slow": 0.05, "alpha_fast": 0.5},
}
"""Augmented MCL settings by name: off, nav2_amcl's recommended rates, faster rates."""
HOTEL_BEFORE = ((2.5, 7.5), (21.5, 7.5))
HOTEL_AFTER = ((12.5, 7.5), (30.5, 7.5))
CVSSP_BEFORE_S = (0.0, 60.0)
CVSSP_AFTER_S = (150.0, 230.0)
"""Stretches of tour 0 [s from its start] driven before and after the teleport."""


def jobs(
    maps: list[str],
    modes: list[str],
    seeds: list[int],
    sources: dict[str, dict[str, str]],
    common: dict[str, Any],
    duration: float | None,
    injections: list[str] | None = None,
) -> list[dict[str, Any]]:
    """Kidnap jobs: every map x mode x injection setting (all of ``INJECTIONS``) x seed."""
    chosen = [n for n in INJECTIONS if injections is None or n in injections]
    return [
        {**common, **sources[m], "kind": "kidnap", "map": m, "mode": mode, "seed": s,
         "injection": inject, "duration": duration}
        for m in maps for mode in modes for inject in chosen for s in seeds
    ]  # fmt: skip


def segments(job: dict[str, Any]):
    """(before, after) truth segments of ``job``'s kidnap, each cut to ``duration`` [s]."""
    from raspectloc_common.sim.route import waypoint_route
    from raspectloc_common.trajectory import read_tum

    if job["map"] == "hotel":
        before = waypoint_route(HOTEL_BEFORE, SPEED_M_S, name="hotel corridor x 2.5-21.5")
        after = waypoint_route(HOTEL_AFTER, SPEED_M_S, name="hotel corridor x 12.5-30.5")
    else:
        tour = read_tum(job["tour"])
        t0 = float(tour.stamps[0])
        before = tour.between(t0 + CVSSP_BEFORE_S[0], t0 + CVSSP_BEFORE_S[1])
        after = tour.between(t0 + CVSSP_AFTER_S[0], t0 + CVSSP_AFTER_S[1])
    cap = job.get("duration")
    if cap is not None:
        before = before.between(before.stamps[0], before.stamps[0] + cap)
        after = after.between(after.stamps[0], after.stamps[0] + cap)
    return before, after


def run_kidnap(job: dict[str, Any]) -> dict[str, Any]:
    """One kidnapped-robot run (in a worker): a JSON-ready record."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from raspectloc_common.experiment import InitialPose, run_scenario
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.spectra import PreprocessingParams

    t0 = time.perf_counter()
    job = {**job, "filter": INJECTIONS[job["injection"]]}
    grid_map, preset, params = setup(job)
    before, after = segments(job)
    sc = Scenario.build_kidnapped(
        grid_map, before, after, preset, job["seed"], MODES[job["mode"]][2]
    )
    result = run_scenario(sc, params, PreprocessingParams(), InitialPose(START_SIGMA))
    (t_jump,) = sc.kidnap_stamps
    est, errors = result.estimate, result.errors
    dist = travelled(sc.truth, est.stamps, sc.kidnap_stamps)
    d_jump = float(travelled(sc.truth, np.array([t_jump]), sc.kidnap_stamps)[0])
    first_after = int(np.searchsorted(est.stamps, t_jump))
    k = settle_index(errors, start=first_after) if first_after < len(est) else None
    place, true_place = place_check(job, est, sc.truth)
    return {
        "kind": "kidnap", "map": job["map"], "mode": job["mode"], "seed": job["seed"],
        "injection": job["injection"], "alpha_slow": params.alpha_slow,
        "alpha_fast": params.alpha_fast,
        "particles": job["particles"], "preset": job["preset"], "route": sc.truth.name,
        "kidnap_time_s": t_jump - float(sc.truth.stamps[0]),
        "jump_m": float(np.hypot(*(after.poses[0, :2] - before.poses[-1, :2]))), "updates": len(est),
        "tracking_before": bool(first_after > 0 and errors[first_after - 1] < 0.5),
        "recovered": k is not None, "recovery_update": k,
        "recovery_time_s": None if k is None else float(est.stamps[k] - t_jump),
        "recovery_distance_m": None if k is None else float(dist[k] - d_jump),
        "final_error_m": float(errors[-1]), "final_place": place, "true_place": true_place,
        "wrong_place": None if place is None else place != true_place,
        "particles_injected": int(result.report["counters"].get("particles_injected", 0)),
        "filter_wall_s": result.report["timing"]["filter_wall_s"],
        "run_wall_s": time.perf_counter() - t0,
        "curve": curve(est.stamps - t_jump, dist - d_jump, errors),
    }  # fmt: skip
