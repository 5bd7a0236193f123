"""The light-box world of Meltzoff (1988) and Gergely, Bekkering & Kiraly (2002).

An adult turns a light on by touching the box with the head. In one condition the
adult's hands are free (``"unrestricted"``), in the other they are restrained or
occupied (``"restricted"``). The learner (an infant) then gets the box.

States and actions
------------------
``X = {off, on_by_head, on_by_hand}`` and ``A = {head, hand}``. The state carries the
*means* by which the light was turned on, because the paper stresses that the goal
cannot be reduced to the final effect: a reward on ``on_by_head`` ("light on, using
the head") is a different goal from a reward on both ``on_*`` states ("light on").
Both ``on_*`` states are absorbing (the light stays on whatever is done next). From
``off`` an action either turns the light on (into the ``on_*`` state of its means)
or fails and leaves the light off, so a failed attempt can be repeated.

World models
------------
* **Teacher, unrestricted** (hands free): both actions work, ``head -> on_by_head``
  and ``hand -> on_by_hand`` with probability 1.
* **Teacher, restricted** (hands occupied): the head works; the hand action does
  not (``off --hand--> off``): as the learner perceives it, the teacher could not
  have used its hands.
* **Learner** (an infant with free hands): both actions work, but with different
  reliabilities. By default the hand turns the light on with probability
  ``hand_success = 1.0`` and the head with ``head_success = 0.5``: infants are
  practised at pressing things with their hands and not with their forehead. This
  asymmetry is what makes the *effect* utility ``Q_E`` prefer the hand; were both
  actions equally reliable ``Q_E`` could not tell head from hand and the left panel
  of Fig. 2 would be flat.
* **Learner's costs**: ``head_cost = 2.0`` and ``hand_cost = 1.0`` per action
  (bending the trunk to touch the box with the forehead spends more effort than
  reaching with an arm). After the min-max normalisation of
  :mod:`models.social` only their order matters in this world.

Both worlds share the discount ``gamma = 0.9`` by default.

Demonstration and effect
------------------------
The demonstration is ``(off, head)`` (``repetitions`` times; Gergely et al.
demonstrated the act three times). The observed *effect* is the change in the
surroundings, "the light is on", i.e. the target states ``{on_by_head, on_by_hand}``:
the effect abstracts from the means, the goal need not.
"""

from __future__ import annotations

import numpy as np

from models.demonstration import Demonstration
from models.mdp import MDP

__all__ = [
    "STATE_LABELS",
    "ACTION_LABELS",
    "CONDITIONS",
    "EFFECT_STATES",
    "START_STATE",
    "DEFAULT_DISCOUNT",
    "DEFAULT_HEAD_SUCCESS",
    "DEFAULT_HAND_SUCCESS",
    "DEFAULT_HEAD_COST",
    "DEFAULT_HAND_COST",
    "teacher_world",
    "learner_world",
    "learner_costs",
    "demonstration",
]

STATE_LABELS = ("off", "on_by_head", "on_by_hand")
ACTION_LABELS = ("head", "hand")
CONDITIONS = ("unrestricted", "restricted")
EFFECT_STATES = ("on_by_head", "on_by_hand")
START_STATE = "off"

DEFAULT_DISCOUNT = 0.9
DEFAULT_HEAD_SUCCESS = 0.5
DEFAULT_HAND_SUCCESS = 1.0
DEFAULT_HEAD_COST = 2.0
DEFAULT_HAND_COST = 1.0

_OFF, _ON_HEAD, _ON_HAND = 0, 1, 2
_HEAD, _HAND = 0, 1


def _check_probability(name: str, value) -> float:
    value = np.asarray(value, dtype=float)
    if value.shape != () or not np.isfinite(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
    return float(value)


def _world(head_success: float, hand_success: float, discount: float) -> MDP:
    """``[A, S, S]`` light-box dynamics with the given success probabilities."""
    transitions = np.zeros((len(ACTION_LABELS), len(STATE_LABELS), len(STATE_LABELS)))
    for action, target, success in (
        (_HEAD, _ON_HEAD, head_success),
        (_HAND, _ON_HAND, hand_success),
    ):
        transitions[action, _OFF, target] = success
        transitions[action, _OFF, _OFF] = 1.0 - success
        transitions[action, _ON_HEAD, _ON_HEAD] = 1.0  # the light stays on
        transitions[action, _ON_HAND, _ON_HAND] = 1.0
    return MDP(transitions, discount, state_labels=STATE_LABELS, action_labels=ACTION_LABELS)


def teacher_world(condition: str, *, discount: float = DEFAULT_DISCOUNT) -> MDP:
    """The teacher's world model as the learner perceives it.

    Args:
        condition: ``"unrestricted"`` (hands free: both actions work) or
            ``"restricted"`` (hands occupied: ``hand`` leaves the light off).
        discount: ``gamma``.

    Returns:
        an :class:`~models.mdp.MDP` with 3 states and 2 actions.
    """
    if condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {CONDITIONS}, got {condition!r}")
    hand_success = 1.0 if condition == "unrestricted" else 0.0
    return _world(1.0, hand_success, discount)


def learner_world(
    *,
    head_success: float = DEFAULT_HEAD_SUCCESS,
    hand_success: float = DEFAULT_HAND_SUCCESS,
    discount: float = DEFAULT_DISCOUNT,
) -> MDP:
    """The learner's own world model: both actions can turn the light on.

    Args:
        head_success: probability that touching with the head turns the light on.
        hand_success: probability that pressing with the hand turns the light on.
        discount: ``gamma``.

    Returns:
        an :class:`~models.mdp.MDP` over the same states and actions as
        :func:`teacher_world`.
    """
    head_success = _check_probability("head_success", head_success)
    hand_success = _check_probability("hand_success", hand_success)
    return _world(head_success, hand_success, discount)


def learner_costs(
    *, head_cost: float = DEFAULT_HEAD_COST, hand_cost: float = DEFAULT_HAND_COST
) -> np.ndarray:
    """``[A]`` energetic cost of each action for the learner (non-negative)."""
    costs = np.asarray([head_cost, hand_cost], dtype=float)
    if not np.all(np.isfinite(costs)) or np.any(costs < 0):
        raise ValueError(
            f"costs must be finite and non-negative, got head={head_cost}, hand={hand_cost}"
        )
    return costs


def demonstration(mdp: MDP, repetitions: int = 1) -> Demonstration:
    """The teacher turns the light on with the head: ``(off, head)``, ``repetitions`` times.

    Args:
        mdp: the teacher's world model (either condition).
        repetitions: how many times the act was shown.
    """
    if (
        isinstance(repetitions, bool)
        or not isinstance(repetitions, (int, np.integer))
        or (repetitions < 1)
    ):
        raise ValueError(f"repetitions must be an integer >= 1, got {repetitions!r}")
    return Demonstration(mdp, [START_STATE] * int(repetitions), ["head"] * int(repetitions))
