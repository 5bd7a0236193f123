"""The sensitivity experiment's helpers: power-scaling, PSIS-LOO tables, their inputs."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import random_mdp_arrays

from experiments import sensitivity
from inference import NUTS, Diagonal, Posterior, Rewards
from inference.workflows.predictive import q_value_draws
from models import MDP, BIRLProblem, Demonstration

FOUR_ACTIONS = random_mdp_arrays(np.random.default_rng(7), 3, 4)


def _posterior(
    prior, demo_actions=(1, 2, 0, 3, 1, 2), eta=2.0, seed=0, draws=250, reward_model=None
):
    """A :class:`Posterior` holding prior draws: what the helpers compute is a function of
    the draws and their densities alone, whatever sampled them."""
    mdp = MDP(FOUR_ACTIONS, discount=0.9)
    demo = Demonstration(mdp, states=[0, 1, 1, 2, 2, 2], actions=list(demo_actions))
    problem = BIRLProblem(mdp, prior, eta=eta, reward_model=reward_model)
    theta = problem.prior.sample(jax.random.key(seed), (2 * draws,))
    # the same function and shapes as Posterior.q_value_samples: compiled once per prior
    q_values = np.asarray(q_value_draws(problem, theta, mdp))
    log_policy = np.asarray(jax.nn.log_softmax(eta * q_values, axis=-1))
    pointwise = log_policy[:, np.asarray(demo.states), np.asarray(demo.actions)]
    return Posterior(
        problem, demo, NUTS(), Rewards(), Diagonal(),
        {"reward": np.asarray(theta).reshape((2, draws) + problem.reward_model.param_shape)}, {},
        pointwise.reshape(2, draws, len(demo)),
    )  # fmt: skip


def test_precise_log_likelihood_is_the_likelihood_without_rounding():
    post = _posterior(dist.Normal(0.0, 1.0))
    precise = sensitivity.precise_log_likelihood(post)
    # float64 here: the two agree to value iteration's tolerance
    np.testing.assert_allclose(precise, post.pointwise_log_likelihood, atol=1e-5)
    # a nearly certain action: float32 rounds log(1 - 1e-9) to 0, the precise form does not
    q = np.array([[0.0, 20.0]])
    big = jax.nn.log_softmax(jnp.asarray(q, jnp.float32) * 1.04)[0, 1]
    assert float(big) == 0.0
    post = _posterior(dist.Normal(0.0, 1.0), eta=60.0)
    assert np.all(sensitivity.precise_log_likelihood(post) < 0)


def test_sensitivity_rows_are_arviz_psense_and_a_flat_prior_is_insensitive():
    import arviz_stats as azs

    post = _posterior(dist.Normal(0.0, 0.5))
    rows = sensitivity.sensitivity_rows(post, "normal", "test")
    assert [r["component"] for r in rows] == ["0", "1", "2"]
    with sensitivity._quiet_arviz():
        tree = sensitivity.checked_tree(post)
        prior = azs.psense(tree, var_names=["reward"], group="prior")["reward"].values
        likelihood = azs.psense(tree, var_names=["reward"], group="likelihood")["reward"].values
    np.testing.assert_allclose([r["prior_sensitivity_cjs"] for r in rows], prior)
    np.testing.assert_allclose([r["likelihood_sensitivity_cjs"] for r in rows], likelihood)
    # the draws are the prior's: scaling the prior moves them, scaling the likelihood less
    assert min(prior) > sensitivity.THRESHOLD
    flat = sensitivity.sensitivity_rows(_posterior(dist.Uniform(-1.0, 1.0)), "uniform")
    assert [r["prior_sensitivity_cjs"] for r in flat] == [0.0, 0.0, 0.0]
    assert {r["diagnosis"] for r in flat} <= {"ok"}
    assert sensitivity._diagnosis(0.1, 0.1) == "potential prior-data conflict"
    assert sensitivity._diagnosis(0.1, 0.01) == "potential strong prior / weak likelihood"
    overview = sensitivity.psense_overview(rows + flat)
    assert [o["components"] for o in overview] == [3, 3]


def test_sensitivity_rows_of_a_state_action_reward_name_both_coordinates():
    import arviz_stats as azs

    from models import StateActionReward

    post = _posterior(dist.Normal(0.0, 0.5), reward_model=StateActionReward(3, 4))
    rows = sensitivity.sensitivity_rows(post, "normal", "test")
    assert [r["component"] for r in rows] == [f"{x},{a}" for x in range(3) for a in range(4)]
    with sensitivity._quiet_arviz():
        tree = sensitivity.checked_tree(post)
        prior = azs.psense(tree, var_names=["reward"], group="prior")["reward"].values
    np.testing.assert_allclose([r["prior_sensitivity_cjs"] for r in rows], prior.ravel())


def test_loo_rows_rank_models_of_one_demonstration():
    import arviz_stats as azs

    models = {
        "normal": _posterior(dist.Normal(0.0, 1.0), seed=1),
        "eta=0.1": _posterior(dist.Normal(0.0, 1.0), eta=0.1, seed=2),
    }
    rows = sensitivity.loo_rows(models, "eta", "test")
    assert sorted(r["rank"] for r in rows) == [0, 1]
    assert abs(sum(r["weight_fraction"] for r in rows) - 1.0) < 1e-9
    for row in rows:
        with sensitivity._quiet_arviz(), warnings.catch_warnings():
            warnings.filterwarnings("ignore", "Estimated shape parameter of Pareto")
            loo = azs.loo(sensitivity.checked_tree(models[row["model"]]), pointwise=True)
        assert row["elpd_loo_nats"] == pytest.approx(float(loo.elpd))
        assert row["max_pareto_k"] == pytest.approx(float(np.max(loo.pareto_k)))
        assert set(row) == set(sensitivity.LOO_COLUMNS)
    for row in rows:  # the fit's own diagnosis, or "ok"
        problems = models[row["model"]].diagnostics(warn=False).problems
        assert row["convergence"] == ("; ".join(problems) or "ok")
    stuck = _posterior(dist.Normal(0.0, 1.0), seed=3)
    stuck.samples["reward"] = stuck.samples["reward"] + np.array([[[0.0]], [[3.0]]])  # chain 2 away
    flagged = {r["model"]: r for r in sensitivity.loo_rows({**models, "stuck": stuck})}
    assert flagged["stuck"]["convergence"].startswith("R-hat")
    other = {"a": models["normal"], "b": _posterior(dist.Normal(0.0, 1.0), (0, 0, 0, 0, 0, 0))}
    with pytest.raises(ValueError, match="one demonstration"):
        sensitivity.loo_rows(other)


def test_bad_settings_and_missing_replicates_raise():
    with pytest.raises(ValueError, match="worlds"):
        sensitivity.SensitivityConfig(worlds=("moon",))
    with pytest.raises(ValueError, match="eta"):
        sensitivity.SensitivityConfig(eta=0.0)
    with pytest.raises(ValueError, match="other_etas"):
        sensitivity.SensitivityConfig(other_etas=(1.0, -2.0))
    with pytest.raises(ValueError, match="num_samples"):
        sensitivity.SensitivityConfig(num_samples=0)
    with pytest.raises(ValueError, match="world"):
        sensitivity.outputs("moon")
    with pytest.raises(ValueError, match="one seed per model"):
        sensitivity.fit_models(None, None, {"a": {}}, kernel=NUTS(), seeds=[])
    post = _posterior(dist.Normal(0.0, 1.0))
    with pytest.raises(ValueError, match="with_posterior_predictive"):
        sensitivity.ppc_figure(post)
    with pytest.raises(ValueError, match="with_posterior_predictive"):
        sensitivity.loo_pit_figure(post)
    specs = sensitivity.model_specs(sensitivity.SensitivityConfig(), 3)
    assert list(specs) == [
        "uniform", "normal", "laplace", "goal", "uniform eta=1", "uniform eta=20",
        "uniform eta latent",
    ]  # fmt: skip
    assert [n for n, s in specs.items() if "prior" in s["comparisons"]] == list(specs)[:4]
