"""``raspectloc world``: perturb and diff end to end on the embedded hotel map, and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.trajectory import Trajectory, write_tum
from raspectloc_common.world._folder import read_world_meta
from services.cli import main
from tests.conftest import REPO_ROOT

HOTEL = REPO_ROOT / "maps" / "hotel"


@pytest.fixture(scope="module")
def tour(tmp_path_factory):
    path = tmp_path_factory.mktemp("tour") / "corridor.tum"
    n = 60
    poses = np.column_stack([np.linspace(3.0, 37.0, n), np.full(n, 7.5), np.zeros(n)])
    write_tum(path, Trajectory(np.arange(n) * 0.5, poses, "corridor"))
    return path


@pytest.fixture(scope="module")
def world(tmp_path_factory, tour):
    out = tmp_path_factory.mktemp("w") / "world"
    argv = ["world", "perturb", str(HOTEL), str(out), "--seed", "5", "--mislabel", "0.2",
            "--move-furniture", "0.3", "--add-obstacles", "4", "--wall-offset", "0.05",
            "--keep-clear", str(tour)]  # fmt: skip
    assert main(argv) == 0
    return out


def test_help_lists_actions(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["world", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "perturb" in out and "diff" in out
    if (REPO_ROOT / "services" / "tools" / "_world_gazebo_cli.py").is_file():
        assert "import-gazebo" in out
    for action in ("perturb", "diff"):
        with pytest.raises(SystemExit):
            main(["world", action, "--help"])
        assert f"usage: raspectloc world {action}" in capsys.readouterr().out


def test_perturb_writes_a_world(world, tour):
    meta = read_world_meta(world)
    assert meta["kind"] == "perturbed" and meta["seed"] == 5
    assert meta["params"]["mislabel_fraction"] == 0.2 and meta["params"]["add_obstacles"] == 4
    s = meta["summary"]
    assert s["wall_materials"] == ["plaster"]  # the hotel has no 'wall': its most common material
    assert s["segments_mislabelled"] == round(0.2 * s["segments_total"]) > 0
    assert s["obstacles_added"] == 4 and s["furniture_moved"] > 0
    w, m = MaterialMap.load(world), MaterialMap.load(HOTEL)
    assert "unknown" in [mat.name for mat in w.materials]
    assert (w.width, w.height, w.resolution) == (m.width, m.height, m.resolution)
    assert not np.array_equal(w.legend_id, m.legend_id)
    from raspectloc_common.trajectory import read_tum

    assert w.is_free_at(read_tum(tour).poses[:, :2]).all()


def test_perturb_json_and_same_seed(tmp_path, world, tour, capsys):
    out = tmp_path / "again"
    argv = ["world", "perturb", str(HOTEL), str(out), "--seed", "5", "--mislabel", "0.2",
            "--move-furniture", "0.3", "--add-obstacles", "4", "--wall-offset", "0.05",
            "--keep-clear", str(tour), "--json"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["out"] == str(out) and doc == {"out": str(out), **read_world_meta(world)["summary"]}
    np.testing.assert_array_equal(MaterialMap.load(out).legend_id, MaterialMap.load(world).legend_id)


def test_diff_text_and_json(tmp_path, world, tour, capsys):
    png = tmp_path / "diff.png"
    assert main(["world", "diff", str(world), str(HOTEL), str(png), "--tour", str(tour)]) == 0
    text = capsys.readouterr().out
    assert "mislabelled" in text and "agreement" in text and "world only" in text and png.is_file()
    assert main(["world", "diff", str(world), str(HOTEL), str(png), "--tour", str(tour), "--json",
                 "--bearings", "8", "--max-range", "6"]) == 0  # fmt: skip
    doc = json.loads(capsys.readouterr().out)
    assert doc["mislabelled"] > 0 and doc["world_only"] > 0
    assert doc["rays"]["bearings"] == 8 and doc["rays"]["rays"] == 60 * 8
    assert 0.3 < doc["rays"]["agreement"] < 1.0
    assert [b["band"] for b in doc["rays"]["bands"]] == ["0-1 m", "1-3 m", "3-6 m", "no hit"]
    assert set(doc["legend"]) >= {"world only", "map only", "tour"}
    assert main(["world", "diff", str(HOTEL), str(HOTEL), str(png), "--json"]) == 0
    same = json.loads(capsys.readouterr().out)
    assert (same["mislabelled"], same["world_only"], same["map_only"], same["rays"]) == (0, 0, 0, None)


@pytest.mark.parametrize(
    ("extra", "match"),
    [(["--mislabel", "1.5"], "--mislabel: must be in 0..1"),
     (["--doors", "-0.1"], "--doors: must be in 0..1"),
     (["--move-furniture", "nan"], "--move-furniture"),
     (["--add-obstacles", "-2"], "--add-obstacles"),
     (["--wall-offset", "-0.1"], "--wall-offset"),
     (["--wall-materials", ","], "--wall-materials"),
     (["--add-obstacles", "1", "--obstacle-material", "marble"], "obstacle_material: 'marble'")],
)  # fmt: skip
def test_perturb_errors_write_nothing(tmp_path, capsys, extra, match):
    out = tmp_path / "w"
    assert main(["world", "perturb", str(HOTEL), str(out), "--seed", "1", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_missing_folders_and_files(tmp_path, world, capsys):
    out = tmp_path / "w"
    assert main(["world", "perturb", str(tmp_path / "nope"), str(out), "--seed", "1"]) == 2
    assert "nope: map folder not found" in capsys.readouterr().err and not out.exists()
    assert main(["world", "perturb", str(HOTEL), str(out), "--seed", "1",
                 "--keep-clear", str(tmp_path / "none.tum")]) == 2  # fmt: skip
    assert "none.tum" in capsys.readouterr().err and not out.exists()
    png = tmp_path / "d.png"
    assert main(["world", "diff", str(tmp_path / "nope"), str(HOTEL), str(png)]) == 2
    assert "nope: world folder not found" in capsys.readouterr().err
    assert main(["world", "diff", str(world), str(HOTEL), str(tmp_path / "x" / "d.png")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["world", "diff", str(world), str(HOTEL), str(png), "--bearings", "0"]) == 2
    assert "--bearings" in capsys.readouterr().err and not png.exists()
