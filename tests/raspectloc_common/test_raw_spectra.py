"""Raw reference spectra in a map folder: round trip, missing file, every defect named."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.errors import MapError
from raspectloc_common.raw_spectra import (
    RAW_SPECTRA_DIR,
    RAW_SPECTRA_YAML,
    RawSpectrum,
    read_raw_spectra,
    write_raw_spectra,
)


def _spec(name="wall", n=50, source="ROD 1000056"):
    wn = np.linspace(100.0, 1300.0, n)
    return RawSpectrum(name, wn, np.sin(wn / 37.0) * 1e3 + 0.1234567890123, source)


def _write_yaml(folder, text):
    (folder / RAW_SPECTRA_YAML).write_text(text)


def test_round_trip_is_exact_and_keeps_names_and_sources(tmp_path):
    spectra = {"wall": _spec(), "painted wood": _spec("painted wood", 7, ""), "x/y": _spec("x/y")}
    path = write_raw_spectra(tmp_path, spectra)
    assert path == tmp_path / RAW_SPECTRA_YAML
    assert path.read_text().startswith("#")
    back = read_raw_spectra(tmp_path)
    assert list(back) == list(spectra)
    for name, spec in spectra.items():
        np.testing.assert_array_equal(back[name].wavenumbers, spec.wavenumbers)
        np.testing.assert_array_equal(back[name].intensity, spec.intensity)
    assert back["wall"].source == "ROD 1000056"
    assert back["painted wood"].source.startswith(RAW_SPECTRA_DIR + "/")  # no header: the file
    files = sorted(p.name for p in (tmp_path / RAW_SPECTRA_DIR).iterdir())
    assert files == ["painted_wood.txt", "wall.txt", "x_y.txt"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_rewrite_replaces_previous_files(tmp_path):
    write_raw_spectra(tmp_path, {"a": _spec("a"), "b": _spec("b")})
    write_raw_spectra(tmp_path, {"c": _spec("c")})
    assert list(read_raw_spectra(tmp_path)) == ["c"]
    assert [p.name for p in (tmp_path / RAW_SPECTRA_DIR).iterdir()] == ["c.txt"]


def test_folder_without_raw_spectra_gives_empty(tmp_path):
    assert read_raw_spectra(tmp_path) == {}


def test_rod_style_file_without_header(tmp_path):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "1.txt").write_text("101.6941 0.0000000E+00\n102.1763 3.390991\n103.0 2\n")
    _write_yaml(tmp_path, "# header\nspectra:\n  wall: r/1.txt\n")
    raw = read_raw_spectra(tmp_path)["wall"]
    np.testing.assert_array_equal(raw.wavenumbers, [101.6941, 102.1763, 103.0])
    np.testing.assert_array_equal(raw.intensity, [0.0, 3.390991, 2.0])
    assert raw.source == "r/1.txt"


@pytest.mark.parametrize(
    ("yaml_text", "file_text", "match"),
    [
        ("spectra: [a]\n", None, r"raw_spectra.yaml: spectra: expected a mapping"),
        ("other: {}\n", None, r"single key 'spectra', got \['other'\]"),
        ("spectra: {wall: [: x\n", None, r"raw_spectra.yaml:.*invalid YAML"),
        ("spectra: {wall: missing.txt}\n", None, r"spectra.wall: cannot read .*missing.txt"),
        ("spectra: {wall: ../up.txt}\n", None, r"spectra.wall: file '../up.txt' must be relative"),
        ("spectra: {wall: /etc/x.txt}\n", None, r"spectra.wall: file '/etc/x.txt' must be"),
        ("spectra: {wall: 3}\n", None, r"spectra.wall: expected a file name, got 3"),
        ("spectra: {wall: f.txt}\n", "1 2\n3 x\n", r"f.txt: line 2: expected two finite .*'3 x'"),
        ("spectra: {wall: f.txt}\n", "1 2\n3 4 5\n", r"f.txt: line 2: expected two"),
        ("spectra: {wall: f.txt}\n", "1 2\n2 nan\n", r"f.txt: line 2: expected two finite"),
        ("spectra: {wall: f.txt}\n", "1 2\n", r"f.txt: holds 1 data rows, need at least 2"),
        ("spectra: {wall: f.txt}\n", "1 2\n3 4\n3 5\n", r"f.txt: column 1 .*index 2 \(3.0 -> 3.0\)"),
    ],
)
def test_defects_name_file_field_and_value(tmp_path, yaml_text, file_text, match):
    _write_yaml(tmp_path, yaml_text)
    if file_text is not None:
        (tmp_path / "f.txt").write_text(file_text)
    with pytest.raises(MapError, match=match):
        read_raw_spectra(tmp_path)


def test_write_failures_leave_nothing(tmp_path):
    with pytest.raises(MapError, match="map folder not found"):
        write_raw_spectra(tmp_path / "absent", {"a": _spec("a")})
    write_raw_spectra(tmp_path, {"a": _spec("a")})
    before = sorted(p.name for p in tmp_path.rglob("*"))
    with pytest.raises(MapError, match=r"spectra\['b'\]: expected a RawSpectrum"):
        write_raw_spectra(tmp_path, {"b": (1, 2)})
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_raw_spectrum_checks_and_copies():
    wn = np.array([1.0, 2.0, 3.0])
    y = np.array([1.0, -2.0, 3.0])
    s = RawSpectrum("a", wn, y)
    wn[0] = 99.0
    assert s.wavenumbers[0] == 1.0 and not s.wavenumbers.flags.writeable
    with pytest.raises(ValueError, match="wavenumbers: not strictly increasing at index 2"):
        RawSpectrum("a", [1.0, 2.0, 2.0], [0, 0, 0])
    with pytest.raises(ValueError, match=r"intensity: expected shape \(3,\)"):
        RawSpectrum("a", [1.0, 2.0, 3.0], [0, 0])
    with pytest.raises(ValueError, match="intensity: value inf at index 1"):
        RawSpectrum("a", [1.0, 2.0], [0, np.inf])
    with pytest.raises(ValueError, match="name must be a non-empty string"):
        RawSpectrum(" ", [1.0, 2.0], [0, 0])
    with pytest.raises(ValueError, match=r"wavenumbers: expected a 1-D array of >= 2"):
        RawSpectrum("a", [1.0], [0])
