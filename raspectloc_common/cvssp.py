"""Import the CVSSP BA00 dataset (RaSpectLoc paper, Thirgood et al. 2023) as a material map.

The source folder is laid out as ``../shared/datasets/cvssp-ba00``: ``map/BA00_6.yaml`` +
``BA00_6.png`` (map_server style), ``spectra/{interp512,default256,rod}/``. Its README gives
the colour legend and the world <-> pixel convention::

    col = floor(x / res + 0.5)            row = (H - 1) - floor(y / res + 0.5)

i.e. pixel centres sit on multiples of ``res``. Our format uses the standard map_server
convention (cell (col, row) covers [ox + col*res, ox + (col+1)*res)), so the import writes the
origin as (ox - res/2, oy - res/2, 0): both conventions then give the same cell for every
point. Image rows are flipped on load exactly as the README's ``(H - 1) - ...`` says.

Legend: the README's nine colours, all obstacles; wall, door, window, painted wood, metal and
plastic reference spectra 0..5, stairs, misc and unlabelled none. The few hundred anti-aliased
near-yellow pixels that match no legend colour are classed as a tenth entry "antialiased"
(occupied, no spectrum) rather than merged into "unlabelled" or the nearest colour, so every
README count stays exact; the import logs how many there are.

All eight spectra enter the library as ``spec_0`` .. ``spec_7`` (6 and 7 are used by no colour):
``interp512`` and ``default256`` as published; ``rod`` resampled linearly from the raw Raman
Open Database files onto the interp512 axis (512 points, 146.7885-1284.808 cm^-1), negative
values clipped to 0, as the dataset's own interp512 set was made.

The raw ROD files also go into the map folder as its raw spectra (``raw_spectra``), by material
name (spec_6, spec_7 by spectrum name), for the simulated instrument to start from.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from raspectloc_common import _map_io
from raspectloc_common.errors import MapError
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.raw_spectra import RawSpectrum, write_raw_spectra
from raspectloc_common.spectra import SpectralAxis

log = logging.getLogger(__name__)

# (name, RGB, spectrum index, pixel count in the dataset README's table)
LEGEND: tuple[tuple[str, tuple[int, int, int], int | None, int], ...] = (
    ("wall", (0, 0, 0), 0, 55627),
    ("door", (0, 0, 255), 1, 50127),
    ("window", (255, 0, 0), 2, 15403),
    ("painted wood", (246, 0, 223), 3, 7669),
    ("metal", (246, 223, 0), 4, 23084),
    ("plastic", (149, 62, 0), 5, 2732),
    ("stairs", (0, 255, 255), None, 3077),
    ("misc", (74, 149, 93), None, 2085),
    ("unlabelled", (168, 168, 168), None, 42),
)
ANTIALIASED = ("antialiased", (200, 180, 60))
# Raman Open Database ids in spectrum index order (dataset README).
ROD_IDS = ("1000056", "1000111", "1000025", "1000078", "1000061", "1000042", "1000103", "1000044")
INTERP512_AXIS = (146.7885, 1284.808, 512)
SPECTRA_SETS = ("interp512", "default256", "rod")


def import_cvssp(src: str | Path, out: str | Path, spectra: str = "interp512") -> MaterialMap:
    """Import dataset folder ``src`` into map folder ``out`` and return the loaded map.

    spectra : which library: "interp512" (raw counts, 512 bins), "default256" (the original
    localiser's baseline-removed set, 256 bins) or "rod" (raw ROD files resampled to 512 bins).
    """
    if spectra not in SPECTRA_SETS:
        raise ValueError(f"spectra: expected one of {', '.join(SPECTRA_SETS)}, got {spectra!r}")
    src = Path(src)
    if not src.is_dir():
        raise MapError(f"{src}: dataset folder not found")
    meta_path = src / "map" / "BA00_6.yaml"
    meta = _map_io._read_meta(meta_path)
    rgb = _map_io._read_image(meta_path.parent / meta["image"])
    legend_id, n_aliased = _classify(rgb)
    axis, library = _read_library(src / "spectra", spectra)
    materials = [Material(name, colour, index) for name, colour, index, _ in LEGEND]
    materials.append(Material(ANTIALIASED[0], ANTIALIASED[1], None))
    res = meta["resolution"]
    ox, oy = meta["origin"][:2]
    m = MaterialMap(
        res, (ox - res / 2, oy - res / 2, 0.0), legend_id[::-1], materials, library,
        [f"spec_{i}" for i in range(len(library))], axis,
        thresholds=(0, meta["occupied_thresh"], meta["free_thresh"]),
    )  # fmt: skip
    log.info(
        "CVSSP import: %d x %d cells at %g m; %d anti-aliased pixels matched no legend colour "
        "and were classed %r (occupied, no spectrum); spectra %s",
        m.width, m.height, res, n_aliased, ANTIALIASED[0], spectra,
    )  # fmt: skip
    m.save(Path(out))
    write_raw_spectra(out, _raw_rod_spectra(src / "spectra" / "rod", m))
    return MaterialMap.load(out)


def _raw_rod_spectra(folder: Path, m: MaterialMap) -> dict[str, RawSpectrum]:
    """The eight ROD files as raw spectra: by material name where a legend colour uses the
    spectrum (wall .. plastic), else by spectrum name (spec_6, spec_7)."""
    by_index = {mat.spectrum: mat.name for mat in m.materials if mat.spectrum is not None}
    out = {}
    for i, rid in enumerate(ROD_IDS):
        path = folder / f"{rid}.txt"
        wn, values = _read_two_columns(path, delimiter=None)
        name = by_index.get(i, m.spectrum_names[i])
        try:
            out[name] = RawSpectrum(name, wn, values, source=f"Raman Open Database {rid}")
        except ValueError as err:
            raise MapError(f"{path}: {err}") from err
    return out


def _classify(rgb: np.ndarray) -> tuple[np.ndarray, int]:
    """Legend index per pixel (image rows top-down); -1 white; non-legend colours antialiased."""
    return _map_io.match_colours(rgb, [colour for _, colour, _, _ in LEGEND])


def _read_library(folder: Path, which: str) -> tuple[SpectralAxis, np.ndarray]:
    if which == "rod":
        axis = SpectralAxis.linear(*INTERP512_AXIS)
        rows = [_resample_rod(folder / "rod" / f"{rid}.txt", axis) for rid in ROD_IDS]
        return axis, np.vstack(rows)
    axis, rows = None, []
    for i in range(len(ROD_IDS)):
        path = folder / which / f"spec_{i}.csv"
        wn, values = _read_two_columns(path, delimiter=",")
        try:
            this = SpectralAxis(wn)
        except ValueError as err:
            raise MapError(f"{path}: column 1 (wavenumber): {err}") from err
        if axis is None:
            axis = this
        elif not axis.same_as(this):
            raise MapError(
                f"{path}: wavenumber axis differs from spec_0.csv's ({this.n} points, {this.min}-{this.max} cm^-1 vs {axis.n}, {axis.min}-{axis.max})"
            )
        rows.append(values)
    return axis, np.vstack(rows)


def _read_two_columns(path: Path, delimiter: str | None) -> tuple[np.ndarray, np.ndarray]:
    try:
        data = np.loadtxt(path, delimiter=delimiter, usecols=(0, 1), ndmin=2)
    except OSError as err:
        raise MapError(f"{path}: cannot read: {err.strerror or err}") from err
    except ValueError as err:
        raise MapError(
            f"{path}: expected two numeric columns (wavenumber, intensity): {err}"
        ) from err
    if not np.all(np.isfinite(data)):
        raise MapError(f"{path}: holds NaN or infinite values")
    return data[:, 0], data[:, 1]


def _resample_rod(path: Path, axis: SpectralAxis) -> np.ndarray:
    wn, values = _read_two_columns(path, delimiter=None)
    if np.any(np.diff(wn) <= 0):
        raise MapError(f"{path}: wavenumbers (column 1) are not strictly increasing")
    if wn[0] > axis.min + 1.0 or wn[-1] < axis.max - 1.0:
        raise MapError(
            f"{path}: covers {wn[0]}-{wn[-1]} cm^-1, less than the axis {axis.min}-{axis.max}"
        )
    return np.clip(np.interp(axis.wavenumbers, wn, values, left=0.0, right=0.0), 0.0, None)
