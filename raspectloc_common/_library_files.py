"""Reading a user's spectrum files for ``raspectloc library import`` (see ``library``).

Two-column CSV/TXT (comma, semicolon or whitespace separated, one header line and '#' comments
allowed, shifts in either order) and JCAMP-DX through the ``jcamp`` package (the ``mapping``
extra), whose x axis may be Raman shift (XUNITS 1/CM) or wavelength (NANOMETERS, MICROMETERS,
converted with the laser wavelength). ``import_spectra`` resamples onto a library axis.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from raspectloc_common.errors import MapError
from raspectloc_common.spectra import SpectralAxis

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RawSpectrumFile:
    """A spectrum as read from a user's file: Raman shift [cm^-1] increasing, intensity."""

    shift: np.ndarray
    intensity: np.ndarray
    meta: Mapping[str, Any]
    path: Path


def raman_shift(wavelength_nm: np.ndarray, laser_nm: float) -> np.ndarray:
    """Raman shift [cm^-1] of scattered light at ``wavelength_nm`` for a laser at ``laser_nm``."""
    return 1e7 / float(laser_nm) - 1e7 / np.asarray(wavelength_nm, dtype=np.float64)


_SHIFT_UNITS = ("1/cm", "cm-1", "cm^-1", "1/cm^-1", "raman shift (1/cm)", "wavenumbers")
_NM_UNITS = ("nanometers", "nm", "nanometres")
_UM_UNITS = ("micrometers", "um", "micrometres")


def _jcamp(path: Path, laser_nm: float | None) -> RawSpectrumFile:
    try:
        import jcamp
    except ModuleNotFoundError as err:  # the mapping extra
        raise ModuleNotFoundError(
            f"reading JCAMP-DX ({path.name}) needs the 'jcamp' package", name="jcamp"
        ) from err
    chatter = io.StringIO()
    try:
        with path.open("rb") as fh, contextlib.redirect_stdout(chatter):
            d = jcamp.read(fh)
    except OSError as err:
        raise MapError(f"{path}: cannot read: {err.strerror or err}") from err
    except (ValueError, KeyError, IndexError, ZeroDivisionError) as err:
        raise MapError(f"{path}: not a JCAMP-DX spectrum jcamp can parse: {err!r}") from err
    for line in chatter.getvalue().splitlines():
        log.warning("%s: jcamp: %s", path, line)
    if d.get("children"):
        raise MapError(f"{path}: a compound JCAMP-DX file ({len(d['children'])} blocks); "
                       "give one spectrum per file")  # fmt: skip
    x, y = np.asarray(d.get("x", []), float), np.asarray(d.get("y", []), float)
    if x.size < 2 or x.size != y.size:
        raise MapError(f"{path}: JCAMP-DX data: {x.size} x values and {y.size} y values")
    units = str(d.get("xunits", "1/CM")).strip().lower()
    laser = laser_nm
    for key in ("$laser wavelength", ".laser wavelength", "laser wavelength", "$laser_wavelength"):
        if laser is None and isinstance(d.get(key), int | float):
            laser = float(d[key])
    if units in _SHIFT_UNITS:
        shift = x
    elif units in _NM_UNITS + _UM_UNITS:
        if laser is None:
            raise MapError(f"{path}: field XUNITS is {d['xunits']!r} (wavelength): give the "
                           "laser wavelength with --laser-nm to convert to Raman shift")  # fmt: skip
        shift = raman_shift(x * (1000.0 if units in _UM_UNITS else 1.0), laser)
    else:
        raise MapError(f"{path}: field XUNITS {d.get('xunits')!r} is not 1/CM, NANOMETERS or "
                       "MICROMETERS")  # fmt: skip
    meta: dict[str, Any] = {
        "source": f"{path.name}" + (f" ({d['title']})" if d.get("title") else "")
    }
    for key, out in (("spectrometer/data system", "instrument"), ("instrument", "instrument")):
        if isinstance(d.get(key), str) and d[key].strip():
            meta.setdefault(out, d[key].strip())
    date = d.get("longdate") or d.get("date")
    if date:
        meta["date"] = date.isoformat() if isinstance(date, _dt.date) else str(date)
    if laser is not None:
        meta["laser_nm"] = float(laser)
    return _sorted(path, shift, y, meta)


