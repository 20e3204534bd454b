"""Sensor models on the four-wall room, where the right answer is known."""

import numpy as np
import pytest

from raspectloc_common.mcl.observation import Observation
from raspectloc_common.mcl.panorama import PanoramaCache
from raspectloc_common.mcl.sensors import (
    MaterialBeamModel,
    MaterialBeamModelParams,
    MaterialLabelModel,
    MaterialLabelModelParams,
    MaterialLikelihoodFieldModel,
    MaterialLikelihoodFieldModelParams,
    RangeBeamModel,
    RangeBeamModelParams,
    RangeLikelihoodFieldModel,
    RangeLikelihoodFieldModelParams,
    ScanGeometry,
    reading_labels,
)
from raspectloc_common.mcl.weighting import combine, combine_categorical

TRUE_POSE = np.array([4.05, 3.05, 0.0])
BEARINGS = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])  # east B, north C, west D, south A
RANGES = np.array([3.95, 2.95, 4.05, 3.05])
SEEN = np.array([1, 2, 3, 0])


def _observation(ranges=RANGES, has=None):
    likelihood = np.full((4, 4), 0.05)
    likelihood[np.arange(4), SEEN] = 0.9
    return Observation(
        offsets=np.zeros((4, 3)),
        bearings=BEARINGS,
        ranges=np.asarray(ranges, dtype=float),
        has_spectrum=np.ones(4, bool) if has is None else np.asarray(has),
        material_likelihood=likelihood,
    )


def _poses():
    turned = TRUE_POSE + [0, 0, np.pi / 2]
    shifted = TRUE_POSE + [1.0, 0.5, 0.0]
    return np.stack([TRUE_POSE, turned, shifted])


MODELS = [
    (MaterialBeamModel, MaterialBeamModelParams()),
    (MaterialLikelihoodFieldModel, MaterialLikelihoodFieldModelParams()),
    (MaterialLabelModel, MaterialLabelModelParams()),
    (RangeBeamModel, RangeBeamModelParams()),
    (RangeLikelihoodFieldModel, RangeLikelihoodFieldModelParams()),
]


@pytest.mark.parametrize(("cls", "params"), MODELS, ids=lambda v: getattr(v, "__name__", ""))
class TestSensorModelContract:
    def test_truth_is_most_likely_and_outputs_sane(self, room, cls, params):
        model = cls(room, params, 12.0)
        poses = _poses()
        before = poses.copy()
        obs = _observation()
        p = model.probabilities(ScanGeometry(poses, obs, PanoramaCache(room, 360, 12.0)))
        assert p.shape == (3, 4)
        assert np.all(np.isfinite(p)) and np.all(p > 0)
        np.testing.assert_array_equal(poses, before)
        log_lik = np.log(p).sum(axis=1)
        assert log_lik[0] > log_lik[1] and log_lik[0] > log_lik[2]

    def test_repeatable(self, room, cls, params):
        model = cls(room, params, 12.0)
        geo = lambda: ScanGeometry(_poses(), _observation(), PanoramaCache(room, 360, 12.0))  # noqa: E731
        np.testing.assert_array_equal(model.probabilities(geo()), model.probabilities(geo()))


def test_material_beam_table_and_none_category(room):
    params = MaterialBeamModelParams(z_hit=0.9, z_rand=0.1, p_unexpected=0.05, p_missed=0.2)
    model = MaterialBeamModel(room, params, 12.0, foreign_likelihood=0.2)
    obs = _observation(has=[True, True, False, True])
    table = model.table(obs)
    assert table.shape == (4, 5)
    out_spectrum, out_none = 0.1 * 0.2 / 2, 0.1 / 2  # the unexpected object's two outcomes
    assert table[2, 0] == pytest.approx(0.9 * 0.95 + out_none)  # nothing read, nothing expected
    assert table[2, 1] == pytest.approx(0.9 * 0.2 + out_none)  # nothing read, a material expected
    # A spectrum where nothing is expected: an unmapped surface, foreign density.
    assert table[0, 0] == pytest.approx(0.9 * 0.05 * 0.2 + out_spectrum)
    assert table[0, 2] == pytest.approx(0.9 * 0.8 * 0.9 + out_spectrum)  # reading 0 saw material 1


def test_material_beam_outcomes_are_normalised(room):
    """Per expected category, P(no spectrum) + P(spectrum) = 1, a library or the foreign density
    integrating to the shared factor (L = f = 1 stands for that integral)."""
    params = MaterialBeamModelParams(z_hit=0.7, z_rand=0.2, p_unexpected=0.1, p_missed=0.3)
    model = MaterialBeamModel(room, params, 12.0, foreign_likelihood=1.0)
    obs = Observation(
        np.zeros((2, 3)), BEARINGS[:2], RANGES[:2], np.array([True, False]), np.ones((2, 4))
    )
    table = model.table(obs)
    np.testing.assert_allclose(table[0] + table[1], 1.0, rtol=1e-12)


