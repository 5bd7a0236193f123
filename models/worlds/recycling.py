"""The recycling game of Section 3.2 (Table 1, Fig. 5): a world model for BALTAZAR.

Two slots, Left and Right, in front of the robot each hold nothing (``∅``), a Big
Ball (``Ball``), a small ball (``ball``) or a ``Box``. Boxes must be grasped and
dropped in a container, small balls tapped off the table, and big balls touched,
after which a person removes them. The state is the pair ``(left, right)``, labelled
as in the paper, e.g. ``(Box, ball)``; the 16 pairs have indices ``4 * left + right``
with objects numbered ``∅, Ball, ball, Box`` = 0..3, so ``(∅, ∅)`` is state 0. State
16, ``invalid``, stands for a failed action that left an object where the game
cannot go on (e.g. a ball dropped in the middle of the table). The six actions are,
in this order, ``TcL, TcR, TpL, TpR, GrL, GrR`` (Touch, Tap and Grasp, Left or Right).

Transition model
----------------
The paper's per-slot transition diagrams (its Fig. 3) are not in the text; this is
the model derived from its description. An action acts on one slot; the other
slot keeps its object, unless the outcome is ``invalid``, which replaces the whole
state. ``s`` below is the probability ``success`` that a tap or a grasp achieves
what it is meant to; when it does not the robot misses and nothing changes.

========== ================================ ============================= ===============
object     Touch                            Tap                           Grasp
========== ================================ ============================= ===============
``∅``      nothing happens                  nothing happens               nothing happens
``Ball``   removed by the person: ``∅``     too heavy, nothing happens    ``invalid``
``ball``   nothing happens                  ``∅`` w.p. ``s``, else stays  ``invalid``
``Box``    nothing happens                  ``invalid``                   ``∅`` w.p. ``s``
========== ================================ ============================= ===============

* A grasped small ball has no container: the robot drops it in the middle of the
  table (the paper's example of the invalid state). A big ball cannot be held and
  ends up there too; a tapped box is pushed off its slot into the middle.
* The robot taps small balls to its left, off the left edge of the table. A small
  ball tapped in the Right slot therefore rolls across the Left slot: it leaves the
  table only if the Left slot is empty; otherwise it hits the object there and
  stops in the middle of the table (``invalid``, w.p. ``s``; a miss changes
  nothing). This is why the paper's table never taps a right-hand small ball while
  the left slot is occupied: in ``(Ball, ball)``, ``(Box, ball)`` and
  ``(ball, ball)`` only the left action is optimal.
* At the empty table ``(∅, ∅)`` every action leaves the table empty, and
  ``invalid`` is absorbing: the game is over in both.

Task reward
-----------
``r(∅, ∅) = +1`` (the table is cleared), ``r(invalid) = -1`` (a failed game) and 0
elsewhere: :func:`task_reward`. Touching a Big Ball, tapping a small ball (the right
one only across an empty left slot) and grasping a Box never lead to ``invalid``,
and each clears its slot independently of the other, so the order in which two
objects are cleared does not change the expected discounted reward: both first
moves are optimal in states with two objects, as in the paper's Table 1. The
optimal actions for the 15 non-terminal valid states (``TABLE_STATES``) are then
exactly the "Demo 1" column of Table 1.

The paper's table lists ``(ball, ball)`` twice; its 15 rows are the non-terminal
valid states, and of the 16 pairs the two missing ones are ``(∅, ∅)`` (terminal,
never demonstrated) and ``(ball, Ball)``. The first ``(ball, ball)`` row, with the
actions ``TpL, TcR`` (touching is only useful on a Big Ball), is ``(ball, Ball)``.
"""

from __future__ import annotations

import numpy as np

from models.mdp import MDP

__all__ = [
    "OBJECTS",
    "ACTIONS",
    "STATE_LABELS",
    "GOAL_STATE",
    "INVALID_STATE",
    "NUM_STATES",
    "TABLE_STATES",
    "state_label",
    "state_index",
    "recycling_world",
    "task_reward",
]

OBJECTS = ("∅", "Ball", "ball", "Box")
"""Slot contents: empty, Big Ball, small ball, Box (indices 0..3)."""
EMPTY, BIG_BALL, SMALL_BALL, BOX = range(4)

ACTIONS = ("TcL", "TcR", "TpL", "TpR", "GrL", "GrR")
"""Touch, Tap, Grasp on the Left or Right slot (indices 0..5)."""
_VERBS = ("touch", "tap", "grasp")
LEFT, RIGHT = 0, 1

NUM_STATES = len(OBJECTS) ** 2 + 1
INVALID = NUM_STATES - 1


def state_label(left: int, right: int) -> str:
    """Label ``(left, right)`` of the state with slot objects ``left``, ``right`` in 0..3."""
    return f"({OBJECTS[left]}, {OBJECTS[right]})"


