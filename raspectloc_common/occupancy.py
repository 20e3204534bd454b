"""A user's own building: ROS map_server occupancy grids in and out, painted material labels.

``read_map_server(MAP.yaml)`` reads the ROS map_server format as ROS 2's nav2_map_server
(``map_io.cpp``) does:

    image            PGM or PNG (8-bit grey, grey + alpha, palette, RGB or RGBA), a path
                     relative to the YAML file's folder unless absolute. Required.
    resolution       [m/cell], > 0. Required.
    origin           [x, y, yaw]: the pose of the lower-left pixel's lower-left corner
                     [m, m, rad]. Required. The material map cannot represent a rotated grid,
                     so a yaw other than 0 is refused (resampling would blur thin walls).
    occupied_thresh  free_thresh: in [0, 1], free < occupied. Required (as in map_server).
    negate           0/1 (or false/true), default 0.
    mode             trinary (default), scale or raw (case-insensitive).

Image row 0 is the top of the map (largest y). A pixel's shade v is the mean of its R, G, B
(a grey pixel: its value) and, in trinary mode only, of its alpha as well (nav2 keeps that
for compatibility). Then:

    trinary  p = (255 - v) / 255 (v / 255 with negate); occupied if p > occupied_thresh,
             free if p < free_thresh, otherwise unknown.
    scale    as trinary, except that any pixel not fully opaque is unknown; the cells
             between the thresholds (map_server: an occupancy of 1..99) stay unknown here,
             the material map being three-valued.
    raw      the value round(v) itself is the occupancy in percent (0..100; 101..255 are
             unknown); negate is ignored, as nav2 does (ROS 1's map_server applied it).
             The percentage is classed with the thresholds: occupied if v/100 >
             occupied_thresh, free if v/100 < free_thresh, otherwise unknown.

Other keys are ignored, as map_server does, with a warning naming them.

``to_material_map`` makes a material map of it: every occupied cell an obstacle of material
``"unknown"`` (no spectrum), unknown cells the map's unknown space, the spectral library empty
(no spectra, only an axis: ``DEFAULT_AXIS`` unless given). ``write_map_server`` is the reverse
(map_saver's trinary values: 0 occupied, 254 free, 205 unknown; free_thresh 0.196 so that 205
stays unknown).

``read_legend`` / ``label_map``: materials painted as colours on an image of the grid (see
``read_legend`` for the legend file), classed with ``_map_io.match_colours`` as the CVSSP
importer does. Only occupied cells take materials: a legend colour gives that material; white
(unpainted) and any colour of no legend entry (anti-aliased edges, stray paint, the black of
the SLAM map painted over) give ``"unknown"``, counted and reported. Legend colours painted on
free or unknown cells are reported and left as they were: the occupancy grid is the authority
on geometry, the painting only on materials.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

from raspectloc_common import _map_io
from raspectloc_common.errors import MapError
from raspectloc_common.material_map import Material, MaterialMap, _unused_colour
from raspectloc_common.spectra import SpectralAxis, resample

__all__ = [
    "DEFAULT_AXIS", "MODES", "UNKNOWN_MATERIAL", "LabelReport", "LegendEntry", "OccupancyGrid",
    "import_occupancy", "label_folder", "label_map", "read_legend", "read_map_server",
    "read_spectrum_file", "render_picture", "to_material_map", "write_map_server",
]  # fmt: skip

log = logging.getLogger(__name__)

MODES = ("trinary", "scale", "raw")
UNKNOWN_MATERIAL = "unknown"
"""Material of an obstacle whose material nobody has told us (no spectrum)."""
UNKNOWN_COLOUR = (0, 0, 0)
"""Its colour after ``import-occupancy`` (black, as the SLAM map drew it)."""
DEFAULT_AXIS = (150.0, 1700.0, 512)
"""Library axis of an imported map without a library: start, stop [cm^-1], points."""
_MAP_SERVER_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh",
                    "free_thresh", "mode")  # fmt: skip
_WHITE = (255, 255, 255)


# ---- map_server in -----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A three-valued occupancy grid; arrays (H, W) bool with row 0 at the bottom (y grows)."""

    resolution: float
    origin: tuple[float, float, float]
    occupied: np.ndarray
    unknown: np.ndarray
    source: Path | None = None
    mode: str = "trinary"

    @property
    def free(self) -> np.ndarray:
        return ~self.occupied & ~self.unknown

    @property
    def height(self) -> int:
        return int(self.occupied.shape[0])

    @property
    def width(self) -> int:
        return int(self.occupied.shape[1])


