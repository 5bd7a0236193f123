"""Fig. 2 of the paper: imitation (head) vs emulation (hand) in the light-box task.

Run as ``python -m experiments.light_box --out DIR [--runs N] [--seed S]``.

Panels
------
* ``effect`` (left): ``lambda_A = 0``, ``lambda_E`` from 0 to 1, ``lambda_G = 1 - lambda_E``.
* ``goal`` (right): ``lambda_E = 0``, ``lambda_G`` from 0 to 1, ``lambda_A = 1 - lambda_G``.

Both panels use 11 values of ``lambda`` (0, 0.1, ..., 1) and both teachers
(``restricted``: hands occupied; ``unrestricted``: hands free).

What one run is
---------------
The BIRL posterior over the reward is fitted once per teacher condition, in that
teacher's world model (NUTS, ``2 x 1000`` draws after warm-up; ``eta = 5``; uniform
prior on ``[-1, 1]^3``; demonstration ``(off, head)`` shown 3 times). One run, for
one ``lambda`` and one teacher, then

1. takes its own ``draws_per_run = 3`` posterior draws of the reward, uniformly at
   random with replacement from that condition's pooled draws;
2. plans each in the learner's world model and averages their normalised tables into
   the run's ``Q_G`` (the run's estimate of the posterior expected goal utility);
3. forms ``Q* = lambda_A Q_A + lambda_E Q_E + lambda_G Q_G`` (Eq. 1) with the learner's
   ``Q_A`` (costs) and ``Q_E`` (the effect "light on", planned in its own world);
4. chooses its own action in ``off`` greedily on ``Q*`` (random among ties).

Every (``lambda``, teacher, run) has its own draws and its own choice; all runs are
simulated at once with ``jax.vmap``-style batching (:func:`models.social.simulate_choices`).

Why a few draws per run rather than one: with a single draw a run adopts one
hypothesis about the teacher's goal wholesale (probability matching), and the
restricted teacher's posterior -- a mixture of "light on by head" and "light on by
any means" hypotheses -- would only lower the *level* of imitation, not move the point
at which the effect takes over. Averaging a few draws is a Monte Carlo estimate of the
posterior expected goal utility, the Bayes decision under reward uncertainty, from a
small sample as each run of the paper's learner had its own finite MCMC estimate; the
remaining run-to-run spread comes from which draws a run got. ``draws_per_run = 1``
and large values are both available in :class:`LightBoxConfig`.

Outputs, written atomically into ``--out``: ``light_box.csv`` (columns ``panel,
lambda, teacher, runs, p_head, p_hand, ci_low, ci_high``; the interval is the 95%
Wilson interval of ``p_head``) and ``light_box.png``.
"""

from __future__ import annotations

import argparse
import csv
import functools
import io
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from experiments.io import atomic_write_bytes

__all__ = [
    "PANELS",
    "TEACHERS",
    "CSV_COLUMNS",
    "LightBoxConfig",
    "derive_seeds",
    "panel_weights",
    "fit_goal_posteriors",
    "goal_posterior_diagnostics",
    "goal_posterior_idata",
    "learner_utilities",
    "run_experiment",
    "switch_lambda",
    "wilson_interval",
    "write_csv",
    "plot_figure",
    "main",
]

PANELS = ("effect", "goal")
TEACHERS = ("restricted", "unrestricted")
CSV_COLUMNS = ("panel", "lambda", "teacher", "runs", "p_head", "p_hand", "ci_low", "ci_high")
DEFAULT_RUNS = 2000


