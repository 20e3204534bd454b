"""Raw reference spectra kept in a map folder beside its library.

A map's library (``spectra.npy`` on the map's axis) is what a user measured once on their own
instrument. The raw spectra are the finely sampled sources a simulated instrument starts from
(for CVSSP: the Raman Open Database files). Layout inside the map folder::

    raw_spectra.yaml         # comment header, then  spectra: {<material name>: <file>}
    raw_spectra/<file>.txt   # two columns "wavenumber_cm-1 intensity", space separated,
                             # optional "# source: ..." first line (as the ROD files, plus it)

File paths in the YAML are relative to the folder and may not leave it. ``read_raw_spectra``
returns {} for a folder without ``raw_spectra.yaml``; any defect is a ``MapError`` naming the
file, field and value. ``write_raw_spectra`` validates everything first and writes into a
temporary folder renamed into place, so a failure leaves the previous state untouched.
"""

from __future__ import annotations

import math
import re
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
import yaml

from raspectloc_common.config import load_yaml
from raspectloc_common.errors import ConfigError, MapError

__all__ = ["RAW_SPECTRA_DIR", "RAW_SPECTRA_YAML", "RawSpectrum", "read_raw_spectra", "write_raw_spectra"]

RAW_SPECTRA_YAML = "raw_spectra.yaml"
RAW_SPECTRA_DIR = "raw_spectra"
_HEADER = (
    "# Raw reference spectra of this map's materials (raspectloc_common.raw_spectra):\n"
    "# spectra: {material name: file relative to this folder}; each file holds two columns,\n"
    "# Raman shift [cm^-1] (strictly increasing) and intensity [arbitrary units].\n"
)


