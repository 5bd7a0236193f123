"""How much a reward posterior depends on the prior and on the confidence ``eta``.

Run as ``python -m experiments sensitivity [--out DIR] [--seed S] [--quick]``; in
Python, ``write(run(SensitivityConfig(...)), out_dir)``.

One demonstration per world, several models of it:

* ``gridworld``: a 4 x 4 gridworld (slip 0.1, ``gamma = 0.9``), the goal in the
  top-right cell; 40 pairs from a Boltzmann demonstrator with ``eta = 5`` starting in the
  bottom-left cell (seeded by the master seed).
* ``light-box``: the restricted teacher's world (hands occupied) and its demonstration
  ``(off, head)`` shown three times (:mod:`models.worlds.light_box`).

The models (:func:`model_specs`): four priors at the fixed ``eta = 5`` -- the paper's
uniform box on ``[-1, 1]``, ``Normal(0, 0.5)``, ``Laplace(0, 0.5)`` and the goal prior
(``goal_prior(S, concentration=0.5)``: non-negative rewards summing to 1, most of it
on few states) -- and, with the uniform box, ``eta = 1``, ``eta = 20`` and ``eta``
latent with a ``Gamma(2, 0.4)`` hyperprior (mean 5). Every model is fitted to the same
demonstration, as PSIS-LOO needs to compare them.

For each world:

* power-scaling sensitivity (:func:`sensitivity_rows`, ``arviz_stats.psense``) of every
  reward component (and ``eta``) to the prior and to the likelihood: the derivative of
  the cumulative Jensen-Shannon distance between the posterior and the posterior with
  the prior (or likelihood) raised to a power ``alpha`` near 1, by importance
  weighting the draws (Kallioinen et al. 2024);
* PSIS-LOO comparison (:func:`loo_rows`, ``arviz_stats.compare``) of the priors and of
  the ``eta`` models, with every model's Pareto-k diagnostics;
* on the gridworld, a posterior predictive check (replicated demonstrations,
  :meth:`~inference.results.posterior.Posterior.with_posterior_predictive`) and a LOO-PIT plot.

Outputs (``DIR/sensitivity/``), for ``WORLD`` in ``gridworld``, ``light-box``:
``WORLD_psense.csv`` / ``.md`` (one row per model and component), ``WORLD_loo.csv`` /
``.md`` (one row per model and comparison), ``WORLD_psense.png``; and
``gridworld_ppc.png``, ``gridworld_loo_pit.png``.
"""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from experiments.entry import Experiment
from experiments.files import markdown_table, read_csv, write_csv
from experiments.piece import Piece, Run
from experiments.settings import SamplerSettings, config_from_sizes
from models.checks import check_count

__all__ = [
    "WORLDS",
    "PSENSE_COLUMNS",
    "LOO_COLUMNS",
    "SensitivityConfig",
    "SensitivityResult",
    "world_problem",
    "model_specs",
    "fit_models",
    "precise_log_likelihood",
    "checked_tree",
    "sensitivity_rows",
    "pareto_k_summary",
    "loo_rows",
    "psense_figure",
    "ppc_figure",
    "loo_pit_figure",
    "psense_overview",
    "run",
    "outputs",
    "write",
    "EXPERIMENT",
]

WORLDS = ("gridworld", "light-box")
#: sensitivity above this flags a component (Kallioinen et al.'s and ArviZ's threshold)
THRESHOLD = 0.05
PSENSE_COLUMNS = (
    "world",
    "model",
    "variable",
    "component",
    "prior_sensitivity_cjs",
    "likelihood_sensitivity_cjs",
    "diagnosis",
)
LOO_COLUMNS = (
    "world",
    "comparison",
    "model",
    "rank",
    "elpd_loo_nats",
    "se_nats",
    "elpd_diff_nats",
    "dse_nats",
    "p_loo",
    "weight_fraction",
    "max_pareto_k",
    "pareto_k_threshold",
    "bad_pareto_k_fraction",
    "max_rhat",
    "min_ess_bulk",
    "divergences",
    "convergence",
)
#: the model whose posterior predictive and LOO-PIT the gridworld's figures show
CHECKED_MODEL = "uniform"
#: the model whose power-scaled posteriors the figures show (a flat prior shows nothing)
PSENSE_MODEL = "normal"


