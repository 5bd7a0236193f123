"""Active querying of the demonstrator: does asking where the posterior is unsure pay?

Run as ``python -m experiments active-learning [--out DIR] [--seed S] [--quick]``; in
Python, ``write(run(ActiveLearningConfig(runs=R, budget=B, seed=S)), out_dir)``.

The loop is :func:`inference.workflows.active.query_runs`: from a small demonstration the
learner fits its reward posterior (a Laplace approximation, refitted from the
previous mode after every answer), scores the queryable states by a criterion
(:mod:`inference.workflows.query_criteria`), asks the simulated demonstrator (Boltzmann under
the true reward, with the learner's ``eta``) at the best one and adds the answer.
Every criterion runs the same ``runs`` paired runs: run ``r`` starts from the same
demonstration and uses the same PRNG key under every criterion.

Worlds (:data:`WORLDS`):

* ``gridworld`` -- the 8 x 8 gridworld of :mod:`models.worlds.gridworld` (64 states,
  slip 0.1, discount 0.9), true reward +1 at the goal (0, 7), -1 at three traps
  (:data:`GRID_TRAPS`), 0 elsewhere; prior uniform on ``[-1, 1]^64``; ``eta = 10``
  (:data:`GRID_ETA`). A run starts from :data:`FIRST_PAIRS` pairs at uniformly drawn
  states. Any of the 64 states may be asked.
* ``recycling`` -- the recycling game (:mod:`models.worlds.recycling`) with the
  posterior of :mod:`experiments.recycling` (uniform prior on ``[-1, 1]^17``,
  ``eta = 2``): the learner asks which action to take for an object configuration;
  the 15 non-terminal valid configurations (:data:`~models.worlds.recycling.TABLE_STATES`)
  may be asked, not the cleared table or the failed game, which are absorbing. A run
  starts from :data:`FIRST_PAIRS` pairs at uniformly drawn configurations.

Measures, after 0, 1, ..., ``budget`` answers, of the learner's policy (the action
most probably optimal per state, :func:`inference.workflows.active.learned_policy`), each
averaged over the states that may be asked (64, or the 15 configurations):

* ``policy_loss_fraction`` -- the fraction of those states whose action is not
  optimal for the true reward;
* ``evd_return`` -- the expected value difference: the mean over start states of
  ``V*(x) - V^pi(x)`` under the true reward, in units of discounted return.

Outputs (``DIR/active-learning/``), written atomically by :func:`write`:

* ``active_learning.csv`` -- one row per world, criterion and number of queries: the
  mean over runs of both measures and 95% Student-t intervals
  (:func:`experiments.intervals.t_interval`);
* ``active_learning_paired.csv`` / ``.md`` -- for each world and active criterion,
  after :data:`COMPARE_AFTER` queries: the mean paired difference, criterion minus
  random, of both measures over the runs (negative: the criterion does better) and
  its 95% t-interval;
* ``active_learning.png`` -- both measures against the number of queries.

How short the refits may be is measured by :func:`laplace_refit_study` (one round of
40 Adam steps from the previous mode, the default, is as good as a cold search) and,
for the NUTS loop :func:`inference.workflows.active.query_loop`, by :func:`refit_warmup_study`
(50 warm-up steps from the previous posterior mean are at the Monte Carlo floor); the
numbers are in the docstrings of :mod:`inference.workflows.active`.
"""

from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments.entry import Experiment
from experiments.files import atomic_write_text, markdown_table, read_csv, write_csv
from experiments.intervals import t_interval
from experiments.piece import Piece, Run
from experiments.settings import config_from_sizes
from inference.workflows.active import (
    LaplaceDraws,
    expected_value_difference,
    query_runs,
    queryable_states,
)
from inference.workflows.query_criteria import CRITERIA
from models.birl import BIRLProblem
from models.checks import check_count, check_seed
from models.demonstration import Demonstration
from models.mdp import MDP
from models.planning import optimal_actions, value_iteration
from models.priors import uniform_box

