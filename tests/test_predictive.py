"""Posterior predictives (the greedy policy's, the demonstrator's actions) against NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import THREE_STATE_TRANSITIONS, numpy_policy_iteration, random_mdp_arrays

from inference import NUTS, Diagonal, Posterior, Rewards, fit
from inference.workflows.predictive import greedy_policy_draws, greedy_policy_predictive
from models import MDP, BIRLProblem, Demonstration


def test_ties_are_split_evenly_and_rows_sum_to_one():
    q = jnp.asarray([[[1.0, 1.0, 0.0], [0.0, 2.0, 1.0]], [[0.0, 1.0, 0.0], [3.0, 3.0, 3.0]]])
    draws = np.asarray(greedy_policy_draws(q))
    np.testing.assert_allclose(draws[0], [[0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(draws[1], [[0.0, 1.0, 0.0], [1 / 3, 1 / 3, 1 / 3]])
    predictive = np.asarray(greedy_policy_predictive(q))
    np.testing.assert_allclose(predictive, [[0.25, 0.75, 0.0], [1 / 6, 2 / 3, 1 / 6]])
    np.testing.assert_allclose(predictive.sum(-1), 1.0)


@pytest.mark.slow  # a fitted posterior: seconds
def test_posterior_greedy_predictive_matches_numpy_policy_iteration():
    mdp = MDP(THREE_STATE_TRANSITIONS, discount=0.9)
    demo = Demonstration(mdp, states=[0, 1, 2], actions=[1, 1, 0])
    posterior = fit(
        mdp, demo, dist.Normal(0.0, 1.0), eta=2.0, kernel=NUTS(),
        num_warmup=100, num_samples=100, num_chains=1, seed=3,
    )  # fmt: skip
    rewards = posterior.reward_samples()
    expected = np.zeros((3, 2))
    for reward in rewards:
        _, q, _ = numpy_policy_iteration(np.asarray(THREE_STATE_TRANSITIONS), reward, 0.9)
        best = np.isclose(q, q.max(1, keepdims=True), atol=1e-6, rtol=0)
        expected += best / best.sum(1, keepdims=True)
    expected /= len(rewards)
    # value iteration stops at its tolerance, so a draw within it of a tie may differ
    np.testing.assert_allclose(posterior.greedy_policy_predictive(), expected, atol=0.02)
    q_draws = posterior.q_value_samples()
    assert q_draws.shape == (len(rewards), 3, 2)


# -- the posterior predictive of the demonstrator's actions ------------------------------------


def _posterior_of_draws(problem, demo, reward, eta=None):
    """A :class:`Posterior` holding given draws ``reward [chains, draws, S]`` (and ``eta``).

    The predictive is a function of the draws alone, whatever sampled them: prior draws
    make the test independent of any sampler.
    """
    samples = {"reward": np.asarray(reward)}
    if eta is not None:
        samples["eta"] = np.asarray(eta)
    flat = {k: jnp.asarray(v.reshape((-1,) + v.shape[2:])) for k, v in samples.items()}
    pointwise = jax.vmap(lambda p: problem.pointwise_log_likelihood(p, demo))(flat)
    shape = samples["reward"].shape[:2]
    return Posterior(
        problem, demo, NUTS(), Rewards(), Diagonal(), samples, {},
        np.asarray(pointwise).reshape(shape + (len(demo),)),
    )  # fmt: skip


#: three states and four actions (with two ArviZ's plots would take the actions as binary,
#: and with three its rootogram takes its own table's axes as chains and draws)
FOUR_ACTIONS = random_mdp_arrays(np.random.default_rng(2), 3, 4)


@pytest.fixture(scope="module")
def latent_eta_posterior():
    mdp = MDP(FOUR_ACTIONS, discount=0.9)
    demo = Demonstration(mdp, states=[0, 1, 1, 2, 2, 2], actions=[1, 2, 0, 3, 1, 2])
    problem = BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta_prior=dist.Gamma(2.0, 1.0))
    rng = np.random.default_rng(5)
    reward = rng.normal(size=(2, 500, 3))
    eta = rng.gamma(2.0, 1.0, size=(2, 500))
    return _posterior_of_draws(problem, demo, reward, eta)


def _exact_boltzmann(posterior):
    """``[draws, S, A]`` each draw's ``softmax(eta Q_r)`` by NumPy policy iteration."""
    probs = FOUR_ACTIONS
    rewards, etas = posterior.reward_samples(), posterior.eta_samples()
    out = []
    for reward, eta in zip(rewards, etas):
        _, q, _ = numpy_policy_iteration(probs, reward, 0.9)
        logits = eta * q
        p = np.exp(logits - logits.max(1, keepdims=True))
        out.append(p / p.sum(1, keepdims=True))
    return np.asarray(out)


