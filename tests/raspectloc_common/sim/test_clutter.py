"""Clutter placement: constraints, distinct spectra, the localiser's map untouched."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.sim.clutter import (
    CLUTTER_PEAKS,
    ClutterParams,
    clutter_spectra,
    place_clutter,
)

from .conftest import AXIS, peaks, room_map


def _truth_xy() -> np.ndarray:
    """An L-shaped path through the 10 m x 10 m room."""
    s = np.linspace(0.0, 1.0, 200)
    leg1 = np.column_stack([1.0 + 7.0 * s, np.full_like(s, 5.0)])
    leg2 = np.column_stack([np.full_like(s, 8.0), 5.0 - 3.5 * s])
    return np.vstack([leg1, leg2])


def _cell_distance(world, cells, xy):
    """Exact distance from each point xy (N, 2) to the nearest of the square cells (K, 2)."""
    lo = world.cell_to_world(cells) - 0.5 * world.resolution
    hi = lo + world.resolution
    d = np.maximum(np.maximum(lo[None] - xy[:, None], xy[:, None] - hi[None]), 0.0)
    return np.hypot(d[..., 0], d[..., 1]).min()


def test_placement_constraints():
    world = room_map()
    params = ClutterParams(count=12)
    truth = _truth_xy()
    res = place_clutter(world, truth, params, np.random.default_rng(0))
    assert len(res.obstacles) == 12
    covered = np.zeros((world.height, world.width), dtype=int)
    for ob in res.obstacles:
        assert params.min_size_m <= ob.size_m <= params.max_size_m
        assert ob.shape in ("box", "cylinder")
        assert np.all(world.free[ob.cells[:, 1], ob.cells[:, 0]])  # was free space
        assert _cell_distance(world, ob.cells, truth) >= params.clearance_m
        assert np.hypot(*(truth - ob.centre).T).min() <= params.max_distance_m + 0.1
        # The footprint is about the right area (cell centres inside the shape).
        area = ob.cells.shape[0] * world.resolution**2
        nominal = ob.size_m**2 * (np.pi / 4 if ob.shape == "cylinder" else 1.0)
        assert 0.4 * nominal <= area <= 2.0 * nominal + 2 * world.resolution**2
        covered[ob.cells[:, 1], ob.cells[:, 0]] += 1
    assert covered.max() == 1  # no two obstacles share a cell
    new = res.world_map.occupied & ~world.occupied
    np.testing.assert_array_equal(new, covered > 0)
    # Each clutter cell carries a spectrum that is not in the localiser's library.
    mid = res.world_map.material_id[new]
    assert np.all(mid >= world.spectra.shape[0])


def test_the_localisers_map_is_untouched_and_placement_repeats():
    world = room_map()
    occ, lib = np.array(world.occupied), np.array(world.spectra)
    a = place_clutter(world, _truth_xy(), ClutterParams(count=8), np.random.default_rng(3))
    b = place_clutter(world, _truth_xy(), ClutterParams(count=8), np.random.default_rng(3))
    np.testing.assert_array_equal(world.occupied, occ)
    np.testing.assert_array_equal(world.spectra, lib)
    assert len(world.materials) == 1
    np.testing.assert_array_equal(a.world_map.legend_id, b.world_map.legend_id)
    c = place_clutter(world, _truth_xy(), ClutterParams(count=8), np.random.default_rng(4))
    assert not np.array_equal(a.world_map.legend_id, c.world_map.legend_id)


def test_zero_count_returns_the_same_map():
    world = room_map()
    res = place_clutter(world, _truth_xy(), ClutterParams(count=0), np.random.default_rng(0))
    assert res.world_map is world and res.obstacles == ()


def test_too_little_room_places_fewer_with_a_warning(caplog):
    world = room_map(12)  # 1.2 m room: nothing fits 0.6 m away from a path through its middle
    truth = np.array([[0.6, 0.6]])
    res = place_clutter(
        world, truth, ClutterParams(count=3, attempts_per_obstacle=20), np.random.default_rng(0)
    )
    assert res.obstacles == ()
    assert "placed 0 of 3" in caplog.text


def test_clutter_spectra_are_distinct_from_the_library():
    # A library that holds polystyrene itself: the polystyrene clutter entry must be dropped.
    ps = peaks(*[(c, h) for c, h in CLUTTER_PEAKS["polystyrene"]], width=12.0 / 2.3548)
    library = np.stack([ps * 50.0 + 100.0, peaks((500, 1.0))])
    out = clutter_spectra(AXIS, library, max_similarity=0.8)
    assert "polystyrene" not in out
    assert {"ptfe", "cellulose", "pvc"} <= set(out)
    for s in out.values():
        assert s.shape == (AXIS.n,) and np.all(np.isfinite(s)) and s.max() > 0
    # Entries with fewer than two peaks on the axis are skipped (sulfur: 153, 219, 473 in).
    narrow = type(AXIS).linear(600.0, 900.0, 100)
    assert "sulfur" not in clutter_spectra(narrow, np.zeros((0, 100)))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"count": -1}, "count"),
        ({"min_size_m": 0.7}, "min_size_m"),
        ({"shapes": ("cone",)}, "shapes"),
        ({"clearance_m": -0.1}, "clearance_m"),
        ({"max_similarity": 0.0}, "max_similarity"),
        ({"max_distance_m": 0.5}, "max_distance_m"),
    ],
)
def test_params_reject_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ClutterParams(**kwargs)


def test_bad_truth_is_rejected():
    with pytest.raises(ValueError, match="truth_xy"):
        place_clutter(
            room_map(), np.zeros((0, 2)), ClutterParams(count=1), np.random.default_rng(0)
        )
