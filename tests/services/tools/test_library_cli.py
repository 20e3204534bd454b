"""``raspectloc library``: import, record, show, check, migrate end to end, and their errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from raspectloc_common import library as lb
from raspectloc_common.material_map import MaterialMap
from services.cli import main
from tests.raspectloc_common.test_library import (
    AXIS,
    OTHER,
    WALL,
    _jcamp_text,
    make_recording,
    peaks,
    small_map,
)


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["library", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_import_into_an_old_map_migrates_links_and_shows(tmp_path, capsys):
    small_map().save(tmp_path / "m")
    x = np.linspace(100.0, 1900.0, 400)
    (tmp_path / "glass.csv").write_text("shift;counts\n" + "".join(
        f"{a!r};{b!r}\n" for a, b in zip(x.tolist(), peaks([480.0], 12.0, lb.SpectralAxis(x)).tolist(), strict=True)))  # fmt: skip
    code, out, _ = run(capsys, "import", tmp_path / "glass.csv", "--material", "glass",
                       "--map", tmp_path / "m", "--instrument", "Bench 785", "--laser-nm", 785)  # fmt: skip
    assert code == 0
    assert (
        "migrated" in out and "added 'glass'" in out and "linked the map's material 'glass'" in out
    )
    m = MaterialMap.load(tmp_path / "m")
    assert m.spectrum_names == ("wall", "door", "glass")
    assert m.materials[2].spectrum == 2  # the legend's glass now has the spectrum
    np.testing.assert_allclose(
        m.spectra[2],
        np.interp(AXIS.wavenumbers, x, peaks([480.0], 12.0, lb.SpectralAxis(x))),
        atol=1e-12,
    )
    code, out, _ = run(capsys, "show", "--map", tmp_path / "m", "--json")
    doc = json.loads(out)
    assert doc["axis"] == {"min": 200.0, "max": 1800.0, "n": 321}
    glass = doc["entries"][2]
    assert glass["metadata"]["instrument"] == "Bench 785" and glass["metadata"]["laser_nm"] == 785.0
    assert glass["file"] == "glass.csv" and abs(glass["peak_cm-1"] - 480.0) <= 2.5
    code, out, _ = run(capsys, "show", "--map", tmp_path / "m")
    assert code == 0 and "3 entries on 321 points 200-1800 cm^-1" in out and "Bench 785" in out
    # A second import of the same name needs --replace.
    code, _, err = run(
        capsys, "import", tmp_path / "glass.csv", "--material", "glass", "--map", tmp_path / "m"
    )
    assert code == 2 and "entry 'glass' already (--replace to overwrite)" in err


def test_import_jcamp_in_nanometres(tmp_path, capsys):
    pytest.importorskip("jcamp")
    nm = np.linspace(795.0, 925.0, 300)
    shift = 1e7 / 785.0 - 1e7 / nm  # 160..1946 cm^-1
    y = peaks([1086.0], 6.0, lb.SpectralAxis(shift)) * 100.0
    (tmp_path / "calcite.jdx").write_text(_jcamp_text(795.0, 925.0, y, "NANOMETERS"))
    code, _, err = run(capsys, "import", tmp_path / "calcite.jdx", "--material", "calcite",
                       "--library", tmp_path / "lib")  # fmt: skip
    assert code == 2 and "--laser-nm" in err
    code, out, _ = run(capsys, "import", tmp_path / "calcite.jdx", "--material", "calcite",
                       "--library", tmp_path / "lib", "--laser-nm", 785, "--axis", 200, 1800, 801)  # fmt: skip
    assert code == 0, out
    lib = lb.read_library(tmp_path / "lib")
    assert abs(lib.axis.wavenumbers[np.argmax(lib.entry("calcite").spectrum)] - 1086.0) <= 2.0
    assert lib.metadata("calcite")["laser_nm"] == 785.0
    assert lib.metadata("calcite")["instrument"] == "Bench 785"


def test_import_errors_name_the_file(tmp_path, capsys):
    (tmp_path / "short.csv").write_text("400,1\n900,2\n1500,3\n")
    code, _, err = run(
        capsys, "import", tmp_path / "short.csv", "--material", "x", "--library", tmp_path / "lib"
    )
    assert code == 2 and "short.csv: covers 400..1500 cm^-1, not the library axis 150..1800" in err
    code, out, _ = run(capsys, "import", tmp_path / "short.csv", "--material", "x",
                       "--library", tmp_path / "lib", "--extrapolate", "zero", "--axis", 300, 1600, 14)  # fmt: skip
    assert code == 0 and lb.read_library(tmp_path / "lib").axis.n == 14
    code, _, err = run(capsys, "import", tmp_path / "short.csv", "--material", "y")
    assert code == 2 and "give --map MAPDIR (its library/) or --library DIR" in err
    code, _, err = run(capsys, "show", "--library", tmp_path / "none")
    assert code == 2 and "none: no library here" in err


def test_record_from_a_recording(tmp_path, capsys):
    expected = make_recording(tmp_path / "r.mcap")
    lb.write_library(
        lb.SpectralLibrary(AXIS, (lb.LibraryEntry("other", OTHER, {}),)), tmp_path / "lib"
    )
    code, out, _ = run(capsys, "record", tmp_path / "r.mcap", "--material", "wall", "--from", "0.5",
                       "--to", "2.505", "--bearings=-20..20", "--library", tmp_path / "lib")  # fmt: skip
    assert code == 0, out
    assert f"{expected['used']} used, {expected['rejected']} rejected" in out and "SNR" in out
    lib = lb.read_library(tmp_path / "lib")
    meta = lib.metadata("wall")
    assert (meta["readings_used"], meta["readings_rejected"]) == (
        expected["used"],
        expected["rejected"],
    )
    assert (
        meta["snr"] > 10 and meta["integration_time_s"] == 0.04 and meta["instrument"] == "sim:test"
    )
    assert "r.mcap 1.000..3.005 s, bearings -20..20 deg" in meta["source"]
    assert np.corrcoef(lib.entry("wall").spectrum, WALL)[0, 1] > 0.999
    code, _, err = run(capsys, "record", tmp_path / "r.mcap", "--material", "w2", "--from", "soon",
                       "--to", "3", "--library", tmp_path / "lib")  # fmt: skip
    assert (
        code == 2
        and "--from: expected seconds, @EPOCH_SECONDS or an ISO 8601 time, got 'soon'" in err
    )
    code, _, err = run(capsys, "record", tmp_path / "r.mcap", "--material", "w2", "--from", "0",
                       "--to", "3", "--bearings", "left", "--library", tmp_path / "lib")  # fmt: skip
    assert code == 2 and "--bearings: expected A..B" in err


def test_check_flags_identical_entries(tmp_path, capsys):
    entries = tuple(lb.LibraryEntry(n, s, {}) for n, s in
                    (("wall", WALL), ("other", OTHER), ("copy", WALL)))  # fmt: skip
    lb.write_library(lb.SpectralLibrary(AXIS, entries), tmp_path / "lib")
    code, out, _ = run(capsys, "check", "--library", tmp_path / "lib", "--function", "sam",
                       "--function", "slk", "--draws", 4, "--json")  # fmt: skip
    assert code == 0
    doc = json.loads(out)
    assert [r["function"] for r in doc["results"]] == ["sam", "slk"]
    for r in doc["results"]:
        assert {(f["read"], f["as"]) for f in r["flagged"]} == {("wall", "copy"), ("copy", "wall")}
        assert np.array(r["likelihood"]).shape == (3, 3)
    code, out, _ = run(
        capsys, "check", "--library", tmp_path / "lib", "--function", "kl", "--draws", 3
    )
    assert code == 0 and "cannot tell apart (1): copy / wall" in out
    code, _, err = run(capsys, "check", "--library", tmp_path / "lib", "--draws", 0)
    assert code == 2 and "draws: must be in 1..10000, got 0" in err


def test_migrate(tmp_path, capsys):
    small_map().save(tmp_path / "m")
    before = MaterialMap.load(tmp_path / "m")
    code, out, _ = run(capsys, "migrate", tmp_path / "m", "--keep-csv")
    assert code == 0 and "2 entries" in out and (tmp_path / "m" / "spectra.csv").is_file()
    np.testing.assert_allclose(
        MaterialMap.load(tmp_path / "m").spectra, before.spectra, rtol=1e-12, atol=0
    )
    code, _, err = run(capsys, "migrate", tmp_path / "m")
    assert code == 2 and "a library is there already" in err
    doc = yaml.safe_load((tmp_path / "m" / "library" / "library.yaml").read_text())
    assert [e["name"] for e in doc["entries"]] == ["wall", "door"]
