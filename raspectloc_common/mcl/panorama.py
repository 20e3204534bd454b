"""Per-cell panoramas: the first obstacle (range, material) at each of B bearings from a cell.

Ray casting decides the filter's speed (1,000 particles x 361 bearings = 361k rays per update).
Particles cluster, so most rays of an update start in a few hundred cells that earlier updates
already saw. A panorama stores, for a free cell's centre, the range and material of the first
occupied cell at each of ``bins`` evenly spaced world bearings; a full-circle scan from a
particle is then a gather of its cell's row at bearing bins shifted by the particle's yaw.
Panoramas are cast lazily, the first time a particle lands in a cell, and kept.

Approximation: the ray starts at the cell centre (within res/sqrt(2) of the particle) and the
bearing is rounded to the nearest bin (within 180/bins degrees). Memory: 3 bytes per bearing per
visited cell (uint16 range in millimetres, int8 material), about 1 KB per cell at 360 bins, plus
a 4-byte slot per map cell.

Bound: with ``max_bytes`` the rows' memory is held near that bound. ``trim(xy)``, called by the
filter before each likelihood evaluation (never inside one, so no row moves under a slot in use),
keeps the rows of the cells under the points ``xy`` (the particles) and drops the others when the
rows (allocated, not only filled) are over the bound; a dropped cell is cast again if a particle
comes back to it. One evaluation may grow the rows beyond the bound (a spread cloud meets many
new cells); the next trim brings them back, unless the cells under the particles alone need more.
"""

from __future__ import annotations

import numpy as np

from raspectloc_common.material_map import MaterialMap
from raspectloc_common.mcl import _kernels

NO_HIT_MM = np.iinfo(np.uint16).max
"""Stored range meaning "nothing within the cache's max range"."""

CAST_ANGLE_OFFSET = 1e-7
"""[rad] added to every panorama bearing when casting: a ray from a cell centre at exactly
45 degrees passes exactly through cell corners, where the first hit is decided by rounding
(and differs between implementations); 1e-7 rad moves the ray 2e-5 cells off a corner at
12 m, far beyond rounding, and nowhere near a bin's width."""


