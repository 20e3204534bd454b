"""A tiny hand-made map for the world tests.

42 x 32 cells at 0.1 m, one free cell around the outside. A room with 2-cell-thick walls
(rows/cols 1-2 and 29-30 / 39-40), an inner wall at cols 19-20 with a 0.8 m door (rows 12-19),
a wood box (cols 6-9, rows 6-9) and a 0.6 m door-material desk (cols 28-33, rows 20-25).
Materials: wall, door, wood (with spectra), glass (no spectrum, unused).
"""

from __future__ import annotations

import numpy as np

from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.spectra import SpectralAxis

WALL, DOOR, WOOD, GLASS = 0, 1, 2, 3
RES = 0.1


def tiny_legend() -> np.ndarray:
    lid = np.full((32, 42), -1, dtype=np.int32)
    lid[1:3, 1:41] = WALL
    lid[29:31, 1:41] = WALL
    lid[1:31, 1:3] = WALL
    lid[1:31, 39:41] = WALL
    lid[3:29, 19:21] = WALL
    lid[12:20, 19:21] = DOOR
    lid[6:10, 6:10] = WOOD
    lid[20:26, 28:34] = DOOR
    return lid


def tiny_map(lid: np.ndarray | None = None, resolution: float = RES) -> MaterialMap:
    axis = SpectralAxis.linear(200.0, 1800.0, 64)
    x = axis.wavenumbers
    spectra = np.stack([np.exp(-0.5 * ((x - c) / 15.0) ** 2) for c in (400.0, 900.0, 1400.0)])
    materials = [
        Material("wall", (0, 0, 0), 0),
        Material("door", (0, 0, 255), 1),
        Material("wood", (150, 90, 30), 2),
        Material("glass", (80, 220, 230), None),
    ]
    return MaterialMap(
        resolution, (0.0, 0.0, 0.0), tiny_legend() if lid is None else lid, materials, spectra,
        ["wall_s", "door_s", "wood_s"], axis,
    )  # fmt: skip
