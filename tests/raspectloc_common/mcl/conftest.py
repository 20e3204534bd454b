"""A small room whose four walls are four different materials, so pose follows from materials."""

from __future__ import annotations

import numpy as np
import pytest

from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.spectra import SpectralAxis

AXIS = SpectralAxis.linear(100.0, 1300.0, 128)


def _peak(centre: float, width: float = 20.0) -> np.ndarray:
    x = AXIS.wavenumbers
    return np.exp(-0.5 * ((x - centre) / width) ** 2) + 0.2 * np.exp(
        -0.5 * ((x - centre - 300) / width) ** 2
    )


def four_wall_room() -> MaterialMap:
    """8 m x 6 m inside (0.1 m cells), walls: south A, east B, north C, west D; a plain pillar.

    Grid 82 x 62 cells, origin (-0.1, -0.1): the free interior spans x in [0, 8), y in [0, 6).
    The pillar (no spectrum) occupies x in [5.0, 5.3), y in [2.0, 2.3).
    """
    h, w = 62, 82
    lid = np.full((h, w), -1, dtype=np.int32)
    lid[0, :] = 0
    lid[:, -1] = 1
    lid[-1, :] = 2
    lid[:, 0] = 3
    lid[21:24, 51:54] = 4
    materials = [
        Material("A", (255, 0, 0), 0),
        Material("B", (0, 255, 0), 1),
        Material("C", (0, 0, 255), 2),
        Material("D", (255, 255, 0), 3),
        Material("pillar", (0, 0, 0), None),
    ]
    spectra = np.stack([_peak(c) for c in (300.0, 500.0, 700.0, 900.0)]) * 1000.0
    return MaterialMap(0.1, (-0.1, -0.1, 0.0), lid, materials, spectra, ["A", "B", "C", "D"], AXIS)


@pytest.fixture(scope="module")
def room() -> MaterialMap:
    return four_wall_room()