def _sorted(path: Path, shift: np.ndarray, y: np.ndarray, meta: dict) -> RawSpectrumFile:
    if not (np.all(np.isfinite(shift)) and np.all(np.isfinite(y))):
        raise MapError(f"{path}: NaN or infinite values in the data")
    order = np.argsort(shift, kind="stable")
    shift, y = shift[order], y[order]
    if np.any(np.diff(shift) <= 0):
        i = int(np.argmax(np.diff(shift) <= 0))
        raise MapError(f"{path}: Raman shift {shift[i]:g} cm^-1 appears twice")
    return RawSpectrumFile(shift, y, meta, path)


def _two_columns(path: Path) -> RawSpectrumFile:
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as err:
        raise MapError(f"{path}: cannot read: {err.strerror or err}") from err
    rows, header_allowed = [], True
    for i, line in enumerate(lines):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = re.split(r"[,;\s]+", text)
        try:
            if len(fields) != 2:
                raise ValueError(f"{len(fields)} columns")
            rows.append((float(fields[0]), float(fields[1])))
        except ValueError as err:
            if header_allowed:
                header_allowed = False
                continue
            raise MapError(f"{path}: line {i + 1}: expected two numbers (Raman shift "
                           f"[cm^-1], intensity), got {text!r}") from err  # fmt: skip
        header_allowed = False
    if len(rows) < 2:
        raise MapError(f"{path}: needs at least two (Raman shift, intensity) rows, got {len(rows)}")
    data = np.asarray(rows)
    return _sorted(path, data[:, 0], data[:, 1], {"source": path.name})


def read_spectrum_file(path: str | Path, laser_nm: float | None = None) -> RawSpectrumFile:
    """A JCAMP-DX file (``.jdx``, ``.dx``, ``.jcamp``, or a first line ``##TITLE=``) or a
    two-column CSV/TXT (comma, semicolon or whitespace separated, one header line and '#'
    comments allowed, shifts in either order) as Raman shift [cm^-1] and intensity."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(64).lstrip()
    except OSError as err:
        raise MapError(f"{path}: cannot read: {err.strerror or err}") from err
    if path.suffix.lower() in (".jdx", ".dx", ".jcamp", ".jcm") or head.startswith(b"##"):
        return _jcamp(path, laser_nm)
    return _two_columns(path)


def import_spectra(
    files: Sequence[RawSpectrumFile], axis: SpectralAxis, extrapolate: str = "error"
) -> np.ndarray:
    """The files' spectra resampled onto ``axis`` (np.interp) and averaged: (n,).

    A file that does not cover the axis is refused naming it, unless ``extrapolate`` is
    ``"zero"`` (points outside the file's range are then 0).
    """
    if extrapolate not in ("error", "zero"):
        raise ValueError(f"extrapolate: expected 'error' or 'zero', got {extrapolate!r}")
    if not files:
        raise ValueError("files: need at least one spectrum")
    rows = []
    tol = 1e-9 * (axis.max - axis.min)
    for f in files:
        lo, hi = float(f.shift[0]), float(f.shift[-1])
        if (lo > axis.min + tol or hi < axis.max - tol) and extrapolate == "error":
            raise MapError(
                f"{f.path}: covers {lo:g}..{hi:g} cm^-1, not the library axis "
                f"{axis.min:g}..{axis.max:g} cm^-1 (--extrapolate zero fills the rest with 0)"
            )
        t = axis.wavenumbers
        values = np.interp(np.clip(t, lo, hi), f.shift, f.intensity)
        values[(t < lo - tol) | (t > hi + tol)] = 0.0
        rows.append(values)
    return np.mean(rows, axis=0)
