"""Posterior predictives of a fitted reward: the greedy policy's.

A learner that acts on a reward posterior acts on its greedy policy, and a learner
that asks where it is unsure needs to know, state by state, how the posterior splits
between the actions that could be optimal. Both come from the draws' action values:
``P(a optimal at x | H) = E_r[ 1{a in argmax_b Q_r(x, b)} / |argmax_b Q_r(x, b)| ]``,
ties split evenly so that every state's row sums to one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from models.birl import BIRLProblem
from models.mdp import MDP
from models.planning import optimal_actions

__all__ = ["q_value_draws", "greedy_policy_draws", "greedy_policy_predictive"]


@jax.jit
def q_value_draws(problem: BIRLProblem, theta, mdp: MDP):
    """``[draws, S, A]`` action values of every draw ``theta [draws, ...]`` planned in ``mdp``.

    ``lax.map`` rather than ``vmap``: a draw's value iteration holds ``[S, A]`` and
    its iterates, and thousands of draws at once would hold them all.
    """
    return jax.lax.map(lambda t: problem.solve(t, mdp).q_values, theta)


def greedy_policy_draws(q_values, atol: float = 1e-6):
    """``[..., S, A]`` each draw's greedy policy as probabilities (ties split evenly).

    Args:
        q_values: ``[..., S, A]`` action values.
        atol: actions within ``atol`` of a state's best value count as optimal.
    """
    optimal = optimal_actions(q_values, atol).astype(jnp.result_type(float))
    return optimal / jnp.sum(optimal, axis=-1, keepdims=True)


def greedy_policy_predictive(q_values, atol: float = 1e-6):
    """``[S, A]`` posterior probability that each action is optimal in each state.

    Args:
        q_values: ``[draws, S, A]`` action values of posterior draws.
        atol: actions within ``atol`` of a state's best value count as optimal.
    """
    return jnp.mean(greedy_policy_draws(q_values, atol), axis=0)