__all__ = [
    "WORLDS",
    "GRID_SIZE",
    "GRID_GOAL",
    "GRID_TRAPS",
    "GRID_ETA",
    "FIRST_PAIRS",
    "COMPARE_AFTER",
    "CSV_COLUMNS",
    "PAIRED_COLUMNS",
    "World",
    "make_world",
    "first_demonstrations",
    "ActiveLearningConfig",
    "ActiveLearningResult",
    "evaluate",
    "run",
    "paired_markdown",
    "figure",
    "write",
    "EXPERIMENT",
]

WORLDS = ("gridworld", "recycling")
GRID_SIZE = 8
GRID_GOAL = (0, 7)
GRID_TRAPS = ((1, 5), (3, 3), (5, 6))
GRID_ETA = 10.0
"""The gridworld demonstrator's (and the learner's) confidence: values differ by a few
hundredths far from the goal, so a smaller ``eta`` makes most answers coin flips."""
FIRST_PAIRS = 4
"""Pairs of the first demonstration of every run."""
COMPARE_AFTER = 10
"""Queries after which the criteria are compared with random."""
CSV_COLUMNS = (
    "world",
    "criterion",
    "queries",
    "runs",
    "mean_policy_loss_fraction",
    "policy_loss_ci_low_fraction",
    "policy_loss_ci_high_fraction",
    "mean_evd_return",
    "evd_ci_low_return",
    "evd_ci_high_return",
)
PAIRED_COLUMNS = (
    "world",
    "criterion",
    "queries",
    "runs",
    "policy_loss_difference_fraction",
    "policy_loss_difference_ci_low_fraction",
    "policy_loss_difference_ci_high_fraction",
    "evd_difference_return",
    "evd_difference_ci_low_return",
    "evd_difference_ci_high_return",
)


class World(NamedTuple):
    """A world of the experiment: the learner's problem and the demonstrator's truth."""

    name: str
    problem: BIRLProblem
    true_reward: np.ndarray
    """``[S]``."""
    true_q: np.ndarray
    """``[S, A]`` the demonstrator's action values."""
    candidates: tuple | None
    """States that may be asked (``None``: every non-absorbing state)."""


def make_world(name: str, grid_size: int = GRID_SIZE) -> World:
    """The world ``name`` of :data:`WORLDS` (see the module docstring)."""
    if name == "gridworld":
        from models.worlds.gridworld import gridworld

        mdp = gridworld(grid_size, slip=0.1, discount=0.9, sparse=True)
        reward = np.zeros(mdp.num_states)
        row, col = GRID_GOAL
        reward[row * grid_size + min(col, grid_size - 1)] = 1.0
        for row, col in GRID_TRAPS:
            if row < grid_size and col < grid_size:
                reward[row * grid_size + col] = -1.0
        problem = BIRLProblem(
            mdp, uniform_box(-1.0, 1.0), eta=GRID_ETA, planning={"tolerance": 1e-4}
        )
        candidates = None
    elif name == "recycling":
        from experiments.recycling import birl_problem
        from models.worlds.recycling import TABLE_STATES, recycling_world, task_reward

        mdp = recycling_world()
        reward = task_reward()
        problem = birl_problem(mdp)
        candidates = TABLE_STATES
    else:
        raise ValueError(f"unknown world {name!r}; choose from {', '.join(WORLDS)}")
    true_q = np.asarray(value_iteration(problem.mdp, jnp.asarray(reward)).q_values)
    return World(name, problem, reward, true_q, candidates)


def first_demonstrations(key, world: World, num_runs: int, num_pairs: int = FIRST_PAIRS):
    """``[num_runs, num_pairs]`` first demonstrations: uniform queryable states, Boltzmann
    answers under the true reward (the demonstrator's ``eta``)."""
    mask = queryable_states(world.problem.mdp, world.candidates)
    key_states, key_actions = jax.random.split(key)
    logits = jnp.where(jnp.asarray(mask), 0.0, -jnp.inf)
    states = jax.random.categorical(key_states, logits, shape=(num_runs, num_pairs))
    logits = world.problem.eta * jnp.asarray(world.true_q)[states]
    actions = jax.random.categorical(key_actions, logits)
    demo = Demonstration(world.problem.mdp, np.zeros(num_pairs, int), np.zeros(num_pairs, int))
    return jax.tree_util.tree_unflatten(
        jax.tree.structure(demo),
        (states.astype(jnp.int32), actions.astype(jnp.int32), jnp.ones((num_runs, num_pairs))),
    )