@dataclass(frozen=True)
class SensitivityConfig(SamplerSettings):
    """Every setting of the experiment (the defaults are the full size).

    Attributes:
        worlds: which of :data:`WORLDS` to run.
        num_warmup, num_samples, num_chains: NUTS sizes of every fit.
        grid_size: ``N`` of the ``N x N`` gridworld.
        num_pairs: pairs of the gridworld demonstration.
        demonstrator_eta: the gridworld demonstrator's rationality.
        eta: the fixed ``eta`` of the prior comparison (and the uniform box's model).
        other_etas: the further fixed ``eta`` of the ``eta`` comparison.
        eta_prior_concentration, eta_prior_rate: the latent ``eta``'s ``Gamma`` hyperprior.
        prior_scale: the scale of the Normal and Laplace priors.
        goal_concentration: the goal prior's Dirichlet concentration (below 1 the
            posterior splits into one mode per goal, between which NUTS rarely moves).
        seed: master seed (the gridworld demonstration and every fit derive from it).
    """

    worlds: tuple[str, ...] = WORLDS
    grid_size: int = 4
    num_pairs: int = 40
    demonstrator_eta: float = 5.0
    eta: float = 5.0
    other_etas: tuple[float, ...] = (1.0, 20.0)
    eta_prior_concentration: float = 2.0
    eta_prior_rate: float = 0.4
    prior_scale: float = 0.5
    goal_concentration: float = 0.5

    def __post_init__(self):
        super().__post_init__()
        unknown = [w for w in self.worlds if w not in WORLDS]
        if unknown or not self.worlds:
            raise ValueError(f"worlds must be some of {WORLDS}, got {self.worlds!r}")
        check_count("num_pairs", self.num_pairs)
        check_count("grid_size", self.grid_size, minimum=2)
        positive = {
            "demonstrator_eta": self.demonstrator_eta,
            "eta": self.eta,
            "eta_prior_concentration": self.eta_prior_concentration,
            "eta_prior_rate": self.eta_prior_rate,
            "prior_scale": self.prior_scale,
            "goal_concentration": self.goal_concentration,
        }
        positive.update({f"other_etas[{i}]": v for i, v in enumerate(self.other_etas)})
        for name, value in positive.items():
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number, got {value!r}")


class SensitivityResult(NamedTuple):
    """What :func:`run` returns, per world."""

    posteriors: dict
    """``{world: {model: Posterior}}``; the gridworld's checked model carries replicates."""
    psense: dict
    """``{world: rows}`` of :data:`PSENSE_COLUMNS`."""
    loo: dict
    """``{world: rows}`` of :data:`LOO_COLUMNS`."""


def _seeds(seed: int, count: int) -> list[int]:
    from experiments.light_box import derive_seeds

    return derive_seeds(seed, count)


def world_problem(world: str, config: SensitivityConfig, seed: int):
    """``(mdp, demonstration, kernel)`` of one world (the gridworld's pairs from ``seed``)."""
    import jax

    from inference import NUTS

    if world == "gridworld":
        from models.planning import value_iteration
        from models.worlds.gridworld import goal_reward, gridworld, sample_demonstration

        n = config.grid_size
        mdp = gridworld(n, discount=0.9, sparse=True)
        q_values = value_iteration(mdp, goal_reward(n * n, n - 1)).q_values
        demo = sample_demonstration(
            jax.random.key(seed),
            mdp,
            q_values,
            config.demonstrator_eta,
            start=(n - 1) * n,
            num_pairs=config.num_pairs,
            episode_length=2 * n,
        )
        return mdp, demo, NUTS()
    if world == "light-box":
        from models.worlds import light_box

        mdp = light_box.teacher_world("restricted")
        # the hard-max backup makes the restricted teacher's density kinked: a small step
        # size avoids divergences there (experiments.light_box does the same)
        return mdp, light_box.demonstration(mdp, 3), NUTS(target_accept_prob=0.95)
    raise ValueError(f"world must be one of {WORLDS}, got {world!r}")


