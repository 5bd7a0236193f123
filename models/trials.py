"""Participants' trials as data: a long-format table mapped to padded arrays.

A social-learning experiment is a table with one row per trial: who the participant
is, the block (or session and condition) the trial belongs to, its order, the state
shown, who acted (the demonstrator, watched, or the participant), the action, and the
outcome where the participant saw one. :func:`trials_from_table` reads such a table (a
pandas ``DataFrame``, a mapping of column names to sequences, or a CSV path) through a
:class:`Columns` mapping, checks it, and returns :class:`Trials`: arrays of shape
``[participants, blocks, trials]`` padded with trials of weight zero, so that every
participant (with any number of blocks and trials) is one slice of one vmapped,
compiled program.

Every check runs on the table, before any JAX tracing, and raises ``ValueError``
naming the column and the first bad rows (0-based positions in the table).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass

import jax
import numpy as np

__all__ = ["Columns", "Trials", "trials_from_table", "NAJAR2020_COLUMNS"]

#: how many bad rows an error message lists
_SHOWN = 5


@dataclass(frozen=True)
class Columns:
    """Which column of the table holds what.

    Attributes:
        participant: the participant's identifier.
        block: the column, or tuple of columns, whose values together name a block
            (learning starts afresh in each block's states): e.g. ``("session",
            "condition")``.
        trial: the trial's order within its block (any increasing numbers).
        state: the state (task stimulus) index, ``0 <= state < num_states``.
        actor: who acted: ``demonstrator`` for a trial the participant watched,
            ``self_value`` (or, where ``self_value`` is ``None``, the row's own
            participant identifier) for the participant's own choice.
        action: the action index, ``0 <= action < num_actions``.
        outcome: the outcome the participant saw (a number; empty, ``NA`` or NaN where
            none was seen), or ``None`` where the table has none.
        condition: the column naming each block's condition (constant within a
            block), or ``None`` for one condition.
        demonstrator: the ``actor`` value of a demonstrator's trial.
        self_value: the ``actor`` value of an own trial (``None``: the participant id).
        state_offset: subtracted from ``state`` (1 where states are numbered from 1).
    """

    participant: str = "participant"
    block: str | tuple[str, ...] = "block"
    trial: str = "trial"
    state: str = "state"
    actor: str = "actor"
    action: str = "action"
    outcome: str | None = "outcome"
    condition: str | None = None
    demonstrator: str = "demonstrator"
    self_value: str | None = "self"
    state_offset: int = 0

    @property
    def block_columns(self) -> tuple[str, ...]:
        return (self.block,) if isinstance(self.block, str) else tuple(self.block)

    def required(self) -> tuple[str, ...]:
        names = (self.participant, *self.block_columns, self.trial, self.state, self.actor)
        optional = (self.action, self.outcome, self.condition)
        return tuple(dict.fromkeys(names + tuple(c for c in optional if c is not None)))


#: Najar, Bonnet, Bahrami & Palminteri (2020), Experiment 1 (``task1.csv``): a block is
#: a session's condition; ``cgb`` is 1 where the better option was chosen.
NAJAR2020_COLUMNS = Columns(
    participant="expid",
    block=("session", "condition.demskill"),
    trial="trial",
    state="state",
    actor="id",
    action="cgb",
    outcome="rgb",
    condition="condition.demskill",
    demonstrator="dem",
    self_value=None,
    state_offset=1,
)


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True, eq=False)
class Trials:
    """Padded ``[participants, blocks, trials]`` arrays of a table's trials.

    Attributes:
        states: ``[P, B, T]`` int32 state of each trial.
        actions: ``[P, B, T]`` int32 action taken (the demonstrator's or the
            participant's).
        own: ``[P, B, T]`` bool, the participant chose (else watched, or padding).
        watched: ``[P, B, T]`` bool, the demonstrator chose and the participant saw it.
        outcomes: ``[P, B, T]`` float outcome seen (0 where none).
        seen: ``[P, B, T]`` bool, an outcome was seen.
        block_conditions: ``[P, B]`` int32 index into ``conditions`` (0 for padding).
        block_valid: ``[P, B]`` bool, a real block (not padding).
        participants: the ``P`` participant identifiers, in order of first appearance.
        block_labels: per participant, its blocks' labels (tuples of block values).
        conditions: the condition names (``("all",)`` without a condition column).
        rows: ``[P, B, T]`` int64 position of each trial in the table (-1 padding).
        num_states, num_actions: the task's sizes.
    """

    states: np.ndarray
    actions: np.ndarray
    own: np.ndarray
    watched: np.ndarray
    outcomes: np.ndarray
    seen: np.ndarray
    block_conditions: np.ndarray
    block_valid: np.ndarray
    participants: tuple
    block_labels: tuple
    conditions: tuple
    rows: np.ndarray
    num_states: int
    num_actions: int

    _ARRAYS = (
        "states",
        "actions",
        "own",
        "watched",
        "outcomes",
        "seen",
        "block_conditions",
        "block_valid",
    )

    def tree_flatten(self):
        children = tuple(getattr(self, name) for name in self._ARRAYS)
        aux = (
            self.participants,
            self.block_labels,
            self.conditions,
            self.rows,
            self.num_states,
            self.num_actions,
        )
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        participants, block_labels, conditions, rows, num_states, num_actions = aux
        return cls(*children, participants, block_labels, conditions, rows, num_states, num_actions)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(participants, blocks, trials)``."""
        return tuple(self.states.shape)

    def own_choice_counts(self) -> np.ndarray:
        """``[P]`` number of own choices of each participant."""
        return np.asarray(self.own).sum((1, 2))


# -- reading ------------------------------------------------------------------------------------


def _read_columns(table) -> dict[str, np.ndarray]:
    """The table as ``{column: [rows] object array}``."""
    if isinstance(table, str | os.PathLike):
        with open(table, newline="") as handle:
            reader = csv.reader(handle)
            try:
                header = next(reader)
            except StopIteration:
                raise ValueError(f"the table {str(table)!r} is empty") from None
            body = list(reader)
        if any(len(row) != len(header) for row in body):
            bad = [i for i, row in enumerate(body) if len(row) != len(header)][:_SHOWN]
            raise ValueError(f"the table {str(table)!r} has rows of the wrong length: {bad}")
        return {
            name: np.array([row[i] for row in body], dtype=object) for i, name in enumerate(header)
        }
    if hasattr(table, "columns") and hasattr(table, "__getitem__"):  # a pandas DataFrame
        return {str(c): np.asarray(table[c].to_numpy(), dtype=object) for c in table.columns}
    if isinstance(table, Mapping):
        columns = {str(c): np.asarray(list(v), dtype=object) for c, v in table.items()}
        lengths = {len(v) for v in columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"the table's columns have different lengths: {sorted(lengths)}")
        return columns
    raise ValueError(
        f"table must be a pandas DataFrame, a mapping of columns or a CSV path, got "
        f"{type(table).__name__}"
    )


def _missing(value) -> bool:
    if value is None:
        return True
    if isinstance(value, str):
        return value.strip() in ("", "NA", "NaN", "nan", "None")
    try:
        return math.isnan(float(value))
    except (TypeError, ValueError):
        return False


def _bad_rows(mask: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(mask)[:_SHOWN]]


def _as_numbers(values: np.ndarray, column: str, *, allow_missing: bool) -> np.ndarray:
    """``[rows]`` floats of a column (NaN where missing, if allowed)."""
    out = np.full(len(values), np.nan)
    bad = np.zeros(len(values), bool)
    for i, value in enumerate(values):
        if _missing(value):
            bad[i] = not allow_missing
            continue
        try:
            out[i] = float(value)
        except (TypeError, ValueError):
            bad[i] = True
    if bad.any():
        raise ValueError(
            f"column {column!r} must hold numbers"
            + ("" if allow_missing else " on every row")
            + f"; bad rows {_bad_rows(bad)} (values {[values[i] for i in _bad_rows(bad)]})"
        )
    return out


def _as_indices(
    values: np.ndarray, column: str, size: int, offset: int, what: str, rows: np.ndarray
) -> np.ndarray:
    """Integer indices ``0 <= index < size`` of the ``rows`` of a column."""
    numbers = _as_numbers(values, column, allow_missing=True) - offset
    missing = rows & np.isnan(numbers)
    if missing.any():
        raise ValueError(f"column {column!r} has no {what} on rows {_bad_rows(missing)}")
    fractional = rows & ~np.isnan(numbers) & (numbers != np.round(numbers))
    if fractional.any():
        raise ValueError(
            f"column {column!r} must hold whole numbers; bad rows {_bad_rows(fractional)}"
        )
    outside = rows & ~np.isnan(numbers) & ((numbers < 0) | (numbers >= size))
    if outside.any():
        shown = _bad_rows(outside)
        raise ValueError(
            f"column {column!r}: {what} outside the task's {size} {what}s (0..{size - 1}"
            + (f" after subtracting {offset}" if offset else "")
            + f") on rows {shown} (values {[values[i] for i in shown]})"
        )
    return np.where(np.isnan(numbers), 0, numbers).astype(np.int32)


def _key(value) -> str:
    """A value as the string that identifies it (``3``, ``3.0`` and ``"3"`` alike)."""
    if isinstance(value, float | np.floating) and float(value).is_integer():
        return str(int(value))
    return str(value).strip()


def trials_from_table(
    table, *, num_states: int, num_actions: int, columns: Columns = Columns()
) -> Trials:
    """Read a long-format table of trials (one row per trial) into :class:`Trials`.

    Args:
        table: a pandas ``DataFrame``, a mapping ``{column: sequence}``, or a CSV path.
        num_states: the task's number of states.
        num_actions: the task's number of actions.
        columns: which column holds what (:class:`Columns`; :data:`NAJAR2020_COLUMNS`
            for Najar et al.'s Experiment 1).

    Returns:
        :class:`Trials`, participants in order of first appearance, blocks in order of
        their first trial, padded with trials of weight zero to the largest block.

    Raises:
        ValueError: a missing column; an ``actor`` value that is neither the
            demonstrator's nor the participant's; an own trial without an action; an
            action or state outside the task; a non-numeric outcome; trials not in
            increasing order within a block; a condition that changes within a block;
            a participant with no own choices. Each names the column (or participant)
            and the first bad rows.
    """
    for name, value in (("num_states", num_states), ("num_actions", num_actions)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if not isinstance(columns, Columns):
        raise ValueError(f"columns must be a models.trials.Columns, got {columns!r}")
    data = _read_columns(table)
    missing = [c for c in columns.required() if c not in data]
    if missing:
        raise ValueError(f"the table has no column {missing} (it has {sorted(data)})")
    num_rows = len(data[columns.participant])
    if num_rows == 0:
        raise ValueError("the table has no rows")

    participant = np.array([_key(v) for v in data[columns.participant]], dtype=object)
    actor = np.array([_key(v) for v in data[columns.actor]], dtype=object)
    watched = actor == columns.demonstrator
    own = actor == participant if columns.self_value is None else actor == columns.self_value
    unknown = ~(own | watched)
    if unknown.any():
        shown = _bad_rows(unknown)
        expected = (
            "the row's participant id" if columns.self_value is None else repr(columns.self_value)
        )
        raise ValueError(
            f"column {columns.actor!r} has values that are neither the demonstrator's "
            f"({columns.demonstrator!r}) nor {expected} on rows {shown} (values "
            f"{[data[columns.actor][i] for i in shown]})"
        )
    every = np.ones(num_rows, bool)
    states = _as_indices(
        data[columns.state], columns.state, num_states, columns.state_offset, "state", every
    )
    # an own choice must have an action; a watched one with none is one not recognised
    actions = _as_indices(data[columns.action], columns.action, num_actions, 0, "action", own)
    unrecognised = watched & np.array([_missing(v) for v in data[columns.action]])
    watched = watched & ~unrecognised
    if columns.outcome is None:
        outcomes = np.full(num_rows, np.nan)
    else:
        outcomes = _as_numbers(data[columns.outcome], columns.outcome, allow_missing=True)
    order = _as_numbers(data[columns.trial], columns.trial, allow_missing=False)
    block = np.array(
        [
            "\x1f".join(_key(v) for v in values)
            for values in zip(*(data[c] for c in columns.block_columns))
        ],
        dtype=object,
    )
    condition = (
        np.array([_key(v) for v in data[columns.condition]], dtype=object)
        if columns.condition is not None
        else np.full(num_rows, "all", dtype=object)
    )

    participants = tuple(dict.fromkeys(participant))
    conditions = tuple(dict.fromkeys(condition))
    layout = []  # per participant: per block, its rows in trial order
    for who in participants:
        mine = np.flatnonzero(participant == who)
        if not own[mine].any():
            raise ValueError(
                f"participant {who!r} (column {columns.participant!r}) has no own choices: "
                f"nothing of theirs to fit (rows {[int(i) for i in mine[:_SHOWN]]})"
            )
        blocks = []
        for label in dict.fromkeys(block[mine]):
            rows = mine[block[mine] == label]
            steps = np.diff(order[rows])
            if (steps <= 0).any():
                bad = [int(rows[i + 1]) for i in np.flatnonzero(steps <= 0)[:_SHOWN]]
                raise ValueError(
                    f"column {columns.trial!r}: trials are not in increasing order within "
                    f"participant {who!r}'s block {label.split(chr(31))}; rows {bad}"
                )
            if len(set(condition[rows])) > 1:
                raise ValueError(
                    f"column {columns.condition!r} changes within participant {who!r}'s block "
                    f"{label.split(chr(31))}: {sorted(set(condition[rows]))}"
                )
            blocks.append((tuple(label.split("\x1f")), rows))
        layout.append(blocks)

    num_blocks = max(len(blocks) for blocks in layout)
    num_trials = max(len(rows) for blocks in layout for _, rows in blocks)
    shape = (len(participants), num_blocks, num_trials)
    index = np.full(shape, -1, np.int64)
    block_conditions = np.zeros(shape[:2], np.int32)
    block_valid = np.zeros(shape[:2], bool)
    for p, blocks in enumerate(layout):
        for b, (_, rows) in enumerate(blocks):
            index[p, b, : len(rows)] = rows
            block_conditions[p, b] = conditions.index(condition[rows[0]])
            block_valid[p, b] = True
    real = index >= 0
    at = np.where(real, index, 0)
    seen = real & ~np.isnan(outcomes[at])
    return Trials(
        states=np.where(real, states[at], 0).astype(np.int32),
        actions=np.where(real, actions[at], 0).astype(np.int32),
        own=real & own[at],
        watched=real & watched[at],
        outcomes=np.where(seen, outcomes[at], 0.0),
        seen=seen,
        block_conditions=block_conditions,
        block_valid=block_valid,
        participants=participants,
        block_labels=tuple(tuple(label for label, _ in blocks) for blocks in layout),
        conditions=conditions,
        rows=index,
        num_states=int(num_states),
        num_actions=int(num_actions),
    )
