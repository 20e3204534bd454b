"""CVSSP BA00 import: size, legend counts, pixel convention, ground truth in free space."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from raspectloc_common.cvssp import LEGEND, import_cvssp
from raspectloc_common.errors import MapError

pytestmark = pytest.mark.dataset


@pytest.fixture(scope="module")
def cvssp_map(cvssp_dataset, tmp_path_factory):
    return import_cvssp(cvssp_dataset, tmp_path_factory.mktemp("cvssp") / "map")


def _tum_xy(path: Path) -> np.ndarray:
    """x, y of a TUM file (``t x y z qx qy qz qw``, trailing spaces allowed)."""
    rows = []
    for line in path.read_text().splitlines():
        fields = line.split()
        if fields and not fields[0].startswith("#"):
            assert len(fields) == 8, line
            rows.append((float(fields[1]), float(fields[2])))
    return np.array(rows)


def test_size_and_resolution(cvssp_map):
    assert (cvssp_map.width, cvssp_map.height) == (943, 936)
    assert cvssp_map.resolution == 0.05225
    assert cvssp_map.origin == pytest.approx((-0.05225 / 2, -0.05225 / 2, 0.0))


def test_legend_counts_equal_the_readme(cvssp_map):
    counts = dict(zip((m.name for m in cvssp_map.materials), cvssp_map.cell_counts(), strict=True))
    for name, _, _, readme_count in LEGEND:
        assert counts[name] == readme_count, name
    assert 0 < counts["antialiased"] < 1000
    total = sum(c for _, _, _, c in LEGEND) + counts["antialiased"]
    assert cvssp_map.occupied.sum() == total and cvssp_map.free.sum() == 943 * 936 - total
    spectra = {m.name: m.spectrum for m in cvssp_map.materials}
    assert [spectra[n] for n in ("wall", "door", "window", "painted wood", "metal", "plastic")] == [
        0,
        1,
        2,
        3,
        4,
        5,
    ]
    assert spectra["stairs"] is spectra["misc"] is spectra["unlabelled"] is None
    assert cvssp_map.spectra.shape == (8, 512)


@pytest.mark.parametrize("tour", [0, 2])
def test_ground_truth_poses_fall_in_free_cells(cvssp_map, cvssp_dataset, tour):
    xy = _tum_xy(cvssp_dataset / "groundtruth" / f"tour{tour}.tum")
    assert len(xy) > 9000
    assert cvssp_map.is_free_at(xy).mean() >= 0.995


def test_cells_match_the_readme_pixel_convention(cvssp_map, cvssp_dataset):
    rgb = np.asarray(Image.open(cvssp_dataset / "map" / "BA00_6.png").convert("RGB"))
    res, h = 0.05225, 936
    # Points spread over the map, some within 1e-7 m of README pixel edges (x = (k + 0.5) res;
    # exactly on an edge the two formulas may round differently, which means nothing).
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 48, (5000, 2))
    xy[:500] = (rng.integers(0, 900, (500, 2)) + 0.5) * res + rng.choice([-1e-7, 1e-7], (500, 2))
    col = np.floor(xy[:, 0] / res + 0.5).astype(int)
    row = (h - 1) - np.floor(xy[:, 1] / res + 0.5).astype(int)
    ok = (col < 943) & (row >= 0)
    colours = {m.colour: i for i, m in enumerate(cvssp_map.materials)}
    expected = np.array(
        [
            colours.get(tuple(int(v) for v in rgb[r, c]), -1)
            for r, c in zip(row[ok], col[ok], strict=True)
        ]
    )
    got = cvssp_map.legend_at(xy[ok])
    legend_pixels = expected >= 0
    assert legend_pixels.sum() > 100
    np.testing.assert_array_equal(got[legend_pixels], expected[legend_pixels])
    white = np.all(rgb[row[ok], col[ok]] == 255, axis=1)
    assert np.all(cvssp_map.is_free_at(xy[ok][white]))


def test_spectra_sets(cvssp_map, cvssp_dataset, tmp_path):
    raw = np.loadtxt(
        cvssp_dataset / "spectra" / "interp512" / "spec_3.csv", delimiter=",", usecols=(0, 1)
    )
    np.testing.assert_allclose(cvssp_map.spectra[3], raw[:, 1], rtol=1e-10)
    np.testing.assert_allclose(cvssp_map.axis.wavenumbers, raw[:, 0], rtol=1e-10)
    rod = import_cvssp(cvssp_dataset, tmp_path / "rod", spectra="rod")
    assert rod.axis.same_as(cvssp_map.axis)
    np.testing.assert_allclose(rod.spectra, cvssp_map.spectra, rtol=1e-6, atol=1e-6)
    d256 = import_cvssp(cvssp_dataset, tmp_path / "d256", spectra="default256")
    assert d256.spectra.shape == (8, 256)
    np.testing.assert_allclose(d256.spectra.sum(axis=1), 7.0, rtol=0.01)


def test_accelerated_ray_casting_is_exact_on_the_real_map(cvssp_map):
    rng = np.random.default_rng(1)
    free = cvssp_map.free_cells()
    start = cvssp_map.cell_to_world(free[rng.integers(0, len(free), 20000)])
    start += rng.uniform(-0.02, 0.02, start.shape)
    angles = rng.uniform(-np.pi, np.pi, len(start))
    fast = cvssp_map.cast_rays(start, angles, 12.0)
    plain = cvssp_map.cast_rays(start, angles, 12.0, accelerate=False)
    np.testing.assert_array_equal(fast.range, plain.range)
    np.testing.assert_array_equal(fast.cell, plain.cell)
    assert np.isfinite(fast.range).mean() > 0.5


def test_bad_source(tmp_path, cvssp_dataset):
    with pytest.raises(MapError, match="dataset folder not found"):
        import_cvssp(tmp_path / "absent", tmp_path / "out")
    with pytest.raises(ValueError, match="spectra: expected one of"):
        import_cvssp(cvssp_dataset, tmp_path / "out", spectra="csv")
    with pytest.raises(MapError, match=r"BA00_6.yaml: cannot read"):
        import_cvssp(tmp_path, tmp_path / "out")


def test_raw_rod_spectra_are_written_beside_the_library(cvssp_map, cvssp_dataset):
    from raspectloc_common.cvssp import ROD_IDS
    from raspectloc_common.raw_spectra import read_raw_spectra

    raw = read_raw_spectra(cvssp_map.source)
    names = ["wall", "door", "window", "painted wood", "metal", "plastic", "spec_6", "spec_7"]
    assert list(raw) == names
    for name, rid in zip(names, ROD_IDS, strict=True):
        src = np.loadtxt(cvssp_dataset / "spectra" / "rod" / f"{rid}.txt")
        np.testing.assert_array_equal(raw[name].wavenumbers, src[:, 0])
        np.testing.assert_array_equal(raw[name].intensity, src[:, 1])
        assert rid in raw[name].source