def model_specs(config: SensitivityConfig, num_states: int) -> dict:
    """``{model: {"prior", "eta" | "eta_prior", "comparisons"}}`` of the experiment.

    ``comparisons`` names the LOO comparisons a model is in: ``prior`` (the four priors
    at the fixed ``config.eta``) and ``eta`` (the uniform box at every ``eta``).
    """
    import numpyro.distributions as dist

    from models.priors import goal_prior, laplace, normal, uniform_box

    eta = float(config.eta)
    specs = {
        "uniform": {"prior": uniform_box(-1.0, 1.0), "eta": eta, "comparisons": ("prior", "eta")},
        "normal": {"prior": normal(0.0, config.prior_scale), "eta": eta, "comparisons": ("prior",)},
        "laplace": {
            "prior": laplace(0.0, config.prior_scale),
            "eta": eta,
            "comparisons": ("prior",),
        },
        "goal": {
            "prior": goal_prior(num_states, scale=1.0, concentration=config.goal_concentration),
            "eta": eta,
            "comparisons": ("prior",),
        },
    }
    for other in config.other_etas:
        specs[f"uniform eta={other:g}"] = {
            "prior": uniform_box(-1.0, 1.0),
            "eta": float(other),
            "comparisons": ("eta",),
        }
    specs["uniform eta latent"] = {
        "prior": uniform_box(-1.0, 1.0),
        "eta_prior": dist.Gamma(config.eta_prior_concentration, config.eta_prior_rate),
        "comparisons": ("eta",),
    }
    return specs


def fit_models(mdp, demonstration, specs: dict, *, kernel, seeds, **sizes) -> dict:
    """``{model: Posterior}``: every model of ``specs`` fitted to the same demonstration.

    Args:
        mdp, demonstration: the world and the pairs.
        specs: ``{model: {"prior", "eta" | "eta_prior", ...}}`` (:func:`model_specs`).
        kernel: the MCMC kernel of every fit.
        seeds: one seed per model.
        sizes: ``num_warmup``, ``num_samples``, ``num_chains`` of :func:`inference.fit`.
    """
    from inference import fit

    seeds = list(seeds)
    if len(seeds) != len(specs):
        raise ValueError(f"need one seed per model: {len(specs)} models, {len(seeds)} seeds")
    return {
        name: fit(
            mdp,
            demonstration,
            spec["prior"],
            eta=spec.get("eta"),
            eta_prior=spec.get("eta_prior"),
            kernel=kernel,
            seed=seed,
            **sizes,
        )
        for (name, spec), seed in zip(specs.items(), seeds)
    }


@contextlib.contextmanager
def _quiet_arviz():
    # arviz_stats 1.3 reads DataTree.ds, which xarray has deprecated; not ours to fix
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "DataTree.ds is deprecated", FutureWarning)
        yield


def _diagnosis(prior: float, likelihood: float, threshold: float = THRESHOLD) -> str:
    # ArviZ's psense_summary wording
    if prior >= threshold and likelihood >= threshold:
        return "potential prior-data conflict"
    if prior > threshold > likelihood:
        return "potential strong prior / weak likelihood"
    return "ok"


def _components(dataset, variable: str) -> list[tuple[str, float]]:
    """``(label, value)`` of every component of ``variable``, of any rank: the labels of a
    ``[S, A]`` reward are ``"x,a"`` (their coordinates, joined), of a scalar ``""``."""
    values = dataset[variable]
    labels = [values[dim].values for dim in values.dims]
    array = np.asarray(values.values)
    return [
        (",".join(str(axis[i]) for axis, i in zip(labels, index)), float(array[index]))
        for index in np.ndindex(array.shape)
    ]


def precise_log_likelihood(posterior) -> np.ndarray:
    """``[chains, draws, n]`` ``log softmax(eta Q_r(x_i, .))[a_i]`` in double precision.

    A fit in single precision rounds the log-likelihood of a nearly certain action to
    exactly ``0`` (``log(1 + e^-d)`` with ``e^-d`` below the float32 epsilon), so many
    draws tie, and Pareto smoothing, which fits the largest weights' tail, fails on a
    tail of equal values. Here ``log p_a = (l_a - m) - log1p(sum_{b != argmax} e^(l_b - m))``
    with ``l = eta Q`` and ``m = max_b l_b``, from each draw's action values.
    """
    q_values = np.asarray(posterior.q_value_samples(), dtype=float)  # [draws, S, A]
    eta = np.asarray(posterior.eta_samples(), dtype=float)
    demo = posterior.demonstration
    states, actions = np.asarray(demo.states), np.asarray(demo.actions)
    logits = eta[:, None, None] * q_values[:, states, :]  # [draws, n, A]
    best = np.argmax(logits, axis=-1)
    top = np.take_along_axis(logits, best[..., None], axis=-1)[..., 0]
    others = np.exp(logits - top[..., None])
    np.put_along_axis(others, best[..., None], 0.0, axis=-1)
    chosen = np.take_along_axis(logits, actions[None, :, None], axis=-1)[..., 0]
    pointwise = (chosen - top) - np.log1p(others.sum(-1))
    shape = np.shape(posterior.samples[posterior.problem.param_site])[:2]
    return pointwise.reshape(shape + (len(demo),))


