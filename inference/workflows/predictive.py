"""Posterior predictives of a fitted reward: the demonstrator's actions and the greedy policy.

The demonstrator's: the model says each demonstrated action is drawn from the
Boltzmann policy ``softmax(eta Q_r(x, .))``, so a replicated demonstration at the
observed states ``x_i`` draws, for each posterior draw ``(r, eta)``, one action
``a ~ softmax(eta Q_r(x_i, .))`` per pair. Set beside the observed actions, the
replicates check the model against its own data (a posterior predictive check); their
probabilities averaged over the draws are the posterior predictive policy
``E_{r, eta}[softmax(eta Q_r(x, .))]``.

The greedy policy's: a learner that acts on a reward posterior acts on its greedy
policy, and a learner that asks where it is unsure needs to know, state by state, how
the posterior splits between the actions that could be optimal. Both come from the
draws' action values:
``P(a optimal at x | H) = E_r[ 1{a in argmax_b Q_r(x, b)} / |argmax_b Q_r(x, b)| ]``,
ties split evenly so that every state's row sums to one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from models.birl import BIRLProblem
from models.likelihood import boltzmann_log_policy
from models.mdp import MDP
from models.planning import optimal_actions

__all__ = [
    "q_value_draws",
    "boltzmann_policy_draws",
    "boltzmann_policy_predictive",
    "replicated_actions",
    "greedy_policy_draws",
    "greedy_policy_predictive",
]


@jax.jit
def q_value_draws(problem: BIRLProblem, theta, mdp: MDP):
    """``[draws, S, A]`` action values of every draw ``theta [draws, ...]`` planned in ``mdp``.

    ``lax.map`` rather than ``vmap``: a draw's value iteration holds ``[S, A]`` and
    its iterates, and thousands of draws at once would hold them all.
    """
    return jax.lax.map(lambda t: problem.solve(t, mdp).q_values, theta)


def boltzmann_policy_draws(q_values, eta):
    """``[draws, S, A]`` each draw's Boltzmann policy ``softmax(eta Q_r(x, .))``.

    Args:
        q_values: ``[draws, S, A]`` action values of posterior draws.
        eta: ``[draws]`` their confidences (a fixed ``eta`` repeated).
    """
    return jnp.exp(jax.vmap(boltzmann_log_policy)(q_values, eta))


def boltzmann_policy_predictive(q_values, eta):
    """``[S, A]`` posterior predictive policy: the Boltzmann policy averaged over draws.

    The probability that the demonstrator, were the posterior right, picks each action
    in each state. Args as :func:`boltzmann_policy_draws`.
    """
    return jnp.mean(boltzmann_policy_draws(q_values, eta), axis=0)


@jax.jit
def replicated_actions(key, q_values, eta, states):
    """``[draws, n]`` one replicated demonstration per draw, at the observed states.

    Draw ``d`` picks ``a_i ~ softmax(eta_d Q_d(x_i, .))`` at every state ``x_i``, with
    its own key (split from ``key``), so the replicates are independent given the draws.

    Args:
        key: PRNG key.
        q_values: ``[draws, S, A]`` action values of posterior draws.
        eta: ``[draws]`` their confidences.
        states: ``[n]`` the demonstration's states.
    """

    def one(key, q_values, eta):
        return jax.random.categorical(key, boltzmann_log_policy(q_values, eta)[states])

    keys = jax.random.split(key, q_values.shape[0])
    return jax.vmap(one)(keys, q_values, eta).astype(jnp.int32)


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
