"""MaterialMap: folder round trip, conventions, lookups, distance fields, loader errors."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from PIL import Image

from raspectloc_common.errors import MapError
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.spectra import SpectralAxis

RES = 0.5
ORIGIN = (1.0, -2.0, 0.0)


def _small_map() -> MaterialMap:
    lid = np.full((6, 8), -1)
    lid[0, :] = 0  # bottom row (y lowest): wall
    lid[5, 2:5] = 1  # top row: misc (no spectrum)
    lid[2:4, 6] = 2  # a plastic post
    axis = SpectralAxis.linear(100.0, 400.0, 5)
    spectra = np.arange(15, dtype=float).reshape(3, 5) + 1.0
    mats = [Material("wall", (0, 0, 0), 0), Material("misc", (10, 200, 30), None),
            Material("plastic", (149, 62, 0), 2)]  # fmt: skip
    return MaterialMap(RES, ORIGIN, lid, mats, spectra, ["a", "b", "c"], axis)


@pytest.fixture
def saved(tmp_path):
    m = _small_map()
    m.save(tmp_path / "m")
    return tmp_path / "m"


def test_round_trip(saved):
    m, back = _small_map(), MaterialMap.load(saved)
    assert (back.width, back.height, back.resolution, back.origin) == (8, 6, RES, ORIGIN)
    np.testing.assert_array_equal(back.legend_id, m.legend_id)
    np.testing.assert_array_equal(back.material_id, m.material_id)
    np.testing.assert_array_equal(back.occupied, m.occupied)
    np.testing.assert_allclose(back.spectra, m.spectra, rtol=1e-11)
    assert back.axis.same_as(m.axis) and back.spectrum_names == ("a", "b", "c")
    assert back.materials == m.materials and back.source == saved
    assert back.material_id[5, 3] == -1 and back.occupied[5, 3]  # obstacle without spectrum
    assert back.material_id[2, 6] == 2 and back.material_id[1, 1] == -1


def test_image_row_zero_is_the_top(saved):
    rgb = np.asarray(Image.open(saved / "map.png").convert("RGB"))
    assert tuple(rgb[0, 3]) == (10, 200, 30)  # top image row = highest y = misc
    assert tuple(rgb[-1, 3]) == (0, 0, 0)  # bottom image row = wall
    m = MaterialMap.load(saved)
    top = [ORIGIN[0] + 3.2 * RES, ORIGIN[1] + 5.5 * RES]
    assert m.legend_at(np.array([top]))[0] == 1


def test_world_cell_conventions():
    m = _small_map()
    ox, oy = ORIGIN[:2]
    xy = np.array([[ox, oy], [ox + RES - 1e-12, oy], [ox + RES, oy + 2 * RES], [ox - 1e-12, oy]])
    np.testing.assert_array_equal(m.world_to_cell(xy), [[0, 0], [0, 0], [1, 2], [-1, 0]])
    cells = np.array([[0, 0], [7, 5], [3, 2]])
    np.testing.assert_array_equal(m.world_to_cell(m.cell_to_world(cells)), cells)
    np.testing.assert_allclose(m.cell_to_world(cells[:1]), [[ox + RES / 2, oy + RES / 2]])
    pts = np.random.default_rng(0).uniform([ox, oy], [ox + 4, oy + 3], (200, 2))
    back = m.cell_to_world(m.world_to_cell(pts))
    assert np.all(np.abs(back - pts) <= RES / 2 + 1e-12)
    np.testing.assert_array_equal(m.in_bounds(np.array([[0, 0], [8, 0], [0, -1], [7, 5]])),
                                  [True, False, False, True])  # fmt: skip


def test_lookups_and_free_cells():
    m = _small_map()
    pts = m.cell_to_world(np.array([[1, 1], [6, 2], [3, 5], [100, 0]]))
    np.testing.assert_array_equal(m.is_free_at(pts), [True, False, False, False])
    np.testing.assert_array_equal(m.material_at(pts), [-1, 2, -1, -1])
    np.testing.assert_array_equal(m.legend_at(pts), [-1, 2, 1, -1])
    fc = m.free_cells()
    assert len(fc) == m.free.sum() and np.all(m.free[fc[:, 1], fc[:, 0]])
    assert not m.occupied.flags.writeable and not m.material_id.flags.writeable
    np.testing.assert_array_equal(m.cell_counts(), [8, 3, 2])


def _brute_distance(mask: np.ndarray, res: float) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    out = np.full(mask.shape, np.inf)
    for r in range(mask.shape[0]):
        for c in range(mask.shape[1]):
            if rows.size:
                out[r, c] = np.min(np.hypot(rows - r, cols - c)) * res
    return out


def test_distance_fields_against_brute_force():
    m = _small_map()
    np.testing.assert_allclose(m.distance_to_obstacle(), _brute_distance(m.occupied, RES))
    np.testing.assert_allclose(m.distance_to_material(2), _brute_distance(m.material_id == 2, RES))
    assert np.all(np.isinf(m.distance_to_material(1)))  # no cell uses spectrum "b"
    assert m.distance_to_obstacle() is m.distance_to_obstacle()  # cached
    with pytest.raises(ValueError, match="k: spectrum index"):
        m.distance_to_material(3)


def test_cast_rays_reports_material_and_legend():
    m = _small_map()
    start = m.cell_to_world(np.array([[2, 3], [2, 3], [2, 3], [2, 3]]))
    hits = m.cast_rays(start, np.array([-np.pi / 2, 0.0, np.pi / 2, np.pi]), 20.0)
    np.testing.assert_array_equal(hits.legend, [0, 2, 1, -1])
    np.testing.assert_array_equal(hits.material, [0, 2, -1, -1])
    np.testing.assert_allclose(hits.range[:3], [2.5 * RES, 3.5 * RES, 1.5 * RES])
    assert np.isinf(hits.range[3]) and tuple(hits.cell[3]) == (-1, -1)
    plain = m.cast_rays(
        start, np.array([-np.pi / 2, 0.0, np.pi / 2, np.pi]), 20.0, accelerate=False
    )
    np.testing.assert_array_equal(plain.range, hits.range)


def test_with_obstacles_leaves_the_original_alone():
    m = _small_map()
    before = m.legend_id.copy()
    new = m.with_obstacles(np.array([[1, 1], [2, 1]]), "box", spectrum=np.ones(5) * 7.0)
    np.testing.assert_array_equal(m.legend_id, before)
    assert len(m.spectrum_names) == 3 and len(new.spectrum_names) == 4
    assert new.materials[-1].name == "box" and new.materials[-1].spectrum == 3
    assert new.material_id[1, 1] == 3 and new.occupied[1, 2] and not m.occupied[1, 2]
    np.testing.assert_array_equal(new.spectra[3], 7.0)
    again = new.with_obstacles(np.array([[3, 1]]), "wall")
    assert again.material_id[1, 3] == 0 and len(again.materials) == 4
    with pytest.raises(ValueError, match="outside"):
        m.with_obstacles(np.array([[8, 0]]), "box")
    with pytest.raises(ValueError, match="spectrum"):
        m.with_obstacles(np.array([[1, 1]]), "box", spectrum=np.ones(4))
    with pytest.raises(ValueError, match="exists"):
        m.with_obstacles(np.array([[1, 1]]), "wall", spectrum=np.ones(5))


def test_grey_levels_follow_map_server_thresholds(saved):
    rgb = np.asarray(Image.open(saved / "map.png").convert("RGB")).copy()
    rgb[2, 0] = 20  # p = 0.92 -> occupied (black would be the wall colour)
    rgb[2, 1] = 205  # p = 0.196 -> unknown with the default thresholds
    rgb[2, 2] = 250  # p = 0.02 -> free
    Image.fromarray(rgb).save(saved / "map.png")
    m = MaterialMap.load(saved)
    row = m.height - 1 - 2
    assert m.occupied[row, 0] and m.legend_id[row, 0] == -1
    assert m.unknown[row, 1] and not m.free[row, 1] and not m.occupied[row, 1]
    assert m.free[row, 2]
    m.save(saved / "again")
    back = MaterialMap.load(saved / "again")
    np.testing.assert_array_equal(back.occupied, m.occupied)
    np.testing.assert_array_equal(back.unknown, m.unknown)


def _edit_yaml(folder, name, **changes):
    data = yaml.safe_load((folder / name).read_text())
    data.update(changes)
    (folder / name).write_text(yaml.safe_dump(data))


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"resolution": 0}, r"map.yaml: field 'resolution' must be > 0"),
        ({"resolution": -0.1}, r"field 'resolution' must be > 0"),
        ({"resolution": "x"}, r"field 'resolution' must be a finite number"),
        ({"origin": [0, 0, 0.5]}, r"field 'origin' yaw must be 0"),
        ({"origin": [0, 0]}, r"field 'origin' must be \[x, y, yaw\]"),
        ({"width": 9}, r"field 'width' is 9 but map.png has 8"),
        ({"colour_mode": 1}, r"unknown field 'colour_mode'"),
        ({"free_thresh": 0.9}, r"free_thresh"),
        ({"image": "nope.png"}, r"nope.png: cannot read the image"),
    ],
)
def test_bad_map_yaml(saved, changes, match):
    _edit_yaml(saved, "map.yaml", **changes)
    with pytest.raises(MapError, match=match):
        MaterialMap.load(saved)


def test_missing_files(tmp_path, saved):
    with pytest.raises(MapError, match="not a map folder"):
        MaterialMap.load(tmp_path / "absent")
    (saved / "spectra.csv").unlink()
    with pytest.raises(MapError, match=r"spectra.csv: cannot read"):
        MaterialMap.load(saved)
    (saved / "map.yaml").unlink()
    with pytest.raises(MapError, match=r"map.yaml: cannot read"):
        MaterialMap.load(saved)


def test_unknown_colour_is_named_with_count_and_position(saved):
    rgb = np.asarray(Image.open(saved / "map.png").convert("RGB")).copy()
    rgb[1, 4] = rgb[1, 5] = (250, 10, 10)
    Image.fromarray(rgb).save(saved / "map.png")
    with pytest.raises(
        MapError, match=r"map.png: colour \[250, 10, 10\] .*2 pixels, e.g. image column 4, row 1"
    ):
        MaterialMap.load(saved)


def test_bad_legend(saved):
    legend = yaml.safe_load((saved / "materials.yaml").read_text())
    legend["materials"][2]["spectrum"] = "zz"
    (saved / "materials.yaml").write_text(yaml.safe_dump(legend))
    with pytest.raises(
        MapError, match=r"materials\[2\] \(plastic\): field 'spectrum' 'zz' is not a column"
    ):
        MaterialMap.load(saved)
    legend["materials"][2]["spectrum"] = "c"
    legend["materials"][2]["colour"] = [0, 0, 0]
    (saved / "materials.yaml").write_text(yaml.safe_dump(legend))
    with pytest.raises(MapError, match=r"field 'colour' \[0, 0, 0\] is white or already used"):
        MaterialMap.load(saved)


def test_bad_spectra_library(saved):
    path = saved / "spectra.csv"
    lines = path.read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]  # axis no longer increasing
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        MapError, match=r"spectra.csv: column 'wavenumber_cm-1' \(axis\): .*not strictly increasing"
    ):
        MaterialMap.load(saved)
    path.write_text("wavenumber_cm-1,a,b,c\n1,2,3\n2,3,4\n")
    with pytest.raises(MapError, match=r"spectra.csv: rows have 3 values but the header names 4"):
        MaterialMap.load(saved)


def test_constructor_validation():
    m = _small_map()
    args = dict(resolution=RES, origin=ORIGIN, legend_id=m.legend_id, materials=m.materials,
                spectra=m.spectra, spectrum_names=m.spectrum_names, axis=m.axis)  # fmt: skip
    with pytest.raises(ValueError, match="yaw must be 0"):
        MaterialMap(**{**args, "origin": (0, 0, 1.0)})
    with pytest.raises(ValueError, match="spectra: expected shape"):
        MaterialMap(**{**args, "spectra": m.spectra[:, :4]})
    with pytest.raises(ValueError, match="legend_id"):
        MaterialMap(**{**args, "legend_id": m.legend_id + 5})
