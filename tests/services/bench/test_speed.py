import argparse
import json
from pathlib import Path

import pytest

from services import cli
from services.bench import speed


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--repeats", "0"], "--repeats: must be >= 1"),
        (["--latency-particles", "10", "0"], "--latency-particles: counts must be >= 1"),
        (["--duration-s", "-1"], "--duration-s: must be > 0"),
        (["--distributed-speed", "0"], "--distributed-speed: must be > 0"),
        (["--latency-scans", "5"], "--latency-scans: must be > 5"),
        ([], "has no groundtruth/tour0.tum"),
    ],
)
def test_bad_arguments_are_one_clear_line(tmp_path, capsys, extra, message):
    assert cli.main(["bench", "speed", "--dataset", str(tmp_path), *extra]) == 2
    assert message in capsys.readouterr().err


def test_bearings_are_checked_by_the_parser(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["bench", "speed", "--dataset", str(tmp_path), "--latency-bearings", "90"])
    assert "invalid choice: 90" in capsys.readouterr().err


def test_sections_with_distributed_rows():
    rows = [
        {"kind": "tour", "name": "sam", "wall_s": 2.0, "walls_s": [2.0, 2.5], "real_time_s": 356.0,
         "updates": 400, "preprocess_match_s": 1.5, "ate_rmse_m": 0.0101, "peak_rss_mb": 300.0},
        {"kind": "latency", "bearings": 36, "particles": 10000, "updates": 35, "p50_ms": 38.51,
         "p90_ms": 40.0, "p99_ms": 42.8, "cache_mb": 5.7, "peak_rss_mb": 310.0},
        {"kind": "distributed", "particles": 1000, "updates": 100, "first_ms": 410.0,
         "p50_ms": 19.0, "p90_ms": 28.0, "p99_ms": 37.0, "max_ms": 42.0, "memory_mb": 273.0,
         "dropped": 0, "received": 326, "final_error_m": 0.005, "wall_s": 70.0},
        {"kind": "distributed", "map": "cvssp", "particles": 1000, "updates": 90,
         "first_ms": 500.0, "p50_ms": 20.0, "p90_ms": 29.0, "p99_ms": 38.0, "max_ms": 45.0,
         "memory_mb": 240.0, "dropped": 1, "received": 300, "final_error_m": 0.02, "wall_s": 66.0},
    ]  # fmt: skip
    args = argparse.Namespace(dataset=Path("d"), duration_s=None, particles=1000, repeats=2,
                              latency_scans=40, distributed_speed=1.0)  # fmt: skip
    out = dict(speed.sections(rows, args, 60.0, Path("s.jsonl"), [], "raspectloc bench speed"))
    tour = "\n".join(out["Tour 0: the filter alone"])
    assert "| SAM | 2.00 (2.00, 2.50) | 178x | 1.50 | 0.50 | 400 | 0.0101 | 300 | 90 |" in tour
    assert "| 36 | 10,000 | 35 | 38.5 | 40.0 | 42.8 | 5.7 | 310 |" in "\n".join(
        out["Per-update latency"]
    )
    dist = "\n".join(out["Distributed end-to-end latency"])
    # A row of a report before the map column is the hotel's.
    assert "| hotel | 1,000 | 100 | 19 | 28 | 37 | 42 | 410 | 0 / 326 | 273 | 0.005 |" in dist
    assert "| cvssp | 1,000 | 90 | 20 | 29 | 38 | 45 | 500 | 1 / 300 | 240 | 0.020 |" in dist


def test_speed_end_to_end(cvssp_dataset, tmp_path):
    report = tmp_path / "speed.md"
    argv = ["bench", "speed", "--dataset", str(cvssp_dataset), "--functions", "modl2",
            "--repeats", "1", "--particles", "100", "--duration-s", "10",
            "--latency-particles", "100", "300", "--latency-bearings", "36",
            "--latency-scans", "8", "--no-distributed", "--report", str(report)]  # fmt: skip
    assert cli.main(argv) == 0
    rows = [json.loads(line) for line in report.with_suffix(".jsonl").read_text().splitlines()]
    assert [r["kind"] for r in rows] == ["tour", "latency", "latency"]
    text = report.read_text()
    assert "    raspectloc bench speed --dataset " in text.splitlines()[4]
    tour = rows[0]
    assert f"| Mod.L2 | {tour['wall_s']:.2f} ({tour['wall_s']:.2f}) |" in text
    assert f"| {tour['ate_rmse_m']:.4f} | {tour['peak_rss_mb']:.0f} | 230 |" in text
    for r in rows[1:]:
        assert r["updates"] == 3
        assert f"| 36 | {r['particles']:,} | 3 | {r['p50_ms']:.1f} |" in text
    assert "Distributed" not in text
    png = tmp_path / "speed-latency.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and "](speed-latency.png)" in text


def test_a_segment_with_too_few_scans_is_an_error(cvssp_dataset, tmp_path):
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.errors import ConfigError
    from raspectloc_common.trajectory import read_tum

    grid_map = import_cvssp(cvssp_dataset, tmp_path / "map")
    truth = read_tum(cvssp_dataset / "groundtruth" / "tour0.tum")
    truth = truth.between(truth.stamps[0], truth.stamps[0] + 0.5)
    with pytest.raises(ConfigError, match=r"only \d scans in the segment; need more than 5"):
        speed.latency_rows(grid_map, truth, [50], [36], 40)
