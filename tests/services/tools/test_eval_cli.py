"""``raspectloc eval``: JSON keys and values, the table, and exit status 2 on bad input."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from raspectloc_common import geometry
from raspectloc_common.metrics import ate, rpe
from raspectloc_common.trajectory import Trajectory, write_tum
from services.cli import main

STAT_KEYS = {"rmse", "mean", "median", "std", "min", "max", "count"}


@pytest.fixture
def files(tmp_path):
    rng = np.random.default_rng(0)
    n = 900
    yaw = np.cumsum(rng.normal(0, 0.05, n))
    xy = np.cumsum(np.column_stack([np.cos(yaw), np.sin(yaw)]) * 0.02, axis=0)
    truth = Trajectory(10.0 + np.arange(n) / 30, np.column_stack([xy, yaw]))
    est = Trajectory(
        truth.stamps + 0.001,
        geometry.compose([0.2, 0.1, 0.02], truth.poses) + rng.normal(0, 0.05, (n, 3)),
    )
    gt_path, est_path = tmp_path / "gt.tum", tmp_path / "est.tum"
    write_tum(gt_path, truth)
    write_tum(est_path, est)
    return gt_path, est_path, truth, est


def run_eval(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["eval", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_keys_and_values(files, capsys):
    gt, est, truth, estimate = files
    rc, out, _ = run_eval(capsys, "--truth", gt, "--estimate", est, "--json", "--rpe-delta", "0.5")
    assert rc == 0
    report = json.loads(out)
    assert set(report) == {"truth", "estimate", "association", "ate", "ate_aligned", "rpe", "notes"}
    assert report["truth"] == {
        "path": str(gt),
        "poses": 900,
        "duration_s": pytest.approx(truth.duration),
        "path_length_m": pytest.approx(truth.path_length()),
    }
    assert report["association"] == {"max_difference_s": 0.02, "offset_s": 0.0, "pairs": 900}
    for section in ("ate", "ate_aligned", "rpe"):
        assert set(report[section]["translation_m"]) == STAT_KEYS
        assert set(report[section]["rotation_rad"]) == STAT_KEYS
    assert report["ate"]["aligned"] is False and report["ate_aligned"]["aligned"] is True
    assert report["ate"]["translation_m"]["rmse"] == pytest.approx(
        ate(truth, estimate).translation.rmse, rel=1e-12
    )
    assert report["ate_aligned"]["translation_m"]["rmse"] == pytest.approx(
        ate(truth, estimate, align=True).translation.rmse, rel=1e-12
    )
    expected = rpe(truth, estimate, delta=0.5)
    assert report["rpe"]["rotation_rad"]["median"] == pytest.approx(expected.rotation.median)
    assert report["rpe"]["delta"] == 0.5 and report["rpe"]["unit"] == "m"
    assert report["notes"] == []


def test_table(files, capsys):
    gt, est, *_ = files
    rc, out, _ = run_eval(
        capsys, "--truth", gt, "--estimate", est, "--rpe-unit", "frame", "--rpe-delta", "10"
    )
    assert rc == 0
    for label in ("ATE translation [m]", "ATE aligned rotation [rad]", "RPE translation [m]"):
        assert label in out
    assert "delta 10 frame" in out


def test_rpe_not_computable_is_a_note_not_a_failure(files, capsys):
    gt, est, *_ = files
    rc, out, _ = run_eval(capsys, "--truth", gt, "--estimate", est, "--json", "--rpe-delta", "1e6")
    assert rc == 0
    report = json.loads(out)
    assert report["rpe"] is None and "RPE not computed" in report["notes"][0]


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("1.0 2.0 3.0\n", r"bad.tum:1: expected 8 fields"),
        ("1.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n", r"bad.tum:2: field t = 1.0 repeats"),
        ("", r"bad.tum: no poses"),
    ],
)
def test_bad_file_is_one_line_and_exit_2(files, tmp_path, capsys, content, match):
    gt, *_ = files
    bad = tmp_path / "bad.tum"
    bad.write_text(content)
    rc, out, err = run_eval(capsys, "--truth", gt, "--estimate", bad)
    assert rc == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert err.startswith("raspectloc eval: error: ")
    assert re.search(match, err)


def test_missing_file_and_no_association_exit_2(files, tmp_path, capsys):
    gt, est, truth, _ = files
    rc, _, err = run_eval(capsys, "--truth", tmp_path / "nope.tum", "--estimate", est)
    assert rc == 2 and "nope.tum: cannot read" in err
    rc, _, err = run_eval(capsys, "--truth", gt, "--estimate", est, "--offset", "1000")
    assert rc == 2 and "no matching stamps" in err


def test_bad_flags_exit_2(files, capsys):
    gt, est, *_ = files
    rc, _, err = run_eval(
        capsys, "--truth", gt, "--estimate", est, "--rpe-unit", "frame", "--rpe-delta", "2.5"
    )
    assert rc == 2 and "whole number of frames" in err
    rc, _, err = run_eval(capsys, "--truth", gt, "--estimate", est, "--max-difference", "-1")
    assert rc == 2 and "--max-difference" in err