@dataclass(frozen=True)
class LightBoxConfig:
    """Every setting of the experiment (the defaults are the full-size figure).

    Attributes:
        num_lambdas: points of the ``lambda`` grid ``linspace(0, 1, num_lambdas)``.
        eta: BIRL confidence of the teacher's Boltzmann likelihood.
        repetitions: how many times the demonstration ``(off, head)`` is shown.
        prior_low, prior_high: the uniform reward prior's box.
        num_warmup, num_samples, num_chains: NUTS sizes per teacher condition.
        target_accept_prob: NUTS step-size target. The hard-max Bellman backup makes
            the restricted teacher's log density kinked where ``r(on_by_head) = r(off)``
            (head-then-stay vs. stay); 0.8 gives dozens of divergences there, 0.95 none.
        draws_per_run: posterior draws each run averages into its ``Q_G``.
        rule, temperature: the learner's decision rule on ``Q*``.
        discount: ``gamma`` of both world models.
        head_success, hand_success: the learner's reliability of each action.
        head_cost, hand_cost: the learner's energetic costs.
        normalisation: how the utilities are put on one scale.
    """

    num_lambdas: int = 11
    eta: float = 5.0
    repetitions: int = 3
    prior_low: float = -1.0
    prior_high: float = 1.0
    num_warmup: int = 500
    num_samples: int = 1000
    num_chains: int = 2
    target_accept_prob: float = 0.95
    draws_per_run: int = 3
    rule: str = "greedy"
    temperature: float = 0.05
    discount: float = 0.9
    head_success: float = 0.5
    hand_success: float = 1.0
    head_cost: float = 2.0
    hand_cost: float = 1.0
    normalisation: str = "minmax"

    def __post_init__(self):
        if (
            isinstance(self.num_lambdas, bool)
            or not isinstance(self.num_lambdas, int)
            or (self.num_lambdas < 2)
        ):
            raise ValueError(f"num_lambdas must be an integer >= 2, got {self.num_lambdas!r}")
        from models.social import NORMALISATIONS, RULES

        if self.rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {self.rule!r}")
        if self.normalisation not in NORMALISATIONS:
            raise ValueError(
                f"normalisation must be one of {NORMALISATIONS}, got {self.normalisation!r}"
            )
        for name in ("draws_per_run", "repetitions", "num_samples", "num_chains"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def derive_seeds(seed: int, count: int) -> list[int]:
    """``count`` independent non-negative 31-bit seeds derived from ``seed``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    state = np.random.SeedSequence(int(seed)).generate_state(count)
    return [int(s) & 0x7FFFFFFF for s in state]


def panel_weights(panel: str, lambdas) -> np.ndarray:
    """``[L, 3]`` weight triples ``(lambda_A, lambda_E, lambda_G)`` of one panel.

    Args:
        panel: ``"effect"`` (``lambda_A = 0``, ``lambda_E = lambdas``) or ``"goal"``
            (``lambda_E = 0``, ``lambda_G = lambdas``).
        lambdas: ``[L]`` values in ``[0, 1]``.
    """
    lambdas = np.asarray(lambdas, dtype=float)
    if lambdas.ndim != 1 or np.any(~np.isfinite(lambdas)) or np.any((lambdas < 0) | (lambdas > 1)):
        raise ValueError(f"lambdas must be a 1-d array of values in [0, 1], got {lambdas}")
    zeros = np.zeros_like(lambdas)
    if panel == "effect":
        return np.stack([zeros, lambdas, 1.0 - lambdas], axis=-1)
    if panel == "goal":
        return np.stack([1.0 - lambdas, zeros, lambdas], axis=-1)
    raise ValueError(f"panel must be one of {PANELS}, got {panel!r}")


def fit_goal_posteriors(config: LightBoxConfig, seed: int) -> dict[str, np.ndarray]:
    """Fit the BIRL posterior once per teacher condition, in the teacher's world.

    The fits are cached per ``(config, seed)`` within a process (they are
    deterministic given both), so the figure and the weight fit can share them.

    Returns:
        ``{teacher: [num_chains * num_samples, S] reward draws}`` (fresh copies).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    draws, _, _ = _fit_goal_posteriors(config, int(seed))
    return {teacher: d.copy() for teacher, d in zip(TEACHERS, draws)}


def goal_posterior_diagnostics(config: LightBoxConfig, seed: int) -> dict[str, str]:
    """``{teacher: one-line R-hat / ESS / divergence report}`` of the (cached) fits."""
    _, diagnostics, _ = _fit_goal_posteriors(config, int(seed))
    return dict(zip(TEACHERS, diagnostics))


def goal_posterior_idata(config: LightBoxConfig, seed: int) -> dict:
    """``{teacher: ArviZ DataTree}`` of the (cached) fits: posterior, log likelihood,
    sample stats and observed data, as :func:`inference.fit` returns them."""
    _, _, trees = _fit_goal_posteriors(config, int(seed))
    return dict(zip(TEACHERS, trees))


@functools.lru_cache(maxsize=8)
def _fit_goal_posteriors(config: LightBoxConfig, seed: int):
    from inference import fit
    from models.priors import uniform_box
    from models.social import check_same_spaces
    from models.worlds import light_box

    learner = light_box.learner_world(
        head_success=config.head_success,
        hand_success=config.hand_success,
        discount=config.discount,
    )
    seeds = derive_seeds(seed, len(TEACHERS))
    draws, diagnostics, trees = [], [], []
    for teacher, teacher_seed in zip(TEACHERS, seeds):
        mdp = light_box.teacher_world(teacher, discount=config.discount)
        check_same_spaces(mdp, learner)
        posterior = fit(
            mdp,
            light_box.demonstration(mdp, config.repetitions),
            uniform_box(config.prior_low, config.prior_high),
            eta=config.eta,
            method="nuts",
            num_warmup=config.num_warmup,
            num_samples=config.num_samples,
            num_chains=config.num_chains,
            seed=teacher_seed,
            kernel_kwargs={"target_accept_prob": config.target_accept_prob},
        )
        draws.append(np.asarray(posterior.reward_samples()))
        trees.append(posterior.idata)
        d = posterior.diagnostics(warn=False)
        diagnostics.append(
            f"max R-hat {d.max_rhat:.3f}, min bulk ESS {d.min_ess_bulk:.0f}, "
            f"{d.num_divergences} divergences, {d.num_chains}x{d.num_draws} draws"
        )
    return tuple(draws), tuple(diagnostics), tuple(trees)


def learner_utilities(config: LightBoxConfig, reward_samples: np.ndarray):
    """The learner's normalised ``Q_A``, ``Q_E`` and ``Q_G`` (one table per draw)."""
    from models import social
    from models.worlds import light_box

    learner = light_box.learner_world(
        head_success=config.head_success,
        hand_success=config.hand_success,
        discount=config.discount,
    )
    return social.social_utilities(
        learner,
        costs=light_box.learner_costs(head_cost=config.head_cost, hand_cost=config.hand_cost),
        reward_samples=reward_samples,
        effect_states=light_box.EFFECT_STATES,
        normalisation=config.normalisation,
    )


def wilson_interval(successes, trials, z: float = 1.959963984540054):
    """95% (by default) Wilson score interval of a binomial proportion.

    Args:
        successes, trials: arrays of counts (``0 <= successes <= trials``, ``trials >= 1``).

    Returns:
        ``(low, high)`` arrays.
    """
    successes = np.asarray(successes, dtype=float)
    trials = np.asarray(trials, dtype=float)
    if np.any(trials < 1) or np.any(successes < 0) or np.any(successes > trials):
        raise ValueError("need 0 <= successes <= trials and trials >= 1")
    p = successes / trials
    denom = 1.0 + z**2 / trials
    centre = (p + z**2 / (2 * trials)) / denom
    half = z * np.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2)) / denom
    # at p = 0 or 1 round-off can put a bound a hair on the wrong side of p
    return np.clip(centre - half, 0.0, p), np.clip(centre + half, p, 1.0)


