"""Benchmark: similarity functions (361 observations vs 8 and 1,000 library spectra, 512 bins)
and preprocessing of (361, 512) per baseline method, with each method's fluorescence removal.

Usage: /work/venv/bin/python benchmarks/similarity.py [--repeats N] [--out REPORT.md]
Needs the CVSSP dataset at ../shared/datasets/cvssp-ba00 (or RASPECTLOC_DATASET).
"""

from __future__ import annotations

import os

# One BLAS thread, as the localiser should run: with OpenBLAS's default 2 threads on this shared
# 2-core machine the (361, 512) @ (512, 8) products took 8.0 ms instead of 0.7 ms (thread
# wake-ups dominate such small products). Override by setting the variable before running.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import datetime
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import pybaselines
import scipy

from raspectloc_common import _similarity_kernels
from raspectloc_common.similarity import FUNCTIONS, Similarity, likelihood
from raspectloc_common.spectra import (
    BaselineParams,
    PreprocessingParams,
    Preprocessor,
    SpectralAxis,
)

ROOT = Path(__file__).resolve().parents[1]
BASELINES = [
    BaselineParams(method="none"),
    BaselineParams(method="modpoly", poly_order=3),
    BaselineParams(method="modpoly", poly_order=5),
    BaselineParams(method="asls", lam=1e5, p=0.01),
    BaselineParams(method="asls", lam=1e6, p=0.01),
    BaselineParams(method="airpls", lam=1e5),
    BaselineParams(method="snip", half_window=40),
]


def load_dataset() -> tuple[SpectralAxis, np.ndarray]:
    base = Path(os.environ.get("RASPECTLOC_DATASET", ROOT.parent / "shared/datasets/cvssp-ba00"))
    rows = [
        np.loadtxt(base / f"spectra/interp512/spec_{i}.csv", delimiter=",", usecols=(0, 1))
        for i in range(8)
    ]
    return SpectralAxis(rows[0][:, 0]), np.array([r[:, 1] for r in rows])


