"""map_server occupancy grids in and out, label legends, painted labels, map pictures."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import yaml
from PIL import Image

from raspectloc_common import _map_io
from raspectloc_common.errors import MapError
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.occupancy import (
    DEFAULT_AXIS,
    UNKNOWN_MATERIAL,
    LegendEntry,
    import_occupancy,
    label_folder,
    label_map,
    read_legend,
    read_map_server,
    read_spectrum_file,
    render_picture,
    write_map_server,
)
from raspectloc_common.spectra import SpectralAxis

# A 4 x 3 map_server image, row 0 at the top: 0 occupied, 254 free, 205 unknown.
IMAGE = np.array([[0, 254, 254, 205], [254, 0, 254, 205], [254, 254, 254, 0]], np.uint8)
META = {"image": "map.pgm", "resolution": 0.05, "origin": [-1.5, 2.0, 0.0], "negate": 0,
        "occupied_thresh": 0.65, "free_thresh": 0.196}  # fmt: skip


def write_map(folder, pixels, pil="L", name="map.pgm", **fields):
    """A map_server YAML + image (PIL mode ``pil``) in ``folder``; ``fields`` override META
    (None: drop the field)."""
    (folder / name).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(pixels, np.uint8), pil).save(folder / name)
    meta = {**META, "image": name, **fields}
    meta = {k: v for k, v in meta.items() if v is not None}
    path = folder / "map.yaml"
    path.write_text(yaml.safe_dump(meta), encoding="utf-8")
    return path


def states(grid):
    """'#' occupied, '.' free, '?' unknown; image orientation (top row first)."""
    out = np.where(grid.occupied, "#", np.where(grid.unknown, "?", "."))
    return ["".join(row) for row in out[::-1]]


# ---- map_server in ----------------------------------------------------------------------------
def test_plain_pgm_p2(tmp_path):
    (tmp_path / "p2.pgm").write_text("P2\n# plain PGM\n3 2\n255\n0 254 205\n254 0 254\n")
    grid = read_map_server(write_map(tmp_path, IMAGE, image="p2.pgm"))
    assert states(grid) == ["#.?", ".#."]


def test_trinary_pgm_p5_rows_origin_and_relative_image(tmp_path):
    path = write_map(tmp_path / "slam", IMAGE, name="maps/floor.pgm")
    assert (tmp_path / "slam" / "maps" / "floor.pgm").read_bytes()[:2] == b"P5"
    grid = read_map_server(path)
    assert states(grid) == ["#..?", ".#.?", "...#"]
    assert (grid.width, grid.height, grid.resolution) == (4, 3, 0.05)
    assert grid.origin == (-1.5, 2.0, 0.0)
    # row 0 of the arrays is the bottom of the map: the image's last row.
    assert grid.occupied[0].tolist() == [False, False, False, True]


def test_import_cell_geometry_is_map_server_s(tmp_path):
    m, _ = import_occupancy(write_map(tmp_path / "slam", IMAGE), tmp_path / "out")
    # The lower-left pixel's lower-left corner is the origin; no half-cell shift (unlike CVSSP).
    assert m.origin == (-1.5, 2.0, 0.0)
    res = 0.05
    top_left = (-1.5 + 0.5 * res, 2.0 + 2.5 * res)
    bottom_right = (-1.5 + 3.5 * res, 2.0 + 0.5 * res)
    assert m.is_free_at(np.array([top_left, bottom_right])).tolist() == [False, False]
    names = [m.materials[k].name for k in m.legend_at(np.array([top_left, bottom_right]))]
    assert names == [UNKNOWN_MATERIAL, UNKNOWN_MATERIAL]
    assert m.is_free_at(np.array([-1.5 + 1.5 * res, 2.0 + 2.5 * res]))[0]


def test_negate(tmp_path):
    grid = read_map_server(write_map(tmp_path, IMAGE, negate=1))
    # p = v / 255: 0 free, 254 occupied, 205 (p 0.80) occupied too.
    assert states(grid) == [".###", "#.##", "###."]
    grid = read_map_server(write_map(tmp_path, IMAGE, negate=True))
    assert states(grid)[0] == ".###"


def test_thresholds_are_strict(tmp_path):
    # occupied_thresh 0.4 = (255 - 153) / 255, free_thresh 0.2 = (255 - 204) / 255.
    row = [[152, 153, 180, 204, 205]]
    grid = read_map_server(write_map(tmp_path, row, occupied_thresh=0.4, free_thresh=0.2))
    assert states(grid) == ["#???."]


def test_png_colour_is_averaged_and_alpha_in_trinary_only(tmp_path):
    rgb = np.array([[[255, 0, 0], [0, 255, 255], [250, 255, 255]]], np.uint8)
    # (255, 0, 0): v 85, p 0.667 occupied; (0, 255, 255): v 170, p 0.333 unknown.
    grid = read_map_server(write_map(tmp_path, rgb, pil="RGB", name="m.png"))
    assert states(grid) == ["#?."]
    la = np.array([[[255, 255], [255, 0], [0, 255], [0, 0], [255, 254]]], np.uint8)
    # trinary averages alpha in: (255, 255, 255, 0) -> v 191.25, p 0.25, unknown;
    # transparent black (0, 0, 0, 0) -> v 0, occupied; (255, 254) -> v 254.75, free.
    grid = read_map_server(write_map(tmp_path, la, pil="LA", name="a.png"))
    assert grid.mode == "trinary" and states(grid) == [".?##."]
    # scale: anything not fully opaque is unknown; opaque pixels as trinary.
    grid = read_map_server(write_map(tmp_path, la, pil="LA", name="a.png", mode="Scale"))
    assert grid.mode == "scale" and states(grid) == [".?#??"]
    rgba = np.array([[[255, 255, 255, 254], [0, 0, 0, 255], [128, 128, 128, 255]]], np.uint8)
    grid = read_map_server(write_map(tmp_path, rgba, pil="RGBA", name="b.png", mode="scale"))
    assert states(grid) == ["?#?"]


def test_raw_mode(tmp_path, caplog):
    row = [[0, 10, 50, 100, 101, 255]]
    grid = read_map_server(write_map(tmp_path, row, mode="raw"))
    # percent 0 and 10 (< 19.6) free, 50 between, 100 occupied, 101.. unknown.
    assert states(grid) == ["..?#??"]
    with caplog.at_level(logging.WARNING):
        assert states(read_map_server(write_map(tmp_path, row, mode="raw", negate=1))) == ["..?#??"]
    assert "negate" in caplog.text


def test_defaults_mode_and_negate(tmp_path, caplog):
    path = write_map(tmp_path, IMAGE, negate=None, mode=None, extra_key=3)
    with caplog.at_level(logging.WARNING):
        assert states(read_map_server(path)) == ["#..?", ".#.?", "...#"]
    assert "extra_key" in caplog.text


def test_yaw_zero_accepted_other_refused(tmp_path):
    assert read_map_server(write_map(tmp_path, IMAGE, origin=[1, 2, -0.0])).origin == (1, 2, 0)
    with pytest.raises(MapError, match=r"map\.yaml: field 'origin' has yaw 0\.5 rad"):
        read_map_server(write_map(tmp_path, IMAGE, origin=[1, 2, 0.5]))


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"image": None}, "field 'image' is missing"),
        ({"image": ""}, "field 'image' must be a file name"),
        ({"image": "absent.pgm"}, "field 'image': .*absent.pgm not found"),
        ({"resolution": None}, "field 'resolution' is missing"),
        ({"resolution": 0}, r"field 'resolution' must be > 0"),
        ({"resolution": -0.05}, r"field 'resolution' must be > 0"),
        ({"resolution": "fine"}, "field 'resolution' must be a finite number"),
        ({"origin": None}, "field 'origin' is missing"),
        ({"origin": [0, 0]}, r"field 'origin' must be 3 numbers"),
        ({"origin": [0, 0, "north"]}, r"field 'origin' must be 3 numbers"),
        ({"origin": "0 0 0"}, r"field 'origin' must be 3 numbers"),
        ({"occupied_thresh": None}, "field 'occupied_thresh' is missing"),
        ({"occupied_thresh": 1.5}, r"field 'occupied_thresh' must be in \[0, 1\]"),
        ({"free_thresh": -0.1}, r"field 'free_thresh' must be in \[0, 1\]"),
        ({"free_thresh": 0.65}, r"field 'free_thresh' \(0.65\) must be less than 'occupied"),
        ({"free_thresh": 0.7}, r"field 'free_thresh' \(0.7\) must be less than 'occupied"),
        ({"negate": 2}, "field 'negate' must be 0 or 1"),
        ({"negate": "yes please"}, "field 'negate' must be 0 or 1"),
        ({"mode": "ternary"}, "field 'mode' must be one of trinary, scale, raw, got 'ternary'"),
    ],
)
def test_bad_field_errors_name_file_and_field(tmp_path, fields, message):
    path = write_map(tmp_path, IMAGE, **fields)
    with pytest.raises(MapError, match="map.yaml: " + message):
        read_map_server(path)


def test_bad_yaml_and_image_files(tmp_path):
    path = write_map(tmp_path, IMAGE)
    (tmp_path / "map.pgm").write_bytes(b"not an image")
    with pytest.raises(MapError, match=r"map\.yaml: field 'image': cannot read .*map\.pgm"):
        read_map_server(path)
    path.write_text("- just\n- a list\n")
    with pytest.raises(MapError, match="map.yaml: expected a mapping of map_server fields"):
        read_map_server(path)
    path.write_text("image: [unclosed\n")
    with pytest.raises(MapError, match="map.yaml"):
        read_map_server(path)
    with pytest.raises(MapError, match="absent.yaml"):
        read_map_server(tmp_path / "absent.yaml")


def test_import_writes_an_empty_library_and_keeps_an_existing_one(tmp_path):
    out = tmp_path / "out"
    m, grid = import_occupancy(write_map(tmp_path / "slam", IMAGE), out)
    assert [mat.name for mat in m.materials] == [UNKNOWN_MATERIAL]
    assert m.materials[0].spectrum is None and m.spectra.shape == (0, DEFAULT_AXIS[2])
    assert (out / "spectra.csv").read_text().splitlines()[0] == "wavenumber_cm-1"
    assert np.array_equal(m.occupied, grid.occupied) and np.array_equal(m.unknown, grid.unknown)
    assert m.cell_counts().tolist() == [int(grid.occupied.sum())] == [3]
    assert int(m.unknown.sum()) == 2
    # A library in OUT survives a re-import (a new SLAM map of the same building).
    axis = SpectralAxis.linear(200, 1000, 50)
    with_lib = MaterialMap(0.05, (0, 0, 0), np.zeros((3, 4), np.int32) - 1, [],
                           np.ones((1, 50)), ["plaster"], axis)  # fmt: skip
    with_lib.save(tmp_path / "lib")
    m, _ = import_occupancy(write_map(tmp_path / "slam", IMAGE), tmp_path / "lib")
    assert m.spectrum_names == ("plaster",) and m.axis.n == 50
    with pytest.raises(MapError, match="drop --axis"):
        import_occupancy(write_map(tmp_path / "slam", IMAGE), tmp_path / "lib",
                         axis=SpectralAxis.linear(100, 200, 5))  # fmt: skip
    m, _ = import_occupancy(write_map(tmp_path / "slam", IMAGE), tmp_path / "new",
                            axis=SpectralAxis.linear(100, 200, 5))  # fmt: skip
    assert (m.axis.min, m.axis.max, m.axis.n) == (100, 200, 5)


def test_export_reads_back_identically(tmp_path):
    grid = read_map_server(write_map(tmp_path / "a", IMAGE, origin=[0.25, -3, 0]))
    for fmt in ("pgm", "png"):
        path = write_map_server(grid, tmp_path / "b" / f"exported_{fmt}.yaml", image_format=fmt)
        meta = yaml.safe_load(path.read_text())
        assert meta["image"] == f"exported_{fmt}.{fmt}" and meta["mode"] == "trinary"
        back = read_map_server(path)
        assert states(back) == states(grid) and back.origin == (0.25, -3.0, 0.0)


# ---- legend -----------------------------------------------------------------------------------
SIMPLE = """\
# material name: [R, G, B]
wall: [0, 0, 0]
door: [0, 0, 255]
"""


def test_legend_simple_form_as_written_by_hand(tmp_path):
    (tmp_path / "legend.yaml").write_text(SIMPLE)
    assert read_legend(tmp_path / "legend.yaml") == [
        LegendEntry("wall", (0, 0, 0)), LegendEntry("door", (0, 0, 255))
    ]  # fmt: skip


def test_legend_rich_form(tmp_path):
    (tmp_path / "spectra").mkdir()
    (tmp_path / "spectra" / "glass.csv").write_text("100,1\n2000,1\n")
    (tmp_path / "legend.yaml").write_text(
        "wall: [0, 0, 0]\n"
        "glass: {colour: [0, 200, 255], spectrum: spectra/glass.csv, notes: 'lobby front'}\n"
        "'painted wood':\n  colour: '#F600DF'\n"
    )
    entries = read_legend(tmp_path / "legend.yaml")
    assert entries[1] == LegendEntry(
        "glass", (0, 200, 255), tmp_path / "spectra" / "glass.csv", "lobby front"
    )
    assert entries[2] == LegendEntry("painted wood", (246, 0, 223))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("wall: [0, 0]\n", r"entry 'wall': colour must be \[R, G, B\]"),
        ("wall: [0, 0, 256]\n", r"entry 'wall': colour must be \[R, G, B\]"),
        ("wall: [0, 0, 1.5]\n", r"entry 'wall': colour must be \[R, G, B\]"),
        ("wall: [true, 0, 0]\n", r"entry 'wall': colour must be \[R, G, B\]"),
        ("wall: black\n", r"entry 'wall': colour must be \[R, G, B\]"),
        ("wall: [0, 0, 0]\ndoor: [0, 0, 0]\n",
         r"entry 'door': colour \[0, 0, 0\] is also entry 'wall'"),
        ("wall: [0, 0, 0]\nwall: [1, 1, 1]\n", r"entry 'wall' given twice \(line 2\)"),
        ("wall: [255, 255, 255]\n", "entry 'wall': colour .* is white"),
        ("wall: {colour: [0, 0, 0], color: [1, 2, 3]}\n", "entry 'wall': unknown key 'color'"),
        ("wall: {spectrum: w.csv}\n", "entry 'wall': key 'colour' is missing"),
        ("wall: {colour: [0, 0, 0], spectrum: w.csv}\n",
         "entry 'wall': spectrum file .*w.csv not found"),
        ("wall: {colour: [0, 0, 0], notes: [1]}\n", "entry 'wall': notes must be text"),
        ("unknown: {colour: [9, 9, 9], spectrum: x.csv}\n", "the unknown material cannot have"),
        ("1: [0, 0, 0]\n", "entry 1: a material name must be a non-empty string"),
        ("- wall\n", "expected a mapping 'material name: \\[R, G, B\\]'"),
        ("", "got nothing"),
        ("wall: [0, 0\n", "invalid legend"),
    ],
)  # fmt: skip
def test_legend_errors_name_the_entry(tmp_path, text, message):
    (tmp_path / "legend.yaml").write_text(text)
    with pytest.raises(MapError, match="legend.yaml.*" + message):
        read_legend(tmp_path / "legend.yaml")


def test_spectrum_file_on_another_axis_is_resampled(tmp_path):
    axis = SpectralAxis.linear(200.0, 1000.0, 9)
    wn = np.linspace(1200.0, 100.0, 56)  # descending, wider than the axis
    lines = ["Raman shift (cm-1),intensity", "# measured 2026-12-01"]
    lines += [f"{x},{2 * x + 1}" for x in wn]
    (tmp_path / "s.csv").write_text("\n".join(lines) + "\n")
    values = read_spectrum_file(tmp_path / "s.csv", axis, "entry 'x'")
    assert values == pytest.approx(2 * axis.wavenumbers + 1)
    (tmp_path / "t.txt").write_text("300 1\n900 1\n")
    with pytest.raises(MapError, match="entry 'x': .*t.txt.*outside"):
        read_spectrum_file(tmp_path / "t.txt", axis, "entry 'x'")
    (tmp_path / "u.csv").write_text("shift,intensity\n200,1\n300,oops\n")
    with pytest.raises(MapError, match="u.csv line 3: expected two numbers"):
        read_spectrum_file(tmp_path / "u.csv", axis, "entry 'x'")


# ---- labelling --------------------------------------------------------------------------------
def blank_map(occupied, axis=None, spectra=None, names=()):
    occupied = np.asarray(occupied, bool)[::-1]  # given in image orientation
    axis = axis or SpectralAxis.linear(200.0, 1000.0, 9)
    legend_id = np.where(occupied, 0, -1)
    return MaterialMap(0.1, (0, 0, 0), legend_id, [Material("unknown", (0, 0, 0), None)],
                       np.zeros((0, axis.n)) if spectra is None else spectra, list(names), axis,
                       occupied=occupied)  # fmt: skip


WALL, DOOR = (0, 0, 0), (0, 0, 255)
LEGEND = [LegendEntry("wall", WALL), LegendEntry("door", DOOR)]


def names_of(m):
    """Material name per cell (image orientation), '' where no material."""
    names = np.array([mat.name for mat in m.materials] + [""], object)
    return names[m.legend_id][::-1].tolist()


def test_match_colours_exact_white_and_other():
    rgb = np.array([[[0, 0, 0], [255, 255, 255], [0, 0, 255], [0, 0, 128]]], np.uint8)
    ids, others = _map_io.match_colours(rgb, [WALL, DOOR])
    assert ids.tolist() == [[0, -1, 1, 2]] and others == 1


def test_anti_aliased_edges_and_unlisted_colours_become_unknown_counted():
    occupied = [[1, 1, 1, 1, 1, 1], [0, 0, 0, 0, 0, 0]]
    # wall | blend of wall and door | door | blend of door and white | stray red | white
    rgb = np.array([[WALL, (0, 0, 128), DOOR, (128, 128, 255), (255, 0, 0), (255, 255, 255)],
                    [(255, 255, 255)] * 6], np.uint8)  # fmt: skip
    m, rep = label_map(blank_map(occupied), rgb, LEGEND)
    assert names_of(m)[0] == ["wall", "unknown", "door", "unknown", "unknown", "unknown"]
    assert rep.cells == {"wall": 1, "door": 1}
    assert (rep.unlisted, rep.unpainted, rep.off_obstacles) == (3, 1, 0)
    assert {c for c, _ in rep.unlisted_colours} == {(0, 0, 128), (128, 128, 255), (255, 0, 0)}
    # wall is black here, so obstacles of unknown material get another colour.
    assert m.materials[-1].name == "unknown" and m.materials[-1].spectrum is None
    assert m.materials[-1].colour not in (WALL, DOOR, (255, 255, 255))


def test_paint_on_free_cells_is_reported_and_left_free():
    occupied = [[1, 0, 0]]
    rgb = np.array([[DOOR, DOOR, (7, 7, 7)]], np.uint8)
    m, rep = label_map(blank_map(occupied), rgb, LEGEND)
    assert names_of(m) == [["door", "", ""]] and m.free[0].tolist() == [False, True, True]
    assert rep.off_obstacles == 1 and rep.unlisted == 0


def test_image_size_must_equal_the_grid():
    with pytest.raises(MapError, match="labels.png: image is 3 x 2 pixels but the map is 2 x 1"):
        label_map(blank_map([[1, 1]]), np.zeros((2, 3, 3), np.uint8), LEGEND, "labels.png")


def test_legend_unknown_entry_sets_its_colour_and_cells():
    legend = [*LEGEND, LegendEntry("unknown", (9, 9, 9))]
    rgb = np.array([[WALL, (9, 9, 9)]], np.uint8)
    m, rep = label_map(blank_map([[1, 1]]), rgb, legend)
    assert names_of(m) == [["wall", "unknown"]] and rep.unlisted == 0
    assert [(mat.name, mat.colour) for mat in m.materials] == [
        ("wall", WALL), ("door", DOOR), ("unknown", (9, 9, 9))
    ]  # fmt: skip


def test_spectra_go_into_the_library(tmp_path):
    axis = SpectralAxis.linear(200.0, 1000.0, 9)
    m = blank_map([[1, 1]], axis, np.full((1, 9), 5.0), ["wall"])
    (tmp_path / "door.csv").write_text("100,3\n1100,3\n")
    (tmp_path / "wall.csv").write_text("100,7\n1100,7\n")
    legend = [LegendEntry("wall", WALL), LegendEntry("door", DOOR, tmp_path / "door.csv")]
    out, rep = label_map(m, np.array([[WALL, DOOR]], np.uint8), legend)
    assert out.spectrum_names == ("wall", "door") and rep.spectra == ["door"]
    assert out.spectra[1] == pytest.approx(3.0) and out.spectra[0] == pytest.approx(5.0)
    assert [mat.spectrum for mat in out.materials] == [0, 1, None]
    legend[0] = LegendEntry("wall", WALL, tmp_path / "wall.csv")
    out, _ = label_map(m, np.array([[WALL, DOOR]], np.uint8), legend)
    assert out.spectra[0] == pytest.approx(7.0)  # replaced, not added
    assert out.material_at(np.array([0.05, 0.05]))[0] == 0


def test_round_trip_three_materials(tmp_path):
    """materials -> map_server export -> import-occupancy -> label image -> same materials."""
    rng = np.random.default_rng(3)
    h, w = 12, 17
    legend_id = rng.integers(-1, 3, size=(h, w))
    legend_id[rng.random((h, w)) < 0.4] = -1
    colours = [(0, 0, 0), (0, 0, 255), (246, 0, 223)]
    mats = [Material(n, c, None) for n, c in zip(("wall", "door", "wood"), colours, strict=True)]
    unknown = (legend_id < 0) & (rng.random((h, w)) < 0.2)
    axis = SpectralAxis.linear(200.0, 1000.0, 9)
    original = MaterialMap(0.05, (1.25, -2.5, 0.0), legend_id, mats, np.zeros((0, 9)), [],
                           axis, unknown=unknown)  # fmt: skip
    original.save(tmp_path / "original")
    yaml_path = write_map_server(original, tmp_path / "slam" / "floor.yaml")
    imported, _ = import_occupancy(yaml_path, tmp_path / "imported")
    assert np.array_equal(imported.occupied, original.occupied)
    assert np.array_equal(imported.unknown, original.unknown)
    # Paint: each material its colour on a white image, image row 0 at the top.
    paint = np.full((h, w, 3), 255, np.uint8)
    for i, c in enumerate(colours):
        paint[(legend_id == i)[::-1]] = c
    Image.fromarray(paint, "RGB").save(tmp_path / "labels.png")
    (tmp_path / "legend.yaml").write_text("wall: [0, 0, 0]\ndoor: [0, 0, 255]\n"
                                          "wood: {colour: [246, 0, 223]}\n")  # fmt: skip
    labelled, rep = label_folder(tmp_path / "imported", tmp_path / "labels.png",
                                 tmp_path / "legend.yaml", out=tmp_path / "labelled")  # fmt: skip
    assert (rep.unpainted, rep.unlisted, rep.off_obstacles) == (0, 0, 0)
    want = np.array([m.name for m in mats] + [""], object)[legend_id]
    got = np.array([m.name for m in labelled.materials] + [""], object)[labelled.legend_id]
    assert np.array_equal(got, want)
    assert labelled.origin == original.origin and labelled.resolution == original.resolution
    assert np.array_equal(labelled.free, original.free)
    assert np.array_equal(labelled.unknown, original.unknown)


# ---- pictures ---------------------------------------------------------------------------------
def test_render_size_and_legend(tmp_path):
    rgb = np.array([[WALL, DOOR, (255, 255, 255)], [WALL, (255, 255, 255), (255, 255, 255)]],
                   np.uint8)  # fmt: skip
    m, _ = label_map(blank_map([[1, 1, 0], [1, 0, 0]]), rgb, LEGEND)
    bare = render_picture(m, legend=False, scale=4)
    assert bare.size == (12, 8)
    a = np.asarray(bare)
    assert tuple(a[0, 4]) == DOOR and tuple(a[7, 0]) == WALL and tuple(a[0, 8]) == (255,) * 3
    pic = render_picture(m, legend=True, scale=4)
    assert pic.width > 12 and pic.height >= 8
    panel = np.asarray(pic)[:, 12:].reshape(-1, 3)
    found = {tuple(c) for c in np.unique(panel, axis=0)}
    assert {DOOR, WALL, m.materials[-1].colour} <= found
    assert render_picture(m, legend=True).height == pic.height  # the panel sets the height
    assert render_picture(m, legend=False).size == (3, 2)
    with pytest.raises(ValueError, match="scale"):
        render_picture(m, scale=0)
