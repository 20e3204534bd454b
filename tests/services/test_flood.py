"""A scan flood (issue 7, item 4): 10 times the probe's nominal rate for 60 s (20 s in the suite).

deploy/sim.yaml (no viewer, no recorder: it would write ~2 GB) at real-time pacing, the sim
probe at its nominal 5 scans/s. The test is the flooder: for every real scan it publishes 9
derived ones on probe/scan, evenly between it and the next (so 50 scans/s), each the real
scan with its stamps moved 1-9 ms later (valid, newer than the real one, covered by odometry,
and different stamps so the localiser takes each as a new scan). The localiser's update gate
is off (every scan is a full filter update, the worst case; with the gate on most flood scans
cost next to nothing), with ``PARTICLES`` particles on one thread, started about the route's
first pose. Then it cannot keep up (an update takes ~37 ms, a scan comes every 20 ms): its ring of 2 must drop the oldest scans, count them, and keep the latency bounded,
and its memory must stay flat. Latency = pose arrival at the test - the scan's arrival (real
scans) or publication (flood scans) at the test: one process, one clock.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from raspectloc_common import keys
from raspectloc_common.bus import BusConfig, open_session
from raspectloc_common.messages import Diagnostics, Header, PoseEstimate, ProbeScan
from services.supervisor.local import local_sim_deployment
from tests.services.deploy_helpers import Supervisor

pytestmark = [pytest.mark.reliability, pytest.mark.slow]

FACTOR = 10
"""Flood rate / nominal rate."""
PARTICLES = 200_000
"""Enough that one full update on one thread (28 ms at 150,000 and 361 bearings, 20 ms at
100,000, 7 ms at 20,000, measured 2026-12-18 after the panorama sums were shared; 20,000
took 35 ms before) takes longer than the flood's 20 ms between scans even on a quiet
machine; with fewer a quiet machine keeps up and nothing needs dropping."""
NOMINAL_PERIOD_S = 0.2
"""The paper preset's scan period at speed 1 (5 scans/s)."""
BEFORE_S, AFTER_S = 5.0, 5.0
"""'before' starts 1 s after the first converged pose (the first, tempered update apart)."""
FLOOD_S = 60.0 if os.environ.get("RASPECTLOC_RELIABILITY_OUT") else 20.0
"""The issue's minute when benchmarks/reliability.py runs the test for the report; 20 s in the
suite, which is enough for the ring to drop, the latency to settle and the memory to be
judged from 10 s on (the suite's time budget is 10 minutes for everything)."""
P50_BOUND_S, P99_BOUND_S = 0.5, 2.0
"""During the flood. A scan waits at most for the update in progress and the one ahead of it
in the ring (capacity 2): 3 updates of 20-40 ms when the machine is quiet (issue-4 report:
p99 37 ms at 1,000 particles), 0.1-0.3 s measured here with the flood; updates take up to
0.4 s when other tests load the 2 cores. Without drops the backlog would grow by the excess
rate (~35 scans/s over the ~15/s processed): tens of seconds of latency by the end."""
RSS_GROWTH_BOUND_MB = 50.0
"""Resident memory growth of the localiser from 10 s into the flood to its end [MB]. Kept
dropped scans (~0.5 MB each, over 1,000 dropped) would be gigabytes; a step of ~30 MB was
seen once, then flat, as the panorama cache filled cells on the way (``panorama_cells``)."""