def checked_tree(posterior):
    """``posterior.idata`` with its ``log_likelihood`` from :func:`precise_log_likelihood`."""
    import arviz as az

    tree = posterior.idata.copy()
    pointwise = precise_log_likelihood(posterior)
    group = az.from_dict(
        {"log_likelihood": {"actions": pointwise}},
        coords={"pair": np.arange(pointwise.shape[-1])},
        dims={"actions": ["pair"]},
    )["log_likelihood"]
    tree["log_likelihood"] = group
    return tree


def sensitivity_rows(posterior, model: str = "", world: str = "") -> list[dict]:
    """Power-scaling prior and likelihood sensitivity of every component.

    ``arviz_stats.psense`` on the posterior's ``idata`` (its ``log_prior`` group and
    the log-likelihood of :func:`checked_tree`) for the reward parameters and, when
    latent, ``eta``. A log prior that is the same for every draw (the uniform box with a
    fixed ``eta``) is left unscaled: raising a flat density to a power changes nothing, so its prior
    sensitivity is zero (its bounds, which power-scaling cannot see, are what matters).

    Returns:
        one dict per component, with the keys of :data:`PSENSE_COLUMNS`.
    """
    from arviz_stats import psense

    tree = checked_tree(posterior)
    names = [posterior.problem.param_site] + (["eta"] if posterior.problem.latent_eta else [])
    log_prior = sum(np.asarray(tree["log_prior"][k].values) for k in tree["log_prior"].data_vars)
    flat_prior = bool(np.ptp(log_prior) == 0)
    with _quiet_arviz():
        likelihood = psense(tree, var_names=names, group="likelihood")
        prior = None if flat_prior else psense(tree, var_names=names, group="prior")
    rows = []
    for name in names:
        for i, (label, lik) in enumerate(_components(likelihood, name)):
            pri = 0.0 if prior is None else _components(prior, name)[i][1]
            rows.append(
                {
                    "world": world,
                    "model": model,
                    "variable": name,
                    "component": label,
                    "prior_sensitivity_cjs": pri,
                    "likelihood_sensitivity_cjs": lik,
                    "diagnosis": _diagnosis(pri, lik),
                }
            )
    return rows


def pareto_k_summary(loo_result) -> dict:
    """``max_pareto_k``, ``pareto_k_threshold`` and ``bad_pareto_k_fraction`` of a PSIS-LOO.

    The threshold is ArviZ's ``good_k``, ``min(1 - 1 / log10(draws), 0.7)``: above it a
    pair's importance weights are unreliable, and so is its elpd term.
    """
    k = np.asarray(loo_result.pareto_k).ravel()
    threshold = float(loo_result.good_k)
    return {
        "max_pareto_k": float(np.max(k)),
        "pareto_k_threshold": threshold,
        "bad_pareto_k_fraction": float(np.mean(k > threshold)),
    }