@jax.jit
def _measures(mdp: MDP, reward, optimal, values, policies, evaluated):
    """``(policy loss [N], EVD [N])`` of ``[N, S]`` policies."""

    def one(policy):
        wrong = ~jnp.take_along_axis(optimal, policy[:, None], axis=-1)[:, 0]
        loss = jnp.sum(wrong & evaluated) / jnp.sum(evaluated)
        return loss, expected_value_difference(mdp, reward, values, policy, evaluated)

    return jax.vmap(one)(policies)


def evaluate(world: World, policies) -> tuple[np.ndarray, np.ndarray]:
    """Policy loss and expected value difference of ``[..., S]`` policies.

    Returns:
        ``(policy loss [...], EVD [...])``: the fraction of the queryable states whose
        action is not optimal for the true reward, and the mean over them of
        ``V*(x) - V^pi(x)``.
    """
    policies = np.asarray(policies)
    mdp = world.problem.mdp
    reward = jnp.asarray(world.true_reward, jnp.result_type(float))
    solution = value_iteration(mdp, reward, tolerance=1e-6)
    q_values = np.asarray(solution.q_values)
    optimal = optimal_actions(jnp.asarray(q_values), 1e-6 * max(1.0, np.abs(q_values).max()))
    evaluated = jnp.asarray(queryable_states(mdp, world.candidates))
    flat = jnp.asarray(policies.reshape(-1, policies.shape[-1]))
    loss, evd = _measures(mdp, reward, optimal, solution.values, flat, evaluated)
    shape = policies.shape[:-1]
    return np.asarray(loss).reshape(shape), np.asarray(evd).reshape(shape)


@dataclass(frozen=True)
class ActiveLearningConfig:
    """The settings of the experiment.

    Attributes:
        runs: paired runs per criterion (at least 2, for an interval).
        budget: queries per run.
        num_draws: Laplace draws per fit.
        worlds: names from :data:`WORLDS`.
        criteria: names from :data:`~inference.workflows.query_criteria.CRITERIA` (``random``
            first: the others are compared with it).
        grid_size: ``N`` of the gridworld.
        seed: PRNG seed of the first demonstrations and the runs.
    """

    runs: int = 50
    budget: int = 20
    num_draws: int = 64
    worlds: tuple[str, ...] = WORLDS
    criteria: tuple[str, ...] = CRITERIA
    grid_size: int = GRID_SIZE
    seed: int = 0

    def __post_init__(self):
        check_count("runs", self.runs, minimum=2)
        check_count("budget", self.budget)
        check_count("num_draws", self.num_draws, minimum=2)
        check_count("grid_size", self.grid_size, minimum=2)
        check_seed(self.seed)
        for world in self.worlds:
            if world not in WORLDS:
                raise ValueError(f"unknown world {world!r}; choose from {', '.join(WORLDS)}")
        if not self.worlds:
            raise ValueError("worlds is empty")
        for criterion in self.criteria:
            if criterion not in CRITERIA:
                raise ValueError(
                    f"unknown criterion {criterion!r}; choose from {', '.join(CRITERIA)}"
                )
        if not self.criteria or self.criteria[0] != "random":
            raise ValueError("criteria must start with 'random', the baseline of the comparison")


class ActiveLearningResult(NamedTuple):
    """What :func:`run` returns."""

    rows: list[dict]
    """Rows of ``active_learning.csv`` (keys :data:`CSV_COLUMNS`)."""
    paired: list[dict]
    """Rows of ``active_learning_paired.csv`` (keys :data:`PAIRED_COLUMNS`)."""
    losses: dict
    """``{world: [C, R, B + 1]}`` policy loss of every run after each query."""
    evds: dict
    """``{world: [C, R, B + 1]}`` expected value difference likewise."""
    queries: dict
    """``{world: [C, R, B]}`` the states asked."""
    seconds: dict
    """``{world: wall seconds of its runs}`` (compilation included)."""


