"""The tests' own yardstick: the whitened chi-square comparison of two samplers' draws."""

import numpy as np
import pytest
from conftest import assert_draws_agree, whitened_chi_squares
from scipy import stats

K = 9


def _correlated_draws(rng, shift=0.0):
    """``[2, 500, K]`` iid Gaussian draws whose components share one strong direction."""
    common = rng.normal(size=(2, 500, 1))
    return 3.0 * common + 0.3 * rng.normal(size=(2, 500, K)) + shift


def test_the_statistics_are_chi_square_for_draws_of_one_posterior():
    """200 pairs of iid draws: the share of statistics above chi-square's 90% quantile is
    within the binomial interval that holds with probability 1 - 1e-4 (both together)."""
    rng = np.random.default_rng(0)
    stats_ = np.array(
        [
            whitened_chi_squares(_correlated_draws(rng), _correlated_draws(rng))[:2]
            for _ in range(200)
        ]
    )
    low, high = stats.binom.interval(1 - 5e-5, 200, 0.1)
    above = (stats_ > stats.chi2.ppf(0.9, K)).sum(0)
    assert np.all((low <= above) & (above <= high)), above


def test_a_shift_along_the_shared_direction_is_found():
    """Each mean 1.0 higher: a third of a component's posterior sd, about seven MCSEs of
    the difference along the direction the components share."""
    rng = np.random.default_rng(1)
    with pytest.raises(AssertionError, match="means differ"):
        assert_draws_agree(_correlated_draws(rng), _correlated_draws(rng, shift=1.0))


def test_a_wider_posterior_is_found():
    rng = np.random.default_rng(2)
    with pytest.raises(AssertionError, match="sds differ"):
        assert_draws_agree(_correlated_draws(rng), 1.2 * _correlated_draws(rng))
