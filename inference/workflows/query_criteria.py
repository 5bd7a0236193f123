"""Where to ask the demonstrator next: scores of the states from posterior draws.

Every criterion maps posterior draws to one score per state, ``[S]``; the learner
asks at the queryable state of highest score (:mod:`inference.workflows.active`). The draws
are action values ``Q_d [draws, S, A]`` of reward draws ``r_d`` (from
:func:`inference.workflows.predictive.q_value_draws`), and for the value at risk the values
``V^pi_d [draws, S]`` of the learner's current policy under each draw
(:func:`policy_values`). All are pure ``jax.numpy`` functions (``jit``/``vmap`` them).

* :func:`random_scores` -- the baseline: i.i.d. uniform scores, so the best state
  is uniform among the queryable ones.
* :func:`greedy_action_entropy` -- *active sampling* (Lopes, Melo & Montesano,
  ECML PKDD 2009): the entropy of the posterior distribution of the greedy action,
  ``H_x = -sum_a p(a | x) log p(a | x)`` with ``p(a | x) = P(a optimal at x | H)``
  (:func:`inference.workflows.predictive.greedy_policy_predictive`, ties split evenly). Lopes
  et al. score a state by the mean entropy of histograms of each action's (soft)
  policy probability over the draws; the greedy action's distribution is the same
  idea for a learner that acts greedily, and needs no bins.
* :func:`value_at_risk` -- the *value at risk of the expected value difference*
  (Brown, Cui & Niekum, "Risk-Aware Active Inverse Reinforcement Learning", CoRL
  2018, their ActiveVaR): for a start state ``x`` the expected value difference of
  the learner's policy ``pi`` under draw ``d`` is the value it loses against the
  draw's optimal policy, ``EVD_d(x) = V*_d(x) - V^pi_d(x) >= 0``; the score is its
  ``alpha``-quantile over the draws (``alpha = 0.95`` as in their experiments),
  the loss the learner risks, with probability ``1 - alpha``, by acting from ``x``.
  They query the state of highest ``alpha``-VaR; so does this.
* :func:`information_gain` -- the expected information gain about the optimal
  action (BALD, Houlsby et al. 2011): ``H[E_d p_d(. | x)] - E_d H[p_d(. | x)]``, the
  mutual information between the reward and the answer at ``x``. With each draw's
  *greedy* indicator (ties split) as ``p_d`` the second term is zero almost surely
  and the criterion is the greedy-action entropy again. Here ``p_d`` is the
  Boltzmann policy ``softmax(eta Q_d(x, .))``, the distribution of the answer the
  demonstrator gives at ``x`` if ``r_d`` is its reward: the score is then exactly
  the expected information the answer brings about the reward (estimated from the
  draws), and it is low where the draws agree *or* where the demonstrator's answer
  would be noise under every draw.

Entropies are in nats, with ``0 log 0 = 0``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from inference.workflows.predictive import greedy_policy_predictive
from models.mdp import MDP
from models.planning import policy_evaluation

__all__ = [
    "CRITERIA",
    "VAR_LEVEL",
    "entropy",
    "random_scores",
    "greedy_action_entropy",
    "policy_values",
    "value_at_risk",
    "information_gain",
]

CRITERIA = ("random", "active-sampling", "value-at-risk", "information-gain")
"""The criteria's names, in the order :func:`inference.workflows.active.criterion_index` numbers
them."""

VAR_LEVEL = 0.95
"""Default ``alpha`` of :func:`value_at_risk` (Brown, Cui & Niekum's)."""


def entropy(probs, axis: int = -1):
    """``-sum p log p`` along ``axis`` (nats; ``0 log 0 = 0``)."""
    probs = jnp.asarray(probs)
    safe = jnp.where(probs > 0, probs, 1.0)
    return -jnp.sum(jnp.where(probs > 0, probs * jnp.log(safe), 0.0), axis=axis)


def random_scores(key, num_states: int):
    """``[S]`` i.i.d. ``Uniform(0, 1)`` scores: the random baseline."""
    return jax.random.uniform(key, (num_states,))


def greedy_action_entropy(q_values, atol: float = 1e-6):
    """``[S]`` entropy of the posterior distribution of the greedy action (active sampling).

    Args:
        q_values: ``[draws, S, A]`` action values of posterior draws.
        atol: actions within ``atol`` of a draw's best count as optimal (ties split).
    """
    return entropy(greedy_policy_predictive(q_values, atol))


def policy_values(mdp: MDP, rewards, policy):
    """``[draws, S]`` values ``V^pi_d`` of a deterministic ``policy`` under every reward draw.

    Args:
        mdp: the world the learner acts in.
        rewards: ``[draws, S]`` (or ``[draws, S, A]``) reward draws.
        policy: ``[S]`` action per state.
    """
    one_hot = jax.nn.one_hot(policy, mdp.num_actions, dtype=jnp.asarray(rewards).dtype)
    return jax.vmap(lambda r: policy_evaluation(mdp, r, one_hot))(rewards)


def value_at_risk(q_values, values_of_policy, alpha: float = VAR_LEVEL):
    """``[S]`` ``alpha``-quantile over draws of ``EVD_d(x) = V*_d(x) - V^pi_d(x)``.

    Args:
        q_values: ``[draws, S, A]`` action values of posterior draws (``V*_d = max_a Q_d``).
        values_of_policy: ``[draws, S]`` values of the learner's policy under each draw
            (:func:`policy_values`).
        alpha: the quantile level in ``[0, 1]``; the quantile interpolates linearly
            between order statistics (NumPy's default method).

    The difference is clipped at 0: ``V*_d`` comes from value iteration, which stops
    at its tolerance, and a policy cannot beat the optimum.
    """
    loss = jnp.maximum(jnp.max(q_values, axis=-1) - values_of_policy, 0.0)
    return jnp.quantile(loss, alpha, axis=0)


def information_gain(q_values, eta):
    """``[S]`` expected information gain of the Boltzmann answer about the reward.

    ``H[mean_d softmax(eta Q_d(x, .))] - mean_d H[softmax(eta Q_d(x, .))]``.

    Args:
        q_values: ``[draws, S, A]`` action values of posterior draws.
        eta: the demonstrator's confidence (the likelihood's ``eta``).
    """
    answers = jax.nn.softmax(eta * jnp.asarray(q_values), axis=-1)  # [draws, S, A]
    return entropy(jnp.mean(answers, axis=0)) - jnp.mean(entropy(answers), axis=0)
