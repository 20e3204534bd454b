"""The report of ``raspectloc bench global``: tables, findings, PNG curves and the JSON lines.

Every number in the markdown is computed here from the run records, which are also written
one per line to ``<report>.jsonl`` (so the tables can be checked against, or rebuilt from,
the raw runs). Spreads are over seeds: ``median (min-max)``; times and distances are over the
runs that converged (recovered), so read them beside the success count.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.bench.global_loc import CONVERGED_M, CVSSP_SECONDS, HOTEL_ROUTE, MODES, write_jsonl
from services.bench.kidnap import INJECTIONS, START_SIGMA
from services.bench.plots import figure
from services.bench.report import Report, markdown_table, median_spread

Record = dict[str, Any]
GLOBAL_HEADERS = (
    "map", "mode", "converged", "time to converge [s]", "distance to converge [m]",
    "final error [m]", "ended in the wrong room", "filter wall time per run [s] (shared machine)",
)  # fmt: skip
KIDNAP_HEADERS = (
    "map", "mode", "injection (alpha_slow/alpha_fast)", "tracking before the jump", "recovered",
    "time to recover [s]", "distance to recover [m]", "final error [m]",
)  # fmt: skip
# No wrong-room column for the kidnap: its route stays in the corridor, which place_name counts
# as one place, so the column would say "right room" 9 m from the robot.


def _select(records: list[Record], **match: Any) -> list[Record]:
    return [r for r in records if all(r[k] == v for k, v in match.items())]


def _count(rs: list[Record], key: str) -> str:
    return f"{sum(bool(r[key]) for r in rs)} / {len(rs)}"


def _wrong(rs: list[Record]) -> str:
    flags = [r["wrong_place"] for r in rs if r["wrong_place"] is not None]
    return f"{sum(flags)} of {len(flags)}" if flags else "-"


def global_rows(records: list[Record]) -> list[list[str]]:
    rows = []
    for where in _maps(records):
        for mode in [m for m in MODES if _select(records, kind="global", map=where, mode=m)]:
            rs = _select(records, kind="global", map=where, mode=mode)
            ok = [r for r in rs if r["converged"]]
            rows.append([
                where, MODES[mode][0], _count(rs, "converged"),
                median_spread([r["converged_time_s"] for r in ok], 1),
                median_spread([r["converged_distance_m"] for r in ok], 2),
                median_spread([r["final_error_m"] for r in rs]), _wrong(rs),
                median_spread([r["filter_wall_s"] for r in rs], 1),
            ])  # fmt: skip
    return rows


def kidnap_rows(records: list[Record]) -> list[list[str]]:
    rows = []
    for where in _maps(records):
        for mode in MODES:
            for name, rates in INJECTIONS.items():
                rs = _select(records, kind="kidnap", map=where, mode=mode, injection=name)
                if not rs:
                    continue
                ok = [r for r in rs if r["recovered"]]
                rows.append([
                    where, MODES[mode][0], f"{name} ({rates['alpha_slow']:g}/{rates['alpha_fast']:g})",
                    _count(rs, "tracking_before"), _count(rs, "recovered"),
                    median_spread([r["recovery_time_s"] for r in ok], 1),
                    median_spread([r["recovery_distance_m"] for r in ok], 2),
                    median_spread([r["final_error_m"] for r in rs]),
                ])  # fmt: skip
    return rows


def _maps(records: list[Record]) -> list[str]:
    return list(dict.fromkeys(r["map"] for r in records))


def findings(records: list[Record]) -> list[str]:
    """Plain statements computed from the records: the issue's bar, range against materials."""
    out = []
    for where in _maps(records):
        by = {m: _select(records, kind="global", map=where, mode=m) for m in MODES}
        n = {m: sum(r["converged"] for r in rs) for m, rs in by.items() if rs}
        if "materials" in n:
            total = len(by["materials"])
            verdict = "met" if n["materials"] >= 0.9 * total else "NOT met"
            out.append(
                f"- {where}: materials only converged in {n['materials']} of {total} seeds "
                f"(issue bar, at least 9 of 10: {verdict})."
            )
        for other in ("range", "combined"):
            if other in n and "materials" in n:
                cmp = _compare(n[other], n["materials"])
                out.append(
                    f"- {where}: {MODES[other][0]} converged in {n[other]} of {len(by[other])} "
                    f"({cmp} materials only).{_wrong_note(by[other])}"
                )
    out += _kidnap_findings(records)
    return out


def _compare(a: int, b: int) -> str:
    return "better than" if a > b else "worse than" if a < b else "the same as"


def _wrong_note(rs: list[Record]) -> str:
    flags = [r["wrong_place"] for r in rs if r["wrong_place"] is not None]
    return f" It ended in the wrong room in {sum(flags)} of {len(flags)}." if flags else ""


def _kidnap_findings(records: list[Record]) -> list[str]:
    out = []
    for where in _maps(records):
        for mode in MODES:
            parts = []
            for name in INJECTIONS:
                rs = _select(records, kind="kidnap", map=where, mode=mode, injection=name)
                if rs:
                    parts.append(f"{name} {sum(r['recovered'] for r in rs)}/{len(rs)}")
            if parts:
                out.append(
                    f"- kidnap, {where}, {MODES[mode][0]}: recovered " + ", ".join(parts) + "."
                )
    return out


