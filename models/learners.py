"""Trial-by-trial social learners: the log-likelihood of a participant's own choices.

Each learner keeps values ``Q[s, a]`` that start at ``q0`` in every block and moves the
chosen option's value toward the outcome it saw (Rescorla-Wagner, learning rate
``alpha``). The learners differ in what a watched demonstrator's choice ``a_d`` in
state ``s`` does:

* ``private`` -- nothing: the participant learns from its own outcomes alone.
* ``decision_biasing`` -- it biases the next own choice in ``s``: the policy
  ``pi = softmax(beta Q[s])`` at the moment of watching moves toward ``a_d``,
  ``pi <- pi + alpha_i (e_{a_d} - pi)``, and that biased policy is the next own
  choice's in ``s``.
* ``value_shaping`` -- it acts as a pseudo-reward: ``Q[s, a_d] <- Q[s, a_d] +
  alpha_i (1 - Q[s, a_d])``, the value moving toward the best outcome (1).
* ``goal_inference`` -- the paper's combiner (Eq. 1) with a Bayesian goal: the
  participant infers the demonstrator's reward ``r[s, .]`` from the choices it watched
  in ``s`` so far (Boltzmann-rational with rationality ``eta``, prior ``N(0, 1)`` on each
  option's reward) and chooses by ``softmax(beta Q*[s])`` with
  ``Q* = lambda_A Q_A + lambda_G Q_G`` (``+ lambda_E Q_E`` where the task has an
  observed effect), ``Q_A = Q`` its own learned values and ``Q_G`` the posterior-mean
  reward (:func:`goal_values`).

Scales: ``Q_A`` is in outcome units (outcomes 0/1: a probability of winning) and
``Q_G`` in units of the prior sd of the demonstrator's rewards; nothing is rescaled
per state, so a two-option utility keeps its magnitude (a min-max rescaling per state
would turn any two values into 0 and 1, keeping only their order). ``lambda`` then
weighs sources of fixed units, and ``beta`` is the choice's sensitivity to ``Q*``.

Every function here is pure JAX over one block, with no loop over its trials: the
delta-rule updates are affine maps of the values, so the values before every trial
are one associative scan (:func:`values_before`), and what a learner remembers of the
demonstrator (its counts, its latest watched choice) is a function of the data alone.
:func:`block_log_likelihood` is vmapped over blocks and participants by the callers,
so one compiled program serves every participant of a design.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "LEARNERS",
    "LearnerParams",
    "goal_values",
    "watched_counts",
    "values_before",
    "block_log_likelihood",
    "trial_log_likelihoods",
]

LEARNERS = ("private", "decision_biasing", "value_shaping", "goal_inference")

#: points of the quadrature of the two-option goal posterior (over the reward
#: difference, +-8 prior sds; the trapezoid rule's error is far below 1e-8 there)
_GRID = 801


class LearnerParams(NamedTuple):
    """One participant's parameters (scalars; those a learner does not use are ignored).

    Attributes:
        alpha: learning rate from own outcomes, in (0, 1).
        beta: choice sensitivity (inverse temperature), > 0.
        alpha_i: imitation rate (decision biasing, value shaping), in (0, 1).
        weights: ``[2]`` ``(lambda_A, lambda_G)`` on the simplex (goal inference).
        eta: the demonstrator's Boltzmann rationality assumed by goal inference, > 0.
    """

    alpha: jax.Array
    beta: jax.Array
    alpha_i: jax.Array = jnp.asarray(0.0)
    weights: jax.Array = jnp.asarray([1.0, 0.0])
    eta: jax.Array = jnp.asarray(1.0)


def goal_values(counts, eta) -> jax.Array:
    """Posterior-mean rewards of a two-option demonstrator, given its watched choices.

    The demonstrator chooses option ``a`` with probability ``softmax(eta r)_a``; the
    prior is ``r_a ~ N(0, 1)`` independently. The likelihood depends on ``d = r_1 -
    r_0`` alone (``~ N(0, 2)`` a priori) and the mean ``(r_0 + r_1) / 2`` stays at its
    prior mean 0, so ``E[r | counts] = (-E[d], E[d]) / 2``, with ``E[d]`` a
    one-dimensional integral computed by quadrature: exact to far below sampling error.

    Args:
        counts: ``[..., 2]`` how often each option was watched.
        eta: the demonstrator's rationality (broadcasts with ``counts[..., 0]``).

    Returns:
        ``[..., 2]`` posterior-mean rewards.
    """
    counts = jnp.asarray(counts, jnp.result_type(float))
    d = jnp.linspace(-8.0 * jnp.sqrt(2.0), 8.0 * jnp.sqrt(2.0), _GRID)
    eta = jnp.asarray(eta)[..., None]
    log_w = (
        counts[..., 1:2] * jax.nn.log_sigmoid(eta * d)
        + counts[..., 0:1] * jax.nn.log_sigmoid(-eta * d)
        - d**2 / 4.0
    )
    mean_d = jnp.sum(jax.nn.softmax(log_w, axis=-1) * d, axis=-1)
    return jnp.stack([-mean_d, mean_d], axis=-1) / 2.0


def watched_counts(states, actions, watched, num_states: int, num_actions: int) -> jax.Array:
    """``[T, A]`` how often each action was watched in trial ``t``'s state before ``t``."""
    seen = jax.nn.one_hot(actions, num_actions) * watched[:, None]  # [T, A]
    by_state = jax.nn.one_hot(states, num_states)[:, :, None] * seen[:, None, :]  # [T, S, A]
    before = jnp.cumsum(by_state, axis=0) - by_state
    return _at_own_state(before, states)


