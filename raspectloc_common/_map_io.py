"""Reading and writing material-map folders (format: see ``raspectloc_common.material_map``).

Every defect raises ``MapError`` naming the file, the field and the value.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image

from raspectloc_common.config import load_yaml
from raspectloc_common.errors import ConfigError, MapError
from raspectloc_common.library import LIBRARY_DIR, read_csv_table, write_library
from raspectloc_common.spectra import SpectralAxis

log = logging.getLogger(__name__)

MAP_YAML = "map.yaml"
_YAML_KEYS = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh",
              "mode", "width", "height", "materials", "spectra", "library"}  # fmt: skip
_WHITE = (255, 255, 255)


def _read_yaml(path: Path) -> Any:
    """``config.load_yaml``, with its error raised as a ``MapError`` (a map folder is at fault)."""
    try:
        return load_yaml(path)
    except ConfigError as err:
        raise MapError(str(err)) from err


def _number(path: Path, meta: dict, key: str, default: float | None = None) -> float:
    value = meta.get(key, default)
    if value is None:
        raise MapError(f"{path}: field {key!r} is missing")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MapError(f"{path}: field {key!r} must be a finite number, got {value!r}")
    return float(value)


def _read_meta(path: Path) -> dict:
    meta = _read_yaml(path)
    if not isinstance(meta, dict):
        raise MapError(
            f"{path}: expected a mapping of map_server fields, got {type(meta).__name__}"
        )
    unknown = sorted(set(meta) - _YAML_KEYS)
    if unknown:
        raise MapError(
            f"{path}: unknown field {unknown[0]!r} (known: {', '.join(sorted(_YAML_KEYS))})"
        )
    res = _number(path, meta, "resolution")
    if res <= 0:
        raise MapError(f"{path}: field 'resolution' must be > 0 [m/cell], got {res}")
    origin = meta.get("origin")
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapError(f"{path}: field 'origin' must be [x, y, yaw], got {origin!r}")
    origin = [_number(path, {"origin": v}, "origin") for v in origin]
    if origin[2] != 0:
        raise MapError(
            f"{path}: field 'origin' yaw must be 0 (rotated maps unsupported), got {origin[2]}"
        )
    negate = meta.get("negate", 0)
    if negate not in (0, 1):
        raise MapError(f"{path}: field 'negate' must be 0 or 1, got {negate!r}")
    occ = _number(path, meta, "occupied_thresh", 0.65)
    free = _number(path, meta, "free_thresh", 0.196)
    if not 0 <= free < occ <= 1:
        raise MapError(
            f"{path}: fields 'free_thresh' ({free}) and 'occupied_thresh' ({occ}) need 0 <= free < occupied <= 1"
        )
    defaults = {"materials": "materials.yaml", "spectra": "spectra.csv", "library": LIBRARY_DIR}
    for key in ("image", "materials", "spectra", "library"):
        value = meta.get(key, defaults.get(key))
        if not isinstance(value, str) or not value:
            raise MapError(f"{path}: field {key!r} must be a file name, got {value!r}")
        meta[key] = value
    return {**meta, "resolution": res, "origin": origin, "negate": int(negate),
            "occupied_thresh": occ, "free_thresh": free}  # fmt: skip


def spectra_file(folder: Path) -> str:
    """The old-form library file a map folder names (map.yaml ``spectra``, default spectra.csv)."""
    meta = _read_yaml(folder / MAP_YAML) if (folder / MAP_YAML).is_file() else {}
    value = meta.get("spectra", "spectra.csv") if isinstance(meta, dict) else "spectra.csv"
    return value if isinstance(value, str) and value else "spectra.csv"


def read_folder_library(folder: Path, meta: dict | None = None):
    """A map folder's library, either form -> (axis, spectra (M, n), names, SpectralLibrary or
    None). ``<folder>/library/`` (map.yaml ``library``) wins over the old single spectra file."""
    from raspectloc_common.library import is_library, read_library

    if meta is None:
        meta = _read_meta(folder / MAP_YAML)
    lib_dir = folder / meta["library"]
    if is_library(lib_dir):
        lib = read_library(lib_dir)
        if (folder / meta["spectra"]).is_file():
            log.info("%s: %s ignored: the library in %s/ takes precedence", folder,
                     meta["spectra"], meta["library"])  # fmt: skip
        return lib.axis, lib.spectra, list(lib.names), lib
    axis, spectra, names = read_spectra(folder / meta["spectra"])
    return axis, spectra, names, None


def read_spectra(path: Path) -> tuple[SpectralAxis, np.ndarray, list[str]]:
    """spectra.csv -> (axis, spectra (M, n), names)."""
    header, data = read_csv_table(path)
    names = header[1:]  # none: an empty library (a map not labelled with spectra yet)
    if not header[0] or any(not n for n in names):
        raise MapError(
            f"{path}: header must be 'wavenumber_cm-1,<name>,...' with non-empty names, got {header}"
        )
    if len(set(names)) != len(names):
        raise MapError(f"{path}: header has duplicate spectrum names: {names}")
    if data.shape[1] != len(header):
        raise MapError(
            f"{path}: rows have {data.shape[1]} values but the header names {len(header)} columns"
        )
    try:
        axis = SpectralAxis(data[:, 0])
    except ValueError as err:
        raise MapError(f"{path}: column {header[0]!r} (axis): {err}") from err
    bad = ~np.all(np.isfinite(data[:, 1:]), axis=0)
    if bad.any():
        raise MapError(
            f"{path}: column {names[int(np.argmax(bad))]!r} holds NaN or infinite values"
        )
    return axis, data[:, 1:].T.copy(), names


def _read_legend(path: Path, names: list[str], material_cls) -> list:
    data = _read_yaml(path)
    entries = data.get("materials") if isinstance(data, dict) else None
    if not isinstance(entries, list):
        raise MapError(f"{path}: expected a mapping with a list 'materials'")
    out, seen_names, seen_colours = [], set(), set()
    for i, entry in enumerate(entries):
        where = f"{path}: materials[{i}]"
        if not isinstance(entry, dict) or set(entry) - {"name", "colour", "spectrum"}:
            raise MapError(f"{where}: expected keys name, colour, spectrum, got {entry!r}")
        name = entry.get("name")
        if not isinstance(name, str) or not name or name in seen_names:
            raise MapError(f"{where}: field 'name' must be a new non-empty string, got {name!r}")
        colour = entry.get("colour")
        if (not isinstance(colour, list) or len(colour) != 3
                or not all(isinstance(v, int) and 0 <= v <= 255 for v in colour)):  # fmt: skip
            raise MapError(
                f"{where} ({name}): field 'colour' must be [r, g, b] in 0..255, got {colour!r}"
            )
        colour = tuple(colour)
        if colour == _WHITE or colour in seen_colours:
            raise MapError(
                f"{where} ({name}): field 'colour' {list(colour)} is white or already used"
            )
        spectrum = entry.get("spectrum")
        if spectrum is not None and spectrum not in names:
            raise MapError(
                f"{where} ({name}): field 'spectrum' {spectrum!r} is not a column of the spectra library (have: {', '.join(names)})"
            )
        index = None if spectrum is None else names.index(spectrum)
        out.append(material_cls(name, colour, index))
        seen_names.add(name)
        seen_colours.add(colour)
    return out


def colour_key(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (...) int32 0xRRGGBB."""
    rgb = np.asarray(rgb)
    return (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]


