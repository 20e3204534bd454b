"""Ray-casting benchmark: 361 rays (one scan) and 361,000 rays (1000 particles x 361 bearings).

Maps: the CVSSP BA00 floor (imported from the dataset into a temporary folder) and the embedded
hotel. Ray origins: ground-truth poses of CVSSP tour 0 plus N(0, 0.3 m) noise kept in free
cells (a particle cloud near the robot), hotel: random free cells. Bearings every 1 degree,
max range 12 m (the paper's probe setting). Modes: plain grid traversal, traversal with jumps on
the Euclidean distance field (scipy), and on the numpy-only chessboard clearance.

    /work/venv/bin/python benchmarks/raycast.py [--dataset PATH] [--report FILE]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy

from raspectloc_common.cvssp import import_cvssp
from raspectloc_common.hotel import make_hotel
from raspectloc_common.raycast import cast_grid, chebyshev_clearance

ROOT = Path(__file__).resolve().parents[1]


def _origins(m, dataset: Path | None, n: int, rng) -> np.ndarray:
    if dataset is None:
        free = m.free_cells()
        return m.cell_to_world(free[rng.integers(0, len(free), n)])
    rows = [
        line.split() for line in (dataset / "groundtruth" / "tour0.tum").read_text().splitlines()
    ]
    xy = np.array([[float(r[1]), float(r[2])] for r in rows if r])
    out = np.empty((0, 2))
    while len(out) < n:
        p = xy[rng.integers(0, len(xy), n)] + rng.normal(0, 0.3, (n, 2))
        out = np.vstack([out, p[m.is_free_at(p)]])
    return out[:n]


def _time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_map(name: str, m, dataset: Path | None) -> list[str]:
    rng = np.random.default_rng(0)
    bearings = np.deg2rad(np.arange(-180, 181))  # 361
    particles = _origins(m, dataset, 1000, rng)
    org = np.repeat(particles, bearings.size, axis=0)
    ang = np.tile(bearings, len(particles))
    t0 = time.perf_counter()
    edt = m.distance_to_obstacle() / m.resolution
    t_edt = time.perf_counter() - t0
    t0 = time.perf_counter()
    cheb = chebyshev_clearance(m.occupied)
    t_cheb = time.perf_counter() - t0
    lines = [f"| {name} | clearance precompute | EDT (scipy) {t_edt * 1e3:.0f} ms, "
             f"chessboard (numpy, cap 32) {t_cheb * 1e3:.0f} ms | |"]  # fmt: skip
    ref = None
    for mode, clr in (("plain", None), ("EDT jumps", edt), ("chessboard jumps", cheb)):

        def cast(o, a, clr=clr):
            return cast_grid(m.occupied, m.resolution, m.origin[:2], o, a, 12.0, clr)

        t_one = _time(lambda: cast(org[:361], ang[:361]), 30)
        t_all = _time(lambda: cast(org, ang), 3)
        res = cast(org, ang)
        same = ref is None or (np.array_equal(res[0], ref[0]) and np.array_equal(res[1], ref[1]))
        ref = ref or res
        hits = np.isfinite(res[0]).mean() * 100
        lines.append(f"| {name} | {mode} | {t_one * 1e3:.2f} ms | {t_all:.3f} s "
                     f"({t_all / len(ang) * 1e9:.0f} ns/ray), hits {hits:.1f} %, "
                     f"identical to plain: {same} |")  # fmt: skip
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, default=ROOT.parent / "shared/datasets/cvssp-ba00")
    parser.add_argument("--report", type=Path, default=None, help="write a markdown report here")
    args = parser.parse_args()
    rows = ["| map | mode | 361 rays (median of 30) | 361,000 rays (median of 3) |",
            "|---|---|---|---|"]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        if (args.dataset / "map").is_dir():
            m = import_cvssp(args.dataset, Path(tmp) / "cvssp")
            rows += bench_map("CVSSP BA00 (943 x 936)", m, args.dataset)
        rows += bench_map("hotel (800 x 300)", make_hotel(seed=0), None)
    env = (f"- Machine: {platform.machine()}, {os.cpu_count()} cores ({platform.processor() or 'n/a'}), "
           f"{platform.system()} {platform.release()}\n- Python {platform.python_version()}, "
           f"numpy {np.__version__}, scipy {scipy.__version__} (scipy only for the EDT)\n"
           f"- Date: {datetime.date.today()}")  # fmt: skip
    text = "\n".join(rows)
    print(env + "\n\n" + text)
    if args.report:
        args.report.write_text(_report(env, text), encoding="utf-8")
    return 0


def _report(env: str, table: str) -> str:
    return f"""# Ray casting benchmark

## Environment
{env}

## Setup
`raspectloc_common.raycast.cast_grid` (exact first-hit grid traversal, numpy, vectorised over
rays). 361 bearings at 1 degree, max range 12 m. CVSSP: 1000 ray origins drawn from tour 0
ground-truth poses + N(0, 0.3 m), kept in free cells; hotel: 1000 random free cells. One scan =
the first 361 rays. "Jumps" skip free space by the clearance minus sqrt(2) cells; the benchmark
checks the hits equal plain traversal exactly. The clearance is computed once per map (cached
by `MaterialMap`), so it is listed separately.

## Results
{table}

## How to reproduce
    /work/venv/bin/python benchmarks/raycast.py --report benchmarks/reports/2026-12-14-raycast.md
"""


if __name__ == "__main__":
    sys.exit(main())
