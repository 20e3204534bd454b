"""map_learn: labels recovered from simulated readings, unobserved cells unknown, new materials."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from raspectloc_common import map_learn as ml
from raspectloc_common.errors import MapError
from raspectloc_common.material_map import Material, MaterialMap
from raspectloc_common.occupancy import render_picture
from raspectloc_common.trajectory import Trajectory

from . import _learn_world as lw


def _scans(sc):
    return (ml.ScanReadings(r.stamps, r.bearings, r.ranges, r.spectra, r.has_spectrum, r.axis)
            for r in sc.scans())  # fmt: skip


@pytest.fixture(scope="module")
def learned():
    world = lw.world_map()
    sc = lw.scenario(world)
    params = ml.LearnParams()
    counts = Counter()
    placed = ml.place_readings(_scans(sc), sc.truth, params, counts)
    result = ml.learn_map(lw.occupancy_map(world), ml.library_of(lw.library_map()), placed, params)
    return world, result, counts


def _names(m: MaterialMap) -> np.ndarray:
    names = np.array([mat.name for mat in m.materials] + ["-"])
    return names[m.legend_id]


def test_every_observed_label_is_recovered_and_steel_is_new(learned):
    world, result, counts = learned
    truth = _names(world)
    got = _names(result.map)
    hit = result.hits > 0
    assert hit.sum() > 100 and counts["readings"] == result.counts["placed"]
    expected = np.where(truth == "steel", "learned 1", truth)
    np.testing.assert_array_equal(got[hit], expected[hit])
    # every material of the observed walls is there, at its cells
    for name in ("brick", "wood", "glass", "learned 1"):
        assert np.any(hit & (got == name)), name
    # steel is in no library entry: a new material, its mean spectrum added to the library
    assert result.map.spectrum_names == ("brick", "wood", "glass", "learned 1")
    assert result.new_materials[0]["name"] == "learned 1"
    assert result.new_materials[0]["readings"] >= 20
    steel = result.map.spectra[3]
    assert abs(lw.AXIS.wavenumbers[np.argmax(steel)] - 750) < 20 or abs(
        lw.AXIS.wavenumbers[np.argmax(steel)] - 300) < 20 or abs(
        lw.AXIS.wavenumbers[np.argmax(steel)] - 1600) < 20  # fmt: skip


def test_unobserved_cells_stay_unknown(learned):
    world, result, _ = learned
    got = _names(result.map)
    right_room = np.zeros(world.occupied.shape, bool)
    right_room[:, 41:] = True
    assert np.all(got[right_room & world.occupied] == "unknown")
    assert np.all(np.isnan(result.confidence[right_room]))
    assert np.all(result.readings[right_room] == 0)
    # labelled cells are hit cells or within the footprint (0.1 m: one cell) of one
    from scipy.ndimage import binary_dilation

    near = binary_dilation(result.hits > 0, np.ones((3, 3), bool))
    assert np.all(near[result.labelled()])
    np.testing.assert_array_equal(result.map.occupied, world.occupied)


def test_confidence_and_readings_layers(learned):
    _, result, _ = learned
    lab = result.labelled()
    conf = result.confidence[lab]
    assert np.all((conf >= 0) & (conf <= 1)) and np.median(conf) > 0.75
    # the more agreeing readings behind a label, the surer it is
    hits = result.hits[lab]
    assert np.median(conf[hits >= 20]) > np.median(conf[(hits >= 1) & (hits <= 8)])
    assert np.all(result.readings[lab] >= 1)
    assert np.all(result.hits <= result.readings)
    assert sum(s["readings"] for s in result.segments) == result.counts["used"]


def test_write_and_read_layers(learned, tmp_path):
    _, result, _ = learned
    ml.write_learned(result, tmp_path / "out", {"poses": "test"})
    m = MaterialMap.load(tmp_path / "out")
    np.testing.assert_array_equal(_names(m), _names(result.map))
    layers = ml.read_learned_layers(tmp_path / "out", m)
    np.testing.assert_array_equal(layers["readings"], result.readings)
    np.testing.assert_allclose(layers["confidence"], result.confidence, rtol=1e-6)
    assert "segments" in (tmp_path / "out" / ml.LEARNED_YAML).read_text()


def test_render_shades_by_confidence(learned):
    _, result, _ = learned
    m = result.map
    conf = result.confidence.copy()
    r, c = np.argwhere(result.labelled())[0]
    conf[r, c] = 0.0
    plain = np.asarray(render_picture(m, legend=False))
    shaded = np.asarray(render_picture(m, legend=False, confidence=conf))
    assert plain.shape == shaded.shape
    row = m.height - 1 - r  # image rows top-down
    assert shaded[row, c].astype(int).sum() > plain[row, c].astype(int).sum()
    full = conf == 1.0
    np.testing.assert_array_equal(shaded[::-1][full], plain[::-1][full])
    np.testing.assert_array_equal(shaded[::-1][m.free], plain[::-1][m.free])
    legend = render_picture(m, confidence=conf)
    assert legend.width > render_picture(m, legend=False).width
    with pytest.raises(ValueError, match="confidence: expected shape"):
        render_picture(m, confidence=conf[:, :3])


def test_place_readings_drops_readings_outside_or_between_far_poses():
    poses = Trajectory([0.0, 1.0, 5.0, 6.0], np.zeros((4, 3)))
    scan = ml.ScanReadings(np.array([-1.0, 0.5, 0.5, 3.0, 5.5, 7.0]), np.zeros(6), np.full(6, np.nan),
                           np.ones((6, lw.AXIS.n)), np.ones(6, bool), lw.AXIS)  # fmt: skip
    counts = Counter()
    out = list(ml.place_readings([scan], poses, ml.LearnParams(max_pose_gap_s=2.0), counts))
    assert len(out) == 1 and out[0].poses.shape == (3, 3)
    assert counts == Counter(readings=6, outside_poses=2, pose_gap=1)


def test_a_map_without_occupied_cells_is_refused():
    free = MaterialMap(0.1, (0, 0, 0), np.full((5, 5), -1), [Material("unknown", (0, 0, 0), None)],
                       np.zeros((0, lw.AXIS.n)), [], lw.AXIS)  # fmt: skip
    with pytest.raises(MapError, match="no occupied cells: nothing to learn"):
        ml.WallEvidence(free, ml.library_of(lw.library_map()))


def test_no_usable_reading_says_why():
    world = lw.world_map()
    sc = lw.scenario(world, bearings=9)
    params = ml.LearnParams(max_range=0.05)  # the walls are out of reach
    placed = ml.place_readings(_scans(sc), sc.truth, params)
    with pytest.raises(
        MapError, match=r"no usable reading hit the occupancy map \(.*no wall in range"
    ):
        ml.learn_map(lw.occupancy_map(world), ml.library_of(lw.library_map()), placed, params)


def test_an_empty_library_makes_every_wall_new():
    world = lw.world_map()
    sc = lw.scenario(world, bearings=61)
    empty = ml.Library((), np.zeros((0, lw.AXIS.n)), lw.AXIS, {}, "none")
    params = ml.LearnParams()
    result = ml.learn_map(lw.occupancy_map(world), empty, ml.place_readings(_scans(sc), sc.truth, params),
                          params)  # fmt: skip
    names = set(_names(result.map)[result.hits > 0])
    assert names and all(n.startswith("learned ") for n in names)
    # brick, wood, glass and steel: four distinct spectra, four new materials
    assert len(result.new_materials) == 4


@pytest.mark.parametrize(("field", "value"), [("function", "cosine"), ("foreign_likelihood", 1.5),
                                              ("footprint_m", -1.0), ("max_range", 0.0),
                                              ("probe_mount", (0.0, 1.0))])  # fmt: skip
def test_params_name_the_bad_field(field, value):
    with pytest.raises(ValueError, match=field):
        ml.LearnParams(**{field: value})


def test_library_from_names_a_folder_that_is_neither(tmp_path):
    with pytest.raises(MapError, match="neither a library folder"):
        ml.library_from(tmp_path)
    lw.library_map().save(tmp_path / "lib")
    lib = ml.library_from(tmp_path / "lib")
    assert lib.names == lw.LIBRARY and lib.colours["wood"] == lw.COLOURS[1]