def _summary_rows(world: str, criteria, losses, evds) -> list[dict]:
    rows = []
    for c, criterion in enumerate(criteria):
        loss = t_interval(losses[c], axis=0)
        evd = t_interval(evds[c], axis=0)
        for queries in range(losses.shape[-1]):
            rows.append(
                {
                    "world": world,
                    "criterion": criterion,
                    "queries": queries,
                    "runs": int(losses.shape[1]),
                    "mean_policy_loss_fraction": float(loss[0][queries]),
                    "policy_loss_ci_low_fraction": float(loss[1][queries]),
                    "policy_loss_ci_high_fraction": float(loss[2][queries]),
                    "mean_evd_return": float(evd[0][queries]),
                    "evd_ci_low_return": float(evd[1][queries]),
                    "evd_ci_high_return": float(evd[2][queries]),
                }
            )
    return rows


def _paired_rows(world: str, criteria, losses, evds, after: int) -> list[dict]:
    rows = []
    for c, criterion in enumerate(criteria[1:], start=1):
        loss = t_interval(losses[c, :, after] - losses[0, :, after])
        evd = t_interval(evds[c, :, after] - evds[0, :, after])
        rows.append(
            {
                "world": world,
                "criterion": criterion,
                "queries": after,
                "runs": int(losses.shape[1]),
                "policy_loss_difference_fraction": float(loss[0]),
                "policy_loss_difference_ci_low_fraction": float(loss[1]),
                "policy_loss_difference_ci_high_fraction": float(loss[2]),
                "evd_difference_return": float(evd[0]),
                "evd_difference_ci_low_return": float(evd[1]),
                "evd_difference_ci_high_return": float(evd[2]),
            }
        )
    return rows


def run(config: ActiveLearningConfig) -> ActiveLearningResult:
    """Every world's paired runs (see the module docstring)."""
    import time

    rows, paired, losses, evds, queries, seconds = [], [], {}, {}, {}, {}
    keys = jax.random.split(jax.random.key(config.seed), len(WORLDS))
    after = min(COMPARE_AFTER, config.budget)
    for name in config.worlds:
        start = time.perf_counter()
        world = make_world(name, config.grid_size)
        key_first, key_runs = jax.random.split(keys[WORLDS.index(name)])
        first = first_demonstrations(key_first, world, config.runs)
        result = query_runs(
            world.problem,
            first,
            world.true_q,
            criteria=config.criteria,
            budget=config.budget,
            candidates=world.candidates,
            approximation=LaplaceDraws(num_draws=config.num_draws),
            seed=int(jax.random.randint(key_runs, (), 0, 2**31 - 1)),
        )
        losses[name], evds[name] = evaluate(world, result.policies)
        queries[name] = result.states
        seconds[name] = time.perf_counter() - start
        rows += _summary_rows(name, config.criteria, losses[name], evds[name])
        paired += _paired_rows(name, config.criteria, losses[name], evds[name], after)
    return ActiveLearningResult(rows, paired, losses, evds, queries, seconds)


def paired_markdown(rows: list[dict]) -> str:
    """The paired comparison as a markdown table (percentage points of policy loss)."""
    shown = []
    for row in rows:
        loss = [100 * row[k] for k in PAIRED_COLUMNS[4:7]]
        evd = [row[k] for k in PAIRED_COLUMNS[7:10]]
        shown.append(
            {
                "world": row["world"],
                "criterion": row["criterion"],
                "queries": row["queries"],
                "runs": row["runs"],
                "policy loss minus random (points)": (
                    f"{loss[0]:+.1f} [{loss[1]:+.1f}, {loss[2]:+.1f}]"
                ),
                "EVD minus random": f"{evd[0]:+.3f} [{evd[1]:+.3f}, {evd[2]:+.3f}]",
            }
        )
    return markdown_table(shown, list(shown[0])) + "\n"


COLOURS = {
    "random": "0.35",
    "active-sampling": "tab:blue",
    "value-at-risk": "tab:red",
    "information-gain": "tab:green",
}


