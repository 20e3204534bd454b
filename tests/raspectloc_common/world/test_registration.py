"""Registration of world obstacle points to a map: known shifts recovered, non-overlap refused."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.errors import MapError
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.spectra import SpectralAxis
from raspectloc_common.world.registration import RegistrationParams, apply_transform, register

RES = 0.05
# Axis-aligned obstacle rectangles (x0, y0, x1, y1) [m]: an asymmetric room.
RECTS = [(0.5, 0.5, 5.5, 0.7), (0.5, 4.3, 5.5, 4.5), (0.5, 0.5, 0.7, 4.5), (5.3, 0.5, 5.5, 4.5),
         (2.5, 0.7, 2.7, 2.5), (2.7, 3.0, 4.0, 3.2), (1.2, 3.0, 1.8, 3.6)]  # fmt: skip


def room_map(res: float = RES) -> MaterialMap:
    h, w = int(round(5.0 / res)), int(round(6.0 / res))
    cx = (np.arange(w) + 0.5) * res
    cy = (np.arange(h) + 0.5) * res
    lid = np.full((h, w), -1, dtype=np.int32)
    for x0, y0, x1, y1 in RECTS:
        lid[np.ix_((cy >= y0) & (cy < y1), (cx >= x0) & (cx < x1))] = 0
    axis = SpectralAxis.linear(200.0, 1800.0, 32)
    spectra = np.stack([np.exp(-0.5 * ((axis.wavenumbers - c) / 20.0) ** 2) for c in (500.0, 1000.0)])
    mats = [Material("wall", (0, 0, 0), 0), Material("door", (0, 0, 255), 1)]
    return MaterialMap(res, (0.0, 0.0, 0.0), lid, mats, spectra, ["w", "d"], axis)


def map_points(grid: MaterialMap) -> np.ndarray:
    return grid.cell_to_world(np.argwhere(grid.occupied)[:, ::-1])


def inverse(t):
    x, y, yaw = t
    c, s = np.cos(yaw), np.sin(yaw)
    return (-(c * x + s * y), -(-s * x + c * y), -yaw)


def test_apply_transform_against_a_loop():
    xy = np.array([[1.0, 2.0], [-3.0, 0.5]])
    t = (0.3, -0.2, 0.4)
    out = apply_transform(xy, t)
    for p, q in zip(xy, out, strict=True):
        r = np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
        np.testing.assert_allclose(q, r @ p + [0.3, -0.2])
    np.testing.assert_allclose(apply_transform(out, inverse(t)), xy, atol=1e-12)


@pytest.mark.parametrize("truth", [(0.47, 0.16, 0.0), (-0.8, 1.1, np.radians(2.0)), (0.3, -0.25, np.radians(-1.3))])
def test_recovers_a_known_world_to_map_transform(truth):
    grid = room_map()
    rng = np.random.default_rng(3)
    pts = map_points(grid) + rng.normal(0, 0.005, (grid.occupied.sum(), 2))
    world = apply_transform(pts, inverse(truth))  # the world is the map moved by the inverse
    reg = register(world, grid)
    assert reg.x == pytest.approx(truth[0], abs=0.02) and reg.y == pytest.approx(truth[1], abs=0.02)
    assert np.degrees(reg.yaw) == pytest.approx(np.degrees(truth[2]), abs=0.15)
    assert reg.mean_after < 0.02 < reg.mean_before and reg.median_after <= reg.median_before
    assert reg.inside_after > 0.99 and reg.points == len(pts)
    d = reg.to_dict()
    assert set(d) >= {"x", "y", "yaw", "mean_before", "median_after"} and isinstance(d["points"], int)


def test_inputs_untouched_and_repeatable():
    grid = room_map()
    world = apply_transform(map_points(grid), (0.2, 0.1, 0.01))
    copy = world.copy()
    assert register(world, grid) == register(world, grid)
    np.testing.assert_array_equal(world, copy)


def test_world_that_does_not_overlap_is_refused():
    grid = room_map()
    far = map_points(grid) + [40.0, 0.0]
    with pytest.raises(MapError, match=r"does not overlap the map: .* only 0\.0 % of the world's"):
        register(far, grid)


def test_world_that_does_not_match_is_refused():
    grid = room_map()
    rng = np.random.default_rng(0)
    noise = rng.uniform([0.7, 0.7], [5.3, 4.3], (2000, 2))  # scattered over the room: no shape
    with pytest.raises(MapError, match=r"does not match the map: .*median distance"):
        register(noise, grid)


@pytest.mark.parametrize(
    ("kw", "match"),
    [({"step_m": 0}, "step_m"), ({"truncate_m": 0}, "truncate_m"), ({"min_inside": 2}, "min_inside"),
     ({"search_m": -1}, "search_m"), ({"max_points": 1}, "max_points")],
)  # fmt: skip
def test_params_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        RegistrationParams(**kw)


def test_bad_points():
    with pytest.raises(ValueError, match="points"):
        register(np.zeros((5, 3)), room_map())
    with pytest.raises(ValueError, match="points"):
        register(np.array([[0.0, np.nan]] * 4), room_map())
