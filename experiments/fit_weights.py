"""Fit the social-learning weights and the choice temperature to head/hand counts.

Run as ``python -m experiments.fit_weights --out DIR`` (beyond the paper).

Data
----
By default the published infant result of Gergely, Bekkering & Kiraly (2002, Nature
415:755): about 69% of 14-month-olds used the head when the demonstrator's hands had
been free, about 21% when they had been occupied. The counts used here, 9 of 13
(hands free) and 3 of 14 (hands occupied), are *approximate reconstructions from the
published percentages* (14 infants per group in the main experiment), not raw data.
Give your own with ``--head-free K --trials-free N --head-occupied K --trials-occupied N``.

Model
-----
The learner of :mod:`experiments.light_box` (same world models, BIRL posteriors and
normalised utilities; the hands-free condition is the ``unrestricted`` teacher, the
hands-occupied one the ``restricted`` teacher) with a Boltzmann decision rule;
:mod:`models.weights` infers ``lambda ~ Dirichlet(1, 1, 1)`` and
``temperature ~ LogNormal(log 0.1, 1)`` by NUTS. Each infant is one simulated learner
with its own few posterior draws (as a run of the figure); ``p_head`` is averaged over
``--learners`` of them.

Outputs in ``--out`` (written atomically): ``fit_weights_summary.csv`` (ArviZ summary of
``lambda`` and ``temperature``: mean, sd, 95% equal-tailed interval, ESS, R-hat),
``fit_weights.csv`` (one row per condition: ``condition, observed_p_head,
predicted_p_head, ci_low, ci_high``, the posterior predictive proportion of head users
among ``trials`` new infants and its 95% interval, then ``head, trials``) and
``fit_weights.png``.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.io import atomic_write_bytes
from experiments.light_box import (
    LightBoxConfig,
    derive_seeds,
    fit_goal_posteriors,
    learner_utilities,
    write_csv,
)

__all__ = [
    "CONDITIONS",
    "TEACHER_OF",
    "GERGELY_2002",
    "FIT_COLUMNS",
    "WeightFit",
    "build_data",
    "run_fit",
    "plot_fit",
    "summary_csv",
    "main",
]

CONDITIONS = ("hands_free", "hands_occupied")
TEACHER_OF = {"hands_free": "unrestricted", "hands_occupied": "restricted"}
# (head, trials): approximate reconstruction of Gergely et al. (2002): 69% and 21%.
GERGELY_2002 = {"hands_free": (9, 13), "hands_occupied": (3, 14)}
FIT_COLUMNS = (
    "condition",
    "observed_p_head",
    "predicted_p_head",
    "ci_low",
    "ci_high",
    "head",
    "trials",
)


@dataclass(frozen=True, eq=False)
class WeightFit:
    """The result of :func:`run_fit`."""

    rows: list
    """One dict per condition with the keys of ``FIT_COLUMNS``."""
    summary: object
    """ArviZ summary table (DataFrame) of ``lambda`` and ``temperature``."""
    idata: object
    """ArviZ ``DataTree`` of the fit."""
    samples: dict
    """``{site: [draws, ...]}`` (``lambda``, ``temperature``, ``p_head``)."""
    predictive: np.ndarray
    """``[draws, C]`` posterior predictive proportions."""


def build_data(
    head,
    trials,
    *,
    config: LightBoxConfig | None = None,
    seed: int = 0,
    num_learners: int = 1000,
    reward_samples: dict | None = None,
):
    """The :class:`models.weights.WeightData` of the two light-box conditions.

    Args:
        head, trials: ``[2]`` counts in the order of ``CONDITIONS``.
        config: the light-box learner (default settings of the figure).
        seed: master seed (BIRL fits and the simulated learners' draws).
        num_learners: simulated learners per condition.
        reward_samples: precomputed ``{teacher: [D, S]}`` draws (skips the BIRL fits).
    """
    from models import weights
    from models.worlds import light_box

    head, trials = weights.check_counts(head, trials)
    if head.shape != (len(CONDITIONS),):
        raise ValueError(f"give counts for the {len(CONDITIONS)} conditions {CONDITIONS}")
    config = config or LightBoxConfig()
    fit_seed, *learner_seeds = derive_seeds(seed, 1 + len(CONDITIONS))
    if reward_samples is None:
        reward_samples = fit_goal_posteriors(config, fit_seed)
    start = light_box.STATE_LABELS.index(light_box.START_STATE)
    utilities = np.stack(
        [
            weights.choice_utilities(
                learner_utilities(config, reward_samples[TEACHER_OF[condition]]),
                start,
                num_learners=num_learners,
                draws_per_run=config.draws_per_run,
                seed=learner_seed,
            )
            for condition, learner_seed in zip(CONDITIONS, learner_seeds)
        ]
    )
    return weights.WeightData(
        CONDITIONS, utilities, head, trials, action=light_box.ACTION_LABELS.index("head")
    )


def run_fit(
    data,
    *,
    seed: int = 0,
    num_warmup: int = 1000,
    num_samples: int = 2000,
    num_chains: int = 2,
    temperature: float | None = None,
) -> WeightFit:
    """NUTS on the weights model, the ArviZ summary and the posterior predictive check."""
    import arviz as az

    from models import weights

    mcmc_seed, predictive_seed = derive_seeds(seed, 2)
    mcmc = weights.fit_weight_model(
        data,
        seed=mcmc_seed,
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        temperature=temperature,
    )
    conditions = list(data.conditions)
    idata = az.from_numpyro(
        mcmc,
        coords={"source": list(weights.SOURCES), "condition": conditions},
        dims={"lambda": ["source"], "p_head": ["condition"], "head": ["condition"]},
    )
    var_names = ["lambda"] + (["temperature"] if temperature is None else [])
    summary = az.summary(idata, var_names=var_names, ci_prob=0.95, ci_kind="eti", round_to="none")
    samples = {k: np.asarray(v) for k, v in mcmc.get_samples().items()}
    p_head = samples["p_head"]  # [draws, C]
    rng = np.random.default_rng(predictive_seed)
    predictive = rng.binomial(data.trials, p_head) / data.trials  # [draws, C]
    rows = []
    for c, condition in enumerate(conditions):
        low, high = np.quantile(predictive[:, c], [0.025, 0.975])
        rows.append(
            {
                "condition": condition,
                "observed_p_head": float(data.head[c] / data.trials[c]),
                "predicted_p_head": float(p_head[:, c].mean()),
                "ci_low": float(low),
                "ci_high": float(high),
                "head": int(data.head[c]),
                "trials": int(data.trials[c]),
            }
        )
    return WeightFit(rows, summary, idata, samples, predictive)


def summary_csv(summary) -> bytes:
    """The ArviZ summary table as CSV bytes (index column ``parameter``)."""
    buffer = io.StringIO()
    summary.to_csv(buffer, index=True, index_label="parameter")
    return buffer.getvalue().encode()


def plot_fit(path: Path, result: WeightFit) -> Path:
    """Predictive vs observed proportions, the ``lambda`` posterior on the simplex, and
    the temperature posterior (:func:`experiments.plots.fit_weights_figure`), as PNG."""
    from experiments import plots

    return plots.save_figure(plots.fit_weights_figure(result), path)


def _parse(argv):
    free, occupied = GERGELY_2002["hands_free"], GERGELY_2002["hands_occupied"]
    parser = argparse.ArgumentParser(
        prog="python -m experiments.fit_weights", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument(
        "--head-free",
        type=int,
        default=free[0],
        help=f"head users, hands-free demonstration (default {free[0]})",
    )
    parser.add_argument(
        "--trials-free",
        type=int,
        default=free[1],
        help=f"learners, hands-free demonstration (default {free[1]})",
    )
    parser.add_argument(
        "--head-occupied",
        type=int,
        default=occupied[0],
        help=f"head users, hands-occupied demonstration (default {occupied[0]})",
    )
    parser.add_argument(
        "--trials-occupied",
        type=int,
        default=occupied[1],
        help=f"learners, hands-occupied demonstration (default {occupied[1]})",
    )
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--num-warmup", type=int, default=1000)
    parser.add_argument("--num-samples", type=int, default=2000, help="draws per chain")
    parser.add_argument("--num-chains", type=int, default=2)
    parser.add_argument(
        "--learners",
        type=int,
        default=1000,
        help="simulated learners per condition behind p_head (default 1000)",
    )
    parser.add_argument(
        "--temperature",
        type=float,
        default=None,
        help="fix the choice temperature instead of inferring it",
    )
    args = parser.parse_args(argv)
    if args.seed < 0:
        parser.error("--seed must be >= 0")
    for name in ("num_samples", "num_chains", "learners"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.num_warmup < 0:
        parser.error("--num-warmup must be >= 0")
    if args.temperature is not None and not args.temperature > 0:
        parser.error("--temperature must be positive")
    head = [args.head_free, args.head_occupied]
    trials = [args.trials_free, args.trials_occupied]
    for k, n in zip(head, trials):
        if n < 1 or not 0 <= k <= n:
            parser.error(f"need 0 <= head <= trials and trials >= 1, got {k} of {n}")
    return args, head, trials


def main(argv=None) -> WeightFit:
    args, head, trials = _parse(argv)
    from inference import use_cpu_cores

    use_cpu_cores(min(2, os.cpu_count() or 1))
    start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    data = build_data(head, trials, seed=args.seed, num_learners=args.learners)
    result = run_fit(
        data,
        seed=args.seed,
        num_warmup=args.num_warmup,
        num_samples=args.num_samples,
        num_chains=args.num_chains,
        temperature=args.temperature,
    )
    atomic_write_bytes(args.out / "fit_weights_summary.csv", summary_csv(result.summary))
    write_csv(args.out / "fit_weights.csv", result.rows, FIT_COLUMNS)
    plot_fit(args.out / "fit_weights.png", result)
    divergences = int(np.asarray(result.idata["sample_stats"]["diverging"]).sum())
    print(result.summary.to_string())
    for row in result.rows:
        print(
            f"{row['condition']:15s} observed {row['observed_p_head']:.3f} "
            f"({row['head']}/{row['trials']})  predicted {row['predicted_p_head']:.3f} "
            f"[{row['ci_low']:.3f}, {row['ci_high']:.3f}]"
        )
    print(f"{divergences} divergent transitions; done in {time.perf_counter() - start:.1f} s")
    return result


if __name__ == "__main__":
    import matplotlib

    matplotlib.use("Agg")
    main(sys.argv[1:])
