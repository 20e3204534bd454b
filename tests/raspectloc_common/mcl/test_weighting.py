import numpy as np
import pytest

from raspectloc_common.mcl.weighting import combine


def test_sum_of_cubes_is_amcl_form():
    p = np.array([[0.5, 0.2], [0.1, 0.1]])
    out = combine(None, p, 0.0, 1.0, "sum_of_cubes", 1.0)
    np.testing.assert_allclose(out, np.log(1 + np.sum(p**3, axis=1)))


def test_tempered_product_and_mixture():
    pr = np.array([[0.5, 0.4]])
    pm = np.array([[0.1, 0.9]])
    out = combine(pr, pm, 0.3, 0.7, "tempered_product", 0.5)
    mixed = 0.3 * pr + 0.7 * pm
    np.testing.assert_allclose(out, 0.5 * np.log(mixed).sum(axis=1))


def test_errors():
    p = np.ones((1, 1))
    with pytest.raises(ValueError, match="combination"):
        combine(None, p, 0.0, 1.0, "max", 1.0)
    with pytest.raises(ValueError, match="no probabilities"):
        combine(None, None, 0.0, 1.0, "sum_of_cubes", 1.0)
