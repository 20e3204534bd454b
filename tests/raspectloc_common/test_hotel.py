"""The generated hotel map: geometry self-similar, rooms told apart by materials only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from raspectloc_common import hotel
from raspectloc_common.material_map import MaterialMap
from raspectloc_common.spectra import SpectralAxis

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def floor():
    return hotel.make_hotel(seed=0)


def _room_boxes():
    """(rows, cols) slices of the 16 rooms, south rows from the corridor wall outwards."""
    boxes = []
    for north in (False, True):
        for i in range(8):
            x = hotel.ROOMS_X0 + i * hotel.ROOM_W
            c0, c1 = hotel.CORRIDOR
            rows = slice(c1, c1 + hotel.ROOM_D) if north else slice(c0 - hotel.ROOM_D, c0)
            boxes.append((rows, slice(x, x + hotel.ROOM_W), north))
    return boxes


def test_size(floor):
    assert (floor.width, floor.height, floor.resolution) == (800, 300, 0.05)
    assert floor.spectra.shape == (8, 512) and floor.axis.min == 150 and floor.axis.max == 1700


def test_rooms_are_geometrically_identical_but_materially_distinct(floor):
    shapes, patterns, corridor_views = [], set(), set()
    for rows, cols, north in _room_boxes():
        occ = floor.occupied[rows, cols]
        lid = floor.legend_id[rows, cols]
        if not north:  # flip so that index 0 is the corridor wall (v = 0) in both rows
            occ, lid = occ[::-1], lid[::-1]
        shapes.append(occ)
        patterns.add(lid.tobytes())
        # From the corridor a robot sees the wall panel and, through the doorway, the door leaf.
        leaf_u, _, leaf_v, _ = hotel.SHAPES["leaf"]
        corridor_views.add((int(lid[0, hotel.PANEL[0]]), int(lid[leaf_v, leaf_u])))
    for s in shapes[1:]:
        np.testing.assert_array_equal(s, shapes[0])
    assert len(shapes) >= 8
    assert len(patterns) == 16 and len(corridor_views) == 16  # seen from the corridor too


def test_materials_and_connectivity(floor):
    with_spectrum = {m.name for m in floor.materials if m.spectrum is not None}
    counts = dict(zip((m.name for m in floor.materials), floor.cell_counts(), strict=True))
    assert len(with_spectrum) >= 6 and all(counts[n] > 0 for n in with_spectrum)
    from scipy.ndimage import label

    labels, _ = label(floor.free)
    corridor = labels[150, 400]
    for rows, cols, _ in _room_boxes():
        centre = labels[(rows.start + rows.stop) // 2, cols.start + 20]
        assert centre == corridor  # every room reachable through its doorway


def test_deterministic_and_seeded(floor):
    again = hotel.make_hotel(seed=0)
    np.testing.assert_array_equal(again.legend_id, floor.legend_id)
    np.testing.assert_array_equal(again.spectra, floor.spectra)
    other = hotel.make_hotel(seed=1)
    assert not np.array_equal(other.legend_id, floor.legend_id)
    np.testing.assert_array_equal(other.occupied, floor.occupied)  # same geometry


def test_spectra_follow_the_peak_table():
    axis = SpectralAxis.linear(*hotel.AXIS)
    names, spectra = hotel.synthesise_spectra(axis)
    assert names == list(hotel.PEAKS)
    for name, s in zip(names, spectra, strict=True):
        # Per-point loop of the documented formula: 50/50 Lorentzian/Gaussian, max 1000 + 2 %.
        ref = []
        for nu in axis.wavenumbers:
            v = 0.0
            for pos, fwhm, height in hotel.PEAKS[name]:
                x = (nu - pos) / (fwhm / 2)
                v += height * (0.5 / (1 + x * x) + 0.5 * np.exp(-np.log(2) * x * x))
            ref.append(v)
        ref = np.array(ref)
        np.testing.assert_allclose(s, 1000 * (ref / ref.max() + 0.02), rtol=1e-12)
        strongest = max(hotel.PEAKS[name], key=lambda p: p[2])
        if strongest[1] < 50:  # a broad band's maximum may shift under its neighbours
            assert (
                abs(axis.wavenumbers[np.argmax(s)] - strongest[0]) <= axis.wavenumbers[1] - axis.min
            )
    unit = spectra / np.linalg.norm(spectra, axis=1, keepdims=True)
    cos = unit @ unit.T
    assert np.all(cos[~np.eye(len(names), dtype=bool)] < 0.95)


def test_committed_map_matches_the_generator(floor):
    folder = REPO / "maps" / "hotel"
    assert (folder / "map.yaml").is_file(), (
        "maps/hotel missing: run raspectloc map make-hotel maps/hotel"
    )
    committed = MaterialMap.load(folder)
    np.testing.assert_array_equal(committed.legend_id, floor.legend_id)
    np.testing.assert_allclose(committed.spectra, floor.spectra, rtol=1e-11)
    assert committed.materials == floor.materials


def test_place_names():
    from raspectloc_common.hotel import place_name

    assert place_name(20.0, 7.5) == "corridor"
    assert place_name(1.0, 3.0) == "lobby"
    assert place_name(2.1, 3.0) == "S0" and place_name(30.0, 5.0) == "S6"
    assert place_name(37.9, 12.0) == "N7" and place_name(39.0, 12.0) == "east end"