def loo_rows(posteriors: dict, comparison: str = "", world: str = "") -> list[dict]:
    """PSIS-LOO of every model and their comparison (``arviz_stats.compare``, stacking).

    On :func:`checked_tree` (the log-likelihood in double precision).

    The models must have been fitted to the same demonstration: elpd compares how well
    each predicts a held-out pair of the same data.

    Returns:
        one dict per model, best first, with the keys of :data:`LOO_COLUMNS`.
    """
    from arviz_stats import compare, loo

    pairs = {len(p.demonstration) for p in posteriors.values()}
    if (
        len(pairs) != 1
        or len({tuple(np.asarray(p.demonstration.actions)) for p in posteriors.values()}) != 1
    ):
        raise ValueError("loo_rows compares models of one demonstration; these differ")
    trees = {name: checked_tree(p) for name, p in posteriors.items()}
    with _quiet_arviz(), warnings.catch_warnings():
        # a pair with a high Pareto k is reported in the table rather than warned about
        warnings.filterwarnings("ignore", "Estimated shape parameter of Pareto")
        table = compare(trees, round_to="none")
        results = {name: loo(tree, pointwise=True) for name, tree in trees.items()}
    rows = []
    for name, line in table.iterrows():
        d = posteriors[name].diagnostics(warn=False)
        rows.append(
            {
                "world": world,
                "comparison": comparison,
                "model": name,
                "rank": int(line["rank"]),
                "elpd_loo_nats": float(line["elpd"]),
                "se_nats": float(line["se"]),
                "elpd_diff_nats": float(line["elpd_diff"]),
                "dse_nats": float(line["dse"]),
                "p_loo": float(line["p"]),
                "weight_fraction": float(line["weight"]),
                **pareto_k_summary(results[name]),
                "max_rhat": float(d.max_rhat),
                "min_ess_bulk": float(d.min_ess_bulk),
                "divergences": int(d.num_divergences),
                # an unconverged fit's elpd is not comparable: the table says so itself
                "convergence": "; ".join(d.problems) or "ok",
            }
        )
    return rows


# -- figures ----------------------------------------------------------------------------------


def _figure(plot_collection, title: str):
    figure = plot_collection.get_viz("figure")
    figure.suptitle(title, y=1.05)
    return figure


def psense_figure(posterior, title: str = "", max_components: int = 4):
    """``arviz_plots.plot_psense_dist``: reward components' posteriors with the prior
    (left) and the likelihood (right) raised to the powers 0.8 and 1.25.

    Shows the ``max_components`` components most sensitive to the prior (all when there
    are no more).
    """
    import arviz_plots as azp
    import xarray as xr

    tree = checked_tree(posterior)
    reward = tree["posterior"][posterior.problem.param_site]
    # one variable per component: arviz_plots 1.3 fails on a posterior of one variable
    # (its resampling returns a DataArray there, not a Dataset)
    dim = [d for d in reward.dims if d not in ("chain", "draw")]
    if dim:
        rows = [r for r in sensitivity_rows(posterior) if r["variable"] == reward.name]
        labels = reward[dim[0]].values
        order = np.argsort([-r["prior_sensitivity_cjs"] for r in rows], kind="stable")
        chosen = sorted(order[:max_components])
        components = {
            f"{reward.name}[{labels[i]}]": reward.sel({dim[0]: labels[i]}, drop=True)
            for i in chosen
        }
    else:
        components = {reward.name: reward}
    tree["posterior"] = xr.DataTree(xr.Dataset(components))
    with _quiet_arviz():
        pc = azp.plot_psense_dist(
            tree,
            backend="matplotlib",
            figure_kwargs={"figsize": (9.0, 1.0 + 2.6 * len(components))},
        )
    figure = _figure(pc, title or "Power-scaled posteriors of the reward")
    for ax in figure.axes:
        ax.set_xlabel("reward")
    return figure


def ppc_figure(posterior, title: str = ""):
    """``arviz_plots.plot_ppc_rootogram`` of the replicated actions: how often each
    action is shown in a replicated demonstration (mean, interval) against the observed
    demonstration. Needs
    :meth:`~inference.results.posterior.Posterior.with_posterior_predictive`."""
    import arviz_plots as azp

    tree = posterior.idata
    if "posterior_predictive" not in tree.children:
        raise ValueError("ppc_figure needs replicates: use posterior.with_posterior_predictive()")
    with _quiet_arviz():
        pc = azp.plot_ppc_rootogram(tree, backend="matplotlib")
    figure = _figure(pc, title or "Posterior predictive check of the demonstrated actions")
    labels = posterior.problem.mdp.action_labels or range(posterior.problem.mdp.num_actions)
    for ax in figure.axes:
        ax.set_xticks(np.arange(len(labels)), [str(label) for label in labels])
        ax.set_xlabel("action")
        ax.set_ylabel("pairs showing the action (square-root scale)")
    return figure


