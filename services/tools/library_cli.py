"""The spectral library as files: import, record, show, check, migrate (docs/library.md).

raspectloc library import FILE... --material NAME (--map MAPDIR | --library DIR) [--laser-nm NM]
raspectloc library record REC.mcap --material NAME --from T0 --to T1 [--bearings A..B] (--map|--library)
raspectloc library show (--map MAPDIR | --library DIR) [--json]
raspectloc library check (--map MAPDIR | --library DIR) [--function F] [--noise SIGMA] [--json]
raspectloc library migrate MAPDIR [--keep-csv]

A map folder keeps its library in MAPDIR/library/ (library.yaml of metadata, one CSV per
material); --library DIR works on a library folder anywhere. Writing into a map folder that
still has the old single spectra.csv migrates it first; a legend material of the same name
without a spectrum is linked to the new entry.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

from raspectloc_common import library as lb
from raspectloc_common.errors import ConfigError, MapError
from raspectloc_common.similarity import FUNCTIONS
from raspectloc_common.spectra import SpectralAxis

_DEFAULT_AXIS = (150.0, 1800.0, 512)


def _where(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--map", dest="mapdir", metavar="MAPDIR", help="map folder: its library/")
    g.add_argument("--library", metavar="DIR", help="a library folder elsewhere")


def _meta_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--instrument", help="instrument (make, model, serial)")
    p.add_argument("--integration-time", type=float, metavar="S", help="integration time [s]")
    p.add_argument("--date", help="acquisition date (ISO 8601; default: the file's or today)")
    p.add_argument("--source", help="where the spectrum came from (default: the file names)")
    p.add_argument("--notes", help="free text")
    p.add_argument("--replace", action="store_true", help="replace an entry of that name")
    p.add_argument("--axis", nargs=3, type=float, metavar=("MIN", "MAX", "N"),
                   help="axis [cm^-1] of a new library (default: {:g} {:g} {:d}, or the "
                   "recording's)".format(*_DEFAULT_AXIS))  # fmt: skip
    p.add_argument(
        "--extrapolate",
        choices=("error", "zero"),
        default="error",
        help="a spectrum not covering the library axis: refuse (default) or fill 0",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    p = sub.add_parser("import", help="add spectra from CSV/TXT or JCAMP-DX files")
    p.add_argument("files", nargs="+", metavar="FILE", help="two-column CSV/TXT or JCAMP-DX "
                   "(.jdx/.dx); several files of one material are averaged")  # fmt: skip
    p.add_argument("--material", required=True, help="entry (material) name")
    p.add_argument("--laser-nm", type=float, help="laser wavelength [nm] (needed for files in "
                   "nanometres; recorded as metadata)")  # fmt: skip
    _where(p)
    _meta_flags(p)
    p = sub.add_parser("record", help="the mean spectrum of a recording's readings of a wall")
    p.add_argument("recording", help="MCAP recording with probe scans")
    p.add_argument("--material", required=True, help="entry (material) name")
    p.add_argument(
        "--from",
        dest="t0",
        required=True,
        metavar="T0",
        help="start: seconds after the first probe reading, or @EPOCH_S / ISO 8601",
    )
    p.add_argument("--to", dest="t1", required=True, metavar="T1", help="end (as --from)")
    p.add_argument("--bearings", metavar="A..B", help="bearing interval [deg, robot frame], "
                   "counterclockwise from A to B (170..-170 wraps)")  # fmt: skip
    p.add_argument("--key", default="probe/scan", help="key of the probe scans")
    p.add_argument("--laser-nm", type=float, help="laser wavelength [nm], as metadata")
    _where(p)
    _meta_flags(p)
    p = sub.add_parser("show", help="entries, axis and metadata")
    _where(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p = sub.add_parser(
        "check", help="can the filter tell the entries apart at the instrument's noise?",
        description="Simulate --draws readings of each entry at the instrument's noise (the "
        "--preset's shot, dark and read noise, fluorescence and cosmic rays at --range; or "
        "Gaussian --noise), pass them through the filter's preprocessing, similarity and "
        "material beam model, and print per function the matrix of mean likelihoods L(reading "
        "of row | column). A pair is flagged when a reading favours its own entry over the other "
        "by less than --factor: the filter could not tell those materials apart. "
        "docs/library.md explains the figures.",
    )  # fmt: skip
    _where(p)
    p.add_argument(
        "--function",
        choices=FUNCTIONS,
        action="append",
        help="similarity function (repeatable; default: all five)",
    )
    p.add_argument("--noise", type=float, metavar="SIGMA", help="Gaussian noise, SD as a "
                   "fraction of each entry's peak (default: the preset's instrument noise)")  # fmt: skip
    p.add_argument("--preset", default="field", help="preset whose noise is used (default field)")
    p.add_argument("--range", type=float, default=1.0, dest="range_m", help="wall distance [m]")
    p.add_argument("--draws", type=int, default=16, help="noise draws per entry (default 16)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise draws")
    p.add_argument(
        "--factor",
        type=float,
        default=2.0,
        help="flag pairs a reading separates by less than this likelihood ratio",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p = sub.add_parser("migrate", help="turn a map folder's spectra.csv into library/")
    p.add_argument("mapdir", help="map folder")
    p.add_argument("--keep-csv", action="store_true", help="keep spectra.csv (ignored once "
                   "library/ exists)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    return {"import": _import, "record": _record, "show": _show, "check": _check,
            "migrate": _migrate}[args.action](args)  # fmt: skip


# ---- where the library is ----------------------------------------------------------------------
def _folder(args: argparse.Namespace) -> Path:
    if args.library:
        return Path(args.library)
    if args.mapdir:
        return lb.library_of_map(args.mapdir)
    raise ConfigError("give --map MAPDIR (its library/) or --library DIR")


def _load(args: argparse.Namespace) -> lb.SpectralLibrary:
    """The library to read: a library folder, or a map folder's (either form)."""
    folder = _folder(args)
    if lb.is_library(folder):
        return lb.read_library(folder)
    if args.mapdir and not args.library:
        from raspectloc_common import _map_io

        csv = Path(args.mapdir) / _map_io.spectra_file(Path(args.mapdir))
        if csv.is_file():
            axis, spectra, names = _map_io.read_spectra(csv)
            entries = tuple(lb.LibraryEntry(n, s, {"source": csv.name}) for n, s in
                            zip(names, spectra, strict=True))  # fmt: skip
            return lb.SpectralLibrary(axis, entries, {}, None)
    raise MapError(f"{folder}: no library here (no {lb.LIBRARY_YAML})")