def _field_number(path: Path, meta: dict, key: str) -> float:
    if key not in meta or meta[key] is None:
        raise MapError(f"{path}: field {key!r} is missing")
    value = meta[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MapError(f"{path}: field {key!r} must be a finite number, got {value!r}")
    return float(value)


def _read_map_server_meta(path: Path) -> dict:
    meta = _map_io._read_yaml(path)
    if not isinstance(meta, dict):
        raise MapError(
            f"{path}: expected a mapping of map_server fields ({', '.join(_MAP_SERVER_KEYS)}), "
            f"got {type(meta).__name__}"
        )
    extra = sorted(str(k) for k in set(meta) - set(_MAP_SERVER_KEYS))
    if extra:
        log.warning("%s: ignoring fields map_server does not read: %s", path, ", ".join(extra))
    image = meta.get("image")
    if image is None:
        raise MapError(f"{path}: field 'image' is missing")
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"{path}: field 'image' must be a file name, got {image!r}")
    res = _field_number(path, meta, "resolution")
    if res <= 0:
        raise MapError(f"{path}: field 'resolution' must be > 0 [m/cell], got {res:g}")
    origin = meta.get("origin")
    if origin is None:
        raise MapError(f"{path}: field 'origin' is missing")
    if (not isinstance(origin, list | tuple) or len(origin) != 3
            or any(isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                   for v in origin)):  # fmt: skip
        raise MapError(f"{path}: field 'origin' must be 3 numbers [x, y, yaw], got {origin!r}")
    if abs(origin[2]) > 1e-9:
        raise MapError(
            f"{path}: field 'origin' has yaw {origin[2]:g} rad; a material map cannot be "
            "rotated: rotate the image in an editor and set yaw 0 (or re-export it from SLAM "
            "with yaw 0)"
        )
    occ = _field_number(path, meta, "occupied_thresh")
    free = _field_number(path, meta, "free_thresh")
    for key, value in (("occupied_thresh", occ), ("free_thresh", free)):
        if not 0.0 <= value <= 1.0:
            raise MapError(f"{path}: field {key!r} must be in [0, 1], got {value:g}")
    if free >= occ:
        raise MapError(
            f"{path}: field 'free_thresh' ({free:g}) must be less than 'occupied_thresh' ({occ:g})"
        )
    negate = meta.get("negate", 0)
    if negate not in (0, 1) or (not isinstance(negate, bool | int)):
        raise MapError(f"{path}: field 'negate' must be 0 or 1 (or false/true), got {negate!r}")
    mode = meta.get("mode", "trinary")
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise MapError(f"{path}: field 'mode' must be one of {', '.join(MODES)}, got {mode!r}")
    image_path = Path(image).expanduser()
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    return {"image": image_path, "resolution": res, "origin": (float(origin[0]),
            float(origin[1]), 0.0), "occupied_thresh": occ, "free_thresh": free,
            "negate": bool(negate), "mode": mode.lower()}  # fmt: skip