def figure(rows: list[dict]):
    """Policy loss and expected value difference against the number of queries.

    One row of panels per world, one curve per criterion with its 95% band.
    """
    from matplotlib.ticker import MaxNLocator

    from experiments.plots import _pyplot, interval_curve

    plt = _pyplot()
    worlds = list(dict.fromkeys(row["world"] for row in rows))
    fig, axes = plt.subplots(len(worlds), 2, figsize=(11, 3.8 * len(worlds)), squeeze=False)
    measures = (
        ("policy_loss", "fraction", "policy loss (fraction of states not optimal)"),
        ("evd", "return", "expected value difference (discounted return)"),
    )
    for axes_row, world in zip(axes, worlds):
        mine = [row for row in rows if row["world"] == world]
        for ax, (measure, unit, label) in zip(axes_row, measures):
            for criterion in dict.fromkeys(row["criterion"] for row in mine):
                curve = [row for row in mine if row["criterion"] == criterion]
                x = np.array([row["queries"] for row in curve])
                mean = np.array([row[f"mean_{measure}_{unit}"] for row in curve])
                low = np.array([row[f"{measure}_ci_low_{unit}"] for row in curve])
                high = np.array([row[f"{measure}_ci_high_{unit}"] for row in curve])
                interval_curve(
                    ax, x, mean, low, high, label=criterion, band_label=None,
                    color=COLOURS.get(criterion, None), marker=".",
                )  # fmt: skip
            ax.set_xlabel("queries asked")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_ylabel(label)
            ax.set_ylim(bottom=0)
            ax.grid(True, alpha=0.3)
            ax.set_title(f"{world} ({curve[0]['runs']} paired runs; 95% t-interval bands)")
        axes_row[0].legend(loc="upper right")
    fig.tight_layout()
    return fig


def write(result: ActiveLearningResult, out_dir) -> list[Path]:
    """Write the CSVs, the paired table and the figure into ``out_dir``, atomically."""
    from experiments import plots

    out_dir = Path(out_dir)
    return [
        write_csv(out_dir / "active_learning.csv", result.rows, CSV_COLUMNS),
        write_csv(out_dir / "active_learning_paired.csv", result.paired, PAIRED_COLUMNS),
        atomic_write_text(out_dir / "active_learning_paired.md", paired_markdown(result.paired)),
        plots.save_figure(figure(result.rows), out_dir / "active_learning.png", dpi=150),
    ]


def refit_warmup_study(
    warmups=(10, 25, 50, 100, 200),
    *,
    grid_size: int = 5,
    first_pairs: int = 6,
    num_samples: int = 500,
    reference_warmup: int = 1000,
    reference_samples: int = 2000,
    repeats: int = 3,
    seed: int = 0,
) -> list[dict]:
    """How short may a refit's NUTS warm-up be when it starts at the previous posterior?

    On the notebook's gridworld (``grid_size`` x ``grid_size``, goal (0, N - 1), trap
    (1, N - 2), ``eta = 10``): a posterior on ``first_pairs`` Boltzmann pairs, one more
    pair, and then refits on the longer demonstration whose chain starts at the
    first posterior's mean reward, with each warm-up of ``warmups``. Each is compared
    with a reference fit of the longer demonstration (two chains of
    ``reference_warmup`` + ``reference_samples``) by the mean over states of the total
    variation distance between their posterior predictives of the greedy policy; a
    cold fit (NumPyro's random start, warm-up 500) of the same size gives the
    Monte Carlo floor. ``repeats`` demonstrations, each a row per warm-up.

    Returns:
        rows ``{repeat, start, warmup, tv_distance_fraction}`` (``start`` is
        ``"previous mean"`` or ``"cold"``).
    """
    from inference import NUTS, fit
    from models.worlds.gridworld import gridworld

    mdp = gridworld(grid_size, discount=0.9)
    reward = np.zeros(mdp.num_states)
    reward[grid_size - 1], reward[grid_size + grid_size - 2] = 1.0, -1.0
    true_q = np.asarray(value_iteration(mdp, jnp.asarray(reward)).q_values)
    problem = BIRLProblem(mdp, uniform_box(-1.0, 1.0), eta=GRID_ETA)
    world = World("gridworld", problem, reward, true_q, None)
    rows = []
    for repeat in range(repeats):
        key = jax.random.fold_in(jax.random.key(seed), repeat)
        demos = first_demonstrations(key, world, 1, first_pairs + 1)
        longer = Demonstration(mdp, np.asarray(demos.states[0]), np.asarray(demos.actions[0]))
        shorter = Demonstration(
            mdp, np.asarray(longer.states)[:-1], np.asarray(longer.actions)[:-1]
        )
        options = {"kernel": NUTS(), "num_chains": 1, "seed": repeat}
        previous = fit(problem, shorter, num_warmup=500, num_samples=num_samples, **options)
        start = previous.param_samples()[problem.param_site].mean(axis=0)
        reference = fit(
            problem, longer, kernel=NUTS(), num_warmup=reference_warmup,
            num_samples=reference_samples, num_chains=2, seed=1000 + repeat,
        ).greedy_policy_predictive()  # fmt: skip

        def distance(posterior) -> float:
            return float(
                np.mean(0.5 * np.abs(posterior.greedy_policy_predictive() - reference).sum(-1))
            )

        cold = fit(problem, longer, num_warmup=500, num_samples=num_samples, **options)
        rows.append(
            {
                "repeat": repeat,
                "start": "cold",
                "warmup": 500,
                "tv_distance_fraction": distance(cold),
            }
        )
        for warmup in warmups:
            warm = fit(
                problem, longer, num_warmup=warmup, num_samples=num_samples, init_theta=start,
                **options,
            )  # fmt: skip
            rows.append(
                {"repeat": repeat, "start": "previous mean", "warmup": warmup,
                 "tv_distance_fraction": distance(warm)}
            )  # fmt: skip
    return rows


