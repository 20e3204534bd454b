import numpy as np
import pytest

from raspectloc_common.mcl import _kernels, panorama
from raspectloc_common.mcl.panorama import PanoramaCache


def _reference(room, cells, bins, max_range):
    centres = room.cell_to_world(cells)
    angles = np.arange(bins) * 2 * np.pi / bins + panorama.CAST_ANGLE_OFFSET
    hits = room.cast_rays(np.repeat(centres, bins, axis=0), np.tile(angles, len(cells)), max_range)
    return hits.range.reshape(len(cells), bins), hits.material.reshape(len(cells), bins)


@pytest.mark.parametrize("compiled", [True, False])
def test_panoramas_match_exact_ray_casting(room, monkeypatch, compiled):
    if compiled and not _kernels.available:
        pytest.skip("numba not installed")
    monkeypatch.setattr(panorama._kernels, "available", compiled)
    cache = PanoramaCache(room, bins=360, max_range=12.0)
    rng = np.random.default_rng(0)
    free = room.free_cells()
    cells = free[rng.choice(len(free), 40, replace=False)]
    xy = room.cell_to_world(cells)
    slots = cache.slots(xy)
    assert np.all(slots >= 0)
    angles = np.arange(360) * np.pi / 180
    material = cache.gather_material(slots[:, None], np.broadcast_to(angles, (40, 360)))
    ranges = cache.gather_range(slots[:, None], np.broadcast_to(angles, (40, 360)))
    ref_range, ref_material = _reference(room, cells, 360, 12.0)
    np.testing.assert_array_equal(material, ref_material)
    np.testing.assert_allclose(ranges, ref_range, atol=6e-4)  # stored in mm


@pytest.mark.skipif(not _kernels.available, reason="numba not installed")
def test_compiled_casts_in_a_hall_wider_than_the_one_byte_clearance(room):
    """A hall 30 m across at 5 cm (clearance up to 200 cells, the one-byte field caps it at
    127) with pillars: the compiled panoramas against the numpy traversal on the exact
    clearance (materials equal, ranges to the stored millimetre)."""
    from raspectloc_common.material_map import MaterialMap

    h = w = 600
    lid = np.full((h, w), -1, dtype=np.int32)
    lid[0, :], lid[-1, :], lid[:, 0], lid[:, -1] = 0, 1, 2, 3
    lid[290:300, 100:110] = 1  # pillars: hits nearer than the walls
    lid[400:405, 350:352] = 2
    hall = MaterialMap(0.05, (0.0, 0.0, 0.0), lid, room.materials, room.spectra,
                       room.spectrum_names, room.axis)  # fmt: skip
    assert int(hall._traversal_field().max()) == 127 and hall._clearance().max() > 200
    rng = np.random.default_rng(4)
    free = hall.free_cells()
    cells = free[rng.choice(len(free), 30, replace=False)]
    cache = PanoramaCache(hall, bins=360, max_range=20.0)
    slots = cache.slots(hall.cell_to_world(cells))
    angles = np.broadcast_to(np.arange(360) * np.pi / 180, (30, 360))
    ref_range, ref_material = _reference(hall, cells, 360, 20.0)
    np.testing.assert_array_equal(cache.gather_material(slots[:, None], angles), ref_material)
    np.testing.assert_allclose(cache.gather_range(slots[:, None], angles), ref_range, atol=6e-4)
    assert np.isfinite(ref_range).mean() > 0.5  # most rays reach a wall or a pillar


def test_cells_are_cast_once_and_obstacles_never(room):
    cache = PanoramaCache(room, bins=90, max_range=12.0)
    xy = np.array([[1.05, 1.05], [1.07, 1.02], [-0.05, 3.0], [50.0, 50.0]])
    slots = cache.slots(xy)
    assert slots[0] == slots[1] >= 0  # same cell
    assert slots[2] == -1 and slots[3] == -1  # inside the west wall, off the map
    assert cache.cells_filled == 1 and cache.rays_cast == 90
    cache.slots(xy)
    assert cache.rays_cast == 90


