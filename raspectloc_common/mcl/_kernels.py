"""Compiled loops for the filter's hot path (numba), with the same results as the numpy code.

- ``cast_panoramas``: exact first-hit grid traversal (Amanatides & Woo 1987) from cell centres
  at B bearings, jumping through free space on the clearance field as ``raycast.cast_grid``
  does (on a one-byte lower bound of it, ``MaterialMap._traversal_field``); fills
  ``PanoramaCache`` rows.
- ``gather_offset``: the panorama entry under each particle's beam.
- ``sum_rows``: sum over readings r of ``table[r, category[i, r]]``: the log-likelihood (or sum
  of cubes) of a categorical sensor model.
- ``sum_field_at_end_points``: sum over readings of a per-cell field at each reading's end
  point: the range likelihood field's whole update for one particle, in one pass.
- ``sum_panorama_simultaneous``: the same sum with the categories read straight from the
  panorama for readings that share the particle's pose (a full sweep), without building the
  (N, R) category array; particles whose cell and bins coincide share one sum.
- ``cells_to_cast`` and ``sum_panorama_offsets``: the same for readings taken from different
  sensor poses (a rotating probe on a moving robot): each reading's sensor pose, cell and bin
  computed in the loop, so the cost per update does not depend on how the readings are grouped.

Why: per update the filter touches 1,000 particles x 361 beams; numpy's fancy indexing builds
several (N, R) temporaries for that, and each new cell needs 360 rays cast. Measured in
benchmarks/reports/2026-12-14-bench-speed.md. ``available`` is False without numba; callers
then use their numpy paths (tests check that both agree).
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is part of the "all" extra
    numba = None

available = numba is not None


def use_threads(threads: int) -> int:
    """Run the parallel kernels called from this thread on ``threads`` threads (at most
    numba's NUMBA_NUM_THREADS); returns the count in use (1 without numba)."""
    if numba is None:
        return 1
    n = max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


def lookup(grid_map, grid: np.ndarray, xy: np.ndarray, outside):
    """``grid`` (H, W), a layer of ``grid_map``'s cells, at the points ``xy`` (N, 2) [m];
    ``outside`` for points off the map (``grid_values``: MaterialMap._lookup in one pass)."""
    return grid_values(grid, float(grid_map.origin[0]), float(grid_map.origin[1]),
                       float(grid_map.resolution), np.ascontiguousarray(xy, dtype=np.float64),
                       outside)  # fmt: skip


QUEUED = -3
"""Slot of a free cell ``cells_to_cast`` listed and the caller is about to cast."""
PARALLEL_MIN = 10_000
"""Particle count from which a cheap per-particle kernel runs on more than one thread."""
CELLS_PARALLEL_MIN = 100_000
"""Sensor poses (particles x readings) from which ``cells_to_cast`` searches on all threads."""
BLOCK_CELLS = 2048
"""Distinct uncast cells one block of particles may list in ``cells_to_cast`` before it falls
back to its serial pass (casting that many cells takes far longer than either pass)."""
MEMO_BLOCK_MIN = 500
"""Particles per thread from which the shared panorama sums split over the threads (each
thread its own table of sums): 1,000 converged particles 0.20 -> 0.17 ms on two."""
_SQRT2 = math.sqrt(2.0)
_JUMP_MARGIN = 0.01  # cells, as raycast._JUMP_MARGIN

if numba is not None:

    @numba.njit(cache=True)
    def _cast_one(field, x, y, dx, dy, max_cells):
        """Entry distance [cells] and (col, row) of the first occupied cell, or (-1, -1, -1).

        field: MaterialMap._traversal_field, -1 on occupied cells, else a lower bound on the
        clearance in cells.
        """
        h, w = field.shape
        sx = 1 if dx > 0 else -1
        sy = 1 if dy > 0 else -1
        t = 0.0
        ix = int(math.floor(x))
        iy = int(math.floor(y))
        while True:
            if ix < 0 or iy < 0 or ix >= w or iy >= h:
                return -1.0, -1, -1
            clearance = field[iy, ix]
            if clearance < 0:
                return t, ix, iy
            jump = clearance - _SQRT2 - _JUMP_MARGIN
            if jump >= 1.0:
                # Every point within `jump` of this cell is free: skip ahead, then find the cell.
                t += jump
                if t > max_cells:
                    return -1.0, -1, -1
                ix = int(math.floor(x + t * dx))
                iy = int(math.floor(y + t * dy))
                continue
            tx = ((ix + (sx > 0)) - x) / dx if dx != 0.0 else math.inf
            ty = ((iy + (sy > 0)) - y) / dy if dy != 0.0 else math.inf
            if tx < ty:
                t = tx
                ix += sx
            elif ty < tx:
                t = ty
                iy += sy
            else:  # through a corner: both indices step (the side cells are not touched)
                t = tx
                ix += sx
                iy += sy
            if t > max_cells:
                return -1.0, -1, -1

    @numba.njit(cache=True, parallel=True)
    def cast_panoramas(field, material_id, cells, bins, angle_offset, max_cells, ranges_out,
                       material_out):  # fmt: skip
        """Cast ``bins`` rays (at b * 2 pi / bins + angle_offset) from each cell (K, 2)'s centre.

        field: MaterialMap._traversal_field; ranges_out (K, bins) float64 [cells], -1 for no
        hit; material_out (K, bins) int. The bins' directions once per call (a cos and a sin
        per ray were a sixth of the cast).
        """
        step = 2.0 * math.pi / bins
        cos_b, sin_b = np.empty(bins), np.empty(bins)
        for b in range(bins):
            a = b * step + angle_offset
            cos_b[b], sin_b[b] = math.cos(a), math.sin(a)
        for k in numba.prange(cells.shape[0]):  # cells are independent: both cores
            x = cells[k, 0] + 0.5
            y = cells[k, 1] + 0.5
            for b in range(bins):
                t, ix, iy = _cast_one(field, x, y, cos_b[b], sin_b[b], max_cells)
                ranges_out[k, b] = t
                material_out[k, b] = material_id[iy, ix] if ix >= 0 else -1

    @numba.njit(cache=True)
    def gather_offset(table, slots, angles, bin_width):
        """out[i, r] = table[slots[i, r], bin(angles[i, r])]; slot -1 -> -1."""
        n, r_count, bins = slots.shape[0], slots.shape[1], table.shape[1]
        out = np.empty((n, r_count), dtype=np.int64)
        for i in range(n):
            for r in range(r_count):
                s = slots[i, r]
                if s < 0:
                    out[i, r] = -1
                else:
                    out[i, r] = table[s, int(np.rint(angles[i, r] / bin_width)) % bins]
        return out

    @numba.njit(cache=True)
    def sum_rows(table, category):
        """out[i] = sum_r table[r, category[i, r]]; table (R, K), category (N, R) in 0..K-1."""
        n, r_count = category.shape
        out = np.zeros(n)
        for i in range(n):
            acc = 0.0
            for r in range(r_count):
                acc += table[r, category[i, r]]
            out[i] = acc
        return out

    @numba.njit(cache=True)
    def _bearing_positions(bearings, bin_width, bins):
        """Each bearing's bin position reduced to [0, bins) and shifted by half a bin, so that
        the nearest bin of yaw + bearing is int() of the sum less at most two turns: no
        rounding call and no integer modulo per beam (a third of the sum's time; ties at
        exactly half a bin round up instead of to even)."""
        out = np.empty(bearings.shape[0])
        for r in range(bearings.shape[0]):
            v = bearings[r] / bin_width
            out[r] = v - bins * math.floor(v / bins) + 0.5
        return out

    @numba.njit(cache=True, inline="always")
    def _yaw_position(yaw, bin_width, bins):
        y = yaw / bin_width
        return y - bins * math.floor(y / bins)

    @numba.njit(cache=True)
    def _panorama_row_sum(row, yaw_pos, bearing_pos, table):
        """sum_r table[r, row[bin r] + 1] for one particle at bin position ``yaw_pos``."""
        bins = row.shape[0]
        acc = 0.0
        for r in range(bearing_pos.shape[0]):
            b = int(yaw_pos + bearing_pos[r])
            if b >= bins:
                b -= bins
                if b >= bins:
                    b -= bins
            acc += table[r, row[b] + 1]
        return acc

    @numba.njit(cache=True, inline="always")
    def _table_size(n):
        """Size of an open-addressing table for up to n keys: a power of two, at least 16 and
        2 n (half full at most, so probes stay short and an empty slot always exists)."""
        size = 16
        while size < 2 * n:
            size *= 2
        return size

    @numba.njit(cache=True, inline="always")
    def _probe(keys, key):
        """Index of ``key`` (>= 0) in ``keys`` (-1: empty; size a power of two, never full), or
        of the empty slot where it goes: multiplicative hash, linear probing."""
        mask = keys.size - 1
        h = (key * 0x9E3779B1) & mask
        while keys[h] != -1 and keys[h] != key:
            h = (h + 1) & mask
        return h

    # A particle's bins int(yaw_pos + bearing_pos[r]) are, in exact arithmetic, floor(yaw_pos)
    # + floor(bearing_pos[r]) + [f + frac(bearing_pos[r]) >= 1] with f = frac(yaw_pos): they
    # depend on the particle only through (its cell, floor(yaw_pos), how many thresholds
    # 1 - frac(bearing_pos[r]) f has passed). The float sum rounds to the exact one's floor
    # unless it lies within an ulp (1e-13 below 1024) of an integer, so particles farther
    # than _MEMO_GUARD from every threshold share their sums exactly; the others are summed
    # on their own.
    _MEMO_GUARD = 1e-9

    @numba.njit(cache=True)
    def _no_cell_sum(table):
        """sum_r table[r, 0] in reading order: a particle off the free cells."""
        acc = 0.0
        for r in range(table.shape[0]):
            acc += table[r, 0]
        return acc

    @numba.njit(cache=True)
    def _memo_block(panorama, slots, yaws, bin_width, bearing_pos, thresholds, table, none,
                    out, lo, hi):  # fmt: skip
        n, bins, r_count = hi - lo, panorama.shape[1], bearing_pos.shape[0]
        keys = np.full(_table_size(n), -1, dtype=np.int64)
        sums = np.empty(keys.size)
        shared = True  # False once most particles turn out to have bins of their own
        seen = distinct = 0
        for i in range(lo, hi):
            s = slots[i]
            if s < 0:
                out[i] = none
                continue
            yaw_pos = _yaw_position(yaws[i], bin_width, bins)
            if not shared:  # a spread cloud (global start): the table would only cost
                out[i] = _panorama_row_sum(panorama[s], yaw_pos, bearing_pos, table)
                continue
            whole = math.floor(yaw_pos)
            f = yaw_pos - whole
            k = np.searchsorted(thresholds, f, side="right")  # thresholds <= f
            if (k > 0 and f - thresholds[k - 1] < _MEMO_GUARD) or (
                k < r_count and thresholds[k] - f < _MEMO_GUARD
            ):
                out[i] = _panorama_row_sum(panorama[s], yaw_pos, bearing_pos, table)
                continue
            key = (s * (bins + 1) + int(whole)) * (r_count + 1) + k
            h = _probe(keys, key)
            if keys[h] == -1:
                keys[h] = key
                sums[h] = _panorama_row_sum(panorama[s], yaw_pos, bearing_pos, table)
                distinct += 1
            out[i] = sums[h]
            seen += 1
            if seen == 2048 and 4 * distinct > 3 * seen:
                shared = False

    @numba.njit(cache=True, parallel=True)
    def _memo_parallel(panorama, slots, yaws, bin_width, bearing_pos, thresholds, table, none,
                       out, blocks):  # fmt: skip
        n = slots.shape[0]
        for b in numba.prange(blocks):  # each block its own table: both cores
            _memo_block(panorama, slots, yaws, bin_width, bearing_pos, thresholds, table, none,
                        out, b * n // blocks, (b + 1) * n // blocks)  # fmt: skip

    def sum_panorama_simultaneous(panorama, slots, yaws, bearings, bin_width, table):
        """out[i] = sum_r table[r, panorama[slots[i], bin(yaws[i] + bearings[r])] + 1].

        panorama (S, B) int8 material (-1 none); slots (N,) (-1: not a free cell, category 0);
        table (R, M + 1) with column 0 for "no material". Particles in one cell whose yaws
        give the same bins share one sum (see _MEMO_GUARD: the same sums, bit for bit, as a
        sum per particle): a converged cloud has far fewer distinct (cell, bins) than
        particles. 100,000 converged particles (sigma 3 cm, 0.01 rad) 47 -> 3.0 ms on two
        threads, 1,000 0.39 -> 0.08 ms; a cloud spread over 0.3 m / 0.1 rad no slower
        (benchmarks/reports/2026-12-18-hot-paths.md).
        """
        bins = panorama.shape[1]
        bearing_pos = _bearing_positions(bearings, bin_width, bins)
        thresholds = np.sort(1.0 - (bearing_pos - np.floor(bearing_pos)))
        none = _no_cell_sum(table)
        out = np.empty(slots.shape[0])
        blocks = min(numba.get_num_threads(), max(slots.shape[0] // MEMO_BLOCK_MIN, 1))
        _memo_parallel(panorama, slots, yaws, bin_width, bearing_pos, thresholds, table, none,
                       out, blocks)  # fmt: skip
        return out

    @numba.njit(cache=True, parallel=True)
    def sum_field_at_end_points(field, origin_x, origin_y, resolution, poses, ends, outside):
        """out[i] = sum_r field at pose i ⊕ ends[r]; ``outside`` for end points off the grid.

        field (H, W) sampled per cell; poses (N, 3); ends (R, 2): each reading's end point in
        the particle's frame, so no trigonometry per (particle, reading), and no (N, R) array.
        """
        h, w = field.shape
        n, r_count = poses.shape[0], ends.shape[0]
        # In cell units: two multiplications per particle instead of two divisions per beam
        # (division is the slowest arithmetic in the loop). The cell of an end point can differ
        # from the metric form's only within rounding (1e-15 cells) of a cell edge.
        inv = 1.0 / resolution
        cell_ends = ends * inv
        out = np.empty(n)
        for i in numba.prange(n):
            x, y, yaw = (poses[i, 0] - origin_x) * inv, (poses[i, 1] - origin_y) * inv, poses[i, 2]
            c, s = math.cos(yaw), math.sin(yaw)
            acc = 0.0
            for r in range(r_count):
                ex, ey = cell_ends[r, 0], cell_ends[r, 1]
                col = int(math.floor(x + c * ex - s * ey))
                row = int(math.floor(y + s * ex + c * ey))
                if col < 0 or row < 0 or col >= w or row >= h:
                    acc += outside
                else:
                    acc += field[row, col]
            out[i] = acc
        return out

    @numba.njit(cache=True)
    def field_at_end_points(
        field, origin_x, origin_y, resolution, poses, bearings, ranges, outside
    ):
        """out[i, r] = field at the end point of beam r (range ranges[r]) from pose i.

        field (H, W) sampled per cell; poses (N, 3); bearings, ranges (R,) with NaN ranges
        giving ``outside``, as do end points off the grid. For beams sharing the pose.
        """
        h, w = field.shape
        n, r_count = poses.shape[0], bearings.shape[0]
        out = np.empty((n, r_count))
        for i in range(n):
            x, y, yaw = poses[i, 0], poses[i, 1], poses[i, 2]
            for r in range(r_count):
                z = ranges[r]
                if not np.isfinite(z):
                    out[i, r] = outside
                    continue
                a = yaw + bearings[r]
                col = int(math.floor((x + z * math.cos(a) - origin_x) / resolution))
                row = int(math.floor((y + z * math.sin(a) - origin_y) / resolution))
                if col < 0 or row < 0 or col >= w or row >= h:
                    out[i, r] = outside
                else:
                    out[i, r] = field[row, col]
        return out

    @numba.njit(cache=True, inline="always")
    def _sensor_cell(x, y, c, s, offset_x, offset_y, origin_x, origin_y, resolution, w, h):
        """(row, col) of the cell under the sensor pose (x, y, yaw) ⊕ offset (c, s: cos and
        sin of yaw), (-1, -1) off the grid; as observation.reading_poses and
        MaterialMap.world_to_cell compute it, operation for operation, so that the cell is the
        numpy path's (and cells_to_cast's is sum_panorama_offsets')."""
        sx = x + c * offset_x - s * offset_y
        sy = y + s * offset_x + c * offset_y
        col = int(math.floor((sx - origin_x) / resolution))
        row = int(math.floor((sy - origin_y) / resolution))
        if col < 0 or row < 0 or col >= w or row >= h:
            return -1, -1
        return row, col

    @numba.njit(cache=True)
    def _list_uncast(flat, w, h, origin_x, origin_y, resolution, poses, offsets, lo, hi, found,
                     seen, mark):  # fmt: skip
        """The distinct cells with slot -1 under particles lo..hi-1 ⊕ every offset, in order of
        their first occurrence (particle, then reading), into ``found``; returns how many, or
        -1 when there are more than found.size.

        mark: set each listed cell's slot to QUEUED (which keeps it from being listed twice);
        else ``flat`` is only read and ``seen``, an open-addressing set (``_table_size`` of
        found.size), keeps the cells listed, so that blocks can search on several threads.
        """
        if not mark:
            seen[:] = -1
        k = 0
        for i in range(lo, hi):
            x, y, yaw = poses[i, 0], poses[i, 1], poses[i, 2]
            c, s = math.cos(yaw), math.sin(yaw)
            for r in range(offsets.shape[0]):
                row, col = _sensor_cell(x, y, c, s, offsets[r, 0], offsets[r, 1], origin_x,
                                        origin_y, resolution, w, h)  # fmt: skip
                cell = row * w + col
                if row < 0 or flat[cell] != -1:
                    continue
                if mark:
                    flat[cell] = QUEUED
                else:
                    j = _probe(seen, cell)
                    if seen[j] == cell:
                        continue
                    seen[j] = cell
                if k == found.size:
                    return -1
                found[k] = cell
                k += 1
        return k

    @numba.njit(cache=True, parallel=True)
    def _list_uncast_parallel(flat, w, h, origin_x, origin_y, resolution, poses, offsets, blocks,
                              capacity):  # fmt: skip
        n = poses.shape[0]
        found = np.empty((blocks, capacity), dtype=np.int64)
        counts = np.empty(blocks, dtype=np.int64)
        for b in numba.prange(blocks):  # reads only: each block its own list and set
            seen = np.empty(_table_size(capacity), dtype=np.int64)
            counts[b] = _list_uncast(flat, w, h, origin_x, origin_y, resolution, poses, offsets,
                                     b * n // blocks, (b + 1) * n // blocks, found[b], seen,
                                     False)  # fmt: skip
        return found, counts

    def cells_to_cast(slot_grid, origin_x, origin_y, resolution, poses, offsets, out,
                      blocks=None, capacity=BLOCK_CELLS):  # fmt: skip
        """Linear indices (row * W + col) into ``out`` of the free cells not cast yet (slot -1)
        under the sensor poses ``poses[i] ⊕ offsets[r]``, each once, in order of first
        occurrence (particle, then reading); returns how many.

        A listed cell's slot is set to ``QUEUED`` (so it is listed once); the caller casts it,
        which gives it its row. From CELLS_PARALLEL_MIN sensor poses the search runs on the
        threads, each over a contiguous block of particles listing its own first occurrences;
        the lists merged in block order, keeping each cell's first, are the serial pass's list
        in its order (a cell's first occurrence overall is its first in the earliest block
        that meets it). A block meeting more than ``capacity`` distinct cells sends the call
        to the serial pass. ``blocks`` (default: one per thread, one below CELLS_PARALLEL_MIN
        sensor poses) and ``capacity`` (the cells a block may list, BLOCK_CELLS) are for tests.
        """
        h, w = slot_grid.shape
        flat = slot_grid.reshape(-1)
        n = poses.shape[0]
        if blocks is None:
            poses_count = n * offsets.shape[0]
            blocks = min(numba.get_num_threads(), max(poses_count // CELLS_PARALLEL_MIN, 1))
        if blocks > 1:
            found, counts = _list_uncast_parallel(flat, w, h, origin_x, origin_y, resolution,
                                                  poses, offsets, blocks, capacity)  # fmt: skip
            if counts.min() >= 0:
                return _merge_first(flat, found, counts, out)
        # out holds a cell per sensor pose or per map cell, so one pass never runs out of room.
        return _list_uncast(flat, w, h, origin_x, origin_y, resolution, poses, offsets, 0, n, out,
                            np.empty(0, dtype=np.int64), True)  # fmt: skip

    @numba.njit(cache=True)
    def _merge_first(flat, found, counts, out):
        """The blocks' lists in block order, each cell once (marked QUEUED), into out."""
        k = 0
        for b in range(found.shape[0]):
            for j in range(counts[b]):
                cell = found[b, j]
                if flat[cell] == -1:
                    flat[cell] = QUEUED
                    out[k] = cell
                    k += 1
        return k

    @numba.njit(cache=True, parallel=True)
    def sum_panorama_offsets(
        panorama, slot_grid, origin_x, origin_y, resolution, poses, offsets, bearings,
        bin_width, table,
    ):  # fmt: skip
        """out[i] = sum_r table[r, panorama[slot(p_i ⊕ o_r), bin(yaw_i + o_r.yaw + b_r)] + 1].

        For readings taken from different sensor poses (a rotating probe on a moving robot):
        the sensor pose of reading r is ``poses[i] ⊕ offsets[r]``; its cell's panorama row
        (``slot_grid``: >= 0 a row, < 0 not a free cell -> category 0) at the beam's bin.
        Every free cell reached must have been cast first (``cells_to_cast``). No (N, R)
        array.
        """
        h, w = slot_grid.shape
        n, r_count, bins = poses.shape[0], offsets.shape[0], panorama.shape[1]
        # Bin positions as sum_panorama_simultaneous: once per reading (its yaw offset plus
        # bearing) and once per particle.
        reading_pos = _bearing_positions(offsets[:, 2] + bearings, bin_width, bins)
        out = np.zeros(n)
        for i in numba.prange(n):  # particles are independent: both cores
            x, y, yaw = poses[i, 0], poses[i, 1], poses[i, 2]
            c, s = math.cos(yaw), math.sin(yaw)
            yaw_pos = _yaw_position(yaw, bin_width, bins)
            acc = 0.0
            for r in range(r_count):
                row, col = _sensor_cell(x, y, c, s, offsets[r, 0], offsets[r, 1], origin_x,
                                        origin_y, resolution, w, h)  # fmt: skip
                if row < 0:
                    acc += table[r, 0]
                    continue
                slot = slot_grid[row, col]
                if slot < 0:
                    acc += table[r, 0]
                    continue
                b = int(yaw_pos + reading_pos[r])
                if b >= bins:
                    b -= bins
                    if b >= bins:
                        b -= bins
                acc += table[r, panorama[slot, b] + 1]
            out[i] = acc
        return out

    @numba.njit(cache=True)
    def weighted_moments(poses, weights):
        """(total weight, mean x, mean y, mean yaw, resultant length R, covariance (3, 3)) of
        ``poses`` (N, 3) with ``weights`` (N,): estimate.weighted_estimate's mean and
        covariance (yaw deviations wrapped about the circular mean as geometry.wrap_angle
        wraps them) and circular_std's R, in two passes and no (N, 3) temporaries."""
        n = poses.shape[0]
        total = sx = sy = ss = sc = 0.0
        for i in range(n):
            w = weights[i]
            total += w
            sx += w * poses[i, 0]
            sy += w * poses[i, 1]
            ss += w * math.sin(poses[i, 2])
            sc += w * math.cos(poses[i, 2])
        mx, my = sx / total, sy / total
        yaw = math.atan2(ss / total, sc / total)
        r = math.hypot(sc, ss) / total
        cov = np.zeros((3, 3))
        two_pi = 2.0 * math.pi
        for i in range(n):
            w = weights[i] / total
            dx, dy = poses[i, 0] - mx, poses[i, 1] - my
            d = poses[i, 2] - yaw + math.pi
            d = d - two_pi * math.floor(d / two_pi) - math.pi
            if d >= math.pi:
                d -= two_pi
            cov[0, 0] += w * dx * dx
            cov[0, 1] += w * dx * dy
            cov[0, 2] += w * dx * d
            cov[1, 1] += w * dy * dy
            cov[1, 2] += w * dy * d
            cov[2, 2] += w * d * d
        cov[1, 0], cov[2, 0], cov[2, 1] = cov[0, 1], cov[0, 2], cov[1, 2]
        return total, mx, my, yaw, r, cov

    @numba.njit(cache=True, inline="always")
    def _wrap(a):
        """geometry.wrap_angle of one angle, operation for operation (Python's float modulo,
        which numba compiles, and numpy's are both C's fmod with the result moved to the
        divisor's sign)."""
        two_pi = 2.0 * math.pi
        out = (a + math.pi) % two_pi - math.pi
        return out - two_pi if out >= math.pi else out

    @numba.njit(cache=True)
    def _noisy_increment_rows(poses, eps, rot1, trans, rot2, out, lo, hi):
        for i in range(lo, hi):
            r1 = _wrap(rot1 - eps[i, 0])
            t = trans - eps[i, 1]
            r2 = _wrap(rot2 - eps[i, 2])
            heading = poses[i, 2] + r1
            out[i, 0] = poses[i, 0] + t * math.cos(heading)
            out[i, 1] = poses[i, 1] + t * math.sin(heading)
            out[i, 2] = _wrap(heading + r2)

    @numba.njit(cache=True, parallel=True)
    def _noisy_increment_parallel(poses, eps, rot1, trans, rot2, out, blocks):
        n = poses.shape[0]
        for b in numba.prange(blocks):  # particles are independent: both cores
            _noisy_increment_rows(poses, eps, rot1, trans, rot2, out, b * n // blocks,
                                  (b + 1) * n // blocks)  # fmt: skip

    def apply_noisy_increment(poses, eps, rot1, trans, rot2):
        """motion.sample's poses: each particle moved by (rot1, trans, rot2) less its noise
        eps[i] (already scaled by the standard deviations) in its own heading frame, yaw
        wrapped; as sample_increments + apply_increments compute it, with no (N, 3)
        temporaries. Below PARALLEL_MIN particles on one thread: at 1,000, starting a second
        thread cost more than it saved (0.21 against 0.17 ms, benchmarks/hot_paths.py run
        before this split; the report's motion rows are after it)."""
        n = poses.shape[0]
        out = np.empty((n, 3))
        blocks = min(numba.get_num_threads(), max(n // PARALLEL_MIN, 1))
        if blocks == 1:
            _noisy_increment_rows(poses, eps, rot1, trans, rot2, out, 0, n)
        else:
            _noisy_increment_parallel(poses, eps, rot1, trans, rot2, out, blocks)
        return out

    @numba.njit(cache=True)
    def grid_values(grid, origin_x, origin_y, resolution, xy, outside):
        """grid[cell of xy[i]] for points xy (N, 2) [m], ``outside`` off the grid (or NaN):
        MaterialMap.world_to_cell + in_bounds + the lookup in one pass, the cell computed as
        world_to_cell computes it, operation for operation."""
        h, w = grid.shape
        out = np.empty(xy.shape[0], dtype=grid.dtype)
        for i in range(xy.shape[0]):
            fc = math.floor((xy[i, 0] - origin_x) / resolution)
            fr = math.floor((xy[i, 1] - origin_y) / resolution)
            if fc >= 0 and fr >= 0 and fc < w and fr < h:  # False for NaN
                out[i] = grid[int(fr), int(fc)]
            else:
                out[i] = outside
        return out

    @numba.njit(cache=True)
    def systematic_indices(weights, total, offset, count):
        """resampling.low_variance_resample's indices from ``weights`` (N,) summing to
        ``total``: for the pointers (offset + i) / count, i < count, the number of entries of
        cumsum(weights / total) (its last entry set to 1) <= the pointer (searchsorted, side
        "right"), at most N - 1. The pointers increase, so one merge walk that sums as it goes
        (the running sum in np.cumsum's order) replaces the cumulative array and a binary
        search per pointer, with the same indices."""
        n = weights.shape[0]
        out = np.empty(count, dtype=np.int64)
        j = 0
        cumulative = 1.0 if n == 1 else weights[0] / total
        for i in range(count):
            pointer = (offset + i) / count
            while j < n and cumulative <= pointer:
                j += 1
                if j == n - 1:
                    cumulative = 1.0  # as the numpy form: no pointer left unmatched
                elif j < n:
                    cumulative += weights[j] / total
            out[i] = j if j < n else n - 1
        return out
