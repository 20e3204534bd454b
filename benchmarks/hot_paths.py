"""Benchmark: the filter's compiled hot paths against the forms they replace.

Each row times one step of a filter update on real inputs: a CVSSP tour-0 scan (361 spectra x
512 bins, `paper` preset, simulated, world = map) against the map's 8 library spectra, and
particle sets of 1,000 and 100,000 poses about a point of the corridor, against the form that
ran before (the report's Setup says which per step); both give the same results
(tests/raspectloc_common: the compiled-vs-numpy tests). Per row: the minimum and the median of ``--repeats`` calls after a warm-up, on one
thread and on numba's default (every core).

Run:  .venv/bin/python benchmarks/hot_paths.py --dataset ../shared/datasets/cvssp-ba00
          [--report benchmarks/reports/YYYY-MM-DD-hot-paths.md]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numba
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from raspectloc_common import _similarity_kernels, _spectra_kernels  # noqa: E402
from raspectloc_common.mcl import _kernels  # noqa: E402
from services.bench.report import Report, markdown_table, source_commit  # noqa: E402


def timed(call: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(min, median) wall time of ``call()`` [ms] over ``repeats`` calls after one warm-up."""
    call()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times), 1e3 * float(np.median(times))


class Forms:
    """Switch the numpy forms on (numba's kernels off) for a block, as the tests do."""

    modules = (_kernels, _spectra_kernels, _similarity_kernels)

    def __init__(self, compiled: bool) -> None:
        self.compiled = compiled

    def __enter__(self) -> None:
        self.saved = [m.available for m in self.modules]
        for m in self.modules:
            m.available = self.compiled and m.available

    def __exit__(self, *exc: object) -> None:
        for m, value in zip(self.modules, self.saved, strict=True):
            m.available = value