def test_short_probe_range_expects_nothing(room):
    model = MaterialBeamModel(room, MaterialBeamModelParams(), 3.0)
    geo = ScanGeometry(TRUE_POSE[None, :], _observation(), PanoramaCache(room, 360, 3.0))
    # Only the north (2.95 m) wall lies within 3 m.
    np.testing.assert_array_equal(model.categories(geo)[0], [0, 3, 0, 0])


def test_range_models_ignore_readings_without_range(room):
    # 2.99 m north ends inside the wall's cell (y in [6.0, 6.1)): half a cell (0.05 m) from the
    # wall's face on the field, which is sampled per cell; the Gaussian is a density [1/m].
    obs = _observation(ranges=[np.nan, 2.99, np.nan, np.nan])
    geo = ScanGeometry(_poses(), obs, PanoramaCache(room, 360, 12.0))
    p = RangeLikelihoodFieldModel(room, RangeLikelihoodFieldModelParams(), 12.0).probabilities(geo)
    np.testing.assert_array_equal(p[:, [0, 2, 3]], 1.0)
    params = RangeLikelihoodFieldModelParams(z_hit=0.9, z_rand=0.1, sigma_hit=0.05)
    p = RangeLikelihoodFieldModel(room, params, 12.0).probabilities(geo)
    gauss = np.exp(-0.5) / (0.05 * np.sqrt(2 * np.pi))
    assert p[0, 1] == pytest.approx(0.9 * gauss + 0.1 / 12.0, rel=1e-9)
    assert p[2, 1] < 0.1  # the shifted particle's beam ends 0.5 m short of the wall


def test_material_likelihood_field_prefers_the_matching_material(room):
    model = MaterialLikelihoodFieldModel(room, MaterialLikelihoodFieldModelParams(), 12.0)
    obs = _observation()
    geo = ScanGeometry(TRUE_POSE[None, :], obs, PanoramaCache(room, 360, 12.0))
    good = model.probabilities(geo)
    swapped = Observation(
        obs.offsets, obs.bearings, obs.ranges, obs.has_spectrum, obs.material_likelihood[::-1]
    )
    bad = model.probabilities(
        ScanGeometry(TRUE_POSE[None, :], swapped, PanoramaCache(room, 360, 12.0))
    )
    assert np.all(good > bad)


@pytest.mark.parametrize("simultaneous", [True, False], ids=["sweep", "rotating"])
@pytest.mark.parametrize("combination", ["tempered_product", "sum_of_cubes"])
def test_categorical_fast_path_equals_general_combination(room, combination, simultaneous):
    model = MaterialBeamModel(room, MaterialBeamModelParams(), 12.0)
    rng = np.random.default_rng(4)
    poses = np.column_stack(
        [rng.uniform(0.2, 7.8, 200), rng.uniform(0.2, 5.8, 200), rng.uniform(-3, 3, 200)]
    )
    obs = _observation()
    if not simultaneous:  # each reading from its own sensor pose (motion during the rotation)
        obs = Observation(rng.normal(0, [0.3, 0.1, 0.2], (4, 3)), obs.bearings, obs.ranges,
                          obs.has_spectrum, obs.material_likelihood)  # fmt: skip
    geo = ScanGeometry(poses, obs, PanoramaCache(room, 360, 12.0))
    general = combine(None, model.probabilities(geo), 0.0, 0.7, combination, 0.3)
    fast = combine_categorical(
        model.table(geo.obs), lambda t: model.summed(geo, t), 0.7, combination, 0.3
    )
    np.testing.assert_allclose(fast, general, rtol=1e-12)


