"""diff_world and render_diff on the tiny map: exact counts and first-hit agreement by a loop."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.world.diff import DIFF_COLOURS, OCCUPIED, diff_world, render_diff
from raspectloc_common.world.perturb import PerturbParams, perturb_world
from tests.raspectloc_common.world._tiny import RES, WALL, tiny_legend, tiny_map

TOUR = np.column_stack([np.linspace(0.6, 3.6, 40), np.linspace(1.2, 2.2, 40),
                        np.linspace(-3.0, 3.0, 40)])  # fmt: skip


def _world(m: MaterialMap, lid: np.ndarray) -> MaterialMap:
    return MaterialMap(m.resolution, m.origin, lid, m.materials, m.spectra, m.spectrum_names, m.axis)


def test_world_equal_to_map():
    m = tiny_map()
    d = diff_world(m, m, TOUR)
    assert (d.world_only, d.map_only, d.mislabelled) == (0, 0, 0)
    assert d.both == d.same == int(m.occupied.sum()) and d.cells == 42 * 32
    assert d.rays["agreement"] == 1.0 and d.rays["different"] == 0.0
    assert d.rays["rays"] == 40 * 36 and d.rays["poses"] == 40
    assert all(b["agreement"] in (1.0, None) for b in d.rays["bands"])
    assert sum(b["rays"] for b in d.rays["bands"]) == d.rays["rays"]
    assert diff_world(m, m).rays is None


def test_known_relabel_added_and_removed_cells():
    m = tiny_map()
    lid = tiny_legend()
    lid[1:3, 5:10] = 2  # 10 wall cells relabelled wood
    lid[15, 10:13] = 3  # 3 new glass cells in free space
    lid[6:8, 6:10] = -1  # 8 wood cells removed
    d = diff_world(_world(m, lid), m)
    assert (d.mislabelled, d.world_only, d.map_only) == (10, 3, 8)
    assert d.both == int(m.occupied.sum()) - 8
    wall, wood, glass = d.by_material["wall"], d.by_material["wood"], d.by_material["glass"]
    assert wall["relabelled_from"] == 10 and wall["map"] - wall["world"] == 10
    assert wood["relabelled_to"] == 10 and wood["map_only"] == 8 and wood["map"] == 16
    assert glass == {"map": 0, "world": 3, "same": 0, "map_only": 0, "world_only": 3,
                     "relabelled_from": 0, "relabelled_to": 0}  # fmt: skip


def test_compared_on_the_map_grid_at_another_resolution():
    m = tiny_map()
    fine = MaterialMap(RES / 2, m.origin, np.kron(tiny_legend(), np.ones((2, 2), int)),
                       m.materials, m.spectra, m.spectrum_names, m.axis)  # fmt: skip
    d = diff_world(fine, m, TOUR)
    assert (d.world_only, d.map_only, d.mislabelled, d.cells) == (0, 0, 0, 42 * 32)
    assert d.rays["agreement"] > 0.97  # same walls; rays cross cells differently
    small = MaterialMap(RES, m.origin, tiny_legend()[:, :21], m.materials, m.spectra,
                        m.spectrum_names, m.axis)  # fmt: skip
    d = diff_world(small, m)  # outside the world counts as not occupied
    assert d.world_only == 0 and d.map_only == int(m.occupied[:, 21:].sum())


def _loop_agreement(world, grid, poses, bearings, max_range):
    """Plain loop over single-ray casts without the distance-field acceleration."""
    names_w = [mat.name for mat in world.materials]
    names_m = [mat.name for mat in grid.materials]
    agree = total = 0
    band = {}
    for x, y, yaw in poses:
        for k in range(bearings):
            a = np.array([yaw + 2 * np.pi * k / bearings])
            hw = world.cast_rays(np.array([[x, y]]), a, max_range, accelerate=False)
            hm = grid.cast_rays(np.array([[x, y]]), a, max_range, accelerate=False)
            nw = names_w[hw.legend[0]] if hw.cell[0, 0] >= 0 else None
            nm = names_m[hm.legend[0]] if hm.cell[0, 0] >= 0 else None
            ok = nw == nm
            agree += ok
            total += 1
            r = hw.range[0]
            key = "no hit" if nw is None else ("0-1" if r < 1 else "1-3" if r < 3 else "3-max")
            band.setdefault(key, []).append(ok)
    return agree / total, {k: float(np.mean(v)) for k, v in band.items()}


def test_agreement_matches_a_plain_loop():
    m = tiny_map()
    params = PerturbParams(mislabel_fraction=0.4, door_toggle_p=1.0, move_furniture_m=0.3,
                           add_obstacles=2, obstacle_clearance_m=0.2)  # fmt: skip
    world, _ = perturb_world(m, params, np.random.default_rng(1), keep_clear=TOUR)
    d = diff_world(world, m, TOUR[::4], bearings=12, max_range=4.0)
    expect, bands = _loop_agreement(world, m, TOUR[::4], 12, 4.0)
    assert d.rays["agreement"] == pytest.approx(expect, abs=1e-12)
    assert 0.2 < expect < 1.0
    got = {b["band"]: b["agreement"] for b in d.rays["bands"] if b["rays"]}
    assert [b["band"] for b in d.rays["bands"]] == ["0-1 m", "1-3 m", "3-4 m", "no hit"]
    for key, name in (("0-1", "0-1 m"), ("1-3", "1-3 m"), ("3-max", "3-4 m"), ("no hit", "no hit")):
        if key in bands:
            assert got[name] == pytest.approx(bands[key], abs=1e-12)
    r = d.rays
    assert r["same"] + r["neither"] + r["different"] + r["world_only"] + r["map_only"] == pytest.approx(1.0)


def test_tour_subsampled_to_at_most_max_poses():
    m = tiny_map()
    long_tour = np.repeat(TOUR, 30, axis=0)
    d = diff_world(m, m, long_tour, bearings=4)
    assert d.rays["poses"] <= 500 and d.rays["rays"] == d.rays["poses"] * 4
    assert diff_world(m, m, long_tour, bearings=4, max_poses=10).rays["poses"] == 10


@pytest.mark.parametrize(
    ("kw", "match"),
    [({"tour_poses": np.zeros((3, 2))}, "tour_poses"), ({"tour_poses": TOUR, "bearings": 0}, "bearings"),
     ({"tour_poses": TOUR, "max_range": -1.0}, "max_range")],
)  # fmt: skip
def test_diff_errors(kw, match):
    m = tiny_map()
    with pytest.raises(ValueError, match=match):
        diff_world(m, m, **kw)


def test_unlabelled_occupied_cells_have_a_name():
    m = tiny_map()
    occ = np.zeros(m.legend_id.shape, bool)
    occ[15, 15] = True
    grey = MaterialMap(RES, m.origin, tiny_legend(), m.materials, m.spectra, m.spectrum_names,
                       m.axis, occupied=occ)  # fmt: skip
    d = diff_world(grey, m)
    assert d.world_only == 1 and d.by_material[OCCUPIED]["world_only"] == 1


def test_render_diff_colours(tmp_path):
    m = tiny_map()
    lid = tiny_legend()
    lid[1:3, 5:10] = 2  # mislabelled
    lid[15, 10] = WALL  # world only
    lid[6, 6] = -1  # map only
    out = tmp_path / "d.png"
    legend = render_diff(_world(m, lid), m, out, tour=TOUR)
    assert legend == DIFF_COLOURS
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (32, 42, 3)
    at = lambda row, col: tuple(img[31 - row, col])  # noqa: E731 - image row 0 is the top
    assert at(1, 6) == DIFF_COLOURS["mislabelled (both occupied, different material)"]
    assert at(15, 10) == DIFF_COLOURS["world only"]
    assert at(6, 6) == DIFF_COLOURS["map only"]
    assert at(1, 30) == DIFF_COLOURS["occupied in both, same material"]
    assert at(25, 5) == DIFF_COLOURS["free in both"]
    assert (img == DIFF_COLOURS["tour"]).all(axis=2).sum() >= 20
    with pytest.raises(OSError):
        render_diff(m, m, tmp_path / "missing" / "d.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png"]
