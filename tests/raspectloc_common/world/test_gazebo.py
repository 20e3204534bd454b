"""import_gazebo: slicing, rasterising, materials, registration, errors, the CVSSP world."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy import ndimage

from raspectloc_common.errors import MapError
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.world._folder import read_world_meta
from raspectloc_common.world._sdf import Geometry, pose_matrix
from raspectloc_common.world.gazebo import import_gazebo, rasterise, slice_geometries
from raspectloc_common.world.registration import apply_transform
from tests.raspectloc_common.world.test_registration import RECTS, inverse, room_map

MAPPING = """\
rules:
  - {pattern: "building", material: wall}
  - {pattern: "*door*", material: door}
ignore: ["robot*"]
"""
DOOR = (2.6, 1.8, 0.12, 0.8)  # centre x, y, size x, y [m] in the map frame: in the inner wall


def _area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _box(pose, size, kind="box"):
    return Geometry("m", "model 'm'", kind, pose_matrix(pose), size)


def _pose(t, x, y, z=0.0, yaw=0.0):
    """SDF pose text of a map-frame point (x, y) moved into the world by ``t`` (world <- map)."""
    (wx, wy), = apply_transform(np.array([[x, y]]), t)
    return f"{wx} {wy} {z} 0 0 {t[2] + yaw}"


TRUTH = (0.3, -0.2, float(np.radians(1.0)))


def make_sdf(truth=TRUTH):
    """The room of ``room_map`` as an SDF world placed by the inverse of ``truth`` (world -> map)."""
    t = inverse(truth)
    links = "".join(
        f"<link name='w{i}'><pose>{(x0 + x1) / 2} {(y0 + y1) / 2} 0 0 0 0</pose><collision name='c'>"
        f"<pose>0 0 1.25 0 0 0</pose><geometry><box><size>{x1 - x0} {y1 - y0} 2.5</size></box></geometry>"
        f"</collision></link>"
        for i, (x0, y0, x1, y1) in enumerate(RECTS)
    )
    models = [
        f"<model name='building'><pose>{_pose(t, 0, 0)}</pose>{links}</model>",
        f"<model name='ply_door'><pose>{_pose(t, DOOR[0], DOOR[1], 1.0)}</pose><link name='l'><collision name='c'>"
        f"<geometry><box><size>{DOOR[2]} {DOOR[3]} 2</size></box></geometry></collision></link></model>",
        f"<model name='mystery'><pose>{_pose(t, 4.5, 1.5, 0.4)}</pose><link name='l'><collision name='c'>"
        f"<geometry><cylinder><radius>0.2</radius><length>0.8</length></cylinder></geometry></collision></link></model>",
        f"<model name='robot1'><pose>{_pose(t, 4.5, 3.8, 0.2)}</pose><link name='l'><collision name='c'>"
        f"<geometry><box><size>0.3 0.3 0.4</size></box></geometry></collision></link></model>",
        f"<model name='vase'><pose>{_pose(t, 1.5, 1.5)}</pose><link name='l'><collision name='c'>"
        f"<geometry><mesh><uri>model://vase/v.dae</uri></mesh></geometry></collision></link></model>",
        "<model name='ground'><link name='l'><collision name='c'><geometry><plane><normal>0 0 1</normal>"
        "</plane></geometry></collision></link></model>",
    ]
    return f"<sdf version='1.6'><world name='room'>{''.join(models)}</world></sdf>"


@pytest.fixture
def room(tmp_path):
    room_map().save(tmp_path / "map")
    (tmp_path / "world.sdf").write_text(make_sdf())
    (tmp_path / "mapping.yaml").write_text(MAPPING)
    return tmp_path


def test_box_slices_are_exact():
    up = slice_geometries([_box((1, 2, 1, 0, 0, np.radians(30)), (1.0, 0.2, 2.0))], 0.3)[0]
    assert _area(up) == pytest.approx(0.2) and up.mean(axis=0) == pytest.approx([1, 2])
    tilt = slice_geometries([_box((0, 0, 0.3, np.radians(20), 0, 0), (1.0, 0.2, 2.0))], 0.3)[0]
    assert _area(tilt) == pytest.approx(0.2 / np.cos(np.radians(20)))
    assert slice_geometries([_box((0, 0, 2, 0, 0, 0), (1.0, 1.0, 1.0))], 0.3) == [None]


def test_cylinder_slices():
    r = 0.2
    vertical = slice_geometries([_box((0, 0, 0.5, 0, 0, 0), (r, r, 1.0), "cylinder")], 0.3)[0]
    assert _area(vertical) == pytest.approx(np.pi * r * r, rel=0.01)
    tilted = slice_geometries([_box((0, 0, 0.3, 0, np.radians(30), 0), (r, r, 2.0), "cylinder")], 0.3)[0]
    assert _area(tilted) == pytest.approx(np.pi * r * r / np.cos(np.radians(30)), rel=0.02)
    lying = slice_geometries([_box((0, 0, 0.2, 0, np.pi / 2, 0), (r, r, 2.0), "cylinder")], 0.3)[0]
    assert np.ptp(lying[:, 0]) == pytest.approx(2.0) and np.ptp(lying[:, 1]) == pytest.approx(2 * np.sqrt(r * r - 0.01), rel=0.02)


def test_thin_walls_rasterise_as_connected_lines():
    for yaw in np.radians([0.0, 17.0, 45.0, 71.0]):
        poly = slice_geometries([_box((1.5, 1.5, 0.5, 0, 0, yaw), (2.0, 0.01, 1.0))], 0.3)[0]
        r, c = rasterise(poly, (0.0, 0.0), 0.05, (60, 60))
        occ = np.zeros((60, 60), bool)
        occ[r, c] = True
        assert ndimage.label(occ)[1] == 1  # 4-connected: no ray slips through a diagonal gap
        assert 2.0 / 0.05 <= occ.sum() <= 2 * 2.0 / 0.05 + 2
    thick = slice_geometries([_box((1.5, 1.5, 0.5, 0, 0, 0), (1.0, 0.5, 1.0))], 0.3)[0]
    r, _ = rasterise(thick, (0.0, 0.0), 0.05, (60, 60))
    assert len(r) == 20 * 10  # centre-inside only for a polygon wider than two cells


def test_import_registers_maps_and_paints(room):
    out = room / "out"
    s = import_gazebo(room / "world.sdf", out, room / "map", room / "mapping.yaml")
    assert s.transform[0] == pytest.approx(0.3, abs=0.02) and s.transform[1] == pytest.approx(-0.2, abs=0.02)
    # cell centres of a 5 cm raster on a 5 m room: 0.3 deg is 13 mm at its edge, a quarter cell
    assert np.degrees(s.transform[2]) == pytest.approx(1.0, abs=0.3)
    assert s.registration["mean_after"] < s.registration["mean_before"]
    assert s.models == 6 and s.ignored_models == ("robot1",)
    assert (s.boxes, s.cylinders, s.skipped_meshes, s.mesh_models) == (len(RECTS) + 1, 1, 1, {"vase": 1})
    assert s.unknown_models == {"mystery": 1} and set(s.cells) == {"wall", "door", "unknown"}
    world = MaterialMap.load(out)
    names = [m.name for m in world.materials]
    assert names[:2] == ["wall", "door"] and names[-1] == "unknown"
    (door,) = world.legend_at(np.array([DOOR[:2]]))
    assert names[door] == "door"  # drawn over the wall it is cut into
    assert names[world.legend_at(np.array([[4.5, 1.5]]))[0]] == "unknown"
    assert world.is_free_at(np.array([[4.5, 3.8], [1.5, 1.5]])).all()  # robot ignored, mesh skipped
    wall = world.legend_id == names.index("wall")
    grid = room_map()
    assert (wall & grid.occupied).sum() / wall.sum() > 0.97
    meta = read_world_meta(out)
    assert meta["kind"] == "gazebo" and meta["registration"]["x"] == pytest.approx(s.transform[0])
    assert meta["summary"]["cells"] == s.cells and "summary" in meta and meta["height_m"] == 0.3
    assert any("transform (registered" in line for line in s.lines()) and s.to_dict()["transform"] == list(s.transform)


def test_offset_and_no_register_and_resolution(room):
    s = import_gazebo(room / "world.sdf", room / "o", room / "map", room / "mapping.yaml", offset=(0.3, -0.2, np.radians(1.0)))
    assert s.transform_source == "offset" and s.registration is None
    import_gazebo(room / "world.sdf", room / "r", room / "map", room / "mapping.yaml")
    a, b = MaterialMap.load(room / "o").occupied, MaterialMap.load(room / "r").occupied
    assert (a ^ b).sum() < 0.05 * a.sum()
    s = import_gazebo(room / "world.sdf", room / "n", room / "map", room / "mapping.yaml", register=False, resolution=0.1)
    assert s.transform == (0.0, 0.0, 0.0) and s.transform_source == "none"
    w = MaterialMap.load(room / "n")
    assert (w.width, w.height, w.resolution) == (60, 50, 0.1)


def _nothing_written(tmp_path, out):
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_malformed_sdf_writes_nothing(room):
    (room / "bad.sdf").write_text(make_sdf().replace("<size>0.12 0.8 2</size>", "<size>0.12 0.8</size>"))
    with pytest.raises(MapError, match=r"bad\.sdf: line 1: model 'ply_door' / link 'l' / collision 'c' / <box> / <size>: expected 3 numbers, got '0.12 0.8'"):
        import_gazebo(room / "bad.sdf", room / "out", room / "map", room / "mapping.yaml")
    _nothing_written(room, room / "out")


def test_non_overlapping_world_writes_nothing(room):
    (room / "far.sdf").write_text(make_sdf((-60.0, 0.0, 0.0)))
    with pytest.raises(MapError, match="does not overlap the map"):
        import_gazebo(room / "far.sdf", room / "out", room / "map", room / "mapping.yaml")
    _nothing_written(room, room / "out")


def test_mapping_with_a_material_the_map_lacks_writes_nothing(room):
    (room / "m2.yaml").write_text(MAPPING.replace("ignore:", "  - {pattern: mystery, material: granite}\nignore:"))
    with pytest.raises(MapError, match=r"m2\.yaml: line 4: rule 'mystery': material 'granite' is not a material of the map"):
        import_gazebo(room / "world.sdf", room / "out", room / "map", room / "m2.yaml")
    _nothing_written(room, room / "out")


def test_bad_arguments(room):
    for kw, match in (({"height_m": float("nan")}, "height_m"), ({"resolution": 0.0}, "resolution"), ({"offset": (1.0, 2.0)}, "offset")):
        with pytest.raises(ValueError, match=match):
            import_gazebo(room / "world.sdf", room / "out", room / "map", room / "mapping.yaml", **kw)
    with pytest.raises(MapError, match="no box or cylinder collision is cut"):
        import_gazebo(room / "world.sdf", room / "out", room / "map", room / "mapping.yaml", height_m=5.0)
    _nothing_written(room, room / "out")


# ---- the authors' CVSSP world -----------------------------------------------------------------


@pytest.fixture(scope="module")
def cvssp_world(cvssp_dataset, tmp_path_factory):
    from raspectloc_common.cvssp import import_cvssp

    base = tmp_path_factory.mktemp("cvssp_gazebo")
    import_cvssp(cvssp_dataset, base / "map")
    t0 = time.perf_counter()
    s = import_gazebo(cvssp_dataset / "gazebo" / "BA00_world.sdf", base / "world", base / "map")
    return s, time.perf_counter() - t0, base, cvssp_dataset


@pytest.mark.dataset
def test_cvssp_import_summary(cvssp_world):
    s, seconds, _, _ = cvssp_world
    assert seconds < 20
    assert s.models == 126 and s.ignored_models == ("ground_plane", "turtlebot3_burger")
    assert s.boxes == 1224 and s.skipped_meshes == 18 and s.unknown_models == {}
    assert list(s.oversized) == ["model 'metal_radiator' / link 'link' / collision 'collision'"]
    assert s.cells["wall"] > 0.9 * sum(s.cells.values())
    assert {"door", "painted wood", "metal", "plastic"} <= set(s.cells)


@pytest.mark.dataset
def test_cvssp_registration_matches_the_readme_shift(cvssp_world):
    s = cvssp_world[0]
    x, y, yaw = s.transform  # world -> map: p_map = R(yaw) p_world + (x, y)
    assert x == pytest.approx(0.47, abs=0.06) and y == pytest.approx(0.16, abs=0.06)
    assert abs(np.degrees(yaw)) < 0.2
    assert s.registration["median_after"] < 0.5 * s.registration["median_before"]


@pytest.mark.dataset
def test_cvssp_tours_lie_in_free_cells(cvssp_world):
    from raspectloc_common.trajectory import read_tum

    _, _, base, dataset = cvssp_world
    world = MaterialMap.load(base / "world")
    for k in range(3):
        poses = read_tum(dataset / "groundtruth" / f"tour{k}.tum").positions[:, :2]
        assert world.is_free_at(poses).mean() >= 0.98, f"tour{k}"
