import numpy as np
import pytest

from raspectloc_common.mcl.weighting import combine, combine_categorical, fused_log


def test_sum_of_cubes_is_amcl_form():
    p = np.array([[0.5, 0.2], [0.1, 0.1]])
    out = combine(None, p, 0.0, 1.0, "sum_of_cubes", 1.0)
    np.testing.assert_allclose(out, np.log(1 + np.sum(p**3, axis=1)))


def test_tempered_product_of_likelihoods_with_eps_as_exponents():
    pr = np.array([[0.5, 0.4]])
    pm = np.array([[0.1, 0.9]])
    out = combine(pr, pm, 0.3, 0.7, "tempered_product", 0.5)
    fused = pr**0.3 * pm**0.7
    np.testing.assert_allclose(out, 0.5 * np.log(fused).sum(axis=1), rtol=1e-12)


def test_paper_sum_is_the_papers_mixture():
    pr = np.array([[0.5, 0.4]])
    pm = np.array([[0.1, 0.9]])
    out = combine(pr, pm, 0.3, 0.7, "tempered_product", 0.5, fusion="paper_sum")
    mixed = 0.3 * pr + 0.7 * pm
    np.testing.assert_allclose(out, 0.5 * np.log(mixed).sum(axis=1), rtol=1e-12)


def test_eps_one_zero_is_one_model_alone():
    rng = np.random.default_rng(0)
    pr, pm = rng.uniform(0.01, 8.0, (5, 7)), rng.uniform(0.01, 1.0, (5, 7))
    np.testing.assert_allclose(fused_log(pr, pm, 1.0, 0.0), np.log(pr), rtol=1e-12)
    np.testing.assert_allclose(fused_log(pr, pm, 0.0, 1.0), np.log(pm), rtol=1e-12)


def test_a_models_scale_does_not_decide_the_product():
    """Multiplying a model by a constant (a density's units) shifts every particle's log-weight
    by the same amount in the product, but changes the ranking in the paper's sum."""
    pr = np.array([[0.2, 0.2], [0.1, 0.4]])
    pm = np.array([[0.9, 0.9], [0.3, 0.3]])
    for scale in (1.0, 8.0):
        w = combine(scale * pr, pm, 0.5, 0.5, "tempered_product", 1.0)
        assert w[0] - w[1] == pytest.approx(0.5 * np.log(0.04 / 0.04) + 0.5 * np.log(0.81 / 0.09))
    small = combine(pr, pm, 0.5, 0.5, "tempered_product", 1.0, fusion="paper_sum")
    big = combine(8.0 * pr, pm, 0.5, 0.5, "tempered_product", 1.0, fusion="paper_sum")
    assert (small[0] - small[1]) != pytest.approx(big[0] - big[1])


@pytest.mark.parametrize("fusion", ["product", "paper_sum"])
@pytest.mark.parametrize("combination", ["tempered_product", "sum_of_cubes"])
def test_categorical_equals_general(fusion, combination):
    rng = np.random.default_rng(1)
    table = rng.uniform(0.01, 1.0, (6, 4))
    cats = rng.integers(0, 4, (9, 6))
    per_reading = table[np.arange(6)[None, :], cats]
    general = combine(None, per_reading, 0.0, 0.7, combination, 0.3, fusion)

    def summed(per_beam):
        return per_beam[np.arange(6)[None, :], cats].sum(axis=1)

    fast = combine_categorical(table, summed, 0.7, combination, 0.3, fusion)
    np.testing.assert_allclose(fast, general, rtol=1e-12)


def test_errors():
    p = np.ones((1, 1))
    with pytest.raises(ValueError, match="combination"):
        combine(None, p, 0.0, 1.0, "max", 1.0)
    with pytest.raises(ValueError, match="no probabilities"):
        combine(None, None, 0.0, 1.0, "sum_of_cubes", 1.0)
    with pytest.raises(ValueError, match="fusion"):
        combine(None, p, 0.0, 1.0, "sum_of_cubes", 1.0, fusion="max")
