"""Ray casting: against a brute-force reference (fine sampling), exact cases, acceleration."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from raspectloc_common.raycast import cast_grid, chebyshev_clearance

RES = 0.25  # binary fractions: cell boundaries are exact floats
ORIGIN = (-1.0, 0.5)


def _random_map(seed: int, shape=(24, 32), fill=0.08) -> np.ndarray:
    return np.random.default_rng(seed).random(shape) < fill


def _snap(d: float) -> float:
    """The documented rule: direction components below 1e-12 are exactly 0."""
    return 0.0 if abs(d) < 1e-12 else d


def _chord(x0, y0, c, s, col, row):
    """Parameter interval of the ray inside the closed box of cell (col, row), world units."""
    lo, hi = -np.inf, np.inf
    for p0, d, k, orig in ((x0, c, col, ORIGIN[0]), (y0, s, row, ORIGIN[1])):
        a, b = orig + k * RES, orig + (k + 1) * RES
        if d == 0:
            if not a <= p0 <= b:
                return np.inf, -np.inf
            continue
        t1, t2 = (a - p0) / d, (b - p0) / d
        lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
    return lo, hi


def _reference(occ, x0, y0, angle, max_range, h):
    """First sampled point (step h) that falls in an occupied cell: its t, or inf."""
    t = np.linspace(0.0, max_range, int(np.ceil(max_range / h)) + 1)
    c, s = _snap(np.cos(angle)), _snap(np.sin(angle))
    col = np.floor((x0 + t * c - ORIGIN[0]) / RES).astype(int)
    row = np.floor((y0 + t * s - ORIGIN[1]) / RES).astype(int)
    inside = (col >= 0) & (col < occ.shape[1]) & (row >= 0) & (row < occ.shape[0])
    hit = np.zeros(t.size, bool)
    hit[inside] = occ[row[inside], col[inside]]
    k = np.flatnonzero(hit)
    return (t[k[0]], col[k[0]], row[k[0]]) if k.size else (np.inf, -1, -1)


def _rays(seed: int, occ: np.ndarray, n: int):
    rng = np.random.default_rng(seed)
    h, w = occ.shape
    lo = np.array(ORIGIN) - 1.0
    hi = np.array(ORIGIN) + RES * np.array([w, h]) + 1.0
    xy = rng.uniform(lo, hi, (n, 2))
    # A third of the origins exactly on cell boundaries (corners, edges).
    k = n // 3
    xy[:k] = np.array(ORIGIN) + RES * rng.integers(0, max(w, h), (k, 2))
    xy[k : 2 * k, 0] = ORIGIN[0] + RES * rng.integers(0, w, k)
    special = np.pi / 4 * np.arange(-4, 4)  # grid lines and diagonals
    ang = rng.uniform(-np.pi, np.pi, n)
    ang[::2] = special[rng.integers(0, special.size, ang[::2].size)]
    return xy, ang


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_fine_sampling(seed):
    occ = _random_map(seed)
    xy, ang = _rays(seed, occ, 150)
    max_range = 6.0
    h = RES / 2000
    ranges, cells = cast_grid(occ, RES, ORIGIN, xy, ang, max_range)
    for i in range(len(ang)):
        c, s = _snap(np.cos(ang[i])), _snap(np.sin(ang[i]))
        t_ref, _, _ = _reference(occ, xy[i, 0], xy[i, 1], ang[i], max_range, h)
        if not np.isfinite(ranges[i]):
            assert not np.isfinite(t_ref), f"ray {i}: reference hit at {t_ref}, caster none"
            assert tuple(cells[i]) == (-1, -1)
            continue
        col, row = cells[i]
        assert occ[row, col], f"ray {i}: hit cell {cells[i]} is free"
        lo, hi = _chord(xy[i, 0], xy[i, 1], c, s, col, row)
        assert lo - 1e-9 <= ranges[i] <= hi + 1e-9, f"ray {i}: range {ranges[i]} not on cell"
        assert ranges[i] == pytest.approx(max(lo, 0.0), abs=1e-9)
        assert ranges[i] <= t_ref + 1e-9, f"ray {i}: caster {ranges[i]} after reference {t_ref}"
        if ranges[i] < t_ref - h - 1e-9:
            # Only a corner clip shorter than the sampling step may escape the reference.
            assert min(hi, max_range) - ranges[i] < h, f"ray {i}: missed reference hit"


def test_exact_cases():
    occ = np.zeros((10, 20), bool)
    occ[:, 15] = True  # a wall column at x in [ORIGIN.x + 15*RES, +16*RES)
    occ[4, 3] = True
    wall_x = ORIGIN[0] + 15 * RES
    y = ORIGIN[1] + 2.3 * RES
    org = np.array([[ORIGIN[0] + 5 * RES, y], [ORIGIN[0] + 3.5 * RES, ORIGIN[1] + 4.5 * RES],
                    [ORIGIN[0] + 5 * RES, y], [ORIGIN[0] - 3.0, y], [ORIGIN[0] + 5 * RES, y]])  # fmt: skip
    ang = np.array([0.0, 1.0, np.pi / 2, 0.0, 0.0])
    r, cells = cast_grid(occ, RES, ORIGIN, org, ang, 100.0)
    assert r[0] == pytest.approx(wall_x - org[0, 0], abs=1e-12) and tuple(cells[0]) == (15, 2)
    assert r[1] == 0.0 and tuple(cells[1]) == (3, 4)  # origin inside an occupied cell
    assert np.isinf(r[2]) and tuple(cells[2]) == (-1, -1)  # leaves the map
    assert r[3] == pytest.approx(wall_x - org[3, 0], abs=1e-12)  # origin outside, enters
    d = wall_x - org[0, 0]
    r_cut, _ = cast_grid(occ, RES, ORIGIN, org[:1], ang[:1], d - 1e-9)
    r_at, _ = cast_grid(occ, RES, ORIGIN, org[:1], ang[:1], d)
    assert np.isinf(r_cut[0]) and r_at[0] == pytest.approx(d)


def test_corner_steps_both_axes():
    # From corner (2, 2) heading into the third quadrant the ray is in cell (1, 1) for every
    # t > 0; it never touches the side cells (1, 2) and (2, 1), which a DDA that steps one
    # axis at a tie would report as a hit at range 0.
    occ = np.zeros((4, 4), bool)
    occ[2, 1] = occ[1, 2] = True  # [row, col]: cells (1, 2) and (2, 1)
    occ[0, :] = occ[:, 0] = True  # every cell the ray can enter after leaving (1, 1)
    for angle in (-2.0, -2.5, -3 * np.pi / 4):
        r, cells = cast_grid(occ, 1.0, (0.0, 0.0), np.array([[2.0, 2.0]]), np.array([angle]), 9.0)
        assert tuple(cells[0]) in {(0, 1), (1, 0), (0, 0)}, angle
        c, s = np.cos(angle), np.sin(angle)
        assert r[0] == pytest.approx(min(1.0 / -c, 1.0 / -s))
    # Heading into the first quadrant from the same corner the ray starts in cell (2, 2).
    occ2 = np.zeros((4, 4), bool)
    occ2[2, 2] = True
    r, cells = cast_grid(occ2, 1.0, (0.0, 0.0), np.array([[2.0, 2.0]]), np.array([0.7]), 9.0)
    assert r[0] == 0.0 and tuple(cells[0]) == (2, 2)


@pytest.mark.parametrize("seed", [3, 4])
def test_acceleration_gives_identical_results(seed):
    occ = _random_map(seed, shape=(60, 80), fill=0.01)
    xy, ang = _rays(seed, occ, 4000)
    plain = cast_grid(occ, RES, ORIGIN, xy, ang, 15.0)
    edt = pytest.importorskip("scipy.ndimage").distance_transform_edt(~occ)
    for clearance in (chebyshev_clearance(occ), edt):
        fast = cast_grid(occ, RES, ORIGIN, xy, ang, 15.0, clearance=clearance)
        np.testing.assert_array_equal(fast[0], plain[0])
        np.testing.assert_array_equal(fast[1], plain[1])


def test_chebyshev_clearance_is_the_chessboard_distance():
    occ = _random_map(5, shape=(12, 15), fill=0.05)
    got = chebyshev_clearance(occ, cap=6)
    rows, cols = np.nonzero(occ)
    for r in range(occ.shape[0]):
        for c in range(occ.shape[1]):
            d = np.min(np.maximum(np.abs(rows - r), np.abs(cols - c)))
            assert got[r, c] == min(d, 6)
    assert np.all(chebyshev_clearance(np.zeros((3, 3), bool), cap=4) == 4)


def test_inputs_untouched_and_validated():
    occ = _random_map(6)
    xy, ang = _rays(6, occ, 20)
    occ0, xy0, ang0 = occ.copy(), xy.copy(), ang.copy()
    cast_grid(occ, RES, ORIGIN, xy, ang, 5.0, clearance=chebyshev_clearance(occ))
    assert np.array_equal(occ, occ0) and np.array_equal(xy, xy0) and np.array_equal(ang, ang0)
    r, c = cast_grid(occ, RES, ORIGIN, np.zeros((0, 2)), np.zeros(0), 5.0)
    assert r.shape == (0,) and c.shape == (0, 2)
    with pytest.raises(ValueError, match="angles"):
        cast_grid(occ, RES, ORIGIN, xy, ang[:-1], 5.0)
    with pytest.raises(ValueError, match="origins"):
        cast_grid(occ, RES, ORIGIN, xy[:, :1], ang, 5.0)
    with pytest.raises(ValueError, match="NaN"):
        cast_grid(occ, RES, ORIGIN, np.full((1, 2), np.nan), np.zeros(1), 5.0)
    with pytest.raises(ValueError, match="max_range"):
        cast_grid(occ, RES, ORIGIN, xy, ang, -1.0)
    with pytest.raises(ValueError, match="resolution"):
        cast_grid(occ, 0.0, ORIGIN, xy, ang, 5.0)
    with pytest.raises(ValueError, match="occupied"):
        cast_grid(occ.astype(int), RES, ORIGIN, xy, ang, 5.0)


def test_imports_neither_scipy_nor_numba():
    code = (
        "import sys, numpy as np\n"
        "import raspectloc_common.raycast, raspectloc_common.material_map\n"
        "bad = [m for m in ('scipy', 'numba') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_material_map_casts_without_scipy():
    # The probe board has numpy only: cast_rays falls back to the chessboard clearance.
    code = (
        "import sys\n"
        "sys.modules['scipy'] = None\n"
        "import numpy as np\n"
        "from raspectloc_common.material_map import Material, MaterialMap\n"
        "from raspectloc_common.spectra import SpectralAxis\n"
        "lid = np.full((40, 40), -1); lid[:, 30] = 0\n"
        "m = MaterialMap(0.1, (0, 0, 0), lid, [Material('w', (0, 0, 0), 0)], np.ones((1, 3)),\n"
        "                ['a'], SpectralAxis.linear(1, 3, 3))\n"
        "h = m.cast_rays(np.array([[0.55, 0.55]]), np.array([0.0]), 10.0)\n"
        "assert abs(h.range[0] - 2.45) < 1e-9 and h.material[0] == 0, h\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