@pytest.mark.parametrize("fusion", ["product", "paper_sum"])
@pytest.mark.parametrize("combination", ["tempered_product", "sum_of_cubes"])
@pytest.mark.parametrize("simultaneous", [True, False], ids=["sweep", "rotating"])
def test_range_likelihood_field_compiled_sum_equals_general_combination(
    room, combination, fusion, simultaneous
):
    from raspectloc_common.mcl import _kernels
    from raspectloc_common.mcl.weighting import finish, reading_terms

    if not _kernels.available:
        pytest.skip("numba not installed")
    model = RangeLikelihoodFieldModel(room, RangeLikelihoodFieldModelParams(), 12.0)
    rng = np.random.default_rng(5)
    poses = np.column_stack(
        [rng.uniform(0.2, 7.8, 300), rng.uniform(0.2, 5.8, 300), rng.uniform(-3, 3, 300)]
    )
    r = 40
    obs = Observation(
        # Rotating: each reading from its own sensor pose (motion during the sweep, a mount).
        offsets=np.zeros((r, 3)) if simultaneous else rng.normal(0, [0.3, 0.1, 0.2], (r, 3)),
        bearings=rng.uniform(-np.pi, np.pi, r),
        # Some beyond the map's edge, one at max range, one without return: no evidence.
        ranges=np.r_[rng.uniform(0.1, 9.0, r - 2), 12.0, np.nan],
        has_spectrum=np.zeros(r, bool),
        material_likelihood=np.zeros((r, 4)),
    )
    geo = ScanGeometry(poses, obs, PanoramaCache(room, 360, 12.0))
    general = combine(model.probabilities(geo), None, 0.8, 0.0, combination, 0.3, fusion)
    key = (0.8, combination, fusion)
    sums = model.summed(geo, lambda prob: reading_terms(prob, *key), key)
    np.testing.assert_allclose(finish(sums, combination, 0.3), general, rtol=1e-12, atol=1e-12)
    # The per-cell terms are kept per key and used again, not recomputed per update.
    assert model.summed(geo, lambda prob: 1 / 0, key) is not None


def test_mixture_weights_checked():
    with pytest.raises(ValueError, match="mixture"):
        MaterialBeamModelParams(z_hit=-1.0)
    with pytest.raises(ValueError, match="sigma_hit"):
        RangeLikelihoodFieldModelParams(sigma_hit=0.0)


def _beam_along(pose, bearing, ranges):
    """Geometry for one particle reading ``ranges`` (K,) along one bearing (a fine range grid)."""
    k = ranges.size
    obs = Observation(
        np.zeros((k, 3)), np.full(k, bearing), ranges, np.zeros(k, bool), np.zeros((k, 4))
    )
    return obs


@pytest.mark.parametrize("bearing", [0.0, np.pi / 2, 2.5])
def test_range_beam_density_and_no_return_sum_to_one(room, bearing):
    from scipy.integrate import quad

    model = RangeBeamModel(room, RangeBeamModelParams(), 12.0)
    cache = PanoramaCache(room, 360, 12.0)

    def p_at(z):
        obs = _beam_along(TRUE_POSE, bearing, np.array([z]))
        return float(model.probabilities(ScanGeometry(TRUE_POSE[None, :], obs, cache))[0, 0])

    expected = float(
        ScanGeometry(
            TRUE_POSE[None, :], _beam_along(TRUE_POSE, bearing, np.array([1.0])), cache
        ).ray_range[0, 0]
    )
    total, _ = quad(p_at, 0.0, 12.0, points=[expected], limit=200)
    assert total + p_at(np.nan) == pytest.approx(1.0, abs=1e-3)


def test_range_beam_nothing_in_range_is_normalised_too(room):
    from scipy.integrate import quad

    model = RangeBeamModel(room, RangeBeamModelParams(), 3.0)  # every wall beyond 3 m east
    cache = PanoramaCache(room, 360, 3.0)

    def p_at(z):
        obs = _beam_along(TRUE_POSE, 0.0, np.array([z]))
        return float(model.probabilities(ScanGeometry(TRUE_POSE[None, :], obs, cache))[0, 0])

    total, _ = quad(p_at, 0.0, 3.0, points=[2.9], limit=200)
    assert total + p_at(np.nan) == pytest.approx(1.0, abs=1e-3)


def test_range_likelihood_field_density_integrates_to_one_across_a_wall(room):
    """Along a beam to the east wall (its face at x = 8.0, the map's edge at 8.1) the density
    integrates to about 1 over [0, max_range]: z_hit's Gaussian once across the surface (the
    field is sampled per 0.1 m cell, hence the tolerance) plus z_rand."""
    model = RangeLikelihoodFieldModel(room, RangeLikelihoodFieldModelParams(), 12.0)
    dz = 0.001
    z = np.arange(dz / 2, 12.0, dz)
    obs = _beam_along(TRUE_POSE, 0.0, z)
    p = model.probabilities(ScanGeometry(TRUE_POSE[None, :], obs, PanoramaCache(room, 360, 12.0)))
    assert np.sum(p) * dz == pytest.approx(1.0, abs=0.05)