def loo_pit_figure(posterior, title: str = ""):
    """``arviz_plots.plot_loo_pit``: the ECDF of the LOO-PIT values minus the uniform one.

    Actions are discrete, so the PIT of an observed action is drawn uniformly between
    the leave-one-out predictive probabilities of the actions below it and up to it (the
    randomised PIT, uniform under the model whatever the actions' order); method
    ``prit_c`` keeps those values as they are (``pot_c``, the default, would refine their
    tails with a Pareto fit meant for continuous data).
    """
    import arviz_plots as azp

    tree = posterior.idata
    if "posterior_predictive" not in tree.children:
        raise ValueError(
            "loo_pit_figure needs replicates: use posterior.with_posterior_predictive()"
        )
    with _quiet_arviz(), warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Estimated shape parameter of Pareto")
        pc = azp.plot_loo_pit(tree, method="prit_c", backend="matplotlib")
    figure = _figure(pc, title or "LOO-PIT of the demonstrated actions")
    for ax in figure.axes:
        ax.set_xlabel("LOO-PIT value (randomised for discrete actions)")
        ax.set_ylabel("ECDF minus uniform CDF")
    return figure


# -- the experiment ---------------------------------------------------------------------------


def run(config: SensitivityConfig) -> SensitivityResult:
    """Fit every model of every world of ``config``; tabulate sensitivity and LOO."""
    sizes = {k: getattr(config, k) for k in ("num_warmup", "num_samples", "num_chains")}
    posteriors, psense_tables, loo_tables = {}, {}, {}
    # one seed per world, from which its demonstration and its fits derive
    for world in config.worlds:
        world_seed = _seeds(config.seed, len(WORLDS))[WORLDS.index(world)]
        mdp, demo, kernel = world_problem(world, config, _seeds(world_seed, 1)[0])
        specs = model_specs(config, mdp.num_states)
        # the demonstration's seed first, then one per fit, then the replicates'
        seeds = _seeds(world_seed, 2 + len(specs))
        fitted = fit_models(mdp, demo, specs, kernel=kernel, seeds=seeds[1:-1], **sizes)
        if world == "gridworld":
            checked = fitted[CHECKED_MODEL].with_posterior_predictive(seeds[-1])
            fitted[CHECKED_MODEL] = checked
        posteriors[world] = fitted
        psense_tables[world] = [
            row for name, p in fitted.items() for row in sensitivity_rows(p, name, world)
        ]
        loo_tables[world] = [
            row
            for comparison in ("prior", "eta")
            for row in loo_rows(
                {n: p for n, p in fitted.items() if comparison in specs[n]["comparisons"]},
                comparison,
                world,
            )
        ]
    return SensitivityResult(posteriors, psense_tables, loo_tables)


def psense_overview(rows: list[dict]) -> list[dict]:
    """One row per (world, model): the largest sensitivities and the flagged components."""
    out = {}
    for row in rows:
        key = (row["world"], row["model"])
        o = out.setdefault(
            key,
            {
                "world": row["world"],
                "model": row["model"],
                "components": 0,
                "max_prior_sensitivity_cjs": 0.0,
                "max_likelihood_sensitivity_cjs": 0.0,
                "prior_data_conflicts": 0,
                "strong_prior_weak_likelihood": 0,
            },
        )
        o["components"] += 1
        o["max_prior_sensitivity_cjs"] = max(
            o["max_prior_sensitivity_cjs"], row["prior_sensitivity_cjs"]
        )
        o["max_likelihood_sensitivity_cjs"] = max(
            o["max_likelihood_sensitivity_cjs"], row["likelihood_sensitivity_cjs"]
        )
        o["prior_data_conflicts"] += row["diagnosis"] == "potential prior-data conflict"
        o["strong_prior_weak_likelihood"] += (
            row["diagnosis"] == "potential strong prior / weak likelihood"
        )
    return list(out.values())


def outputs(world: str) -> tuple[str, ...]:
    """The files :func:`write` writes for ``world``, relative to its folder."""
    if world not in WORLDS:
        raise ValueError(f"world must be one of {WORLDS}, got {world!r}")
    names = [f"{world}_{part}" for part in ("psense.csv", "psense.md", "loo.csv", "loo.md")]
    names.append(f"{world}_psense.png")
    if world == "gridworld":
        names += ["gridworld_ppc.png", "gridworld_loo_pit.png"]
    return tuple(names)


