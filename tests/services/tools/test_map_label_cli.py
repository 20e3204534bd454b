"""``raspectloc map`` import-occupancy, export-occupancy, label and render: output and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from PIL import Image

from raspectloc_common.material_map import MaterialMap
from services.cli import main

# SLAM map, image rows top-down: 0 occupied, 254 free, 205 unknown.
SLAM = np.array(
    [[0, 0, 0, 0, 0], [0, 254, 254, 205, 0], [0, 254, 254, 254, 0], [0, 0, 0, 0, 0]], np.uint8
)
WALL, DOOR, GLASS = (0, 0, 0), (0, 0, 255), (0, 200, 255)


@pytest.fixture
def slam(tmp_path):
    Image.fromarray(SLAM, "L").save(tmp_path / "floor.pgm")
    meta = {"image": "floor.pgm", "mode": "trinary", "resolution": 0.1, "origin": [-0.2, 0.3, 0],
            "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196}  # fmt: skip
    (tmp_path / "floor.yaml").write_text(yaml.safe_dump(meta))
    return tmp_path / "floor.yaml"


def paint(tmp_path):
    """Left column glass, bottom row door, the rest of the walls black, plus one anti-aliased
    pixel on a wall and a door colour on a free cell."""
    rgb = np.full((4, 5, 3), 255, np.uint8)
    rgb[SLAM == 0] = WALL
    rgb[:, 0] = GLASS
    rgb[3, 1:] = DOOR
    rgb[0, 2] = (0, 0, 128)  # a wall/door blend
    rgb[2, 2] = DOOR  # on a free cell
    Image.fromarray(rgb, "RGB").save(tmp_path / "labels.png")
    (tmp_path / "glass.csv").write_text("shift,intensity\n100,2\n1800,2\n")
    (tmp_path / "legend.yaml").write_text(
        "# material name: [R, G, B]\nwall: [0, 0, 0]\ndoor: [0, 0, 255]\n"
        "glass: {colour: [0, 200, 255], spectrum: glass.csv, notes: lobby}\n"
    )
    return tmp_path / "labels.png", tmp_path / "legend.yaml"


@pytest.mark.parametrize("action", ["import-occupancy", "export-occupancy", "label", "render"])
def test_help(action, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["map", action, "--help"])
    assert exc.value.code == 0
    assert f"usage: raspectloc map {action}" in capsys.readouterr().out


def test_import_label_render_export(slam, tmp_path, capsys):
    out = tmp_path / "mymap"
    assert main(["map", "import-occupancy", str(slam), str(out)]) == 0
    text = capsys.readouterr().out
    assert "5 x 4 cells at 0.1 m" in text and "14 occupied (material 'unknown')" in text
    assert "5 free, 1 unknown" in text and "library 0 spectra x 512 bins" in text
    assert main(["map", "show", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [(m["name"], m["cells"]) for m in doc["materials"]] == [("unknown", 14)]
    assert doc["origin"] == [-0.2, 0.3, 0.0] and doc["spectra"]["count"] == 0

    image, legend = paint(tmp_path)
    assert main(["map", "label", str(out), "--image", str(image), "--legend", str(legend)]) == 0
    text = capsys.readouterr().out
    assert "13 of 14 obstacle cells labelled" in text
    assert "1 obstacle cells in colours of no legend entry" in text and "[0, 0, 128] x1" in text
    assert "1 free or unknown cells painted a legend colour" in text
    assert "library: glass" in text
    m = MaterialMap.load(out)  # labelled in place
    counts = dict(zip((mat.name for mat in m.materials), m.cell_counts().tolist(), strict=True))
    assert counts == {"wall": 5, "door": 4, "glass": 4, "unknown": 1}
    assert m.spectrum_names == ("glass",) and m.spectra[0] == pytest.approx(2.0)
    assert m.material_at(np.array([-0.2 + 0.05, 0.3 + 0.15]))[0] == 0  # glass, column 0
    assert m.is_free_at(np.array([-0.2 + 0.25, 0.3 + 0.15]))[0]  # the painted free cell

    png = tmp_path / "map.png"
    assert main(["map", "render", str(out), str(png), "--scale", "10", "--no-legend"]) == 0
    assert "50 x 40 pixels" in capsys.readouterr().out
    assert Image.open(png).size == (50, 40)
    assert main(["map", "render", str(out), str(png)]) == 0
    capsys.readouterr()
    with Image.open(png) as im:
        assert im.width > 5 and im.height >= 4

    yaml_out = tmp_path / "export" / "again.yaml"
    assert main(["map", "export-occupancy", str(out), str(yaml_out)]) == 0
    assert "again.pgm" in capsys.readouterr().out
    assert main(["map", "import-occupancy", str(yaml_out), str(tmp_path / "again")]) == 0
    capsys.readouterr()
    again = MaterialMap.load(tmp_path / "again")
    assert np.array_equal(again.occupied, m.occupied) and np.array_equal(again.free, m.free)


def test_label_to_another_folder(slam, tmp_path, capsys):
    assert main(["map", "import-occupancy", str(slam), str(tmp_path / "a")]) == 0
    image, legend = paint(tmp_path)
    argv = ["map", "label", str(tmp_path / "a"), "--image", str(image), "--legend", str(legend)]
    assert main([*argv, "--out", str(tmp_path / "b")]) == 0
    capsys.readouterr()
    assert [m.name for m in MaterialMap.load(tmp_path / "a").materials] == ["unknown"]
    assert len(MaterialMap.load(tmp_path / "b").materials) == 4


def one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def test_errors_are_one_line_with_exit_2(slam, tmp_path, capsys):
    text = slam.read_text().replace("resolution: 0.1", "resolution: 0")
    (tmp_path / "bad.yaml").write_text(text)
    assert main(["map", "import-occupancy", str(tmp_path / "bad.yaml"), str(tmp_path / "x")]) == 2
    one_line_error(capsys, "bad.yaml", "'resolution'")
    argv = ["map", "import-occupancy", str(slam), str(tmp_path / "x"), "--axis", "10", "5", "3"]
    assert main(argv) == 2
    one_line_error(capsys, "--axis")

    assert main(["map", "import-occupancy", str(slam), str(tmp_path / "m")]) == 0
    capsys.readouterr()
    image, legend = paint(tmp_path)
    Image.new("RGB", (7, 3), "white").save(tmp_path / "small.png")
    argv = ["map", "label", str(tmp_path / "m"), "--legend", str(legend)]
    assert main([*argv, "--image", str(tmp_path / "small.png")]) == 2
    one_line_error(capsys, "small.png", "7 x 3 pixels", "5 x 4 cells")
    legend.write_text("wall: [0, 0, 0]\ndoor: [0, 0, 0]\n")
    assert main([*argv, "--image", str(image)]) == 2
    one_line_error(capsys, "legend.yaml", "entry 'door'", "also entry 'wall'")
    assert (
        main(["map", "render", str(tmp_path / "m"), str(tmp_path / "p.png"), "--scale", "0"]) == 2
    )
    one_line_error(capsys, "--scale")
    assert main(["map", "render", str(tmp_path / "absent"), str(tmp_path / "p.png")]) == 2
    one_line_error(capsys, "not a map folder")
