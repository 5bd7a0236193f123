"""Table 1 of the paper: imitation in the recycling game from two demonstrations.

Run as ``python -m experiments table1 [--out DIR] [--seed S]``; in Python,
``write(run(Table1Config(seed=S)), out_dir)``.

The world is :func:`models.worlds.recycling.recycling_world` (its docstring derives the
transition model and the task reward). The learner knows that world model (the
teacher's and its own are the same here) and infers the reward from a
demonstration by Bayesian IRL:

* reward ``r(x) = theta[x]`` for the 17 states, prior uniform on ``[-1, 1]^17``
  (the paper's box);
* Boltzmann likelihood ``L_r(x, a) = softmax_a(eta Q_r(x, a))`` with fixed
  ``eta = 2`` (:data:`ETA`). Both Table 1 demonstrations are recovered for any
  ``eta`` in ``[0.5, 10]`` that we tried, and Fig. 5 barely changes over ``[1, 5]``;
  2 is a middle value;
* the paper's *MAP selection*: the reward of highest posterior density, found
  by :func:`inference.kernels.map_estimate.find_map` (Adam from several random starts, the best one
  kept). The learned policy is greedy on ``Q`` of that reward, replanned to full
  precision.

Demonstrations (:data:`DEMO1`, :data:`DEMO2`):

* Demo 1 is error free: in each of the 15 non-terminal valid states every optimal
  action is shown once (both in states where two are optimal): 21 pairs.
* Demo 2 is incomplete and inaccurate: ``(∅, Ball)`` is not shown and
  ``(Ball, Ball)`` is shown with the wrong ``GrR``; in the states with two optimal
  actions one of them is shown, as in the paper's table: 14 pairs.

Outputs, written atomically by :func:`write` (``DIR/table1/`` of the command):
``table1.csv`` (columns ``state, demo1,
learned1, demo2, learned2``; several actions are joined by ``|``, an empty cell is
a state not demonstrated) and ``table1.md``, the same table in markdown. A learned
cell lists every action whose ``Q`` is within :data:`TIE_TOLERANCE` (relative) of
the best, i.e. the ties of the learned greedy policy up to numerical precision.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from experiments.entry import Experiment
from experiments.files import atomic_write_text, markdown_table, read_csv, write_csv
from experiments.piece import Piece, Run
from experiments.settings import config_from_sizes
from inference.kernels.map_estimate import find_map
from models.birl import BIRLProblem
from models.checks import check_seed
from models.demonstration import Demonstration
from models.mdp import MDP
from models.planning import optimal_actions, value_iteration
from models.priors import uniform_box
from models.worlds.recycling import ACTIONS, TABLE_STATES, recycling_world

__all__ = [
    "ETA",
    "PRIOR_LOW",
    "PRIOR_HIGH",
    "MAP_RESTARTS",
    "MAP_STEPS",
    "MAP_LEARNING_RATE",
    "MAP_PLANNING",
    "TIE_TOLERANCE",
    "DEMO1",
    "DEMO2",
    "CSV_COLUMNS",
    "Table1Config",
    "Table1Result",
    "table_demonstration",
    "birl_problem",
    "learned_q_values",
    "learned_actions",
    "run_table1",
    "run",
    "table_markdown",
    "write",
    "EXPERIMENT",
]

ETA = 2.0
"""Confidence ``eta`` of the Boltzmann likelihood."""
PRIOR_LOW, PRIOR_HIGH = -1.0, 1.0
"""The uniform reward prior's box."""
MAP_RESTARTS = 2
"""Random starts of the MAP search; the best is kept."""
MAP_STEPS = 150
"""Adam steps per start (the log joint stops changing the policy well before)."""
MAP_LEARNING_RATE = 0.2
"""Adam step size (projected onto the prior's box)."""
MAP_PLANNING = {"tolerance": 1e-4}
"""Value-iteration options inside the MAP search.

A relative tolerance of 1e-4 is plenty for a gradient step (the learned policy is
read off a full-precision solve afterwards).
"""
TIE_TOLERANCE = 1e-4
"""Relative tolerance (times ``max |Q|``) under which learned actions count as tied."""

CSV_COLUMNS = ("state", "demo1", "learned1", "demo2", "learned2")

