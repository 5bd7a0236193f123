"""The design of a participants' experiment, read from its table, and runs simulated on it.

What a simulation needs besides a learner's parameters (:func:`models.simulation.simulate_block`):
per participant and block, which trials are the participant's own and which are
watched, the state of each trial, what the demonstrator chose, and every option's
probability of a win. :func:`design_from_trials` reads these from the table the
:class:`~models.trials.Trials` came from (the same :class:`~models.trials.Columns`, plus
one probability column per action), :func:`simulate_design` runs a learner through
every block at once (vmapped, no loop over participants or trials), and
:func:`simulated_trials` puts a simulated run back into :class:`~models.trials.Trials`,
ready to be fitted as the data were.

States are numbered within each block as :func:`models.participants.participants_data`
numbers them (in order of appearance), so the win probabilities are ``[P, B, S, A]``
with ``S`` the most states any block shows.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from models.learners import LearnerParams
from models.simulation import SimulatedBlock, simulate_block
from models.trials import Columns, Trials, trials_from_table

__all__ = [
    "Design",
    "design_from_trials",
    "design_from_table",
    "simulate_design",
    "simulated_trials",
]

#: how many bad rows an error message lists
_SHOWN = 5


@dataclass(frozen=True, eq=False)
class Design:
    """Every block's design, ``[participants, blocks, ...]``.

    Attributes:
        states: ``[P, B, T]`` int32 state of each trial, numbered within its block.
        own: ``[P, B, T]`` bool, the participant chooses.
        watched: ``[P, B, T]`` bool, the participant watches the demonstrator choose.
        demonstrator_actions: ``[P, B, T]`` int32 the demonstrator's choice (0 where
            not watched).
        win_probabilities: ``[P, B, S, A]`` the probability that an action's outcome
            is 1 (else 0) in each of the block's states (0 in states it does not show).
        block_conditions: ``[P, B]`` int32 index into the trials' conditions.
        block_valid: ``[P, B]`` bool, a real block (not padding).
    """

    states: np.ndarray
    own: np.ndarray
    watched: np.ndarray
    demonstrator_actions: np.ndarray
    win_probabilities: np.ndarray
    block_conditions: np.ndarray
    block_valid: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(participants, blocks, trials)``."""
        return tuple(self.states.shape)


def _probability_columns(probabilities, num_actions: int) -> tuple[str, ...]:
    if isinstance(probabilities, str) or not all(isinstance(c, str) for c in probabilities):
        raise ValueError(
            f"probabilities must be a sequence of column names, one per action, got "
            f"{probabilities!r}"
        )
    names = tuple(probabilities)
    if len(names) != num_actions:
        raise ValueError(
            f"probabilities must name one column per action ({num_actions}), got {names!r}"
        )
    return names


def design_from_trials(trials: Trials, table, probabilities) -> Design:
    """The design of ``trials``, with win probabilities from ``table``'s columns.

    Args:
        trials: :func:`models.trials.trials_from_table` of ``table``.
        table: the same table (``DataFrame``, mapping of columns or CSV path).
        probabilities: one column per action, in the order of the action indices:
            ``probabilities[a]`` holds the probability that action ``a`` wins, on each
            of the participant's own trials (e.g. ``("p2", "p1")`` for Najar et al.,
            whose action 1 is the better option, ``p1``).

    Raises:
        ValueError: not one column per action; a column the table lacks; a value that
            is not a number on an own trial, or outside [0, 1]; a probability that
            changes within a block's state. Each names the column (and the rows, or
            the participant and block).
    """
    from models.participants import participants_data
    from models.trials import _as_numbers, _bad_rows, _read_columns

    if not isinstance(trials, Trials):
        raise ValueError(f"trials must be models.trials.Trials, got {type(trials).__name__}")
    names = _probability_columns(probabilities, trials.num_actions)
    data = _read_columns(table)
    missing = [c for c in names if c not in data]
    if missing:
        raise ValueError(f"the table has no probability column {missing} (it has {sorted(data)})")
    rows = np.asarray(trials.rows)
    own = np.asarray(trials.own)
    if rows.max() >= len(data[names[0]]):
        raise ValueError(
            "the table has fewer rows than the trials read from it: not the same table"
        )
    used = np.zeros(len(data[names[0]]), bool)
    used[rows[own]] = True  # only own trials draw outcomes
    values = []
    for name in names:
        column = _as_numbers(data[name], name, allow_missing=True)
        bad = used & np.isnan(column)
        if bad.any():
            raise ValueError(
                f"column {name!r} has no probability on own-trial rows {_bad_rows(bad)}"
            )
        outside = used & ~np.isnan(column) & ((column < 0) | (column > 1))
        if outside.any():
            shown = _bad_rows(outside)
            raise ValueError(
                f"column {name!r} must hold probabilities in [0, 1]; bad rows {shown} "
                f"(values {[data[name][i] for i in shown]})"
            )
        values.append(column)
    by_row = np.stack(values, axis=-1)  # [rows, A]

    local = participants_data(trials, eta=None)["states"]  # the model's numbering
    num_states = int(local.max()) + 1
    shape = trials.shape[:2] + (num_states, trials.num_actions)
    high = np.full(shape, -np.inf)
    low = np.full(shape, np.inf)
    p, b, t = np.nonzero(own)
    found = by_row[rows[p, b, t]]  # [own trials, A]
    np.maximum.at(high, (p, b, local[p, b, t]), found)
    np.minimum.at(low, (p, b, local[p, b, t]), found)
    changes = np.isfinite(high) & (high - low > 1e-12)
    if changes.any():
        where = tuple(int(i) for i in np.argwhere(changes)[0])
        column = names[where[3]]
        raise ValueError(
            f"column {column!r} changes within participant {trials.participants[where[0]]!r}'s "
            f"block {list(trials.block_labels[where[0]][where[1]])} (one state): "
            f"{low[where]} to {high[where]}"
        )
    watched = np.asarray(trials.watched)
    return Design(
        states=local.astype(np.int32),
        own=own,
        watched=watched,
        demonstrator_actions=np.where(watched, np.asarray(trials.actions), 0).astype(np.int32),
        win_probabilities=np.where(np.isfinite(high), high, 0.0),
        block_conditions=np.asarray(trials.block_conditions),
        block_valid=np.asarray(trials.block_valid),
    )


