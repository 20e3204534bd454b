"""Run the simulated demo on the embedded hotel map, then say how it went.

Starts deploy/sim.yaml through the supervisor (raspectloc up): simulated odometry drives the
robot from the lobby along the corridor into a room of maps/hotel, the simulated probe reads
spectra, the localiser starts with no idea where the robot is (global localisation over the
whole floor), the recorder writes an MCAP recording and the viewer a rerun .rrd file. The hotel's
sixteen rooms have identical geometry: only their materials tell them apart.

Afterwards it prints the accuracy against the simulated truth (ATE, RPE), the time to converge,
the scans processed and dropped, the end-to-end latency, and where the recording and the .rrd
are. Open the .rrd with `rerun FILE.rrd`.

The run folder (default runs/demo-<time>, under the folder you start in) holds the deployment
as run, every service's log, recording.mcap and sim.rrd. The deployment and the map are the
package's embedded copies, so the demo runs from any folder and from an installed wheel;
--duration S cuts the tour to its first S seconds (a quick check that everything works).
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

from raspectloc_common.errors import ConfigError, RaSpectLocError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, help="run folder (default runs/demo-<time>)")
    parser.add_argument(
        "--speed",
        type=float,
        default=None,
        help="sim time per wall time (default: the deployment's, 2.0)",
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="seed of the simulation and the filter (default 0)"
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="drive only the first S seconds of the tour, sim time (default: all of it, 65 s)",
    )
    parser.add_argument(
        "--verbose", action="store_true", help="show every service's log lines as they come"
    )


def run(args: argparse.Namespace) -> int:
    from raspectloc_common.run_summary import format_summary, summarise

    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = (args.out or Path("runs") / f"demo-{stamp}").resolve()
    deployment = _deployment_copy(out, args.speed, args.seed, args.duration)
    print(f"raspectloc demo: running deployment sim (logs in {out}) ...", flush=True)
    log_path = out / "supervisor.log"
    # -P: never import a 'services' folder of the current directory instead of the package.
    command = [sys.executable, "-P", "-m", "services.cli", "up", str(deployment),
               "--log-dir", str(out)]  # fmt: skip
    with open(log_path, "w") as log:
        sink = None if args.verbose else log
        status = subprocess.run(command, stdout=sink, stderr=subprocess.STDOUT).returncode
    if status != 0:
        print(
            f"raspectloc demo: the deployment failed (exit {status}); see {log_path}",
            file=sys.stderr,
        )
        return 1
    try:
        summary = summarise(out / "recording.mcap")
    except (ValueError, RaSpectLocError) as err:
        print(f"raspectloc demo: cannot summarise the run: {err}", file=sys.stderr)
        return 1
    from raspectloc_common.hotel import place_name

    print(format_summary(summary))
    est, tru = (
        summary.estimate.poses[-1],
        summary.truth.interpolate([summary.estimate.stamps[-1]]).poses[0],
    )
    where_est, where_true = place_name(est[0], est[1]), place_name(tru[0], tru[1])
    verdict = "the right place" if where_est == where_true else "THE WRONG PLACE"
    print(f"  ended in              {where_est} (truth: {where_true}): {verdict}")
    print(f"  recording             {out / 'recording.mcap'}   (raspectloc info / replay)")
    print(f"  rerun file            {out / 'sim.rrd'}   (rerun {out / 'sim.rrd'})")
    return 0


def _deployment_copy(
    out: Path, speed: float | None, seed: int | None, duration: float | None
) -> Path:
    """deploy/sim.yaml, adjusted for this run and written to ``out``: a free router port, a
    unique key root, the current folder (absolute) as working folder, the chosen speed and
    seed, and the route cut to ``duration`` seconds."""
    from services.supervisor.local import SIM_DEPLOYMENT, local_sim_deployment, write_deployment

    if seed is not None and seed < 0:
        raise ConfigError(f"--seed: must be >= 0, got {seed}")
    if speed is not None and not speed > 0:
        raise ConfigError(f"--speed: must be positive, got {speed}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration: must be a positive number of seconds, got {duration}")
    out.mkdir(parents=True, exist_ok=True)
    data, _ = local_sim_deployment(f"demo{out.stat().st_ino}", speed=speed, seed=seed)
    if duration is not None:
        route = data["scenario"]["route"]
        route["waypoints"] = cut_waypoints(route["waypoints"], duration * route["speed_m_s"])
    return write_deployment(
        data, out / "deployment.yaml", f"Generated by raspectloc demo from {SIM_DEPLOYMENT}"
    )


def cut_waypoints(waypoints: list[Any], length_m: float) -> list[list[float]]:
    """The first ``length_m`` [m] of the polyline ``waypoints`` ([[x, y], ...] [m]).

    The whole polyline if it is shorter; the cut point becomes the last waypoint.
    """
    out = [[float(waypoints[0][0]), float(waypoints[0][1])]]
    left = length_m
    for (x0, y0), (x1, y1) in zip(waypoints, waypoints[1:], strict=False):
        if left <= 1e-9:
            return out
        seg = math.hypot(x1 - x0, y1 - y0)
        if seg >= left:
            f = left / seg if seg > 0 else 0.0
            out.append([x0 + f * (x1 - x0), y0 + f * (y1 - y0)])
            return out
        out.append([float(x1), float(y1)])
        left -= seg
    return out
