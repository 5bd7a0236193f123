"""Imitation in human participants: four trial-by-trial learners fitted to a social bandit.

Run as ``python -m experiments human-imitation [--out DIR] [--seed S] [--quick]
[--data PATH] [--columns JSON] [--num-states N] [--num-actions A] [--probabilities
COL ...]``; in Python, ``write(run(HumanImitationConfig(...)), out_dir)``.

Data
----
By default Experiment 1 of Najar, Bonnet, Bahrami & Palminteri (2020, PLoS Biology
18:e3001028), shipped with its MIT licence in ``experiments/data/najar2020/``: 24
adults, 12 two-option blocks each (a private block, one watching a skilled
demonstrator and one watching an unskilled one, in each of 4 sessions), 20 own
choices per block, with feedback, and in the observed blocks 20 of the
demonstrator's choices, without. Another table of the same kind runs through the same
command with ``--data PATH`` and a column mapping, ``--columns`` (a JSON object of
:class:`models.trials.Columns` fields, or the path of a file holding one; default
:data:`models.trials.NAJAR2020_COLUMNS`), ``--num-states``/``--num-actions`` (default:
read from the table, 2) and ``--probabilities`` (one column per action holding its
probability of a win, used to simulate: default ``p2 p1``).

What is fitted
--------------
:func:`inference.workflows.participants.fit_participants` samples the hierarchical
model (:mod:`models.participants`) of each learner of :mod:`models.learners` --
private Rescorla-Wagner learning, decision biasing, value shaping and the paper's
combiner with a Bayesian goal (``goal_inference``, ``eta`` fixed) -- by NUTS. Then:

* **comparison**: PSIS-LOO, one participant's block left out
  (:mod:`inference.workflows.comparison`), over all blocks and per condition, with
  stacking weights, Pareto k and each fit's convergence flags; and, closest to the
  published "model frequencies", the fraction of participants whose summed elpd in a
  condition is highest under each model;
* **parameters**: the population imitation parameter in each demonstrated condition
  (``lambda_G`` of goal inference, ``alpha_i`` of value shaping and decision
  biasing: ``sigmoid(mu[c])``) and the first demonstrated condition's less the
  second's, posterior mean and 95% equal-tailed interval;
* **learning curves**: the fraction of own choices of the better option (the higher
  win probability) against the own trial's number in its block, per condition,
  observed against each learner's posterior predictive (simulated on the same
  design from ``num_replications`` posterior draws: mean and 95% interval);
* **parameter recovery** (piece ``recovery``): ``recovery_datasets`` data sets of new
  participants drawn from the fitted population of goal inference (a posterior draw
  of the population sites, fresh participants' offsets), simulated on the design and
  refitted: the correlation of true and recovered (posterior mean) ``lambda_G`` and
  learning rate ``alpha``, and the 95% intervals' coverage;
* **model recovery** (same piece): ``model_recovery_datasets`` data sets simulated from
  each learner's fitted population, each fitted by every learner: how often LOO's
  best is the generating learner (a confusion matrix). Every refit has the structure of
  the first fit of its learner, so none compiles again.

Outputs (``DIR/human-imitation/``, written atomically): ``comparison.csv``/``.md``,
``participant_best.csv``, ``parameters.csv``, ``learning_curves.csv``/``.png``,
``posterior_<learner>.nc`` (ArviZ ``DataTree``), ``recovery.csv``,
``recovery_summary.csv``, ``recovery.png``, ``model_recovery.csv``,
``model_recovery.png``.
"""

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from experiments.entry import Experiment
from experiments.files import (
    atomic_write_netcdf,
    atomic_write_text,
    markdown_table,
    read_csv,
    write_csv,
)
from experiments.piece import Piece, Run
from experiments.settings import SamplerSettings, config_from_sizes
from models.checks import check_count
from models.learners import LEARNERS

__all__ = [
    "DATA",
    "PUBLISHED",
    "HumanImitationConfig",
    "HumanImitationResult",
    "load",
    "run",
    "write",
    "recover",
    "EXPERIMENT",
]

NAME = "human-imitation"
DATA = Path(__file__).parent / "data" / "najar2020" / "task1.csv"

#: Najar et al. (2020), Fig. 3a, Experiment 1: AIC-based model frequencies per condition
#: (private learning, decision biasing, value shaping, model-based imitation)
PUBLISHED = {
    "skilled.dem": {
        "private": 0.001,
        "decision_biasing": 0.10,
        "value_shaping": 0.90,
        "goal_inference": 0.001,
    },
    "unskilled.dem": {
        "private": 0.999,
        "decision_biasing": None,
        "value_shaping": None,
        "goal_inference": None,
    },
}

#: the imitation parameter of each learner that has one
IMITATION = {
    "decision_biasing": "alpha_i",
    "value_shaping": "alpha_i",
    "goal_inference": "lambda_G",
}