def test_replicated_action_frequencies_match_the_boltzmann_probabilities(latent_eta_posterior):
    post = latent_eta_posterior
    exact = _exact_boltzmann(post)  # [draws, S, A]
    # value iteration stops at its tolerance; the probabilities agree far below the MCSE
    np.testing.assert_allclose(post.boltzmann_policy_predictive(), exact.mean(0), atol=1e-4)
    actions = post.replicated_actions(seed=11).reshape(-1, len(post.demonstration))
    states = np.asarray(post.demonstration.states)
    for state in np.unique(states):
        at = actions[:, states == state]  # replicates of every pair at this state
        p = exact[:, state, :]  # [draws, A]; each pair's replicate of draw d has p[d]
        for action in range(4):
            frequency = np.mean(at == action)
            expected = p[:, action].mean()
            # replicates are independent given the draws: Var = sum_d,i p(1 - p) / N^2
            mcse = np.sqrt(at.shape[1] * np.sum(p[:, action] * (1 - p[:, action]))) / at.size
            assert abs(frequency - expected) < 4.0 * mcse, (state, action, frequency, expected)


def test_replicates_are_seeded_and_shaped_as_the_observed_actions(latent_eta_posterior):
    post = latent_eta_posterior
    a, b = post.replicated_actions(seed=3), post.replicated_actions(seed=3)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (2, 500, 6) and a.dtype == np.int32
    assert not np.array_equal(a, post.replicated_actions(seed=4))
    with pytest.raises(ValueError, match="seed"):
        post.replicated_actions(seed=-1)
    assert post.posterior_predictive is None  # a fit does not make them unasked
    assert "posterior_predictive" not in post.idata.children
    tree = post.with_posterior_predictive(seed=3).idata
    predictive, observed = tree["posterior_predictive"]["actions"], tree["observed_data"]["actions"]
    assert predictive.dims == ("chain", "draw", "pair") and observed.dims == ("pair",)
    np.testing.assert_array_equal(predictive.values, a)
    np.testing.assert_array_equal(predictive["pair"].values, np.arange(6))
    assert tree["log_likelihood"]["actions"].dims == ("chain", "draw", "pair")


def test_log_prior_group_sums_to_the_problem_log_prior(latent_eta_posterior):
    post = latent_eta_posterior
    group = post.idata["log_prior"]
    assert set(group.data_vars) == {"reward", "eta"}
    assert group["reward"].dims == ("chain", "draw")
    params = {k: jnp.asarray(v) for k, v in post.param_samples().items()}
    total = np.asarray(jax.vmap(post.problem.log_prior)(params))
    np.testing.assert_allclose((group["reward"] + group["eta"]).values.ravel(), total)
    reward = post.reward_samples()
    expected = -0.5 * np.sum(reward**2, axis=1) - 1.5 * np.log(2 * np.pi)  # N(0, 1)^3
    np.testing.assert_allclose(group["reward"].values.ravel(), expected)


def test_arviz_predictive_checks_run_on_the_datatree(latent_eta_posterior):
    import warnings

    import arviz_plots as azp
    import arviz_stats as azs
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tree = latent_eta_posterior.with_posterior_predictive(seed=0).idata
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "DataTree.ds is deprecated", FutureWarning)
        pit = azs.loo_pit(tree)["actions"].values
        assert pit.shape == (6,) and np.all((pit > 0) & (pit < 1))
        # discrete actions: the PIT of a tie is spread uniformly over the tie (randomised)
        assert len(np.unique(np.round(pit, 12))) == 6
        for plot in (
            lambda: azp.plot_ppc_rootogram(tree, backend="matplotlib"),
            lambda: azp.plot_ppc_dist(tree, kind="ecdf", backend="matplotlib"),
            lambda: azp.plot_loo_pit(tree, method="prit_c", backend="matplotlib"),
        ):
            plot()
            plt.close("all")
