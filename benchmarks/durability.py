"""Benchmark: what the recorder's fsync policy costs (issue 17, durability).

Writes the same synthetic recording with ``RecordingWriter`` under each fsync policy ('none',
'chunk', 'interval') and two chunk sizes (the default 1 MiB and 64 KiB, a worst case for
per-chunk fsync), into a folder on the disk under test, and measures:

- throughput [MB/s of payload] over the whole write, close included;
- for 'none' also the throughput when the run ends with one ``os.fsync`` of the file (the
  honest disk-bound figure: without it the data may still be in the page cache);
- per-chunk latency: the duration of each ``write()`` call that closed a chunk (compression,
  ``os.write`` and, with 'chunk', the fsync), median and 95th percentile;
- the fsync calls per run and the median duration of one.

Workload (seeded): probe scans of 361 readings x 512 bins of Poisson counts as float32 (what
the simulated probe publishes, ~740 KB each; 20 distinct scans reused cyclically), each
followed by 10 odometry messages, up to ``--megabytes`` of payload. Between runs the machine's
dirty pages are written back (``os.sync``) outside the timing, so a run does not pay for the
previous one's writeback. Medians over ``--repeats`` runs, taken round robin over the
configurations (a change in the machine's load then hits every configuration alike).

Run:  .venv/bin/python benchmarks/durability.py [--megabytes 64] [--repeats 5] [--dir DIR]
          [--report benchmarks/reports/YYYY-MM-DD-durability.md]
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from raspectloc_common import codec, keys  # noqa: E402
from raspectloc_common import messages as m  # noqa: E402
from raspectloc_common.recording import RecordingWriter, WriterParams  # noqa: E402
from raspectloc_common.spectra import SpectralAxis  # noqa: E402

BEARINGS, BINS, DISTINCT, ODOM_PER_SCAN = 361, 512, 20, 10
T0 = 1_700_000_000_000_000_000
SEED = 0
CONFIGS = [
    (policy, chunk)
    for chunk in (1024 * 1024, 64 * 1024)
    for policy in ("none", "chunk", "interval")
]


def payloads(seed: int = SEED) -> tuple[list[bytes], bytes]:
    rng = np.random.default_rng(seed)
    axis = SpectralAxis.linear(200.0, 2000.0, BINS)
    scans = []
    for i in range(DISTINCT):
        lam = 500 + 3000 * np.exp(-(((np.arange(BINS) - rng.uniform(0, BINS)) / 80.0) ** 2))
        msg = m.ProbeScan(
            header=m.Header(seq=i, stamp_ns=T0, frame="robot"),
            stamps_ns=np.full(BEARINGS, T0, dtype=np.int64),
            bearings=np.linspace(-np.pi, np.pi, BEARINGS),
            ranges=np.full(BEARINGS, np.nan),
            spectra=rng.poisson(lam, (BEARINGS, BINS)).astype("f4"),
            has_spectrum=np.ones(BEARINGS, dtype=bool),
            axis=axis,
            integration_time_s=0.01,
            laser_power_mw=100.0,
        )
        scans.append(codec.encode(msg))
    odom = codec.encode(m.Odometry(header=m.Header(seq=1, stamp_ns=T0), pose=m.Pose2D(1, 2, 3)))
    return scans, odom


def one_run(path: Path, policy: str, chunk: int, megabytes: float, data) -> dict:
    scans, odom = data
    params = WriterParams(chunk_size=chunk, fsync=policy, fsync_interval_s=1.0, overwrite=True)
    fsync_s: list[float] = []
    real_fsync = os.fsync

    def timed(fd: int) -> None:
        t = time.perf_counter()
        real_fsync(fd)
        fsync_s.append(time.perf_counter() - t)

    os.fsync = timed  # the writer's own calls, counted and timed
    chunk_lat: list[float] = []
    total, log_ns, i = 0, T0, 0
    try:
        start = time.perf_counter()
        w = RecordingWriter(path, params)
        f = w._file.file  # the output descriptor: its position moves when a chunk is written
        while total < megabytes * 1e6:
            batch = [(keys.PROBE_SCAN, m.ProbeScan.ENCODING, scans[i % DISTINCT])]
            batch += [(keys.ODOM, m.Odometry.ENCODING, odom)] * ODOM_PER_SCAN
            for topic, enc, payload in batch:
                before = f.tell()
                t = time.perf_counter()
                w.write(topic, enc, payload, log_ns, log_ns)
                if f.tell() != before:
                    chunk_lat.append(time.perf_counter() - t)
                log_ns += 1_000_000
                total += len(payload)
                f = w._file.file
            w.poll()
            i += 1
        w.close()
        elapsed = time.perf_counter() - start
        synced = elapsed
        if policy == "none":  # what it takes to have it on the disk after all
            fd = os.open(path, os.O_RDONLY)
            try:
                real_fsync(fd)
            finally:
                os.close(fd)
            synced = time.perf_counter() - start
    finally:
        os.fsync = real_fsync
    size = path.stat().st_size
    path.unlink()
    os.sync()  # write back everything now, outside the timing
    return {
        "mb_s": total / elapsed / 1e6,
        "mb_s_on_disk": total / synced / 1e6,
        "chunks": len(chunk_lat),
        "chunk_ms_p50": 1e3 * float(np.percentile(chunk_lat, 50)),
        "chunk_ms_p95": 1e3 * float(np.percentile(chunk_lat, 95)),
        "fsyncs": len(fsync_s),
        "fsync_ms_p50": 1e3 * float(np.percentile(fsync_s, 50)) if fsync_s else 0.0,
        "file_mb": size / 1e6,
        "payload_mb": total / 1e6,
    }


def environment(folder: Path) -> dict[str, str]:
    def run(*argv: str) -> str:
        try:
            return subprocess.run(argv, capture_output=True, text=True, cwd=REPO).stdout.strip()
        except OSError:
            return "?"

    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text()
                .splitlines() if line.startswith("model name")), platform.processor())  # fmt: skip
    dirty = run("git", "status", "--porcelain", "--untracked-files=no")
    fs = run("findmnt", "-n", "-o", "SOURCE,FSTYPE,OPTIONS", "--target", str(folder))
    versions = {p: md.version(p) for p in ("mcap", "zstandard", "numpy")}
    return {
        "commit": run("git", "rev-parse", "--short", "HEAD")
        + (" + uncommitted changes" if dirty else ""),  # fmt: skip
        "machine": f"{platform.machine()}, {os.cpu_count()} x {cpu}, "
        f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB RAM",
        "kernel": platform.release(),
        "filesystem": f"{folder}: {fs}",
        "writeback": "vm.dirty_expire_centisecs="
        + Path("/proc/sys/vm/dirty_expire_centisecs").read_text().strip()
        + ", vm.dirty_writeback_centisecs="
        + Path("/proc/sys/vm/dirty_writeback_centisecs").read_text().strip(),
        "python": platform.python_version(),
        "versions": ", ".join(f"{k} {v}" for k, v in versions.items()),
    }


def _med(runs: list[dict], key: str, fmt: str = ".0f") -> str:
    v = [r[key] for r in runs]
    return f"{statistics.median(v):{fmt}} [{min(v):{fmt}}..{max(v):{fmt}}]"


def report(path: Path, args: argparse.Namespace, env: dict, rows: list[tuple], loads) -> None:
    lines = [
        f"# Recorder fsync policy: cost ({time.strftime('%Y-%m-%d')})",
        "",
        "## Environment",
        *(f"- {k}: {v}" for k, v in env.items()),
        f"- load average during the runs: {min(loads):.1f}..{max(loads):.1f} (a machine shared "
        "with other jobs: medians, and the spread in brackets)",
        "",
        "## Setup",
        f"`benchmarks/durability.py` (its docstring has the details): {args.megabytes:g} MB of "
        f"payload per run (probe scans {BEARINGS} x {BINS} float32 Poisson counts, ~740 KB, "
        f"each followed by {ODOM_PER_SCAN} odometry messages; seed {SEED}), RecordingWriter "
        "with zstd chunks, written into the folder above; per configuration "
        f"{args.repeats} runs, round robin over the configurations, `os.sync()` between runs "
        "outside the timing. 'interval' = "
        "fsync_interval_s 1.0. 'on disk' for 'none' adds one fsync of the file at the end.",
        "",
        "## Results (medians; [min..max] over the repeats)",
        "| fsync | chunk | MB/s | MB/s on disk | chunk latency p50 | p95 | chunks | fsyncs | "
        "fsync call p50 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for policy, chunk, runs in rows:
        lines.append(
            f"| {policy} | {chunk // 1024} KiB | {_med(runs, 'mb_s')} | "
            f"{_med(runs, 'mb_s_on_disk')} | {_med(runs, 'chunk_ms_p50', '.1f')} ms | "
            f"{_med(runs, 'chunk_ms_p95', '.1f')} ms | {runs[0]['chunks']} | "
            f"{statistics.median(r['fsyncs'] for r in runs):.0f} | "
            f"{_med(runs, 'fsync_ms_p50', '.1f')} ms |"
        )
    lines += ["", "## How to reproduce", "```", args.command, "```", ""]
    path.write_text("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--megabytes", type=float, default=64.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--dir", default=tempfile.gettempdir(), help="folder on the disk under test")
    ap.add_argument("--report", help="write the markdown report here")
    args = ap.parse_args()
    args.command = " ".join([".venv/bin/python", "benchmarks/durability.py", *sys.argv[1:]])
    folder = Path(args.dir)
    env = environment(folder)
    print(env)
    data = payloads()
    results: dict[tuple[str, int], list[dict]] = {c: [] for c in CONFIGS}
    loads = []
    for r in range(args.repeats):  # round robin: a change of the machine's load hits all alike
        for policy, chunk in CONFIGS:
            loads.append(os.getloadavg()[0])
            run = one_run(folder / f"bench-durability-{os.getpid()}.mcap", policy, chunk,
                          args.megabytes, data)  # fmt: skip
            results[(policy, chunk)].append(run)
            print(policy, chunk, r, {k: round(v, 2) for k, v in run.items()}, flush=True)
    rows = [(policy, chunk, runs) for (policy, chunk), runs in results.items()]
    if args.report:
        report(Path(args.report), args, env, rows, loads)
        print("wrote", args.report)


if __name__ == "__main__":
    main()
