import argparse
from pathlib import Path

import pytest

from services.bench import _accuracy_tables as tables
from services.bench.accuracy import run_configs


def _stats(v):
    return {"rmse": v, "mean": v * 0.9, "median": v * 0.8, "std": v * 0.3, "min": v * 0.1,
            "max": v * 3, "count": 10}  # fmt: skip


def _row(preset, config, tour, seed, v):
    return {"preset": preset, "config": config, "tour": tour, "seed": seed,
            "ate": _stats(v), "ate_aligned": _stats(v / 2), "final_error_m": v / 4,
            "rpe": {"translation_m": _stats(v / 3), "rotation_rad": _stats(v / 5)},
            "tour_duration_s": 30.0, "t": [0.0, 1.0, 2.0, 3.0], "errors": [1.0, v, v, v]}  # fmt: skip


@pytest.fixture
def rows():
    out = []
    names = [c.name for c in run_configs()]
    for k, name in enumerate(names):
        for seed, scale in enumerate((1.0, 2.0, 3.0)):
            out.append(_row("paper", name, 0, seed, 0.01 * (k + 1) * scale))
    return out


def test_function_tables_give_median_and_spread_beside_the_paper(rows):
    text = "\n".join(tables.function_tables(rows, "paper"))
    # Mod.L2 is configuration 0: RMSE seeds 0.01, 0.02, 0.03; paper 0.14; others n/a.
    assert "| Mod.L2 | 0.0200 (0.0100-0.0300) | 0.14 | 0.0180 (0.0090-0.0270) |" in text
    assert "| SAM | 0.0400 (0.0200-0.0600) | 0.18 |" in text
    assert "n/a | 0.0100 (0.0050-0.0150) |" in text  # aligned RMSE after the n/a column
    assert "| Mod.L2 | 0.0067 (0.0033-0.0100) |" in text  # RPE translation RMSE
    assert text.count("**Tour 0: ATE [m]**") == 1


def test_weight_and_baseline_tables(rows):
    weights = "\n".join(tables.weight_table(rows, "paper"))
    assert "| 0.5/0.5 | 0.1800 (0.0900-0.2700) | 0.18 |" in weights  # configuration 8
    assert "| 0.2/0.8 | 0.1400 (0.0700-0.2100) | n/a |" in weights
    base = "\n".join(tables.baseline_tables(rows, "paper"))
    assert "| range only (AMCL) | 0.2400 (0.1200-0.3600) | 0.24 |" in base  # configuration 11
    assert "| materials only (Mod.L2) | 0.0200 (0.0100-0.0300) | 0.14 |" in base
    # configuration 5: Mod.L2 with the sum of cubes, no paper figure for it
    assert "| materials only (Mod.L2), AMCL's sum of cubes | 0.1200 (0.0600-0.1800) | n/a |" in base
    assert "| materials only (Mod.L2) | 0.0100 (0.0050-0.0150) |" in base  # aligned


def test_missing_runs_say_so():
    assert tables.weight_table([], "paper") == ["(no weight runs: --no-weights)"]
    assert tables.baseline_tables([], "paper") == ["(no baseline runs)"]
    assert tables.function_tables([], "paper") == ["(no materials-only runs)"]


def test_sort_rows_orders_by_preset_tour_seed_config(rows):
    configs = run_configs()
    shuffled = list(reversed(rows)) + [_row("cluttered", "materials/modl2", 0, 0, 1.0)]
    out = tables.sort_rows(shuffled, configs, ["cluttered", "paper"])
    assert out[0]["preset"] == "cluttered"
    assert [(r["seed"], r["config"]) for r in out[1:3]] == [
        (0, "materials/modl2"),
        (0, "materials/sam"),
    ]


def test_plots_from_rows(rows, tmp_path):
    pngs = tables.make_plots(rows, tmp_path / "r.md", ["paper"])
    assert [p.name for p in pngs] == ["r-ate-vs-time.png", "r-error-over-tour.png",
                                      "r-convergence.png", "r-weights.png"]  # fmt: skip
    assert all(p.stat().st_size > 1000 for p in pngs)


def test_sections_end_with_the_command(rows):
    args = argparse.Namespace(dataset=Path("d"), presets=["paper"], particles=1000, tours=[0],
                              seeds=[0, 1, 2], duration_s=None, no_weights=False,
                              weight_tours=[0], workers=2)  # fmt: skip
    out = tables.sections(rows, args, run_configs(), 60.0, Path("r.jsonl"), [], "raspectloc x")
    assert out[0][0] == "Setup" and out[-1] == ("How to reproduce", ["    raspectloc x"])
    assert any("tour 0: 30.0 s" in line for line in out[0][1])
