"""Tiny hand-made maps and trajectories for the simulator tests."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.spectra import SpectralAxis
from raspectloc_common.trajectory import Trajectory

AXIS = SpectralAxis.linear(100.0, 1300.0, 200)


def peaks(*centres_heights: tuple[float, float], width: float = 15.0) -> np.ndarray:
    x = AXIS.wavenumbers
    return sum(h * np.exp(-0.5 * ((x - c) / width) ** 2) for c, h in centres_heights)


def tiny_map() -> MaterialMap:
    """40 x 40 cells of 0.1 m, origin (0, 0).

    - material A (spectrum 0): wall column 30, x in [3.0, 3.1), every row;
    - material B (spectrum 1): row 2, y in [0.2, 0.3), cols 5..25;
    - plain (no spectrum): row 35, y in [3.5, 3.6), cols 0..25.
    West (x < 0) is open: a ray that way leaves the grid.
    """
    lid = np.full((40, 40), -1, dtype=np.int32)
    lid[:, 30] = 0
    lid[2, 5:26] = 1
    lid[35, 0:26] = 2
    materials = [
        Material("A", (255, 0, 0), 0),
        Material("B", (0, 0, 255), 1),
        Material("plain", (0, 0, 0), None),
    ]
    spectra = np.stack([peaks((500, 1.0), (800, 0.4)), 3.0 * peaks((300, 0.5), (1000, 1.0))])
    return MaterialMap(0.1, (0.0, 0.0, 0.0), lid, materials, spectra, ["A", "B"], AXIS)


def room_map(size: int = 100) -> MaterialMap:
    """size x size cells of 0.1 m with a material-A wall all round; the rest free."""
    lid = np.full((size, size), -1, dtype=np.int32)
    lid[0, :] = lid[-1, :] = lid[:, 0] = lid[:, -1] = 0
    materials = [Material("A", (255, 0, 0), 0)]
    return MaterialMap(
        0.1, (0.0, 0.0, 0.0), lid, materials, peaks((500, 1.0))[None, :], ["A"], AXIS
    )


def line_truth(rate_hz: float = 30.0, duration: float = 10.0) -> Trajectory:
    """Straight drive along y = 1.05 from x = 0.5 at 0.2 m/s, heading east (fits tiny_map)."""
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate_hz)
    return Trajectory(t, np.column_stack([0.5 + 0.2 * t, np.full_like(t, 1.05), np.zeros_like(t)]))


@pytest.fixture
def small_map() -> MaterialMap:
    return tiny_map()


@pytest.fixture
def room() -> MaterialMap:
    return room_map()
