"""Fig. 5 of the paper: the learned policy under action-recognition errors.

Run as ``python -m experiments.recognition_errors --out DIR [--trials N] [--seed S]``
(``N`` defaults to 100; ``--error-rates 0,0.1`` runs a subset, for quick checks).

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

Outputs, written atomically into ``--out``: ``recognition_errors.csv`` with columns
``error_rate`` (the probability ``epsilon``, 0 to 0.5), ``trials``,
``mean_policy_error`` (percent of the 15 states, averaged over the trials) and
``ci_low``, ``ci_high`` (a 95% Student-t interval for that mean:
``mean +- t_{0.975, N-1} s / sqrt(N)`` with ``s`` the trials' sample standard
deviation, clipped to ``[0, 100]``), and ``recognition_errors.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import betainc

from experiments.io import write_csv
from experiments.recycling import ETA, birl_problem, learned_q_values
from models.demonstration import Demonstration
from models.mdp import MDP
from models.planning import optimal_actions, value_iteration
from models.worlds.recycling import TABLE_STATES, recycling_world, task_reward

__all__ = [
    "ERROR_RATES",
    "NUM_TRIALS",
    "NUM_DEMONSTRATIONS",
    "CSV_COLUMNS",
    "task_optimal_actions",
    "demonstration_states",
    "sample_demonstrations",
    "misrecognise",
    "policy_errors",
    "student_t_quantile",
    "summarise",
    "run_experiment",
    "plot_figure",
    "main",
]

ERROR_RATES = tuple(round(0.05 * i, 2) for i in range(11))
"""Recognition error rates 0, 0.05, ..., 0.5."""
NUM_TRIALS = 100
NUM_DEMONSTRATIONS = 3
CSV_COLUMNS = ("error_rate", "trials", "mean_policy_error", "ci_low", "ci_high")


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
    if isinstance(repeats, bool) or not isinstance(repeats, (int, np.integer)) or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    return np.tile(np.array([mdp.state_index(s) for s in TABLE_STATES], np.int32), int(repeats))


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
    rates = np.asarray(error_rates, dtype=float)
    if rates.ndim != 1 or rates.size == 0 or not np.all((rates >= 0) & (rates <= 1)):
        raise ValueError(f"error_rates must be a non-empty 1-d array in [0, 1], got {rates}")
    if isinstance(num_trials, bool) or not isinstance(num_trials, (int, np.integer)):
        raise ValueError(f"num_trials must be an integer >= 1, got {num_trials!r}")
    if num_trials < 1:
        raise ValueError(f"num_trials must be an integer >= 1, got {num_trials}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    mdp = recycling_world() if mdp is None else mdp
    optimal = task_optimal_actions(mdp)
    states = demonstration_states(mdp)
    evaluated = jnp.asarray(states[: len(TABLE_STATES)])
    problem = birl_problem(mdp, Demonstration(mdp, states, optimal[states].argmax(-1)), eta)
    optimal_j = jnp.asarray(optimal)

    def one_trial(trial_key, error_rate):
        key_demo, key_error, key_map = jax.random.split(trial_key, 3)
        actions = sample_demonstrations(key_demo, optimal_j, states)
        actions = misrecognise(key_error, actions, error_rate, mdp.num_actions)
        q_values, _, _ = learned_q_values(problem, key_map, actions, **map_options)
        learned = jnp.argmax(q_values[evaluated], axis=-1)
        return jnp.sum(~optimal_j[evaluated, learned])  # number of wrong states

    trial_keys = jax.random.split(jax.random.key(int(seed)), int(num_trials))
    num_rates = rates.size
    # [R * N]: trial t has the same key at every rate (common random numbers)
    batch_keys = trial_keys[jnp.tile(jnp.arange(int(num_trials)), num_rates)]
    batch_rates = jnp.repeat(jnp.asarray(rates, jnp.float32), int(num_trials))
    wrong = np.asarray(jax.jit(jax.vmap(one_trial))(batch_keys, batch_rates))
    return 100.0 * wrong.reshape(num_rates, int(num_trials)) / evaluated.shape[0]


def student_t_quantile(prob: float, df: float) -> float:
    """``t`` with ``P[T <= t] = prob`` for Student's t with ``df`` degrees of freedom.

    For ``prob >= 1/2``, ``P[T > t] = I_x(df/2, 1/2) / 2`` with ``x = df / (df + t^2)``
    (``I`` the regularised incomplete beta function); ``x`` is found by bisection.
    """
    prob, df = float(prob), float(df)
    if not 0.0 < prob < 1.0:
        raise ValueError(f"prob must be in (0, 1), got {prob}")
    if not df > 0 or not np.isfinite(df):
        raise ValueError(f"df must be positive and finite, got {df}")
    if prob < 0.5:
        return -student_t_quantile(1.0 - prob, df)
    target = 2.0 * (1.0 - prob)
    low, high = 0.0, 1.0  # I_x is increasing in x; I_0 = 0 < target <= 1 = I_1
    for _ in range(100):
        mid = 0.5 * (low + high)
        if float(betainc(0.5 * df, 0.5, mid)) < target:
            low = mid
        else:
            high = mid
    x = 0.5 * (low + high)
    return float(np.sqrt(df * (1.0 - x) / x))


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
    num_trials = errors.shape[1]
    mean = errors.mean(axis=1)
    half = (
        student_t_quantile(0.5 * (1.0 + level), num_trials - 1)
        * errors.std(axis=1, ddof=1)
        / np.sqrt(num_trials)
    )
    return {
        "mean": mean,
        "ci_low": np.clip(mean - half, 0.0, 100.0),
        "ci_high": np.clip(mean + half, 0.0, 100.0),
    }


def run_experiment(
    error_rates=ERROR_RATES, num_trials: int = NUM_TRIALS, seed: int = 0, **options
) -> list[dict]:
    """Run the trials and summarise them into the CSV rows (see the module docstring)."""
    if isinstance(num_trials, bool) or not isinstance(num_trials, (int, np.integer)):
        raise ValueError(f"num_trials must be an integer >= 2, got {num_trials!r}")
    if num_trials < 2:
        raise ValueError(f"num_trials must be >= 2 for an interval, got {num_trials}")
    errors = policy_errors(error_rates, num_trials, seed, **options)
    summary = summarise(errors)
    return [
        {
            "error_rate": float(rate),
            "trials": int(num_trials),
            "mean_policy_error": float(summary["mean"][i]),
            "ci_low": float(summary["ci_low"][i]),
            "ci_high": float(summary["ci_high"][i]),
        }
        for i, rate in enumerate(np.asarray(error_rates, dtype=float))
    ]


def plot_figure(path, rows: list[dict]) -> Path:
    """Mean policy error and its 95% interval against the recognition error rate (PNG;
    :func:`experiments.plots.recognition_errors_figure`)."""
    from experiments import plots

    return plots.save_figure(plots.recognition_errors_figure(rows), path, dpi=150)


def _parse_rates(text: str) -> tuple[float, ...]:
    try:
        rates = tuple(float(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of rates: {text!r}") from None
    if not rates or not all(0.0 <= r <= 1.0 for r in rates):
        raise argparse.ArgumentTypeError(f"rates must lie in [0, 1], got {text!r}")
    return rates


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--trials", type=int, default=NUM_TRIALS, help="trials per error rate")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    parser.add_argument(
        "--error-rates",
        type=_parse_rates,
        default=ERROR_RATES,
        help="comma-separated rates (default 0,0.05,...,0.5)",
    )
    args = parser.parse_args(argv)
    if args.trials < 2:
        parser.error(f"--trials must be >= 2, got {args.trials}")
    if args.seed < 0:
        parser.error(f"--seed must be non-negative, got {args.seed}")
    start = time.perf_counter()
    rows = run_experiment(args.error_rates, args.trials, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(args.out / "recognition_errors.csv", rows, list(CSV_COLUMNS))
    plot_figure(args.out / "recognition_errors.png", rows)
    for row in rows:
        print(
            f"error rate {100 * row['error_rate']:4.0f}%: policy error "
            f"{row['mean_policy_error']:5.2f}% [{row['ci_low']:5.2f}, {row['ci_high']:5.2f}]"
        )
    elapsed = time.perf_counter() - start
    print(f"wrote recognition_errors.csv and .png to {args.out} in {elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    import matplotlib

    matplotlib.use("Agg")
    sys.exit(main())
