"""Material maps: an occupancy grid whose obstacle cells carry a material and its Raman spectrum.

Folder format (``MaterialMap.load`` / ``MaterialMap.save``)::

    map.yaml         ROS map_server style: image, resolution [m/cell], origin [x, y, yaw]
                     (yaw must be 0), negate (0/1), occupied_thresh, free_thresh; optional
                     width, height (cells; checked against the image), materials (legend file,
                     default materials.yaml), library (library folder, default library),
                     spectra (old-form library file, default spectra.csv).
    map.png          RGB image. A pixel whose colour is a legend entry is an obstacle of that
                     material (every legend entry is an obstacle, with or without a spectrum);
                     white is free; another grey value v is classed with map_server's rule
                     p = (255 - v) / 255 (v / 255 if negate): p > occupied_thresh occupied,
                     p < free_thresh free, otherwise unknown. Any other colour is an error.
    materials.yaml   materials: list of {name, colour: [r, g, b], spectrum: column or null}.
    library/         the spectral library (``raspectloc_common.library``): library.yaml of
                     metadata, axis.csv, one CSV per spectrum. When present it is the library
                     and spectra.csv, if any, is ignored.
    spectra.csv      (old form, without library/) header row ``wavenumber_cm-1,<name>,...``;
                     one row per axis point
                     (strictly increasing wavenumbers [cm^-1]), one column per spectrum.
                     No name columns: an empty library on that axis (a map imported from an
                     occupancy grid by ``raspectloc_common.occupancy``, not labelled yet).

Cells: cell (col, row) covers x in [ox + col*res, ox + (col+1)*res) and y in
[oy + row*res, oy + (row+1)*res). Image row 0 is the top of the map, so arrays here are stored
with rows flipped: ``occupied[row, col]`` has row 0 at the bottom (row index grows with y).

Attributes: resolution, origin (x, y, yaw), width, height, occupied / free / unknown bool
(height, width), legend_id int32 (height, width) (legend entry, -1 none), material_id int32
(height, width) (spectrum library index, -1 for free cells and for obstacles without a
spectrum), materials (tuple of ``Material``), spectra (M, n) raw library spectra,
spectrum_names, axis (``SpectralAxis``), source (folder or None), library (the
``SpectralLibrary`` read from library/, for its metadata; None for the old form or a map built
from arrays). All arrays are read-only.

``save`` writes the library folder form when the map came from one (``library``) or the target
folder holds a library already, and the old spectra.csv otherwise (the hotel generator, the
CVSSP importer and the occupancy import write that); ``raspectloc library migrate`` converts.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from raspectloc_common import _map_io, embedded
from raspectloc_common.errors import MapError
from raspectloc_common.library import SpectralLibrary
from raspectloc_common.raycast import RayHits, cast_grid, chebyshev_clearance
from raspectloc_common.spectra import SpectralAxis

__all__ = ["Material", "MaterialMap", "MapError", "RayHits"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Material:
    """A legend entry: name, RGB colour in the image, spectrum library index (None: none)."""

    name: str
    colour: tuple[int, int, int]
    spectrum: int | None


def _readonly(a: np.ndarray, dtype) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


class MaterialMap:
    """Occupancy grid + per-cell material + spectra library. See the module docstring."""

    def __init__(
        self,
        resolution: float,
        origin: tuple[float, float, float],
        legend_id: np.ndarray,
        materials: list[Material] | tuple[Material, ...],
        spectra: np.ndarray,
        spectrum_names: list[str] | tuple[str, ...],
        axis: SpectralAxis,
        occupied: np.ndarray | None = None,
        unknown: np.ndarray | None = None,
        source: Path | None = None,
        thresholds: tuple[int, float, float] = (0, 0.65, 0.196),
        library: SpectralLibrary | None = None,
    ) -> None:
        """Build a map from arrays (rows growing with y); ``occupied`` defaults to legend cells.

        legend_id : int (H, W), -1 or a legend index. spectra : (M, n) on ``axis``.
        thresholds : (negate, occupied_thresh, free_thresh), kept for ``save``.
        library : the library folder the spectra came from (metadata for ``save``), or None.
        """
        if not (np.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution: must be finite and > 0, got {resolution}")
        if len(origin) != 3 or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin: expected 3 finite numbers (x, y, yaw), got {origin}")
        if origin[2] != 0:
            raise ValueError(
                f"origin: yaw must be 0 (rotated maps are not supported), got {origin[2]}"
            )
        lid = np.asarray(legend_id)
        if lid.ndim != 2 or lid.size == 0:
            raise ValueError(f"legend_id: expected a non-empty 2-D array, got shape {lid.shape}")
        self.materials = tuple(materials)
        if lid.min() < -1 or lid.max() >= len(self.materials):
            raise ValueError(f"legend_id: values must be in -1..{len(self.materials) - 1}")
        self.spectra = _readonly(spectra, np.float64)
        self.spectrum_names = tuple(str(s) for s in spectrum_names)
        self.axis = axis
        self._check_library()
        self.resolution = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]), 0.0)
        self.height, self.width = lid.shape
        self.legend_id = _readonly(lid, np.int32)
        occ = (lid >= 0) if occupied is None else (np.asarray(occupied, dtype=bool) | (lid >= 0))
        unk = np.zeros(lid.shape, bool) if unknown is None else np.asarray(unknown, dtype=bool)
        for name, a in (("occupied", occ), ("unknown", unk)):
            if a.shape != lid.shape:
                raise ValueError(f"{name}: expected shape {lid.shape}, got {a.shape}")
        self.occupied = _readonly(occ, bool)
        self.unknown = _readonly(unk & ~occ, bool)
        self.free = _readonly(~occ & ~self.unknown, bool)
        lut = np.array([-1 if m.spectrum is None else m.spectrum for m in self.materials] + [-1])
        self.material_id = _readonly(lut[lid], np.int32)
        self.source = source
        self.thresholds = thresholds
        self.library = library
        self._cache: dict[object, np.ndarray] = {}

    def _check_library(self) -> None:
        m = len(self.spectrum_names)
        if self.spectra.shape != (m, self.axis.n):
            raise ValueError(
                f"spectra: expected shape ({m}, {self.axis.n}) for {m} names on a "
                f"{self.axis.n}-point axis, got {self.spectra.shape}"
            )
        if len(set(self.spectrum_names)) != m:
            raise ValueError(f"spectrum_names: duplicates in {self.spectrum_names}")
        names = [mat.name for mat in self.materials]
        if len(set(names)) != len(names):
            raise ValueError(f"materials: duplicate names in {names}")
        for mat in self.materials:
            if mat.spectrum is not None and not 0 <= mat.spectrum < m:
                raise ValueError(
                    f"materials: {mat.name!r} spectrum index {mat.spectrum} not in 0..{m - 1}"
                )

    # ---- files -------------------------------------------------------------------------------
    @classmethod
    def load(cls, folder: str | Path) -> MaterialMap:
        """Read a map folder (see the module docstring); any defect raises ``MapError``.

        A relative folder that does not exist but names an embedded map (``maps/hotel``) is
        read from the package (``raspectloc_common.embedded``), so it works from any folder.
        """
        return _map_io.load(cls, Material, embedded.locate(folder))

    def save(self, folder: str | Path) -> Path:
        """Write this map as a folder (map.yaml, map.png, materials.yaml, and library/ or
        spectra.csv: see the module docstring)."""
        return _map_io.save(self, Path(folder))

    # ---- geometry ----------------------------------------------------------------------------
    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """xy : (N, 2) [m] -> (N, 2) int64 (col, row); may lie outside the map."""
        xy = _points(xy, "xy")
        return np.floor((xy - self.origin[:2]) / self.resolution).astype(np.int64)

    def cell_to_world(self, cells: np.ndarray) -> np.ndarray:
        """cells : (N, 2) int (col, row) -> (N, 2) [m] cell centres."""
        c = _points(cells, "cells")
        return (c + 0.5) * self.resolution + np.asarray(self.origin[:2])

    def in_bounds(self, cells: np.ndarray) -> np.ndarray:
        """cells : (N, 2) (col, row) -> bool (N,): inside the grid."""
        c = _points(cells, "cells")
        return (c[:, 0] >= 0) & (c[:, 0] < self.width) & (c[:, 1] >= 0) & (c[:, 1] < self.height)

    def _lookup(self, grid: np.ndarray, xy: np.ndarray, outside) -> np.ndarray:
        cells = self.world_to_cell(xy)
        ok = self.in_bounds(cells)
        out = np.full(len(cells), outside, dtype=grid.dtype)
        out[ok] = grid[cells[ok, 1], cells[ok, 0]]
        return out

    def is_free_at(self, xy: np.ndarray) -> np.ndarray:
        """xy : (N, 2) [m] -> bool (N,); points outside the map are not free."""
        return self._lookup(self.free, xy, False)

    def material_at(self, xy: np.ndarray) -> np.ndarray:
        """xy : (N, 2) [m] -> int (N,) spectrum library index (-1: none or outside)."""
        return self._lookup(self.material_id, xy, -1)

    def legend_at(self, xy: np.ndarray) -> np.ndarray:
        """xy : (N, 2) [m] -> int (N,) legend entry index (-1: none or outside)."""
        return self._lookup(self.legend_id, xy, -1)

    def free_cells(self) -> np.ndarray:
        """(K, 2) int64 (col, row) of every free cell, row-major order."""
        rc = np.argwhere(self.free)
        return rc[:, ::-1].astype(np.int64)

    # ---- distance fields ---------------------------------------------------------------------
    def distance_to_obstacle(self) -> np.ndarray:
        """(H, W) [m]: Euclidean distance from each cell centre to the nearest occupied centre."""
        return self._distance("obstacle", self.occupied)

    def distance_to_material(self, k: int) -> np.ndarray:
        """(H, W) [m]: distance to the nearest cell of spectrum index ``k`` (inf if none)."""
        if not 0 <= int(k) < len(self.spectrum_names):
            raise ValueError(
                f"k: spectrum index must be in 0..{len(self.spectrum_names) - 1}, got {k}"
            )
        return self._distance(("material", int(k)), self.material_id == int(k))

    def _distance(self, key: object, mask: np.ndarray) -> np.ndarray:
        if key not in self._cache:
            from scipy.ndimage import distance_transform_edt  # lazy: the probe has no scipy

            if mask.any():
                d = distance_transform_edt(~mask) * self.resolution
            else:
                d = np.full(mask.shape, np.inf)
            d.setflags(write=False)
            self._cache[key] = d
        return self._cache[key]

    def _clearance(self) -> np.ndarray:
        """Lower bound on obstacle distance in cells, for ray-cast jumps (scipy if present)."""
        if "clearance" not in self._cache:
            try:
                d = self.distance_to_obstacle() / self.resolution
            except ImportError:
                d = chebyshev_clearance(self.occupied)
            self._cache["clearance"] = d
        return self._cache["clearance"]

    def _traversal_field(self) -> np.ndarray:
        """int8 (H, W) for the compiled panorama casts (``mcl._kernels.cast_panoramas``): -1 on
        occupied cells, elsewhere the clearance in whole cells, capped at 127. Floored and capped
        it is still a lower bound, so a jump on it stays in free space and the traversal meets
        the same first obstacle; one byte per cell in one array, where the occupancy grid and the
        float64 clearance (9 bytes in two) kept the traversal waiting on memory
        (benchmarks/reports/2026-12-18-hot-paths-cast.md)."""
        if "traversal" not in self._cache:
            field = np.minimum(np.floor(self._clearance()), 127.0).astype(np.int8)
            field[self.occupied] = -1
            field.setflags(write=False)
            self._cache["traversal"] = field
        return self._cache["traversal"]

    # ---- ray casting -------------------------------------------------------------------------
    def cast_rays(
        self, origins: np.ndarray, angles: np.ndarray, max_range: float, accelerate: bool = True
    ) -> RayHits:
        """First occupied cell along each ray (see ``raycast.cast_grid``).

        origins : (N, 2) [m]; angles : (N,) [rad, world frame]; max_range : [m].
        ``accelerate`` jumps through free space on the distance field; results are identical.
        """
        clearance = self._clearance() if accelerate else None
        ranges, cells = cast_grid(
            self.occupied, self.resolution, self.origin[:2], origins, angles, max_range, clearance
        )
        hit = cells[:, 0] >= 0
        material = np.full(len(ranges), -1, dtype=np.int32)
        legend = np.full(len(ranges), -1, dtype=np.int32)
        material[hit] = self.material_id[cells[hit, 1], cells[hit, 0]]
        legend[hit] = self.legend_id[cells[hit, 1], cells[hit, 0]]
        return RayHits(range=ranges, material=material, legend=legend, cell=cells)

    # ---- derived maps ------------------------------------------------------------------------
    def with_obstacles(
        self,
        cells: np.ndarray,
        name: str,
        spectrum: np.ndarray | None = None,
        colour: tuple[int, int, int] | None = None,
        spectrum_name: str | None = None,
    ) -> MaterialMap:
        """A copy with ``cells`` (K, 2) (col, row) made obstacles of material ``name``.

        An existing legend name is reused (then ``spectrum`` must be None). A new name gets a
        legend entry (``colour`` or an unused one) and, if ``spectrum`` (n,) on ``self.axis`` is
        given, a new library column ``spectrum_name`` (default: ``name``). This map is unchanged.
        """
        c = _points(cells, "cells").astype(np.int64)
        if not np.all(self.in_bounds(c)):
            raise ValueError("cells: some cells lie outside the map")
        materials = list(self.materials)
        spectra, names = self.spectra, list(self.spectrum_names)
        known = {m.name: i for i, m in enumerate(materials)}
        if name in known:
            if spectrum is not None:
                raise ValueError(f"spectrum: material {name!r} exists already; pass spectrum=None")
            lid_new = known[name]
        else:
            index = None
            if spectrum is not None:
                s = np.asarray(spectrum, dtype=np.float64)
                if s.shape != (self.axis.n,) or not np.all(np.isfinite(s)):
                    raise ValueError(
                        f"spectrum: expected {self.axis.n} finite values on the map axis, got shape {s.shape}"
                    )
                spectra = np.vstack([spectra, s[None, :]])
                names.append(spectrum_name or name)
                index = len(names) - 1
            used = {m.colour for m in materials}
            colour = tuple(int(v) for v in colour) if colour is not None else _unused_colour(used)
            if colour in used or colour == (255, 255, 255):
                raise ValueError(f"colour: {colour} is white or used by another material")
            materials.append(Material(name, colour, index))
            lid_new = len(materials) - 1
        lid = np.array(self.legend_id)
        lid[c[:, 1], c[:, 0]] = lid_new
        return MaterialMap(
            self.resolution, self.origin, lid, materials, spectra, names, self.axis,
            occupied=self.occupied, unknown=self.unknown, thresholds=self.thresholds,
            library=self.library,
        )  # fmt: skip

    def cell_counts(self) -> np.ndarray:
        """int (L,): number of cells of each legend entry."""
        ids = self.legend_id[self.legend_id >= 0]
        return np.bincount(ids, minlength=len(self.materials))

    def __repr__(self) -> str:
        return (
            f"MaterialMap({self.width}x{self.height} cells at {self.resolution} m, "
            f"origin={self.origin}, {len(self.materials)} materials, "
            f"{len(self.spectrum_names)} spectra x {self.axis.n} bins, source={self.source})"
        )


def _points(a: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim == 1 and p.shape == (2,):
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (N, 2), got {p.shape}")
    return p


def _unused_colour(used: set[tuple[int, int, int]]) -> tuple[int, int, int]:
    """A deterministic colour not in ``used`` and not grey (greys carry occupancy)."""
    for k in range(1, 4096):
        c = ((k * 97) % 256, (k * 57 + 80) % 256, (k * 151 + 30) % 256)
        if c not in used and not (c[0] == c[1] == c[2]):
            return c
    raise ValueError("colour: no unused colour left")