def cases(
    dataset: Path,
) -> list[tuple[str, str, Callable[[], object], Callable[[], object], bool]]:
    """(step, size, numpy form, compiled form, whether the numpy form keeps the kernels it
    called before) per row."""
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.experiment import filter_params_for
    from raspectloc_common.mcl.estimate import PoseEstimate, analyse_modes
    from raspectloc_common.mcl.motion import OdometryMotionModel
    from raspectloc_common.mcl.panorama import PanoramaCache
    from raspectloc_common.mcl.resampling import low_variance_resample, normalise_log_weights
    from raspectloc_common.sim.presets import load_preset
    from raspectloc_common.sim.scenario import Scenario
    from raspectloc_common.similarity import FUNCTIONS, Similarity
    from raspectloc_common.spectra import PreprocessingParams, Preprocessor
    from raspectloc_common.trajectory import read_tum

    grid = import_cvssp(dataset, Path(tempfile.mkdtemp(prefix="raspectloc-hot-")) / "cvssp")
    truth = read_tum(dataset / "groundtruth" / "tour0.tum")
    preset = load_preset("paper")
    scenario = Scenario.build(grid, truth.between(truth.stamps[0], truth.stamps[0] + 20.0), preset, 0)
    counts = np.ascontiguousarray(scenario.scan(3).spectra, dtype=np.float64)
    pre = Preprocessor(PreprocessingParams(), grid.axis)
    processed = pre.apply(counts)
    library = pre.apply(np.array(grid.spectra))
    out: list = []
    for name in FUNCTIONS:
        sim = Similarity(name, library, grid.axis, filter_params_for(preset).similarity)
        # Before: numpy transforms around the compiled pairwise kernels (W1, Mod.L2).
        out.append((f"similarity likelihood: {name}", "361 x 8",
                    lambda s=sim: s._likelihood_numpy(processed),
                    lambda s=sim: s.likelihood(processed, validate=False), True))  # fmt: skip
    out.append(("signal rows (numpy any/all / one compiled pass)", "361 x 512",
                lambda: np.any(processed > 0, axis=1) & np.all(np.isfinite(processed), axis=1),
                lambda: _spectra_kernels.signal_mask(processed), True))  # fmt: skip
    qt = pre._baseline.qt
    padded = np.vstack([qt, np.zeros((1, qt.shape[1]))])  # the same baseline, generic loops
    it, tol = pre.params.baseline.iterations, pre.params.baseline.tol
    out.append(("modpoly baseline (generic loops, qt padded to 7 rows / six-row passes)",
                "361 x 512", lambda: _spectra_kernels.modpoly_rows(counts, padded, it, tol),
                lambda: _spectra_kernels.modpoly_rows(counts, qt, it, tol), True))  # fmt: skip
    rng = np.random.default_rng(0)
    model = OdometryMotionModel()
    bearings = np.ascontiguousarray(scenario.scan(3).bearings, dtype=np.float64)
    for n in (1000, 100_000):
        poses = rng.normal([20.0, 10.0, 0.3], [0.3, 0.3, 0.1], (n, 3))
        weights = rng.uniform(0.5, 1.0, n)
        out.append(("pose estimate (analyse_modes, one cluster)", f"{n:,}",
                    lambda p=poses, w=weights: analyse_modes(p, w),
                    lambda p=poses, w=weights: analyse_modes(p, w), False))  # fmt: skip
        args = (poses, np.zeros(3), np.array([0.05, 0.01, 0.02]))
        out.append(("motion sample", f"{n:,}",
                    lambda a=args: model.sample(*a, np.random.default_rng(1)),
                    lambda a=args: model.sample(*a, np.random.default_rng(1)), False))  # fmt: skip
        params = filter_params_for(preset)
        cache = PanoramaCache(grid, params.panorama_bins, params.max_range)
        cache.slots(poses[:, :2])  # cast once: the rows time the lookup
        out.append(("panorama slots (cells already cast)", f"{n:,}",
                    lambda c=cache, p=poses: c.slots(p[:, :2]),
                    lambda c=cache, p=poses: c.slots(p[:, :2]), False))  # fmt: skip
        table = rng.normal(size=(bearings.size, 9))
        for label, cloud in (("sigma 0.3 m / 0.1 rad", poses),
                             ("sigma 0.03 m / 0.01 rad, converged", rng.normal(
                                 [20.0, 10.0, 0.3], [0.03, 0.03, 0.01], (n, 3)))):  # fmt: skip
            slots = cache.slots(cloud[:, :2])
            yaws = np.ascontiguousarray(cloud[:, 2])
            args = (cache._material, slots, yaws, bearings, cache.bin_width, table)
            out.append((f"panorama sum, 361 bearings (a sum per particle / shared), {label}",
                        f"{n:,}", lambda a=args: _panorama_sum_per_particle(*a),
                        lambda a=args: _kernels.sum_panorama_simultaneous(*a), True))  # fmt: skip
        out.append(("low-variance resample", f"{n:,}",
                    lambda w=weights, k=n: low_variance_resample(w, k, np.random.default_rng(2)),
                    lambda w=weights, k=n: low_variance_resample(w, k, np.random.default_rng(2)),
                    False))  # fmt: skip
        log_w = np.log(weights) - 700.0
        out.append(("weight normalisation (np.logaddexp.reduce + exp / shifted by the largest)",
                    f"{n:,}", lambda lw=log_w: _normalised_before(lw),
                    lambda lw=log_w: normalise_log_weights(lw), True))  # fmt: skip
    # Panorama casts from cells near the route (CVSSP: 936 x 943 cells of 5.2 cm, 12 m range).
    free = grid.free_cells()
    near = np.abs(grid.cell_to_world(free) - [20.0, 10.0]).max(axis=1) < 3.0
    cells = np.ascontiguousarray(free[near][rng.choice(int(near.sum()), 500, replace=False)])
    bins, max_cells = 360, 12.0 / grid.resolution
    ranges, material = np.empty((500, bins)), np.empty((500, bins), dtype=np.int64)
    cast_args = (grid.material_id, cells, bins, 1e-7, max_cells, ranges, material)
    out.append(("panorama cast (occupancy + float64 clearance, cos/sin per ray / one-byte "
                "field, direction table)", "500 cells x 360 rays",
                lambda: _cast_panoramas_before(grid.occupied, grid._clearance(), *cast_args),
                lambda: _kernels.cast_panoramas(grid._traversal_field(), *cast_args), True))  # fmt: skip
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.02, 0.0], [0.0, 0.0, 0.01]])
    estimate = PoseEstimate(np.zeros(3), cov)
    out += _message_cases(scenario.scan(3), grid.axis, cov)
    out.append(("position std (numpy eigvalsh / closed form)", "one estimate",
                lambda: float(np.sqrt(max(np.linalg.eigvalsh(cov[:2, :2]).max(), 0.0))),
                lambda: estimate.position_std, True))  # fmt: skip
    return out