def write(result: SensitivityResult, out_dir) -> list[Path]:
    """Write each world's tables (CSV, markdown) and figures into ``out_dir``, atomically."""
    from experiments import plots
    from experiments.files import atomic_write_text

    out_dir = Path(out_dir)
    paths = []
    for world, fitted in result.posteriors.items():
        psense_rows, loo = result.psense[world], result.loo[world]
        paths.append(write_csv(out_dir / f"{world}_psense.csv", psense_rows, PSENSE_COLUMNS))
        paths.append(
            atomic_write_text(
                out_dir / f"{world}_psense.md",
                markdown_table(psense_rows, list(PSENSE_COLUMNS)) + "\n",
            )
        )
        paths.append(write_csv(out_dir / f"{world}_loo.csv", loo, LOO_COLUMNS))
        paths.append(
            atomic_write_text(
                out_dir / f"{world}_loo.md", markdown_table(loo, list(LOO_COLUMNS)) + "\n"
            )
        )
        title = f"{world}: power-scaled posteriors of the reward ({PSENSE_MODEL} prior)"
        paths.append(
            plots.save_figure(
                psense_figure(fitted[PSENSE_MODEL], title), out_dir / f"{world}_psense.png"
            )
        )
        if world == "gridworld":
            checked = fitted[CHECKED_MODEL]
            paths.append(
                plots.save_figure(
                    ppc_figure(checked, f"gridworld, {CHECKED_MODEL} prior: replicated actions"),
                    out_dir / "gridworld_ppc.png",
                )
            )
            paths.append(
                plots.save_figure(
                    loo_pit_figure(checked, f"gridworld, {CHECKED_MODEL} prior: LOO-PIT"),
                    out_dir / "gridworld_loo_pit.png",
                )
            )
    return paths


# -- the command's pieces and report section ----------------------------------------------------


def _world_piece(world: str):
    def compute(command: Run) -> dict:
        sizes = command.sizes["sensitivity"]
        config = config_from_sizes(SensitivityConfig, sizes, command.seed, worlds=(world,))
        result = run(config)
        write(result, command.out / "sensitivity")
        best = {r["comparison"]: r["model"] for r in result.loo[world] if r["rank"] == 0}
        return {f"best_{comparison}": model for comparison, model in best.items()}

    return compute


def pieces(sizes: dict) -> list[Piece]:
    """One piece per world."""
    return [
        Piece(
            f"sensitivity/{world}",
            tuple(f"sensitivity/{name}" for name in outputs(world)),
            _world_piece(world),
            sizes["sensitivity"],
        )
        for world in WORLDS
    ]


def _best(rows: list[dict], comparison: str) -> str:
    ranked = sorted((r for r in rows if r["comparison"] == comparison), key=lambda r: r["rank"])
    if len(ranked) < 2:
        return "n/a"
    first, second = ranked[0], ranked[1]
    return (
        f"{first['model']} (elpd {first['elpd_loo_nats']:.1f} nats; next {second['model']}, "
        f"{second['elpd_diff_nats']:.2f} ± {second['dse_nats']:.2f})"
    )


SECTION_LOO_COLUMNS = [
    "comparison", "model", "rank", "elpd_loo_nats", "se_nats", "elpd_diff_nats",
    "dse_nats", "p_loo", "weight_fraction", "max_pareto_k", "bad_pareto_k_fraction",
    "max_rhat", "divergences", "convergence",
]  # fmt: skip
"""The columns of the report's PSIS-LOO tables."""

INTRODUCTION = [
    "One demonstration per world (a 4 x 4 gridworld, 40 pairs from a demonstrator with "
    "eta = 5; the light box's restricted teacher, (off, head) three times), fitted by "
    "NUTS under four priors at eta = 5 (uniform box [-1, 1], Normal(0, 0.5), "
    "Laplace(0, 0.5), the goal prior on the simplex) and, with the uniform box, at "
    "eta = 1, 20 and eta latent (Gamma(2, 0.4)). Every model sees the same pairs, so "
    "their PSIS-LOO elpd compare.",
    "",
    "**Sensitivity** (power-scaling, `arviz_stats.psense`): per model, the largest "
    "prior and likelihood sensitivity over the reward components (and eta), and how "
    "many components are flagged (above 0.05: prior-data conflict when both are, "
    "strong prior / weak likelihood when only the prior is). The uniform box with a fixed "
    "eta is flat, so its prior sensitivity is 0: power-scaling cannot see a box's "
    "bounds.",
    "",
]