def _for_writing(args: argparse.Namespace, axis: SpectralAxis | None) -> lb.SpectralLibrary:
    """The library to add to: existing, migrated from spectra.csv, or new on ``axis``."""
    folder = _folder(args)
    if lb.is_library(folder):
        return lb.read_library(folder)
    if args.mapdir and not args.library:
        from raspectloc_common import _map_io

        if (Path(args.mapdir) / _map_io.spectra_file(Path(args.mapdir))).is_file():
            lib, _ = lb.migrate(args.mapdir)
            print(f"migrated {args.mapdir}/spectra.csv to {folder}/ ({len(lib.entries)} entries)")
            return lib
    if args.axis is not None:
        lo, hi, n = args.axis
        if not (n == int(n) and n >= 2 and hi > lo):
            raise ConfigError(
                f"--axis: expected MIN < MAX and an integer N >= 2, got {lo:g} {hi:g} {n:g}"
            )
        axis = SpectralAxis.linear(lo, hi, int(n))
    axis = axis or SpectralAxis.linear(*_DEFAULT_AXIS)
    print(f"new library in {folder}/ on {axis.n} points {axis.min:g}-{axis.max:g} cm^-1")
    return lb.SpectralLibrary(axis, (), {}, folder)


def _store(args, lib: lb.SpectralLibrary, name: str, spectrum: np.ndarray, meta: dict) -> None:
    if name in lib.names and not args.replace:
        raise ConfigError(
            f"--material: the library has an entry {name!r} already (--replace to overwrite)"
        )
    if not name.strip():
        raise ConfigError("--material: must not be empty")
    for key, value in (("instrument", args.instrument), ("integration_time_s", args.integration_time),
                       ("date", args.date), ("source", args.source), ("notes", args.notes),
                       ("laser_nm", args.laser_nm)):  # fmt: skip
        if value is not None:
            meta[key] = value
    meta.setdefault("date", dt.date.today().isoformat())
    meta = lb.check_metadata(f"library entry {name!r}", meta)
    written = lb.write_library(lib.with_entry(name, spectrum, meta), _folder(args))
    e = written.entry(name)
    print(f"{'replaced' if name in lib.names else 'added'} {name!r} in {written.folder}/ "
          f"({e.file}, {written.axis.n} points); {len(written.entries)} entries")  # fmt: skip
    if args.mapdir and not args.library:
        _link(Path(args.mapdir), name)