def run_experiment(
    runs: int = DEFAULT_RUNS,
    seed: int = 0,
    config: LightBoxConfig | None = None,
    reward_samples: dict[str, np.ndarray] | None = None,
) -> list[dict]:
    """Simulate both panels for both teachers.

    Args:
        runs: independent runs per (panel, lambda, teacher).
        seed: master seed; fits and choices derive their seeds from it.
        config: the settings (default: full size).
        reward_samples: precomputed ``{teacher: [D, S]}`` posterior draws (skips the fits).

    Returns:
        rows (dicts with the keys of ``CSV_COLUMNS``), ordered by panel, lambda, teacher.
    """
    from models import social
    from models.worlds import light_box

    config = config or LightBoxConfig()
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ValueError(f"runs must be an integer >= 1, got {runs!r}")
    fit_seed, *choice_seeds = derive_seeds(seed, 1 + len(TEACHERS))
    if reward_samples is None:
        reward_samples = fit_goal_posteriors(config, fit_seed)
    lambdas = np.linspace(0.0, 1.0, config.num_lambdas)
    weights = np.concatenate([panel_weights(panel, lambdas) for panel in PANELS])  # [2L, 3]
    start = light_box.STATE_LABELS.index(light_box.START_STATE)
    head = light_box.ACTION_LABELS.index("head")
    hand = light_box.ACTION_LABELS.index("hand")
    counts = {}
    for teacher, choice_seed in zip(TEACHERS, choice_seeds):
        utilities = learner_utilities(config, reward_samples[teacher])
        choices = social.simulate_choices(
            choice_seed,
            weights,
            utilities,
            start,
            num_runs=int(runs),
            draws_per_run=config.draws_per_run,
            rule=config.rule,
            temperature=config.temperature,
        )  # [2L, runs]
        counts[teacher] = ((choices == head).sum(axis=1), (choices == hand).sum(axis=1))
    rows = []
    for p, panel in enumerate(PANELS):
        for i, lam in enumerate(lambdas):
            for teacher in TEACHERS:
                num_head = int(counts[teacher][0][p * len(lambdas) + i])
                num_hand = int(counts[teacher][1][p * len(lambdas) + i])
                low, high = wilson_interval(num_head, runs)
                rows.append(
                    {
                        "panel": panel,
                        "lambda": float(np.round(lam, 10)),
                        "teacher": teacher,
                        "runs": int(runs),
                        "p_head": num_head / runs,
                        "p_hand": num_hand / runs,
                        "ci_low": float(low),
                        "ci_high": float(high),
                    }
                )
    return rows


