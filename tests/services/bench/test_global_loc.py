"""``raspectloc bench global``: arguments, the convergence helpers, and a tiny end-to-end run."""

from __future__ import annotations

import argparse
import json
import re

import numpy as np
import pytest

from raspectloc_common.errors import ConfigError
from raspectloc_common.trajectory import Trajectory
from services import cli as top
from services.bench import global_loc
from services.bench.global_report import GLOBAL_HEADERS, KIDNAP_HEADERS
from services.bench.report import median_spread


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    global_loc.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_parse_seeds_takes_integers_and_ranges():
    assert global_loc.parse_seeds(["0..3", "2", "7"]) == [0, 1, 2, 3, 7]
    assert global_loc.parse_seeds(["5"]) == [5]
    with pytest.raises(ConfigError, match="'x' is not an integer"):
        global_loc.parse_seeds(["x"])
    with pytest.raises(ConfigError, match="runs backwards"):
        global_loc.parse_seeds(["3..1"])
    with pytest.raises(ConfigError, match="-1"):
        global_loc.parse_seeds(["-1"])


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--particles", "0"], "--particles: must be >= 1"),
        (["--workers", "0"], "--workers: must be >= 1"),
        (["--duration", "-1"], "--duration: must be > 0"),
        (["--kidnap-duration", "nan"], "--kidnap-duration: must be > 0"),
        (["--dataset", "/no/such/folder"], "--dataset: /no/such/folder is not a folder"),
        (["--maps", "cvssp"], "no map left to run"),
        (["--preset", "nope"], "unknown preset 'nope'"),
    ],
)
def test_bad_arguments_fail_clearly(argv, match, capsys):
    with pytest.raises(ConfigError, match=match):
        global_loc.run(_args(*argv))
    if argv == ["--maps", "cvssp"]:
        assert "no --dataset given, skipping the CVSSP map" in capsys.readouterr().err


def test_unknown_choices_exit_with_usage(capsys):
    assert _exit_code(["bench", "global", "--maps", "moon"]) == 2
    assert "invalid choice: 'moon'" in capsys.readouterr().err
    assert _exit_code(["bench", "global", "--particles", "0"]) == 2
    assert "--particles: must be >= 1" in capsys.readouterr().err


def _exit_code(argv: list[str]) -> int:
    try:
        return top.main(argv)
    except SystemExit as stop:
        return int(stop.code)


def test_the_report_command_regenerates_the_run():
    args = _args("--maps", "hotel", "--seeds", "0..4", "--kidnap-seeds", "0", "1", "--no-kidnap")
    assert global_loc._command(args, [0, 1, 2, 3, 4], [0, 1]).endswith("--no-kidnap")
    args = _args("--seeds", "3", "--kidnap-seeds", "0..2", "--injections", "off", "fast")
    cmd = global_loc._command(args, [3], [0, 1, 2])
    assert "--seeds 3 " in cmd and "--kidnap-seeds 0..2 --injections off fast" in cmd
    assert cmd.startswith(
        "raspectloc bench global --maps hotel cvssp --modes materials combined range"
    )
    with pytest.raises(ConfigError, match="--kidnap-seeds: 'y'"):
        global_loc.run(_args("--kidnap-seeds", "y"))


def test_settle_index_against_a_loop():
    rng = np.random.default_rng(0)
    for _ in range(200):
        e = rng.choice([0.1, 0.4, 0.6, 3.0], size=int(rng.integers(1, 12)))
        start = int(rng.integers(0, e.size + 1))
        expected = None
        for i in range(start, e.size):
            if all(x < 0.5 for x in e[i:]):
                expected = i
                break
        assert global_loc.settle_index(e, start) == expected


def test_travelled_leaves_out_the_teleport():
    t = np.arange(6.0)
    x = np.array([0.0, 1.0, 2.0, 10.0, 11.0, 12.0])  # 2 -> 10 is a teleport at t = 3
    truth = Trajectory(t, np.column_stack([x, np.zeros(6), np.zeros(6)]))
    np.testing.assert_allclose(global_loc.travelled(truth, t), [0, 1, 2, 10, 11, 12])
    np.testing.assert_allclose(global_loc.travelled(truth, [2.5, 5.0], [3.0]), [2.0, 4.0])


def _table(text: str, headers) -> list[list[str]]:
    lines = text.splitlines()
    i = lines.index("| " + " | ".join(headers) + " |")
    rows = []
    for line in lines[i + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def test_end_to_end_tiny_run_matches_its_json_lines(tmp_path, capsys):
    report = tmp_path / "out" / "global.md"
    argv = ["bench", "global", "--maps", "hotel", "--modes", "materials", "range",
            "--seeds", "0", "1", "--particles", "200", "--duration", "6",
            "--kidnap-duration", "4", "--injections", "fast", "--report", str(report)]  # fmt: skip
    assert top.main(argv) == 0
    captured = capsys.readouterr()
    assert len(re.findall(r"^\[\d+/8\] ", captured.err, re.M)) == 8  # one line per run
    text = report.read_text()
    assert "raspectloc bench global --maps hotel --modes materials range --seeds 0 1" in text
    records = [json.loads(line) for line in report.with_suffix(".jsonl").read_text().splitlines()]
    assert sorted((r["kind"], r["mode"], r["seed"]) for r in records) == sorted(
        (k, m, s) for k in ("global", "kidnap") for m in ("materials", "range") for s in (0, 1)
    )
    for r in records:
        assert len(r["curve"]["error_m"]) == r["updates"] == len(r["curve"]["time_s"])
        assert r["final_error_m"] == pytest.approx(r["curve"]["error_m"][-1], abs=1e-4)
    for row in _table(text, GLOBAL_HEADERS):
        mode = {"materials only": "materials", "range only": "range"}[row[1]]
        rs = [r for r in records if r["kind"] == "global" and r["mode"] == mode]
        assert row[2] == f"{sum(r['converged'] for r in rs)} / 2"
        assert row[5] == median_spread([r["final_error_m"] for r in rs])
        assert row[6] == f"{sum(r['wrong_place'] for r in rs)} of 2"
        ok = [r["converged_distance_m"] for r in rs if r["converged"]]
        assert row[4] == median_spread(ok, 2)
    for row in _table(text, KIDNAP_HEADERS):
        mode = {"materials only": "materials", "range only": "range"}[row[1]]
        rs = [r for r in records if r["kind"] == "kidnap" and r["mode"] == mode]
        assert row[2] == "fast (0.05/0.5)" and all(r["alpha_fast"] == 0.5 for r in rs)
        assert row[4] == f"{sum(r['recovered'] for r in rs)} / 2"
        assert row[7] == median_spread([r["final_error_m"] for r in rs])
    # Kidnap: 4 s at 0.5 m/s from x = 2.5 m ends at 4.5 m; the second segment starts at 12.5 m.
    kid = [r for r in records if r["kind"] == "kidnap"]
    assert all(r["jump_m"] == pytest.approx(8.0) for r in kid)
    assert all(r["kidnap_time_s"] == pytest.approx(4.0) for r in kid)
    # The curves start before the jump (negative time) and go on after it.
    assert all(min(r["curve"]["time_s"]) < 0 < max(r["curve"]["time_s"]) for r in kid)
    for name in ("global-hotel-convergence.png", "global-hotel-kidnap.png"):
        png = report.with_name(name)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        assert f"]({name})" in text
