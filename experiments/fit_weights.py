"""Fit the social-learning weights and the choice temperature to head/hand counts.

Run as ``python -m experiments fit-weights [--out DIR] [--seed S] [--quick]`` (beyond
the paper), which first fits (or reads) the light box's BIRL posteriors; in Python,
``write(run(FitWeightsConfig(...), reward_samples), out_dir)``.

Data
----
By default the published infant result of Gergely, Bekkering & Kiraly (2002, Nature
415:755): about 69% of 14-month-olds used the head when the demonstrator's hands had
been free, about 21% when they had been occupied. The counts used here, 9 of 13
(hands free) and 3 of 14 (hands occupied), are *approximate reconstructions from the
published percentages* (14 infants per group in the main experiment), not raw data.
Give your own as ``FitWeightsConfig(head=(K_free, K_occupied), trials=(N_free,
N_occupied))``.

Model
-----
The learner of :mod:`experiments.light_box` (same world models, BIRL posteriors and
normalised utilities; the hands-free condition is the ``unrestricted`` teacher, the
hands-occupied one the ``restricted`` teacher) with a Boltzmann decision rule;
:mod:`models.weights` infers ``lambda ~ Dirichlet(1, 1, 1)`` and
``choice_temperature ~ LogNormal(log 0.1, 1)`` (the learner's Boltzmann temperature
over its actions) by NUTS (:func:`inference.workflows.weights.fit_weight_model`). Each infant
is one simulated learner with its own few posterior draws (as a run of the figure);
``p_head`` is averaged over ``num_learners`` of them.

Outputs, written atomically by :func:`write` (``DIR/fit-weights/`` of the command):
``fit_weights_summary.csv`` (ArviZ summary of ``lambda`` and ``choice_temperature``:
mean, sd, 95% equal-tailed interval, ESS, R-hat), ``fit_weights.csv`` (one row per
condition: ``condition, observed_p_head_fraction, predicted_p_head_fraction,
ci_low_fraction, ci_high_fraction``, the posterior predictive proportion of head
users among ``trials`` new infants and its 95% interval, then ``head, trials``),
``fit_weights.png`` and ``fit_weights_posterior.nc``.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from experiments import light_box
from experiments.entry import Experiment
from experiments.files import atomic_write_bytes, atomic_write_netcdf, write_csv
from experiments.light_box import LightBoxConfig, choice_seeds, derive_seeds, learner_utilities
from experiments.piece import Piece, Run
from experiments.settings import SamplerSettings, config_from_sizes
from models.checks import check_count

__all__ = [
    "CONDITIONS",
    "TEACHER_OF",
    "GERGELY_2002",
    "FIT_COLUMNS",
    "FitWeightsConfig",
    "WeightFit",
    "build_data",
    "run_fit",
    "run",
    "write",
    "summary_csv",
    "EXPERIMENT",
]

CONDITIONS = ("hands_free", "hands_occupied")
TEACHER_OF = {"hands_free": "unrestricted", "hands_occupied": "restricted"}
# (head, trials): approximate reconstruction of Gergely et al. (2002): 69% and 21%.
GERGELY_2002 = {"hands_free": (9, 13), "hands_occupied": (3, 14)}
FIT_COLUMNS = (
    "condition",
    "observed_p_head_fraction",
    "predicted_p_head_fraction",
    "ci_low_fraction",
    "ci_high_fraction",
    "head",
    "trials",
)
CSV_DIGITS = 6
"""Significant digits of the floats in ``fit_weights.csv``."""


@dataclass(frozen=True)
class FitWeightsConfig(SamplerSettings):
    """Every setting of the weight fit (the defaults are the full-size run).

    Attributes:
        head, trials: head users and learners per condition, in the order of
            ``CONDITIONS`` (default :data:`GERGELY_2002`).
        num_warmup, num_samples, num_chains: NUTS sizes (per chain).
        num_learners: simulated learners per condition behind ``p_head``.
        choice_temperature: fix the learner's choice temperature instead of inferring it.
        seed: master seed (the simulated learners' draws, NUTS, the predictive check).
        learner: the light-box learner (world models, utilities, draws per learner).
    """

    head: tuple[int, ...] = tuple(GERGELY_2002[c][0] for c in CONDITIONS)
    trials: tuple[int, ...] = tuple(GERGELY_2002[c][1] for c in CONDITIONS)
    num_warmup: int = 1000
    num_samples: int = 2000
    num_learners: int = 1000
    choice_temperature: float | None = None
    learner: LightBoxConfig = field(default_factory=LightBoxConfig)

    def __post_init__(self):
        super().__post_init__()
        from models.weights import check_counts

        head, _ = check_counts(self.head, self.trials)
        if head.shape != (len(CONDITIONS),):
            raise ValueError(f"give counts for the {len(CONDITIONS)} conditions {CONDITIONS}")
        check_count("num_learners", self.num_learners)
        fixed = self.choice_temperature
        if fixed is not None and not (np.isfinite(fixed) and fixed > 0):
            raise ValueError(f"a fixed choice_temperature must be positive, got {fixed}")


@dataclass(frozen=True, eq=False)
class WeightFit:
    """The result of :func:`run_fit` and :func:`run`."""

    rows: list
    """One dict per condition with the keys of ``FIT_COLUMNS``."""
    summary: object
    """ArviZ summary table (DataFrame) of ``lambda`` and ``choice_temperature``."""
    idata: object
    """ArviZ ``DataTree`` of the fit."""
    samples: dict
    """``{site: [draws, ...]}`` (``lambda``, ``choice_temperature``, ``p_head``)."""
    predictive: np.ndarray
    """``[draws, C]`` posterior predictive proportions."""


def build_data(
    head,
    trials,
    *,
    reward_samples: dict,
    config: LightBoxConfig | None = None,
    seed: int = 0,
    num_learners: int = 1000,
):
    """The :class:`models.weights.WeightData` of the two light-box conditions.

    Args:
        head, trials: ``[2]`` counts in the order of ``CONDITIONS``.
        reward_samples: the light box's BIRL posterior draws ``{teacher: [D, S]}``
            (:func:`experiments.light_box.read_reward_samples`).
        config: the light-box learner (default settings of the figure).
        seed: master seed of the simulated learners' draws.
        num_learners: simulated learners per condition.
    """
    from models import weights
    from models.worlds import light_box

    head, trials = weights.check_counts(head, trials)
    if head.shape != (len(CONDITIONS),):
        raise ValueError(f"give counts for the {len(CONDITIONS)} conditions {CONDITIONS}")
    config = config or LightBoxConfig()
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
            for condition, learner_seed in zip(CONDITIONS, choice_seeds(seed, len(CONDITIONS)))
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
    choice_temperature: float | None = None,
) -> WeightFit:
    """NUTS on the weights model, the ArviZ summary and the posterior predictive check."""
    import arviz as az

    from inference.workflows.weights import fit_weight_model

    mcmc_seed, predictive_seed = derive_seeds(seed, 2)
    fit = fit_weight_model(
        data,
        seed=mcmc_seed,
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        choice_temperature=choice_temperature,
    )
    conditions = list(data.conditions)
    idata = fit.idata
    var_names = ["lambda"] + (["choice_temperature"] if choice_temperature is None else [])
    summary = az.summary(idata, var_names=var_names, ci_prob=0.95, ci_kind="eti", round_to="none")
    samples = fit.get_samples()
    p_head = samples["p_head"]  # [draws, C]
    rng = np.random.default_rng(predictive_seed)
    predictive = rng.binomial(data.trials, p_head) / data.trials  # [draws, C]
    rows = []
    for c, condition in enumerate(conditions):
        low, high = np.quantile(predictive[:, c], [0.025, 0.975])
        rows.append(
            {
                "condition": condition,
                "observed_p_head_fraction": float(data.head[c] / data.trials[c]),
                "predicted_p_head_fraction": float(p_head[:, c].mean()),
                "ci_low_fraction": float(low),
                "ci_high_fraction": float(high),
                "head": int(data.head[c]),
                "trials": int(data.trials[c]),
            }
        )
    return WeightFit(rows, summary, idata, samples, predictive)


def run(config: FitWeightsConfig, reward_samples: dict) -> WeightFit:
    """The weight fit of ``config`` on the light box's BIRL posterior draws.

    Args:
        config: the counts, sizes and master seed.
        reward_samples: ``{teacher: [D, S]}`` draws of the light box's posteriors,
            fitted with ``config.learner`` (the command reads them from
            ``light-box/posterior_*.nc``).
    """
    data = build_data(
        config.head,
        config.trials,
        reward_samples=reward_samples,
        config=config.learner,
        seed=config.seed,
        num_learners=config.num_learners,
    )
    return run_fit(
        data,
        seed=config.seed,
        num_warmup=config.num_warmup,
        num_samples=config.num_samples,
        num_chains=config.num_chains,
        choice_temperature=config.choice_temperature,
    )


def summary_csv(summary) -> bytes:
    """The ArviZ summary table as CSV bytes (index column ``parameter``)."""
    buffer = io.StringIO()
    summary.to_csv(buffer, index=True, index_label="parameter")
    return buffer.getvalue().encode()


def write(result: WeightFit, out_dir) -> list[Path]:
    """Write the summary, the per-condition table, the figure (predictive vs observed,
    the ``lambda`` posterior on the simplex, the choice temperature's posterior:
    :func:`experiments.plots.fit_weights_figure`) and the posterior, atomically."""
    from experiments import plots

    out_dir = Path(out_dir)
    return [
        atomic_write_bytes(out_dir / "fit_weights_summary.csv", summary_csv(result.summary)),
        write_csv(
            out_dir / "fit_weights.csv", result.rows, FIT_COLUMNS, significant_digits=CSV_DIGITS
        ),
        plots.save_figure(plots.fit_weights_figure(result), out_dir / "fit_weights.png"),
        atomic_write_netcdf(out_dir / "fit_weights_posterior.nc", result.idata),
    ]


# -- the command's piece and report section -----------------------------------------------------

OUTPUTS = tuple(
    f"fit-weights/{name}"
    for name in (
        "fit_weights_summary.csv",
        "fit_weights.csv",
        "fit_weights.png",
        "fit_weights_posterior.nc",
    )
)


def _fit_piece(command: Run) -> dict:
    config = config_from_sizes(
        FitWeightsConfig,
        command.sizes["fit-weights"],
        command.seed,
        learner=light_box.config_of(command),
    )
    # the light box's posteriors piece is finished (it comes first): its files are the input
    draws = light_box.read_reward_samples(command.out / "light-box")
    result = run(config, reward_samples=draws)
    write(result, command.out / "fit-weights")
    return {"lambda_mean": [float(v) for v in result.samples["lambda"].mean(axis=0)]}


def pieces(sizes: dict) -> list[Piece]:
    """One fit, on the light box's posteriors."""
    settings = {**sizes["fit-weights"], "light_box": light_box.fit_settings(sizes)}
    return [
        Piece(
            "fit-weights/fit",
            OUTPUTS,
            _fit_piece,
            settings,
            after=(light_box.POSTERIORS_PIECE,),
        )
    ]


def section(out: Path, manifest: dict) -> list[str]:
    """The weight fit's section of ``report.md``."""
    from experiments.files import markdown_table, read_csv
    from experiments.section import done, not_run, run_line

    lines = ["## Social-learning weights fitted to infant data (beyond the paper)", ""]
    if not done(manifest, out, "fit-weights/fit"):
        return lines + [not_run("fit-weights"), ""]
    summary = read_csv(out / "fit-weights/fit_weights_summary.csv")
    fits = read_csv(out / "fit-weights/fit_weights.csv")
    columns = ["parameter", "mean", "sd", "eti95_lb", "eti95_ub", "ess_bulk", "r_hat"]
    return lines + [
        "![lambda and choice temperature posteriors, predictive check]"
        "(fit-weights/fit_weights.png)",
        "",
        "**Shows:** the posterior of the weights (lambda_A, lambda_E, lambda_G) and of the "
        "learner's choice temperature given the head-use counts of the two conditions, and "
        "the posterior predictive proportion of head users next to the observed one.",
        "",
        "**Paper:** not in the paper, which sets lambda by hand. The counts (9 of 13 hands "
        "free, 3 of 14 hands occupied) are reconstructed from the percentages of Gergely, "
        "Bekkering and Király (2002): about 69% and 21%.",
        "",
        markdown_table(summary, [c for c in columns if c in summary[0]]),
        "",
        markdown_table(fits, list(fits[0])),
        "",
        "Posterior: [fit_weights_posterior.nc](fit-weights/fit_weights_posterior.nc). "
        + run_line(manifest, "fit-weights/fit"),
        "",
    ]


EXPERIMENT = Experiment(
    name="fit-weights",
    summary="lambda fitted to infant data",
    config=FitWeightsConfig,
    full={"num_warmup": 1000, "num_samples": 2000, "num_learners": 1000},
    quick={"num_warmup": 300, "num_samples": 500, "num_learners": 300},
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""The weight fit's entry in :mod:`experiments.registry`."""