PARAMETER_COLUMNS = [
    "learner",
    "parameter",
    "contrast",
    "mean_fraction",
    "ci_low_fraction",
    "ci_high_fraction",
    "probability_positive_fraction",
]
CURVE_COLUMNS = [
    "condition",
    "own_trial",
    "source",
    "better_choice_fraction",
    "ci_low_fraction",
    "ci_high_fraction",
    "blocks",
]
BEST_COLUMNS = ["condition", "model", "participants_best_fraction", "participants"]
RECOVERY_COLUMNS = [
    "dataset",
    "participant",
    "parameter",
    "condition",
    "true_value",
    "recovered_mean",
    "ci_low",
    "ci_high",
]
RECOVERY_SUMMARY_COLUMNS = [
    "parameter",
    "correlation",
    "points",
    "datasets",
    "coverage_95_fraction",
]
MODEL_RECOVERY_COLUMNS = ["generating", "picked", "datasets", "picked_fraction"]


@dataclass(frozen=True)
class HumanImitationConfig(SamplerSettings):
    """What the experiment fits and how much.

    Attributes:
        data: the table's path (CSV); ``None`` for the shipped Najar et al. (2020)
            Experiment 1.
        columns: :class:`models.trials.Columns` fields as a dict (``None``:
            :data:`models.trials.NAJAR2020_COLUMNS`).
        num_states: the task's states (``None``: the largest state in the table, less
            the mapping's ``state_offset``, plus one).
        num_actions: the task's options.
        probabilities: one column per action, its probability of a win (to simulate).
        learners: names from :data:`models.learners.LEARNERS` (at least two: a
            comparison).
        eta: the demonstrator's rationality assumed by goal inference.
        num_warmup, num_samples, num_chains: each fit of the data's NUTS sizes.
        num_replications: posterior draws simulated for the learning curves.
        recovery_datasets: simulated data sets of the parameter recovery.
        model_recovery_datasets: data sets simulated from each learner, model recovery.
        recovery_warmup, recovery_samples: NUTS sizes of every recovery refit.
        max_participants: fit the table's first participants only (in order of
            appearance; ``None``: all of them), for a first look.
        centred: the participant-level parameters drawn centred in every fit
            (:func:`inference.workflows.participants.fit_participants`): the learning
            rate and the choice sensitivity, which 240 own choices per participant
            inform well (half the leapfrog steps on these data); ``()`` for none.
        seed: master seed.
    """

    num_warmup: int = 1000
    num_samples: int = 1000
    num_chains: int = 2
    data: str | None = None
    columns: dict | None = None
    num_states: int | None = None
    num_actions: int = 2
    probabilities: tuple[str, ...] = ("p2", "p1")
    learners: tuple[str, ...] = LEARNERS
    eta: float = 1.0
    num_replications: int = 200
    recovery_datasets: int = 2
    model_recovery_datasets: int = 1
    recovery_warmup: int = 200
    recovery_samples: int = 200
    max_participants: int | None = None
    centred: tuple[str, ...] = ("alpha", "beta")

    def __post_init__(self):
        super().__post_init__()
        for name in ("num_replications", "recovery_datasets", "recovery_samples"):
            check_count(name, getattr(self, name))
        check_count("model_recovery_datasets", self.model_recovery_datasets, minimum=0)
        check_count("recovery_warmup", self.recovery_warmup, minimum=0)
        if self.max_participants is not None:
            check_count("max_participants", self.max_participants)
        unknown = [name for name in self.learners if name not in LEARNERS]
        if unknown or len(set(self.learners)) < 2:
            raise ValueError(
                f"learners must be at least two of {LEARNERS}, got {tuple(self.learners)}"
            )
        if not float(self.eta) > 0:
            raise ValueError(f"eta must be positive, got {self.eta}")
        if self.columns is not None:
            _columns(self.columns)  # names a bad field now, not after the fits