def match_colours(
    rgb: np.ndarray, colours: list[tuple[int, int, int]] | tuple[tuple[int, int, int], ...]
) -> tuple[np.ndarray, int]:
    """Exact legend colour per pixel, as the CVSSP importer classes a painted map.

    rgb (H, W, 3) uint8 -> (ids (H, W) int32, others): ``ids`` is i where the pixel is exactly
    ``colours[i]``, -1 on white (unpainted) and ``len(colours)`` on any other colour;
    ``others`` counts those. Anti-aliased edge pixels (blends of two legend colours, or of a
    colour and white) are deliberately not snapped to the nearest legend colour: the caller
    classes them as a separate "no known material" category and reports how many there are.
    """
    key = colour_key(rgb)
    values, inverse = np.unique(key.ravel(), return_inverse=True)
    by_key = {(int(r) << 16) | (int(g) << 8) | int(b): i for i, (r, g, b) in enumerate(colours)}
    white = (255 << 16) | (255 << 8) | 255
    lut = np.array(
        [-1 if k == white else by_key.get(k, len(colours)) for k in values.tolist()], np.int32
    )
    ids = lut[inverse.reshape(key.shape)] if values.size else np.zeros(key.shape, np.int32)
    return ids, int(np.count_nonzero(ids == len(colours)))


