"""raspectloc bench world: the tables come from the raw results, bad options are one line, and a
tiny run on the CVSSP dataset goes end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services import cli
from services.bench import world


def _row(setting, tour, seed, bands, rmse):
    return {"setting": setting, "tour": tour, "seed": seed,
            "identification": {"bands": bands},
            "runs": {c: {"ate": {"rmse": rmse}} for c in world.CONFIGS}}  # fmt: skip


def test_identification_table_sums_bands_over_tours():
    s = "paper / Gazebo world"
    bands = [[10, 8, 6, 2], [5, 5, 5, 5], [0, 0, 0, 0], [1, 1, 0, 0]]
    rows = [_row(s, 0, 0, bands, 0.1), _row(s, 1, 0, bands, 0.2)]
    line = world.identification_table(rows, [s])[2]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[0] == s and cells[1] == "32"  # readings with a spectrum over both tours
    assert cells[2] == "75.0 % (16)" and cells[3] == "100.0 % (10)" and cells[4] == "-"
    assert cells[6] == f"{100 * 22 / 28:.1f} % (28)"  # all bands: 22 of 28 in the library
    assert cells[7] == f"{100 * 4 / 32:.1f} % (32)"  # 4 readings of materials not in it
    assert cells[8] == f"{100 * 14 / 32:.1f} % (32)"  # as the map predicts


def test_accuracy_table_takes_the_median_over_seeds():
    s = "paper / world = map"
    rows = [_row(s, 0, k, [[0] * 4] * 4, v) for k, v in enumerate((0.3, 0.1, 0.2))]
    lines = world.accuracy_table(rows, [s], [0])
    assert len(lines) == 2 + len(world.CONFIGS)
    assert lines[2].endswith("| 0.200 (0.100-0.300) |")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--tours", "3"], "--tours: no tour 3"),
        (["--particles", "0"], "--particles: must be >= 1"),
        (["--seeds", "-1"], "--seeds: seeds must be >= 0"),
        (["--id-readings", "-1"], "--id-readings: must be >= 0"),
        (["--function", "cosine"], "--function: 'cosine' is not one of"),
    ],
)
def test_bad_arguments_are_one_clear_line(tmp_path, capsys, extra, message):
    assert cli.main(["bench", "world", "--dataset", str(tmp_path), *extra]) == 2
    assert message in capsys.readouterr().err


def test_missing_gazebo_world_is_named(tmp_path, capsys):
    (tmp_path / "groundtruth").mkdir()
    assert cli.main(["bench", "world", "--dataset", str(tmp_path)]) == 2
    assert "gazebo/BA00_world.sdf" in capsys.readouterr().err


@pytest.mark.dataset
def test_tiny_run_end_to_end(cvssp_dataset, tmp_path, capsys):
    report = tmp_path / "w.md"
    status = cli.main(["bench", "world", "--dataset", str(cvssp_dataset), "--tours", "0",
                       "--seeds", "0", "--particles", "50", "--duration-s", "12",
                       "--id-readings", "300", "--workers", "1", "--report", str(report)])  # fmt: skip
    assert status == 0
    text = report.read_text()
    assert text.startswith("# The world is not the map")
    rows = [json.loads(line) for line in report.with_suffix(".jsonl").read_text().splitlines()]
    assert [r["setting"] for r in rows] == list(world.SETTINGS)
    assert rows[0]["world"]["world_is_map"] and not rows[1]["world"]["world_is_map"]
    for r in rows:
        bands = np.array(r["identification"]["bands"])
        assert bands[:, 0].sum() >= 1 and np.all(bands[:, 1] <= bands[:, 0])
        assert np.all(bands[:, 2] <= bands[:, 1]) and set(r["runs"]) == set(world.CONFIGS)
    # World = map: every reading is what the map predicts, up to noise.
    b0 = np.array(rows[0]["identification"]["bands"])
    assert b0[:, 3].sum() >= 0.95 * b0[:, 0].sum()
    # In the Gazebo world the map often predicts another material than the one hit.
    b1 = np.array(rows[1]["identification"]["bands"])
    assert b1[:, 3].sum() < 0.8 * b1[:, 0].sum()
    err = capsys.readouterr().err
    assert "[3/3]" in err and "ETA" in err
