"""The spectral library as files a user can read and edit (docs/library.md).

Folder format (by default ``<mapdir>/library/``)::

    library.yaml    format: 1; axis: axis.csv; defaults: {metadata shared by every entry};
                    entries: list of {name, file, metadata...} in library order (the order of
                    the map's spectrum indices).
    axis.csv        the library's axis: header ``wavenumber_cm-1``, one strictly increasing
                    Raman shift [cm^-1] per line (kept even when the library is empty).
    <entry>.csv     one per entry: header ``wavenumber_cm-1,intensity``, then one row per axis
                    point; its shifts must be the axis's (within 1e-6 cm^-1).

Metadata fields (per entry, or under ``defaults`` for all): instrument, laser_nm, integration_time_s,
date, source, notes; ``library record`` adds readings_used, readings_rejected and snr. An unknown
field is an error naming it. Files are written with 17 significant digits, so a library reads
back bit for bit.

An old map folder holds one ``spectra.csv`` instead (``_map_io.read_spectra``); ``migrate``
turns it into a library folder without loss. ``read_spectrum_file`` reads a user's two-column
CSV/TXT or JCAMP-DX file (``jcamp``, the ``mapping`` extra) and ``import_spectra`` resamples
it onto the library's axis. Recording a spectrum from a recording is ``_library_record``;
``library check``'s confusion of entries is ``_library_check``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import yaml

from raspectloc_common._library_files import (
    RawSpectrumFile,
    import_spectra,
    raman_shift,
    read_spectrum_file,
)
from raspectloc_common.config import load_yaml
from raspectloc_common.errors import ConfigError, MapError
from raspectloc_common.spectra import SpectralAxis

__all__ = [
    "LIBRARY_DIR", "LIBRARY_YAML", "META_FIELDS", "LibraryEntry", "SpectralLibrary",
    "RawSpectrumFile", "check_metadata", "import_spectra", "is_library", "library_of_map", "migrate",
    "raman_shift", "read_library", "read_spectrum_file", "write_library",
]  # fmt: skip

log = logging.getLogger(__name__)

LIBRARY_DIR = "library"
"""Default library folder inside a map folder."""
LIBRARY_YAML = "library.yaml"
AXIS_CSV = "axis.csv"
FORMAT = 1
_AXIS_HEADER = "wavenumber_cm-1"
_AXIS_ATOL = 1e-6  # [cm^-1]: an entry file's shifts must match the axis to this

META_FIELDS: dict[str, str] = {
    "instrument": "instrument (make, model, serial)",
    "laser_nm": "excitation laser wavelength [nm]",
    "integration_time_s": "integration time per reading [s]",
    "date": "acquisition date (ISO 8601)",
    "source": "where the spectrum came from (file, recording, database)",
    "notes": "free text",
    "readings_used": "library record: readings averaged",
    "readings_rejected": "library record: readings rejected as outliers",
    "snr": "library record: signal-to-noise ratio of the mean (DER_SNR noise)",
}
"""Metadata field -> what it holds."""


def check_metadata(where: str, meta: object) -> dict[str, Any]:
    """A metadata mapping checked field by field; returns a clean copy (dates as ISO text)."""
    if meta is None:
        return {}
    if not isinstance(meta, Mapping):
        raise MapError(f"{where}: expected a mapping of metadata, got {type(meta).__name__}")
    out: dict[str, Any] = {}
    for key, value in meta.items():
        if key not in META_FIELDS:
            raise MapError(
                f"{where}: unknown metadata field {key!r} (known: {', '.join(META_FIELDS)})"
            )
        if value is None:
            continue
        if key in ("laser_nm", "integration_time_s", "snr"):
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if not ok or not math.isfinite(value) or value <= 0:
                raise MapError(f"{where}: field {key!r} must be a number > 0, got {value!r}")
            value = float(value)
        elif key in ("readings_used", "readings_rejected"):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise MapError(f"{where}: field {key!r} must be an integer >= 0, got {value!r}")
        elif key == "date" and isinstance(value, _dt.date):
            value = value.isoformat()
        elif not isinstance(value, str):
            raise MapError(f"{where}: field {key!r} must be text, got {value!r}")
        out[key] = value
    return out


@dataclass(frozen=True, eq=False)
class LibraryEntry:
    """One library spectrum: name, intensities (n,) on the library axis, own metadata, file."""

    name: str
    spectrum: np.ndarray
    meta: Mapping[str, Any] = field(default_factory=dict)
    file: str = ""


@dataclass(frozen=True, eq=False)
class SpectralLibrary:
    """Entries on one axis plus metadata ``defaults`` shared by all; ``folder`` if read."""

    axis: SpectralAxis
    entries: tuple[LibraryEntry, ...] = ()
    defaults: Mapping[str, Any] = field(default_factory=dict)
    folder: Path | None = None

    def __post_init__(self) -> None:
        names = [e.name for e in self.entries]
        if len(set(names)) != len(names):
            raise ValueError(f"entries: duplicate names in {names}")
        clean = []
        for e in self.entries:
            s = np.array(e.spectrum, dtype=np.float64)
            if s.shape != (self.axis.n,) or not np.all(np.isfinite(s)):
                raise ValueError(
                    f"entries: {e.name!r}: expected {self.axis.n} finite values, got shape {s.shape}"
                )
            s.setflags(write=False)
            clean.append(LibraryEntry(e.name, s, MappingProxyType(dict(e.meta)), e.file))
        object.__setattr__(self, "entries", tuple(clean))
        object.__setattr__(self, "defaults", MappingProxyType(dict(self.defaults)))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    @property
    def spectra(self) -> np.ndarray:
        """(M, n) intensities, library order."""
        if not self.entries:
            return np.zeros((0, self.axis.n))
        return np.vstack([e.spectrum for e in self.entries])

    def entry(self, name: str) -> LibraryEntry:
        for e in self.entries:
            if e.name == name:
                return e
        raise KeyError(name)

    def metadata(self, name: str) -> dict[str, Any]:
        """The entry's metadata over the library's defaults."""
        return {**self.defaults, **self.entry(name).meta}

    def with_entry(
        self, name: str, spectrum: np.ndarray, meta: Mapping[str, Any]
    ) -> SpectralLibrary:
        """A copy with entry ``name`` added at the end, or replaced in place (same file)."""
        entries = list(self.entries)
        names = self.names
        if name in names:
            i = names.index(name)
            entries[i] = LibraryEntry(name, spectrum, dict(meta), entries[i].file)
        else:
            entries.append(LibraryEntry(name, spectrum, dict(meta), ""))
        return SpectralLibrary(self.axis, tuple(entries), self.defaults, self.folder)


# ---- reading -----------------------------------------------------------------------------------
def is_library(folder: str | Path) -> bool:
    """True when ``folder`` holds a ``library.yaml``."""
    return (Path(folder) / LIBRARY_YAML).is_file()


def library_of_map(mapdir: str | Path, name: str = LIBRARY_DIR) -> Path:
    """Where a map folder keeps its library."""
    return Path(mapdir) / name


def read_csv_table(path: Path) -> tuple[list[str], np.ndarray]:
    """A comma-separated file of one header line and rows of numbers -> (header, (rows, k));
    unreadable or non-numeric contents are a ``MapError`` naming the file (library CSVs and
    the older single spectra.csv alike)."""
    try:
        with path.open(encoding="utf-8") as fh:
            header = [h.strip() for h in fh.readline().strip().split(",")]
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except OSError as err:
        raise MapError(f"{path}: cannot read: {err.strerror or err}") from err
    except ValueError as err:
        raise MapError(f"{path}: cannot parse the numbers after the header: {err}") from err
    return header, data


def _read_column_file(path: Path, columns: int) -> tuple[list[str], np.ndarray]:
    header, data = read_csv_table(path)
    if len(header) != columns or data.shape[1] != columns:
        raise MapError(
            f"{path}: expected {columns} columns, got header {header} and rows of {data.shape[1]}"
        )
    if not np.all(np.isfinite(data)):
        row = int(np.argmax(~np.all(np.isfinite(data), axis=1)))
        raise MapError(f"{path}: data row {row + 1} holds NaN or infinite values")
    return header, data


def _read_axis(path: Path) -> SpectralAxis:
    header, data = _read_column_file(path, 1)
    if header != [_AXIS_HEADER]:
        raise MapError(f"{path}: header must be {_AXIS_HEADER!r}, got {header}")
    try:
        return SpectralAxis(data[:, 0])
    except ValueError as err:
        raise MapError(f"{path}: column {_AXIS_HEADER!r}: {err}") from err


def _read_entry(path: Path, axis: SpectralAxis) -> np.ndarray:
    _, data = _read_column_file(path, 2)
    if len(data) != axis.n:
        raise MapError(f"{path}: {len(data)} rows, but the library axis has {axis.n} points")
    off = np.abs(data[:, 0] - axis.wavenumbers)
    if off.max() > _AXIS_ATOL:
        i = int(np.argmax(off))
        raise MapError(
            f"{path}: data row {i + 1}: Raman shift {data[i, 0]:g} cm^-1 is not the library "
            f"axis's {axis.wavenumbers[i]:g} (bring other axes in with 'raspectloc library import')"
        )
    return data[:, 1].copy()


def read_library(folder: str | Path) -> SpectralLibrary:
    """Read a library folder; any defect raises ``MapError`` naming the file and the field."""
    folder = Path(folder)
    path = folder / LIBRARY_YAML
    try:
        doc = load_yaml(path)
    except ConfigError as err:
        raise MapError(str(err)) from err
    if not isinstance(doc, dict):
        raise MapError(f"{path}: expected a mapping (format, axis, defaults, entries)")
    unknown = sorted(set(doc) - {"format", "axis", "defaults", "entries"})
    if unknown:
        raise MapError(
            f"{path}: unknown field {unknown[0]!r} (known: format, axis, defaults, entries)"
        )
    if doc.get("format", FORMAT) != FORMAT:
        raise MapError(f"{path}: field 'format' is {doc['format']!r}; this version reads {FORMAT}")
    axis_file = doc.get("axis", AXIS_CSV)
    if not isinstance(axis_file, str) or not axis_file:
        raise MapError(f"{path}: field 'axis' must be a file name, got {axis_file!r}")
    axis = _read_axis(folder / axis_file)
    defaults = check_metadata(f"{path}: defaults", doc.get("defaults"))
    items = doc.get("entries") or []
    if not isinstance(items, list):
        raise MapError(f"{path}: field 'entries' must be a list, got {type(items).__name__}")
    entries, seen = [], set()
    for i, item in enumerate(items):
        where = f"{path}: entries[{i}]"
        if not isinstance(item, dict):
            raise MapError(f"{where}: expected a mapping with name and file, got {item!r}")
        name, file = item.get("name"), item.get("file")
        if not isinstance(name, str) or not name.strip() or name in seen:
            raise MapError(f"{where}: field 'name' must be a new non-empty text, got {name!r}")
        if (
            not isinstance(file, str)
            or not file
            or Path(file).is_absolute()
            or ".." in Path(file).parts
        ):
            raise MapError(
                f"{where} ({name}): field 'file' must be a file name in the folder, got {file!r}"
            )
        meta = {k: v for k, v in item.items() if k not in ("name", "file")}
        meta = check_metadata(f"{where} ({name})", meta)
        entries.append(LibraryEntry(name, _read_entry(folder / file, axis), meta, file))
        seen.add(name)
    lib = SpectralLibrary(axis, tuple(entries), defaults, folder)
    log.debug("%s: %d entries on %d points", folder, len(entries), axis.n)
    return lib


# ---- writing -----------------------------------------------------------------------------------
def _file_name(name: str, taken: set[str]) -> str:
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "entry"
    if stem.lower() == Path(AXIS_CSV).stem:
        stem += "_entry"
    candidate, k = f"{stem}.csv", 2
    while candidate.lower() in taken:
        candidate, k = f"{stem}_{k}.csv", k + 1
    taken.add(candidate.lower())
    return candidate


def _write_csv(path: Path, columns: Sequence[np.ndarray], header: str) -> None:
    table = np.column_stack(columns)
    np.savetxt(path, table, fmt="%.17g", delimiter=",", header=header, comments="")


def write_library(lib: SpectralLibrary, folder: str | Path) -> SpectralLibrary:
    """Write ``lib`` to ``folder`` (created); returns it as written (with file names).

    Entry files keep their names; new entries get one from their name. Entry files an earlier
    ``library.yaml`` there listed and this one does not are removed; other files are left.
    """
    folder = Path(folder)
    old_files: set[str] = set()
    if is_library(folder):
        with contextlib.suppress(MapError, ConfigError):
            old = load_yaml(folder / LIBRARY_YAML) or {}
            old_files = {
                str(e.get("file")) for e in old.get("entries") or [] if isinstance(e, dict)
            }
    taken = {e.file.lower() for e in lib.entries if e.file} | {AXIS_CSV}
    entries = [e if e.file else LibraryEntry(e.name, e.spectrum, e.meta, _file_name(e.name, taken))
               for e in lib.entries]  # fmt: skip
    out = SpectralLibrary(lib.axis, tuple(entries), lib.defaults, folder)
    doc: dict[str, Any] = {"format": FORMAT, "axis": AXIS_CSV}
    if out.defaults:
        doc["defaults"] = dict(out.defaults)
    doc["entries"] = [{"name": e.name, "file": e.file, **dict(e.meta)} for e in out.entries]
    text = ("# RaSpectLoc spectral library (docs/library.md): one CSV per entry, Raman shift "
            "[cm^-1] and\n# intensity on the axis of axis.csv; metadata per entry or under "
            "defaults.\n") + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)  # fmt: skip
    wn = lib.axis.wavenumbers
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _write_csv(folder / AXIS_CSV, [wn], _AXIS_HEADER)
        for e in out.entries:
            _write_csv(folder / e.file, [wn, e.spectrum], f"{_AXIS_HEADER},intensity")
        tmp = folder / (LIBRARY_YAML + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(folder / LIBRARY_YAML)
        for stale in old_files - {e.file for e in out.entries} - {AXIS_CSV}:
            if "/" not in stale and (folder / stale).is_file():
                (folder / stale).unlink()
    except OSError as err:
        raise MapError(f"{folder}: cannot write the library: {err.strerror or err}") from err
    return out


def migrate(mapdir: str | Path, keep_csv: bool = False) -> tuple[SpectralLibrary, Path]:
    """Turn a map folder's ``spectra.csv`` into ``<mapdir>/library/``; returns (library, its
    folder). The library is read back and compared (spectra identical to 1e-12 relative,
    same names and axis) before ``spectra.csv`` is removed (kept with ``keep_csv``)."""
    from raspectloc_common import _map_io

    mapdir = Path(mapdir)
    target = library_of_map(mapdir)
    if is_library(target):
        raise MapError(f"{target}: a library is there already (nothing to migrate)")
    csv = mapdir / _map_io.spectra_file(mapdir)
    axis, spectra, names = _map_io.read_spectra(csv)
    meta = {"source": f"migrated from {csv.name}"}
    lib = SpectralLibrary(
        axis, tuple(LibraryEntry(n, s, meta) for n, s in zip(names, spectra, strict=True))
    )
    written = write_library(lib, target)
    back = read_library(target)
    same = (back.names == tuple(names) and back.axis.same_as(axis, atol=0.0)
            and np.allclose(back.spectra, spectra, rtol=1e-12, atol=0.0))  # fmt: skip
    if not same:  # pragma: no cover (17 digits read back exactly)
        raise MapError(
            f"{target}: the written library does not read back as {csv}; kept {csv.name}"
        )
    if not keep_csv:
        try:
            csv.unlink()
        except OSError as err:
            raise MapError(f"{csv}: cannot remove after migrating: {err.strerror or err}") from err
    return written, target
