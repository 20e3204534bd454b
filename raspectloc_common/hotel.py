"""The embedded default map: a synthetic hotel floor whose rooms differ only by material.

Layout (40 m x 15 m, 0.05 m cells, 800 x 300; x east, y north, origin at the south-west
corner)::

    y=15 +--------------------------------------------------------------+  concrete shell
         | N0 | N1 | N2 | N3 | N4 | N5 | N6 | N7 |  (rooms, mirrored)    |  glass windows
    y=8.5+-d--p-d--p- ... corridor walls, doors (d), wall panels (p) ---+
    lobby|  corridor, 2 m wide, y 6.5..8.5                              |  steel fire door
    y=6.5+-d--p-d--p- ... ---------------------------------------------+
         | S0 | S1 | S2 | S3 | S4 | S5 | S6 | S7 |                       |
    y=0  +--------------------------------------------------------------+
         x=0  2                                   38                   40

Sixteen rooms (eight each side of the corridor, 4.5 m wide, 6.3 m deep; the north row mirrors
the south row) with exactly the same geometry in cells: a 1 m doorway with its door leaf open
90 degrees into the room, a 1.5 m wall panel on the corridor wall beside it, a bed, a desk and
a wardrobe at the same places, a window in the exterior wall. Range alone therefore cannot
tell the rooms apart. Materials can: each room has its own (door, panel) pair from
{wood, PVC, polyethylene, polystyrene} x {plaster, concrete, glass, polystyrene}, all sixteen
pairs used once (the order drawn from the seed), so a robot in the corridor sees which room it
passes; bed, desk and wardrobe materials are drawn per room from the seed as well.
Other walls: corridor walls rutile-TiO2 paint, partitions gypsum plaster, shell concrete, a
glass lobby front at the west end and a steel fire door (no Raman spectrum) at the east end.

Spectra: sums of pseudo-Voigt bands (50 % Lorentzian) at published Raman peak positions and
widths (``PEAKS``, sources cited there) on 150-1700 cm^-1, 512 points, peak height 1000
counts, plus a 2 % flat floor so every bin is positive. Deterministic (no seed dependence).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.spectra import SpectralAxis

RESOLUTION = 0.05  # [m]
WIDTH, HEIGHT = 800, 300  # cells: 40 m x 15 m
AXIS = (150.0, 1700.0, 512)  # [cm^-1]

# Raman bands (position [cm^-1], FWHM [cm^-1], relative height). Sources:
# rutile TiO2: Porto, Fleury & Damen, Phys. Rev. 154, 522 (1967); 235 multi-phonon band,
#   Balachandran & Eror, J. Solid State Chem. 42, 276 (1982).
# gypsum CaSO4.2H2O: Buzgar, Buzatu & Sanislav, An. St. Univ. Al. I. Cuza Iasi, Geologie 55,
#   5 (2009); Berenblut, Dawson & Wilkinson, Spectrochim. Acta A 27, 1849 (1971).
# calcite (concrete aggregate/carbonated paste): Gunasekaran, Anbalagan & Pandi,
#   J. Raman Spectrosc. 37, 892 (2006).
# cellulose/wood: Wiley & Atalla, Carbohydr. Res. 160, 113 (1987); lignin 1600 band:
#   Agarwal & Ralph, Appl. Spectrosc. 51, 1648 (1997).
# polyethylene: Strobl & Hagedorn, J. Polym. Sci. Polym. Phys. 16, 1181 (1978).
# PVC (C-Cl stretches 637/695, CH2 1430): Koenig & Druesedow, J. Polym. Sci. A-2 7, 1075
#   (1969); values as commonly tabulated for PVC.
# polystyrene: ASTM E1840-96, Standard Guide for Raman Shift Standards (620.9, 1001.4, 1031.8,
#   1155.3, 1450.5, 1583.1, 1602.3).
# silica glass: Galeener, Phys. Rev. B 19, 4292 (1979) (R band ~440, D1 490, D2 606, 800, 1060).
PEAKS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "paint_rutile": ((143, 10, 0.35), (235, 60, 0.3), (447, 40, 0.9), (612, 45, 1.0), (826, 40, 0.05)),
    "plaster_gypsum": ((415, 12, 0.2), (493, 10, 0.15), (618, 10, 0.1), (670, 10, 0.08),
                       (1008, 7, 1.0), (1135, 10, 0.12)),
    "concrete_calcite": ((156, 10, 0.25), (282, 12, 0.35), (712, 6, 0.12), (1086, 4, 1.0), (1436, 12, 0.04)),
    "wood_cellulose": ((380, 15, 0.35), (1095, 15, 0.9), (1120, 12, 0.8), (1378, 15, 0.35),
                       (1600, 25, 1.0)),
    "pvc": ((637, 15, 1.0), (695, 15, 0.85), (1100, 30, 0.2), (1336, 20, 0.3), (1430, 20, 0.5)),
    "polyethylene": ((1063, 9, 0.55), (1130, 8, 0.55), (1296, 8, 0.7), (1416, 10, 0.3),
                     (1440, 14, 1.0), (1460, 10, 0.35)),
    "polystyrene": ((620.9, 7, 0.35), (1001.4, 4, 1.0), (1031.8, 6, 0.3), (1155.3, 8, 0.1),
                    (1450.5, 12, 0.1), (1583.1, 8, 0.12), (1602.3, 8, 0.3)),
    "glass_silica": ((440, 150, 1.0), (490, 20, 0.3), (606, 20, 0.2), (800, 60, 0.35), (1060, 60, 0.15)),
}  # fmt: skip

# (legend name, colour, spectrum name or None)
LEGEND: tuple[tuple[str, tuple[int, int, int], str | None], ...] = (
    ("painted wall", (240, 60, 60), "paint_rutile"),
    ("plaster", (60, 60, 60), "plaster_gypsum"),
    ("concrete", (0, 0, 0), "concrete_calcite"),
    ("wood", (150, 90, 30), "wood_cellulose"),
    ("pvc", (40, 160, 40), "pvc"),
    ("polyethylene", (40, 80, 220), "polyethylene"),
    ("polystyrene", (230, 200, 40), "polystyrene"),
    ("glass", (80, 220, 230), "glass_silica"),
    ("steel", (150, 0, 200), None),
)
DOORS = ("wood", "pvc", "polyethylene", "polystyrene")
PANELS = ("plaster", "concrete", "glass", "polystyrene")
FURNITURE = ("wood", "pvc", "polyethylene", "polystyrene")

# Room geometry in cells, room-local (u along the corridor, v away from it, from the corridor
# wall's corridor-side face). Rectangles are (u0, u1, v0, v1), half-open.
ROOM_W, ROOM_D = 90, 130  # 4.5 m wide; the corridor wall face to the shell's outer face
CORRIDOR = (130, 170)  # rows of the corridor floor, y 6.5..8.5
ROOMS_X0 = 40  # first room at x = 2 m
WALL, PART, SHELL = 4, 3, 6  # corridor wall, partition, shell thickness [cells]
DOORWAY, PANEL = (10, 30), (40, 70)
SHAPES = {
    "leaf": (10, 12, WALL, WALL + 18),
    "bed": (45, 77, 70, 110),
    "desk": (PART, PART + 12, 40, 68),
    "wardrobe": (72, ROOM_W - PART, WALL + 2, WALL + 14),
    "window": (30, 65, ROOM_D - SHELL, ROOM_D),
}


def synthesise_spectra(axis: SpectralAxis) -> tuple[list[str], np.ndarray]:
    """Spectra (M, n) of every entry of ``PEAKS`` on ``axis`` [counts] and their names."""
    nu = axis.wavenumbers[None, :]
    rows = []
    for peaks in PEAKS.values():
        pos, fwhm, height = (np.array(v, dtype=float)[:, None] for v in zip(*peaks, strict=True))
        x = (nu - pos) / (fwhm / 2)
        lorentz = 1.0 / (1.0 + x**2)
        gauss = np.exp(-np.log(2.0) * x**2)
        s = (height * (0.5 * lorentz + 0.5 * gauss)).sum(axis=0)
        rows.append(1000.0 * (s / s.max() + 0.02))
    return list(PEAKS), np.vstack(rows)


def _room_codes(rng: np.random.Generator) -> list[dict[str, str]]:
    pairs = [(d, p) for d in DOORS for p in PANELS]
    order = rng.permutation(len(pairs))
    codes = []
    for k in order:
        door, panel = pairs[k]
        bed, desk, wardrobe = (FURNITURE[i] for i in rng.integers(0, len(FURNITURE), 3))
        codes.append({"door": door, "panel": panel, "bed": bed, "desk": desk,
                      "wardrobe": wardrobe, "window": "glass"})  # fmt: skip
    return codes


def _paint(grid: np.ndarray, x0: int, x1: int, y0: int, y1: int, value: int) -> None:
    grid[y0:y1, x0:x1] = value


def _draw_room(grid, ids, i: int, north: bool, code: dict[str, str]) -> None:
    """Room ``i`` of a row; ``north`` mirrors v so both rows have the same geometry."""
    x = ROOMS_X0 + i * ROOM_W

    def rect(u0, u1, v0, v1, name):
        if north:
            y0, y1 = CORRIDOR[1] + v0, CORRIDOR[1] + v1
        else:
            y0, y1 = CORRIDOR[0] - v1, CORRIDOR[0] - v0
        _paint(grid, x + u0, x + u1, y0, y1, ids[name])

    rect(0, ROOM_W, 0, WALL, "painted wall")
    rect(*DOORWAY, 0, WALL, "free")
    rect(*PANEL, 0, WALL, code["panel"])
    rect(0, PART, 0, ROOM_D, "plaster")
    rect(ROOM_W - PART, ROOM_W, 0, ROOM_D, "plaster")
    for name, box in SHAPES.items():
        rect(*box, code["door" if name == "leaf" else name])


def _draw_floor(codes: list[dict[str, str]], ids: dict[str, int]) -> np.ndarray:
    grid = np.full((HEIGHT, WIDTH), -1, dtype=np.int32)
    _paint(grid, 0, WIDTH, 0, SHELL, ids["concrete"])
    _paint(grid, 0, WIDTH, HEIGHT - SHELL, HEIGHT, ids["concrete"])
    _paint(grid, 0, SHELL, 0, HEIGHT, ids["concrete"])
    _paint(grid, WIDTH - SHELL, WIDTH, 0, HEIGHT, ids["concrete"])
    _paint(grid, 0, SHELL, CORRIDOR[0] - 20, CORRIDOR[1] + 20, ids["glass"])  # lobby front
    _paint(grid, WIDTH - SHELL, WIDTH, CORRIDOR[0], CORRIDOR[1], ids["steel"])  # fire door
    for row, north in ((0, False), (1, True)):
        for i in range(8):
            _draw_room(grid, ids, i, north, codes[row * 8 + i])
    # Lobby (west) and service end (east) close off the room rows.
    for x0 in (ROOMS_X0 - PART, ROOMS_X0 + 8 * ROOM_W):
        _paint(grid, x0, x0 + PART, 0, CORRIDOR[0], ids["plaster"])
        _paint(grid, x0, x0 + PART, CORRIDOR[1], HEIGHT, ids["plaster"])
    return grid


def room_codes(seed: int = 0) -> list[dict[str, str]]:
    """Material of each part of each room: south rooms 0..7 (west to east), then north 0..7."""
    return _room_codes(np.random.default_rng(seed))


def make_hotel(out: str | Path | None = None, seed: int = 0) -> MaterialMap:
    """Build the hotel map (deterministic given ``seed``); save it to ``out`` if given."""
    axis = SpectralAxis.linear(*AXIS)
    names, spectra = synthesise_spectra(axis)
    materials = [Material(n, c, None if s is None else names.index(s)) for n, c, s in LEGEND]
    ids = {m.name: i for i, m in enumerate(materials)}
    ids["free"] = -1
    grid = _draw_floor(room_codes(seed), ids)
    m = MaterialMap(RESOLUTION, (0.0, 0.0, 0.0), grid, materials, spectra, names, axis)
    if out is not None:
        m.save(Path(out))
        m = MaterialMap.load(out)
    return m


def place_name(x: float, y: float) -> str:
    """Which part of the hotel the world point (x, y) [m] lies in: "corridor", "lobby" (west
    of the rooms), "east end", or a room "S0".."S7" (south of the corridor) / "N0".."N7"."""
    col, row = x / RESOLUTION, y / RESOLUTION
    i = int((col - ROOMS_X0) // ROOM_W)
    if CORRIDOR[0] <= row < CORRIDOR[1]:
        return "corridor"
    if i < 0:
        return "lobby"
    if i >= 8:
        return "east end"
    return f"{'S' if row < CORRIDOR[0] else 'N'}{i}"