def test_a_foreign_spectrum_is_no_vote(room):
    """The none-of-the-library reading (evidence False) gives every particle the same P, whatever
    material its ray hits, in both material models; with it as evidence, it would not."""
    rng = np.random.default_rng(3)
    poses = np.column_stack(
        [rng.uniform(0.5, 7.5, 50), rng.uniform(0.5, 5.5, 50), rng.uniform(-3, 3, 50)]
    )
    obs = _observation()
    foreign = Observation(
        obs.offsets, obs.bearings, obs.ranges, obs.has_spectrum,
        np.full((4, 4), 0.05), evidence=np.array([False, True, True, True]),
    )  # fmt: skip
    for cls, params in MODELS[:2]:
        model = cls(room, params, 12.0)
        p = model.probabilities(ScanGeometry(poses, foreign, PanoramaCache(room, 360, 12.0)))
        np.testing.assert_array_equal(p[:, 0], p[0, 0])
        assert np.ptp(p[:, 1]) > 0  # the other readings still tell particles apart


def test_material_likelihood_field_is_not_normalised_across_materials(room):
    """A spectrum equally unlike every material (L = 0.05 everywhere) no longer becomes a full
    vote: particles whose end points sit on different materials get the same P."""
    model = MaterialLikelihoodFieldModel(room, MaterialLikelihoodFieldModelParams(), 12.0)
    obs = Observation(
        np.zeros((1, 3)), np.array([0.0]), np.array([3.95]), np.array([True]),
        np.full((1, 4), 0.05),
    )  # fmt: skip
    east, west = np.array([4.05, 3.05, 0.0]), np.array([4.05, 3.05, np.pi])  # walls B, D
    p = model.probabilities(
        ScanGeometry(np.stack([east, west]), obs, PanoramaCache(room, 360, 12.0))
    )
    assert p[0, 0] == pytest.approx(p[1, 0])


class TestMaterialLabelModel:
    def test_labels_are_argmax_none_or_no_evidence(self):
        obs = _observation(has=[True, True, False, True])
        obs = Observation(obs.offsets, obs.bearings, obs.ranges, obs.has_spectrum,
                          obs.material_likelihood, np.array([True, True, True, False]))  # fmt: skip
        np.testing.assert_array_equal(reading_labels(obs), [2, 3, 0, -1])

    def test_default_confusion_rows_are_distributions(self):
        c = MaterialLabelModelParams(accuracy=0.7, p_unexpected=0.1, p_missed=0.2).matrix(4)
        assert c.shape == (5, 5)
        np.testing.assert_allclose(c.sum(axis=1), 1.0)
        assert c[0, 0] == pytest.approx(0.9) and c[1, 0] == pytest.approx(0.2)
        assert c[2, 2] == pytest.approx(0.8 * 0.7)
        assert c[2, 3] == pytest.approx(0.8 * 0.3 / 3)

    def test_table_is_normalised_over_labels_per_expected_category(self, room):
        # For each expected category, P(label) over every possible label sums to 1: the
        # model is a distribution over what the probe can report.
        counts = np.arange(25, dtype=float).reshape(5, 5) + 1.0
        model = MaterialLabelModel(
            room, MaterialLabelModelParams(confusion=tuple(map(tuple, counts))), 12.0
        )
        total = np.zeros(5)
        for label in range(5):
            likelihood = np.full((1, 4), 0.05)
            has = label > 0
            if has:
                likelihood[0, label - 1] = 0.9
            obs = Observation(np.zeros((1, 3)), np.zeros(1), np.full(1, np.nan),
                              np.array([has]), likelihood)  # fmt: skip
            total += model.table(obs)[0]
        np.testing.assert_allclose(total, 1.0)

    def test_measured_confusion_is_used_row_normalised(self, room):
        counts = np.eye(5) * 90 + 2.0
        model = MaterialLabelModel(
            room, MaterialLabelModelParams(z_hit=1.0, z_rand=0.0, confusion=tuple(map(tuple, counts))),
            12.0,
        )  # fmt: skip
        table = model.table(_observation())  # labels 2, 3, 4, 1
        assert table[0, 2] == pytest.approx(92 / 100)
        assert table[0, 1] == pytest.approx(2 / 100)

    def test_bad_confusion_is_refused_naming_the_field(self, room):
        with pytest.raises(ValueError, match="confusion: expected a square"):
            MaterialLabelModelParams(confusion=((1.0, 0.0),))
        with pytest.raises(ValueError, match="confusion: row 1 sums to 0"):
            MaterialLabelModelParams(confusion=((1.0, 0.0), (0.0, 0.0)))
        with pytest.raises(ValueError, match="library has 4 materials, so 5 x 5"):
            MaterialLabelModel(
                room, MaterialLabelModelParams(confusion=((1.0, 0.0), (0.0, 1.0))), 12.0
            )
