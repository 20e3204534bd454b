"""The spectral library folder: format, old-folder loading, migration, imports (CSV, JCAMP-DX
checked against jcamp itself), recording a spectrum from an MCAP recording, and the check."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from raspectloc_common import codec, keys
from raspectloc_common import library as lb
from raspectloc_common import messages as m
from raspectloc_common._library_check import CheckParams, check_library
from raspectloc_common._library_record import der_snr_noise, in_bearings, record_spectrum
from raspectloc_common.errors import MapError
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.recording import RecordingWriter, WriterParams
from raspectloc_common.spectra import SpectralAxis

REPO = Path(__file__).resolve().parents[2]
AXIS = SpectralAxis.linear(200.0, 1800.0, 321)


def peaks(centres, widths=8.0, axis=AXIS) -> np.ndarray:
    x = axis.wavenumbers
    return sum(np.exp(-0.5 * ((x - c) / widths) ** 2) for c in centres)


def small_map(with_spectra: bool = True) -> MaterialMap:
    legend = np.full((4, 5), -1)
    legend[0, :] = 0
    legend[3, :] = 1
    legend[1:3, 0] = 2
    spectra = np.vstack([peaks([520, 1000]), peaks([700, 1300, 1600]) * 3.0 + 0.25])
    materials = [Material("wall", (10, 20, 30), 0), Material("door", (0, 0, 255), 1),
                 Material("glass", (0, 200, 255), None)]  # fmt: skip
    if not with_spectra:
        spectra, materials = spectra[:0], [Material(x.name, x.colour, None) for x in materials]
    return MaterialMap(0.1, (0.0, 0.0, 0.0), legend, materials, spectra,
                       ["wall", "door"][: len(spectra)], AXIS)  # fmt: skip


# ---- format ------------------------------------------------------------------------------------
def test_write_read_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    entries = (lb.LibraryEntry("painted wall", rng.random(AXIS.n) * 1e3,
                               {"instrument": "X-1", "laser_nm": 785, "date": "2026-12-01"}),
               lb.LibraryEntry("axis", rng.random(AXIS.n) / 7.0, {"notes": "tricky name"}))  # fmt: skip
    lib = lb.SpectralLibrary(AXIS, entries, {"source": "lab"})
    written = lb.write_library(lib, tmp_path / "lib")
    back = lb.read_library(tmp_path / "lib")
    assert back.names == ("painted wall", "axis")
    assert np.array_equal(back.spectra, lib.spectra)  # 17 digits: bit for bit
    assert np.array_equal(back.axis.wavenumbers, AXIS.wavenumbers)
    assert [e.file for e in back.entries] == ["painted_wall.csv", "axis_entry.csv"]
    assert back.metadata("painted wall") == {"source": "lab", "instrument": "X-1",
                                             "laser_nm": 785.0, "date": "2026-12-01"}  # fmt: skip
    assert written.entry("axis").file == "axis_entry.csv"
    # Plain files a user can read: the entry CSV is two columns on the axis.
    rows = np.loadtxt(tmp_path / "lib" / "painted_wall.csv", delimiter=",", skiprows=1)
    assert rows.shape == (AXIS.n, 2) and np.array_equal(rows[:, 0], AXIS.wavenumbers)
    # An entry dropped from the library loses its file; other files stay.
    (tmp_path / "lib" / "README.txt").write_text("mine")
    lb.write_library(lb.SpectralLibrary(AXIS, back.entries[:1]), tmp_path / "lib")
    assert not (tmp_path / "lib" / "axis_entry.csv").exists()
    assert (tmp_path / "lib" / "README.txt").exists()


def _library(tmp_path) -> Path:
    lib = lb.SpectralLibrary(AXIS, (lb.LibraryEntry("wall", peaks([520]), {}),))
    return lb.write_library(lib, tmp_path / "lib").folder


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.update(colour=1), r"library.yaml: unknown field 'colour'"),
        (lambda d: d.update(format=2), r"field 'format' is 2"),
        (
            lambda d: d["entries"][0].update(laser_nm=-785),
            r"entries\[0\] \(wall\): field 'laser_nm' must be a number > 0, got -785",
        ),
        (
            lambda d: d["entries"][0].update(lens="x"),
            r"entries\[0\] \(wall\): unknown metadata field 'lens'",
        ),
        (
            lambda d: d["entries"][0].update(file="../x.csv"),
            r"field 'file' must be a file name in the folder, got '../x.csv'",
        ),
        (
            lambda d: d["entries"].append(dict(d["entries"][0])),
            r"entries\[1\]: field 'name' must be a new",
        ),
        (lambda d: d["entries"][0].update(file="gone.csv"), r"gone.csv: cannot read"),
        (
            lambda d: d.update(defaults={"readings_used": 1.5}),
            r"defaults: field 'readings_used' must be an integer",
        ),
    ],
)
def test_library_yaml_errors_name_file_field_value(tmp_path, edit, match):
    folder = _library(tmp_path)
    doc = yaml.safe_load((folder / "library.yaml").read_text())
    edit(doc)
    (folder / "library.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(MapError, match=match):
        lb.read_library(folder)


def test_entry_file_off_the_axis_is_named(tmp_path):
    folder = _library(tmp_path)
    text = (folder / "wall.csv").read_text().splitlines()
    text[5] = "999," + text[5].split(",")[1]
    (folder / "wall.csv").write_text("\n".join(text) + "\n")
    with pytest.raises(MapError, match=r"wall.csv: data row 5: Raman shift 999 cm\^-1 is not"):
        lb.read_library(folder)
    (folder / "wall.csv").write_text("wavenumber_cm-1,intensity\n200,1\n")
    with pytest.raises(MapError, match=r"wall.csv: 1 rows, but the library axis has 321"):
        lb.read_library(folder)


# ---- maps: old folders, the library form, migration --------------------------------------------
def test_old_folder_still_loads_and_save_keeps_its_form(tmp_path):
    small_map().save(tmp_path / "old")
    assert (tmp_path / "old" / "spectra.csv").is_file() and not (
        tmp_path / "old" / "library"
    ).exists()
    old = MaterialMap.load(tmp_path / "old")
    assert old.library is None and old.spectrum_names == ("wall", "door")
    assert np.allclose(old.spectra, small_map().spectra, rtol=1e-11)


def test_migration_round_trip_and_library_form_load(tmp_path):
    shutil.copytree(REPO / "maps" / "hotel", tmp_path / "hotel")
    before = MaterialMap.load(tmp_path / "hotel")
    lib, folder = lb.migrate(tmp_path / "hotel")
    assert folder == tmp_path / "hotel" / "library"
    assert not (tmp_path / "hotel" / "spectra.csv").exists()
    after = MaterialMap.load(tmp_path / "hotel")
    assert after.library is not None and after.spectrum_names == before.spectrum_names
    np.testing.assert_allclose(after.spectra, before.spectra, rtol=1e-12, atol=0)
    assert np.array_equal(after.axis.wavenumbers, before.axis.wavenumbers)
    assert after.materials == before.materials
    assert np.array_equal(after.material_id, before.material_id)
    assert lib.metadata("pvc") == {"source": "migrated from spectra.csv"}
    with pytest.raises(MapError, match="a library is there already"):
        lb.migrate(tmp_path / "hotel")


def test_library_wins_over_a_stale_spectra_csv(tmp_path):
    small_map().save(tmp_path / "m")
    lb.migrate(tmp_path / "m", keep_csv=True)
    lib = lb.read_library(tmp_path / "m" / "library")
    lb.write_library(lib.with_entry("wall", peaks([900]), {"notes": "edited"}), lib.folder)
    loaded = MaterialMap.load(tmp_path / "m")
    assert np.allclose(loaded.spectra[0], peaks([900]))  # the library, not spectra.csv


def test_save_of_a_library_map_keeps_form_and_metadata(tmp_path):
    small_map().save(tmp_path / "m")
    lib, _ = lb.migrate(tmp_path / "m")
    lb.write_library(lib.with_entry("wall", lib.entry("wall").spectrum, {"instrument": "X-1"}),
                     lib.folder)  # fmt: skip
    loaded = MaterialMap.load(tmp_path / "m")
    grown = loaded.with_obstacles(np.array([[2, 2]]), "brick", spectrum=peaks([1100]))
    grown.save(tmp_path / "copy")
    meta = yaml.safe_load((tmp_path / "copy" / "map.yaml").read_text())
    assert meta["library"] == "library" and "spectra" not in meta
    assert not (tmp_path / "copy" / "spectra.csv").exists()
    back = lb.read_library(tmp_path / "copy" / "library")
    assert back.names == ("wall", "door", "brick")
    assert back.metadata("wall") == {"instrument": "X-1"}  # unchanged spectrum: kept
    assert back.metadata("brick") == {"source": "written with the map"}
    again = MaterialMap.load(tmp_path / "copy")
    assert np.array_equal(again.spectra, grown.spectra)
    assert again.material_at(np.array([[0.25, 0.25]]))[0] == 2


def test_occupancy_import_keeps_a_library_folder(tmp_path):
    from PIL import Image

    from raspectloc_common.occupancy import import_occupancy

    small_map().save(tmp_path / "m")
    lb.migrate(tmp_path / "m")
    Image.fromarray(np.full((4, 5), 254, np.uint8), "L").save(tmp_path / "slam.pgm")
    (tmp_path / "slam.yaml").write_text(yaml.safe_dump({
        "image": "slam.pgm", "resolution": 0.1, "origin": [0, 0, 0], "negate": 0,
        "occupied_thresh": 0.65, "free_thresh": 0.196}))  # fmt: skip
    out, _ = import_occupancy(tmp_path / "slam.yaml", tmp_path / "m")
    assert out.spectrum_names == ("wall", "door") and out.library is not None
    assert lb.read_library(tmp_path / "m" / "library").metadata("door") == {
        "source": "migrated from spectra.csv"}  # fmt: skip


def test_attached_map_tar_with_a_library_loads(tmp_path):
    import io
    import tarfile

    from raspectloc_common.recording import FileAttachment
    from raspectloc_common.rosbag2 import attached_map

    small_map().save(tmp_path / "m")
    lb.migrate(tmp_path / "m")
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(tmp_path / "m", arcname="m")
    att = [FileAttachment("map.tar", "application/x-tar", buf.getvalue())]
    with RecordingWriter(tmp_path / "r.mcap", WriterParams(), attachments=att):
        pass
    got = attached_map(tmp_path / "r.mcap")
    assert got.spectrum_names == ("wall", "door") and got.library is not None


# ---- importing files ---------------------------------------------------------------------------
def _jcamp_text(x0: float, x1: float, y: np.ndarray, units: str, extra: str = "") -> str:
    n = len(y)
    dx = (x1 - x0) / (n - 1)
    lines = ["##TITLE=calcite test", "##JCAMP-DX=4.24", "##DATA TYPE=RAMAN SPECTRUM",
             f"##XUNITS={units}", "##YUNITS=ARBITRARY UNITS", f"##FIRSTX={x0}", f"##LASTX={x1}",
             f"##NPOINTS={n}", "##XFACTOR=1", "##YFACTOR=1",
             "##SPECTROMETER/DATA SYSTEM=Bench 785", extra, "##XYDATA=(X++(Y..Y))"]  # fmt: skip
    for i in range(0, n, 8):
        chunk = " ".join(f"{v:.6f}" for v in y[i : i + 8])
        lines.append(f"{x0 + i * dx:.6f} {chunk}")
    return "\n".join(line for line in lines if line) + "\n##END=\n"


def test_jcamp_import_agrees_with_jcamp_and_converts_units(tmp_path):
    jcamp = pytest.importorskip("jcamp")
    x = np.linspace(100.0, 2000.0, 200)
    y = np.round(peaks([1086.0], 10.0, SpectralAxis(x)) * 1000 + 5, 6)
    path = tmp_path / "calcite.jdx"
    path.write_text(_jcamp_text(100.0, 2000.0, y, "1/CM"))
    ours = lb.read_spectrum_file(path)
    theirs = jcamp.readfile(str(path))
    assert np.array_equal(ours.shift, np.asarray(theirs["x"])) and np.array_equal(
        ours.intensity, theirs["y"]
    )
    assert np.allclose(ours.intensity, y)
    assert ours.meta["instrument"] == "Bench 785" and "calcite test" in ours.meta["source"]
    got = lb.import_spectra([ours], AXIS)
    assert np.allclose(got, np.interp(AXIS.wavenumbers, x, y), rtol=0, atol=1e-9)
    # Wavelength axis: Raman shift = 1e7 / laser - 1e7 / wavelength.
    nm = np.linspace(790.0, 920.0, 150)
    path_nm = tmp_path / "nm.jdx"
    path_nm.write_text(_jcamp_text(790.0, 920.0, np.arange(150.0), "NANOMETERS"))
    with pytest.raises(MapError, match=r"nm.jdx: field XUNITS is 'NANOMETERS' .*--laser-nm"):
        lb.read_spectrum_file(path_nm)
    conv = lb.read_spectrum_file(path_nm, laser_nm=785.0)
    assert np.allclose(conv.shift, 1e7 / 785.0 - 1e7 / nm) and conv.meta["laser_nm"] == 785.0
    path_nm.write_text(_jcamp_text(790.0, 920.0, np.arange(150.0), "NANOMETERS",
                                   "##$LASER WAVELENGTH=785"))  # fmt: skip
    assert np.allclose(lb.read_spectrum_file(path_nm).shift, conv.shift)
    path_nm.write_text(_jcamp_text(790.0, 920.0, np.arange(150.0), "SECONDS"))
    with pytest.raises(MapError, match=r"nm.jdx: field XUNITS 'SECONDS' is not"):
        lb.read_spectrum_file(path_nm)


@pytest.mark.parametrize(
    "sep, header", [(",", "shift,intensity\n"), (";", ""), ("\t", "# comment\n"), ("  ", "x y\n")]
)
def test_csv_import_on_another_axis_resamples_as_np_interp(tmp_path, sep, header):
    x = np.sort(np.random.default_rng(3).uniform(150.0, 1900.0, 97))
    x[0], x[-1] = 150.0, 1900.0
    y = np.sin(x / 50.0) + 2.0
    rows = "".join(
        f"{float(a)!r}{sep}{float(b)!r}\n" for a, b in zip(x[::-1], y[::-1], strict=True)
    )  # descending
    path = tmp_path / "s.txt"
    path.write_text(header + rows)
    got = lb.import_spectra([lb.read_spectrum_file(path)], AXIS)
    np.testing.assert_allclose(got, np.interp(AXIS.wavenumbers, x, y), rtol=0, atol=1e-12)


def test_file_not_covering_the_axis_is_refused_naming_it(tmp_path):
    path = tmp_path / "short.csv"
    path.write_text("".join(f"{v},{v / 100}\n" for v in np.linspace(400.0, 1500.0, 50)))
    f = lb.read_spectrum_file(path)
    with pytest.raises(
        MapError, match=r"short.csv: covers 400..1500 cm\^-1, not the library axis 200..1800"
    ):
        lb.import_spectra([f], AXIS)
    got = lb.import_spectra([f], AXIS, extrapolate="zero")
    inside = (AXIS.wavenumbers >= 400) & (AXIS.wavenumbers <= 1500)
    assert np.all(got[~inside] == 0) and np.allclose(got[inside], AXIS.wavenumbers[inside] / 100)
    path.write_text("a,b\n1,2\nthree,4\n")
    with pytest.raises(MapError, match=r"short.csv: line 3: expected two numbers .* got 'three,4'"):
        lb.read_spectrum_file(path)


# ---- recording a spectrum ----------------------------------------------------------------------
WALL = peaks([520.0, 1000.0, 1450.0])
OTHER = peaks([700.0, 1300.0])
HOT = np.zeros(AXIS.n)
HOT[100:106] = 3000.0  # fixed-pattern dark structure, 6 bins wide: neither spike nor baseline


def _counts(rng, unit, n_rows, peak_e=20000.0):
    x = np.linspace(0, 1, AXIS.n)
    fluo = 4000.0 * np.exp(-0.5 * ((x - rng.uniform(0.3, 0.7, (n_rows, 1))) / 0.5) ** 2)
    return rng.poisson(peak_e * unit[None, :] + fluo + 500.0).astype(float) + HOT


def make_recording(path: Path, seed: int = 0) -> dict:
    """Scans every 0.25 s from 0.5 s to 4 s at bearings -10, 10, 90, 180 deg: WALL at +-10 deg
    (3 outliers of OTHER in the window 1..3 s, one invalid reading, two cosmic rays), OTHER at
    90 deg, nothing at 180; laser-off dark scans at 1.1 and 2.1 s."""
    rng = np.random.default_rng(seed)
    bearings = np.radians([-10.0, 10.0, 90.0, 180.0])
    outliers, events = {1.5, 2.25, 2.75}, []
    for t in np.arange(0.5, 4.01, 0.25):
        rows = _counts(rng, WALL, 4)
        rows[2] = _counts(rng, OTHER, 1)[0]
        if round(t, 2) in outliers:
            rows[1] = _counts(rng, OTHER, 1)[0]
        if round(t, 2) in (1.25, 2.5):
            rows[0, 200] += 40000.0  # a cosmic ray
        valid = np.array([True, False, True, True]) if round(t, 2) == 2.0 else None
        stamps = (t * 1e9 + np.arange(4) * 1e6).astype(np.int64)
        events.append((stamps, rows, np.array([True, True, True, False]), 100.0, valid))
        if round(t, 2) in (1.0, 2.0):
            dark = rng.poisson(500.0, (4, AXIS.n)).astype(float) + HOT
            events.append(((t + 0.1) * 1e9 + np.arange(4) * 1e6, dark, np.ones(4, bool), 0.0, None))
    with RecordingWriter(path, WriterParams(), root="rsl/robot") as w:
        for seq, (stamps, rows, has, power, valid) in enumerate(events):
            stamps = np.asarray(stamps, np.int64)
            scan = m.ProbeScan(header=m.Header(seq=seq, stamp_ns=int(stamps[-1]), frame="robot"),
                               stamps_ns=stamps, bearings=bearings, ranges=np.full(4, np.nan),
                               spectra=rows, has_spectrum=has, axis=AXIS, integration_time_s=0.04,
                               laser_power_mw=power, probe_id="sim:test", valid=valid)  # fmt: skip
            t_log = 1_767_225_600_000_000_000 + int(stamps[-1])
            w.write(keys.PROBE_SCAN, scan.ENCODING, codec.encode(scan), t_log, int(stamps[-1]))
    return {"used": 9 * 2 - 3 - 1, "rejected": 3, "considered": 17, "dark": 8}


def test_record_recovers_the_mean_and_rejects_outliers(tmp_path):
    expected = make_recording(tmp_path / "r.mcap")
    window = ((int(0.5e9), False), (int(2.5e9 + 5e6), False))  # 1.0 .. 3.005 s absolute
    rec = record_spectrum(tmp_path / "r.mcap", window, bearings=(-20.0, 20.0))
    assert (rec.used, rec.rejected, rec.considered, rec.dark) == (
        expected["used"],
        expected["rejected"],
        expected["considered"],
        expected["dark"],
    )
    truth = WALL / WALL.max()
    # The modpoly baseline leaves a few % of fluorescence at the axis ends, as in the filter.
    assert np.max(np.abs(rec.spectrum - truth)) < 0.05
    assert np.corrcoef(rec.spectrum, truth)[0, 1] > 0.999
    assert np.max(np.abs(rec.spectrum[100:106])) < 0.02  # the dark pattern subtracted
    assert abs(rec.spectrum[200] - truth[200]) < 0.02  # the cosmic rays removed
    assert rec.window_ns == (int(1e9), int(3.005e9)) and rec.integration_time_s == 0.04
    # Absolute times select the same readings; the SNR grows with the number of readings.
    same = record_spectrum(
        tmp_path / "r.mcap", ((int(1e9), True), (int(3.005e9), True)), (-20.0, 20.0)
    )
    assert np.array_equal(same.spectrum, rec.spectrum)
    few = record_spectrum(
        tmp_path / "r.mcap", ((int(1e9), True), (int(1.3e9), True)), (-20.0, 20.0)
    )
    assert few.used == 4 and few.snr < rec.snr
    # Without the outlier rule's victims the 90 deg wall is OTHER: a clean record of it.
    other = record_spectrum(
        tmp_path / "r.mcap",
        window,
        bearings=(80.0, 100.0),
        axis=SpectralAxis.linear(300, 1700, 141),
    )
    assert other.used == 9 and other.rejected == 0 and other.axis.n == 141
    assert (
        np.corrcoef(
            other.spectrum, OTHER[np.searchsorted(AXIS.wavenumbers, np.linspace(300, 1700, 141))]
        )[0, 1]
        > 0.99
    )


def test_record_errors(tmp_path):
    make_recording(tmp_path / "r.mcap")
    with pytest.raises(MapError, match=r"r.mcap: window 10.000..11.000 s: no usable readings"):
        record_spectrum(tmp_path / "r.mcap", ((int(10e9), True), (int(11e9), True)))
    with pytest.raises(MapError, match=r"no probe scans on key 'probe/other'"):
        record_spectrum(tmp_path / "r.mcap", ((0, False), (1, False)), key="probe/other")
    with pytest.raises(MapError, match="does not cover the library's"):
        record_spectrum(
            tmp_path / "r.mcap",
            ((0, False), (int(9e9), False)),
            axis=SpectralAxis.linear(100, 1700, 10),
        )


def test_bearing_interval_wraps_and_der_snr():
    b = np.radians([-179.0, 179.0, 0.0, 175.0, -175.0])
    assert in_bearings(b, 170.0, -170.0).tolist() == [True, True, False, True, True]
    assert in_bearings(b, -10.0, 10.0).tolist() == [False, False, True, False, False]
    noise = np.random.default_rng(0).standard_normal(20000) * 0.1
    assert abs(der_snr_noise(noise + np.linspace(0, 1, 20000)) - 0.1) < 0.005


# ---- check -------------------------------------------------------------------------------------
def test_check_flags_identical_entries_and_not_distinct_ones():
    lib = np.vstack([WALL, OTHER, WALL, peaks([400.0, 1650.0])])
    names = ["wall", "other", "wall copy", "third"]
    before = lib.copy()
    results = check_library(names, lib, AXIS, ("sam", "modl2"), CheckParams(draws=6))
    assert np.array_equal(lib, before)
    for r in results:
        pairs = {tuple(sorted((a, b))) for a, b, _ in r.flagged}
        assert pairs == {("wall", "wall copy")}, (r.function, r.flagged)
        assert r.likelihood.shape == (4, 4) and np.all((r.likelihood >= 0) & (r.likelihood <= 1))
        assert abs(r.log_ratio[0, 2]) < 1e-12 and r.log_ratio[0, 1] > np.log(2)
        assert np.allclose(r.confusion.sum(axis=1) + r.foreign, 1.0)
    again = check_library(names, lib, AXIS, ("sam",), CheckParams(draws=6))[0]
    assert np.array_equal(again.likelihood, results[0].likelihood)  # seeded
    noisy = check_library(names, lib, AXIS, ("sam",), CheckParams(draws=6, noise_sigma=5.0))[0]
    assert len(noisy.flagged) > 2  # drowned in noise, nothing is told apart
    with pytest.raises(MapError, match="at least 2 entries"):
        check_library(["a"], lib[:1], AXIS)
    with pytest.raises(MapError, match=r"library entry 'flat': nothing left"):
        check_library(["wall", "flat"], np.vstack([WALL, np.ones(AXIS.n)]), AXIS, ("sam",))
