"""Tables, setup notes and plots of ``raspectloc bench accuracy``, from its result rows.

A row is one run's JSON line (see ``accuracy.result_row``): preset, tour, seed, config, ATE and
RPE statistics, per-update errors. Everything here is plain data in, markdown lines or PNG
files out, so it is tested without the dataset.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from services.bench.report import markdown_table, median_spread

Row = dict[str, Any]

FUNCTIONS = ("modl2", "sam", "kl", "wasserstein", "slk")
FUNCTION_NAMES = {"modl2": "Mod.L2", "sam": "SAM", "kl": "KL", "wasserstein": "Wasserstein",
                  "slk": "SLK"}  # fmt: skip
WEIGHTS = ((0.2, 0.8), (0.4, 0.6), (0.5, 0.5), (0.6, 0.4), (0.8, 0.2))
RANGE_ONLY = "range only (AMCL)"


def weight_name(eps_range: float, eps_material: float) -> str:
    """Configuration name of a weight pair, e.g. ``weights 0.2/0.8``."""
    return f"weights {eps_range:g}/{eps_material:g}"


COMBINED = weight_name(0.5, 0.5)
MATERIALS = "materials/modl2"
SUM_OF_CUBES = "materials/modl2 sum-of-cubes"
BASELINES = ((RANGE_ONLY, "range only (AMCL)"), (COMBINED, "combined 0.5/0.5 (Mod.L2)"),
             (MATERIALS, "materials only (Mod.L2)"),
             (SUM_OF_CUBES, "materials only (Mod.L2), AMCL's sum of cubes"))  # fmt: skip

# ATE RMSE [m] the paper reports on this floor (dataset README); nothing else is in our
# reference data. "combined" is given without its weights: it is set beside 0.5/0.5.
PAPER_ATE_RMSE = {"materials/slk": 0.18, "materials/modl2": 0.14, "materials/wasserstein": 0.17,
                  "materials/kl": 0.15, "materials/sam": 0.18, RANGE_ONLY: 0.24,
                  COMBINED: 0.18}  # fmt: skip
NA = "n/a"
ATE_STATS = (("RMSE", "rmse"), ("mean", "mean"), ("median", "median"), ("SD", "std"),
             ("min", "min"), ("max", "max"))  # fmt: skip
RPE_STATS = (("RMSE", "rmse"), ("mean", "mean"), ("median", "median"), ("SD", "std"),
             ("max", "max"))  # fmt: skip
DIGITS = 4


def paper(config: str) -> str:
    """The paper's ATE RMSE for ``config`` as text, or ``n/a``."""
    value = PAPER_ATE_RMSE.get(config)
    return NA if value is None else f"{value:.2f}"


def sort_rows(rows: list[Row], configs: Sequence[Any], presets: Sequence[str]) -> list[Row]:
    """Rows in report order: preset, tour, seed, configuration (as in ``configs``)."""
    order = {c.name: k for k, c in enumerate(configs)}
    return sorted(rows, key=lambda r: (list(presets).index(r["preset"]), r["tour"], r["seed"],
                                       order.get(r["config"], len(order))))  # fmt: skip


def values(rows: list[Row], preset: str, config: str, tour: int, get: Callable[[Row], Any]) -> list:
    """``get(row)`` of every seed's run of (preset, config, tour), Nones dropped."""
    out = [get(r) for r in rows if (r["preset"], r["config"], r["tour"]) == (preset, config, tour)]
    return [v for v in out if v is not None]


def _stat(*path: str) -> Callable[[Row], Any]:
    def get(row: Row) -> Any:
        value: Any = row
        for key in path:
            if value is None:
                return None
            value = value[key]
        return value

    return get


def cell(rows: list[Row], preset: str, config: str, tour: int, *path: str) -> str:
    """``median (min-max)`` over seeds of the statistic at ``path`` of the row."""
    return median_spread(values(rows, preset, config, tour, _stat(*path)), DIGITS)


def _present(rows: list[Row], preset: str, names: Sequence[str]) -> list[str]:
    have = {r["config"] for r in rows if r["preset"] == preset}
    return [n for n in names if n in have]


def _tours(rows: list[Row], preset: str, config: str | None = None) -> list[int]:
    return sorted({r["tour"] for r in rows if r["preset"] == preset
                   and (config is None or r["config"] == config)})  # fmt: skip