def laplace_refit_study(
    refit_rounds=(1, 2, 4), *, runs: int = 20, first_pairs: int = 8, seed: int = 0
) -> list[dict]:
    """Is one round of Adam from the previous mode enough for a Laplace refit?

    On the experiment's gridworld: for ``runs`` demonstrations of ``first_pairs + 1``
    Boltzmann pairs, the mode of the first ``first_pairs`` (a cold search of
    :class:`~inference.workflows.active.LaplaceDraws`' ``first_rounds``), then a refit with the
    last pair from that mode with ``refit_rounds`` rounds, against a cold search on all
    the pairs. Compared by the mean over states of the total variation distance
    between the greedy-policy predictives of 64 draws each (the same Gaussian noise:
    the distance is that of the modes and curvatures), and by the increase of the
    potential at the refit's mode over the cold one's (nats; negative: the refit
    found a better point). The floor is the distance between two cold fits with
    different noise.
    """
    from inference.tuning.adam import cosine_rates
    from inference.workflows.active import _potential, laplace_reward_draws
    from inference.workflows.predictive import greedy_policy_predictive

    world = make_world("gridworld")
    problem = world.problem
    settings = LaplaceDraws()
    demos = first_demonstrations(jax.random.key(seed), world, runs, first_pairs + 1)
    shorter = jax.tree.map(lambda x: x[:, :-1], demos)
    cold_rates = cosine_rates(settings.first_learning_rate, settings.steps)
    refit_rates = cosine_rates(settings.refit_learning_rate, settings.steps)

    @partial(jax.jit, static_argnums=0)
    def compare(rounds, demo, short, key):
        z0 = jnp.zeros(problem.mdp.num_states)
        draws = partial(laplace_reward_draws, problem, num_draws=settings.num_draws)
        previous, _ = draws(short, key, z0, cold_rates, settings.first_rounds)
        cold, theta_cold = draws(demo, key, z0, cold_rates, settings.first_rounds)
        warm, theta_warm = draws(demo, key, previous, refit_rates, rounds)
        _, theta_other = draws(
            demo, jax.random.fold_in(key, 1), z0, cold_rates, settings.first_rounds
        )

        def predictive(theta):
            return greedy_policy_predictive(jax.vmap(lambda t: problem.solve(t).q_values)(theta))

        reference = predictive(theta_cold)

        def tv(theta):
            return jnp.mean(0.5 * jnp.abs(predictive(theta) - reference).sum(-1))

        gap = _potential(problem, demo, warm) - _potential(problem, demo, cold)
        return tv(theta_warm), tv(theta_other), gap

    keys = jax.random.split(jax.random.key(seed + 1), runs)
    rows = []
    for rounds in refit_rounds:
        warm, floor, gap = jax.vmap(partial(compare, rounds))(demos, shorter, keys)
        rows.append(
            {
                "refit_rounds": rounds,
                "refit_steps": rounds * settings.steps,
                "tv_distance_fraction": float(np.mean(warm)),
                "floor_tv_distance_fraction": float(np.mean(floor)),
                "potential_gap_nats": float(np.mean(gap)),
            }
        )
    return rows


