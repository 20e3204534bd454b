"""perturb_world on a tiny hand-made map: each perturbation's counts and cells."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from raspectloc_common.world import _segments
from raspectloc_common.world.perturb import PerturbParams, perturb_world
from tests.raspectloc_common.world._tiny import DOOR, RES, WALL, WOOD, tiny_map


def _run(seed: int = 0, keep_clear=None, **kw):
    return perturb_world(tiny_map(), PerturbParams(**kw), np.random.default_rng(seed), keep_clear)


def _names(m):
    return np.array([mat.name for mat in m.materials] + [None], dtype=object)[m.legend_id]


def test_no_perturbation_is_the_map():
    m = tiny_map()
    world, s = perturb_world(m, PerturbParams(), np.random.default_rng(0))
    np.testing.assert_array_equal(world.legend_id, m.legend_id)
    assert s.segments_total == 10 and s.segments_mislabelled == 0 and s.doors_opened == 0
    assert s.doors_found == 1 and s.furniture_found == 2 and s.wall_segments_offset == 0


@pytest.mark.parametrize(("length", "count"), [(2.0, 10), (1.0, 16), (100.0, 6)])
def test_segments_are_straight_runs_cut_by_length(length, count):
    m = tiny_map()
    segs = _segments.wall_segments(m.legend_id == WALL, WALL, RES, length)
    assert len(segs) == count
    cover = np.zeros(m.legend_id.shape, int)
    for s in segs:
        cover[s.rows, s.cols] += 1
        along = s.cols if s.horizontal else s.rows
        across = s.rows if s.horizontal else s.cols
        assert (along.max() - along.min() + 1) * RES <= length + 1e-9
        assert across.max() - across.min() + 1 <= 2  # walls are 2 cells thick
    np.testing.assert_array_equal(cover, (m.legend_id == WALL).astype(int))  # a partition


def test_mislabel_relabels_whole_segments():
    m = tiny_map()
    world, s = _run(seed=3, mislabel_fraction=0.3)
    assert s.segments_total == 10 and s.segments_mislabelled == 3
    changed = world.legend_id != m.legend_id
    assert changed.sum() == s.cells_mislabelled
    assert np.all(m.legend_id[changed] == WALL)
    new = world.legend_id[changed]
    assert np.all(np.isin(new, [DOOR, WOOD]))  # another material with a spectrum (not glass)
    segs = _segments.wall_segments(m.legend_id == WALL, WALL, RES, 2.0)
    hit = 0
    for seg in segs:
        c = changed[seg.rows, seg.cols]
        assert c.all() or not c.any()  # whole segments, no salt
        if c.all():
            hit += 1
            assert len(set(world.legend_id[seg.rows, seg.cols].tolist())) == 1
    assert hit == 3
    np.testing.assert_array_equal(world.occupied, m.occupied)


def test_mislabel_all_segments():
    m = tiny_map()
    world, s = _run(mislabel_fraction=1.0)
    assert s.segments_mislabelled == 10 and s.cells_mislabelled == int((m.legend_id == WALL).sum())
    assert not np.any(world.legend_id == WALL)


def test_doors_opened():
    world, s = _run(door_toggle_p=1.0)
    assert (s.doors_found, s.doors_opened, s.door_cells_opened) == (1, 1, 16)
    assert world.free[12:20, 19:21].all()
    assert np.all(world.legend_id[20:26, 28:34] == DOOR)  # the desk is not a door
    world0, s0 = _run(door_toggle_p=0.0)
    assert s0.doors_opened == 0 and np.all(world0.legend_id[12:20, 19:21] == DOOR)


def _shift_of(map_cells: np.ndarray, world_cells: np.ndarray) -> tuple[int, int]:
    d = np.round(world_cells.mean(axis=0) - map_cells.mean(axis=0)).astype(int)
    return int(d[0]), int(d[1])


def test_furniture_moved_into_free_cells_by_at_most_m():
    m = tiny_map()
    for seed in range(5):
        world, s = _run(seed=seed, move_furniture_m=0.3)
        assert (s.furniture_found, s.furniture_moved, s.furniture_skipped) == (2, 2, 0)
        for mat, box in ((WOOD, np.s_[0:32, 0:19]), (DOOR, np.s_[16:32, 22:39])):
            before = np.argwhere(m.legend_id[box] == mat)
            after = np.argwhere(world.legend_id[box] == mat)
            dr, dc = _shift_of(before, after)
            assert 0 < np.hypot(dr, dc) * RES <= 0.3 + 1e-9
            np.testing.assert_array_equal(np.sort(before + [dr, dc], axis=0), np.sort(after, axis=0))
        moved = (world.legend_id >= 0) & (m.legend_id < 0)
        assert m.free[moved].all()  # only into free cells
        assert world.occupied.sum() == m.occupied.sum()


def test_furniture_skipped_when_no_room():
    _, s = _run(move_furniture_m=0.05)  # less than a cell
    assert (s.furniture_moved, s.furniture_skipped) == (0, 2)
    pose = np.array([[0.8, 0.8, 0.0], [3.1, 2.3, 0.0]])  # centres of the box and the desk
    world, s = _run(move_furniture_m=0.3, keep_clear=pose, keep_clear_m=1.0)
    assert (s.furniture_moved, s.furniture_skipped) == (0, 2)
    np.testing.assert_array_equal(world.legend_id, tiny_map().legend_id)


def test_obstacles_added_in_free_space_with_clearance():
    m = tiny_map()
    tour = np.column_stack([np.linspace(0.5, 1.6, 12), np.full(12, 2.0), np.zeros(12)])
    world, s = _run(seed=2, add_obstacles=3, obstacle_clearance_m=0.3, keep_clear=tour,
                    keep_clear_m=0.4)  # fmt: skip
    assert s.obstacles_added == 3 and s.obstacles_skipped == 0
    names = [mat.name for mat in world.materials]
    assert "unknown" in names
    unk = world.legend_id == names.index("unknown")
    assert world.materials[names.index("unknown")].spectrum is not None
    assert m.free[unk].all()
    d_obst = distance_transform_edt(~m.occupied) * RES
    assert d_obst[unk].min() >= 0.3 - 1e-9
    tour_cells = m.world_to_cell(tour[:, :2])
    rc = np.argwhere(unk)
    d_tour = np.min(np.hypot(*(rc[:, None, ::-1] - tour_cells[None]).transpose(2, 0, 1)), axis=1)
    assert d_tour.min() * RES >= 0.4 - 1e-9
    assert world.is_free_at(tour[:, :2]).all()
    # each obstacle 0.2-0.6 m: 3 pieces, each at least the centre cell and at most 0.6 m across
    pieces = _segments.components(unk)
    assert len(pieces) == 3
    for rows, cols in pieces:
        assert (max(np.ptp(rows), np.ptp(cols)) + 1) * RES <= 0.6 * np.sqrt(2) + RES


def test_obstacles_of_map_materials_and_errors():
    m = tiny_map()
    world, s = _run(add_obstacles=2, obstacle_material="random", obstacle_clearance_m=0.2)
    assert s.obstacles_added == 2 and len(world.materials) == len(m.materials)
    new = (world.legend_id >= 0) & (m.legend_id < 0)
    assert new.any() and np.all(np.isin(world.legend_id[new], [WALL, DOOR, WOOD]))
    world, _ = _run(add_obstacles=1, obstacle_material="wood", obstacle_clearance_m=0.2)
    assert np.all(world.legend_id[(world.legend_id >= 0) & (m.legend_id < 0)] == WOOD)
    with pytest.raises(ValueError, match="obstacle_material: 'marble'"):
        _run(add_obstacles=1, obstacle_material="marble")
    _, s = _run(add_obstacles=2, obstacle_clearance_m=5.0)  # nowhere that far from everything
    assert (s.obstacles_added, s.obstacles_skipped) == (0, 2)


def test_wall_offset_shifts_segments_without_holes():
    m = tiny_map()
    world, s = _run(seed=4, wall_offset_m=0.1)
    assert (s.wall_segments_offset, s.wall_segments_blocked) == (10, 0)
    # mid-span of the bottom wall (rows 1-2) moved by exactly one row, up or down
    col = world.occupied[:, 10]
    assert col[0:4].tolist() in ([True, True, False, False], [False, False, True, True])
    assert not np.array_equal(world.occupied, m.occupied)
    # the room stays closed: rays from inside both halves all hit within the room
    for origin in ((1.0, 1.5), (3.0, 1.0)):
        angles = np.linspace(-np.pi, np.pi, 720, endpoint=False)
        hits = world.cast_rays(np.tile(origin, (720, 1)), angles, 10.0)
        assert np.all(hits.cell[:, 0] >= 0) and hits.range.max() < 4.5
    _, s = _run(wall_offset_m=0.04)  # rounds to no cell
    assert s.wall_segments_offset == 0


def test_wall_offset_blocked_by_keep_clear():
    pose = np.array([[0.35, 1.5, 0.0]])  # inside, beside the left wall (cols 1-2)
    world, s = _run(seed=4, wall_offset_m=0.1, keep_clear=pose, keep_clear_m=0.2)
    assert s.wall_segments_blocked >= 1
    assert world.is_free_at(pose[:, :2]).all()


def test_same_seed_same_world_and_input_untouched():
    m = tiny_map()
    before = np.array(m.legend_id)
    kw = dict(mislabel_fraction=0.3, door_toggle_p=0.5, move_furniture_m=0.3, add_obstacles=2,
              wall_offset_m=0.1, obstacle_clearance_m=0.2)  # fmt: skip
    a, sa = perturb_world(m, PerturbParams(**kw), np.random.default_rng(7))
    b, sb = perturb_world(m, PerturbParams(**kw), np.random.default_rng(7))
    np.testing.assert_array_equal(a.legend_id, b.legend_id)
    assert sa == sb
    c, _ = perturb_world(m, PerturbParams(**kw), np.random.default_rng(8))
    assert not np.array_equal(a.legend_id, c.legend_id)
    np.testing.assert_array_equal(m.legend_id, before)
    assert len(m.materials) == 4


def test_fallback_wall_material_is_the_most_common():
    _, s = _run(wall_materials=("plaster",), mislabel_fraction=0.5)
    assert s.wall_materials == ("wall",) and s.segments_mislabelled == 5


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"mislabel_fraction": 1.5}, "mislabel_fraction: must be in 0..1"),
        ({"mislabel_fraction": float("nan")}, "mislabel_fraction"),
        ({"door_toggle_p": -0.1}, "door_toggle_p: must be in 0..1"),
        ({"move_furniture_m": -1.0}, "move_furniture_m: must be finite and >= 0"),
        ({"wall_offset_m": float("inf")}, "wall_offset_m"),
        ({"add_obstacles": -1}, "add_obstacles: must be an integer >= 0"),
        ({"add_obstacles": 1.5}, "add_obstacles"),
        ({"segment_length_m": 0.0}, "segment_length_m: must be finite and > 0"),
        ({"obstacle_size_m": (0.6, 0.2)}, "obstacle_size_m"),
        ({"obstacle_shapes": ("cone",)}, "obstacle_shapes"),
        ({"wall_materials": "wall"}, "wall_materials"),
        ({"wall_materials": ()}, "wall_materials"),
    ],
)
def test_params_range_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        PerturbParams(**kw)


def test_keep_clear_shape_error():
    with pytest.raises(ValueError, match="keep_clear"):
        _run(keep_clear=np.zeros((3, 4)))


def test_cvssp_perturbed_keeps_tours_free(cvssp_dataset, tmp_path):
    from raspectloc_common.cvssp import import_cvssp
    from raspectloc_common.trajectory import read_tum

    grid = import_cvssp(cvssp_dataset, tmp_path / "map")
    tours = np.vstack([read_tum(p).poses for p in sorted((cvssp_dataset / "groundtruth").glob("*.tum"))])
    params = PerturbParams(mislabel_fraction=0.1, door_toggle_p=0.3)
    world, s = perturb_world(grid, params, np.random.default_rng(0), keep_clear=tours)
    assert s.wall_materials == ("wall",)
    assert 200 <= s.segments_total <= 2000
    assert s.segments_mislabelled == round(0.1 * s.segments_total)
    assert 20 <= s.doors_found <= 200
    assert 0.15 * s.doors_found <= s.doors_opened <= 0.45 * s.doors_found
    free_in_map = grid.is_free_at(tours[:, :2])
    assert free_in_map.mean() > 0.99
    assert world.is_free_at(tours[free_in_map, :2]).all()
    assert (world.occupied & ~grid.occupied).sum() == 0  # mislabels and doors only free cells