@numba.njit(cache=True)
def _cast_one_before(occupied, clearance, x, y, dx, dy, max_cells):
    """_kernels._cast_one before 2026-12-18: the occupancy grid and the float64 clearance."""
    h, w = occupied.shape
    sx, sy = (1 if dx > 0 else -1), (1 if dy > 0 else -1)
    t, ix, iy = 0.0, int(np.floor(x)), int(np.floor(y))
    while True:
        if ix < 0 or iy < 0 or ix >= w or iy >= h:
            return -1.0, -1, -1
        if occupied[iy, ix]:
            return t, ix, iy
        jump = clearance[iy, ix] - np.sqrt(2.0) - 0.01
        if jump >= 1.0:
            t += jump
            if t > max_cells:
                return -1.0, -1, -1
            ix, iy = int(np.floor(x + t * dx)), int(np.floor(y + t * dy))
            continue
        tx = ((ix + (sx > 0)) - x) / dx if dx != 0.0 else np.inf
        ty = ((iy + (sy > 0)) - y) / dy if dy != 0.0 else np.inf
        if tx < ty:
            t, ix = tx, ix + sx
        elif ty < tx:
            t, iy = ty, iy + sy
        else:
            t, ix, iy = tx, ix + sx, iy + sy
        if t > max_cells:
            return -1.0, -1, -1


@numba.njit(cache=True, parallel=True)
def _cast_panoramas_before(occupied, clearance, material_id, cells, bins, angle_offset, max_cells,
                           ranges_out, material_out):  # fmt: skip
    """_kernels.cast_panoramas before 2026-12-18 (a cos and a sin per ray)."""
    step = 2.0 * np.pi / bins
    for k in numba.prange(cells.shape[0]):
        x, y = cells[k, 0] + 0.5, cells[k, 1] + 0.5
        for b in range(bins):
            a = b * step + angle_offset
            t, ix, iy = _cast_one_before(occupied, clearance, x, y, np.cos(a), np.sin(a),
                                         max_cells)  # fmt: skip
            ranges_out[k, b] = t
            material_out[k, b] = material_id[iy, ix] if ix >= 0 else -1


@numba.njit(cache=True, parallel=True)
def _panorama_sum_per_particle(panorama, slots, yaws, bearings, bin_width, table):
    """sum_panorama_simultaneous before 2026-12-18: every particle summed on its own."""
    bins = panorama.shape[1]
    pos = _kernels._bearing_positions(bearings, bin_width, bins)
    out = np.empty(slots.shape[0])
    for i in numba.prange(slots.shape[0]):
        s = slots[i]
        if s < 0:
            out[i] = _kernels._no_cell_sum(table)
        else:
            out[i] = _kernels._panorama_row_sum(
                panorama[s], _kernels._yaw_position(yaws[i], bin_width, bins), pos, table
            )
    return out