STATE_LABELS = tuple(
    state_label(left, right) for left in range(len(OBJECTS)) for right in range(len(OBJECTS))
) + ("invalid",)
GOAL_STATE = state_label(EMPTY, EMPTY)
INVALID_STATE = STATE_LABELS[INVALID]

TABLE_STATES = tuple(
    state_label(OBJECTS.index(left), OBJECTS.index(right))
    for left, right in [
        ("∅", "Ball"),
        ("∅", "Box"),
        ("∅", "ball"),
        ("Ball", "∅"),
        ("Ball", "Ball"),
        ("Ball", "Box"),
        ("Ball", "ball"),
        ("Box", "∅"),
        ("Box", "Ball"),
        ("Box", "Box"),
        ("Box", "ball"),
        ("ball", "∅"),
        ("ball", "Ball"),
        ("ball", "Box"),
        ("ball", "ball"),
    ]
)
"""The 15 non-terminal valid states in the row order of the paper's Table 1."""


def state_index(left: int, right: int) -> int:
    """Index ``4 * left + right`` of the valid state ``(left, right)``."""
    for name, value in (("left", left), ("right", right)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be an object index in 0..3, got {value!r}")
        if not 0 <= value < len(OBJECTS):
            raise ValueError(f"{name} must be an object index in 0..3, got {value}")
    return len(OBJECTS) * int(left) + int(right)


def _slot_outcomes(obj: int, verb: str, success: float) -> list[tuple[int | None, float]]:
    """Per-slot diagram: ``[(new object, or None for invalid, probability), ...]``."""
    if obj == EMPTY:
        return [(EMPTY, 1.0)]
    if obj == BIG_BALL:
        return {"touch": [(EMPTY, 1.0)], "tap": [(BIG_BALL, 1.0)], "grasp": [(None, 1.0)]}[verb]
    if obj == SMALL_BALL:
        if verb == "tap":
            return [(EMPTY, success), (SMALL_BALL, 1.0 - success)]
        return {"touch": [(SMALL_BALL, 1.0)], "grasp": [(None, 1.0)]}[verb]
    # BOX
    if verb == "grasp":
        return [(EMPTY, success), (BOX, 1.0 - success)]
    return {"touch": [(BOX, 1.0)], "tap": [(None, 1.0)]}[verb]


def _transition_row(left: int, right: int, action: int, success: float) -> np.ndarray:
    """``[S]`` distribution of the next state after ``action`` in ``(left, right)``."""
    verb, side = _VERBS[action // 2], action % 2
    row = np.zeros(NUM_STATES)
    target = left if side == LEFT else right
    for new, prob in _slot_outcomes(target, verb, success):
        if prob == 0.0:
            continue
        rolls_across = side == RIGHT and verb == "tap" and target == SMALL_BALL and new == EMPTY
        if new is None or (rolls_across and left != EMPTY):
            row[INVALID] += prob  # dropped, pushed or stopped in the middle of the table
        elif side == LEFT:
            row[state_index(new, right)] += prob
        else:
            row[state_index(left, new)] += prob
    return row


def recycling_world(*, success: float = 0.9, discount: float = 0.9) -> MDP:
    """The recycling game's world model (see the module docstring).

    Args:
        success: probability ``s`` in ``(0, 1]`` that a tap or a grasp does what it
            is meant to (otherwise nothing changes).
        discount: ``gamma`` in ``[0, 1)``.

    Returns:
        a dense :class:`~models.mdp.MDP` with ``transitions`` of shape ``[6, 17, 17]``,
        state labels :data:`STATE_LABELS` and action labels :data:`ACTIONS`.
    """
    success_value = float(success)
    if not np.isfinite(success_value) or not 0.0 < success_value <= 1.0:
        raise ValueError(f"success must be a probability in (0, 1], got {success}")
    transitions = np.zeros((len(ACTIONS), NUM_STATES, NUM_STATES))
    for action in range(len(ACTIONS)):
        for left in range(len(OBJECTS)):
            for right in range(len(OBJECTS)):
                transitions[action, state_index(left, right)] = _transition_row(
                    left, right, action, success_value
                )
        transitions[action, INVALID, INVALID] = 1.0
    return MDP(transitions, discount, state_labels=STATE_LABELS, action_labels=ACTIONS)


def task_reward(goal: float = 1.0, invalid: float = -1.0) -> np.ndarray:
    """The task's state reward ``r(x)``: ``goal`` at ``(∅, ∅)``, ``invalid`` at the
    invalid state, 0 elsewhere.

    Returns:
        ``[17]`` float array.
    """
    goal, invalid = float(goal), float(invalid)
    if not goal > 0:
        raise ValueError(f"the cleared table must be rewarded: goal must be > 0, got {goal}")
    if not (np.isfinite(goal) and np.isfinite(invalid)) or invalid > 0:
        raise ValueError(f"invalid must be finite and <= 0, got {invalid}")
    reward = np.zeros(NUM_STATES)
    reward[STATE_LABELS.index(GOAL_STATE)] = goal
    reward[INVALID] = invalid
    return reward