def _read_image(path: Path) -> np.ndarray:
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except OSError as err:
        raise MapError(f"{path}: cannot read the image: {err}") from err


def _classify(path: Path, rgb: np.ndarray, materials: list, meta: dict):
    """rgb (H, W, 3), image rows top-down -> legend_id, occupied, unknown (rows as in the image)."""
    key = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    colours, inverse, counts = np.unique(key.ravel(), return_inverse=True, return_counts=True)
    by_key = {
        (c[0] << 16) | (c[1] << 8) | c[2]: i for i, c in enumerate(m.colour for m in materials)
    }
    lut_legend = np.full(len(colours), -1, np.int32)
    lut_occ = np.zeros(len(colours), bool)
    lut_unk = np.zeros(len(colours), bool)
    strange = []
    for j, k in enumerate(colours.tolist()):
        r, g, b = k >> 16, (k >> 8) & 255, k & 255
        if k in by_key:
            lut_legend[j], lut_occ[j] = by_key[k], True
        elif r == g == b:
            p = r / 255.0 if meta["negate"] else (255 - r) / 255.0
            lut_occ[j] = p > meta["occupied_thresh"]
            lut_unk[j] = not lut_occ[j] and p >= meta["free_thresh"]
        else:
            strange.append(j)
    if strange:
        j = max(strange, key=lambda s: counts[s])
        k = int(colours[j])
        row, col = divmod(int(np.flatnonzero(inverse == j)[0]), rgb.shape[1])
        more = f"; {len(strange) - 1} other unknown colours" if len(strange) > 1 else ""
        raise MapError(
            f"{path}: colour {[k >> 16, (k >> 8) & 255, k & 255]} is not in the legend and not grey "
            f"({counts[j]} pixels, e.g. image column {col}, row {row} from the top){more}"
        )
    inverse = inverse.reshape(key.shape)
    return lut_legend[inverse], lut_occ[inverse], lut_unk[inverse]


def load(map_cls, material_cls, folder: Path):
    if not folder.is_dir():
        raise MapError(f"{folder}: not a map folder (no such directory)")
    meta_path = folder / MAP_YAML
    meta = _read_meta(meta_path)
    axis, spectra, names, library = read_folder_library(folder, meta)
    materials = _read_legend(folder / meta["materials"], names, material_cls)
    image_path = folder / meta["image"]
    rgb = _read_image(image_path)
    for key, size in (("width", rgb.shape[1]), ("height", rgb.shape[0])):
        if key in meta and meta[key] != size:
            raise MapError(
                f"{meta_path}: field {key!r} is {meta[key]} but {image_path.name} has {size} pixels"
            )
    legend_id, occupied, unknown = _classify(image_path, rgb, materials, meta)
    thresholds = (meta["negate"], meta["occupied_thresh"], meta["free_thresh"])
    m = map_cls(meta["resolution"], tuple(meta["origin"]), legend_id[::-1], materials, spectra,
                names, axis, occupied=occupied[::-1], unknown=unknown[::-1], source=folder,
                thresholds=thresholds, library=library)  # fmt: skip
    log.debug("loaded %r", m)
    return m