def function_tables(rows: list[Row], preset: str) -> list[str]:
    """Per tour: ATE and RPE statistics per similarity function, materials only."""
    names = _present(rows, preset, [f"materials/{f}" for f in FUNCTIONS])
    out: list[str] = []
    for tour in _tours(rows, preset, names[0]) if names else []:
        head = ["function", *(s for s, _ in ATE_STATS[:1]), "RMSE (paper)",
                *(s for s, _ in ATE_STATS[1:]), "others (paper)", "aligned RMSE"]  # fmt: skip
        body = [[FUNCTION_NAMES[n.split("/")[1]], cell(rows, preset, n, tour, "ate", "rmse"),
                 paper(n), *(cell(rows, preset, n, tour, "ate", k) for _, k in ATE_STATS[1:]),
                 NA, cell(rows, preset, n, tour, "ate_aligned", "rmse")] for n in names]  # fmt: skip
        out += [f"**Tour {tour}: ATE [m]** (unaligned; median over seeds, min-max)", ""]
        out += [*markdown_table(head, body), ""]
        head = ["function", *(f"transl. {s} [m]" for s, _ in RPE_STATS),
                *(f"rot. {s} [rad]" for s, _ in RPE_STATS), "paper"]  # fmt: skip
        body = [[FUNCTION_NAMES[n.split("/")[1]],
                 *(cell(rows, preset, n, tour, "rpe", "translation_m", k) for _, k in RPE_STATS),
                 *(cell(rows, preset, n, tour, "rpe", "rotation_rad", k) for _, k in RPE_STATS),
                 NA] for n in names]  # fmt: skip
        out += [f"**Tour {tour}: RPE per 1 m travelled**", "", *markdown_table(head, body), ""]
    return out or ["(no materials-only runs)"]


def weight_table(rows: list[Row], preset: str) -> list[str]:
    """ATE RMSE per weight pair eps_R / eps_m (Mod.L2, ranges simulated), one column per tour."""
    names = _present(rows, preset, [weight_name(r, m) for r, m in WEIGHTS])
    if not names:
        return ["(no weight runs: --no-weights)"]
    tours = _tours(rows, preset, COMBINED) or _tours(rows, preset, names[0])
    head = ["eps_R / eps_m", *(f"tour {t}" for t in tours), "paper"]
    body = [[n.split()[1], *(cell(rows, preset, n, t, "ate", "rmse") for t in tours), paper(n)]
            for n in names]  # fmt: skip
    return ["ATE RMSE [m], unaligned, median over seeds (min-max). Material term Mod.L2; "
            "ranges simulated (sigma from the preset) for every row.", "",
            *markdown_table(head, body)]  # fmt: skip


def baseline_tables(rows: list[Row], preset: str) -> list[str]:
    """Range only, combined 0.5/0.5 and materials only: unaligned ATE RMSE, then aligned."""
    have = set(_present(rows, preset, [n for n, _ in BASELINES]))
    present = [(n, label) for n, label in BASELINES if n in have]
    if not present:
        return ["(no baseline runs)"]
    tours = sorted({t for n, _ in present for t in _tours(rows, preset, n)})
    out: list[str] = []
    for title, key in (("ATE RMSE [m], unaligned (primary)", "ate"),
                       ("ATE RMSE [m], aligned (secondary)", "ate_aligned"),
                       ("final position error [m]", None)):  # fmt: skip
        head = ["baseline", *(f"tour {t}" for t in tours), *(["paper"] if key == "ate" else [])]
        body = [[label, *(cell(rows, preset, n, t, key, "rmse") if key else
                          cell(rows, preset, n, t, "final_error_m") for t in tours),
                 *([paper(n)] if key == "ate" else [])] for n, label in present]  # fmt: skip
        out += [f"**{title}**", "", *markdown_table(head, body), ""]
    return out


def setup_lines(rows: list[Row], args: Any, configs: Sequence[Any], elapsed: float,
                raw: Path) -> list[str]:  # fmt: skip
    """The Setup section: map, presets, particles, start, tours, seeds, configurations, timing."""
    from raspectloc_common.config import to_mapping
    from raspectloc_common.experiment import filter_params_for
    from raspectloc_common.sim.presets import load_preset

    durations = {t: values(rows, rows[0]["preset"], rows[0]["config"], t, _stat("tour_duration_s"))
                 for t in sorted({r["tour"] for r in rows})} if rows else {}  # fmt: skip
    lines = [
        f"- map: CVSSP BA00 imported from `{args.dataset}` (`raspectloc_common.cvssp.import_cvssp`,"
        " interp512 spectra) into a temporary folder",
        "- **world = map**: the simulator casts its rays in the filter's own map (a self-consistent "
        "simulation; `raspectloc bench world` runs worlds that differ from the map). These numbers "
        "are not comparable with the paper's, whose readings came from a world that disagreed with "
        "its map",
        *(f"- preset `{p}`: {load_preset(p).description} (`raspectloc_common/sim/presets/{p}.yaml`)"
          for p in args.presets),
        f"- {args.particles} particles; start: the truth's first pose plus a seeded offset, particles "
        "spread with sigma 2 m, 2 m, 2 rad (x, y, yaw)",
        f"- tours {args.tours} (" + ", ".join(f"tour {t}: {v[0]:.1f} s" for t, v in durations.items()
                                              if v) + f"), seeds {args.seeds}"
        + (f", each tour cut to its first {args.duration_s:g} s" if args.duration_s else ""),
        "- configurations: " + ", ".join(f"`{c.name}`" for c in configs)
        + (f"; the weight sweep on tours {args.weight_tours}, the baselines on every tour"
           if not args.no_weights and args.weight_tours != args.tours else ""),
        f"- {len(rows)} runs in {elapsed / 60:.1f} min with {args.workers} worker processes",
        "- ATE: unaligned position error at every filter update, including the convergence from the "
        "coarse start (the truth interpolated at the update stamps); aligned ATE (least-squares SE(2) "
        "first) is secondary. RPE: pose pairs 1 m of travel apart along the truth (Sturm et al.)",
        "- every cell: median over the seeds (min-max over the seeds)",
        f"- raw results (one JSON line per run, per-update errors `t`, `errors`): `{raw.name}`",
        "- paper column: the paper's ATE RMSE (dataset README), one number per configuration, from the "
        "authors' implementation on their recorded runs of these tours; the reference data holds no other "
        "statistic of the paper, so every other paper cell is n/a. Our probe is simulated (noisy spectra "
        "from the preset), so compare magnitudes, not digits",
    ]  # fmt: skip
    for p in args.presets:
        base = to_mapping(filter_params_for(load_preset(p), particles=args.particles))
        lines.append(f"- `{p}` filter parameters before the per-configuration overrides: "
                     f"`{json.dumps(base, default=str)}`")  # fmt: skip
    return lines


