"""Block-LOO model comparison: stacking, elpd summaries, PSIS-LOO and convergence flags,
each checked against numbers computed another way."""

import itertools
import warnings

import arviz as az
import numpy as np
import pytest
from scipy.special import logsumexp

from inference.workflows.comparison import (
    COMPARISON_COLUMNS,
    MIN_ESS_BULK,
    BlockLOO,
    best_model,
    block_loo,
    block_units,
    comparison_rows,
    convergence,
    elpd_summary,
    stacking_weights,
)

# -- stacking ----------------------------------------------------------------------------------


def _score(elpd_i, weights):
    """``[G]`` the stacking objective ``sum_i log sum_k w_k exp(elpd_ik)`` of ``[G, K]``
    weights, computed in log space (no shift by the row maximum)."""
    with np.errstate(divide="ignore"):
        log_w = np.log(weights)  # [G, K]
    return logsumexp(elpd_i[None, :, :] + log_w[:, None, :], axis=-1).sum(-1)


def _simplex_grid(num_models, steps):
    """Every point of the simplex whose coordinates are multiples of ``1 / steps``."""
    points = [
        c + (steps - sum(c),)
        for c in itertools.product(range(steps + 1), repeat=num_models - 1)
        if sum(c) <= steps
    ]
    return np.asarray(points, float) / steps


def _synthetic_elpd(seed, num_blocks, num_models):
    """Models each better on some blocks, so that the stacking optimum is interior."""
    rng = np.random.default_rng(seed)
    elpd = rng.normal(-3.0, 0.3, size=(num_blocks, num_models))
    for k in range(num_models):  # model k predicts its own share of the blocks well
        elpd[k::num_models, k] += rng.uniform(1.0, 2.0, size=len(elpd[k::num_models]))
    return elpd


@pytest.mark.parametrize("num_models, steps", [(2, 20000), (3, 400)])
def test_stacking_weights_are_the_brute_force_optimum_over_a_simplex_grid(num_models, steps):
    elpd = _synthetic_elpd(num_models, num_blocks=30, num_models=num_models)
    grid = _simplex_grid(num_models, steps)
    scores = _score(elpd, grid)
    best = grid[np.argmax(scores)]

    weights = stacking_weights(elpd)
    assert weights.shape == (num_models,)
    assert np.all(weights >= 0.0)
    assert weights.sum() == pytest.approx(1.0, abs=1e-12)
    # the optimiser's score is at least the grid's best (the grid is a subset of the simplex)
    assert _score(elpd, weights[None])[0] >= scores.max() - 1e-6
    # the objective is strictly concave here, so the optimum is near the grid's best point
    np.testing.assert_allclose(weights, best, atol=5.0 / steps + 1e-3)
    assert np.all(best > 0.05)  # the optimum is interior: a real test of the optimiser


def test_a_model_better_on_every_block_takes_all_the_weight():
    rng = np.random.default_rng(3)
    good = rng.normal(-2.0, 0.5, size=20)
    elpd = np.stack([good - rng.uniform(0.5, 1.5, size=20), good], axis=1)
    np.testing.assert_allclose(stacking_weights(elpd), [0.0, 1.0], atol=1e-6)


def test_one_model_has_weight_one():
    np.testing.assert_array_equal(stacking_weights(np.array([[-1.0], [-2.0], [-3.0]])), [1.0])


def test_stacking_is_unmoved_by_an_elpd_that_would_underflow_exp():
    elpd = _synthetic_elpd(5, num_blocks=12, num_models=3)
    assert np.exp(-1e4) == 0.0  # without the shift every density of such a row is 0
    reference = stacking_weights(elpd)
    # a constant per row does not move the optimum; a row far below exp's range either
    shifted_row = elpd.copy()
    shifted_row[4] -= 1e4
    everything = elpd - 1e4
    for moved in (shifted_row, everything):
        weights = stacking_weights(moved)
        assert np.all(np.isfinite(weights))
        np.testing.assert_allclose(weights, reference, atol=1e-5)


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((3, 0)), np.zeros((2, 2, 2))])
def test_stacking_refuses_what_is_not_a_blocks_by_models_matrix(bad):
    with pytest.raises(ValueError, match=r"\[N, K\]"):
        stacking_weights(bad)


# -- elpd summary -------------------------------------------------------------------------------


def _hand_loo():
    return BlockLOO(
        elpd_i=np.array([-1.0, -2.0, -3.5, -0.5]),
        p_i=np.array([0.25, 0.5, 1.0, 0.125]),
        pareto_k=np.array([0.1, 0.8, 0.7, 0.75]),
        units=np.array([[0, 0], [0, 1], [1, 0], [1, 1]]),
    )


