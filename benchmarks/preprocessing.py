"""Benchmark: Preprocessor.apply on (361, 512) simulated probe scans, time and classification
accuracy per implementation (numpy / numba kernels) and modpoly iteration setting.

Inputs are built from the dataset: the CVSSP map imported into a temporary folder, the first
100 s of groundtruth/tour0.tum, and Scenario scans with the ``paper`` preset (seed 0). Accuracy:
the fraction of readings whose most likely library spectrum (argmax of each similarity's
likelihood against the library preprocessed the same way) is the reading's true material.

Usage: /work/venv/bin/python benchmarks/preprocessing.py [DATASET] [--scans N] [--repeats N]
           [--out REPORT.md]
DATASET defaults to ../shared/datasets/cvssp-ba00.
"""

from __future__ import annotations

import os

# One BLAS thread, as the localiser runs (see benchmarks/similarity.py for why).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import contextlib
import datetime
import platform
import statistics
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numba
import numpy as np
import pybaselines

from raspectloc_common import _spectra_kernels
from raspectloc_common.cvssp import import_cvssp
from raspectloc_common.sim.presets import load_preset
from raspectloc_common.sim.scenario import Scenario
from raspectloc_common.similarity import FUNCTIONS, Similarity
from raspectloc_common.spectra import (
    BaselineParams,
    PreprocessingParams,
    Preprocessor,
    SpectralAxis,
    despike,
)
from raspectloc_common.trajectory import read_tum

ROOT = Path(__file__).resolve().parents[1]
TRUTH_LINES = 3000  # first 100 s of tour0 at 30 Hz
RESID_BOUND = 0.04  # fluorescence residual allowed by the test of the default


@dataclass(frozen=True)
class Setting:
    kernels: bool  # numba kernels (False: the numpy fallback)
    max_iter: int
    tol: float

    def label(self) -> str:
        return f"{'numba' if self.kernels else 'numpy'}, max_iter {self.max_iter}, tol {self.tol:g}"


SETTINGS = [
    Setting(False, 100, 1e-3),  # the previous default
    Setting(False, 5, 1e-3),
    *(Setting(True, it, 1e-3) for it in (1, 2, 3, 5, 8, 10, 20, 50, 100)),
    Setting(True, 100, 1e-2),
    Setting(True, 10, 1e-2),
]


@contextlib.contextmanager
def kernels(enabled: bool):
    saved = _spectra_kernels.available
    _spectra_kernels.available = saved and enabled
    try:
        yield
    finally:
        _spectra_kernels.available = saved


def build_inputs(dataset: Path, n_scans: int, tmp: Path):
    """(map, scans): the imported map and ``n_scans`` scans spread over the first 100 s."""
    m = import_cvssp(dataset, tmp / "map")
    lines = (dataset / "groundtruth" / "tour0.tum").read_text().splitlines(keepends=True)
    (tmp / "truth.tum").write_text("".join(lines[:TRUTH_LINES]))
    sc = Scenario.build(m, read_tum(tmp / "truth.tum"), load_preset("paper"), 0)
    picks = np.linspace(0, len(sc) - 1, n_scans).round().astype(int)
    scans = []
    for i in picks:
        s = sc.scan(int(i))
        scans.append((s.spectra[s.has_spectrum], s.truth_material[s.has_spectrum]))
    return m, scans


def timed(fn, repeats: int) -> list[float]:
    fn()  # warm-up (and numba compilation when the cache is cold)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def run_setting(s: Setting, m, scans, repeats: int) -> dict:
    params = replace(
        PreprocessingParams(), baseline=replace(BaselineParams(), max_iter=s.max_iter, tol=s.tol)
    )
    with kernels(s.kernels):
        pp = Preprocessor(params, m.axis)
        lib = pp.apply(m.spectra)
        times, outs = [], []
        for x, _ in scans:
            times += timed(lambda x=x: pp.apply(x), repeats)
            outs.append(pp.apply(x))
    acc = {}
    for name in FUNCTIONS:
        sim = Similarity(name, lib, m.axis)
        ok = tot = 0
        for y, (_, truth) in zip(outs, scans, strict=True):
            good = y.sum(axis=1) > 0
            ok += int((sim.likelihood(y[good]).argmax(axis=1) == truth[good]).sum())
            tot += int(good.size)  # an all-zero reading counts as misclassified
        acc[name] = ok / tot
    resid = fluorescence_residual(s)
    return {"ms": 1e3 * statistics.median(times), "acc": acc, "outs": outs, "resid": resid}


def fluorescence_residual(s: Setting) -> float:
    """RMS of (mean of 20 preprocessed rows - true peaks) / peak height on the synthetic
    set of tests/raspectloc_common/test_spectra.py (three Lorentzian peaks on a broad
    background 4x their height, Poisson noise; 256 bins): how well the baseline is removed."""
    axis = SpectralAxis.linear(100.0, 1300.0, 256)
    x, u = axis.wavenumbers, np.linspace(0.0, 1.0, axis.n)
    peaks = sum(1e4 / (1 + ((x - c) / 15.0) ** 2) for c in (400.0, 700.0, 1000.0))
    amp = 4 * peaks.max()
    fluo = amp * np.exp(-(((u - 0.7) / 0.6) ** 2)) + 0.25 * amp * u
    y = np.random.default_rng(3).poisson(peaks + fluo, (20, axis.n)).astype(float)
    base = BaselineParams(max_iter=s.max_iter, tol=s.tol)
    params = PreprocessingParams(baseline=base, clip_negative=False, normalise="none")
    with kernels(s.kernels):
        out = Preprocessor(params, axis).apply(y)
    return float(np.sqrt(np.mean((out.mean(axis=0) - peaks) ** 2)) / peaks.max())