GRIDWORLD_CHECKS = [
    "![gridworld: posterior predictive check](sensitivity/gridworld_ppc.png)",
    "",
    "**Shows:** how many of the 40 pairs show each action, in the demonstration "
    "(observed) and in replicated demonstrations at the same states (one per "
    "posterior draw of the uniform-prior, eta = 5 model: mean and interval).",
    "",
    "![gridworld: LOO-PIT](sensitivity/gridworld_loo_pit.png)",
    "",
    "**Shows:** the ECDF of the LOO-PIT values of the 40 demonstrated actions minus "
    "the uniform CDF (same model), randomised within each action's step as the "
    "actions are discrete, and the p-value of ArviZ's uniformity test (`prit_c`; "
    "points that make it fail are marked): p above 0.01 says the leave-one-out "
    "predictions are calibrated for these pairs. The PIT orders the actions by "
    "index, which changes the curve's shape, not its uniformity under the model.",
    "",
]


def _psense_lines(world: str) -> list[str]:
    return [
        f"![{world}: power-scaled posteriors](sensitivity/{world}_psense.png)",
        "",
        f"**Shows ({world}):** the posterior of the reward components most sensitive to "
        "the prior (at most four; Normal prior, eta = 5) with the prior (left) or the "
        "likelihood (right) raised to the powers 0.8 and 1.25: curves that move apart "
        "mark a component the prior, or the data, decides.",
        "",
    ]


def _loo_lines(out: Path, world: str) -> list[str]:
    rows = read_csv(out / f"sensitivity/{world}_loo.csv")
    no_spread = (
        " The demonstration repeats one pair, so the pointwise elpd has no spread "
        "and its standard errors are 0."
        if all(r["se_nats"] == 0 for r in rows)
        else ""
    )
    return [
        f"**PSIS-LOO, {world}** (`arviz_stats.compare`, stacking weights; Pareto k above "
        f"{rows[0]['pareto_k_threshold']:.2f} makes a pair's elpd term unreliable):",
        "",
        markdown_table(rows, SECTION_LOO_COLUMNS),
        "",
        f"**Here ({world}):** best prior {_best(rows, 'prior')}; best eta model "
        f"{_best(rows, 'eta')}." + no_spread,
        "",
    ]


def section(out: Path, manifest: dict) -> list[str]:
    """The comparison's section of ``report.md`` (the worlds finished so far)."""
    from experiments.section import done, not_run, run_line

    lines = ["## Priors and eta compared (beyond the paper)", ""]
    worlds = [w for w in WORLDS if done(manifest, out, f"sensitivity/{w}")]
    if not worlds:
        return lines + [not_run("sensitivity"), ""]
    psense = [row for w in worlds for row in read_csv(out / f"sensitivity/{w}_psense.csv")]
    overview = psense_overview(psense)
    lines += INTRODUCTION + [
        markdown_table(overview, list(overview[0])),
        "",
        "Per component: "
        + ", ".join(f"[{w}_psense.csv](sensitivity/{w}_psense.csv)" for w in worlds)
        + ".",
        "",
    ]
    for world in worlds:
        lines += _psense_lines(world)
    for world in worlds:
        lines += _loo_lines(out, world)
    if "gridworld" in worlds:
        lines += GRIDWORLD_CHECKS
    return lines + [
        "**Paper:** not in the paper, which uses the uniform box and a fixed eta.",
        "",
        "Data: "
        + ", ".join(f"[{w}_loo.csv](sensitivity/{w}_loo.csv)" for w in worlds)
        + ". "
        + run_line(manifest, *(f"sensitivity/{w}" for w in worlds)),
        "",
    ]


EXPERIMENT = Experiment(
    name="sensitivity",
    summary="priors and eta compared: power-scaling, PSIS-LOO, predictive checks",
    config=SensitivityConfig,
    full={"num_warmup": 500, "num_samples": 1000, "num_chains": 2},
    quick={"num_warmup": 150, "num_samples": 250, "num_chains": 2},
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""The comparison's entry in :mod:`experiments.registry`."""