def _columns(fields: dict | None):
    from models.trials import NAJAR2020_COLUMNS, Columns

    if fields is None:
        return NAJAR2020_COLUMNS
    if not isinstance(fields, dict):
        raise ValueError(f"columns must be a dict of Columns fields, got {type(fields).__name__}")
    known = {f.name for f in dataclasses.fields(Columns)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(f"columns has unknown fields {unknown}; Columns has {sorted(known)}")
    given = {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}
    return Columns(**given)


def _num_states(table: dict, columns) -> int:
    from models.trials import _as_numbers

    states = _as_numbers(table[columns.state], columns.state, allow_missing=True)
    if np.all(np.isnan(states)):
        raise ValueError(f"column {columns.state!r} holds no state")
    return int(np.nanmax(states)) - int(columns.state_offset) + 1


def _first_participants(table: dict, column: str, count: int) -> dict:
    """The rows of the table's first ``count`` participants (in order of appearance)."""
    if column not in table:
        raise ValueError(f"the table has no participant column {column!r} (it has {sorted(table)})")
    ids = np.asarray([str(v) for v in table[column]])
    keep = np.isin(ids, list(dict.fromkeys(ids.tolist()))[:count])
    return {name: np.asarray(values)[keep] for name, values in table.items()}


def load(config: HumanImitationConfig):
    """``(trials, design)`` of the config's table (:mod:`models.design`)."""
    from models.design import design_from_trials
    from models.trials import _read_columns, trials_from_table

    path = Path(config.data) if config.data is not None else DATA
    if not path.is_file():
        raise ValueError(f"data: no such file {str(path)!r}")
    columns = _columns(config.columns)
    table = _read_columns(path)
    if columns.state not in table:
        raise ValueError(
            f"the table has no state column {columns.state!r} (it has {sorted(table)})"
        )
    if config.max_participants is not None:
        table = _first_participants(table, columns.participant, config.max_participants)
    num_states = config.num_states or _num_states(table, columns)
    trials = trials_from_table(
        table, num_states=num_states, num_actions=config.num_actions, columns=columns
    )
    if "all" in trials.conditions:  # the comparison's rows over every block are "all"
        raise ValueError(
            f"condition column {columns.condition or columns.block!r}: a condition may not "
            f"be named 'all' (the name of the comparison's rows over every block); rename it"
        )
    return trials, design_from_trials(trials, table, config.probabilities)


# -- posterior draws as participants' parameters ----------------------------------------------


def posterior_draws(idata) -> dict:
    """``{site: [N, ...]}`` every posterior variable, chains and draws flattened."""
    out = {}
    for name, value in idata["posterior"].data_vars.items():
        array = np.asarray(value.values)
        out[name] = array.reshape((-1,) + array.shape[2:])
    return out


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def participant_values(draws: dict, learner: str, demonstrated) -> dict:
    """``{"alpha": [N, P], name: [N, P, len(demonstrated)]}``: each participant's
    learning rate and, where the learner has one, imitation parameter per demonstrated
    condition (the transforms of :mod:`models.participants`)."""
    from models.participants import participant_values as unconstrained

    out = {"alpha": _sigmoid(unconstrained(draws, "alpha"))}
    name = IMITATION.get(learner)
    if name is not None and demonstrated:
        out[name] = _sigmoid(unconstrained(draws, name))
    return out


def fresh_participants(draws: dict, index: int, key) -> dict:
    """Draw ``index``'s population sites with new participants from its population:
    every ``z_*`` drawn afresh from N(0, 1), every centred ``theta_<name>`` from
    N(mu_<name>, sd_<name>). Returns ``{site: [1, ...]}``."""
    rng = np.random.default_rng(key)
    out = {name: np.asarray(value[index : index + 1]) for name, value in draws.items()}
    for name, value in out.items():
        if name.startswith("z_"):
            out[name] = rng.standard_normal(value.shape)
        elif name.startswith("theta_"):
            site = name[len("theta_") :]
            mu, sd = out[f"mu_{site}"][:, None], out[f"sd_{site}"][:, None]
            out[name] = mu + sd * rng.standard_normal(value.shape)
    return out


def simulate_from(draws: dict, learner: str, trials, design, key, eta: float):
    """``[N, P, B, T]`` runs of ``learner`` on ``design``, one per draw in ``draws``."""
    import jax

    from inference.workflows.participants_calibration import block_parameters
    from models.design import simulate_design

    params = block_parameters(draws, trials, learner, eta)
    return simulate_design(learner, params, jax.random.key(key), design)


# -- learning curves ---------------------------------------------------------------------------


def _better(design) -> np.ndarray:
    """``[P, B, T, A]`` bool: the action has the highest win probability in the trial's state."""
    win = np.take_along_axis(design.win_probabilities, design.states[..., None], axis=2)
    return win >= win.max(-1, keepdims=True)


def _own_index(own) -> np.ndarray:
    return np.cumsum(own, axis=-1) - 1


def curve_fractions(actions, design, trials) -> dict:
    """``{condition: [..., K]}`` fraction of own choices of the better option at each own
    trial number ``0..K-1``, over the real blocks of the condition.

    Args:
        actions: ``[..., P, B, T]`` choices (observed, or simulated with leading draws).
    """
    actions = np.asarray(actions)
    better = np.take_along_axis(
        np.broadcast_to(_better(design), actions.shape + (trials.num_actions,)),
        actions[..., None],
        axis=-1,
    )[..., 0]
    own = np.asarray(trials.own) & np.asarray(trials.block_valid)[..., None]
    index = _own_index(own)
    num_own = int(own.sum(-1).max())
    out = {}
    conditions = np.asarray(trials.block_conditions)
    for c, name in enumerate(trials.conditions):
        mask = own & (conditions == c)[..., None]  # [P, B, T]
        fractions = []
        for k in range(num_own):
            here = mask & (index == k)
            count = here.sum()
            fractions.append(
                np.where(count > 0, (better * here).sum((-3, -2, -1)) / max(count, 1), np.nan)
            )
        out[name] = np.stack(fractions, axis=-1)
    return out


def curve_rows(trials, design, replicated: dict) -> list[dict]:
    """Rows of :data:`CURVE_COLUMNS`: observed, and each learner's replicated curve."""
    observed = curve_fractions(trials.actions, design, trials)
    own = np.asarray(trials.own) & np.asarray(trials.block_valid)[..., None]
    index = _own_index(own)
    rows = []
    for c, condition in enumerate(trials.conditions):
        mask = own & (np.asarray(trials.block_conditions) == c)[..., None]
        for k, value in enumerate(observed[condition]):
            blocks = int((mask & (index == k)).sum())
            rows.append(
                dict(
                    condition=condition,
                    own_trial=k + 1,
                    source="observed",
                    better_choice_fraction=float(value),
                    ci_low_fraction=float("nan"),
                    ci_high_fraction=float("nan"),
                    blocks=blocks,
                )
            )
        for learner, actions in replicated.items():
            curves = curve_fractions(actions, design, trials)[condition]  # [N, K]
            low, high = np.percentile(curves, [2.5, 97.5], axis=0)
            for k in range(curves.shape[-1]):
                rows.append(
                    dict(
                        condition=condition,
                        own_trial=k + 1,
                        source=learner,
                        better_choice_fraction=float(curves[:, k].mean()),
                        ci_low_fraction=float(low[k]),
                        ci_high_fraction=float(high[k]),
                        blocks=int((mask & (index == k)).sum()),
                    )
                )
    return rows


def curves_figure(rows: list[dict]):
    """One panel per condition: the observed curve and each learner's 95% band."""
    from experiments.plots import _pyplot

    plt = _pyplot()
    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    sources = [s for s in dict.fromkeys(r["source"] for r in rows) if s != "observed"]
    fig, axes = plt.subplots(
        1, len(conditions), figsize=(4.2 * len(conditions), 3.4), sharey=True, squeeze=False
    )
    for ax, condition in zip(axes[0], conditions):
        for j, source in enumerate(sources):
            mine = [r for r in rows if r["condition"] == condition and r["source"] == source]
            x = [r["own_trial"] for r in mine]
            ax.fill_between(
                x,
                [r["ci_low_fraction"] for r in mine],
                [r["ci_high_fraction"] for r in mine],
                color=f"C{j}",
                alpha=0.18,
                lw=0,
            )
            ax.plot(
                x, [r["better_choice_fraction"] for r in mine], color=f"C{j}", lw=1.2, label=source
            )
        mine = [r for r in rows if r["condition"] == condition and r["source"] == "observed"]
        ax.plot(
            [r["own_trial"] for r in mine],
            [r["better_choice_fraction"] for r in mine],
            "ko",
            ms=3,
            label="observed",
        )
        ax.set_title(condition)
        ax.set_xlabel("own trial in the block")
        ax.set_ylim(0, 1)
    axes[0, 0].set_ylabel("choices of the better option (fraction)")
    axes[0, -1].legend(fontsize=7, loc="lower right")
    fig.suptitle("Posterior predictive learning curves (bands: 95% over posterior draws)", y=1.02)
    fig.tight_layout()
    return fig


# -- comparison and parameters -----------------------------------------------------------------


def _unit_conditions(trials, units) -> np.ndarray:
    conditions = np.asarray(trials.block_conditions)[units[:, 0], units[:, 1]]
    return np.asarray([trials.conditions[c] for c in conditions], dtype=object)


def participant_best_rows(loos: dict, trials) -> list[dict]:
    """Per condition, the fraction of participants whose summed elpd there is highest
    under each model (the closest analogue of a per-participant model frequency)."""
    names = list(loos)
    units = loos[names[0]].units
    labels = _unit_conditions(trials, units)
    rows = []
    for condition in dict.fromkeys(labels.tolist()):
        mask = labels == condition
        people = np.unique(units[mask, 0])
        totals = np.stack(
            [[loos[n].elpd_i[mask & (units[:, 0] == p)].sum() for p in people] for n in names]
        )  # [K, people]
        best = np.argmax(totals, axis=0)
        for k, name in enumerate(names):
            rows.append(
                dict(
                    condition=condition,
                    model=name,
                    participants_best_fraction=float(np.mean(best == k)),
                    participants=len(people),
                )
            )
    return rows


def parameter_rows(draws_of: dict, trials) -> list[dict]:
    """Rows of :data:`PARAMETER_COLUMNS`: population learning rate, imitation parameter
    per demonstrated condition and the first demonstrated condition's less the second's."""
    from models.participants import demonstrated_conditions

    demonstrated = demonstrated_conditions(trials)
    rows = []

    def row(learner, parameter, contrast, values):
        low, high = np.percentile(values, [2.5, 97.5])
        rows.append(
            dict(
                learner=learner,
                parameter=parameter,
                contrast=contrast,
                mean_fraction=float(np.mean(values)),
                ci_low_fraction=float(low),
                ci_high_fraction=float(high),
                probability_positive_fraction=float(np.mean(values > 0)),
            )
        )

    for learner, draws in draws_of.items():
        row(learner, "alpha", "population", _sigmoid(draws["mu_alpha"]))
        name = IMITATION.get(learner)
        if name is None or not demonstrated:
            continue
        population = _sigmoid(draws[f"mu_{name}"])  # [N, len(demonstrated)]
        for j, c in enumerate(demonstrated):
            row(learner, name, trials.conditions[c], population[:, j])
        if len(demonstrated) >= 2:
            first, second = (trials.conditions[c] for c in demonstrated[:2])
            row(learner, name, f"{first} - {second}", population[:, 0] - population[:, 1])
    return rows


# -- the run -----------------------------------------------------------------------------------


class HumanImitationResult(NamedTuple):
    config: HumanImitationConfig
    trials: object
    design: object
    fits: dict
    """``{learner: ParticipantsFit}``."""
    comparison: list
    participant_best: list
    parameters: list
    curves: list
    seconds: dict
    """``{learner: seconds of its fit}``, compiling included."""


#: the recovery refits' largest NUTS tree (127 leapfrog steps): a simulated population
#: with extreme participants can make a fit take trees of 1023 steps for minutes,
#: and a refit's posterior mean needs no more than this
RECOVERY_TREE_DEPTH = 7


def _fit(trials, learner, config, warmup, samples, seed, max_tree_depth=10):
    from inference.workflows.participants import fit_participants

    eta = config.eta if learner == "goal_inference" else 1.0
    return fit_participants(
        trials,
        learner,
        eta=eta,
        num_warmup=warmup,
        num_samples=samples,
        num_chains=config.num_chains,
        seed=seed,
        max_tree_depth=max_tree_depth,
        centred=config.centred,
    )


def _compare(fits: dict, trials):
    from inference.workflows.comparison import block_loo, comparison_rows, convergence

    loos = {name: block_loo(fit.idata, trials.block_valid) for name, fit in fits.items()}
    flags = {name: convergence(fit.idata, fit.population) for name, fit in fits.items()}
    units = loos[next(iter(loos))].units
    return loos, comparison_rows(loos, _unit_conditions(trials, units), flags=flags)


def run(config: HumanImitationConfig, progress=None) -> HumanImitationResult:
    """Fit every learner to the data, compare them, and replicate their learning curves."""
    trials, design = load(config)
    fits, seconds = {}, {}
    for k, learner in enumerate(config.learners):
        start = time.perf_counter()
        fits[learner] = _fit(
            trials, learner, config, config.num_warmup, config.num_samples, config.seed + k
        )
        seconds[learner] = time.perf_counter() - start
        if progress is not None:
            progress(f"fitted {learner} in {seconds[learner]:.0f} s")
    loos, comparison = _compare(fits, trials)
    draws_of = {name: posterior_draws(fit.idata) for name, fit in fits.items()}
    replicated = {}
    for k, (name, draws) in enumerate(draws_of.items()):
        total = len(draws["mu_alpha"])
        pick = (np.arange(config.num_replications) * total) // config.num_replications
        subset = {site: value[pick] for site, value in draws.items()}
        replicated[name] = np.asarray(
            simulate_from(subset, name, trials, design, config.seed + 100 + k, config.eta).actions
        )
    return HumanImitationResult(
        config,
        trials,
        design,
        fits,
        comparison,
        participant_best_rows(loos, trials),
        parameter_rows(draws_of, trials),
        curve_rows(trials, design, replicated),
        seconds,
    )


def write(result: HumanImitationResult, out) -> None:
    """Write the comparison, parameters, learning curves and posteriors to ``out``."""
    from experiments.plots import save_figure
    from inference.workflows.comparison import COMPARISON_COLUMNS

    out = Path(out)
    write_csv(out / "comparison.csv", result.comparison, COMPARISON_COLUMNS)
    shown = [
        "group",
        "model",
        "elpd_diff_nats",
        "dse_nats",
        "stacking_weight_fraction",
        "max_pareto_k",
        "converged",
    ]
    atomic_write_text(out / "comparison.md", markdown_table(result.comparison, shown) + "\n")
    write_csv(out / "participant_best.csv", result.participant_best, BEST_COLUMNS)
    write_csv(out / "parameters.csv", result.parameters, PARAMETER_COLUMNS)
    write_csv(out / "learning_curves.csv", result.curves, CURVE_COLUMNS)
    save_figure(curves_figure(result.curves), out / "learning_curves.png")
    for name, fit in result.fits.items():
        atomic_write_netcdf(out / f"posterior_{name}.nc", fit.idata)


# -- recovery ----------------------------------------------------------------------------------


class Recovery(NamedTuple):
    points: list
    summary: list
    confusion: list
    seconds: float


def recover(config: HumanImitationConfig, draws_of: dict, progress=None) -> Recovery:
    """Parameter recovery of goal inference and model recovery of every learner.

    Args:
        draws_of: ``{learner: posterior_draws(...)}`` of the fits to the data.
    """
    from inference.workflows.comparison import block_loo
    from models.participants import demonstrated_conditions

    start = time.perf_counter()
    trials, design = load(config)
    demonstrated = demonstrated_conditions(trials)
    rng = np.random.default_rng(config.seed + 7)
    points = []
    target = (
        "goal_inference"
        if "goal_inference" in draws_of
        else next((n for n in draws_of if n in IMITATION), config.learners[0])
    )
    for j in range(config.recovery_datasets):
        truth, data = _simulated_population(draws_of[target], target, trials, design, rng, config)
        fit = _refit(data, target, config, rng)
        true_values = participant_values(truth, target, demonstrated)
        found = participant_values(posterior_draws(fit.idata), target, demonstrated)
        for name in true_values:
            true, draws = true_values[name][0], found[name]  # [P, ...], [N, P, ...]
            low, high = np.percentile(draws, [2.5, 97.5], axis=0)
            mean = draws.mean(0)
            for index in np.ndindex(true.shape):
                condition = trials.conditions[demonstrated[index[1]]] if len(index) > 1 else "all"
                points.append(
                    dict(
                        dataset=j,
                        participant=trials.participants[index[0]],
                        parameter=name,
                        condition=condition,
                        true_value=float(true[index]),
                        recovered_mean=float(mean[index]),
                        ci_low=float(low[index]),
                        ci_high=float(high[index]),
                    )
                )
        if progress is not None:
            progress(f"parameter recovery: data set {j + 1} of {config.recovery_datasets}")
    summary = []
    for name in dict.fromkeys(p["parameter"] for p in points):
        mine = [p for p in points if p["parameter"] == name]
        true = np.asarray([p["true_value"] for p in mine])
        found = np.asarray([p["recovered_mean"] for p in mine])
        covered = [p["ci_low"] <= p["true_value"] <= p["ci_high"] for p in mine]
        summary.append(
            dict(
                parameter=f"{name} ({target})",
                correlation=float(np.corrcoef(true, found)[0, 1]),
                points=len(mine),
                datasets=config.recovery_datasets,
                coverage_95_fraction=float(np.mean(covered)),
            )
        )

    names = list(draws_of)
    counts = np.zeros((len(names), len(names)), int)
    for g, generating in enumerate(names):
        for j in range(config.model_recovery_datasets):
            _, data = _simulated_population(
                draws_of[generating], generating, trials, design, rng, config
            )
            elpd = []
            for name in names:
                fit = _refit(data, name, config, rng)
                elpd.append(block_loo(fit.idata, data.block_valid).elpd_i.sum())
            counts[g, int(np.argmax(elpd))] += 1
            if progress is not None:
                progress(f"model recovery: {generating}, data set {j + 1}")
    confusion = [
        dict(
            generating=generating,
            picked=picked,
            datasets=config.model_recovery_datasets,
            picked_fraction=float(counts[g, k] / max(1, config.model_recovery_datasets)),
        )
        for g, generating in enumerate(names)
        for k, picked in enumerate(names)
    ]
    return Recovery(
        points,
        summary,
        confusion if config.model_recovery_datasets else [],
        time.perf_counter() - start,
    )


def _simulated_population(draws: dict, learner: str, trials, design, rng, config):
    """``(truth, trials)``: new participants from a random posterior draw of ``learner``'s
    population, and their run on the design as :class:`~models.trials.Trials`."""
    from models.design import simulated_trials

    total = len(draws["mu_alpha"])
    truth = fresh_participants(draws, int(rng.integers(total)), int(rng.integers(2**31)))
    simulated = simulate_from(truth, learner, trials, design, int(rng.integers(2**31)), config.eta)
    return truth, simulated_trials(trials, _first(simulated))


def _refit(data, learner: str, config, rng):
    """A recovery refit of ``learner`` (the recovery sizes, trees of at most 127 steps)."""
    return _fit(
        data,
        learner,
        config,
        config.recovery_warmup,
        config.recovery_samples,
        int(rng.integers(2**31)),
        max_tree_depth=RECOVERY_TREE_DEPTH,
    )


def _first(simulated):
    """The one run of a simulation from a single draw (``[1, P, B, T]`` -> ``[P, B, T]``)."""
    import jax

    return jax.tree.map(lambda x: np.asarray(x)[0], simulated)


def recovery_figure(recovery: Recovery):
    """Scatter of true against recovered values per parameter, and the confusion matrix."""
    from experiments.plots import _pyplot

    plt = _pyplot()
    parameters = list(dict.fromkeys(p["parameter"] for p in recovery.points))
    panels = len(parameters) + (1 if recovery.confusion else 0)
    fig, axes = plt.subplots(1, panels, figsize=(4.0 * panels, 3.8), squeeze=False)
    for ax, (name, row) in zip(axes[0], zip(parameters, recovery.summary)):
        mine = [p for p in recovery.points if p["parameter"] == name]
        true = np.asarray([p["true_value"] for p in mine])
        found = np.asarray([p["recovered_mean"] for p in mine])
        ax.errorbar(
            true,
            found,
            yerr=[found - [p["ci_low"] for p in mine], [p["ci_high"] for p in mine] - found],
            fmt="o",
            ms=3,
            lw=0.6,
            alpha=0.7,
        )
        bounds = [min(true.min(), found.min()), max(true.max(), found.max())]
        ax.plot(bounds, bounds, color="0.5", lw=1)
        ax.set_xlabel(f"true {name}")
        ax.set_ylabel(f"recovered {name} (posterior mean, 95% interval)")
        ax.set_title(f"{row['parameter']}: r = {row['correlation']:.2f}", fontsize=9)
    if recovery.confusion:
        ax = axes[0, -1]
        names = list(dict.fromkeys(r["generating"] for r in recovery.confusion))
        matrix = np.asarray(
            [
                [r["picked_fraction"] for r in recovery.confusion if r["generating"] == g]
                for g in names
            ]
        )
        image = ax.imshow(matrix, vmin=0, vmax=1, cmap="Blues")
        for (i, k), value in np.ndenumerate(matrix):
            ax.text(k, i, f"{value:.2f}", ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=7)
        ax.set_yticks(range(len(names)), names, fontsize=7)
        ax.set_xlabel("picked by LOO")
        ax.set_ylabel("generating learner")
        fig.colorbar(image, ax=ax, label="fraction of data sets")
    fig.tight_layout()
    return fig


def write_recovery(recovery: Recovery, out) -> None:
    from experiments.plots import save_figure

    out = Path(out)
    write_csv(out / "recovery.csv", recovery.points, RECOVERY_COLUMNS)
    write_csv(out / "recovery_summary.csv", recovery.summary, RECOVERY_SUMMARY_COLUMNS)
    write_csv(out / "model_recovery.csv", recovery.confusion, MODEL_RECOVERY_COLUMNS)
    save_figure(recovery_figure(recovery), out / "recovery.png")


# -- the command's pieces, options and report section -----------------------------------------


def _config(command: Run) -> HumanImitationConfig:
    return config_from_sizes(HumanImitationConfig, command.sizes.get(NAME, QUICK), command.seed)


def _say(command: Run):
    if command.quiet:
        return None

    def say(message):
        from tqdm.auto import tqdm

        tqdm.write(f"{NAME}: {message}")

    return say


def _fits_piece(command: Run) -> dict:
    config = _config(command)
    result = run(config, progress=_say(command))
    write(result, command.out / NAME)
    from inference.workflows.comparison import best_model

    groups = list(dict.fromkeys(r["group"] for r in result.comparison))
    return {
        "best": {g: best_model(result.comparison, g) for g in groups},
        "seconds": {k: round(v, 1) for k, v in result.seconds.items()},
    }


def _recovery_piece(command: Run) -> dict:
    import arviz as az

    config = _config(command)
    out = command.out / NAME
    draws_of = {
        name: posterior_draws(az.from_netcdf(out / f"posterior_{name}.nc"))
        for name in config.learners
    }
    recovery = recover(config, draws_of, progress=_say(command))
    write_recovery(recovery, out)
    return {
        "correlation": {r["parameter"]: round(r["correlation"], 3) for r in recovery.summary},
        "seconds": round(recovery.seconds, 1),
    }


#: the sizes only the recovery piece uses
RECOVERY_SIZES = (
    "recovery_datasets",
    "model_recovery_datasets",
    "recovery_warmup",
    "recovery_samples",
)


def pieces(sizes: dict) -> list[Piece]:
    """The fits to the data, then the recovery studies (which read the fits' posteriors)."""
    settings = sizes.get(NAME, QUICK)
    learners = tuple(settings.get("learners", HumanImitationConfig.learners))
    fit_outputs = tuple(
        f"{NAME}/{f}"
        for f in (
            "comparison.csv",
            "comparison.md",
            "participant_best.csv",
            "parameters.csv",
            "learning_curves.csv",
            "learning_curves.png",
        )
    ) + tuple(f"{NAME}/posterior_{name}.nc" for name in learners)
    recovery_outputs = tuple(
        f"{NAME}/{f}"
        for f in ("recovery.csv", "recovery_summary.csv", "model_recovery.csv", "recovery.png")
    )
    # the fits do not depend on the recovery sizes: --resume with other recovery sizes
    # keeps them
    fit_settings = {k: v for k, v in settings.items() if k not in RECOVERY_SIZES}
    return [
        Piece(f"{NAME}/fits", fit_outputs, _fits_piece, fit_settings),
        Piece(
            f"{NAME}/recovery", recovery_outputs, _recovery_piece, settings, after=(f"{NAME}/fits",)
        ),
    ]


def add_arguments(parser) -> None:
    """The options of ``python -m experiments human-imitation``."""
    parser.add_argument(
        "--data",
        default=None,
        metavar="PATH",
        help="human-imitation: a CSV of trials (default: Najar et al. 2020, Exp. 1)",
    )
    parser.add_argument(
        "--columns",
        default=None,
        metavar="JSON",
        help="human-imitation: the column mapping, a JSON object of "
        "models.trials.Columns fields or a .json file holding one "
        "(default: Najar et al.'s)",
    )
    parser.add_argument(
        "--num-states",
        type=int,
        default=None,
        metavar="N",
        help="human-imitation: the task's states (default: read from the table)",
    )
    parser.add_argument(
        "--num-actions",
        type=int,
        default=None,
        metavar="A",
        help="human-imitation: the task's options (default 2)",
    )
    parser.add_argument(
        "--probabilities",
        nargs="+",
        default=None,
        metavar="COL",
        help="human-imitation: one column per action, its win probability (default p2 p1)",
    )


#: option -> config field
OPTIONS = {
    "data": "data",
    "columns": "columns",
    "num_states": "num_states",
    "num_actions": "num_actions",
    "probabilities": "probabilities",
}


def _read_mapping(text: str) -> dict:
    path = Path(text)
    source = path.read_text() if text.endswith(".json") and path.is_file() else text
    try:
        value = json.loads(source)
    except json.JSONDecodeError as error:
        raise ValueError(f"--columns must be a JSON object or a .json file: {error}") from None
    if not isinstance(value, dict):
        raise ValueError(f"--columns must be a JSON object, got {type(value).__name__}")
    _columns(value)
    return value


def command_sizes(defaults: dict, args) -> dict:
    """The sizes with the command's data options."""
    given = {}
    for option, key in OPTIONS.items():
        value = getattr(args, option, None)
        if value is None:
            continue
        if option == "columns":
            value = _read_mapping(value)
        elif option == "data":
            if not Path(value).is_file():
                raise ValueError(f"--data: no such file {value!r}")
            value = str(Path(value).resolve())
        given[key] = value
    return {**defaults, **given}


def check_command(args, names: list[str]) -> None:
    """Refuse the data options without the experiment."""
    given = [o for o in OPTIONS if getattr(args, o, None) is not None]
    if given and NAME not in names:
        flags = ", ".join("--" + o.replace("_", "-") for o in given)
        raise ValueError(f"{flags} applies to {NAME} only; name it: {NAME}")


def _fmt(value, digits=3) -> str:
    return "n/a" if value is None else f"{value:.{digits}g}"


def section(out: Path, manifest: dict) -> list[str]:
    """The human-imitation section of ``report.md``: the comparison beside the published one."""
    from experiments.section import done, not_run, run_line

    lines = ["## Imitation in human participants (beyond the paper)", ""]
    if not done(manifest, out, f"{NAME}/fits"):
        return lines + [not_run(NAME), ""]
    folder = out / NAME
    comparison = read_csv(folder / "comparison.csv")
    best = read_csv(folder / "participant_best.csv")
    parameters = read_csv(folder / "parameters.csv")
    groups = [g for g in dict.fromkeys(r["group"] for r in comparison) if g != "all"]
    models = list(dict.fromkeys(r["model"] for r in comparison))
    table = []
    for group in groups:
        for model in models:
            row = next(r for r in comparison if r["group"] == group and r["model"] == model)
            share = next((b for b in best if b["condition"] == group and b["model"] == model), None)
            published = PUBLISHED.get(group, {}).get(model)
            table.append(
                {
                    "condition": group,
                    "model": model,
                    "elpd_diff_nats": row["elpd_diff_nats"],
                    "dse_nats": row["dse_nats"],
                    "stacking_weight_fraction": row["stacking_weight_fraction"],
                    "participants_best_fraction": None
                    if share is None
                    else share["participants_best_fraction"],
                    "published_frequency_fraction": published,
                    "converged": row["converged"],
                }
            )
    verdicts = []
    for group in groups:
        if group not in PUBLISHED:
            continue
        ours = next(r["model"] for r in comparison if r["group"] == group and r["rank"] == 0)
        theirs = max(
            (m for m, v in PUBLISHED[group].items() if v is not None),
            key=lambda m: PUBLISHED[group][m],
        )
        goal = next(
            (r for r in comparison if r["group"] == group and r["model"] == "goal_inference"), None
        )
        said = f"{group}: LOO's best is {ours} (published: {theirs})"
        if goal is not None:
            said += (
                f"; goal inference {goal['elpd_diff_nats']:.1f} ± {goal['dse_nats']:.1f} nats "
                f"from the best, stacking weight {goal['stacking_weight_fraction']:.2f}"
            )
        verdicts.append(said)
    unconverged = sorted({r["model"] for r in comparison if not r["converged"]})
    contrast = [r for r in parameters if " - " in str(r["contrast"])]
    lines += [
        "**Shows:** four trial-by-trial learners (private Rescorla-Wagner, decision biasing, "
        "value shaping, and the paper's combiner with a Bayesian goal inferred from the "
        "demonstrator's choices) fitted hierarchically to every participant's choices, compared "
        "by PSIS-LOO with one participant's block left out, per condition.",
        "",
        "**Published** (Najar et al. 2020, Fig. 3a, AIC-based model frequencies): value shaping "
        "best with the skilled demonstrator (0.90; decision biasing 0.10, model-based imitation "
        "0.001), private learning with the unskilled one (0.999).",
        "",
        "**Here:** "
        + "; ".join(verdicts)
        + "."
        + (
            f" Not converged (R-hat, ESS or divergences): {', '.join(unconverged)}."
            if unconverged
            else ""
        ),
        "",
        markdown_table(table, list(table[0])) if table else "",
        "",
    ]
    if contrast:
        lines += [
            "Imitation parameters, population value per condition (posterior mean, 95% interval):",
            "",
            markdown_table(
                parameters,
                [
                    "learner",
                    "parameter",
                    "contrast",
                    "mean_fraction",
                    "ci_low_fraction",
                    "ci_high_fraction",
                ],
            ),
            "",
        ]
    lines += ["![learning curves](human-imitation/learning_curves.png)", ""]
    if done(manifest, out, f"{NAME}/recovery"):
        summary = read_csv(folder / "recovery_summary.csv")
        lines += [
            "Recovery (data simulated from the fitted population and refitted):",
            "",
            markdown_table(summary, RECOVERY_SUMMARY_COLUMNS),
            "",
            "![recovery](human-imitation/recovery.png)",
            "",
        ]
    names = [f"{NAME}/fits"] + ([f"{NAME}/recovery"] if f"{NAME}/recovery" in manifest else [])
    return lines + [
        "Data: [comparison.csv](human-imitation/comparison.csv), "
        "[parameters.csv](human-imitation/parameters.csv), "
        "[learning_curves.csv](human-imitation/learning_curves.csv). " + run_line(manifest, *names),
        "",
    ]


FULL = {
    "num_warmup": 1000,
    "num_samples": 1000,
    "num_replications": 200,
    "recovery_datasets": 2,
    "model_recovery_datasets": 1,
    "recovery_warmup": 200,
    "recovery_samples": 200,
}
QUICK = {
    "num_warmup": 60,
    "num_samples": 60,
    "num_replications": 30,
    "recovery_datasets": 1,
    "model_recovery_datasets": 0,
    "recovery_warmup": 100,
    "recovery_samples": 100,
    "max_participants": 8,
}

EXPERIMENT = Experiment(
    name=NAME,
    summary="four social learners fitted to a human imitation experiment, compared by LOO",
    config=HumanImitationConfig,
    full=FULL,
    quick=QUICK,
    pieces=pieces,
    run=run,
    write=write,
    section=section,
    add_arguments=add_arguments,
    options=command_sizes,
    check=check_command,
)
"""The human-imitation entry in :mod:`experiments.registry`."""
