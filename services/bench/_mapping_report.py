"""The sections of the ``raspectloc bench mapping`` report (``services.bench.mapping``)."""

from __future__ import annotations

import statistics
from dataclasses import fields
from typing import Any

from services.bench.report import markdown_table


def _pct(k: int, n: int) -> str:
    return "-" if n == 0 else f"{100.0 * k / n:.1f} % ({k}/{n})"


def mapping_table(mapping: list[dict[str, Any]]) -> list[str]:
    headers = ["world", "poses", "readings used / recorded", "cells hit", "hit cells right",
               "cells labelled (footprint)", "labelled cells right", "labelled, painted material "
               "without spectrum", "new materials", "right vs the world's own material",
               "rays of tours 0 / 2 ending on a labelled cell"]  # fmt: skip
    out = []
    for row in mapping:
        for name, m in row["maps"].items():
            cover = ", ".join(f"tour {t} {_pct(c['labelled'], c['hit'])}"
                              for t, c in m.get("coverage", {}).items())  # fmt: skip
            hit, lab = m["hit"], m["labelled"]
            new = ", ".join(f"{n['name']} ({n['readings']} readings)" for n in m["new_materials"])
            vs_world = ("-" if "world_scored" not in lab
                        else f"hit {_pct(hit['world_right'], hit['world_scored'])}, labelled "
                        f"{_pct(lab['world_right'], lab['world_scored'])}")  # fmt: skip
            used = m["readings"].get("used", 0)
            out.append([row["world"], name, f"{used} / {m['placing'].get('readings', 0)}",
                        hit["cells"], _pct(hit["right"], hit["scored"]), lab["cells"],
                        _pct(lab["right"], lab["scored"]), lab["no_painted_spectrum"],
                        new or "none", vs_world, cover or "-"])  # fmt: skip
    return markdown_table(headers, out)


def _median(loc, world, name, config, tour) -> float | None:
    vals = [r["runs"][config]["ate"]["rmse"] for r in loc
            if r["world"] == world and r["map"] == name and r["tour"] == tour]  # fmt: skip
    return statistics.median(vals) if vals else None


def target_lines(loc, worlds, tours, configs, ratio: float, ceiling: float) -> list[str]:
    out = []
    for world in worlds:
        for config in configs:
            for name in ("learned, truth poses", "learned, localiser poses"):
                for tour in tours:
                    p = _median(loc, world, "painted", config, tour)
                    lv = _median(loc, world, name, config, tour)
                    if p is None or lv is None:
                        continue
                    near, low = lv <= ratio * p, lv < ceiling
                    out.append(f"- {world}, {config}, {name}, tour {tour}: learned {lv:.3f} m vs "
                               f"painted {p:.3f} m (x{lv / p:.2f}): within {ratio}x "
                               f"{'met' if near else 'MISSED'}, under {ceiling} m "
                               f"{'met' if low else 'MISSED'}; both: "
                               f"{'MET' if near and low else 'MISSED'}")  # fmt: skip
    return out


