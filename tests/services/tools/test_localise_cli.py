"""raspectloc localise: a tiny run end to end, and every bad input exits 2 naming the value."""

import json
from pathlib import Path

import numpy as np
import pytest

from raspectloc_common.trajectory import Trajectory, read_tum, write_tum
from services.cli import main

HOTEL = Path(__file__).resolve().parents[3] / "maps" / "hotel"


@pytest.fixture
def truth_file(tmp_path):
    t = np.arange(0.0, 8.0 + 1e-9, 1 / 30)
    poses = np.column_stack([3.0 + 0.5 * t, np.full_like(t, 7.5), np.zeros_like(t)])
    path = tmp_path / "truth.tum"
    write_tum(path, Trajectory(t, poses))
    return path


@pytest.fixture
def preset_file(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text("base: paper\nscan:\n  bearings: 73\n")
    return path


def _args(truth, preset, *extra):
    return ["localise", "--map", str(HOTEL), "--truth", str(truth), "--preset", str(preset),
            "--particles", "200", "--init-sigma", "0.3", "0.3", "0.3", "--quiet", *extra]  # fmt: skip


def test_writes_estimate_and_report(tmp_path, truth_file, preset_file, capsys):
    out, report = tmp_path / "est.tum", tmp_path / "r.json"
    assert main(_args(truth_file, preset_file, "--out", str(out), "--report", str(report))) == 0
    data = json.loads(report.read_text())
    estimate = read_tum(out)
    assert data["updates"] == len(estimate) > 5
    assert {"preset", "filter", "metrics", "updates", "timing"} <= set(data)
    assert data["timing"]["filter_wall_s"] > 0 and "simulation_wall_s" in data["timing"]
    assert data["filter"]["particles"] == 200 and data["filter"]["function"] == "modl2"
    assert "ATE rmse" in capsys.readouterr().out


def test_kld_and_global_options_run(tmp_path, truth_file, preset_file):
    report = tmp_path / "r.json"
    assert (
        main(
            _args(
                truth_file, preset_file, "--kld", "--min-particles", "100", "--report", str(report)
            )
        )
        == 0
    )
    assert json.loads(report.read_text())["filter"]["kld"]["min_particles"] == 100


@pytest.mark.parametrize(
    ("content", "message"),
    [("", "no poses"), ("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", "strictly increasing"),
     ("0 100 100 0 0 0 0 1\n1 100 100 0 0 0 0 1\n", "outside the map")],
)  # fmt: skip
def test_bad_truth_files(tmp_path, preset_file, capsys, content, message):
    bad = tmp_path / "bad.tum"
    bad.write_text(content)
    assert main(_args(bad, preset_file)) == 2
    err = capsys.readouterr().err
    assert "bad.tum" in err and message in err


def test_unknown_preset_and_bad_counts(truth_file, preset_file, capsys):
    assert main(_args(truth_file, "nonesuch")) == 2
    assert "nonesuch" in capsys.readouterr().err
    assert main([*_args(truth_file, preset_file), "--particles", "0"]) == 2
    assert "--particles" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main([*_args(truth_file, preset_file), "--function", "cosine"])
    assert exit_info.value.code == 2


def test_world_and_field_preset_are_echoed_in_the_report(tmp_path, truth_file):
    world, report = tmp_path / "world", tmp_path / "r.json"
    assert main(["world", "perturb", str(HOTEL), str(world), "--seed", "0", "--mislabel", "0.2",
                 "--keep-clear", str(truth_file)]) == 0  # fmt: skip
    args = ["localise", "--map", str(HOTEL), "--world", str(world), "--truth", str(truth_file),
            "--preset", "field", "--particles", "100", "--init-sigma", "0.3", "0.3", "0.3",
            "--quiet", "--report", str(report)]  # fmt: skip
    assert main(args) == 0
    preset = json.loads(report.read_text())["preset"]
    assert preset["name"] == "field" and preset["spectra"] == "instrument"
    assert preset["world"]["source"] == str(world) and preset["world"]["world_is_map"] is False
    assert preset["instrument"]["line_fwhm_cm"] == 6.0 and preset["lidar"]["enabled"] is True
    assert preset["mount"]["nominal"] != preset["mount"]["actual"]
    assert preset["odometry"]["model"] == "wheel" and preset["clock"]["offset_s"] == 0.025


def test_world_errors_are_one_line(tmp_path, truth_file, capsys):
    assert main(["localise", "--map", str(HOTEL), "--world", str(tmp_path / "none"),
                 "--truth", str(truth_file), "--quiet"]) == 2  # fmt: skip
    assert "none: not a map folder" in capsys.readouterr().err