def setup_lines(records: list[Record], args: argparse.Namespace) -> list[str]:
    first = records[0]
    inj = ", ".join(f"{k} = {v['alpha_slow']:g}/{v['alpha_fast']:g}" for k, v in INJECTIONS.items())
    return [
        "- **world = map**: the simulator casts in the filter's own map (self-consistent; see "
        "`raspectloc bench world` for worlds that differ from the map)",
        f"- preset `{first['preset']}`, {first['particles']} particles (fixed), similarity modl2, "
        "tempered product (the engine's defaults); seeds " + ", ".join(
            str(s) for s in sorted({r["seed"] for r in records})),
        "- modes: " + "; ".join(f"{label} (eps_R/eps_m = {o['eps_range']:g}/{o['eps_material']:g}"
                                f"{', ranges simulated' if rng else ''})"
                                for label, o, rng in MODES.values()),
        "- global localisation: uniform start over the free space, SMC tempering at the first "
        f"update; hotel route {[list(p) for p in HOTEL_ROUTE]} at 0.5 m/s; CVSSP: the first "
        f"{CVSSP_SECONDS:g} s of tour 0" + (f"; routes cut to {args.duration:g} s" if args.duration else ""),
        f"- converged: the unaligned position error falls under {CONVERGED_M} m and stays under it "
        "to the end; times and distances are over the converged runs, from the start",
        "- wrong room (hotel): `hotel.place_name` of the final estimate differs from the truth's",
        f"- kidnapped robot: start tracking (Gaussian {list(START_SIGMA)} m/m/rad around a seeded "
        "offset of the truth); the truth is two route segments end to end, the odometry of each "
        "segment simulated alone and chained, so it does not see the teleport; hotel: corridor "
        "x 2.5 -> 21.5 m, then carried 9 m west (two identical-looking rooms back) to x 12.5 -> "
        "30.5 m"
        + ("; CVSSP: tour 0 at 0-60 s, then 150-230 s (about 20 m away)"
           if _select(records, kind="kidnap", map="cvssp") else "; not run on CVSSP")
        + (f"; segments cut to {args.kidnap_duration:g} s" if args.kidnap_duration else ""),
        f"- injection settings (augmented MCL, alpha_slow/alpha_fast): {inj}; recovered: the error "
        f"is back under {CONVERGED_M} m after the jump and stays under it; times and distances "
        "from the jump",
    ]  # fmt: skip


def write_outputs(records: list[Record], report: Path, command: str, args) -> list[Path]:
    """Write the JSON lines, the PNGs and the markdown report; returns their paths."""
    jsonl = write_jsonl(records, report.with_suffix(".jsonl"))
    pngs = []
    for where in _maps(records):
        g = _select(records, kind="global", map=where)
        if g:
            pngs.append(plot_convergence(g, report.with_name(f"{report.stem}-{where}-convergence.png"),
                                         f"global localisation, {where}"))  # fmt: skip
        k = _select(records, kind="kidnap", map=where)
        if k:
            pngs.append(plot_kidnap(k, report.with_name(f"{report.stem}-{where}-kidnap.png"),
                                    f"kidnapped robot, {where}"))  # fmt: skip
    doc = Report("Global localisation and the kidnapped robot", command)
    doc.add("Setup", setup_lines(records, args))
    doc.add("Findings", findings(records))
    if any(r["kind"] == "global" for r in records):
        doc.add(
            "Results: global localisation", markdown_table(GLOBAL_HEADERS, global_rows(records))
        )
    if any(r["kind"] == "kidnap" for r in records):
        doc.add("Results: kidnapped robot", markdown_table(KIDNAP_HEADERS, kidnap_rows(records)))
    doc.add("Plots", [f"![{p.stem}]({p.name})" for p in pngs])
    doc.add("Raw data", [f"One JSON line per run (with the error curves): `{jsonl.name}`."])
    doc.add("How to reproduce", ["    " + command])
    return [doc.write(report), jsonl, *pngs]


def _error_axes(ax, xlabel: str) -> None:
    ax.set_yscale("log")
    ax.axhline(CONVERGED_M, color="k", lw=0.8, ls="--")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("position error [m]")
    ax.grid(True, which="both", alpha=0.3)


def plot_convergence(records: list[Record], path: Path, title: str) -> Path:
    """Error against time (top row) and distance driven (bottom row), a column per mode."""
    modes = [m for m in MODES if _select(records, mode=m)]
    fig, axes = figure(len(modes), 2)
    for j, mode in enumerate(modes):
        for r in _select(records, mode=mode):
            c = r["curve"]
            err = [max(e, 1e-3) for e in c["error_m"]]
            axes[0, j].plot(c["time_s"], err, lw=0.8, label=f"seed {r['seed']}")
            axes[1, j].plot(c["distance_m"], err, lw=0.8)
        axes[0, j].set_title(MODES[mode][0])
        _error_axes(axes[0, j], "time [s]")
        _error_axes(axes[1, j], "distance driven [m]")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    return path


def plot_kidnap(records: list[Record], path: Path, title: str) -> Path:
    """Error against time since the teleport, a column per mode, a colour per injection."""
    modes = [m for m in MODES if _select(records, mode=m)]
    fig, axes = figure(len(modes))
    colours = dict(zip(INJECTIONS, ("tab:red", "tab:blue", "tab:green"), strict=True))
    for j, mode in enumerate(modes):
        ax = axes[0, j]
        for name in INJECTIONS:
            for i, r in enumerate(_select(records, mode=mode, injection=name)):
                c = r["curve"]
                ax.plot(c["time_s"], [max(e, 1e-3) for e in c["error_m"]], lw=0.7,
                        color=colours[name], alpha=0.6, label=name if i == 0 else None)  # fmt: skip
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_title(MODES[mode][0])
        _error_axes(ax, "time since the teleport [s]")
        ax.legend(title="injection", fontsize="small")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    return path