def _link(mapdir: Path, name: str) -> None:
    """Give a legend material ``name`` without a spectrum the new entry (rewrites the map)."""
    from raspectloc_common.material_map import Material, MaterialMap

    if not (mapdir / "map.yaml").is_file():
        return
    m = MaterialMap.load(mapdir)
    index = m.spectrum_names.index(name)
    todo = [i for i, mat in enumerate(m.materials) if mat.name == name and mat.spectrum is None]
    if not todo:
        return
    materials = [Material(mat.name, mat.colour, index) if i in todo else mat
                 for i, mat in enumerate(m.materials)]  # fmt: skip
    MaterialMap(m.resolution, m.origin, m.legend_id, materials, m.spectra, m.spectrum_names,
                m.axis, occupied=m.occupied, unknown=m.unknown, thresholds=m.thresholds,
                library=m.library).save(mapdir)  # fmt: skip
    print(f"linked the map's material {name!r} to the library entry")


# ---- actions -----------------------------------------------------------------------------------
def _import(args: argparse.Namespace) -> int:
    files = [lb.read_spectrum_file(f, args.laser_nm) for f in args.files]
    lib = _for_writing(args, None)
    spectrum = lb.import_spectra(files, lib.axis, args.extrapolate)
    meta = dict(files[0].meta)
    if len(files) > 1:
        meta["source"] = "mean of " + ", ".join(f.path.name for f in files)
    for f in files:
        lo, hi = f.shift[0], f.shift[-1]
        print(f"  {f.path}: {f.shift.size} points {lo:g}-{hi:g} cm^-1")
    _store(args, lib, args.material, spectrum, meta)
    return 0