def sections(mapping, loc, args, imported, elapsed: float, raw) -> list[tuple[str, list[str]]]:
    from raspectloc_common.map_learn import LearnParams
    from raspectloc_common.sim.presets import load_preset
    from services.bench.mapping import (
        CONFIGS,
        MAPPING_SIGMA,
        MAPPING_TOUR,
        SIGMA,
        TARGET_ATE,
        TARGET_RATIO,
        ate_table,
    )

    preset = load_preset(args.preset)
    lp = LearnParams(function=args.function, max_range=preset.probe.max_range_m,
                     probe_mount=tuple(preset.mount.nominal))  # fmt: skip
    learn = ", ".join(f"{f.name} {getattr(lp, f.name)}" for f in fields(lp)
                      if f.name not in ("similarity", "beam"))  # fmt: skip
    setup = [
        "- Every number is SIMULATED, and says the world the simulator cast its rays in: "
        "`world = painted map` is self-consistent (the world IS the painted map, so the "
        "painted map is exactly right there); `Gazebo world` is the authors' Gazebo world of "
        "the floor, registered to the map, which the painted map disagrees with.",
        f"- dataset {args.dataset}; preset `{args.preset}` ({preset.description}); "
        f"{args.particles} particles; similarity {args.function}; default preprocessing; "
        f"{len(mapping)} mapping runs and {len(loc)} localisation scenarios in "
        f"{elapsed / 60:.1f} min ({args.workers} workers)",
        "- occupancy: the painted map exported with `map export-occupancy` (map_server YAML + "
        "PGM, trinary) and read back with `map import-occupancy` (checked identical to the "
        "painted map's occupied / unknown cells); library: the painted map's spectra",
        f"- mapping run: tour {MAPPING_TOUR}, seed {args.seeds[0]}, probe ranges simulated "
        "(the learner's range gate); localiser poses: range only (the lidar; eps_range 1, "
        f"eps_material 0) on the occupancy grid, start sigma {MAPPING_SIGMA} [m m rad] around "
        "the truth, rebuilt at every odometry sample as loc/pose publishes it",
        f"- learning (LearnParams): {learn}",
        f"- localisation: tours {args.tours}, seeds {args.seeds}, start sigma {SIGMA} [m m rad]; "
        "configurations: "
        + "; ".join(f"{k} {v}" for k, v in CONFIGS.items())
        + (f"; tours cut to {args.duration_s} s" if args.duration_s else ""),
        f"- raw results: `{raw.name}` (one JSON line per mapping run and per localisation scenario)",
    ]
    if imported is not None:
        setup.append("- Gazebo world: " + "; ".join(imported.lines()[:6]))
    m_lines = [
        "Cells hit: obstacle cells a usable reading's ray ended in; labelled: those plus the "
        "cells within the footprint of one (`footprint_m`), minus cells left `unknown`. Right: "
        "the learned material is the painted map's (by name), over the cells whose painted "
        "material has a spectrum (stairs, misc and unlabelled have none and are counted apart). "
        "A new material (no library entry explained the readings) is never right against the "
        "painted map. In the Gazebo world the last column scores against the world's own "
        "material at the same cell, where the world has an obstacle there.",
        "",
        *mapping_table(mapping),
        "",
        "The mapping run's localiser (range only on the occupancy grid), ATE RMSE [m]: "
        + "; ".join(f"{r['world']} {r['mapping_localiser_ate']['rmse']:.3f}" for r in mapping),
    ]
    acc = [
        "ATE RMSE [m], unaligned, median over seeds (min-max). Same world, seeds and scans for "
        "the three maps of a world: only the map's materials differ.",
        "",
        *ate_table(loc, list(args.worlds), list(args.tours)),
    ]
    targets = target_lines(loc, args.worlds, args.tours, CONFIGS, TARGET_RATIO, TARGET_ATE)
    notes = [
        "- A learned map labels only the walls the mapping run saw (rays of tour 1 within the "
        "probe's 3 m); every other obstacle stays `unknown`, an obstacle without a spectrum. "
        "The filter's material beam model (`mcl.sensors.MaterialBeamModel`) treats a ray that "
        "ends on such an obstacle like one that ends on nothing (it expects no spectrum), so "
        "a particle whose rays end on unobserved walls is penalised for every spectrum read "
        "there; the painted map has a material on every wall. The last column of the mapping "
        "table says how many of the localisation tours' rays end on a labelled cell.",
        "- In the Gazebo world the grid is still the painted map's: readings whose measured "
        "range disagrees with the grid's cast range (the world's walls and furniture are not "
        "the map's) are rejected by the range gate, and cells the world has no obstacle at are "
        "never confirmed.",
    ]
    return [("Setup", setup), ("Mapping run (tour 1)", m_lines), ("Localisation", acc),
            ("Targets", targets or ["- no runs"]), ("Reading the numbers", notes)]  # fmt: skip
