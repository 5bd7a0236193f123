"""SBC of the hierarchical participants' model: ranks, thinning, the prior, one program."""

import functools

import jax
import numpy as np
import pytest
from numpyro import handlers
from scipy import stats

from inference.workflows import participants_calibration as pc
from models.participants import participants_model


def test_ranks_count_the_kept_draws_below_each_truth():
    truths = np.array([[0.5, -1.0]])
    draws = np.array([[[0.1, 0.0], [0.4, -2.0], [0.6, 1.0]]])  # [N=1, L=3, K=2]
    np.testing.assert_array_equal(pc.sbc_ranks(truths, draws), [[2, 1]])
    pit = pc.randomised_pit(np.array([[0, 3]]), np.array([3]), jax.random.key(0))
    assert 0.0 < pit[0, 0] < 0.25 and 0.75 < pit[0, 1] < 1.0


def test_thinning_keeps_about_as_many_draws_as_the_ess():
    rng = np.random.default_rng(0)
    independent = rng.normal(size=(2, 500, 3))
    kept, ess = pc.ess_thinned(independent)
    assert kept.shape[1] == 3 and 700 < kept.shape[0] == int(ess) <= 1000
    # a slowly mixing chain (AR(1) with coefficient 0.95): few draws are independent
    walk = np.zeros((2, 500, 1))
    for t in range(1, 500):
        walk[:, t] = 0.95 * walk[:, t - 1] + rng.normal(size=(2, 1))
    kept, ess = pc.ess_thinned(walk)
    assert kept.shape[0] == int(ess) < 100
    # equally spaced over the pooled draws
    pooled = walk.reshape(-1, 1)
    step = 1000 / kept.shape[0]
    np.testing.assert_array_equal(kept[1], pooled[int(step)])


def _stationary_chains(rng, mean, sd, rho, shape):
    """AR(1) chains ``[N, chains, draws, K]`` whose every draw is exactly ``N(mean, sd)``."""
    num, num_chains, num_draws, k = shape
    chains = np.empty(shape)
    chains[:, :, 0] = mean[:, None] + sd * rng.normal(size=(num, num_chains, k))
    for t in range(1, num_draws):
        noise = np.sqrt(1 - rho**2) * sd * rng.normal(size=(num, num_chains, k))
        chains[:, :, t] = mean[:, None] + rho * (chains[:, :, t - 1] - mean[:, None]) + noise
    return chains


def test_ess_thinned_ranks_are_uniform_for_the_exact_posterior_and_not_for_an_overconfident_one():
    """The pipeline of ``calibrate_participants`` after the fits, on a conjugate model.

    Truths ``theta ~ N(0, 1)`` (two components), data ``y ~ N(theta, 1)``, posterior
    ``N(y / 2, 1 / 2)``; each fit is two correlated chains (AR(1), coefficient 0.9)
    with the posterior as their stationary law, thinned to the ESS and ranked. With
    the exact posterior every p-value (two components, two tests) is above 1e-4:
    false-failure rate at most 4e-4 by the union bound. With a posterior half as wide
    the PIT values pile up at 0 and 1 (``Phi(2 Z)``) and both tests reject far below
    1e-4 at 300 simulations."""
    from inference.workflows.calibration import uniformity_p_values

    rng = np.random.default_rng(7)
    num, shape = 300, (2, 150, 2)
    truths = rng.normal(size=(num, 2))
    y = truths + rng.normal(size=(num, 2))
    for sd, calibrated in ((np.sqrt(0.5), True), (np.sqrt(0.5) / 2, False)):
        chains = _stationary_chains(rng, y / 2, sd, 0.9, (num, *shape))
        ranks, kept = np.zeros((num, 2), int), np.zeros(num, int)
        for j in range(num):
            draws, ess = pc.ess_thinned(chains[j])
            assert draws.shape[0] == max(1, int(ess)) < shape[0] * shape[1] / 2  # thinned
            ranks[j] = pc.sbc_ranks(truths[j : j + 1], draws[None])[0]
            kept[j] = draws.shape[0]
        pit = pc.randomised_pit(ranks, kept, jax.random.key(0))
        p_values = np.concatenate(uniformity_p_values(pit))
        if calibrated:
            assert np.all(p_values > 1e-4), p_values
        else:
            assert np.all(p_values < 1e-4), p_values


def test_bonferroni_counts_every_site_and_both_tests():
    def result(p_values, chi_square):
        fields = dict.fromkeys(pc.ParticipantsCalibration._fields, None)
        fields.update(components=("a", "b", "c"), p_values=p_values)
        return pc.ParticipantsCalibration(**{**fields, "chi_square_p_values": chi_square})

    sbc = result(np.array([0.5, 0.02, 0.3]), np.array([0.4, 0.6, 0.01]))
    assert sbc.min_p == 0.01 and sbc.bonferroni_min_p == pytest.approx(0.06)
    assert result(np.full(3, 0.4), np.full(3, 0.9)).bonferroni_min_p == 1.0