def test_elpd_summary_by_hand():
    summary = elpd_summary(_hand_loo())
    # elpd -7; deviations from the mean -1.75: 0.75, -0.25, -1.75, 1.25, squares summing
    # to 5.25, so var(ddof=1) = 1.75 and se = sqrt(4 * 1.75) = sqrt(7)
    assert summary == {
        "blocks": 4,
        "elpd_nats": pytest.approx(-7.0, abs=1e-12),
        "se_nats": pytest.approx(np.sqrt(7.0), abs=1e-12),
        "p_loo": pytest.approx(1.875, abs=1e-12),
        "max_pareto_k": pytest.approx(0.8, abs=1e-12),
        "high_pareto_k_count": 2,  # 0.8 and 0.75; 0.7 is not above the threshold
    }


def test_elpd_summary_of_a_subset_of_blocks():
    summary = elpd_summary(_hand_loo(), np.array([True, False, True, False]))
    # -1 and -3.5: mean -2.25, var(ddof=1) = 2 * 1.25^2 = 3.125, se = sqrt(2 * 3.125) = 2.5
    assert summary["blocks"] == 2
    assert summary["elpd_nats"] == pytest.approx(-4.5, abs=1e-12)
    assert summary["se_nats"] == pytest.approx(2.5, abs=1e-12)
    assert summary["p_loo"] == pytest.approx(1.25, abs=1e-12)
    assert summary["max_pareto_k"] == pytest.approx(0.7, abs=1e-12)
    assert summary["high_pareto_k_count"] == 0
    single = elpd_summary(_hand_loo(), np.array([False, False, False, True]))
    assert single["se_nats"] == 0.0 and single["elpd_nats"] == -0.5


def test_elpd_summary_of_no_block_is_refused():
    with pytest.raises(ValueError, match="no block"):
        elpd_summary(_hand_loo(), np.zeros(4, bool))


# -- block LOO ----------------------------------------------------------------------------------

CHAINS, DRAWS, P, B = 2, 300, 3, 2
VALID = np.array([[True, True], [True, False], [True, True]])


def _fit(seed=0):
    """A fit-like DataTree: a posterior and per-block log-likelihoods, padding zero."""
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=(CHAINS, DRAWS))
    ll = rng.normal(-4.0, 0.4, size=(CHAINS, DRAWS, P, B)) + 0.2 * theta[:, :, None, None]
    ll = np.where(VALID, ll, 0.0)
    tree = az.from_dict(
        {"posterior": {"theta": theta}, "log_likelihood": {"block": ll}},
        dims={"block": ["participant", "block"]},
    )
    return tree, ll, theta


def test_block_units_drops_the_padding_blocks_in_row_major_order():
    _, ll, _ = _fit()
    flat, units = block_units(ll, VALID)
    np.testing.assert_array_equal(units, [[0, 0], [0, 1], [1, 0], [2, 0], [2, 1]])
    assert flat.shape == (CHAINS, DRAWS, 5) and flat.dtype == np.float64
    for n, (p, b) in enumerate(units):
        np.testing.assert_array_equal(flat[:, :, n], ll[:, :, p, b])
    every, all_units = block_units(ll)
    assert every.shape == (CHAINS, DRAWS, P * B) and len(all_units) == P * B


def test_block_units_refuses_bad_shapes():
    _, ll, _ = _fit()
    with pytest.raises(ValueError, match="chains, draws, P, B"):
        block_units(ll[0])
    with pytest.raises(ValueError, match="valid must be"):
        block_units(ll, VALID.T)