def design_from_table(
    table,
    *,
    num_states: int,
    num_actions: int,
    columns: Columns = Columns(),
    probabilities,
) -> tuple[Trials, Design]:
    """:func:`models.trials.trials_from_table` and :func:`design_from_trials` of one table."""
    trials = trials_from_table(
        table, num_states=num_states, num_actions=num_actions, columns=columns
    )
    return trials, design_from_trials(trials, table, probabilities)


def simulate_design(learner: str, params: LearnerParams, key, design: Design) -> SimulatedBlock:
    """Run ``learner`` through every block of ``design`` at once.

    Args:
        learner: one of :data:`models.learners.LEARNERS`.
        params: :class:`~models.learners.LearnerParams` whose leaves are ``[..., P,
            B]`` (``weights`` ``[..., P, B, 2]``): a participant's parameters in each
            block (the imitation parameter of the block's condition). Leading axes
            (posterior draws) are vmapped too.
        key: PRNG key, split into one key per block (and leading index).
        design: the :class:`Design`.

    Returns:
        :class:`~models.simulation.SimulatedBlock` of ``[..., P, B, T]`` arrays.
    """
    batch = np.shape(params.alpha)
    if batch[-2:] != design.shape[:2]:
        raise ValueError(
            f"params must be [..., P, B] = [..., {design.shape[0]}, {design.shape[1]}], "
            f"got alpha of shape {batch}"
        )
    keys = jax.random.split(key, int(np.prod(batch)))
    keys = keys.reshape(batch + keys.shape[1:])  # raw keys keep their trailing [2]
    fields = (
        design.states,
        design.own,
        design.watched,
        design.demonstrator_actions,
        design.win_probabilities,
    )
    params = jax.tree.map(jnp.asarray, params)
    return _simulate_blocks(
        learner, len(batch) - 2, params, keys, *(jnp.asarray(f) for f in fields)
    )


@functools.partial(jax.jit, static_argnames=("learner", "leading"))
def _simulate_blocks(learner: str, leading: int, params, keys, *fields):
    """:func:`simulate_design`'s program: one per learner and number of leading axes,
    so that a loop of simulations (recovery studies) compiles once."""

    def block(params, key, states, own, watched, demo, win):
        return simulate_block(learner, params, key, states, own, watched, demo, win)

    run = block
    for _ in range(2):  # blocks, then participants
        run = jax.vmap(run, in_axes=(0, 0, 0, 0, 0, 0, 0))
    for _ in range(leading):  # posterior draws share the design
        run = jax.vmap(run, in_axes=(0, 0) + (None,) * len(fields))
    return run(params, keys, *fields)


def simulated_trials(trials: Trials, simulated: SimulatedBlock) -> Trials:
    """``trials`` with the own choices and outcomes of one simulated run.

    Args:
        trials: the trials the design was read from.
        simulated: :func:`simulate_design` with no leading axes (``[P, B, T]``).

    Returns:
        :class:`~models.trials.Trials`: the simulated actions on own trials, the
        demonstrator's where watched, and the simulated outcomes on own trials.
    """
    actions = np.asarray(simulated.actions)
    if actions.shape != trials.shape:
        raise ValueError(f"a simulated run of shape {actions.shape}, trials of {trials.shape}")
    own = np.asarray(trials.own)
    seen = own & np.asarray(simulated.seen, bool)
    return dataclasses.replace(
        trials,
        actions=np.where(own, actions, np.asarray(trials.actions)).astype(np.int32),
        outcomes=np.where(seen, np.asarray(simulated.outcomes, float), 0.0),
        seen=seen,
    )