def _message_cases(readings, axis, cov) -> list:
    """The localiser's per-message work on the same scan as a ProbeScan of uint16 counts: its
    decode, its bounds check, and building a PoseEstimate (50 a second per robot)."""
    from raspectloc_common import codec
    from raspectloc_common import messages as m
    from services.localiser.feeder import scan_problem

    spectra = m.integer_counts(np.where(readings.has_spectrum[:, None], readings.spectra, 0.0)
                               .astype(np.float32))  # fmt: skip
    scan = m.ProbeScan(stamps_ns=(readings.stamps * 1e9).astype(np.int64),
                       bearings=readings.bearings, ranges=readings.ranges, spectra=spectra,
                       has_spectrum=readings.has_spectrum, axis=axis, integration_time_s=0.1,
                       laser_power_mw=100.0)  # fmt: skip
    wire = codec._encode_counts(scan.spectra)

    def pose() -> m.PoseEstimate:
        return m.PoseEstimate(pose=m.Pose2D(1.0, 2.0, 0.3), covariance=cov, particle_count=1000,
                              converged=True, update_stamp_ns=1)  # fmt: skip

    def pose_before() -> m.PoseEstimate:
        saved, m._covariance = m._covariance, _covariance_before
        try:
            return pose()
        finally:
            m._covariance = saved

    return [
        ("scan counts decode, uint16 delta planes (transposing copy / shifts, zigzag in place)",
         f"{spectra.shape[0]} x {spectra.shape[1]}", lambda: _decode_counts_before(wire),
         lambda: codec._decode_counts(wire, "spectra"), True),
        ("scan bounds check (float64 copy and its absolute value / minimum and maximum)",
         f"{spectra.shape[0]} x {spectra.shape[1]}", lambda: _scan_problem_before(scan),
         lambda: scan_problem(scan), True),
        ("PoseEstimate built (np.allclose symmetry / one reduction)", "one message",
         pose_before, pose, True),
    ]  # fmt: skip


def _decode_counts_before(wire: dict) -> np.ndarray:
    """codec._decode_counts before 2026-12-18 (session 3), for its row."""
    planes = np.frombuffer(wire["data"], dtype=np.uint8).reshape(2, -1)
    words = np.ascontiguousarray(planes.T).view("<u2").reshape(wire["shape"])
    steps = (words >> 1) ^ (0 - (words & 1))
    return np.cumsum(steps, axis=1, dtype="<u2")


def _scan_problem_before(msg) -> str | None:
    """services.localiser.feeder.scan_problem before 2026-12-18 (session 3), for its row."""
    from services.localiser import feeder as f

    if msg.n_readings > f.MAX_READINGS:
        return "readings"
    if np.any(np.abs(msg.bearings) > f.MAX_ABS_ANGLE_RAD):
        return "bearings"
    if np.any(msg.ranges > f.MAX_RANGE_M):
        return "ranges"
    if msg.spectra.size:
        magnitude = np.abs(msg.spectra.astype(np.float64))
        tiny = (magnitude > 0) & (magnitude < np.finfo(np.float64).tiny)
        if float(magnitude.max()) > f.MAX_ABS_COUNTS or bool(tiny.any()):
            return "spectra"
    if max(abs(msg.axis.min), abs(msg.axis.max)) > f.MAX_ABS_WAVENUMBER:
        return "axis"
    return None


def _covariance_before(name: str, value) -> np.ndarray:
    """messages._covariance before 2026-12-18 (session 3): np.allclose for the symmetry."""
    from raspectloc_common import messages as m

    cov = m._array(name, value, "iuf", np.float64, 2)
    if cov.shape != (3, 3):
        raise ValueError(f"{name}: expected shape (3, 3), got {cov.shape}")
    m._finite(name, cov)
    scale = 1.0 + float(np.max(np.abs(cov)))
    if not np.allclose(cov, cov.T, rtol=0.0, atol=1e-9 * scale):
        raise ValueError(f"{name}: expected a symmetric matrix")
    if np.any(np.diag(cov) < 0):
        raise ValueError(f"{name}: variances (diagonal) must be >= 0")
    return cov


