"""Simulated participants: the trial-by-trial learners of :mod:`models.learners` run
forward on a design, choosing and seeing outcomes.

What a recovery study, a posterior predictive check or simulation-based calibration
needs: the same learners as the likelihood -- the same per-trial step
(:func:`~models.learners.choice_log_probs`, :func:`~models.learners.remember`) -- with
each own choice and its outcome sampled, on a design that fixes
which trials are the participant's, which are watched and what the demonstrator chose.
The log-probability of each simulated choice is returned beside it, and equals the
likelihood's (:func:`~models.learners.trial_log_likelihoods`) on the simulated block.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from models.learners import (
    LearnerParams,
    Memory,
    check_learner,
    choice_log_probs,
    initial_memory,
    remember,
)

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
    win_probabilities = jnp.asarray(win_probabilities, jnp.result_type(float))
    num_states, num_actions = win_probabilities.shape
    check_learner(learner, num_actions)
    dtype = win_probabilities.dtype

    def step(memory: Memory, trial):
        s, is_own, is_watched, a_demo, u = trial
        log_p = choice_log_probs(learner, params, memory, s)
        # the choice by inverse CDF of one uniform, the outcome by another: one draw of
        # [T, 2] uniforms per block instead of a key split per trial, which vmapped
        # over draws, participants and blocks compiles many times slower
        chosen = jnp.sum(jnp.cumsum(jnp.exp(log_p))[:-1] < u[0])
        a = jnp.where(is_own, chosen, a_demo)
        at_s = jax.nn.one_hot(s, num_states, dtype=dtype)
        p_win = (at_s @ win_probabilities) @ jax.nn.one_hot(a, num_actions, dtype=dtype)
        won = (u[1] < p_win).astype(dtype)
        memory = remember(learner, params, memory, (s, a, is_own, is_watched, won, is_own))
        out = (a, jnp.where(is_own, won, 0.0), is_own, jnp.where(is_own, log_p[a], 0.0))
        return memory, out

    states = jnp.asarray(states)
    uniforms = jax.random.uniform(key, (states.shape[0], 2), dtype)
    trials = (
        states,
        jnp.asarray(own),
        jnp.asarray(watched),
        jnp.asarray(demonstrator_actions),
        uniforms,
    )
    start = initial_memory(num_states, num_actions, q0, dtype)
    _, (actions, outcomes, seen, log_probs) = jax.lax.scan(step, start, trials)
    return SimulatedBlock(actions, outcomes, seen, log_probs)