def test_gather_known_walls_and_blocked_particles(room):
    cache = PanoramaCache(room, bins=360, max_range=12.0)
    slots = cache.slots(np.array([[4.05, 3.05], [-0.05, 3.0]]))[:, None]
    east_north_west_south = np.array([[0.0, np.pi / 2, np.pi, -np.pi / 2]] * 2)
    material = cache.gather_material(slots, east_north_west_south)
    np.testing.assert_array_equal(material[0], [1, 2, 3, 0])
    np.testing.assert_array_equal(material[1], [-1, -1, -1, -1])
    ranges = cache.gather_range(slots, east_north_west_south)
    np.testing.assert_allclose(ranges[0], [3.95, 2.95, 4.05, 3.05], atol=1e-3)
    np.testing.assert_array_equal(ranges[1], 0.0)


def test_beyond_max_range_is_no_hit(room):
    cache = PanoramaCache(room, bins=360, max_range=2.0)
    slots = cache.slots(np.array([[4.05, 3.05]]))[:, None]
    assert cache.gather_material(slots, np.array([[0.0]]))[0, 0] == -1
    assert np.isinf(cache.gather_range(slots, np.array([[0.0]]))[0, 0])


def test_bad_parameters(room):
    with pytest.raises(ValueError, match="bins"):
        PanoramaCache(room, bins=2)
    with pytest.raises(ValueError, match="max_range"):
        PanoramaCache(room, max_range=100.0)


def test_rotating_sums_equal_the_gathered_categories(room):
    """The compiled per-reading-pose sum (a rotating probe on a moving robot) gives the sums of
    the numpy path's categories: sensor poses off the map, in walls and in cells never cast."""
    if not _kernels.available:
        pytest.skip("numba not installed")
    from raspectloc_common.mcl.observation import reading_poses
    from raspectloc_common.mcl.sensors import sum_rows

    rng = np.random.default_rng(3)
    n, r = 400, 36
    # Particles over the room and a margin around it (off the map, inside walls).
    poses = np.column_stack([rng.uniform(-1.0, 9.0, n), rng.uniform(-1.0, 7.0, n),
                             rng.uniform(-7.0, 7.0, n)])  # fmt: skip
    offsets = np.column_stack([np.linspace(-0.6, 0.0, r), rng.normal(0, 0.1, r),
                               np.linspace(-0.4, 0.0, r)])  # fmt: skip
    bearings = np.linspace(-np.pi, np.pi, r, endpoint=False)
    table = rng.normal(size=(r, 5))
    fast_cache, slow_cache = PanoramaCache(room, 360, 12.0), PanoramaCache(room, 360, 12.0)
    fast = fast_cache.sum_offsets(poses, offsets, bearings, table)
    at = reading_poses(poses, offsets)
    category = slow_cache.gather_material(slow_cache.slots(at[..., :2]), at[..., 2] + bearings) + 1
    np.testing.assert_allclose(fast, sum_rows(table, category), rtol=1e-13, atol=1e-13)
    assert fast_cache.cells_filled == slow_cache.cells_filled > 0  # the same cells, cast once
    cast = fast_cache.rays_cast
    fast_cache.sum_offsets(poses, offsets, bearings, table)
    assert fast_cache.rays_cast == cast