def switch_lambda(rows: list[dict], panel: str, teacher: str) -> float:
    """Where the learner's majority behaviour flips along a panel's ``lambda`` grid.

    ``effect`` panel: the smallest ``lambda_E`` with ``p_head < 0.5`` (switch to
    emulation). ``goal`` panel: the smallest ``lambda_G`` with ``p_head > 0.5``
    (switch to imitation). ``inf`` if it never flips.
    """
    if panel not in PANELS:
        raise ValueError(f"panel must be one of {PANELS}, got {panel!r}")
    points = sorted(
        (r["lambda"], r["p_head"]) for r in rows if r["panel"] == panel and r["teacher"] == teacher
    )
    if not points:
        raise ValueError(f"no rows for panel {panel!r} and teacher {teacher!r}")
    for lam, p_head in points:
        if (p_head < 0.5) if panel == "effect" else (p_head > 0.5):
            return lam
    return float("inf")


# -- output ----------------------------------------------------------------------------------


def write_csv(path: Path, rows: list[dict], columns=CSV_COLUMNS) -> None:
    """Write ``rows`` as CSV (floats with 6 significant digits), atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow(
            {k: (f"{row[k]:.6g}" if isinstance(row[k], float) else row[k]) for k in columns}
        )
    atomic_write_bytes(path, buffer.getvalue().encode())


def plot_figure(path: Path, rows: list[dict]) -> Path:
    """Two-panel bar chart like Fig. 2 (:func:`experiments.plots.light_box_figure`), as PNG."""
    from experiments import plots

    return plots.save_figure(plots.light_box_figure(rows), path)


def _parse(argv):
    parser = argparse.ArgumentParser(
        prog="python -m experiments.light_box", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument(
        "--runs",
        type=int,
        default=DEFAULT_RUNS,
        help=f"independent runs per bar (default {DEFAULT_RUNS})",
    )
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error("--runs must be >= 1")
    if args.seed < 0:
        parser.error("--seed must be >= 0")
    return args


def main(argv=None) -> list[dict]:
    args = _parse(argv)
    from inference import use_cpu_cores

    use_cpu_cores(min(2, os.cpu_count() or 1))
    start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    config = LightBoxConfig()
    rows = run_experiment(args.runs, args.seed, config)
    fit_seed = derive_seeds(args.seed, 1 + len(TEACHERS))[0]
    for teacher, line in goal_posterior_diagnostics(config, fit_seed).items():
        print(f"BIRL posterior, {teacher:12s} teacher: {line}")
    write_csv(args.out / "light_box.csv", rows)
    plot_figure(args.out / "light_box.png", rows)
    elapsed = time.perf_counter() - start
    for panel in PANELS:
        for teacher in TEACHERS:
            what = "emulation (hand)" if panel == "effect" else "imitation (head)"
            print(
                f"{panel:6s} panel, {teacher:12s} teacher: majority switches to {what} at "
                f"lambda = {switch_lambda(rows, panel, teacher)}"
            )
    print(f"config: {asdict(config)}")
    print(f"wrote {args.out / 'light_box.csv'} and {args.out / 'light_box.png'} in {elapsed:.1f} s")
    return rows


if __name__ == "__main__":
    import matplotlib

    matplotlib.use("Agg")
    main(sys.argv[1:])