def test_block_loo_is_arviz_loo_of_the_real_blocks_and_p_is_lppd_less_elpd():
    from arviz_stats import loo

    tree, ll, theta = _fit()
    result = block_loo(tree, VALID)
    units = np.argwhere(VALID)
    np.testing.assert_array_equal(result.units, units)
    flat = np.stack([ll[:, :, p, b] for p, b in units], axis=-1)  # [chains, draws, N]

    direct_tree = az.from_dict(
        {"posterior": {"theta": theta}, "log_likelihood": {"block": flat}},
        dims={"block": ["unit"]},
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ArviZ's deprecation and Pareto-k notices
        direct = loo(direct_tree, pointwise=True, var_name="block")
    np.testing.assert_allclose(result.elpd_i, np.ravel(direct.elpd_i.values), atol=1e-10, rtol=0)
    np.testing.assert_allclose(
        result.pareto_k, np.ravel(direct.pareto_k.values), atol=1e-10, rtol=0
    )
    lppd = logsumexp(flat.reshape(CHAINS * DRAWS, -1), axis=0) - np.log(CHAINS * DRAWS)
    np.testing.assert_allclose(result.p_i, lppd - result.elpd_i, atol=1e-10, rtol=0)
    assert np.all(result.p_i > 0)  # leaving a block out can only lower its predictive density


# -- convergence --------------------------------------------------------------------------------


def _chains(draws, divergences=()):
    tree_stats = np.zeros(draws.shape, bool)
    for index in divergences:
        tree_stats[index] = True
    return az.from_dict({"posterior": {"mu": draws}, "sample_stats": {"diverging": tree_stats}})


def test_chains_whose_means_differ_are_unconverged():
    rng = np.random.default_rng(0)
    # chain 1 sits 10 sds from chain 0: the ranks of the two chains do not overlap in
    # practice, so R-hat is far above 1.01 for any seed (not a matter of chance)
    draws = rng.normal(size=(2, 1000)) + np.array([[0.0], [10.0]])
    flags = convergence(_chains(draws), ["mu"])
    assert flags["max_r_hat"] > 1.5
    assert flags["divergences"] == 0
    assert flags["converged"] is False


def test_well_mixed_chains_without_divergences_are_converged():
    rng = np.random.default_rng(1)
    # Two chains of 1000 iid N(0, 1) draws. R-hat (bulk and folded, split into four
    # chains of n = 500): R-hat^2 = (n - 1)/n + F/n with F the between/within ratio,
    # F ~ F(3, 1996), so R-hat > 1.01 needs F > 1 + 0.0201 n = 11.05, probability
    # P(chi2_3 > 33) ~ 3e-7 each, under 1e-6 for both. Bulk ESS of 2000 iid draws is
    # about 2000; below 400 needs Geyer's truncated sum of autocorrelations above 2 when
    # each is ~N(0, 1/2000) (sd 0.022) and the sum stops at the first negative pair:
    # dozens of consecutive positive pairs, probability far below 1e-6. The test fails
    # wrongly well under 1e-3 of the time, whatever the seed.
    draws = rng.normal(size=(2, 1000))
    flags = convergence(_chains(draws), ["mu"])
    assert flags["max_r_hat"] <= 1.01
    assert flags["min_ess_bulk"] >= MIN_ESS_BULK
    assert flags["divergences"] == 0
    assert flags["converged"] is True

    diverged = convergence(_chains(draws, divergences=[(1, 500)]), ["mu"])
    assert diverged["divergences"] == 1
    assert diverged["converged"] is False
    assert diverged["max_r_hat"] == flags["max_r_hat"]


def test_one_chain_has_no_r_hat_and_is_judged_on_ess_and_divergences():
    rng = np.random.default_rng(2)
    # 2000 iid draws in one chain: bulk ESS about 2000, below 400 with negligible
    # probability (as above)
    flags = convergence(_chains(rng.normal(size=(1, 2000))), ["mu"])
    assert np.isnan(flags["max_r_hat"])
    assert flags["converged"] is True


# -- comparison rows ----------------------------------------------------------------------------

UNITS = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])
GROUPS = np.array(["b", "a", "b", "a"])  # "b" appears first


def _loo(elpd_i, units=UNITS):
    elpd_i = np.asarray(elpd_i, float)
    return BlockLOO(elpd_i, np.full(len(elpd_i), 0.5), np.full(len(elpd_i), 0.2), units)


def _loos():
    # all: A -4, B -7, C -5.5;  "b" (blocks 0, 2): A -2, B -5, C -1.5;
    # "a" (blocks 1, 3): A -2, B -2, C -4 (a tie: the first model given comes first)
    return {
        "A": _loo([-1.0, -1.0, -1.0, -1.0]),
        "B": _loo([-2.0, -1.0, -3.0, -1.0]),
        "C": _loo([-0.5, -2.0, -1.0, -2.0]),
    }


def _flags():
    return {
        name: {"max_r_hat": 1.0 + i / 1000, "min_ess_bulk": 500.0 + i, "divergences": i,
               "converged": i == 0}
        for i, name in enumerate("ABC")
    }  # fmt: skip


