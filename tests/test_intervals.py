"""The Wilson and Student-t intervals (experiments.intervals) against scipy.stats."""

import numpy as np
import pytest
from scipy import stats

from experiments.intervals import t_interval, wilson_interval


def test_wilson_interval_matches_scipy():
    for level in (0.9, 0.95):
        for k, n in ((0, 20), (7, 20), (20, 20), (1234, 2000)):
            low, high = wilson_interval(k, n, level)
            ci = stats.binomtest(k, n).proportion_ci(level, method="wilson")
            assert low == pytest.approx(ci.low, abs=1e-9)
            assert high == pytest.approx(ci.high, abs=1e-9)


def test_wilson_interval_is_vectorised_and_keeps_the_former_closed_form():
    k, n = np.arange(201), np.full(201, 200)
    low, high = wilson_interval(k, n)
    # the closed form with z = 1.959963984540054, as the experiments computed it before
    z, p = 1.959963984540054, k / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    np.testing.assert_array_equal(low, np.clip(centre - half, 0, p))
    np.testing.assert_array_equal(high, np.clip(centre + half, p, 1))
    assert np.all((low <= p) & (p <= high))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)
    with pytest.raises(ValueError):
        wilson_interval(1, 0)


def test_t_interval_matches_scipy():
    values = np.random.default_rng(0).normal(5.0, 2.0, size=(3, 12))
    mean, low, high = t_interval(values, 0.95, axis=1)
    for i in range(3):
        sem = stats.sem(values[i])
        ci = stats.t.interval(0.95, values.shape[1] - 1, loc=values[i].mean(), scale=sem)
        np.testing.assert_allclose([mean[i], low[i], high[i]], [values[i].mean(), *ci], rtol=1e-12)
    with pytest.raises(ValueError):
        t_interval(np.ones((2, 1)), axis=1)


@pytest.mark.parametrize(
    "df, quantile",
    # t_{0.975, df} of the bisection on the incomplete beta function used before (float32)
    [(1, 12.706203829906201), (2, 4.302652361793445), (9, 2.262157146781415)],
)
def test_t_quantile_agrees_with_the_former_bisection(df, quantile):
    values = np.array([0.0, 1.0] + [0.5] * (df - 1))  # N = df + 1 values
    mean, low, high = t_interval(values)
    half = quantile * values.std(ddof=1) / np.sqrt(values.size)
    assert high - mean == pytest.approx(half, rel=1e-7)