DEMO1: dict[str, tuple[str, ...]] = {
    "(∅, Ball)": ("TcR",),
    "(∅, Box)": ("GrR",),
    "(∅, ball)": ("TpR",),
    "(Ball, ∅)": ("TcL",),
    "(Ball, Ball)": ("TcL", "TcR"),
    "(Ball, Box)": ("TcL", "GrR"),
    "(Ball, ball)": ("TcL",),
    "(Box, ∅)": ("GrL",),
    "(Box, Ball)": ("GrL", "TcR"),
    "(Box, Box)": ("GrL", "GrR"),
    "(Box, ball)": ("GrL",),
    "(ball, ∅)": ("TpL",),
    "(ball, Ball)": ("TpL", "TcR"),
    "(ball, Box)": ("TpL", "GrR"),
    "(ball, ball)": ("TpL",),
}
"""Table 1, column "Demo 1": every optimal action of each non-terminal valid state."""

DEMO2: dict[str, tuple[str, ...]] = {
    **DEMO1,
    "(∅, Ball)": (),  # not demonstrated
    "(Ball, Ball)": ("GrR",),  # demonstrated wrongly
    "(Ball, Box)": ("TcL",),
    "(Box, Ball)": ("GrL",),
    "(Box, Box)": ("GrL",),
    "(ball, Ball)": ("TpL",),
    "(ball, Box)": ("TpL",),
}
"""Table 1, column "Demo 2": incomplete (``(∅, Ball)``) and inaccurate (``(Ball, Ball)``)."""


def table_demonstration(mdp: MDP, table: dict[str, tuple[str, ...]]) -> Demonstration:
    """The demonstration ``H`` of a table column: one pair per (state, listed action).

    Args:
        mdp: the recycling world (for the labels).
        table: ``{state label: (action labels, ...)}``; an empty tuple is a state
            not demonstrated.

    Returns:
        a :class:`Demonstration` with ``sum_x |table[x]|`` pairs in table order.
    """
    if not isinstance(table, dict):
        raise ValueError(f"table must map state labels to action tuples, got {type(table)}")
    pairs = []
    for state, actions in table.items():
        if isinstance(actions, str):
            raise ValueError(f"the actions of {state!r} must be a tuple of labels, got {actions!r}")
        pairs.extend((state, action) for action in actions)
    return Demonstration.from_pairs(mdp, pairs)


def birl_problem(mdp: MDP, eta: float = ETA) -> BIRLProblem:
    """The BIRL posterior of the recycling experiments (uniform box prior, fixed ``eta``)."""
    return BIRLProblem(
        mdp,
        uniform_box(PRIOR_LOW, PRIOR_HIGH),
        eta=eta,
        planning=dict(MAP_PLANNING),
    )


def learned_q_values(
    problem: BIRLProblem,
    demonstration: Demonstration,
    key,
    *,
    num_restarts: int = MAP_RESTARTS,
    num_steps: int = MAP_STEPS,
    learning_rate: float = MAP_LEARNING_RATE,
):
    """``Q`` of the MAP reward, replanned at full precision; pure (``jit``/``vmap`` it).

    Args:
        problem: the posterior.
        demonstration: the pairs.
        key: PRNG key of the MAP restarts.
        num_restarts, num_steps, learning_rate: the MAP search.

    Returns:
        ``(q_values [S, A], reward [S], log_joint [])``.
    """
    result = find_map(
        problem,
        demonstration,
        key,
        num_restarts=num_restarts,
        num_steps=num_steps,
        learning_rate=learning_rate,
    )
    reward = result.params[problem.param_site]
    q_values = value_iteration(problem.mdp, problem.reward(reward)).q_values
    return q_values, reward, result.log_joint


def learned_actions(q_values, tolerance: float = TIE_TOLERANCE) -> np.ndarray:
    """``[S, A]`` mask of the greedy actions of ``q_values`` (ties within ``tolerance``).

    Args:
        q_values: ``[S, A]``.
        tolerance: relative to ``max |Q|`` (at least 1).
    """
    q_values = np.asarray(q_values)
    if q_values.ndim != 2:
        raise ValueError(f"q_values must be [S, A], got shape {q_values.shape}")
    atol = tolerance * max(1.0, float(np.max(np.abs(q_values))))
    return np.asarray(optimal_actions(q_values, atol))


def _cell(actions) -> str:
    return "|".join(actions)