# -- the command's piece and report section -----------------------------------------------------

OUTPUTS = tuple(
    f"active-learning/{name}"
    for name in (
        "active_learning.csv",
        "active_learning_paired.csv",
        "active_learning_paired.md",
        "active_learning.png",
    )
)


def _runs_piece(command: Run) -> dict:
    sizes = command.sizes["active-learning"]
    result = run(config_from_sizes(ActiveLearningConfig, sizes, command.seed))
    write(result, command.out / "active-learning")
    return {
        f"{row['world']}_{row['criterion']}_minus_random": round(
            row["policy_loss_difference_fraction"], 4
        )
        for row in result.paired
    }


def pieces(sizes: dict) -> list[Piece]:
    """One set of paired runs per criterion."""
    return [Piece("active-learning/runs", OUTPUTS, _runs_piece, sizes["active-learning"])]


def _verdict(row: dict) -> str:
    low = row["policy_loss_difference_ci_low_fraction"]
    high = row["policy_loss_difference_ci_high_fraction"]
    if high < 0:
        return "better than random"
    if low > 0:
        return "worse than random"
    return "not distinguishable from random"


def _difference(row: dict) -> str:
    return (
        f"{row['world']}, {row['criterion']}: {100 * row['policy_loss_difference_fraction']:+.1f}"
        f" points [{100 * row['policy_loss_difference_ci_low_fraction']:+.1f}, "
        f"{100 * row['policy_loss_difference_ci_high_fraction']:+.1f}], {_verdict(row)}"
    )


SHOWS = (
    "**Shows:** a learner that chooses where to ask the demonstrator (a Boltzmann "
    "demonstrator under the true reward) after a 4-pair demonstration, refitting a "
    "Laplace approximation of the BIRL posterior after every answer; the policy loss "
    "(fraction of the queryable states whose learned action is not optimal) and the "
    "expected value difference of the learned policy against the number of queries, "
    "per criterion (mean over paired runs, 95% t-interval bands). Gridworld: 8 x 8, "
    "any state; recycling game: which of the 15 object configurations to ask about."
)

PAPER = (
    "**Paper:** not in the paper, whose learner only watches; its authors' next step "
    "(Lopes, Melo & Montesano, ECML PKDD 2009) let the learner ask where the posterior "
    "policy is most uncertain (active sampling)."
)


def section(out: Path, manifest: dict) -> list[str]:
    """The active learner's section of ``report.md``."""
    from experiments.section import done, not_run, run_line

    lines = ["## A learner that asks: active querying of the demonstrator (beyond the paper)", ""]
    if not done(manifest, out, "active-learning/runs"):
        return lines + [not_run("active-learning"), ""]
    paired = read_csv(out / "active-learning/active_learning_paired.csv")
    rows = read_csv(out / "active-learning/active_learning.csv")
    found = "; ".join(_difference(row) for row in paired)
    last = max(row["queries"] for row in rows)
    final = "; ".join(
        f"{row['world']}, {row['criterion']}: {row['mean_policy_loss_fraction']:.2f}"
        for row in rows
        if row["queries"] == last
    )
    return lines + [
        "![policy loss and EVD against queries](active-learning/active_learning.png)",
        "",
        SHOWS,
        "",
        PAPER,
        "",
        f"**Here:** after {paired[0]['queries']} queries the paired difference in policy loss, "
        f"criterion minus random, is {found}. After {last} queries the mean policy loss is "
        f"{final}.",
        "",
        (out / "active-learning/active_learning_paired.md").read_text().strip(),
        "",
        "Data: [active_learning.csv](active-learning/active_learning.csv), "
        "[active_learning_paired.csv](active-learning/active_learning_paired.csv). "
        + run_line(manifest, "active-learning/runs"),
        "",
    ]


EXPERIMENT = Experiment(
    name="active-learning",
    summary="a learner that asks the demonstrator",
    config=ActiveLearningConfig,
    full={"runs": 50, "budget": 20, "num_draws": 64},
    quick={"runs": 4, "budget": 10, "num_draws": 16},
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""The active learner's entry in :mod:`experiments.registry`."""