@dataclass(frozen=True, eq=False)
class RawSpectrum:
    """One raw reference spectrum. Arrays are read-only copies."""

    name: str
    """Material (or spectrum) name it belongs to."""
    wavenumbers: np.ndarray
    """Raman shift, shape (n,), n >= 2, finite and strictly increasing [cm^-1]."""
    intensity: np.ndarray
    """Intensity, shape (n,), finite [arbitrary units]."""
    source: str = ""
    """Where the values came from (a file, a database id)."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        wn = np.array(self.wavenumbers, dtype=np.float64)
        y = np.array(self.intensity, dtype=np.float64)
        if wn.ndim != 1 or wn.size < 2:
            raise ValueError(f"wavenumbers: expected a 1-D array of >= 2 values, got shape {wn.shape}")
        if y.shape != wn.shape:
            raise ValueError(f"intensity: expected shape {wn.shape} (as wavenumbers), got {y.shape}")
        for label, a in (("wavenumbers", wn), ("intensity", y)):
            if not np.all(np.isfinite(a)):
                i = int(np.argmax(~np.isfinite(a)))
                raise ValueError(f"{label}: value {a[i]} at index {i} is not finite")
        bad = np.diff(wn) <= 0
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"wavenumbers: not strictly increasing at index {i + 1} ({wn[i]} -> {wn[i + 1]})"
            )
        for a in (wn, y):
            a.setflags(write=False)
        object.__setattr__(self, "wavenumbers", wn)
        object.__setattr__(self, "intensity", y)
        object.__setattr__(self, "source", str(self.source))


def read_raw_spectra(folder: str | Path) -> dict[str, RawSpectrum]:
    """The raw spectra of map folder ``folder`` by material name ({} without raw_spectra.yaml)."""
    folder = Path(folder)
    path = folder / RAW_SPECTRA_YAML
    if not path.is_file():
        return {}
    try:
        data = load_yaml(path)
    except ConfigError as err:
        raise MapError(str(err)) from err
    if not isinstance(data, Mapping) or set(data) != {"spectra"}:
        got = sorted(data) if isinstance(data, Mapping) else type(data).__name__
        raise MapError(f"{path}: expected a mapping with the single key 'spectra', got {got}")
    entries = data["spectra"]
    if not isinstance(entries, Mapping):
        raise MapError(f"{path}: spectra: expected a mapping name -> file, got {entries!r}")
    out: dict[str, RawSpectrum] = {}
    for name, rel in entries.items():
        where = f"{path}: spectra.{name}"
        if not isinstance(name, str) or not name.strip():
            raise MapError(f"{path}: spectra: material name {name!r} is not a non-empty string")
        out[name] = _read_file(folder, rel, name, where)
    return out


def _read_file(folder: Path, rel: object, name: str, where: str) -> RawSpectrum:
    if not isinstance(rel, str) or not rel:
        raise MapError(f"{where}: expected a file name, got {rel!r}")
    parts = PurePosixPath(rel).parts
    if PurePosixPath(rel).is_absolute() or ".." in parts or Path(rel).is_absolute():
        raise MapError(f"{where}: file {rel!r} must be relative to the folder and stay inside it")
    file = folder / rel
    try:
        text = file.read_text(encoding="utf-8")
    except OSError as err:
        raise MapError(f"{where}: cannot read {file}: {err.strerror or err}") from err
    source = rel
    first = text.split("\n", 1)[0]
    if first.startswith("# source:"):
        source = first[len("# source:") :].strip()
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.split()
        try:
            values = [float(v) for v in fields]
        except ValueError:
            values = []
        if len(values) != 2 or not all(math.isfinite(v) for v in values):
            raise MapError(
                f"{file}: line {lineno}: expected two finite numbers (wavenumber, intensity), "
                f"got {line!r}"
            )
        rows.append(values)
    if len(rows) < 2:
        raise MapError(f"{file}: holds {len(rows)} data rows, need at least 2")
    data = np.array(rows)
    try:
        return RawSpectrum(name, data[:, 0], data[:, 1], source)
    except ValueError as err:
        raise MapError(f"{file}: column 1 (wavenumber) {err}") from err


def write_raw_spectra(folder: str | Path, spectra: Mapping[str, RawSpectrum]) -> Path:
    """Write ``spectra`` (material name -> RawSpectrum) into map folder ``folder``.

    Replaces any previous ``raw_spectra.yaml`` and ``raw_spectra/``; file names are derived
    from the material names. Returns the YAML path. Nothing changes on failure.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MapError(f"{folder}: map folder not found (write the map first)")
    files: dict[str, str] = {}
    for name, spec in spectra.items():
        if not isinstance(spec, RawSpectrum):
            raise MapError(f"spectra[{name!r}]: expected a RawSpectrum, got {type(spec).__name__}")
        if not isinstance(name, str) or not name.strip():
            raise MapError(f"spectra: material name {name!r} is not a non-empty string")
        files[name] = _file_name(name, set(files.values()))
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{RAW_SPECTRA_DIR}.", dir=folder))
    except OSError as err:
        raise MapError(f"{folder}: cannot write raw spectra: {err.strerror or err}") from err
    try:
        for name, spec in spectra.items():
            _write_file(tmp / files[name], spec)
        doc = {"spectra": {n: f"{RAW_SPECTRA_DIR}/{f}" for n, f in files.items()}}
        text = _HEADER + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
        (tmp / RAW_SPECTRA_YAML).write_text(text, encoding="utf-8")
        _swap_in(folder, tmp)
    except OSError as err:
        raise MapError(f"{folder}: cannot write raw spectra: {err.strerror or err}") from err
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder / RAW_SPECTRA_YAML


def _file_name(name: str, taken: set[str]) -> str:
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", name.strip()).strip("._") or "spectrum"
    candidate, k = f"{stem}.txt", 1
    while candidate in taken:
        k += 1
        candidate = f"{stem}_{k}.txt"
    return candidate


def _write_file(path: Path, spec: RawSpectrum) -> None:
    header = f"source: {' '.join(spec.source.split())}" if spec.source else ""
    # %.17g round-trips float64 exactly.
    np.savetxt(path, np.column_stack([spec.wavenumbers, spec.intensity]), fmt="%.17g",
               header=header, comments="# ")  # fmt: skip


def _swap_in(folder: Path, tmp: Path) -> None:
    """Move tmp's YAML and file folder into ``folder``, replacing the old ones."""
    new_dir = tmp / RAW_SPECTRA_DIR
    new_dir.mkdir()
    for f in tmp.glob("*.txt"):
        f.rename(new_dir / f.name)
    old_dir, old_yaml = folder / RAW_SPECTRA_DIR, folder / RAW_SPECTRA_YAML
    backup = tmp / "old"
    backup.mkdir()
    if old_dir.exists():
        old_dir.rename(backup / RAW_SPECTRA_DIR)
    try:
        new_dir.rename(old_dir)
        (tmp / RAW_SPECTRA_YAML).replace(old_yaml)
    except OSError:
        if (backup / RAW_SPECTRA_DIR).exists() and not old_dir.exists():
            (backup / RAW_SPECTRA_DIR).rename(old_dir)
        raise