class Flood:
    """Subscriber-side bookkeeping: when each scan stamp arrived or was sent, when poses came."""

    def __init__(self) -> None:
        self.scan_time: dict[int, float] = {}
        self.poses: list[tuple[float, int]] = []
        self.converged: list[float] = []
        self.scan_bytes = 0
        self.diag: dict[str, float] = {}
        self.real: queue.SimpleQueue[tuple[float, ProbeScan]] = queue.SimpleQueue()
        self.sent = 0
        self.flooding = threading.Event()

    def on_scan(self, msg: ProbeScan) -> None:
        now = time.monotonic()
        stamp = int(msg.stamps_ns.max())
        if stamp not in self.scan_time:  # a real scan (our own flood scans come back too)
            self.scan_time[stamp] = now
            if msg.probe_id != "flood":
                self.scan_bytes = msg.spectra.nbytes
                self.real.put((now, msg))

    def on_pose(self, msg: PoseEstimate) -> None:
        self.poses.append((time.monotonic(), msg.header.stamp_ns))
        if msg.converged and not self.converged:
            self.converged.append(time.monotonic())

    def on_diag(self, msg: Diagnostics) -> None:
        if msg.service == "localiser":
            self.diag = dict(msg.counters)

    def run(self, bus, stop: threading.Event) -> None:
        """For each real scan while ``flooding``: 9 derived ones, evenly spaced after it."""
        step = NOMINAL_PERIOD_S / FACTOR
        while not stop.is_set():
            try:
                t_real, msg = self.real.get(timeout=0.1)
            except queue.Empty:
                continue
            if not self.flooding.is_set():
                continue
            for k in range(1, FACTOR):
                delay = t_real + k * step - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                stamps = msg.stamps_ns + k * 1_000_000
                header = Header(seq=msg.header.seq, stamp_ns=int(stamps[-1]), frame="robot")
                derived = replace(msg, header=header, stamps_ns=stamps, probe_id="flood")
                self.scan_time[int(stamps.max())] = time.monotonic()
                bus.publish(keys.PROBE_SCAN, derived)
                self.sent += 1

    def latencies(self, t0: float, t1: float) -> np.ndarray:
        """Scan -> pose latencies [s] of poses whose scan came in [t0, t1)."""
        out = []
        for arrival, stamp in list(self.poses):
            sent = self.scan_time.get(stamp)
            if sent is not None and t0 <= sent < t1:
                out.append(arrival - sent)
        return np.array(out)


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f"no VmRSS for {pid}")


def _deployment(tmp_path: Path) -> tuple[Path, str, str]:
    robot = f"fl{os.getpid()}x{time.monotonic_ns() % 10**9}"
    data, endpoint = local_sim_deployment(robot, viewer=False, speed=1.0)
    services = data["services"]
    services.pop("recorder")
    services["probe"]["after"] = ["localiser"]
    data["scenario"]["route"]["waypoints"] += [[30.0, 7.5], [10.0, 7.5]]  # ~110 s
    services["localiser"]["config"]["filter"] = {
        "update_min_d": 0.0, "update_min_a": 0.0, "particles": PARTICLES, "threads": 1,
    }  # fmt: skip
    # About the route's first pose, not global: a global start of 200,000 particles anneals
    # for tens of seconds, and the flood, not the global start, is under test here.
    start = data["scenario"]["route"]["waypoints"][0]
    services["localiser"]["config"]["initial"] = {
        "mode": "gaussian", "pose": [start[0], start[1], 0.0], "sigma": [0.2, 0.2, 0.1]}
    # The first update (tempered) can still outlast the default watchdog limit on a loaded
    # machine (tests/services/test_process_faults.py tests the watchdog).
    services["localiser"]["config"]["watchdog_stall_s"] = 30.0
    path = tmp_path / "deployment.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path, endpoint, f"rsl/{robot}"


def _percentiles(lat: np.ndarray) -> dict[str, float]:
    if lat.size == 0:
        return {"count": 0}
    p50, p99 = np.percentile(lat, [50, 99])
    return {"count": int(lat.size), "p50_ms": round(p50 * 1e3, 1), "p99_ms": round(p99 * 1e3, 1),
            "max_ms": round(float(lat.max()) * 1e3, 1)}  # fmt: skip