def run_table1(seed: int = 0, *, mdp: MDP | None = None, eta: float = ETA) -> list[dict]:
    """Fit both demonstrations and assemble Table 1.

    Args:
        seed: PRNG seed of the MAP restarts.
        mdp: the world (default :func:`recycling_world`).
        eta: likelihood confidence.

    Returns:
        15 rows ``{state, demo1, learned1, demo2, learned2}`` in the paper's order,
        actions joined by ``|``.
    """
    seed = check_seed(seed)
    mdp = recycling_world() if mdp is None else mdp
    fit = jax.jit(lambda problem, demo, key: learned_q_values(problem, demo, key)[0])
    keys = jax.random.split(jax.random.key(seed), 2)
    learned = {}
    problem = birl_problem(mdp, eta)
    for column, table, key in (("learned1", DEMO1, keys[0]), ("learned2", DEMO2, keys[1])):
        learned[column] = learned_actions(fit(problem, table_demonstration(mdp, table), key))
    rows = []
    for state in TABLE_STATES:
        x = mdp.state_index(state)
        row = {"state": state, "demo1": _cell(DEMO1[state]), "demo2": _cell(DEMO2[state])}
        for column, mask in learned.items():
            row[column] = _cell(ACTIONS[a] for a in np.flatnonzero(mask[x]))
        rows.append(row)
    return rows


def table_markdown(rows: list[dict]) -> str:
    """Table 1 as markdown (a one-line caption, then the table; ``—`` for not shown)."""
    shown = [{c: (row[c] or "—").replace("|", ", ") for c in CSV_COLUMNS} for row in rows]
    header = (
        "Table 1 (recycling game): demonstrated and learned actions. Demo 2 leaves "
        "(∅, Ball) out (—) and shows GrR in (Ball, Ball).\n\n"
    )
    return header + markdown_table(shown, list(CSV_COLUMNS)) + "\n"


@dataclass(frozen=True)
class Table1Config:
    """The settings of Table 1.

    Attributes:
        seed: PRNG seed of the MAP restarts.
        eta: likelihood confidence.
    """

    seed: int = 0
    eta: float = ETA

    def __post_init__(self):
        check_seed(self.seed)


class Table1Result(NamedTuple):
    """What :func:`run` returns."""

    rows: list[dict]
    """15 rows with the keys of ``CSV_COLUMNS`` (see :func:`run_table1`)."""


def run(config: Table1Config) -> Table1Result:
    """Table 1 for ``config`` (:func:`run_table1` on the recycling world)."""
    return Table1Result(run_table1(config.seed, eta=config.eta))


def write(result: Table1Result, out_dir) -> list[Path]:
    """Write ``table1.csv`` and ``table1.md`` into ``out_dir``, atomically."""
    out_dir = Path(out_dir)
    return [
        write_csv(out_dir / "table1.csv", result.rows, CSV_COLUMNS),
        atomic_write_text(out_dir / "table1.md", table_markdown(result.rows)),
    ]


# -- the command's piece and report section -----------------------------------------------------


def _table_piece(command: Run) -> dict:
    config = config_from_sizes(Table1Config, command.sizes["table1"], command.seed)
    write(run(config), command.out / "table1")
    return {}


def pieces(sizes: dict) -> list[Piece]:
    """One table."""
    outputs = ("table1/table1.csv", "table1/table1.md")
    return [Piece("table1/table", outputs, _table_piece, sizes["table1"])]


def _optimal_states(rows: list[dict], column: str) -> int:
    # Demo 1 lists every optimal action of each state
    return sum(
        bool(row[column]) and set(str(row[column]).split("|")) <= set(str(row["demo1"]).split("|"))
        for row in rows
    )


def section(out: Path, manifest: dict) -> list[str]:
    """Table 1's section of ``report.md``."""
    from experiments.section import done, not_run, run_line

    lines = ["## Recycling game: imitation from two demonstrations (Table 1)", ""]
    if not done(manifest, out, "table1/table"):
        return lines + [not_run("table1"), ""]
    rows = read_csv(out / "table1/table1.csv")
    table = (out / "table1/table1.md").read_text().strip()
    return lines + [
        table,
        "",
        "**Shows:** for each of the 15 states, the demonstrated actions and the policy "
        "learned from them by BIRL (MAP reward, uniform prior, eta = 2).",
        "",
        "**Paper:** the learned policy is optimal for both demonstrations — for Demo 2 also "
        "in (∅, Ball), never shown, and in (Ball, Ball), shown wrongly.",
        "",
        f"**Here:** learned actions optimal in {_optimal_states(rows, 'learned1')} of "
        f"{len(rows)} states for Demo 1 and {_optimal_states(rows, 'learned2')} of "
        f"{len(rows)} for Demo 2.",
        "",
        "Data: [table1.csv](table1/table1.csv). " + run_line(manifest, "table1/table"),
        "",
    ]


EXPERIMENT = Experiment(
    name="table1",
    summary="Table 1: imitation in the recycling game",
    config=Table1Config,
    full={},
    quick={},
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""Table 1's entry in :mod:`experiments.registry`."""
