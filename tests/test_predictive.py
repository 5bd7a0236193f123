"""The greedy policy's posterior predictive against an independent NumPy solver."""

import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from conftest import THREE_STATE_TRANSITIONS, numpy_policy_iteration

from inference import NUTS, fit
from inference.predictive import greedy_policy_draws, greedy_policy_predictive
from models import MDP, Demonstration


def test_ties_are_split_evenly_and_rows_sum_to_one():
    q = jnp.asarray([[[1.0, 1.0, 0.0], [0.0, 2.0, 1.0]], [[0.0, 1.0, 0.0], [3.0, 3.0, 3.0]]])
    draws = np.asarray(greedy_policy_draws(q))
    np.testing.assert_allclose(draws[0], [[0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(draws[1], [[0.0, 1.0, 0.0], [1 / 3, 1 / 3, 1 / 3]])
    predictive = np.asarray(greedy_policy_predictive(q))
    np.testing.assert_allclose(predictive, [[0.25, 0.75, 0.0], [1 / 6, 2 / 3, 1 / 6]])
    np.testing.assert_allclose(predictive.sum(-1), 1.0)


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