def noisy_readings(clean: np.ndarray, axis: SpectralAxis, k: int, rng) -> np.ndarray:
    """k readings cycling through the library: ~10,000 e- peaks, fluorescence 3x the peaks,
    Poisson shot noise, 10 e- read noise, one cosmic spike each (as in the tests)."""
    peak = clean / clean.max(axis=1, keepdims=True) * 10_000.0
    u = (axis.wavenumbers - axis.min) / (axis.max - axis.min)
    fluor = 30_000.0 * np.exp(-(((u - 0.7) / 0.6) ** 2)) + 8_000.0 * u
    truth = peak[np.arange(k) % len(peak)]
    counts = rng.poisson(truth + fluor).astype(np.float64) + rng.normal(0, 10.0, truth.shape)
    counts[np.arange(k), rng.integers(20, axis.n - 20, k)] += rng.uniform(2e4, 6e4, k)
    return counts, truth


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up (numba compile / cache load, BLAS threads)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def bench_similarity(axis, clean, repeats, rng) -> list[tuple]:
    obs = Preprocessor(PreprocessingParams(), axis).apply(noisy_readings(clean, axis, 361, rng)[0])
    rows = []
    for m in (8, 1000):
        lib = clean if m == 8 else np.abs(clean[np.arange(m) % 8] + rng.normal(0, 5, (m, axis.n)))
        lib = Preprocessor(PreprocessingParams(), axis).apply(lib)
        for name in FUNCTIONS:
            sim = Similarity(name, lib, axis)
            reps = repeats if m == 8 else max(3, repeats // 10)
            hot = median_ms(lambda s=sim: s.likelihood(obs), reps)
            fast = median_ms(lambda s=sim: s.likelihood(obs, validate=False), reps)
            wrap = median_ms(lambda n=name, b=lib: likelihood(n, obs, b, axis), reps)
            rows.append((m, name, hot, fast, wrap))
    return rows


def bench_preprocessing(axis, clean, repeats, rng) -> list[tuple]:
    counts, truth = noisy_readings(clean, axis, 361, rng)
    labels = np.arange(361) % 8
    rows = []
    for bl in BASELINES:
        pre = Preprocessor(PreprocessingParams(baseline=bl), axis)
        ms = median_ms(lambda p=pre: p.apply(counts), max(3, repeats // 10))
        raw = Preprocessor(PreprocessingParams(baseline=bl, normalise="none"), axis).apply(counts)
        rms = np.sqrt(np.mean((raw - truth) ** 2)) / 10_000.0
        lib = pre.apply(clean)
        obs = pre.apply(counts)
        hits = {
            f: int((Similarity(f, lib, axis).likelihood(obs).argmax(axis=1) == labels).sum())
            for f in FUNCTIONS
        }
        rows.append((bl, ms, rms, hits))
    return rows


def environment() -> str:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"- CPU: {cpu}, {os.cpu_count()} logical cores (shared with other jobs)\n"
        f"- Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"pybaselines {pybaselines.__version__}, numba "
        f"{_similarity_kernels.numba.__version__ if _similarity_kernels.available else 'absent'}\n"
        f"- OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}\n"
    )


def describe(bl: BaselineParams) -> str:
    extra = {
        "none": "",
        "modpoly": f"poly_order={bl.poly_order}",
        "asls": f"lam={bl.lam:g}, p={bl.p:g}",
        "airpls": f"lam={bl.lam:g}",
        "snip": f"half_window={bl.half_window}",
    }[bl.method]
    return f"{bl.method} {extra}".strip()


def report(sim_rows, pre_rows, repeats) -> str:
    out = [f"# Similarity functions and preprocessing benchmark ({datetime.date.today()})\n"]
    out += ["## Environment\n", environment()]
    out += [
        "## Setup\n",
        "- Axis: the dataset's interp512 grid (512 bins, 146.8-1284.8 cm^-1).",
        "- Observations: 361 readings cycling through the 8 dataset spectra scaled to 10,000 e- "
        "peaks, plus a fluorescence background (Gaussian bump 30,000 e- + slope 8,000 e-), "
        "Poisson shot noise, 10 e- Gaussian read noise and one cosmic spike each, then the "
        "default `PreprocessingParams()` (despike threshold 8, modpoly order 5, clip, sum).",
        "- Libraries: the 8 preprocessed dataset spectra; 1,000 = the 8 repeated with noise.",
        f"- Times: median over {repeats} calls (m = 8) or {max(3, repeats // 10)} (m = 1,000), "
        "after one warm-up call. `Similarity.likelihood` is the hot path (library work done "
        "once); `validate=False` skips the input checks; `likelihood()` rebuilds the library "
        "side on every call. Default `SimilarityParams()`.\n",
        "## Results: similarity, 361 observations x m library spectra, 512 bins\n",
        "| m | function | Similarity.likelihood [ms] | validate=False [ms] | likelihood() [ms] |",
        "|---|---|---|---|---|",
    ]
    out += [f"| {m} | {n} | {a:.2f} | {b:.2f} | {c:.2f} |" for m, n, a, b, c in sim_rows]
    out += [
        "\n## Results: preprocessing (361, 512) per baseline method\n",
        "Time is the whole `Preprocessor.apply` (despike, baseline, clip, sum normalisation). "
        "RMS is the residual against the true (noise-free, background-free) spectra, in units "
        "of the 10,000 e- peak, before normalisation (shot noise alone is ~0.02). The last "
        "columns count the 361 readings whose most likely library spectrum is their own.\n",
        "| baseline | time [ms] | residual RMS / peak | " + " | ".join(FUNCTIONS) + " |",
        "|---|---|---|" + "---|" * len(FUNCTIONS),
    ]
    for bl, ms, rms, hits in pre_rows:
        cells = " | ".join(str(hits[f]) for f in FUNCTIONS)
        out.append(f"| {describe(bl)} | {ms:.1f} | {rms:.4f} | {cells} |")
    out += [
        "\n## Notes\n",
        "- Default baseline: modpoly order 5. It is the fastest method that leaves only the "
        "shot-noise floor (~0.02 of the peak) and keeps every function's self-match, 361/361; "
        "order 3 and the Whittaker methods at these settings leave broad residue that "
        "Wasserstein-1 (mass transport over the whole axis) confuses with other spectra. "
        "asls/airpls/snip run pybaselines row by row and cost 4-7x more; a batched Whittaker "
        "solve (scipy solveh_banded on all rows stacked) took 15 ms per solve and was dropped.",
        "- Despiking: the Whitaker-Hayes medians cost ~12 ms of every row above ('none' row).",
        "- Wasserstein-1 and Mod.L2 use the numba kernels in raspectloc_common/"
        "_similarity_kernels.py; their numpy fallback (slabs of (k, m, n)) measured 6.2 and "
        "14.6 ms for 361 x 8 during development.",
        "- With OpenBLAS's default threads (2 here, shared) sam, kl and slk took 8.0 ms for "
        "361 x 8: small matrix products pay thread wake-ups. Run the localiser with "
        "OPENBLAS_NUM_THREADS=1 (or threadpoolctl).",
        "\n## How to reproduce\n",
        "    cd /work/main && /work/venv/bin/python benchmarks/similarity.py",
        "",
    ]
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks/reports/2026-12-14-similarity.md"
    )
    args = ap.parse_args()
    rng = np.random.default_rng(2023)
    axis, clean = load_dataset()
    sim_rows = bench_similarity(axis, clean, args.repeats, rng)
    pre_rows = bench_preprocessing(axis, clean, args.repeats, rng)
    text = report(sim_rows, pre_rows, args.repeats)
    args.out.write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
