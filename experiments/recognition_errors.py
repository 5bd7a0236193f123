"""Fig. 5 of the paper: the learned policy under action-recognition errors.

Run as ``python -m experiments recognition-errors [--out DIR] [--seed S] [--quick]``
(100 trials per rate, 10 with ``--quick``); in Python,
``write(run(RecognitionErrorsConfig(error_rates=(0, 0.1), trials=N, seed=S)), out_dir)``
runs a subset.

One trial at recognition error rate ``epsilon``:

1. Three optimal demonstrations of the 15 non-terminal valid states of the
   recycling game (:data:`models.worlds.recycling.TABLE_STATES`): 45 state-action pairs.
   Each demonstration shows in every state one optimal action of the task reward,
   drawn uniformly among the optimal ones (so the three may differ where two are
   optimal).
2. Each observed action is, with probability ``epsilon``, replaced by one of the 5
   wrong actions chosen uniformly.
3. The reward is learned exactly as for Table 1 (:mod:`experiments.recycling`:
   uniform prior on ``[-1, 1]^17``, ``eta = 2``, MAP selection) and the learned
   policy is greedy on its ``Q`` (``argmax``, the first action among exact ties).
4. The trial's policy error is the percentage of the 15 states whose learned
   action is not optimal for the task reward.

The trials of one seed use common random numbers: trial ``t`` has the same three
demonstrations, the same uniform draws deciding which pairs are misrecognised
(pair ``i`` is wrong at rate ``epsilon`` iff ``u_i < epsilon``) and the same
wrong actions at every error rate, so the wrong pairs at a lower rate are a
subset of those at a higher one. All ``len(rates) x N`` fits run as one
``jit(vmap(...))`` batch.

Outputs, written atomically by :func:`write` (``DIR/recognition-errors/`` of the
command): ``recognition_errors.csv`` with columns ``error_rate_fraction`` (the
probability ``epsilon``, 0 to 0.5), ``trials``, ``mean_policy_error_percent``
(percent of the 15 states, averaged over the trials) and ``ci_low_percent``,
``ci_high_percent`` (a 95% Student-t interval for that mean:
``mean +- t_{0.975, N-1} s / sqrt(N)`` with ``s`` the trials' sample standard
deviation, clipped to ``[0, 100]``: :func:`experiments.intervals.t_interval`), and
``recognition_errors.png``.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments.entry import Experiment
from experiments.files import read_csv, write_csv
from experiments.intervals import t_interval
from experiments.piece import Piece, Run
from experiments.recycling import (
    ETA,
    MAP_LEARNING_RATE,
    MAP_RESTARTS,
    MAP_STEPS,
    birl_problem,
)
from experiments.settings import config_from_sizes
from inference import MAP, fit_batch
from models.checks import check_count, check_seed
from models.demonstration import Demonstration
from models.mdp import MDP
from models.planning import optimal_actions, value_iteration
from models.worlds.recycling import TABLE_STATES, recycling_world, task_reward

__all__ = [
    "ERROR_RATES",
    "NUM_TRIALS",
    "NUM_DEMONSTRATIONS",
    "CSV_COLUMNS",
    "RecognitionErrorsConfig",
    "RecognitionErrorsResult",
    "task_optimal_actions",
    "demonstration_states",
    "sample_demonstrations",
    "misrecognise",
    "policy_errors",
    "summarise",
    "run",
    "write",
    "EXPERIMENT",
]

ERROR_RATES = tuple(round(0.05 * i, 2) for i in range(11))
"""Recognition error rates 0, 0.05, ..., 0.5."""
NUM_TRIALS = 100
NUM_DEMONSTRATIONS = 3
CSV_COLUMNS = (
    "error_rate_fraction",
    "trials",
    "mean_policy_error_percent",
    "ci_low_percent",
    "ci_high_percent",
)


def task_optimal_actions(mdp: MDP, reward=None) -> np.ndarray:
    """``[S, A]`` mask of the optimal actions for the task reward (default :func:`task_reward`).

    Ties within ``1e-6 * max(1, max |Q|)`` count as optimal; the recycling game's
    true gaps are larger than 0.1.
    """
    reward = task_reward() if reward is None else reward
    q_values = np.asarray(value_iteration(mdp, jnp.asarray(reward)).q_values)
    return np.asarray(optimal_actions(q_values, 1e-6 * max(1.0, float(np.abs(q_values).max()))))


def demonstration_states(mdp: MDP, repeats: int = NUM_DEMONSTRATIONS) -> np.ndarray:
    """``[repeats * 15]`` state indices: the 15 table states, once per demonstration."""
    repeats = check_count("repeats", repeats)
    return np.tile(np.array([mdp.state_index(s) for s in TABLE_STATES], np.int32), repeats)


def sample_demonstrations(key, optimal_mask, states):
    """Optimal actions, uniform among the optimal ones of each state.

    Args:
        key: PRNG key.
        optimal_mask: ``[S, A]`` boolean mask of optimal actions.
        states: ``[n]`` state indices.

    Returns:
        ``[n]`` int32 actions.
    """
    logits = jnp.where(jnp.asarray(optimal_mask)[states], 0.0, -jnp.inf)
    return jax.random.categorical(key, logits).astype(jnp.int32)


def misrecognise(key, actions, error_rate, num_actions: int):
    """Replace each action, with probability ``error_rate``, by a uniform wrong one.

    The draws do not depend on ``error_rate``: the same ``key`` corrupts a subset
    of the same pairs at a lower rate (common random numbers across rates).

    Args:
        key: PRNG key.
        actions: ``[n]`` recognised-correctly actions.
        error_rate: scalar probability in ``[0, 1]``.
        num_actions: ``A``.

    Returns:
        ``[n]`` int32 observed actions.
    """
    key_flip, key_wrong = jax.random.split(key)
    u = jax.random.uniform(key_flip, actions.shape)
    shift = jax.random.randint(key_wrong, actions.shape, 1, num_actions)
    wrong = (actions + shift) % num_actions  # uniform over the A - 1 other actions
    return jnp.where(u < error_rate, wrong, actions).astype(jnp.int32)


def policy_errors(
    error_rates=ERROR_RATES,
    num_trials: int = NUM_TRIALS,
    seed: int = 0,
    *,
    mdp: MDP | None = None,
    eta: float = ETA,
    **map_options,
) -> np.ndarray:
    """Policy error of every trial.

    Args:
        error_rates: ``[R]`` recognition error rates in ``[0, 1]``.
        num_trials: ``N`` trials per rate.
        seed: PRNG seed (demonstrations, misrecognitions and MAP restarts).
        mdp: the world (default :func:`recycling_world`).
        eta: likelihood confidence.
        map_options: ``num_restarts``, ``num_steps``, ``learning_rate`` of the MAP.

    Returns:
        ``[R, N]`` percentages of the 15 table states where the learned action is
        not optimal.
    """
    unknown = set(map_options) - {"num_restarts", "num_steps", "learning_rate"}
    if unknown:
        raise ValueError(f"unknown MAP options {sorted(unknown)}")
    rates = np.asarray(error_rates, dtype=float)
    if rates.ndim != 1 or rates.size == 0 or not np.all((rates >= 0) & (rates <= 1)):
        raise ValueError(f"error_rates must be a non-empty 1-d array in [0, 1], got {rates}")
    num_trials = check_count("num_trials", num_trials)
    seed = check_seed(seed)
    mdp = recycling_world() if mdp is None else mdp
    optimal = task_optimal_actions(mdp)
    states = demonstration_states(mdp)
    evaluated = jnp.asarray(states[: len(TABLE_STATES)])
    problem = birl_problem(mdp, eta)
    demo = Demonstration(mdp, states, optimal[states].argmax(-1))
    optimal_j = jnp.asarray(optimal)
    kernel = MAP(
        num_restarts=map_options.get("num_restarts", MAP_RESTARTS),
        num_steps=map_options.get("num_steps", MAP_STEPS),
        learning_rate=map_options.get("learning_rate", MAP_LEARNING_RATE),
    )

    @jax.jit
    def observed(trial_key, error_rate):
        """The demonstrated actions as recognised, and the key of the MAP restarts."""
        key_demo, key_error, key_map = jax.random.split(trial_key, 3)
        actions = sample_demonstrations(key_demo, optimal_j, states)
        return misrecognise(key_error, actions, error_rate, mdp.num_actions), key_map

    trial_keys = jax.random.split(jax.random.key(seed), num_trials)
    num_rates = rates.size
    # [R * N]: trial t has the same key at every rate (common random numbers)
    batch_keys = trial_keys[jnp.tile(jnp.arange(num_trials), num_rates)]
    batch_rates = jnp.repeat(jnp.asarray(rates, jnp.float32), num_trials)
    actions, map_keys = jax.vmap(observed)(batch_keys, batch_rates)
    batch = jax.vmap(demo.with_actions)(actions)  # [R * N] demonstrations of 45 pairs
    maps = fit_batch(problem, batch, kernel=kernel, keys=map_keys)
    wrong = np.asarray(_wrong_states(mdp, jnp.asarray(maps.rewards), evaluated, optimal_j))
    return 100.0 * wrong.reshape(num_rates, num_trials) / evaluated.shape[0]


@jax.jit
def _wrong_states(mdp: MDP, rewards, evaluated, optimal):
    """``[B]`` evaluated states whose greedy action, replanned at full precision, is wrong."""

    def one(reward):
        q_values = value_iteration(mdp, reward).q_values
        learned = jnp.argmax(q_values[evaluated], axis=-1)
        return jnp.sum(~optimal[evaluated, learned])

    return jax.vmap(one)(rewards)


def summarise(errors, level: float = 0.95) -> dict[str, np.ndarray]:
    """Mean and Student-t interval over the trials.

    Args:
        errors: ``[R, N]`` policy errors (percent), ``N >= 2``.
        level: coverage of the interval.

    Returns:
        ``{"mean", "ci_low", "ci_high"}``, each ``[R]``; the interval is
        ``mean +- t_{(1 + level) / 2, N - 1} * s / sqrt(N)`` clipped to ``[0, 100]``.
    """
    errors = np.asarray(errors, dtype=float)
    if errors.ndim != 2 or errors.shape[1] < 2:
        raise ValueError(f"errors must be [R, N] with N >= 2 trials, got shape {errors.shape}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    mean, low, high = t_interval(errors, level, axis=1)
    return {
        "mean": mean,
        "ci_low": np.clip(low, 0.0, 100.0),
        "ci_high": np.clip(high, 0.0, 100.0),
    }


@dataclass(frozen=True)
class RecognitionErrorsConfig:
    """The settings of Fig. 5.

    Attributes:
        error_rates: recognition error rates in ``[0, 1]`` (default 0, 0.05, ..., 0.5).
        trials: trials per rate (at least 2, for an interval).
        seed: PRNG seed (demonstrations, misrecognitions and MAP restarts).
    """

    error_rates: tuple[float, ...] = ERROR_RATES
    trials: int = NUM_TRIALS
    seed: int = 0

    def __post_init__(self):
        check_count("trials", self.trials, minimum=2)
        check_seed(self.seed)
        rates = np.asarray(self.error_rates, dtype=float)
        if rates.ndim != 1 or rates.size == 0 or not np.all((rates >= 0) & (rates <= 1)):
            raise ValueError(f"error_rates must be a non-empty 1-d array in [0, 1], got {rates}")


class RecognitionErrorsResult(NamedTuple):
    """What :func:`run` returns."""

    rows: list[dict]
    """One dict per error rate with the keys of ``CSV_COLUMNS``."""
    errors: np.ndarray
    """``[R, N]`` policy error of every trial (percent of the 15 states)."""


def run(config: RecognitionErrorsConfig, **map_options) -> RecognitionErrorsResult:
    """Run the trials and summarise them into the CSV rows (see the module docstring).

    Args:
        config: the rates, trials and seed.
        map_options: ``num_restarts``, ``num_steps``, ``learning_rate`` of the MAP search
            (default: Table 1's).
    """
    errors = policy_errors(config.error_rates, config.trials, config.seed, **map_options)
    summary = summarise(errors)
    rows = [
        {
            "error_rate_fraction": float(rate),
            "trials": int(config.trials),
            "mean_policy_error_percent": float(summary["mean"][i]),
            "ci_low_percent": float(summary["ci_low"][i]),
            "ci_high_percent": float(summary["ci_high"][i]),
        }
        for i, rate in enumerate(np.asarray(config.error_rates, dtype=float))
    ]
    return RecognitionErrorsResult(rows, errors)


def write(result: RecognitionErrorsResult, out_dir) -> list[Path]:
    """Write ``recognition_errors.csv`` and ``recognition_errors.png`` (mean policy error
    and its 95% interval against the recognition error rate:
    :func:`experiments.plots.recognition_errors_figure`) into ``out_dir``, atomically."""
    from experiments import plots

    out_dir = Path(out_dir)
    figure = plots.recognition_errors_figure(result.rows)
    return [
        write_csv(out_dir / "recognition_errors.csv", result.rows, CSV_COLUMNS),
        plots.save_figure(figure, out_dir / "recognition_errors.png", dpi=150),
    ]


# -- the command's piece and report section -----------------------------------------------------

OUTPUTS = (
    "recognition-errors/recognition_errors.csv",
    "recognition-errors/recognition_errors.png",
)


def _figure_piece(command: Run) -> dict:
    sizes = command.sizes["recognition-errors"]
    result = run(config_from_sizes(RecognitionErrorsConfig, sizes, command.seed))
    write(result, command.out / "recognition-errors")
    return {
        f"error_at_{r['error_rate_fraction']:g}": round(r["mean_policy_error_percent"], 3)
        for r in result.rows
    }


def pieces(sizes: dict) -> list[Piece]:
    """One figure."""
    piece = Piece("recognition-errors/figure", OUTPUTS, _figure_piece, sizes["recognition-errors"])
    return [piece]


def _at(rows: dict, rate: float) -> str:
    r = rows.get(rate)
    if r is None:
        return "n/a"
    mean, low, high = (
        r[c] for c in ("mean_policy_error_percent", "ci_low_percent", "ci_high_percent")
    )
    return f"{mean:.1f}% [{low:.1f}, {high:.1f}]"


def section(out: Path, manifest: dict) -> list[str]:
    """Fig. 5's section of ``report.md``."""
    from experiments.section import done, not_run, run_line

    lines = ["## Recycling game under action-recognition errors (Fig. 5)", ""]
    if not done(manifest, out, "recognition-errors/figure"):
        return lines + [not_run("recognition-errors"), ""]
    rows = {
        round(r["error_rate_fraction"], 4): r
        for r in read_csv(out / "recognition-errors/recognition_errors.csv")
    }
    trials = next(iter(rows.values()))["trials"]
    return lines + [
        "![Fig. 5: policy error vs recognition error rate]"
        "(recognition-errors/recognition_errors.png)",
        "",
        "**Shows:** the percentage of the 15 states in which the learned action is wrong, "
        "against the rate at which demonstrated actions are misrecognised (three optimal "
        f"demonstrations, 45 pairs, per trial; mean of {trials} trials, 95% t-interval).",
        "",
        "**Paper:** the policy error grows with the recognition error, but for rates of at "
        "most 15% the robot recovers the policy with about 1% error (100 trials per rate).",
        "",
        f"**Here:** {_at(rows, 0.1)} at 10%, {_at(rows, 0.15)} at 15%, {_at(rows, 0.3)} at "
        f"30% and {_at(rows, 0.5)} at 50% recognition errors.",
        "",
        "Data: [recognition_errors.csv](recognition-errors/recognition_errors.csv). "
        + run_line(manifest, "recognition-errors/figure"),
        "",
    ]


EXPERIMENT = Experiment(
    name="recognition-errors",
    summary="Fig. 5: the recycling game under action-recognition errors",
    config=RecognitionErrorsConfig,
    full={"trials": 100},
    quick={"trials": 10},
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""Fig. 5's entry in :mod:`experiments.registry`."""
