"""``raspectloc map``: help, make-hotel, show, query, import-cvssp and its errors."""

from __future__ import annotations

import json

import pytest

from raspectloc_common.cvssp import LEGEND
from services.cli import main


@pytest.fixture(scope="module")
def hotel_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("hotel") / "hotel"
    assert main(["map", "make-hotel", str(out), "--seed", "0"]) == 0
    return out


@pytest.mark.parametrize("argv", [["map"], ["map", "import-cvssp"], ["map", "show"],
                                  ["map", "query"], ["map", "make-hotel"]])  # fmt: skip
def test_help_on_every_level(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    assert "usage: raspectloc map" in capsys.readouterr().out


def test_show_json(hotel_dir, capsys):
    assert main(["map", "show", str(hotel_dir), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"width", "height", "resolution", "origin", "materials", "spectra"} <= set(doc)
    assert (doc["width"], doc["height"], doc["resolution"]) == (800, 300, 0.05)
    assert doc["spectra"] | {"names": None} == {"count": 8, "bins": 512, "axis_min": 150.0,
                                                "axis_max": 1700.0, "names": None}  # fmt: skip
    names = [m["name"] for m in doc["materials"]]
    assert "glass" in names and all({"name", "index", "cells"} <= set(m) for m in doc["materials"])
    assert next(m for m in doc["materials"] if m["name"] == "steel")["index"] is None


def test_show_text(hotel_dir, capsys):
    assert main(["map", "show", str(hotel_dir)]) == 0
    out = capsys.readouterr().out
    assert "800 x 300 cells at 0.05 m" in out and "spectra: 8 x 512 bins" in out


def test_query(hotel_dir, capsys):
    # corridor centre (free), the west shell (concrete), outside the map.
    assert (
        main(["map", "query", str(hotel_dir), "20", "7.5", "20.5", "0.1", "-5", "1", "--json"]) == 0
    )
    rows = json.loads(capsys.readouterr().out)
    assert [r["material"] for r in rows] == [None, "concrete", None]
    assert [r["free"] for r in rows] == [True, False, False]
    assert rows[2]["cell"] is None and rows[1]["cell"] == [410, 2]
    assert main(["map", "query", str(hotel_dir), "20", "7.5"]) == 0
    assert "free" in capsys.readouterr().out


def test_errors_are_one_line_with_exit_2(tmp_path, hotel_dir, capsys):
    assert main(["map", "show", str(tmp_path / "absent")]) == 2
    err = capsys.readouterr().err
    assert "not a map folder" in err and err.count("\n") == 1
    assert main(["map", "query", str(hotel_dir), "1"]) == 2
    assert "X Y pairs" in capsys.readouterr().err


@pytest.mark.dataset
def test_import_cvssp(cvssp_dataset, tmp_path, capsys):
    out = tmp_path / "cvssp"
    assert (
        main(["map", "import-cvssp", str(cvssp_dataset), str(out), "--spectra", "default256"]) == 0
    )
    capsys.readouterr()
    assert main(["map", "show", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["width"], doc["height"], doc["resolution"]) == (943, 936, 0.05225)
    cells = {m["name"]: m["cells"] for m in doc["materials"]}
    assert all(cells[name] == count for name, _, _, count in LEGEND)
    assert doc["spectra"]["bins"] == 256 and doc["spectra"]["count"] == 8
