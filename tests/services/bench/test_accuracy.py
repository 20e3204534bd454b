import json
import re

import pytest

from services import cli
from services.bench import accuracy


def test_run_configs():
    names = [c.name for c in accuracy.run_configs()]
    assert names[:5] == [f"materials/{f}" for f in ("modl2", "sam", "kl", "wasserstein", "slk")]
    assert names[5:] == ["materials/modl2 sum-of-cubes", "weights 0.2/0.8", "weights 0.4/0.6", "weights 0.5/0.5",
                         "weights 0.6/0.4", "weights 0.8/0.2", "range only (AMCL)"]  # fmt: skip
    assert [c.name for c in accuracy.run_configs(("kl",), weights=False)] == ["materials/kl"]
    assert [c.name for c in accuracy.run_configs(("modl2",), weights=False)] == [
        "materials/modl2", "materials/modl2 sum-of-cubes"]  # fmt: skip
    assert not accuracy.run_configs()[0].with_ranges and accuracy.run_configs()[-1].with_ranges


def test_plan_jobs_shares_scenarios_and_keeps_baselines_on_every_tour():
    configs = accuracy.run_configs(("modl2", "sam"))
    jobs = accuracy.plan_jobs(["paper"], [0, 1], [0, 1], configs, [0], dataset="d", map_dir="m",
                              particles=10, duration_s=None)  # fmt: skip
    assert len(jobs) == 8  # (tour, seed, ranges)
    by_key = {(j.tour, j.seed, j.configs[0].with_ranges): [c.name for c in j.configs] for j in jobs}
    assert by_key[(0, 0, True)] == [c.name for c in configs if c.with_ranges]
    assert by_key[(1, 1, True)] == ["weights 0.5/0.5", "range only (AMCL)"]
    assert by_key[(1, 0, False)] == ["materials/modl2", "materials/sam",
                                     "materials/modl2 sum-of-cubes"]  # fmt: skip
    soc = next(c for c in configs if c.name == "materials/modl2 sum-of-cubes")
    assert soc.overrides() == {"function": "modl2", "eps_range": 0.0, "eps_material": 1.0,
                               "combination": "sum_of_cubes"}  # fmt: skip
    assert "combination" not in configs[0].overrides()
    costs = [j.cost for j in jobs]
    assert costs == sorted(costs, reverse=True)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--tours", "3"], "--tours: no tour 3"),
        (["--tours", "0", "--weight-tours", "1"], "--weight-tours: tour 1 is not among --tours"),
        (["--particles", "0"], "--particles: must be >= 1"),
        (["--workers", "0"], "--workers: must be >= 1"),
        (["--seeds", "-1"], "--seeds: seeds must be >= 0"),
        (["--duration-s", "0"], "--duration-s: must be > 0"),
    ],
)
def test_bad_arguments_are_one_clear_line(tmp_path, capsys, extra, message):
    status = cli.main(["bench", "accuracy", "--dataset", str(tmp_path), *extra])
    assert status == 2
    assert message in capsys.readouterr().err


def test_missing_dataset_is_named(tmp_path, capsys):
    assert cli.main(["bench", "accuracy", "--dataset", str(tmp_path / "none")]) == 2
    assert "has no groundtruth/ folder" in capsys.readouterr().err


def test_accuracy_end_to_end(cvssp_dataset, tmp_path, capsys):
    report = tmp_path / "acc.md"
    argv = ["bench", "accuracy", "--dataset", str(cvssp_dataset), "--tours", "0", "--seeds", "0",
            "--presets", "paper", "--functions", "modl2", "--particles", "100",
            "--duration-s", "12", "--workers", "1", "--report", str(report)]  # fmt: skip
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert re.search(r"\[2/2\] paper tour 0 seed 0 no ranges \(2 runs\): .* ETA", err)
    rows = [json.loads(line) for line in report.with_suffix(".jsonl").read_text().splitlines()]
    assert [r["config"] for r in rows] == [c.name for c in accuracy.run_configs(("modl2",))]
    assert sorted(p.name for p in tmp_path.glob("acc.jsonl*")) == ["acc.jsonl"]  # partial gone
    text = report.read_text()
    assert text.startswith("# Accuracy on the CVSSP map")
    assert "    raspectloc bench accuracy --dataset " in text.splitlines()[4]
    by = {r["config"]: r for r in rows}
    m = by["materials/modl2"]
    assert f"| Mod.L2 | {m['ate']['rmse']:.4f} | 0.14 | {m['ate']['mean']:.4f} |" in text
    assert f"| 0.8/0.2 | {by['weights 0.8/0.2']['ate']['rmse']:.4f} | n/a |" in text
    amcl = by["range only (AMCL)"]["ate"]["rmse"]
    assert f"| range only (AMCL) | {amcl:.4f} | 0.24 |" in text
    cubes = by["materials/modl2 sum-of-cubes"]["ate"]["rmse"]
    assert f"| materials only (Mod.L2), AMCL's sum of cubes | {cubes:.4f} | n/a |" in text
    assert by["materials/modl2 sum-of-cubes"]["errors"] != m["errors"]  # it ran its own filter
    assert len(m["t"]) == len(m["errors"]) == m["ate"]["count"]
    for suffix in ("ate-vs-time", "error-over-tour", "convergence", "weights"):
        png = tmp_path / f"acc-{suffix}.png"
        assert png.read_bytes()[:4] == b"\x89PNG" and f"]({png.name})" in text
    # A configuration run after five others on the shared scenario equals a run on a fresh one.
    job = accuracy.Job("paper", 0, 0, (accuracy.run_configs()[-2],), str(cvssp_dataset),
                       _map_dir(tmp_path, cvssp_dataset), 100, 12.0)  # fmt: skip
    alone = accuracy.run_job(job)[0]
    assert alone["errors"] == by["weights 0.8/0.2"]["errors"]


def _map_dir(tmp_path, dataset):
    from raspectloc_common.cvssp import import_cvssp

    import_cvssp(dataset, tmp_path / "map")
    return str(tmp_path / "map")


def test_execute_reports_progress_and_keeps_partial_results(monkeypatch, tmp_path):
    import io

    configs = accuracy.run_configs(("modl2",))
    jobs = accuracy.plan_jobs(["paper"], [0], [0, 1], configs, [0], dataset="d", map_dir="m",
                              particles=10, duration_s=None)  # fmt: skip

    def fake(job):
        return [{"config": c.name, "seed": job.seed, "ate": {"rmse": 0.5}} for c in job.configs]

    monkeypatch.setattr(accuracy, "run_job", fake)
    out, partial = io.StringIO(), tmp_path / "r.jsonl.partial"
    rows = accuracy.execute(jobs, 1, out, partial)
    assert len(rows) == 2 * len(configs)
    lines = out.getvalue().splitlines()
    assert len(lines) == 4 and lines[-1].startswith("[4/4] paper tour 0 seed ")
    assert lines[-1].endswith("ETA 0.0 min") and "materials/modl2 0.5000" in out.getvalue()
    assert [json.loads(line) for line in partial.read_text().splitlines()] == rows