def sections(rows: list[Row], args: Any, configs: Sequence[Any], elapsed: float, raw: Path,
             pngs: Sequence[Path], command: str) -> list[tuple[str, list[str]]]:  # fmt: skip
    """(heading, lines) of every report section after the environment."""
    out = [("Setup", setup_lines(rows, args, configs, elapsed, raw))]
    for p in args.presets:
        out.append(
            (f"`{p}` preset: per similarity function, materials only", function_tables(rows, p))
        )
        if not args.no_weights:
            out.append((f"`{p}` preset: weight configurations", weight_table(rows, p)))
        out.append((f"`{p}` preset: baselines", baseline_tables(rows, p)))
    if pngs:
        out.append(("Plots", [f"![{p.stem}]({p.name})" for p in pngs]))
    out.append(("How to reproduce", ["    " + command]))
    return out


def _curves(rows: list[Row], preset: str, config: str, tours: Sequence[int]) -> list:
    return [(r["t"], r["errors"]) for r in rows
            if r["preset"] == preset and r["config"] == config and r["tour"] in tours]  # fmt: skip


def make_plots(rows: list[Row], report: Path, presets: Sequence[str]) -> list[Path]:
    """ATE against time per function, error over each tour, convergence, ATE against eps_R."""
    from services.bench import plots

    preset = presets[0]
    functions = _present(rows, preset, [f"materials/{f}" for f in FUNCTIONS])
    baselines = [(n, label) for n, label in BASELINES if n in _present(rows, preset, [n])]
    tours = _tours(rows, preset)
    out = []
    if functions:
        series = {
            FUNCTION_NAMES[n.split("/")[1]]: _curves(rows, preset, n, tours[:1]) for n in functions
        }
        out.append(plots.error_curves_png(plots.plot_path(report, "ate-vs-time"), [(
            f"ATE against time, materials only, {preset} preset, tour {tours[0]} (median over seeds)",
            series)], log=True))  # fmt: skip
    if baselines:
        panels = [
            (
                f"{preset} preset, tour {t}: error over the tour (median over seeds)",
                {label: _curves(rows, preset, n, [t]) for n, label in baselines},
            )
            for t in tours
        ]
        out.append(
            plots.error_curves_png(plots.plot_path(report, "error-over-tour"), panels, log=True)
        )
    names = [*functions, *(n for n, _ in baselines if n not in functions)]
    if names:
        panels = [
            (
                f"{p} preset: convergence from the coarse start (median over tours and seeds)",
                {_label(n): _curves(rows, p, n, _tours(rows, p)) for n in names},
            )
            for p in presets
        ]
        xmax = min(60.0, max(r["t"][-1] for r in rows))
        out.append(plots.error_curves_png(plots.plot_path(report, "convergence"), panels,
                                          log=True, xmax=xmax, step=0.5))  # fmt: skip
    out += _weights_plot(rows, report, presets)
    return out


def _label(name: str) -> str:
    function = name.removeprefix("materials/")
    if function in FUNCTION_NAMES:
        return f"materials only, {FUNCTION_NAMES[function]}"
    return dict(BASELINES).get(name, name)


def _weights_plot(rows: list[Row], report: Path, presets: Sequence[str]) -> list[Path]:
    import statistics

    from services.bench import plots

    pairs = [(0.0, MATERIALS), *((r, weight_name(r, m)) for r, m in WEIGHTS), (1.0, RANGE_ONLY)]
    series = {}
    for p in presets:
        for t in _tours(rows, p, COMBINED):
            pts = [(x, values(rows, p, n, t, _stat("ate", "rmse"))) for x, n in pairs]
            pts = [(x, statistics.median(v)) for x, v in pts if v]
            series[f"{p}, tour {t}"] = ([x for x, _ in pts], [y for _, y in pts])
    if not series:
        return []
    return [plots.xy_png(plots.plot_path(report, "weights"), series, xlabel="eps_R (eps_m = 1 - eps_R)",
                         ylabel="ATE RMSE [m] (median over seeds)", logy=True,
                         title="ATE against the range weight (0: materials only, 1: range only)")]  # fmt: skip
