"""The social-learning combiner of Eq. 1: ``Q* = lambda_A Q_A + lambda_E Q_E + lambda_G Q_G``.

Three utilities over the learner's state-action table ``[S, A]``:

* ``Q_A`` (:func:`action_utility`) -- the learner's own preference over its action
  repertoire, from energetic costs: ``Q_A(x, a) = -c(x, a)`` (a cost per action
  ``[A]`` or per state and action ``[S, A]``). It is a preference relation over
  actions, so it is not planned.
* ``Q_E`` (:func:`effect_utility`) -- effect replication. The observed effect is a
  change in the surroundings, given either as a set of target states (reward
  ``value`` in every state where the effect holds) or as one observed transition
  ``(x, a, y)`` (reward ``value * P_a(x, y)`` for causing it; with ``a=None`` any
  action that causes ``x -> y`` counts). The value is propagated to all states and
  actions by value iteration in the **learner's** world model.
* ``Q_G`` (:func:`goal_utility`) -- the inferred goal: rewards drawn from the BIRL
  posterior (computed with the **teacher's** world model) are planned in the
  learner's world model, one ``[S, A]`` table per draw, so that the posterior
  uncertainty reaches behaviour.

Scale
-----
The three utilities come in different units (energy; discounted count of effect
occurrences; units of an inferred reward whose scale and offset the demonstration
barely pins down), so a convex combination of the raw tables would let ``lambda``
mix units. Before mixing, :func:`normalise_utility` maps every table affinely onto
``[0, 1]`` over all its state-action pairs:
``Q~(x, a) = (Q(x, a) - min Q) / (max Q - min Q)`` (a constant table becomes 0).

Why this map: a utility's behavioural content is invariant to positive affine maps
(adding a constant or scaling by a positive factor leaves every decision rule
unchanged), and for ``Q_G`` the reward is, in addition, only identified up to such
maps by the demonstration. The min-max map removes exactly that arbitrary part and
nothing else: what is left -- how large the differences between actions are
relative to the utility's whole range of values -- is unit-free, so ``lambda`` is a
pure trade-off between sources. For ``Q_G`` the map is applied to each posterior
draw on its own (each draw is one hypothesis about the teacher's goal, with its own
arbitrary scale); a run that uses several draws averages their normalised tables,
i.e. it estimates the posterior expected normalised goal utility.

The learner then acts on ``Q*`` greedily (uniform among tied best actions) or
Boltzmann-rationally, ``pi(a | x) ~ exp(Q*(x, a) / choice_temperature)``
(:func:`learner_policy`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from models.checks import check_count, check_seed
from models.mdp import MDP
from models.planning import value_iteration

__all__ = [
    "NORMALISATIONS",
    "RULES",
    "SIMPLEX_TOLERANCE",
    "Utilities",
    "check_weights",
    "check_same_spaces",
    "action_utility",
    "effect_utility",
    "goal_utility",
    "normalise_utility",
    "mix",
    "q_star",
    "learner_policy",
    "social_utilities",
    "simulate_choices",
]

NORMALISATIONS = ("minmax", "none")
RULES = ("greedy", "boltzmann")
SIMPLEX_TOLERANCE = 1e-6
# Q* values within this of the best count as tied under the greedy rule.
GREEDY_TIE_TOLERANCE = 1e-9


class Utilities(NamedTuple):
    """The three (normalised) utilities of one learner facing one demonstration."""

    q_action: jax.Array
    """``[S, A]`` ``Q_A``."""
    q_effect: jax.Array
    """``[S, A]`` ``Q_E``."""
    q_goal: jax.Array
    """``[D, S, A]`` ``Q_G``, one table per posterior draw of the reward."""


# -- validation ----------------------------------------------------------------------------


def check_weights(weights) -> np.ndarray:
    """Validate ``(lambda_A, lambda_E, lambda_G)`` (or a batch ``[..., 3]`` of them).

    Args:
        weights: ``[3]`` or ``[..., 3]``: ``lambda_action, lambda_effect, lambda_goal``.

    Returns:
        the weights as a float numpy array, tiny negative round-off clipped to 0.

    Raises:
        ValueError: when the last axis is not 3, a weight is not finite or is negative
            (beyond ``SIMPLEX_TOLERANCE``), or a triple does not sum to 1.
    """
    try:
        weights = np.asarray(weights, dtype=float)
    except jax.errors.TracerArrayConversionError:
        raise ValueError(
            "check_weights needs concrete weights; use mix() inside traced code"
        ) from None
    if weights.ndim == 0 or weights.shape[-1] != 3:
        raise ValueError(
            "weights must have a last axis of size 3 (lambda_action, lambda_effect, "
            f"lambda_goal), got shape {weights.shape}"
        )
    if not np.all(np.isfinite(weights)):
        raise ValueError(f"weights must be finite, got {weights}")
    if np.any(weights < -SIMPLEX_TOLERANCE):
        bad = weights[np.any(weights < -SIMPLEX_TOLERANCE, axis=-1)][0]
        raise ValueError(f"weights must be non-negative (on the simplex), got {bad}")
    sums = weights.sum(axis=-1)
    if np.any(np.abs(sums - 1.0) > SIMPLEX_TOLERANCE):
        bad = weights[np.abs(sums - 1.0) > SIMPLEX_TOLERANCE][0]
        raise ValueError(
            f"weights must sum to 1 (lambda on the simplex), got {bad} summing to {bad.sum():.6g}"
        )
    return np.clip(weights, 0.0, None)


def check_same_spaces(teacher_mdp: MDP, learner_mdp: MDP) -> None:
    """Teacher and learner world models must share the states and the actions.

    Raises:
        ValueError: when the numbers (or, where both have them, the labels) differ.
    """
    for name, mdp in (("teacher_mdp", teacher_mdp), ("learner_mdp", learner_mdp)):
        if not isinstance(mdp, MDP):
            raise ValueError(f"{name} must be an MDP, got {type(mdp).__name__}")
    if (teacher_mdp.num_states, teacher_mdp.num_actions) != (
        learner_mdp.num_states,
        learner_mdp.num_actions,
    ):
        raise ValueError(
            f"teacher and learner world models must have the same states and actions: "
            f"teacher {teacher_mdp.num_states}x{teacher_mdp.num_actions}, learner "
            f"{learner_mdp.num_states}x{learner_mdp.num_actions}"
        )
    for what in ("state_labels", "action_labels"):
        a, b = getattr(teacher_mdp, what), getattr(learner_mdp, what)
        if a is not None and b is not None and a != b:
            raise ValueError(f"teacher and learner {what} differ: {a} vs {b}")


# -- the three utilities -------------------------------------------------------------------


def action_utility(mdp: MDP, costs) -> jax.Array:
    """``Q_A(x, a) = -c(x, a)``: the learner's preference from energetic costs.

    Args:
        mdp: the learner's world model (gives ``S`` and ``A``).
        costs: non-negative costs, ``[A]`` (per action) or ``[S, A]`` (per state and
            action).

    Returns:
        ``[S, A]`` utility (not normalised).
    """
    costs = np.asarray(costs, dtype=float)
    if costs.shape == (mdp.num_actions,):
        costs = np.broadcast_to(costs[None, :], (mdp.num_states, mdp.num_actions))
    elif costs.shape != (mdp.num_states, mdp.num_actions):
        raise ValueError(
            f"costs must be [A]=({mdp.num_actions},) or [S, A]=({mdp.num_states}, "
            f"{mdp.num_actions}), got shape {costs.shape}"
        )
    if not np.all(np.isfinite(costs)):
        raise ValueError("costs must be finite")
    if np.any(costs < 0):
        raise ValueError(f"costs must be non-negative, got minimum {costs.min()}")
    return jnp.asarray(-costs)


def _effect_reward(mdp: MDP, target_states, transition, value: float) -> np.ndarray:
    """``[S, A]`` reward that the effect utility plans for."""
    if (target_states is None) == (transition is None):
        raise ValueError("give exactly one of target_states and transition")
    reward = np.zeros((mdp.num_states, mdp.num_actions))
    if target_states is not None:
        if isinstance(target_states, (str, int, np.integer)):
            target_states = [target_states]
        targets = sorted({mdp.state_index(x) for x in target_states})
        if not targets:
            raise ValueError("target_states is empty: give at least one state")
        reward[targets, :] = value
        return reward
    if not isinstance(transition, Sequence) or len(transition) != 3:
        raise ValueError(f"transition must be (x, a, y) with a possibly None, got {transition!r}")
    x, a, y = transition
    x, y = mdp.state_index(x), mdp.state_index(y)
    probs = np.asarray(mdp.dense_transitions())[:, x, y]  # [A]: P_a(x, y)
    if a is None:
        reward[x, :] = value * probs
    else:
        a = mdp.action_index(a)
        reward[x, a] = value * probs[a]
    return reward


def effect_utility(
    mdp: MDP,
    *,
    target_states=None,
    transition=None,
    value: float = 1.0,
    planning: dict | None = None,
) -> jax.Array:
    """``Q_E``: the value of reproducing the observed effect, planned in ``mdp``.

    Args:
        mdp: the **learner's** world model.
        target_states: states (indices or labels) in which the effect holds; reward
            ``value`` in each of them.
        transition: alternatively an observed change ``(x, a, y)``; reward
            ``value * P_a(x, y)`` at ``(x, a)``, for every action when ``a`` is ``None``.
        value: the positive value of the effect.
        planning: keyword options of :func:`models.planning.value_iteration`.

    Returns:
        ``[S, A]`` action values (not normalised).
    """
    if not isinstance(mdp, MDP):
        raise ValueError(f"mdp must be an MDP, got {type(mdp).__name__}")
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"the effect's value must be positive and finite, got {value}")
    reward = _effect_reward(mdp, target_states, transition, value)
    return value_iteration(mdp, jnp.asarray(reward), **(planning or {})).q_values


def goal_utility(mdp: MDP, reward_samples, *, planning: dict | None = None) -> jax.Array:
    """``Q_G`` for each posterior draw: the draw's reward planned in the learner's world.

    Args:
        mdp: the **learner's** world model.
        reward_samples: ``[D, S]`` (state rewards) or ``[D, S, A]`` reward draws from
            the BIRL posterior fitted in the teacher's world model.
        planning: keyword options of :func:`models.planning.value_iteration`.

    Returns:
        ``[D, S, A]`` action values (not normalised), one table per draw.
    """
    if not isinstance(mdp, MDP):
        raise ValueError(f"mdp must be an MDP, got {type(mdp).__name__}")
    shape = tuple(np.shape(reward_samples))
    if shape[1:] not in ((mdp.num_states,), (mdp.num_states, mdp.num_actions)) or not shape[0]:
        raise ValueError(
            f"reward_samples must be [D, S]=[D, {mdp.num_states}] or [D, S, A]=[D, "
            f"{mdp.num_states}, {mdp.num_actions}] with D >= 1, got shape {shape}"
        )
    rewards = jnp.asarray(reward_samples)
    if not bool(jnp.all(jnp.isfinite(rewards))):
        raise ValueError("reward_samples contain NaN or infinite values")
    return _plan_draws(mdp, rewards, tuple(sorted((planning or {}).items())))


@partial(jax.jit, static_argnums=(2,))
def _plan_draws(mdp: MDP, rewards, options: tuple):
    """``[D, S, A]`` Q-values of a batch of rewards (compiled once per shape and options)."""
    return jax.vmap(lambda r: value_iteration(mdp, r, **dict(options)).q_values)(rewards)


# -- scale and mixing ----------------------------------------------------------------------


def normalise_utility(q_values, method: str = "minmax") -> jax.Array:
    """Put a utility on the common scale (see the module docstring).

    Args:
        q_values: ``[..., S, A]``; each trailing ``[S, A]`` table is mapped on its own.
        method: ``"minmax"`` (affine onto ``[0, 1]``; a constant table becomes 0) or
            ``"none"``.

    Returns:
        an array of the same shape.
    """
    if method not in NORMALISATIONS:
        raise ValueError(f"normalisation must be one of {NORMALISATIONS}, got {method!r}")
    q_values = jnp.asarray(q_values)
    if q_values.ndim < 2:
        raise ValueError(f"q_values must be [..., S, A], got shape {q_values.shape}")
    if method == "none":
        return q_values
    low = jnp.min(q_values, axis=(-2, -1), keepdims=True)
    span = jnp.max(q_values, axis=(-2, -1), keepdims=True) - low
    tiny = 1e-12 * jnp.maximum(1.0, jnp.max(jnp.abs(q_values), axis=(-2, -1), keepdims=True))
    return jnp.where(span > tiny, (q_values - low) / jnp.where(span > tiny, span, 1.0), 0.0)


def mix(weights, q_action, q_effect, q_goal):
    """Eq. 1 without validation, for traced weights: ``sum_i lambda_i Q_i``.

    Args:
        weights: ``[..., 3]`` ``(lambda_A, lambda_E, lambda_G)``, assumed on the simplex.
        q_action, q_effect, q_goal: ``[..., S, A]`` utilities that broadcast together
            and with ``weights[..., None, None]``.

    Returns:
        ``[..., S, A]`` ``Q*``.
    """
    weights = jnp.asarray(weights)
    lambda_action = weights[..., 0, None, None]
    lambda_effect = weights[..., 1, None, None]
    lambda_goal = weights[..., 2, None, None]
    return lambda_action * q_action + lambda_effect * q_effect + lambda_goal * q_goal


def q_star(weights, utilities: Utilities, draw: int | None = None) -> jax.Array:
    """``Q* = lambda_A Q_A + lambda_E Q_E + lambda_G Q_G`` (Eq. 1), validated.

    Args:
        weights: ``[3]`` ``(lambda_A, lambda_E, lambda_G)`` on the simplex.
        utilities: normalised :class:`Utilities`.
        draw: use only this posterior draw of ``Q_G``; by default the mean over the
            draws (the posterior expected goal utility).

    Returns:
        ``[S, A]`` combined utility.
    """
    weights = check_weights(weights)
    if weights.shape != (3,):
        raise ValueError(f"q_star takes one weight triple [3], got shape {weights.shape}")
    q_goal = utilities.q_goal
    if draw is None:
        q_goal = jnp.mean(q_goal, axis=0)
    else:
        if not 0 <= int(draw) < q_goal.shape[0]:
            raise ValueError(f"draw {draw} is out of range [0, {q_goal.shape[0]})")
        q_goal = q_goal[int(draw)]
    return mix(jnp.asarray(weights), utilities.q_action, utilities.q_effect, q_goal)


def _check_rule(rule: str, choice_temperature) -> float:
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    choice_temperature = float(choice_temperature)
    if rule == "boltzmann" and not (np.isfinite(choice_temperature) and choice_temperature > 0):
        raise ValueError(
            f"the Boltzmann choice temperature must be positive, got {choice_temperature}"
        )
    return choice_temperature


def _policy(q_values, rule: str, choice_temperature: float):
    if rule == "boltzmann":
        return jax.nn.softmax(q_values / choice_temperature, axis=-1)
    best = jnp.max(q_values, axis=-1, keepdims=True)
    scale = jnp.maximum(1.0, jnp.abs(best))
    is_best = q_values >= best - GREEDY_TIE_TOLERANCE * scale
    return is_best / jnp.sum(is_best, axis=-1, keepdims=True)


def learner_policy(q_values, *, rule: str = "greedy", choice_temperature: float = 1.0) -> jax.Array:
    """The learner's action probabilities on ``Q*``.

    Args:
        q_values: ``[..., S, A]`` combined utility ``Q*``.
        rule: ``"greedy"`` (uniform over the best actions, ties within 1e-9) or
            ``"boltzmann"`` (``softmax(Q* / choice_temperature)``).
        choice_temperature: the learner's Boltzmann temperature over actions, in the
            units of the normalised utilities (not the soft Bellman backup's).

    Returns:
        ``[..., S, A]`` probabilities.
    """
    choice_temperature = _check_rule(rule, choice_temperature)
    q_values = jnp.asarray(q_values)
    if q_values.ndim < 2:
        raise ValueError(f"q_values must be [..., S, A], got shape {q_values.shape}")
    return _policy(q_values, rule, choice_temperature)


# -- one learner, one demonstration ----------------------------------------------------------


def social_utilities(
    learner_mdp: MDP,
    *,
    costs,
    reward_samples,
    effect_states=None,
    effect_transition=None,
    effect_value: float = 1.0,
    normalisation: str = "minmax",
    planning: dict | None = None,
) -> Utilities:
    """All three utilities in the learner's world, normalised for mixing.

    Args:
        learner_mdp: the learner's world model.
        costs: ``[A]`` or ``[S, A]`` non-negative action costs (for ``Q_A``).
        reward_samples: ``[D, S]`` or ``[D, S, A]`` BIRL posterior draws (for ``Q_G``),
            fitted in the teacher's world model.
        effect_states, effect_transition, effect_value: the observed effect (for
            ``Q_E``); see :func:`effect_utility`.
        normalisation: see :func:`normalise_utility`.
        planning: keyword options of :func:`models.planning.value_iteration`.

    Returns:
        :class:`Utilities` with ``q_action [S, A]``, ``q_effect [S, A]`` and
        ``q_goal [D, S, A]``.
    """
    if normalisation not in NORMALISATIONS:
        raise ValueError(f"normalisation must be one of {NORMALISATIONS}, got {normalisation!r}")
    q_action = action_utility(learner_mdp, costs)
    q_effect = effect_utility(
        learner_mdp,
        target_states=effect_states,
        transition=effect_transition,
        value=effect_value,
        planning=planning,
    )
    q_goal = goal_utility(learner_mdp, reward_samples, planning=planning)
    return Utilities(
        normalise_utility(q_action, normalisation),
        normalise_utility(q_effect, normalisation),
        normalise_utility(q_goal, normalisation),
    )


def simulate_choices(
    seed: int,
    weights,
    utilities: Utilities,
    state: int,
    *,
    num_runs: int,
    draws_per_run: int = 1,
    rule: str = "greedy",
    choice_temperature: float = 1.0,
) -> np.ndarray:
    """Independent runs of the learner's first choice in ``state``, for many ``lambda``.

    One run, for one weight triple: pick ``draws_per_run`` posterior draws of the
    reward uniformly at random (with replacement) from the pool behind
    ``utilities.q_goal``; average their normalised goal tables into that run's
    ``Q_G``; form ``Q*`` (Eq. 1); sample one action in ``state`` from the learner's
    policy (greedy with random tie-breaking, or Boltzmann). Every (weight triple, run)
    has its own draws and its own action randomness. Everything is vectorised: no
    Python loop over runs or weights.

    Args:
        seed: PRNG seed; the same seed gives the same choices.
        weights: ``[L, 3]`` (or ``[3]``) weight triples on the simplex.
        utilities: normalised :class:`Utilities` (``q_goal`` is the pool ``[D, S, A]``).
        state: index of the state in which the learner chooses.
        num_runs: runs per weight triple.
        draws_per_run: posterior draws each run averages.
        rule, choice_temperature: the learner's decision rule (see :func:`learner_policy`).

    Returns:
        ``[L, num_runs]`` (or ``[num_runs]``) int array of chosen actions.
    """
    weights = check_weights(weights)
    single = weights.ndim == 1
    weights = np.atleast_2d(weights)
    if weights.ndim != 2:
        raise ValueError(f"weights must be [3] or [L, 3], got shape {weights.shape}")
    num_runs = check_count("num_runs", num_runs)
    draws_per_run = check_count("draws_per_run", draws_per_run)
    choice_temperature = _check_rule(rule, choice_temperature)
    seed = check_seed(seed)
    q_goal = jnp.asarray(utilities.q_goal)
    if q_goal.ndim != 3:
        raise ValueError(f"utilities.q_goal must be [D, S, A], got shape {q_goal.shape}")
    num_states = q_goal.shape[1]
    if (
        isinstance(state, bool)
        or not isinstance(state, (int, np.integer))
        or not (0 <= state < num_states)
    ):
        raise ValueError(f"state must be an index in [0, {num_states}), got {state!r}")
    choices = _simulate(
        jax.random.key(int(seed)),
        jnp.asarray(weights),
        jnp.asarray(utilities.q_action)[state],
        jnp.asarray(utilities.q_effect)[state],
        q_goal[:, state],
        num_runs,
        draws_per_run,
        rule,
        choice_temperature,
    )
    choices = np.asarray(choices)
    return choices[0] if single else choices


@partial(jax.jit, static_argnums=(5, 6, 7, 8))
def _simulate(key, weights, q_action, q_effect, q_goal, num_runs, draws_per_run, rule, temp):
    """``[L, R]`` actions; ``q_action, q_effect [A]``, ``q_goal [D, A]`` at the state."""
    num_weights = weights.shape[0]
    key_draws, key_actions = jax.random.split(key)
    draws = jax.random.randint(
        key_draws, (num_weights, num_runs, draws_per_run), 0, q_goal.shape[0]
    )
    run_goal = jnp.mean(q_goal[draws], axis=2)  # [L, R, A]
    combined = mix(weights[:, None, :], q_action, q_effect, run_goal[..., None, :])[..., 0, :]
    probs = _policy(combined, rule, temp)  # [L, R, A]
    return jax.random.categorical(key_actions, jnp.log(probs), axis=-1)