@pytest.mark.skipif(not _kernels.available, reason="numba not installed")
@pytest.mark.parametrize("capacity", [_kernels.BLOCK_CELLS, 3])
def test_cells_to_cast_in_blocks_lists_the_serial_pass_in_its_order(room, capacity):
    """Blocks of particles searched apart (as on several threads) list the cells the one pass
    lists, in its order, each once; with room for 3 cells per block it falls back to the one
    pass. The lists are checked against a plain-Python first-occurrence pass over the numpy
    path's cells (world_to_cell of reading_poses)."""
    from raspectloc_common.mcl.observation import reading_poses

    rng = np.random.default_rng(5)
    n, r = 300, 36
    poses = np.column_stack([rng.uniform(-1.0, 9.0, n), rng.uniform(-1.0, 7.0, n),
                             rng.uniform(-7.0, 7.0, n)])  # fmt: skip
    offsets = np.column_stack([np.linspace(-0.6, 0.0, r), rng.normal(0, 0.1, r),
                               np.linspace(-0.4, 0.0, r)])  # fmt: skip
    cache = PanoramaCache(room, 90, 12.0)
    cache.slots(poses[::7, :2])  # some cells cast already: those are not listed
    cells = room.world_to_cell(reading_poses(poses, offsets)[..., :2].reshape(-1, 2))
    expected, seen = [], set()
    for col, row in cells:
        inside = 0 <= col < room.width and 0 <= row < room.height
        if inside and cache._slot[row, col] == -1 and (row, col) not in seen:
            seen.add((row, col))
            expected.append(row * room.width + col)
    ox, oy, res = float(room.origin[0]), float(room.origin[1]), float(room.resolution)
    for blocks in (1, 4):
        slot = cache._slot.copy()
        out = np.empty(n * r, dtype=np.int64)
        k = _kernels.cells_to_cast(slot, ox, oy, res, poses, offsets, out, blocks=blocks,
                                   capacity=capacity)  # fmt: skip
        assert out[:k].tolist() == expected and len(expected) > 3 * 4
        assert np.all(slot.flat[expected] == _kernels.QUEUED)
        assert np.array_equal(slot == _kernels.QUEUED, np.isin(np.arange(slot.size),
                              expected).reshape(slot.shape))  # fmt: skip


@pytest.mark.skipif(not _kernels.available, reason="numba not installed")
@pytest.mark.filterwarnings("ignore:invalid value encountered in cast")  # NaN in world_to_cell
def test_compiled_cell_lookups_match_the_map(room, monkeypatch):
    # Points on cell edges, off every side, NaN, inside walls: the one-pass lookup against
    # MaterialMap.world_to_cell + in_bounds + the grid, and slots with and without it.
    rng = np.random.default_rng(8)
    res, (ox, oy) = room.resolution, room.origin[:2]
    edges = np.column_stack([ox + res * rng.integers(-3, room.width + 3, 40),
                             oy + res * rng.integers(-3, room.height + 3, 40)])  # fmt: skip
    xy = np.vstack([rng.uniform(-1.0, 9.0, (400, 2)), edges, [[np.nan, 1.0], [1.0, np.inf]]])
    free = _kernels.grid_values(room.free, float(ox), float(oy), float(res), xy, False)
    np.testing.assert_array_equal(free, room.is_free_at(xy))
    compiled = PanoramaCache(room, bins=36, max_range=12.0)
    first = compiled.slots(xy[:-2])  # casts (the numpy path), then every cell is known
    again = compiled.slots(xy[:-2])
    monkeypatch.setattr(_kernels, "available", False)
    np.testing.assert_array_equal(again, compiled.slots(xy[:-2]))
    np.testing.assert_array_equal(first, again)
    assert (again >= 0).sum() > 150 and (again == -1).sum() > 20


@pytest.mark.parametrize("compiled", [True, False])
def test_bounded_cache_keeps_the_cells_under_the_particles_and_recasts_the_rest(
    room, monkeypatch, compiled
):
    # A bound of 1,100 rows: fill 1,500 distinct cells, trim to those under 30 particles; the
    # kept rows are still the exact casts of their own cells, the dropped ones cast again.
    if compiled and not _kernels.available:
        pytest.skip("numba not installed")
    monkeypatch.setattr(panorama._kernels, "available", compiled)
    bins = 36
    cache = PanoramaCache(room, bins=bins, max_range=12.0, max_bytes=1100 * 3 * bins)
    free = room.free_cells()
    rng = np.random.default_rng(4)
    cells = free[rng.choice(len(free), 1500, replace=False)]
    xy = room.cell_to_world(cells)
    cache.slots(xy[:1000])
    assert cache.trim(xy) == 0  # 1,024 rows allocated: within the bound
    cache.slots(xy[1000:])
    assert cache.row_bytes > cache.max_bytes  # one evaluation may pass the bound
    particles = xy[rng.choice(1500, 30, replace=False)]
    assert cache.trim(particles) == 1500 - 30
    assert cache.cells_filled == 30 and cache.cells_dropped == 1470
    assert cache.row_bytes <= cache.max_bytes
    assert cache.trim(particles) == 0  # nothing new cast: nothing to do
    angles = np.broadcast_to(np.arange(bins) * 2 * np.pi / bins, (1500, bins))
    before = cache.rays_cast
    slots = cache.slots(xy)  # the kept cells are not cast again, the dropped ones are
    assert cache.rays_cast - before == 1470 * bins
    ref_range, ref_material = _reference(room, cells, bins, 12.0)
    np.testing.assert_array_equal(cache.gather_material(slots[:, None], angles), ref_material)
    np.testing.assert_allclose(cache.gather_range(slots[:, None], angles), ref_range, atol=6e-4)