class PanoramaCache:
    """Lazily filled panoramas of a ``MaterialMap`` (see the module docstring).

    bins : number of bearing bins over the full circle; max_range : [m], at most 65.5 m.
    """

    def __init__(
        self,
        grid_map: MaterialMap,
        bins: int = 360,
        max_range: float = 12.0,
        max_bytes: int | None = None,
    ):
        if bins < 4:
            raise ValueError(f"bins: must be >= 4, got {bins}")
        if not 0 < max_range < NO_HIT_MM / 1000.0:
            raise ValueError(f"max_range: must lie in (0, {NO_HIT_MM / 1000.0}) m, got {max_range}")
        if max_bytes is not None and max_bytes < 3 * bins:
            raise ValueError(f"max_bytes: must hold at least one row ({3 * bins} bytes), got "
                             f"{max_bytes}")  # fmt: skip
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        self.cells_dropped = 0
        self._kept = 0  # cells kept by the last trim
        self.map = grid_map
        self.bins = int(bins)
        self.max_range = float(max_range)
        self.bin_width = 2.0 * np.pi / self.bins
        # -1: free, not cast yet; -2: occupied or unknown, never cast; (-3: being cast, see
        # _kernels.cells_to_cast).
        self._slot = np.where(grid_map.free, -1, -2).astype(np.int32)
        self._ranges_mm = np.empty((0, self.bins), dtype=np.uint16)
        self._material = np.empty((0, self.bins), dtype=np.int8)
        self._filled = 0
        self.rays_cast = 0

    @property
    def cells_filled(self) -> int:
        return self._filled

    @property
    def nbytes(self) -> int:
        return int(self._slot.nbytes + self.row_bytes)

    @property
    def row_bytes(self) -> int:
        """Memory of the panorama rows, allocated (what ``max_bytes`` bounds) [bytes]."""
        return int(self._ranges_mm.nbytes + self._material.nbytes)

    def _row_limit(self) -> int | None:
        return None if self.max_bytes is None else self.max_bytes // (3 * self.bins)

    def trim(self, xy: np.ndarray) -> int:
        """Drop the rows of the cells not under the points ``xy`` (N, 2) [m] when the rows are
        over ``max_bytes``; returns how many cells were dropped (0 without a bound)."""
        limit = self._row_limit()
        # Over the bound, and with cells cast since the last trim (when the cells under the
        # particles alone need more than the bound, a trim per evaluation would drop nothing).
        if limit is None or self._ranges_mm.shape[0] <= limit or self._filled <= self._kept:
            return 0
        under = self._slot_at(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
        kept = np.unique(under[under >= 0])
        dropped = self._filled - kept.size
        renumber = np.full(self._filled, -1, dtype=np.int32)
        renumber[kept] = np.arange(kept.size, dtype=np.int32)
        cast = self._slot >= 0
        self._slot[cast] = renumber[self._slot[cast]]  # dropped cells: -1, "not cast yet"
        capacity = max(kept.size, min(limit, max(2 * kept.size, 1024)))
        for name in ("_ranges_mm", "_material"):
            old = getattr(self, name)
            rows = np.empty((capacity, self.bins), dtype=old.dtype)  # a new, smaller block
            rows[: kept.size] = old[kept]
            setattr(self, name, rows)
        self._filled = self._kept = int(kept.size)
        self.cells_dropped += int(dropped)
        return int(dropped)

    def bearing_bins(self, angles: np.ndarray) -> np.ndarray:
        """Nearest bin index of world bearings ``angles`` [rad] (any shape)."""
        return np.rint(np.asarray(angles) / self.bin_width).astype(np.int64) % self.bins

    def slots(self, xy: np.ndarray) -> np.ndarray:
        """Panorama row of the cell under each point ``xy`` (..., 2); -1 if not a free cell.

        Casts the panoramas of free cells not seen before.
        """
        xy = np.asarray(xy, dtype=np.float64)
        flat = xy.reshape(-1, 2)
        slot = self._slot_at(flat)
        missing = slot == -1  # few: the cells particles moved onto
        if missing.any():
            self._fill_cells(self.map.world_to_cell(flat[missing]))
            slot = self._slot_at(flat)
        return np.maximum(slot, -1).astype(np.int64).reshape(xy.shape[:-1])

    def _slot_at(self, flat: np.ndarray) -> np.ndarray:
        """The slot grid's entry (-1 not cast, -2 not a free cell or off the map) under each
        point ``flat`` (N, 2) [m], casting nothing; one compiled pass when numba is there."""
        if _kernels.available:
            return _kernels.lookup(self.map, self._slot, flat, -2)
        cells = self.map.world_to_cell(flat)
        inside = self.map.in_bounds(cells)
        out = np.full(flat.shape[0], -2, dtype=np.int64)
        out[inside] = self._slot[cells[inside, 1], cells[inside, 0]]
        return out

    def _fill_cells(self, cells: np.ndarray) -> None:
        """Cast the free, not yet cast cells ``cells`` (K, 2) (col, row), repeats allowed."""
        # Unique cells by linear index: np.unique(axis=0) on (K, 2) rows was 2/3 of an update.
        self._fill_linear(np.unique(cells[:, 1] * self.map.width + cells[:, 0]))

    def _fill_linear(self, linear: np.ndarray) -> None:
        """``_fill`` of distinct cells given by linear index row * W + col."""
        width = self.map.width
        self._fill(np.column_stack([linear % width, linear // width]))

    def gather_material(self, slots: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """Material (-1 none, or not a free cell) at panorama rows ``slots`` and world bearings
        ``angles``, both (N, R) (or slots (N, 1) for beams sharing the particle's cell)."""
        return self._gather(self._material, slots, angles, fill=-1)

    def sum_simultaneous(
        self, slots: np.ndarray, yaws: np.ndarray, bearings: np.ndarray, table: np.ndarray
    ) -> np.ndarray | None:
        """sum_r table[r, material + 1] over beams sharing each particle's pose, or None
        without the compiled kernels. slots (N,), yaws (N,) [rad], bearings (R,), table (R, M + 1)."""
        if not _kernels.available or self._filled == 0:
            return None
        return _kernels.sum_panorama_simultaneous(
            self._material, np.ascontiguousarray(slots, dtype=np.int64), np.ascontiguousarray(yaws),
            np.ascontiguousarray(bearings), self.bin_width, np.ascontiguousarray(table),
        )  # fmt: skip

    def sum_offsets(
        self, poses: np.ndarray, offsets: np.ndarray, bearings: np.ndarray, table: np.ndarray
    ) -> np.ndarray | None:
        """sum_r table[r, material + 1] over readings from the sensor poses ``poses ⊕ offsets``
        (N, 3) and (R, 3), casting the cells they reach first; None without the compiled
        kernels. The same sums as ``gather_material`` on ``reading_poses`` (up to the bin of a
        beam within 1e-12 of a bin edge), with no (N, R) array."""
        if not _kernels.available:
            return None
        grid = self.map
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        offsets = np.ascontiguousarray(offsets, dtype=np.float64)
        ox, oy, res = float(grid.origin[0]), float(grid.origin[1]), float(grid.resolution)
        # First the cells the readings reach that have no panorama yet (a cheap pass: no
        # panorama or table reads), then the sums. Summing first and redoing the particles
        # that met a new cell was slower: a converged cloud entering new ground meets new
        # cells with nearly every particle (measured at 100,000 particles x 36 readings).
        found = np.empty(min(self._slot.size, poses.shape[0] * offsets.shape[0]), dtype=np.int64)
        k = _kernels.cells_to_cast(self._slot, ox, oy, res, poses, offsets, found)
        if k:
            linear = found[:k]
            try:
                self._fill_linear(linear)
            except BaseException:  # never leave a cell marked as being cast
                self._slot.flat[linear] = -1
                raise
        return _kernels.sum_panorama_offsets(
            self._material, self._slot, ox, oy, res, poses, offsets,
            np.ascontiguousarray(bearings, dtype=np.float64), self.bin_width,
            np.ascontiguousarray(table),
        )  # fmt: skip

    def gather_range(self, slots: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """Range [m] (inf: nothing within ``max_range``; 0: not a free cell), as ``gather_material``."""
        mm = self._gather(self._ranges_mm, slots, angles, fill=0)
        return np.where(mm == NO_HIT_MM, np.inf, mm * 1e-3)

    def _gather(
        self, table: np.ndarray, slots: np.ndarray, angles: np.ndarray, fill: int
    ) -> np.ndarray:
        if self._filled == 0:
            return np.full(np.broadcast_shapes(slots.shape, angles.shape), fill, dtype=np.int64)
        if _kernels.available:
            slots_full = np.ascontiguousarray(np.broadcast_to(slots, angles.shape), dtype=np.int64)
            out = _kernels.gather_offset(
                table, slots_full, np.ascontiguousarray(angles), self.bin_width
            )
            return np.where(slots_full >= 0, out, fill) if fill != -1 else out
        slots_b, bins = np.broadcast_arrays(slots, self.bearing_bins(angles))
        valid = slots_b >= 0
        out = table[np.where(valid, slots_b, 0), bins].astype(np.int64)
        return np.where(valid, out, fill)

    def _fill(self, cells: np.ndarray) -> None:
        """Cast the panoramas of ``cells`` (K, 2) (col, row), all free and not yet cast."""
        k = cells.shape[0]
        self._reserve(self._filled + k)
        if _kernels.available:
            ranges, material = self._cast_compiled(cells)
        else:
            centres = self.map.cell_to_world(cells)
            angles = np.arange(self.bins) * self.bin_width + CAST_ANGLE_OFFSET
            origins = np.repeat(centres, self.bins, axis=0)
            hits = self.map.cast_rays(origins, np.tile(angles, k), self.max_range)
            ranges, material = hits.range.reshape(k, self.bins), hits.material.reshape(k, self.bins)
        mm = np.where(np.isfinite(ranges), np.rint(ranges * 1e3), NO_HIT_MM)
        rows = slice(self._filled, self._filled + k)
        self._ranges_mm[rows] = mm.astype(np.uint16)
        self._material[rows] = material.astype(np.int8)
        self._slot[cells[:, 1], cells[:, 0]] = np.arange(self._filled, self._filled + k)
        self._filled += k
        self.rays_cast += k * self.bins

    def _cast_compiled(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        grid = self.map
        ranges = np.empty((cells.shape[0], self.bins))
        material = np.empty((cells.shape[0], self.bins), dtype=np.int64)
        _kernels.cast_panoramas(
            grid._traversal_field(), grid.material_id, np.ascontiguousarray(cells, dtype=np.int64),
            self.bins, CAST_ANGLE_OFFSET, self.max_range / grid.resolution, ranges, material,
        )  # fmt: skip
        ranges = np.where(ranges >= 0, ranges * grid.resolution, np.inf)
        return ranges, material

    def _reserve(self, needed: int) -> None:
        capacity = self._ranges_mm.shape[0]
        if needed <= capacity:
            return
        new_capacity = max(needed, 2 * capacity, 1024)
        limit = self._row_limit()
        if limit is not None:  # grow up to the bound, beyond it only as far as needed
            new_capacity = max(needed, min(new_capacity, limit))
        for name in ("_ranges_mm", "_material"):
            old = getattr(self, name)
            grown = np.empty((new_capacity, self.bins), dtype=old.dtype)
            grown[: self._filled] = old[: self._filled]
            setattr(self, name, grown)