def stage_times(m, scans, repeats: int) -> list[tuple[str, float, float]]:
    """Median ms of despike and of the default modpoly alone, numpy vs numba."""
    x = scans[0][0]
    pp = Preprocessor(PreprocessingParams(), m.axis)
    rows = []
    for label, fn in (
        ("despike", lambda: despike(x)),
        (f"modpoly baseline (max_iter {pp.params.baseline.iterations})", lambda: pp._baseline(x)),
    ):
        per = []
        for on in (False, True):
            with kernels(on):
                per.append(1e3 * statistics.median(timed(fn, repeats * 5)))
        rows.append((label, *per))
    return rows


def report(results, stages, n_readings: int, args) -> str:
    default = BaselineParams()
    ref = next(r for s, r in results if not s.kernels and s.max_iter == 100)
    lines = [
        f"# Preprocessing benchmark ({datetime.date.today().isoformat()})",
        "",
        "## Environment",
        "",
        f"- Machine: {platform.machine()}, {os.cpu_count()} cores (shared with other jobs), "
        f"{platform.platform()}",
        f"- Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
        f"pybaselines {pybaselines.__version__}, OPENBLAS_NUM_THREADS="
        f"{os.environ.get('OPENBLAS_NUM_THREADS')}",
        "",
        "## Setup",
        "",
        f"- {args.scans} scans of the `paper` preset (seed 0) over the first 100 s of tour0 on "
        f"the CVSSP map: {n_readings} readings in all, (361, 512) per scan.",
        "- Pipeline: default PreprocessingParams (despike, modpoly order "
        f"{default.poly_order}, clip, sum-normalise) with the max_iter / tol shown.",
        "- numba: the compiled per-row kernels (the fused pass); numpy: the fallback used "
        "without numba (the previous implementation: numpy despike, batched numpy modpoly).",
        f"- Time: median of {args.repeats} calls of Preprocessor.apply per scan, over all scans "
        "(the machine is shared with other jobs: expect +-10 %).",
        "- Accuracy: argmax of the likelihood against the library preprocessed the same way "
        "equals the true material.",
        "",
        "## Results",
        "",
        "| setting | apply [ms] | max abs diff vs numpy | fluor. residual | "
        + " | ".join(FUNCTIONS)
        + " |",
        "|---|---:|---:|---:|" + "---:|" * len(FUNCTIONS),
    ]
    for s, r in results:
        same = next(
            (q for t, q in results if not t.kernels and (t.max_iter, t.tol) == (s.max_iter, s.tol)),
            None,
        )
        diff = "" if same is None or not s.kernels else f"{_max_diff(r, same):.1e}"
        mark = (
            " (default)"
            if s.kernels and (s.max_iter, s.tol) == (default.iterations, default.tol)
            else ""
        )
        accs = " | ".join(f"{r['acc'][f]:.4f}" for f in FUNCTIONS)
        lines.append(f"| {s.label()}{mark} | {r['ms']:.2f} | {diff} | {r['resid']:.4f} | {accs} |")
    ok = [(s, r) for s, r in results if s.kernels and r["resid"] < RESID_BOUND]
    best_s, best = max(ok, key=lambda sr: (statistics.mean(sr[1]["acc"].values()), -sr[1]["ms"]))
    lines += [
        "",
        f"Previous default (numpy, max_iter 100): {ref['ms']:.1f} ms.",
        "",
        "## Choice of the default",
        "",
        f"Rule: among the settings whose fluorescence residual stays below {RESID_BOUND} (the "
        "bound of tests/raspectloc_common/test_spectra.py::test_default_removes_broad_"
        "fluorescence), the highest mean accuracy over the five functions, then the fastest. "
        f"Here: {best_s.label()} ({best['ms']:.2f} ms, mean accuracy "
        f"{statistics.mean(best['acc'].values()):.4f}); the default in BaselineParams is "
        f"max_iter {default.iterations}, tol {default.tol:g}.",
        "",
        "Fewer refits score higher because the fit then stays above part of each library "
        "spectrum's own broad background, which the simulated readings share exactly (the "
        "probe simulator draws every reading from the raw library spectrum plus a random "
        "fluorescence term); with fewer than 3 refits the random term is no longer removed "
        "to the bound. Real readings may favour more refits: re-measure on recorded data.",
        "",
        "Stages alone on one scan (median ms):",
        "",
        "| stage | numpy | numba |",
        "|---|---:|---:|",
        *(f"| {label} | {a:.2f} | {b:.2f} |" for label, a, b in stages),
        "",
        "## How to reproduce",
        "",
        "```",
        "/work/venv/bin/python benchmarks/preprocessing.py ../shared/datasets/cvssp-ba00 "
        f"--scans {args.scans} --repeats {args.repeats}",
        "```",
        "",
    ]
    return "\n".join(lines)


def _max_diff(a: dict, b: dict) -> float:
    return max(float(np.abs(x - y).max()) for x, y in zip(a["outs"], b["outs"], strict=True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", nargs="?", default=str(ROOT.parent / "shared/datasets/cvssp-ba00"))
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None, help="write the report here (default: print it)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        m, scans = build_inputs(Path(args.dataset), args.scans, Path(tmp))
    results = []
    for s in SETTINGS:
        results.append((s, run_setting(s, m, scans, args.repeats)))
        r = results[-1][1]
        accs = " ".join(f"{f} {r['acc'][f]:.4f}" for f in FUNCTIONS)
        print(f"{s.label():35s} {r['ms']:7.2f} ms  resid {r['resid']:.4f}  {accs}", flush=True)
    text = report(results, stage_times(m, scans, args.repeats), sum(len(t) for _, t in scans), args)
    if args.out:
        Path(args.out).write_text(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