def test_cache_bound_must_hold_a_row(room):
    with pytest.raises(ValueError, match="max_bytes"):
        PanoramaCache(room, bins=360, max_bytes=100)
    assert PanoramaCache(room, bins=360).trim(np.zeros((3, 2))) == 0  # unbounded


def _sum_per_particle(panorama, slots, yaws, bearings, bin_width, table):
    """sum_panorama_simultaneous's contract in plain Python: every particle summed on its own,
    reading by reading, with the kernel's bin rule (int of the half-bin-shifted sum)."""
    import math

    bins = panorama.shape[1]
    pos = [b / bin_width - bins * math.floor(b / bin_width / bins) + 0.5 for b in bearings]
    out = np.empty(len(slots))
    for i, (s, yaw) in enumerate(zip(slots, yaws, strict=True)):
        acc = 0.0
        y = yaw / bin_width
        y -= bins * math.floor(y / bins)
        for r, p in enumerate(pos):
            if s < 0:
                acc += table[r, 0]
                continue
            b = int(y + p)
            b = b - bins if b >= bins else b
            b = b - bins if b >= bins else b
            acc += table[r, panorama[s, b] + 1]
        out[i] = acc
    return out


@pytest.mark.parametrize("cloud", ["converged", "spread"])
@pytest.mark.parametrize("bearings", ["sweep", "irregular"])
def test_shared_panorama_sums_equal_a_sum_per_particle_bit_for_bit(cloud, bearings):
    # Particles sharing a cell and bins share one sum; those within the guard of a bin edge
    # (yaws at exact half bins, at bin edges) are summed alone; a spread cloud (4,000 distinct
    # particles in one block) switches to sums of its own. Same numbers either way.
    if not _kernels.available:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(11)
    bins, width = 360, 2 * np.pi / 360
    panorama_rows = rng.integers(-1, 8, (600, bins)).astype(np.int8)
    angles = (np.linspace(-np.pi, np.pi, 361) if bearings == "sweep"
              else np.sort(rng.uniform(-np.pi, np.pi, 36)))  # fmt: skip
    table = rng.normal(size=(angles.size, 9))
    n = 4000
    if cloud == "converged":
        slots = rng.integers(0, 12, n)
        yaws = rng.normal(1.0, 0.02, n)
    else:
        slots = rng.integers(0, 600, n)
        yaws = rng.uniform(-np.pi, np.pi, n)
    slots[::97] = -1
    yaws[:60] = (np.arange(60) + 0.5) * width  # at half bins: the rounding edge
    yaws[60:120] = np.arange(60) * width - np.pi  # at bin edges
    # Within rounding below a reading's carry (its float sum rounds up to the next bin),
    # then the same cell and nominal bins farther below: they must not share a sum.
    pos = angles / width - bins * np.floor(angles / width / bins) + 0.5
    edge = 1.0 - (pos[5] - np.floor(pos[5]))
    yaws[120:122] = (57.0 + edge - np.array([1e-14, 0.3 * min(edge, 1 - edge)])) * width
    slots[120:122] = 3
    slots = slots.astype(np.int64)
    got = _kernels.sum_panorama_simultaneous(panorama_rows, slots, yaws, angles, width, table)
    want = _sum_per_particle(panorama_rows, slots, yaws, angles, width, table)
    np.testing.assert_array_equal(got, want)
