"""Benchmark: `raspectloc replay --rate 0` of a synthetic 10-minute recording.

Builds a recording with sim-like rates (paper preset: 361-bearing scans of 512-bin spectra at
5 Hz; odometry and truth at 50 Hz; clock at 100 Hz; pose estimates and diagnostics at 5 and
1 Hz) with RecordingWriter, then times `raspectloc replay IN --rate 0` as a subprocess against
a router with one raw subscriber that counts messages and bytes (so the data really crosses
the loopback, as it would to a recorder or the localiser). Also times a plain read of the file
(iter_raw) to separate decoding from publishing.

Run: /work/venv/bin/python benchmarks/replay.py [--minutes 10] [--dtype f8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import zenoh

from raspectloc_common import codec, keys
from raspectloc_common import messages as m
from raspectloc_common.bus import BusConfig, open_session
from raspectloc_common.recording import RecordingWriter, WriterParams, iter_raw, read_info
from raspectloc_common.spectra import SpectralAxis

BEARINGS, BINS = 361, 512
T0 = 1_700_000_000_000_000_000


def scan_payloads(dtype: str, seed: int = 0, distinct: int = 50) -> list[bytes]:
    """``distinct`` encoded scans with Poisson-noise spectra (reused cyclically: encoding 3000
    full scans would dominate the setup time; every payload is still ~the real size)."""
    rng = np.random.default_rng(seed)
    axis = SpectralAxis.linear(200.0, 2000.0, BINS)
    out = []
    for i in range(distinct):
        lam = 500 + 3000 * np.exp(-(((np.arange(BINS) - rng.uniform(0, BINS)) / 80.0) ** 2))
        spectra = rng.poisson(lam, (BEARINGS, BINS)).astype(dtype)
        msg = m.ProbeScan(
            header=m.Header(seq=i, stamp_ns=T0, frame="robot"),
            stamps_ns=np.full(BEARINGS, T0, dtype=np.int64),
            bearings=np.linspace(-np.pi, np.pi, BEARINGS),
            ranges=np.full(BEARINGS, np.nan),
            spectra=spectra,
            has_spectrum=np.ones(BEARINGS, dtype=bool),
            axis=axis,
            integration_time_s=0.01,
            laser_power_mw=100.0,
            probe_id="sim-paper",
        )
        out.append(codec.encode(msg))
    return out


def small(cls: type, seq: int, stamp: int) -> bytes:
    h = m.Header(seq=seq, stamp_ns=stamp, frame="map")
    pose = m.Pose2D(0.01 * seq, 0.0, 0.0)
    cov = np.eye(3) * 0.01
    if cls is m.Odometry:
        return codec.encode(m.Odometry(header=h, pose=pose, twist=m.Twist2D(0.5, 0, 0.1)))
    if cls is m.Truth:
        return codec.encode(m.Truth(header=h, pose=pose))
    if cls is m.Clock:
        return codec.encode(m.Clock(header=h, sim_time_ns=stamp))
    if cls is m.PoseEstimate:
        return codec.encode(
            m.PoseEstimate(
                header=h, pose=pose, covariance=cov, particle_count=1000, converged=True,
                update_stamp_ns=stamp,
            )
        )  # fmt: skip
    return codec.encode(m.Diagnostics(header=h, service="localiser", counters={"scans": seq}))


STREAMS = [  # topic, type, rate [Hz]
    (keys.PROBE_SCAN, m.ProbeScan, 5.0),
    (keys.ODOM, m.Odometry, 50.0),
    (keys.SIM_TRUTH, m.Truth, 50.0),
    (keys.SIM_CLOCK, m.Clock, 100.0),
    (keys.LOC_POSE, m.PoseEstimate, 5.0),
    (keys.LOC_DIAGNOSTICS, m.Diagnostics, 1.0),
]


def build(path: Path, minutes: float, dtype: str) -> None:
    scans = scan_payloads(dtype)
    events = []
    for topic, cls, rate in STREAMS:
        n = int(minutes * 60 * rate)
        stamps = T0 + np.round(np.arange(n) * 1e9 / rate).astype(np.int64)
        events += [(int(t), topic, cls, i) for i, t in enumerate(stamps)]
    events.sort(key=lambda e: e[0])
    with RecordingWriter(path, WriterParams(), root="bench") as w:
        for t, topic, cls, i in events:
            data = scans[i % len(scans)] if cls is m.ProbeScan else small(cls, i, t)
            w.write(topic, cls.ENCODING, data, t, t)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def time_replay(path: Path, expected: int) -> tuple[float, int, int]:
    """Wall time of the replay subprocess (start to exit), messages and bytes received."""
    ep, root = f"tcp/127.0.0.1:{free_port()}", f"bench/{uuid.uuid4().hex[:8]}"
    got = [0, 0]
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got[0] += 1
            got[1] += len(sample.payload)

    with open_session(BusConfig(mode="router", listen=(ep,), root=root)) as hub:
        sub = hub._session.declare_subscriber(f"{root}/**", on_sample)
        cmd = [sys.executable, "-m", "services.cli", "replay", str(path), "--rate", "0"]
        start = time.perf_counter()
        subprocess.run([*cmd, "--connect", ep, "--root", root], check=True)
        elapsed = time.perf_counter() - start
        end = time.monotonic() + 10
        while got[0] < expected and time.monotonic() < end:
            time.sleep(0.01)
        sub.undeclare()
    return elapsed, got[0], got[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--dtype", default="f8", choices=["f4", "f8"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dir", default=tempfile.gettempdir())
    args = ap.parse_args()
    path = Path(args.dir) / f"bench-replay-{args.minutes:g}min-{args.dtype}.mcap"
    t = time.perf_counter()
    if not path.exists():
        build(path, args.minutes, args.dtype)
    print(f"build {time.perf_counter() - t:.1f} s")
    info = read_info(path)
    print(f"{path}: {info.size_bytes / 2**20:.0f} MiB, {info.messages} messages, "
          f"{info.duration_s:.0f} s, payload {sum(x.payload_bytes for x in info.topics) / 2**20:.0f} MiB")  # fmt: skip
    reads = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        n = sum(1 for _ in iter_raw(path))
        reads.append(time.perf_counter() - t)
    print(f"read (iter_raw, {n} messages): median {statistics.median(reads):.2f} s {reads}")
    runs = [time_replay(path, info.messages) for _ in range(args.repeats)]
    walls = [r[0] for r in runs]
    print(
        f"replay --rate 0: median {statistics.median(walls):.2f} s {[round(w, 2) for w in walls]}"
    )
    print(f"received: {[r[1] for r in runs]} messages, {runs[0][2] / 2**20:.0f} MiB each run")
    versions = {p: md.version(p) for p in ("eclipse-zenoh", "mcap", "zstandard")}
    print(f"machine: {platform.machine()} {os.cpu_count()} cpus, load {os.getloadavg()[0]:.1f}, "
          f"Python {platform.python_version()}, {versions}")  # fmt: skip


if __name__ == "__main__":
    main()
