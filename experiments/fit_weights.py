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
    wilson_interval,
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
SOURCE_NAMES = ("action", "effect", "goal")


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
    from models import light_box, weights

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
        coords={"source": list(SOURCE_NAMES), "condition": conditions},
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


def _summary_csv(summary) -> bytes:
    buffer = io.StringIO()
    summary.to_csv(buffer, index=True, index_label="parameter")
    return buffer.getvalue().encode()


def plot_fit(path: Path, result: WeightFit) -> None:
    """Predictive vs observed proportions, the ``lambda`` posterior on the simplex, and
    the temperature posterior."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result.rows
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), gridspec_kw={"width_ratios": [1, 1.1, 1]})

    ax = axes[0]
    x = np.arange(len(rows))
    pred = np.array([r["predicted_p_head"] for r in rows])
    err = np.array([pred - [r["ci_low"] for r in rows], [r["ci_high"] for r in rows] - pred])
    ax.bar(x, pred, 0.5, color="#9ecae1", label="posterior predictive (95% interval)")
    ax.errorbar(x, pred, yerr=err, fmt="none", ecolor="#08519c", capsize=5)
    p_low = np.quantile(result.samples["p_head"], 0.025, axis=0)
    p_high = np.quantile(result.samples["p_head"], 0.975, axis=0)
    ax.vlines(x + 0.08, p_low, p_high, color="#6a51a3", lw=3, label=r"$p_{head}$ 95% interval")
    obs = np.array([r["observed_p_head"] for r in rows])
    o_low, o_high = wilson_interval([r["head"] for r in rows], [r["trials"] for r in rows])
    ax.errorbar(
        x - 0.12,
        obs,
        yerr=[obs - o_low, o_high - obs],
        fmt="o",
        color="black",
        capsize=4,
        label="observed (95% Wilson)",
    )
    ax.set_xticks(
        x, [f"{r['condition'].replace('_', ' ')}\n{r['head']}/{r['trials']}" for r in rows]
    )
    ax.set_ylim(0, 1)
    ax.set_ylabel("proportion using the head")
    ax.set_title("Head use: data vs fitted model")
    ax.legend(fontsize=8, loc="upper right")

    ax = axes[1]
    lam = result.samples["lambda"]  # [draws, 3] (action, effect, goal)
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, np.sqrt(3) / 2]])
    xy = lam @ corners
    ax.plot(*np.vstack([corners, corners[:1]]).T, color="black", lw=1)
    ax.scatter(xy[:, 0], xy[:, 1], s=3, alpha=0.25, color="#08519c")
    mean_xy = lam.mean(axis=0) @ corners
    ax.plot(*mean_xy, marker="*", ms=14, color="#e6550d", label="posterior mean")
    for (cx, cy), name, dy in zip(
        corners, (r"$\lambda_A$ = 1", r"$\lambda_E$ = 1", r"$\lambda_G$ = 1"), (-0.07, -0.07, 0.03)
    ):
        ax.text(cx, cy + dy, name, ha="center", fontsize=10)
    ax.set_xlim(-0.12, 1.12)
    ax.set_ylim(-0.12, 0.97)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(r"Posterior of $\lambda$ on the simplex")

    ax = axes[2]
    if "temperature" in result.samples:
        temperature = result.samples["temperature"]
        bins = np.geomspace(temperature.min(), temperature.max(), 40)
        ax.hist(temperature, bins=bins, color="#9ecae1", edgecolor="#08519c")
        ax.set_xscale("log")
        ax.set_xlabel("temperature (units of the normalised utilities)")
        ax.set_ylabel("posterior draws")
        ax.set_title("Posterior of the choice temperature")
    else:
        ax.axis("off")
        ax.set_title("temperature fixed")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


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
    atomic_write_bytes(args.out / "fit_weights_summary.csv", _summary_csv(result.summary))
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
    main(sys.argv[1:])