def _at_own_state(table, states) -> jax.Array:
    """``[T, A]`` rows ``table[t, states[t]]`` of a ``[T, S, A]`` table."""
    return jnp.take_along_axis(table, states[:, None, None], axis=1)[:, 0, :]


def _compose(first, second):
    """The affine map ``x -> c x + d`` of ``second`` after ``first`` (associative)."""
    (c1, d1), (c2, d2) = first, second
    return c2 * c1, c2 * d1 + d2


def values_before(rates, targets, q0) -> jax.Array:
    """``[T, S, A]`` values before each trial, from per-trial delta-rule updates.

    Trial ``t`` moves ``Q[s, a]`` toward ``targets[t, s, a]`` at rate ``rates[t, s, a]``
    (zero where it does not touch ``(s, a)``): ``Q <- (1 - rate) Q + rate target``, an
    affine map, so the values after every prefix of trials are an associative scan of
    the maps, ``log T`` deep instead of ``T`` sequential steps.
    """
    c, d = jax.lax.associative_scan(_compose, (1.0 - rates, rates * targets))
    after = c * q0 + d
    return jnp.concatenate([jnp.full_like(after[:1], q0), after[:-1]], axis=0)


def _last_before(mask, states) -> jax.Array:
    """``[T]`` the latest ``u < t`` with ``mask[u]`` in trial ``t``'s state (-1: none)."""
    times = jnp.arange(states.shape[0])
    earlier = (times[None, :] < times[:, None]) & (states[None, :] == states[:, None])
    return jnp.max(jnp.where(earlier & mask[None, :], times[None, :], -1), axis=1)


def trial_log_likelihoods(
    learner: str,
    params: LearnerParams,
    block,
    *,
    num_states: int,
    num_actions: int,
    q0: float = 0.5,
    q_goal=None,
) -> jax.Array:
    """``[T]`` log-probability of each own choice of one block (0 elsewhere).

    Args:
        learner: one of :data:`LEARNERS`.
        params: the participant's :class:`LearnerParams`.
        block: ``(states, actions, own, watched, outcomes, seen)``, each ``[T]``.
        num_states, num_actions: the task's sizes.
        q0: the values every block starts from.
        q_goal: ``[T, A]`` goal values of each trial, where they are known beforehand
            (``eta`` fixed: :func:`goal_values` of :func:`watched_counts`, computed once
            instead of at every evaluation); default computed from ``params.eta``.
    """
    if learner not in LEARNERS:
        raise ValueError(f"learner must be one of {LEARNERS}, got {learner!r}")
    if learner == "goal_inference" and num_actions != 2:
        raise ValueError(
            f"goal_inference's exact goal posterior is for two-option tasks, got "
            f"num_actions={num_actions}; for a general MDP fit the demonstrator's reward "
            f"with inference.fit and pass its posterior-mean values"
        )
    states, actions, own, watched, outcomes, seen = block
    dtype = jnp.result_type(float)
    touched = (
        jax.nn.one_hot(states, num_states, dtype=dtype)[:, :, None]
        * jax.nn.one_hot(actions, num_actions, dtype=dtype)[:, None, :]
    )  # [T, S, A]
    learn = (own & seen)[:, None, None] * touched
    rates = params.alpha * learn
    targets = jnp.broadcast_to(jnp.asarray(outcomes, dtype)[:, None, None], touched.shape)
    if learner == "value_shaping":  # a watched choice: a pseudo-reward of 1
        shaped = watched[:, None, None] * touched
        rates = rates + params.alpha_i * shaped
        targets = jnp.where(shaped > 0, 1.0, targets)
    q = _at_own_state(values_before(rates, targets, q0), states)  # [T, A]
    utility = q
    if learner == "goal_inference":
        if q_goal is None:
            counts = watched_counts(states, actions, watched, num_states, num_actions)
            q_goal = goal_values(counts, params.eta)
        utility = params.weights[0] * q + params.weights[1] * q_goal
    log_p = jax.nn.log_softmax(params.beta * utility, axis=-1)
    if learner == "decision_biasing":
        # the latest watched choice in the state since the last own one biases this one
        source = _last_before(watched, states)
        biased = (source > _last_before(own, states))[:, None]
        at = jnp.maximum(source, 0)
        pi = jax.nn.softmax(params.beta * q[at], axis=-1)
        moved = pi + params.alpha_i * (jax.nn.one_hot(actions[at], num_actions) - pi)
        log_p = jnp.where(biased, jnp.log(moved), log_p)
    chosen = jnp.take_along_axis(log_p, actions[:, None], axis=1)[:, 0]
    return jnp.where(own, chosen, 0.0)


def block_log_likelihood(learner: str, params: LearnerParams, block, **options) -> jax.Array:
    """The log-likelihood of one block's own choices (a scalar); options as
    :func:`trial_log_likelihoods`'."""
    return trial_log_likelihoods(learner, params, block, **options).sum()