def _read_pixels(path: Path, image_path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """-> rgb (H, W, 3) float, alpha (H, W) float or None (no alpha channel)."""
    where = f"{path}: field 'image'"
    if not image_path.is_file():
        raise MapError(f"{where}: {image_path} not found")
    try:
        with Image.open(image_path) as im:
            im.load()
            if im.mode == "P":
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
            elif im.mode == "1":
                im = im.convert("L")
            if im.mode not in ("L", "LA", "RGB", "RGBA"):
                raise MapError(
                    f"{where}: {image_path} has image mode {im.mode!r}; map_server maps are "
                    "8-bit grey, grey + alpha, palette, RGB or RGBA (convert it to 8-bit)"
                )
            a = np.asarray(im, dtype=np.float64)
            mode = im.mode
    except (OSError, ValueError, Image.DecompressionBombError) as err:
        raise MapError(f"{where}: cannot read {image_path} as an image: {err}") from err
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise MapError(f"{where}: {image_path} is empty ({a.shape[1]} x {a.shape[0]} pixels)")
    grey = mode in ("L", "LA")
    rgb = np.repeat(a[..., :1], 3, axis=2) if grey else a[..., :3]
    alpha = a[..., -1] if mode in ("LA", "RGBA") else None
    return rgb, alpha


def classify(
    rgb: np.ndarray,
    alpha: np.ndarray | None,
    mode: str,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> tuple[np.ndarray, np.ndarray]:
    """map_server's rule (module docstring) on pixels, image rows top-down -> occupied, unknown."""
    if mode == "trinary" and alpha is not None:
        v = (rgb.sum(axis=2) + alpha) / 4.0
    else:
        v = rgb.mean(axis=2)
    if mode == "raw":
        pct = np.rint(v)
        valid = pct <= 100.0
        p = pct / 100.0
        occupied = valid & (p > occupied_thresh)
        free = valid & (p < free_thresh)
    else:
        p = v / 255.0 if negate else (255.0 - v) / 255.0
        occupied = p > occupied_thresh
        free = p < free_thresh
        if mode == "scale" and alpha is not None:
            opaque = alpha >= 255.0
            occupied &= opaque
            free &= opaque
    return occupied, ~occupied & ~free


def read_map_server(path: str | Path) -> OccupancyGrid:
    """Read a ROS map_server YAML and its image (module docstring); defects raise MapError."""
    path = Path(path)
    meta = _read_map_server_meta(path)
    rgb, alpha = _read_pixels(path, meta["image"])
    if meta["mode"] == "raw" and meta["negate"]:
        log.warning("%s: field 'negate' is ignored in raw mode (as nav2_map_server does)", path)
    occupied, unknown = classify(rgb, alpha, meta["mode"], meta["negate"],
                                 meta["occupied_thresh"], meta["free_thresh"])  # fmt: skip
    return OccupancyGrid(meta["resolution"], meta["origin"], occupied[::-1].copy(),
                         unknown[::-1].copy(), source=path, mode=meta["mode"])  # fmt: skip


def to_material_map(grid: OccupancyGrid, axis: SpectralAxis | None = None,
                    spectra: np.ndarray | None = None,
                    spectrum_names: list[str] | tuple[str, ...] = ()) -> MaterialMap:  # fmt: skip
    """Occupied cells -> obstacles of material "unknown"; the library empty unless given."""
    axis = SpectralAxis.linear(*DEFAULT_AXIS) if axis is None else axis
    spectra = np.zeros((0, axis.n)) if spectra is None else spectra
    legend_id = np.where(grid.occupied, 0, -1).astype(np.int32)
    materials = [Material(UNKNOWN_MATERIAL, UNKNOWN_COLOUR, None)]
    return MaterialMap(grid.resolution, grid.origin, legend_id, materials, spectra,
                       list(spectrum_names), axis, occupied=grid.occupied,
                       unknown=grid.unknown)  # fmt: skip


def import_occupancy(
    yaml_path: str | Path, out: str | Path, axis: SpectralAxis | None = None
) -> tuple[MaterialMap, OccupancyGrid]:
    """map_server YAML -> map folder ``out``; returns (the map as loaded back, the grid).

    A library already in ``out`` (``library/`` or ``spectra.csv``) is kept (then ``axis``, if
    given, must be its axis); otherwise the library is empty, on ``axis`` (default ``DEFAULT_AXIS``).
    """
    grid = read_map_server(yaml_path)
    out = Path(out)
    spectra, names, library = None, (), None
    old = _library_in(out)
    if old is not None:
        old_axis, spectra, names, library = old
        if axis is not None and not axis.same_as(old_axis):
            raise MapError(
                f"{out}: the library there is on {old_axis.n} points "
                f"{old_axis.min:g}-{old_axis.max:g} cm^-1, not the requested axis "
                f"({axis.n} points {axis.min:g}-{axis.max:g}); drop --axis to keep it"
            )
        axis = old_axis
        log.info("%s: keeping its library (%d spectra)", out, len(names))
    m = to_material_map(grid, axis, spectra, names)
    m.library = library  # its metadata survives the rewrite
    m.save(out)
    return MaterialMap.load(out), grid


def _library_in(out: Path):
    """(axis, spectra, names, SpectralLibrary or None) of a library in folder ``out``, or None."""
    from raspectloc_common.library import LIBRARY_DIR, is_library, read_library

    if is_library(out / LIBRARY_DIR):
        lib = read_library(out / LIBRARY_DIR)
        return lib.axis, lib.spectra, lib.names, lib
    if (out / "spectra.csv").is_file():
        return (*_map_io.read_spectra(out / "spectra.csv"), None)
    return None


# ---- map_server out ----------------------------------------------------------------------------
def write_map_server(m: MaterialMap | OccupancyGrid, yaml_path: str | Path,
                     image_format: str = "pgm") -> Path:  # fmt: skip
    """Write ``m``'s occupancy as map_saver does (trinary; image beside the YAML, same stem)."""
    yaml_path = Path(yaml_path)
    if image_format not in ("pgm", "png"):
        raise ValueError(f"image_format: expected pgm or png, got {image_format!r}")
    image_path = yaml_path.with_suffix("." + image_format)
    values = np.full(m.occupied.shape, 254, np.uint8)
    values[m.unknown] = 205
    values[m.occupied] = 0
    meta = {"image": image_path.name, "mode": "trinary", "resolution": float(m.resolution),
            "origin": [float(v) for v in m.origin], "negate": 0, "occupied_thresh": 0.65,
            "free_thresh": 0.196}  # fmt: skip
    try:
        yaml_path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(values[::-1], "L").save(image_path)
        text = yaml.safe_dump(meta, sort_keys=False, default_flow_style=None)
        yaml_path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise MapError(f"{yaml_path}: cannot write: {err.strerror or err}") from err
    return yaml_path


# ---- legend ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LegendEntry:
    """One material of a label legend: its name, painted colour, optional spectrum file."""

    name: str
    colour: tuple[int, int, int]
    spectrum: Path | None = None
    notes: str = ""


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in a mapping (safe_load keeps the last)."""


def _construct_unique(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False):
    seen: set = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            line = key_node.start_mark.line + 1
            raise yaml.constructor.ConstructorError(
                None, None, f"entry {key!r} given twice (line {line})", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique)
_ENTRY_KEYS = ("colour", "spectrum", "notes")


def _parse_colour(where: str, value) -> tuple[int, int, int]:
    if isinstance(value, str):
        text = value.strip().removeprefix("#")
        if len(text) == 6:
            try:
                return (int(text[0:2], 16), int(text[2:4], 16), int(text[4:6], 16))
            except ValueError:
                pass
    elif (isinstance(value, list) and len(value) == 3
          and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255
                  for v in value)):  # fmt: skip
        return (value[0], value[1], value[2])
    raise MapError(f"{where}: colour must be [R, G, B] with integers 0..255 (or '#rrggbb'), "
                   f"got {value!r}")  # fmt: skip


def read_legend(path: str | Path) -> list[LegendEntry]:
    """Read a label legend: a mapping material name -> colour, each either ``[R, G, B]`` or
    ``{colour: [R, G, B], spectrum: FILE, notes: TEXT}`` (spectrum and notes optional; FILE a
    two-column CSV relative to the legend's folder). Colours: integers 0..255 or ``'#rrggbb'``;
    white is reserved for unpainted pixels. An entry named ``unknown`` only sets the colour of
    obstacles of unknown material (no spectrum). Errors name the file and the entry."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise MapError(f"{path}: cannot read the legend: {err.strerror or err}") from err
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise MapError(f"{path}:{where} invalid legend: {getattr(err, 'problem', err)}") from err
    if not isinstance(data, dict) or not data:
        raise MapError(f"{path}: expected a mapping 'material name: [R, G, B]', one per line, "
                       f"got {type(data).__name__ if data is not None else 'nothing'}")  # fmt: skip
    out: list[LegendEntry] = []
    by_colour: dict[tuple[int, int, int], str] = {}
    for name, value in data.items():
        where = f"{path}: entry {name!r}"
        if not isinstance(name, str) or not name.strip():
            raise MapError(f"{where}: a material name must be a non-empty string (quote it)")
        spectrum, notes = None, ""
        if isinstance(value, dict):
            unknown = sorted(str(k) for k in set(value) - set(_ENTRY_KEYS))
            if unknown:
                raise MapError(f"{where}: unknown key {unknown[0]!r} (known: "
                               f"{', '.join(_ENTRY_KEYS)})")  # fmt: skip
            if "colour" not in value:
                raise MapError(f"{where}: key 'colour' is missing")
            colour = _parse_colour(where, value["colour"])
            spectrum = value.get("spectrum")
            if spectrum is not None:
                if not isinstance(spectrum, str) or not spectrum.strip():
                    raise MapError(f"{where}: spectrum must be a file name, got {spectrum!r}")
                if name == UNKNOWN_MATERIAL:
                    raise MapError(f"{where}: the unknown material cannot have a spectrum")
                spectrum = Path(spectrum).expanduser()
                spectrum = spectrum if spectrum.is_absolute() else path.parent / spectrum
                if not spectrum.is_file():
                    raise MapError(f"{where}: spectrum file {spectrum} not found")
            notes = value.get("notes", "")
            if not isinstance(notes, str):
                raise MapError(f"{where}: notes must be text, got {notes!r}")
        else:
            colour = _parse_colour(where, value)
        if colour == _WHITE:
            raise MapError(f"{where}: colour [255, 255, 255] is white, kept for unpainted pixels")
        if colour in by_colour:
            raise MapError(f"{where}: colour {list(colour)} is also entry "
                           f"{by_colour[colour]!r}'s")  # fmt: skip
        by_colour[colour] = name
        out.append(LegendEntry(name, colour, spectrum, notes))
    return out


def read_spectrum_file(path: Path, axis: SpectralAxis, where: str) -> np.ndarray:
    """A two-column spectrum file (Raman shift [cm^-1], intensity; comma, semicolon, tab or
    space separated; '#' comments and one header line allowed; either order of the shifts)
    resampled onto ``axis`` (n,)."""
    rows = []
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as err:
        raise MapError(f"{where}: cannot read {path}: {err.strerror or err}") from err
    header_allowed = True
    for i, line in enumerate(lines):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = text.replace(",", " ").replace(";", " ").split()
        try:
            values = [float(v) for v in fields[:2]]
            if len(values) < 2:
                raise ValueError("fewer than two columns")
        except ValueError as err:
            if header_allowed:  # the first line that is not a comment may be a header
                header_allowed = False
                continue
            raise MapError(f"{where}: {path} line {i + 1}: expected two numbers "
                           f"(Raman shift, intensity), got {text!r}") from err  # fmt: skip
        header_allowed = False
        rows.append(values)
    data = np.asarray(rows, dtype=np.float64).reshape(-1, 2)
    if len(data) < 2 or not np.all(np.isfinite(data)):
        raise MapError(f"{where}: {path} needs at least two finite (shift, intensity) rows")
    if data[0, 0] > data[-1, 0]:
        data = data[::-1]
    try:
        return resample(data[:, 1], SpectralAxis(data[:, 0]), axis)
    except ValueError as err:
        raise MapError(f"{where}: {path}: {err}") from err


# ---- labelling ---------------------------------------------------------------------------------
@dataclass
class LabelReport:
    """What ``label_map`` did, in occupied cells unless said otherwise."""

    cells: dict[str, int] = field(default_factory=dict)
    """Cells per legend material."""
    unpainted: int = 0
    """Occupied cells left white: material unknown."""
    unlisted: int = 0
    """Occupied cells painted a colour of no legend entry (anti-aliased edges, stray paint):
    material unknown."""
    unlisted_colours: list[tuple[tuple[int, int, int], int]] = field(default_factory=list)
    """The most frequent such colours, with their cell counts (at most 5)."""
    off_obstacles: int = 0
    """Free or unknown cells painted a legend colour: left as they were."""
    spectra: list[str] = field(default_factory=list)
    """Library columns written from the legend's spectrum files."""


def read_label_image(path: str | Path) -> np.ndarray:
    """An RGB(A) image -> (H, W, 3) uint8; fully transparent pixels count as white."""
    path = Path(path)
    try:
        with Image.open(path) as im:
            rgba = np.asarray(im.convert("RGBA"))
    except (OSError, ValueError, Image.DecompressionBombError) as err:
        raise MapError(f"{path}: cannot read the label image: {err}") from err
    rgb = rgba[..., :3].copy()
    rgb[rgba[..., 3] == 0] = 255
    return rgb


def label_map(m: MaterialMap, rgb: np.ndarray, legend: list[LegendEntry],
              image_name: str = "label image") -> tuple[MaterialMap, LabelReport]:  # fmt: skip
    """Materials of ``m``'s occupied cells from a painted image (image rows top-down).

    The result's materials are the legend's entries in order, then "unknown"; its library is
    ``m``'s, with each legend spectrum file resampled onto ``m.axis`` written into the column
    of that material (replaced if it exists, else added, named after the material). A legend
    entry without a file keeps the spectrum ``m`` gave a material of that name, or a library
    column of that name. Every previous material assignment is replaced.
    """
    h, w = rgb.shape[:2]
    if (w, h) != (m.width, m.height):
        raise MapError(
            f"{image_name}: image is {w} x {h} pixels but the map is {m.width} x {m.height} "
            "cells; paint on an image of the map's size"
        )
    spectra = [row for row in m.spectra]
    names = list(m.spectrum_names)
    had = {mat.name: mat.spectrum for mat in m.materials if mat.spectrum is not None}
    report = LabelReport()
    materials: list[Material] = []
    entry_to_material = np.zeros(len(legend), np.int32)
    painted = [e for e in legend if e.name != UNKNOWN_MATERIAL]
    for entry in painted:
        index = had.get(entry.name, names.index(entry.name) if entry.name in names else None)
        if entry.spectrum is not None:
            values = read_spectrum_file(entry.spectrum, m.axis, f"legend entry {entry.name!r}")
            if index is None:
                names.append(entry.name)
                spectra.append(values)
                index = len(names) - 1
            else:
                spectra[index] = values
            report.spectra.append(names[index])
        materials.append(Material(entry.name, entry.colour, index))
    used = {e.colour for e in legend}
    own = [e.colour for e in legend if e.name == UNKNOWN_MATERIAL]
    unknown_colour = own[0] if own else (UNKNOWN_COLOUR if UNKNOWN_COLOUR not in used
                                         else _unused_colour(used))  # fmt: skip
    materials.append(Material(UNKNOWN_MATERIAL, unknown_colour, None))
    unknown_id = len(materials) - 1
    k = 0
    for i, entry in enumerate(legend):
        if entry.name == UNKNOWN_MATERIAL:
            entry_to_material[i] = unknown_id
        else:
            entry_to_material[i] = k
            k += 1
    ids, _ = _map_io.match_colours(rgb, [e.colour for e in legend])
    ids = ids[::-1]  # rows growing with y, as the map's arrays
    occ = m.occupied
    known = (ids >= 0) & (ids < len(legend))
    legend_id = np.full(ids.shape, -1, np.int32)
    legend_id[occ] = unknown_id
    sel = occ & known
    legend_id[sel] = entry_to_material[ids[sel]]
    report.unpainted = int(np.count_nonzero(occ & (ids == -1)))
    strange = occ & (ids == len(legend))
    report.unlisted = int(np.count_nonzero(strange))
    if report.unlisted:
        keys, counts = np.unique(_map_io.colour_key(rgb[::-1][strange]), return_counts=True)
        order = np.argsort(-counts, kind="stable")[:5]
        report.unlisted_colours = [
            (((int(keys[j]) >> 16) & 255, (int(keys[j]) >> 8) & 255, int(keys[j]) & 255),
             int(counts[j])) for j in order
        ]  # fmt: skip
    report.off_obstacles = int(np.count_nonzero(~occ & known))
    counts = np.bincount(legend_id[legend_id >= 0], minlength=len(materials))
    report.cells = {mat.name: int(counts[i]) for i, mat in enumerate(materials[:-1])}
    lib = np.vstack(spectra) if spectra else np.zeros((0, m.axis.n))
    out = MaterialMap(m.resolution, m.origin, legend_id, materials, lib, names, m.axis,
                      occupied=occ, unknown=m.unknown, thresholds=m.thresholds,
                      library=m.library)  # fmt: skip
    return out, report


def label_folder(mapdir: str | Path, image: str | Path, legend: str | Path,
                 out: str | Path | None = None) -> tuple[MaterialMap, LabelReport]:  # fmt: skip
    """Label map folder ``mapdir`` (written to ``out``, default in place); returns the map as
    loaded back and the report. Raw spectra of ``mapdir`` are carried over to ``out``."""
    from raspectloc_common.raw_spectra import read_raw_spectra, write_raw_spectra

    m = MaterialMap.load(mapdir)
    entries = read_legend(legend)
    labelled, report = label_map(m, read_label_image(image), entries, str(image))
    target = Path(mapdir) if out is None else Path(out)
    labelled.save(target)
    if out is not None and Path(out).resolve() != Path(mapdir).resolve():
        raw = read_raw_spectra(mapdir)
        if raw:
            write_raw_spectra(target, raw)
    return MaterialMap.load(target), report


# ---- pictures ----------------------------------------------------------------------------------
_SHADE_SWATCH = (153, 153, 204)  # a half-confident blue, for the legend row of the shading


def _shade(rgb: np.ndarray, m: MaterialMap, confidence: np.ndarray) -> np.ndarray:
    """``rgb`` with every occupied cell of finite ``confidence`` blended towards white."""
    conf = np.asarray(confidence, dtype=np.float64)
    if conf.shape != m.occupied.shape:
        raise ValueError(f"confidence: expected shape {m.occupied.shape}, got {conf.shape}")
    sel = m.occupied & np.isfinite(conf)
    white = 0.8 * (1.0 - np.clip(conf[sel], 0.0, 1.0))[:, None]
    out = rgb.copy()
    out[sel] = np.round(rgb[sel] * (1.0 - white) + 255.0 * white).astype(np.uint8)
    return out


def _spare_grey(prefer: int, used: set[tuple[int, int, int]]) -> tuple[int, int, int]:
    for v in sorted(range(1, 255), key=lambda v: abs(v - prefer)):
        if (v, v, v) not in used:
            return (v, v, v)
    raise ValueError("no grey left")  # pragma: no cover (254 greys, at most 254 in use)


def render_picture(m: MaterialMap, legend: bool = True, scale: int = 1,
                   confidence: np.ndarray | None = None) -> Image.Image:  # fmt: skip
    """A picture of ``m``: each material its own colour, free white, unknown space grey,
    obstacles without a material dark grey; ``scale`` pixels per cell; with ``legend``, a
    panel on the right listing every material (colour, name, cells) and the kinds of space.
    ``confidence`` (H, W) in 0..1, rows growing with y (``map learn``'s layer; NaN: none):
    each such cell's colour is blended towards white, full colour at 1, 80 % white at 0."""
    if int(scale) != scale or scale < 1:
        raise ValueError(f"scale: expected an integer >= 1, got {scale}")
    scale = int(scale)
    used = {mat.colour for mat in m.materials} | {_WHITE}
    unknown_grey = _spare_grey(205, used)
    bare_grey = _spare_grey(96, used | {unknown_grey})
    palette = np.array([mat.colour for mat in m.materials] + [_WHITE], np.uint8)
    rgb = palette[m.legend_id].copy()
    rgb[m.unknown] = unknown_grey
    rgb[m.occupied & (m.legend_id < 0)] = bare_grey
    if confidence is not None:
        rgb = _shade(rgb, m, confidence)
    picture = Image.fromarray(np.ascontiguousarray(rgb[::-1]), "RGB")
    if scale > 1:
        picture = picture.resize((m.width * scale, m.height * scale), Image.Resampling.NEAREST)
    if not legend:
        return picture
    from PIL import ImageDraw, ImageFont

    counts = m.cell_counts()
    rows = [(mat.colour, f"{mat.name}{' material' if mat.name == UNKNOWN_MATERIAL else ''} "
             f"({int(counts[i])} cells)") for i, mat in enumerate(m.materials)]  # fmt: skip
    if np.any(m.occupied & (m.legend_id < 0)):
        rows.append(
            (
                bare_grey,
                f"obstacle, no material ({int(np.sum(m.occupied & (m.legend_id < 0)))} cells)",
            )
        )
    rows.append((_WHITE, f"free ({int(m.free.sum())} cells)"))
    if confidence is not None:
        rows.append((_SHADE_SWATCH, "paler: lower confidence (full colour = 1)"))
    if m.unknown.any():
        rows.append((unknown_grey, f"unknown space ({int(m.unknown.sum())} cells)"))
    font = ImageFont.load_default()
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    text_w = max(probe.textbbox((0, 0), text, font=font)[2] for _, text in rows)
    text_h = max(probe.textbbox((0, 0), text, font=font)[3] for _, text in rows)
    pad, swatch = 8, max(12, text_h)
    row_h = swatch + 6
    panel_w = pad + swatch + pad + text_w + pad
    panel_h = pad + row_h * len(rows) + pad
    canvas = Image.new("RGB", (picture.width + panel_w, max(picture.height, panel_h)), _WHITE)
    canvas.paste(picture, (0, 0))
    draw = ImageDraw.Draw(canvas)
    x0 = picture.width + pad
    draw.line([(picture.width, 0), (picture.width, canvas.height - 1)], fill=(0, 0, 0))
    for k, (colour, text) in enumerate(rows):
        y = pad + k * row_h
        draw.rectangle([x0, y, x0 + swatch - 1, y + swatch - 1], fill=colour, outline=(0, 0, 0))
        draw.text((x0 + swatch + pad, y + (swatch - text_h) // 2), text, fill=(0, 0, 0), font=font)
    return canvas