def test_ten_times_the_scan_rate(tmp_path, reliability_figures):
    path, endpoint, root = _deployment(tmp_path)
    flood, stop = Flood(), threading.Event()
    sup = Supervisor(path, tmp_path / "run")
    rss: list[tuple[float, float]] = []
    try:
        pid = int(sup.wait_for_line(r"\[supervisor\] localiser started \(pid (\d+)\)", 60)[1])
        with open_session(BusConfig(mode="client", connect=(endpoint,), root=root)) as bus:
            bus.subscribe(keys.PROBE_SCAN, ProbeScan, flood.on_scan)
            bus.subscribe(keys.LOC_POSE, PoseEstimate, flood.on_pose)
            bus.subscribe(keys.LOC_DIAGNOSTICS, Diagnostics, flood.on_diag)
            flooder = threading.Thread(target=flood.run, args=(bus, stop), daemon=True)
            flooder.start()
            deadline = time.monotonic() + 60
            while not flood.poses and time.monotonic() < deadline:
                time.sleep(0.05)
            assert flood.poses, "no pose before the flood:\n" + "\n".join(sup.lines[-30:])
            deadline = time.monotonic() + 60
            while not flood.converged and time.monotonic() < deadline:
                time.sleep(0.05)
            assert flood.converged, "not converged before the flood"
            t_settled = flood.converged[0] + 1.0
            time.sleep(max(0.0, t_settled + BEFORE_S - time.monotonic()))
            diag_before = dict(flood.diag)
            t_flood = time.monotonic()
            flood.flooding.set()
            while time.monotonic() < t_flood + FLOOD_S:
                rss.append((time.monotonic() - t_flood, _rss_mb(pid)))
                time.sleep(1.0)
            flood.flooding.clear()
            t_after = time.monotonic()
            time.sleep(0.5)
            diag_flood = dict(flood.diag)
            time.sleep(AFTER_S + 1.0)
            diag_after = dict(flood.diag)
            stop.set()
            flooder.join(5)
        assert sup.stop(timeout=60) == 0, "\n".join(sup.lines[-30:])
    finally:
        stop.set()
        sup.stop()

    before = flood.latencies(t_settled, t_flood)
    during = flood.latencies(t_flood, t_after)
    after = flood.latencies(t_after + 1.0, t_after + 1.0 + AFTER_S)
    dropped = diag_flood["scans_dropped_ring"] - diag_before.get("scans_dropped_ring", 0)
    received = diag_flood["scans_received"] - diag_before.get("scans_received", 0)
    late = [mb for t, mb in rss if t >= 10.0]
    figures = reliability_figures
    c0, c1, c2 = diag_before, diag_flood, diag_after
    accounted = c1["scans_dropped"] + c1["scans_processed"]  # dropped: ring + every rejection
    others = {k: c1[k] - c0.get(k, 0) for k in c1 if k.startswith("scans_rejected")}
    figures.update(
        nominal_rate_hz=1 / NOMINAL_PERIOD_S, flood_rate_hz=FACTOR / NOMINAL_PERIOD_S,
        flood_s=FLOOD_S, flood_scans_sent=flood.sent, scan_spectra_bytes=flood.scan_bytes,
        converged_after_first_pose_s=round(flood.converged[0] - flood.poses[0][0], 1),
        scans_received_during_flood=received, scans_dropped_ring_during_flood=dropped,
        scans_processed_during_flood=c1["scans_processed"] - c0["scans_processed"],
        scans_unaccounted_at_flood_end=c1["scans_received"] - accounted,
        scans_rejected_during_flood={k: v for k, v in others.items() if v},
        dropped_ring_after=c2["scans_dropped_ring"] - c1["scans_dropped_ring"],
        latency_before=_percentiles(before), latency_during=_percentiles(during),
        latency_after=_percentiles(after),
        rss_mb_min=round(min(mb for _, mb in rss), 1), rss_mb_max=round(max(mb for _, mb in rss), 1),
        rss_mb_growth_after_10s=round(max(late) - min(late), 1),
        rss_mb_samples=[round(mb, 1) for _, mb in rss],
        panorama_cells=[c0.get("panorama_cells"), c1.get("panorama_cells")],
        update_gate="off (every scan a full update)",
    )  # fmt: skip
    assert flood.sent >= 0.9 * (FACTOR - 1) * FLOOD_S / NOMINAL_PERIOD_S, figures
    # It could not keep up: it dropped scans and counted every one (what is not yet counted
    # is at most the ring's 2 and the scan in hand).
    assert dropped > 0 and 0 <= figures["scans_unaccounted_at_flood_end"] <= 3, figures
    assert during.size > 100, figures
    assert np.percentile(during, 50) < P50_BOUND_S, figures
    assert np.percentile(during, 99) < P99_BOUND_S, figures
    assert max(late) - min(late) < RSS_GROWTH_BOUND_MB, figures
    # Recovered: no more drops, every nominal scan gives a pose again, at the latency before.
    assert figures["dropped_ring_after"] == 0, figures
    assert after.size >= 0.5 * AFTER_S / NOMINAL_PERIOD_S, figures
    p50_before, p50_after = np.percentile(before, 50), np.percentile(after, 50)
    assert p50_after < max(2 * p50_before, p50_before + 0.05), figures
