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

Every learner is one per-trial step, :func:`choice_log_probs` then :func:`remember`,
over a small :class:`Memory` (values, decision biasing's pending policy, watched
counts); a block is a ``lax.scan`` of that step (:func:`trial_log_likelihoods`), and
the simulator (:mod:`models.simulation`) runs the same step with sampled choices.
:func:`block_log_likelihood` is vmapped over blocks and participants by the callers,
so the scan's body works on every block at once and one compiled program serves every
participant of a design. (A sequential scan is faster here than an associative scan
of the affine delta-rule maps: the blocks are short and the per-trial state is tiny,
so the work is per-operation overhead, and the scan has the fewest operations.)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "LEARNERS",
    "LearnerParams",
    "goal_values",
    "watched_counts",
    "Memory",
    "initial_memory",
    "choice_log_probs",
    "remember",
    "check_learner",
    "decision_bias",
    "shaping_counts",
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


class Memory(NamedTuple):
    """What a learner carries from one trial to the next within a block.

    Attributes:
        q: ``[S, A]`` its own values.
        biased: ``[S, A]`` decision biasing's policy after a watched choice.
        pending: ``[S]`` bool, a biased policy waits for the next own choice there.
        counts: ``[S, A]`` how often each action was watched in each state.
    """

    q: jax.Array
    biased: jax.Array
    pending: jax.Array
    counts: jax.Array


def initial_memory(num_states: int, num_actions: int, q0: float = 0.5, dtype=None) -> Memory:
    """The memory every block starts from: values ``q0``, nothing watched."""
    dtype = dtype or jnp.result_type(float)
    shape = (num_states, num_actions)
    return Memory(
        q=jnp.full(shape, q0, dtype),
        biased=jnp.full(shape, 1.0 / num_actions, dtype),
        pending=jnp.zeros(num_states, bool),
        counts=jnp.zeros(shape, dtype),
    )


def choice_log_probs(learner: str, params: LearnerParams, memory: Memory, s, q_goal=None):
    """``[A]`` log-probabilities of an own choice in state ``s``.

    Args:
        q_goal: ``[A]`` the goal values in ``s`` where known beforehand (``eta``
            fixed); default :func:`goal_values` of the memory's counts.
    """
    # rows are picked by a one-hot product, not by indexing: vmapped over blocks an
    # index becomes a gather, many times slower on a CPU than a [S, A] product
    at_s = jax.nn.one_hot(s, memory.q.shape[0], dtype=memory.q.dtype)
    q = at_s @ memory.q
    utility = q
    if learner == "goal_inference":
        if q_goal is None:
            q_goal = goal_values(at_s @ memory.counts, params.eta)
        utility = params.weights[0] * q + params.weights[1] * q_goal
    log_p = jax.nn.log_softmax(params.beta * utility)
    if learner == "decision_biasing":
        pending = jnp.any(memory.pending & (at_s > 0))
        log_p = jnp.where(pending, jnp.log(at_s @ memory.biased), log_p)
    return log_p


def remember(learner: str, params: LearnerParams, memory: Memory, trial) -> Memory:
    """The memory after one trial ``(s, a, own, watched, outcome, seen)`` (scalars)."""
    s, a, own, watched, outcome, seen = trial
    num_states, num_actions = memory.q.shape
    dtype = memory.q.dtype
    at_s = jax.nn.one_hot(s, num_states, dtype=dtype)
    at_sa = at_s[:, None] * jax.nn.one_hot(a, num_actions, dtype=dtype)[None, :]  # [S, A]
    q = memory.q
    q = q + jnp.where(own & seen, params.alpha, 0.0) * at_sa * (outcome - q)
    pending = memory.pending & ~((at_s > 0) & own)
    biased = memory.biased
    if learner == "decision_biasing":
        pi = jax.nn.softmax(params.beta * (at_s @ memory.q))
        moved = pi + params.alpha_i * (jax.nn.one_hot(a, num_actions, dtype=dtype) - pi)
        here = (at_s > 0)[:, None] & watched
        biased = jnp.where(here, moved[None, :], biased)
        pending = pending | ((at_s > 0) & watched)
    if learner == "value_shaping":  # a watched choice: a pseudo-reward of 1
        q = q + jnp.where(watched, params.alpha_i, 0.0) * at_sa * (1.0 - q)
    counts = memory.counts + jnp.where(watched, 1.0, 0.0) * at_sa
    return Memory(q, biased, pending, counts)


def check_learner(learner: str, num_actions: int) -> None:
    """Raise ``ValueError`` for an unknown learner or one the task's size rules out."""
    if learner not in LEARNERS:
        raise ValueError(f"learner must be one of {LEARNERS}, got {learner!r}")
    if learner == "goal_inference" and num_actions != 2:
        raise ValueError(
            f"goal_inference's exact goal posterior is for two-option tasks, got "
            f"num_actions={num_actions}; for a general MDP fit the demonstrator's reward "
            f"with inference.fit and pass its posterior-mean values"
        )