def _normalised_before(log_w: np.ndarray) -> tuple[float, np.ndarray]:
    """The weight normalisation of the filter before 2026-12-18 (for its row)."""
    total = float(np.logaddexp.reduce(log_w))
    return total, np.exp(log_w - total)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", type=Path, required=True, help="CVSSP BA00 dataset folder")
    parser.add_argument("--repeats", type=int, default=200, help="timed calls per row")
    parser.add_argument(
        "--report", type=Path,
        default=REPO / "benchmarks" / "reports" / f"{time.strftime('%Y-%m-%d')}-hot-paths.md",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if not _kernels.available:
        parser.error("numba is not installed: there is no compiled form to time")
    command = f".venv/bin/python benchmarks/hot_paths.py --dataset {args.dataset}"
    source_commit()
    cores = numba.config.NUMBA_NUM_THREADS
    rows = []
    for step, size, slow, fast, slow_keeps_kernels in cases(args.dataset):
        row = {"step": step, "size": size}
        for threads in sorted({1, cores}):
            numba.set_num_threads(threads)
            with Forms(compiled=slow_keeps_kernels):
                row[f"numpy_{threads}"] = timed(slow, args.repeats)
            with Forms(compiled=True):
                row[f"compiled_{threads}"] = timed(fast, args.repeats)
        rows.append(row)
        print(f"hot paths: {step} {size}: numpy {row['numpy_1'][1]:.3f} ms, compiled "
              f"{row['compiled_1'][1]:.3f} / {row[f'compiled_{cores}'][1]:.3f} ms", file=sys.stderr)  # fmt: skip
    numba.set_num_threads(cores)
    raw = args.report.with_suffix(".jsonl")
    raw.write_text("".join(json.dumps(r) + "\n" for r in rows))
    report = Report("The filter's compiled hot paths (benchmarks/hot_paths.py)", command)
    report.add("Setup", [
        "- inputs: scan 3 of CVSSP tour 0 (SIMULATED, world = map, `paper` preset, seed 0): "
        "361 spectra x 512 bins, raw counts for the baseline row, preprocessed for the "
        "similarity rows, against the map's 8 library spectra; particle sets: normal about "
        "(20, 10, 0.3) with sigma (0.3 m, 0.3 m, 0.1 rad), weights uniform in [0.5, 1]",
        "- before: the form that ran before this session's change. Similarity: the numpy "
        "transforms around the compiled pairwise kernels that W1 and Mod.L2 had; estimate, "
        "motion, slots, resample: the numpy code that still runs without numba (the kernels' "
        "`available` off); weight normalisation and position std: the code before 2026-12-18 "
        "(np.logaddexp.reduce and an exp; numpy's eigvalsh); panorama sum: a compiled sum per "
        "particle, the kernel's loop before particles shared sums (the same sums bit for bit), "
        "over the scan's 361 bearings and a random (361, 9) table; panorama cast: the kernel "
        "before 2026-12-18 (occupancy grid and float64 clearance, a cos and a sin per ray; the "
        "same rows, checked by hand on 7.2 M CVSSP rays; tests/raspectloc_common/mcl/"
        "test_panorama.py checks the kernel against the numpy traversal) from 500 free cells "
        "within 3 m of (20, 10); modpoly: the compiled generic loops with a zero basis row added "
        "(the same baseline through the loops that ran before, with 7 rows instead of 6, so "
        "an upper bound of their cost); the three message rows (no numba in either form): the "
        "scan as the probe sends it (uint16 counts in delta byte planes) decoded, bounds-checked "
        "as the localiser does on arrival, and a PoseEstimate built, each against the code "
        "before 2026-12-18's third session (copied into this script)",
        f"- per cell: min / median [ms] of {args.repeats} calls after a warm-up; threads: "
        f"numba's thread count (1, and {cores}: every core)",
        f"- raw results: `{raw.name}`",
    ])  # fmt: skip
    fmt = lambda t: f"{t[0]:.3f} / {t[1]:.3f}"  # noqa: E731
    report.add("Results", markdown_table(
        ["step", "size", "before, 1 thread", "now, 1 thread", f"now, {cores} threads",
         "speed-up (medians, 1 thread)"],
        [[r["step"], r["size"], fmt(r["numpy_1"]), fmt(r["compiled_1"]),
          fmt(r[f"compiled_{cores}"]), f"{r['numpy_1'][1] / r['compiled_1'][1]:.1f}x"]
         for r in rows]))  # fmt: skip
    report.add("How to reproduce", ["    " + command])
    print(f"wrote {report.write(args.report)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
