"""Gridworld construction and Boltzmann rollouts."""

import jax
import numpy as np
import pytest

from models.worlds.gridworld import gridworld, rollout


def test_gridworld_transitions_follow_the_specification():
    mdp = gridworld(3, slip=0.1)
    probs = np.asarray(mdp.probs)
    # from the top-left corner, "right" reaches (0, 1) with 0.9 + 0.02
    np.testing.assert_allclose(probs[2, 0, 1], 0.92)
    # stay, up and left all leave the agent in the corner: 3 x 0.02
    np.testing.assert_allclose(probs[2, 0, 0], 0.06)
    np.testing.assert_allclose(probs[2, 0, 3], 0.02)  # down's target
    absorbing = gridworld(3, absorbing_goal=2)
    np.testing.assert_allclose(np.asarray(absorbing.probs)[:, 2, 9], 1.0)
    np.testing.assert_allclose(np.asarray(absorbing.probs)[:, 9, 9], 1.0)


@pytest.mark.slow  # a statistical run: frequencies of many simulated draws
@pytest.mark.parametrize("sparse", [False, True])
def test_rollout_draws_successors_with_their_probabilities(sparse):
    mdp = gridworld(3, sparse=sparse)
    q = np.zeros((9, 5))
    q[4, 2] = 100.0  # in the centre the agent always goes right
    n = 20000
    keys = jax.random.split(jax.random.key(0), n)
    states, actions = jax.vmap(lambda k: rollout(k, mdp, q, 1.0, 4, 2))(keys)
    assert np.all(np.asarray(actions[:, 0]) == 2)
    freq = np.bincount(np.asarray(states[:, 1]), minlength=9) / n
    expected = np.asarray(gridworld(3).probs)[2, 4]
    tolerance = 4 * np.sqrt(expected * (1 - expected) / n) + 1e-12
    assert np.all(np.abs(freq - expected) <= tolerance), (freq, expected)