def parse_time(text: str, flag: str) -> tuple[int, bool]:
    """--from/--to: seconds after the first probe reading, or @EPOCH_S or ISO 8601 (absolute),
    -> (ns, absolute)."""
    s = text.strip()
    try:
        if s.startswith("@"):
            return int(round(float(s[1:]) * 1e9)), True
        if re.fullmatch(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?", s):
            value = float(s)
            if not math.isfinite(value):
                raise ValueError
            return int(round(value * 1e9)), False
        when = dt.datetime.fromisoformat(s)
    except ValueError as err:
        raise ConfigError(
            f"{flag}: expected seconds, @EPOCH_SECONDS or an ISO 8601 time, got {text!r}"
        ) from err
    if when.tzinfo is None:
        raise ConfigError(f"{flag}: an ISO 8601 time needs a time zone (e.g. +00:00), got {text!r}")
    return int(round(when.timestamp() * 1e9)), True


def parse_bearings(text: str | None) -> tuple[float, float] | None:
    """--bearings A..B [deg] -> (A, B)."""
    if text is None:
        return None
    match = re.fullmatch(r"\s*([+-]?[\d.]+)\s*\.\.\s*([+-]?[\d.]+)\s*", text)
    try:
        lo, hi = float(match.group(1)), float(match.group(2))  # type: ignore[union-attr]
    except (AttributeError, ValueError) as err:
        raise ConfigError(
            f"--bearings: expected A..B in degrees (e.g. -30..30), got {text!r}"
        ) from err
    if not (abs(lo) <= 360 and abs(hi) <= 360):
        raise ConfigError(f"--bearings: degrees must lie in -360..360, got {text!r}")
    return lo, hi


def _record(args: argparse.Namespace) -> int:
    from raspectloc_common._library_record import record_spectrum

    window = (parse_time(args.t0, "--from"), parse_time(args.t1, "--to"))
    if window[0][1] == window[1][1] and window[1][0] < window[0][0]:
        raise ConfigError(f"--to: {args.t1} is before --from {args.t0}")
    bearings = parse_bearings(args.bearings)
    lib = None
    if lb.is_library(_folder(args)) or (args.mapdir and not args.library and _has_csv(args.mapdir)):
        lib = _for_writing(args, None)
    elif args.axis is not None:
        lib = _for_writing(args, None)  # a new library on --axis
    rec = record_spectrum(args.recording, window, bearings, None if lib is None else lib.axis,
                          key=args.key, extrapolate=args.extrapolate)  # fmt: skip
    lib = lib or _for_writing(args, rec.axis)
    print(f"{args.recording}: {rec.considered} readings in the window, {rec.used} used, "
          f"{rec.rejected} rejected as outliers or without signal, {rec.dark} dark readings "
          f"subtracted; SNR {rec.snr:.1f}")  # fmt: skip
    src = f"recorded: {Path(args.recording).name} {rec.window_ns[0] / 1e9:.3f}..{rec.window_ns[1] / 1e9:.3f} s"
    if bearings is not None:
        src += f", bearings {bearings[0]:g}..{bearings[1]:g} deg"
    meta = {"source": src, "readings_used": rec.used, "readings_rejected": rec.rejected,
            "snr": rec.snr if math.isfinite(rec.snr) else None,
            "integration_time_s": rec.integration_time_s or None,
            "instrument": rec.probe_id or None,
            "date": dt.datetime.fromtimestamp(rec.window_ns[0] / 1e9, dt.UTC).date().isoformat()
            if rec.window_ns[0] > 10**17 else None}  # fmt: skip
    _store(args, lib, args.material, rec.spectrum, {k: v for k, v in meta.items() if v is not None})
    return 0


def _has_csv(mapdir: str) -> bool:
    from raspectloc_common import _map_io

    return (Path(mapdir) / _map_io.spectra_file(Path(mapdir))).is_file()


def show_doc(lib: lb.SpectralLibrary) -> dict:
    """The ``library show --json`` document."""
    wn = lib.axis.wavenumbers
    return {"folder": None if lib.folder is None else str(lib.folder),
            "axis": {"min": lib.axis.min, "max": lib.axis.max, "n": lib.axis.n},
            "defaults": dict(lib.defaults),
            "entries": [{"name": e.name, "file": e.file, "peak_cm-1": float(wn[int(np.argmax(e.spectrum))]),
                         "max": float(e.spectrum.max()), "metadata": lib.metadata(e.name)}
                        for e in lib.entries]}  # fmt: skip


def _show(args: argparse.Namespace) -> int:
    lib = _load(args)
    doc = show_doc(lib)
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        print()
        return 0
    ax = doc["axis"]
    print(f"{doc['folder'] or args.mapdir + ' (spectra.csv)'}: {len(lib.entries)} entries on "
          f"{ax['n']} points {ax['min']:g}-{ax['max']:g} cm^-1")  # fmt: skip
    for key, value in doc["defaults"].items():
        print(f"  default {key}: {value}")
    if not lib.entries:
        return 0
    width = max(4, *(len(e["name"]) for e in doc["entries"]))
    print(f"  {'name':<{width}}  {'file':<20} {'peak cm-1':>9}  {'SNR':>6}  {'date':<10}  source")
    for e in doc["entries"]:
        md = e["metadata"]
        snr = f"{md['snr']:.1f}" if "snr" in md else "-"
        print(f"  {e['name']:<{width}}  {e['file'] or '-':<20} {e['peak_cm-1']:>9.1f}  {snr:>6}  "
              f"{md.get('date', '-'):<10}  {md.get('source', '-')}")  # fmt: skip
        for key in ("instrument", "laser_nm", "integration_time_s", "readings_used",
                    "readings_rejected", "notes"):  # fmt: skip
            if key in md:
                print(f"  {'':<{width}}    {key}: {md[key]}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from raspectloc_common._library_check import CheckParams, check_library

    lib = _load(args)
    try:
        params = CheckParams(draws=args.draws, seed=args.seed, range_m=args.range_m,
                             noise_sigma=args.noise, factor=args.factor, preset=args.preset)  # fmt: skip
    except ValueError as err:
        raise ConfigError(f"library check: {err}") from err
    results = check_library(lib.names, lib.spectra, lib.axis, args.function or FUNCTIONS, params)
    noise = (f"Gaussian noise {args.noise:g} x peak" if args.noise is not None
             else f"the {args.preset!r} preset's instrument noise at {args.range_m:g} m")  # fmt: skip
    if args.json:
        json.dump({"noise": noise, "draws": args.draws, "seed": args.seed, "factor": args.factor,
                   "results": [r.to_json() for r in results]}, sys.stdout, indent=2)  # fmt: skip
        print()
        return 0
    print(f"{len(lib.entries)} entries, {noise}, {args.draws} readings each (seed {args.seed}); "
          f"flagged: a reading favours the right material by less than x{args.factor:g}")  # fmt: skip
    short = [n[:8] for n in lib.names]
    for r in results:
        print(f"\n{r.function}: mean likelihood L(reading of row | library column)")
        print(f"  {'':<16}" + "".join(f"{s:>9}" for s in short) + "  foreign")
        for i, name in enumerate(lib.names):
            row = "".join(f"{v:>9.3f}" for v in r.likelihood[i])
            print(f"  {name[:16]:<16}{row}  {r.foreign[i]:>7.2f}")
        pairs = sorted({tuple(sorted((a, b))) for a, b, _ in r.flagged})
        if pairs:
            print(
                f"  cannot tell apart ({len(pairs)}): " + ", ".join(f"{a} / {b}" for a, b in pairs)
            )
        else:
            print("  every pair told apart")
    return 0


def _migrate(args: argparse.Namespace) -> int:
    lib, folder = lb.migrate(args.mapdir, keep_csv=args.keep_csv)
    print(
        f"wrote {folder}/: {len(lib.entries)} entries on {lib.axis.n} points "
        f"(read back identical); spectra.csv {'kept' if args.keep_csv else 'removed'}"
    )
    return 0
