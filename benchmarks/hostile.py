"""Hostile but valid messages through a running localiser, at scale (issue 17).

The run of tests/services/test_hostile.py with 100,000 hostile messages: a corridor run in the
hotel (0.2 m/s, 61 probe bearings at 5 Hz, odometry at 50 Hz, a 10 Hz lidar) into an
in-process localiser on a loopback Zenoh router, with hostile messages of every category of
tests/services/hostile.py interleaved until the last ``--clean-s`` seconds of the run. Writes a
dated report: messages by category, rejections by reason, the accounting checks, the RSS over
the run (and its slope), the final error against the truth.

    .venv/bin/python benchmarks/hostile.py --messages 100000 \\
        --report benchmarks/reports/2026-12-17-hostile.md

Takes about 3 minutes on the 2-core machine (hostile messages are refused in well under a
millisecond each; the run is paced by the scans, each accounted for before the next).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.bench.report import Report, markdown_table  # noqa: E402
from tests.services.hostile import RAW_CATEGORIES, HostileRun, Rates, corridor  # noqa: E402
from tests.services.localiser.conftest import free_port  # noqa: E402

RATES = Rates(odom=10, lidar=10, scans=40, requests=4, raw=20)
SPEED_M_S = 0.2
SCAN_HZ = 5.0  # the paper preset's probe rotation rate
PARTICLES = 150


def _sum(counters: dict, prefix: str) -> int:
    return sum(v for k, v in counters.items() if k.startswith(prefix))


def _sent(out, prefix: str) -> int:
    return sum(v for c, v in out.sent.items() if c.startswith(prefix) and c not in RAW_CATEGORIES)


def checks(out) -> list[tuple[str, bool, str]]:
    """(what, held, figures) for each accounting and survival check."""
    c = out.counters
    scans_done = c["scans_processed"] + c["scans_dropped_odometry"] + c["scans_dropped_ring"]
    scans_done += _sum(c, "scans_rejected_")
    odom = c["odometry_received"] + c["odometry_rejected"]
    lidar_done = c["lidar_accepted"] + c["lidar_dropped_ring"] + _sum(c, "lidar_rejected_")
    set_poses = sum(v for k, v in out.sent.items() if k.startswith("set_pose_"))
    rows = [
        ("no crash, loop ended when told", out.crashed is None and not out.thread_alive,
         f"crashed={out.crashed}"),
        ("no non-finite pose", out.poses_non_finite == 0 and c["poses_non_finite"] == 0,
         f"{out.poses} poses, {out.poses_non_finite} non-finite"),
        ("every scan received", c["scans_received"] == out.normal["scan"] + _sent(out, "scan_"),
         f"{c['scans_received']} received"),
        ("every scan processed or counted by reason", scans_done == c["scans_received"],
         f"{scans_done} accounted"),
        ("every odometry sample accepted or counted by reason",
         odom == out.normal["odom"] + _sent(out, "odom_"), f"{odom} accounted"),
        ("every lidar scan accepted or counted by reason", lidar_done == c["lidar_received"]
         and c["lidar_received"] == out.normal["lidar"] + _sent(out, "lidar_"),
         f"{lidar_done} accounted"),
        ("every undecodable payload counted",
         c["payloads_rejected"] == sum(out.sent[k] for k in RAW_CATEGORIES),
         f"{c['payloads_rejected']} counted"),
        ("every hostile set_pose refused and counted",
         sum(out.refused.values()) == set_poses == c["requests_refused_set_pose"],
         f"{set_poses} sent, {c['requests_refused_set_pose']} counted"),
        ("no real scan lost to the flood", c["scans_dropped_ring"] == 0,
         f"{c['scans_dropped_ring']} dropped"),
        ("converged at the end, near the truth", out.final_converged and out.final_error_m < 0.1,
         f"error {out.final_error_m:.3f} m"),
    ]  # fmt: skip
    return rows


def rss_slope(samples: list[tuple[int, float]]) -> float:
    """RSS slope over the second half of the run [MiB per 10,000 messages] (least squares)."""
    half = [(n, mb) for n, mb in samples if n >= samples[-1][0] / 2]
    if len(half) < 2:
        return math.nan
    n, mb = np.array(half, dtype=float).T
    return float(np.polyfit(n, mb, 1)[0] * 10_000)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--messages", type=int, default=100_000, help="hostile messages (about)")
    parser.add_argument("--seed", type=int, default=20261217)
    parser.add_argument("--clean-s", type=float, default=20.0, help="clean tail of the run [s]")
    parser.add_argument("--report", type=Path, default=None, help="markdown report to write")
    args = parser.parse_args()
    if args.messages < 1000:
        parser.error("--messages: at least 1000")
    hostile_s = args.messages / (RATES.total_per_scan * SCAN_HZ)
    duration_s = hostile_s + args.clean_s
    big_every = 50
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        built, preset = corridor(Path(tmp), duration_s, args.seed, SPEED_M_S)
        run = HostileRun(built, preset, Path(tmp), args.seed, f"tcp/127.0.0.1:{free_port()}",
                         f"bench/{uuid.uuid4().hex[:12]}", particles=PARTICLES)  # fmt: skip
        out = run.run(RATES, hostile_s, big_every=big_every, rss_every=2000)
    wall = time.perf_counter() - started
    rows = checks(out)
    command = (f".venv/bin/python benchmarks/hostile.py --messages {args.messages} "
               f"--seed {args.seed} --clean-s {args.clean_s:g}"
               + (f" --report {args.report}" if args.report else ""))  # fmt: skip
    report = Report("Hostile but valid messages through a running localiser", command)
    report.add("Setup", [
        f"- scenario: hotel corridor, y = 7.5 m from x = 2 m at {SPEED_M_S} m/s for "
        f"{duration_s:.1f} s (scans at {SCAN_HZ:g} Hz, 61 bearings; odometry 50 Hz; lidar 10 Hz, "
        f"360 beams); hostile messages for the first {hostile_s:.1f} s, clean for the last "
        f"{args.clean_s:g} s",
        f"- localiser: in-process LocaliserService on a loopback Zenoh router (client session), "
        f"{PARTICLES} particles, eps_range 0.5, eps_material 0.5, not lock-step, "
        f"odometry_timeout_s 0.5; initial pose gaussian at (2.0, 7.5, 0.0), sigma (0.2, 0.2, 0.1)",
        f"- hostile rates per real message: {RATES} (about {RATES.total_per_scan:g} per real "
        f"scan); a maximal-size probe scan (32 MiB: all bins, or all readings) every "
        f"{big_every} real scans",
        f"- seeds: scenario and generator {args.seed}, localiser seed {args.seed}",
        "- categories and what each holds: tests/services/hostile.py",
    ])  # fmt: skip
    report.add("Results", [
        f"- hostile messages sent: {sum(out.sent.values())} ({len(out.sent)} categories); "
        f"normal messages: {sum(out.normal.values())} ({dict(out.normal)})",
        f"- wall time: {wall:.0f} s (run {out.seconds:.0f} s)",
        f"- poses published: {out.poses}, non-finite: {out.poses_non_finite}",
        f"- final error against the truth: {out.final_error_m:.3f} m, converged: "
        f"{out.final_converged}",
        f"- RSS: first {out.rss_mb[0][1]} MiB, last {out.rss_mb[-1][1]} MiB, peak "
        f"{max(mb for _, mb in out.rss_mb)} MiB; slope over the second half "
        f"{rss_slope(out.rss_mb):+.2f} MiB per 10,000 messages",
        "",
        *markdown_table(["check", "held", "figures"],
                        [(w, "yes" if ok else "**NO**", f) for w, ok, f in rows]),
    ])  # fmt: skip
    reasons = {k: v for k, v in sorted(out.counters.items())
               if isinstance(v, int) and v and ("rejected" in k or "refused" in k
                                                or "dropped" in k)}  # fmt: skip
    report.add("Rejections by reason (the localiser's diagnostics counters)",
               markdown_table(["counter", "count"], reasons.items()))  # fmt: skip
    other = {k: out.counters[k] for k in ("scans_processed", "updates", "odometry_jumps",
             "odometry_spikes", "odometry_rebases", "lidar_accepted", "lidar_mount_mismatch",
             "readings_foreign", "readings_invalid", "readings_no_laser",
             "reinitialisations")}  # fmt: skip
    report.add("Accepted (plausible) and other counters", markdown_table(["counter", "count"],
               other.items()))  # fmt: skip
    report.add("Hostile messages by category", markdown_table(
        ["category", "sent"], sorted(out.sent.items())))  # fmt: skip
    report.add("RSS over the run", [
        "RSS of the whole process: the localiser and the test side (which keeps a row of six "
        f"numbers per published pose, {out.poses} of them). The steps are the maximal-size "
        "scans (32 MiB payloads, decoded and copied: the allocator keeps the pages); the slope "
        "between them includes the filter's panorama cache, which grows with the ground "
        f"covered ({out.counters['panorama_cells']} cells at the end) and is bounded by the "
        "map.", "",
        *markdown_table(["hostile messages sent", "RSS [MiB]"], out.rss_mb),
    ])  # fmt: skip
    report.add("How to reproduce", ["    " + command])
    text = report.render()
    if args.report:
        report.write(args.report)
        print(f"wrote {args.report}")
    else:
        print(text)
    return 0 if all(ok for _, ok, _ in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