def _spare_grey(lo: float, hi: float, used: set) -> int:
    """A grey level v with occupancy p = (255 - v) / 255 in [lo, hi], not a legend colour."""
    for v in sorted(range(256), key=lambda v: abs((255 - v) / 255 - (lo + hi) / 2)):
        if lo <= (255 - v) / 255 <= hi and (v, v, v) not in used:
            return v
    raise MapError(f"no grey level left for occupancy in [{lo}, {hi}]")


def render(m) -> np.ndarray:
    """The map as an RGB image (H, W, 3) uint8, image row 0 at the top."""
    _, occ_t, free_t = m.thresholds
    used = {mat.colour for mat in m.materials}
    palette = np.array([mat.colour for mat in m.materials] + [_WHITE], dtype=np.uint8)
    rgb = palette[m.legend_id].copy()  # -1 picks the trailing white
    rgb[m.unknown] = _spare_grey(free_t + 1e-3, occ_t - 1e-3, used)
    rgb[m.occupied & (m.legend_id < 0)] = _spare_grey(occ_t + 1e-3, 1.0, used)
    return rgb[::-1]


def save(m, folder: Path) -> Path:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        Image.fromarray(render(m), "RGB").save(folder / "map.png")
        _, occ_t, free_t = m.thresholds
        library = _library_to_write(m, folder)
        meta = {"image": "map.png", "resolution": m.resolution, "origin": list(m.origin),
                "negate": 0, "occupied_thresh": occ_t, "free_thresh": free_t,
                "width": m.width, "height": m.height, "materials": "materials.yaml"}  # fmt: skip
        meta.update({"spectra": "spectra.csv"} if library is None else {"library": LIBRARY_DIR})
        text = yaml.safe_dump(meta, sort_keys=False, default_flow_style=None)
        (folder / MAP_YAML).write_text(text, encoding="utf-8")
        legend = {"materials": [
            {"name": mat.name, "colour": list(mat.colour),
             "spectrum": None if mat.spectrum is None else m.spectrum_names[mat.spectrum]}
            for mat in m.materials]}  # fmt: skip
        text = "# Material legend: image colour -> material -> library spectrum (null: none)\n"
        text += yaml.safe_dump(legend, sort_keys=False, default_flow_style=None)
        (folder / "materials.yaml").write_text(text, encoding="utf-8")
        if library is not None:
            write_library(library, folder / LIBRARY_DIR)
            if (folder / "spectra.csv").is_file():
                (folder / "spectra.csv").unlink()  # stale: the library replaces it
        else:
            table = np.column_stack([m.axis.wavenumbers, m.spectra.T])
            header = ",".join(["wavenumber_cm-1", *m.spectrum_names])
            np.savetxt(folder / "spectra.csv", table, fmt="%.12g", delimiter=",", header=header,
                       comments="")  # fmt: skip
    except OSError as err:
        raise MapError(f"{folder}: cannot write the map: {err.strerror or err}") from err
    log.debug("saved %r to %s", m, folder)
    return folder


def _library_to_write(m, folder: Path):
    """The library folder form of ``m``'s spectra, or None for the old single spectra.csv.

    The library form is written when ``m`` was read from one (``m.library``) or ``folder``
    holds one already; an entry keeps its metadata (from ``m.library``, else the folder's)
    while its spectrum is unchanged, and is marked as written with the map otherwise."""
    from raspectloc_common.library import LibraryEntry, SpectralLibrary, is_library, read_library

    base = m.library
    if base is None and is_library(folder / LIBRARY_DIR):
        base = read_library(folder / LIBRARY_DIR)
    if base is None:
        return None
    old = {e.name: e for e in base.entries} if base.axis.same_as(m.axis) else {}
    entries = []
    for name, spectrum in zip(m.spectrum_names, m.spectra, strict=True):
        e = old.get(name)
        if e is not None and np.allclose(e.spectrum, spectrum, rtol=1e-12, atol=0.0):
            entries.append(LibraryEntry(name, spectrum, e.meta, e.file))
        else:
            entries.append(LibraryEntry(name, spectrum, {"source": "written with the map"},
                                        e.file if e is not None else ""))  # fmt: skip
    return SpectralLibrary(m.axis, tuple(entries), base.defaults)