def test_rows_rank_models_by_elpd_within_each_group():
    loos = _loos()
    rows = comparison_rows(loos, GROUPS, flags=_flags())
    assert [row["group"] for row in rows] == ["all"] * 3 + ["b"] * 3 + ["a"] * 3
    for row in rows:
        assert set(row) == set(COMPARISON_COLUMNS)
    for group in ("all", "b", "a"):
        mine = [row for row in rows if row["group"] == group]
        assert [row["rank"] for row in mine] == [0, 1, 2]
        elpds = [row["elpd_nats"] for row in mine]
        assert elpds == sorted(elpds, reverse=True)
        mask = np.ones(4, bool) if group == "all" else GROUPS == group
        best = mine[0]["model"]
        assert mine[0]["elpd_diff_nats"] == 0.0 and mine[0]["dse_nats"] == 0.0
        weights = stacking_weights(np.stack([loos[k].elpd_i[mask] for k in "ABC"], axis=1))
        for row in mine:
            expected = elpd_summary(loos[row["model"]], mask)
            for key, value in expected.items():
                assert row[key] == pytest.approx(value, abs=1e-12)
            assert row["elpd_diff_nats"] == pytest.approx(
                row["elpd_nats"] - mine[0]["elpd_nats"], abs=1e-12
            )
            diff = loos[row["model"]].elpd_i[mask] - loos[best].elpd_i[mask]
            assert row["dse_nats"] == pytest.approx(
                np.sqrt(diff.size * np.var(diff, ddof=1)), abs=1e-12
            )
            k = "ABC".index(row["model"])
            assert row["stacking_weight_fraction"] == pytest.approx(weights[k], abs=1e-12)
            assert {key: row[key] for key in _flags()[row["model"]]} == _flags()[row["model"]]
    assert [row["model"] for row in rows] == ["A", "C", "B", "C", "A", "B", "A", "B", "C"]


def test_the_difference_and_its_standard_error_by_hand():
    rows = comparison_rows(_loos(), flags=_flags())
    assert [row["group"] for row in rows] == ["all"] * 3
    b = next(row for row in rows if row["model"] == "B")
    # B - A = [-1, 0, -2, 0]: sum -3; mean -0.75, squared deviations 0.0625, 0.5625,
    # 1.5625, 0.5625 summing to 2.75, so dse = sqrt(4 * 2.75 / 3) = sqrt(11 / 3)
    assert b["rank"] == 2
    assert b["elpd_diff_nats"] == pytest.approx(-3.0, abs=1e-12)
    assert b["dse_nats"] == pytest.approx(np.sqrt(11.0 / 3.0), abs=1e-12)
    c = next(row for row in rows if row["model"] == "C")
    # C - A = [0.5, -1, 0, -1]: mean -0.375, squared deviations 0.765625, 0.390625,
    # 0.140625, 0.390625 summing to 1.6875; dse = sqrt(4 * 1.6875 / 3) = 1.5
    assert c["elpd_diff_nats"] == pytest.approx(-1.5, abs=1e-12)
    assert c["dse_nats"] == pytest.approx(1.5, abs=1e-12)


def test_best_model_is_rank_zero_of_its_group():
    rows = comparison_rows(_loos(), GROUPS, flags=_flags())
    assert best_model(rows) == "A"
    assert best_model(rows, "b") == "C"
    assert best_model(rows, "a") == "A"
    with pytest.raises(ValueError, match="no row of group 'c'"):
        best_model(rows, "c")


def test_models_fitted_to_other_blocks_are_refused():
    loos = _loos()
    loos["D"] = _loo([-1.0, -1.0, -1.0, -1.0], units=UNITS[[0, 1, 3, 2]])
    flags = _flags()
    flags["D"] = flags["A"]
    with pytest.raises(ValueError, match="model 'D' was fitted to other blocks"):
        comparison_rows(loos, flags=flags)
    with pytest.raises(ValueError, match="one label per block"):
        comparison_rows(_loos(), GROUPS[:3], flags=_flags())
    with pytest.raises(ValueError, match="at least one model"):
        comparison_rows({}, flags={})


def test_a_comparison_without_every_models_convergence_is_refused():
    flags = _flags()
    del flags["B"]
    with pytest.raises(ValueError, match=r"missing \['B'\]"):
        comparison_rows(_loos(), flags=flags)


def test_a_condition_named_like_the_overall_rows_is_refused():
    groups = np.array(["a", "all", "b", "a"], dtype=object)
    with pytest.raises(ValueError, match="may not be labelled 'all'"):
        comparison_rows(_loos(), groups, flags=_flags())


def test_block_loo_of_draws_that_did_not_move_is_flagged_not_an_error():
    # identical draws (a stuck chain): PSIS has no tail to fit; the plain
    # importance-sampling estimate comes back with infinite Pareto k
    import arviz as az

    from inference.workflows.comparison import block_loo

    log_lik = np.full((2, 50, 2, 3), -4.0)
    tree = az.from_dict(
        {"posterior": {"x": np.zeros((2, 50))}, "log_likelihood": {"block": log_lik}},
        dims={"block": ["participant", "block"]},
    )
    found = block_loo(tree)
    np.testing.assert_allclose(found.elpd_i, -4.0, rtol=0, atol=1e-12)
    assert np.all(np.isinf(found.pareto_k))