def test_the_design_alternates_watched_and_own_trials_in_demonstrated_blocks():
    design = pc.bandit_design(num_participants=3, num_blocks=4, num_trials=6)
    trials = pc.design_trials(design)
    assert trials.shape == (3, 4, 6)
    assert trials.conditions == ("private", "demonstrator")
    np.testing.assert_array_equal(trials.block_conditions[0], [0, 1, 0, 1])
    np.testing.assert_array_equal(trials.watched[0, 1], [1, 0, 1, 0, 1, 0])
    assert trials.own[:, [0, 2]].all() and not trials.watched[:, [0, 2]].any()
    assert (trials.own ^ trials.watched).all()
    with pytest.raises(ValueError, match="some but not all"):
        pc.bandit_design(demonstrated_blocks=(0, 1, 2, 3))


@pytest.mark.slow  # 4000 prior draws of the model: seconds
def test_prior_draws_follow_the_models_prior():
    trials = pc.design_trials(pc.bandit_design(num_participants=4))
    draws = pc.draw_prior(trials, "goal_inference", jax.random.key(0), 4000)
    assert draws["mu_lambda_G"].shape == (4000, 1) and draws["z_alpha"].shape == (4000, 4)
    # the model's priors (models.participants): a KS test each at level 1e-4, seven
    # tests: a false-failure rate at most 7e-4 by the union bound
    expected = {
        "mu_alpha": stats.norm(0.0, 1.5),
        "sd_alpha": stats.halfnorm(scale=1.0),
        "mu_beta": stats.norm(1.5, 1.0),
        "sd_beta": stats.halfnorm(scale=1.0),
        "mu_lambda_G": stats.norm(0.0, 1.5),
        "sd_lambda_G": stats.halfnorm(scale=1.0),
        "z_lambda_G": stats.norm(0.0, 1.0),
    }
    for site, law in expected.items():
        assert stats.kstest(draws[site].ravel()[:4000], law.cdf).pvalue > 1e-4, site


@pytest.mark.slow  # compiles a simulation per learner
@pytest.mark.parametrize("learner", ["goal_inference", "value_shaping"])
def test_simulated_choices_have_the_models_likelihood_at_the_drawn_parameters(learner):
    """The parameters the simulation uses are the model's: at each prior draw, the
    simulated choices' log-probabilities per block are the model's block log-likelihood
    of the simulated data."""
    design = pc.bandit_design(num_participants=3, num_blocks=4, num_trials=8)
    template = pc.design_trials(design)
    draws = pc.draw_prior(template, learner, jax.random.key(1), 3)
    params = pc.block_parameters(draws, template, learner)
    simulated = pc.simulate(learner, params, design, jax.random.key(2))
    assert simulated.actions.shape == (3, 3, 4, 8)
    for j in range(3):
        trials = pc.simulated_trials(design, simulated, j)
        data, options = pc.model_options(trials, learner)
        sites = {k: v[j] for k, v in draws.items() if k.startswith(("mu_", "sd_", "z_", "theta_"))}
        model = handlers.condition(functools.partial(participants_model, **options), sites)
        trace = handlers.trace(handlers.seed(model, 0)).get_trace(data)
        np.testing.assert_allclose(
            trace["block_log_lik"]["value"], simulated.log_probs[j].sum(-1), rtol=1e-5, atol=1e-6
        )


@pytest.mark.slow
def test_a_few_simulations_compile_the_fit_once_and_repeat_with_the_seed():
    design = pc.bandit_design(num_participants=3, num_blocks=2, num_trials=6)
    sizes = dict(num_simulations=3, num_warmup=20, num_samples=20, num_chains=2)
    first = pc.calibrate_participants("goal_inference", design, seed=3, **sizes)
    assert first.traces <= 1  # 0 where an earlier test compiled this structure
    again = pc.calibrate_participants("goal_inference", design, seed=3, **sizes)
    assert again.traces == 0
    np.testing.assert_array_equal(first.ranks, again.ranks)
    np.testing.assert_array_equal(first.pit, again.pit)
    assert first.components == (
        "mu_alpha",
        "sd_alpha",
        "mu_beta",
        "sd_beta",
        "mu_lambda_G[demonstrator]",
        "sd_lambda_G",
    )
    assert first.ranks.shape == (3, 6)
    assert np.all((first.ranks >= 0) & (first.ranks <= first.num_kept[:, None]))
    assert np.all((first.pit > 0) & (first.pit < 1))
    assert 0.0 <= first.min_p <= first.bonferroni_min_p <= 1.0