def trial_log_likelihoods(
    learner: str,
    params: LearnerParams,
    block,
    *,
    num_states: int,
    num_actions: int,
    q0: float = 0.5,
    q_goal=None,
    bias=None,
    shaping=None,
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
        bias: decision biasing's ``(biased [T] bool, bias_action [T] int)`` where they
            are known beforehand (:func:`decision_bias`): whether each own choice is
            the first in its state since a watched choice there, and the last watched
            action. A watched choice then changes nothing the learner carries, so the
            block may hold its own trials only. Default: carried in the memory.
        shaping: value shaping's ``[T, S, A]`` counts of the choices watched since the
            previous own trial (:func:`shaping_counts`), applied at the start of each
            trial: ``k`` pseudo-rewards of 1 move a value to ``1 - (1 - alpha_i)^k (1 -
            Q)``, whatever their order among options. The block may then hold its own
            trials only. Default: each watched trial is a step of the scan.
    """
    check_learner(learner, num_actions)
    states, actions, own, watched, outcomes, seen = block
    dtype = jnp.result_type(float)
    known_goal = q_goal is not None
    known_bias = bias is not None and learner == "decision_biasing"
    known_shaping = shaping is not None and learner == "value_shaping"
    compact = known_bias or known_shaping

    def step(memory, trial):
        s, a, is_own, is_watched, outcome, is_seen, goal, biased, demo, shaped = trial
        if known_shaping:
            kept = jnp.exp(shaped * jnp.log1p(-params.alpha_i))  # (1 - alpha_i)^k
            memory = memory._replace(q=1.0 - kept * (1.0 - memory.q))
        if known_bias:
            # the policy at the watched trial is the policy now: Q[s] moves only with
            # own choices in s, and none came between
            q = jax.nn.one_hot(s, memory.q.shape[0], dtype=dtype) @ memory.q
            pi = jax.nn.softmax(params.beta * q)
            pull = jnp.where(biased, params.alpha_i, 0.0)
            log_p = jnp.log(pi + pull * (jax.nn.one_hot(demo, num_actions, dtype=dtype) - pi))
        else:
            log_p = choice_log_probs(learner, params, memory, s, goal if known_goal else None)
        memory = remember(
            "private" if compact else learner,
            params,
            memory,
            (s, a, is_own, is_watched, outcome, is_seen),
        )
        return memory, jnp.where(is_own, log_p[a], 0.0)

    shape = jnp.shape(states)
    goal = q_goal if known_goal else jnp.zeros(shape + (num_actions,), dtype)
    biased, demo = bias if known_bias else (jnp.zeros(shape, bool), jnp.zeros(shape, jnp.int32))
    shaped = (
        jnp.asarray(shaping, dtype)
        if known_shaping
        else jnp.zeros(shape + (num_states, num_actions))
    )
    trials = (
        states,
        actions,
        own,
        watched,
        jnp.asarray(outcomes, dtype),
        seen,
        goal,
        biased,
        demo,
        shaped,
    )
    _, log_probs = jax.lax.scan(step, initial_memory(num_states, num_actions, q0, dtype), trials)
    return log_probs


def decision_bias(states, actions, own, watched) -> tuple[np.ndarray, np.ndarray]:
    """Decision biasing's pending bias of every own choice, read from the data.

    Args:
        states, actions, own, watched: ``[..., T]`` blocks' trials (NumPy).

    Returns:
        ``(biased, bias_action)``, ``[..., T]``: whether an own choice is the first in
        its state since a watched choice there, and the last action watched there
        (0 where not biased). A loop over the ``T`` trials, each step over every
        block at once: data preparation, run once per fit.
    """
    states, actions = np.asarray(states), np.asarray(actions)
    own, watched = np.asarray(own, bool), np.asarray(watched, bool)
    batch = states.shape[:-1]
    index = tuple(np.indices(batch))
    last = np.full(batch + (int(states.max()) + 1,), -1)  # last watched action per state
    biased = np.zeros(states.shape, bool)
    bias_action = np.zeros(states.shape, np.int32)
    for t in range(states.shape[-1]):
        here = index + (states[..., t],)
        pending = last[here]
        biased[..., t] = own[..., t] & (pending >= 0)
        bias_action[..., t] = np.where(biased[..., t], pending, 0)
        last[here] = np.where(watched[..., t], actions[..., t], np.where(own[..., t], -1, pending))
    return biased, bias_action


def shaping_counts(states, actions, own, watched, num_states: int, num_actions: int) -> np.ndarray:
    """Value shaping's watched choices, gathered onto the own trial that follows them.

    Args:
        states, actions, own, watched: ``[..., T]`` blocks' trials (NumPy).

    Returns:
        ``[..., T, S, A]``: entry ``j`` counts the choices watched (per state and
        action) after the ``j``-th own trial of the block and before the next (the
        first entry: before the first); watched choices after the last own trial are
        dropped (no choice follows them).
    """
    states, actions = np.asarray(states), np.asarray(actions)
    own, watched = np.asarray(own, bool), np.asarray(watched, bool)
    counts = np.zeros(states.shape + (num_states, num_actions))
    before = np.cumsum(own, axis=-1) - own  # own trials before each trial
    where = np.nonzero(watched & (before < own.sum(-1, keepdims=True)))
    target = where[:-1] + (before[where], states[where], actions[where])
    np.add.at(counts, target, 1.0)
    return counts


def block_log_likelihood(learner: str, params: LearnerParams, block, **options) -> jax.Array:
    """The log-likelihood of one block's own choices (a scalar); options as
    :func:`trial_log_likelihoods`'."""
    return trial_log_likelihoods(learner, params, block, **options).sum()
