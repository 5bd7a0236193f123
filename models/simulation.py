"""Simulated participants: the trial-by-trial learners of :mod:`models.learners` run
forward on a design, choosing and seeing outcomes.

What a recovery study, a posterior predictive check or simulation-based calibration
needs: the same learners as the likelihood, sampled one trial after another (a choice
depends on the outcomes before it, so this is a ``lax.scan``), on a design that fixes
which trials are the participant's, which are watched and what the demonstrator chose.
The log-probability of each simulated choice is returned beside it, and equals the
likelihood's (:func:`~models.learners.trial_log_likelihoods`) on the simulated block.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from models.learners import LEARNERS, LearnerParams, goal_values

__all__ = ["SimulatedBlock", "simulate_block"]


class SimulatedBlock(NamedTuple):
    """One simulated block, each field ``[T]``.

    Attributes:
        actions: the action of each trial (the demonstrator's where watched).
        outcomes: the outcome the participant saw (0 where none).
        seen: an outcome was seen (own trials).
        log_probs: the log-probability of each own choice (0 elsewhere).
    """

    actions: jax.Array
    outcomes: jax.Array
    seen: jax.Array
    log_probs: jax.Array


class _Memory(NamedTuple):
    q: jax.Array  # [S, A]
    biased: jax.Array  # [S, A] decision biasing's policy after a watched choice
    pending: jax.Array  # [S] a biased policy waits for the next own choice
    counts: jax.Array  # [S, A] watched choices


def simulate_block(
    learner: str,
    params: LearnerParams,
    key,
    states,
    own,
    watched,
    demonstrator_actions,
    win_probabilities,
    *,
    q0: float = 0.5,
) -> SimulatedBlock:
    """Run ``learner`` through one block of a design.

    Args:
        learner: one of :data:`~models.learners.LEARNERS`.
        params: the participant's :class:`~models.learners.LearnerParams`.
        key: PRNG key.
        states: ``[T]`` state of each trial.
        own, watched: ``[T]`` bool, the participant chooses / watches the demonstrator.
        demonstrator_actions: ``[T]`` the demonstrator's action where watched.
        win_probabilities: ``[S, A]`` probability that an action's outcome is 1 (else 0).
        q0: the values the block starts from.
    """
    if learner not in LEARNERS:
        raise ValueError(f"learner must be one of {LEARNERS}, got {learner!r}")
    win_probabilities = jnp.asarray(win_probabilities, jnp.result_type(float))
    num_states, num_actions = win_probabilities.shape
    dtype = win_probabilities.dtype

    def step(memory: _Memory, trial):
        s, is_own, is_watched, a_demo, key = trial
        key_choice, key_outcome = jax.random.split(key)
        utility = memory.q[s]
        if learner == "goal_inference":
            q_goal = goal_values(memory.counts[s], params.eta)
            utility = params.weights[0] * memory.q[s] + params.weights[1] * q_goal
        log_p = jax.nn.log_softmax(params.beta * utility)
        if learner == "decision_biasing":
            log_p = jnp.where(memory.pending[s], jnp.log(memory.biased[s]), log_p)
        choice = jax.random.categorical(key_choice, log_p)
        a = jnp.where(is_own, choice, a_demo)
        won = jax.random.bernoulli(key_outcome, win_probabilities[s, a]).astype(dtype)
        q = memory.q.at[s, a].add(jnp.where(is_own, params.alpha * (won - memory.q[s, a]), 0.0))
        biased, pending = memory.biased, memory.pending.at[s].set(memory.pending[s] & ~is_own)
        if learner == "decision_biasing":
            pi = jax.nn.softmax(params.beta * memory.q[s])
            moved = pi + params.alpha_i * (jax.nn.one_hot(a, num_actions, dtype=dtype) - pi)
            biased = biased.at[s].set(jnp.where(is_watched, moved, biased[s]))
            pending = pending.at[s].set(pending[s] | is_watched)
        if learner == "value_shaping":
            q = q.at[s, a].add(jnp.where(is_watched, params.alpha_i * (1.0 - q[s, a]), 0.0))
        counts = memory.counts.at[s, a].add(jnp.where(is_watched, 1.0, 0.0))
        out = (a, jnp.where(is_own, won, 0.0), is_own, jnp.where(is_own, log_p[a], 0.0))
        return _Memory(q, biased, pending, counts), out

    start = _Memory(
        q=jnp.full((num_states, num_actions), q0, dtype),
        biased=jnp.full((num_states, num_actions), 1.0 / num_actions, dtype),
        pending=jnp.zeros(num_states, bool),
        counts=jnp.zeros((num_states, num_actions), dtype),
    )
    states = jnp.asarray(states)
    keys = jax.random.split(key, states.shape[0])
    trials = (
        states,
        jnp.asarray(own),
        jnp.asarray(watched),
        jnp.asarray(demonstrator_actions),
        keys,
    )
    _, (actions, outcomes, seen, log_probs) = jax.lax.scan(step, start, trials)
    return SimulatedBlock(actions, outcomes, seen, log_probs)
