"""Fitting the social-learning weights to counts (:mod:`models.weights`).

The count model is the ``given_utilities`` case of the participants' model
(:func:`models.participants.given_utilities_model`): :func:`fit_weight_model` turns
the counts into trials (:func:`models.weights.weight_trials`: one learner, one own
choice) and fits them with :func:`inference.workflows.participants.fit_participants`,
the entry point, kernel and compiled program of every participants' fit. It returns a
:class:`WeightModelFit`: the draws, the sampler's statistics and, on demand, an ArviZ
``DataTree`` over the sources and conditions.

The program's static arguments are the model's structure (the prior's settings,
whether the choice temperature is fixed) and the sampler's plan; its data are the
utilities, the learners' choices and a fixed choice temperature's value. A second fit
with other counts of the same totals, or another fixed temperature, runs the compiled
program again; other totals are another number of learners, so another shape.
"""

from __future__ import annotations

import functools

import numpy as np

from inference.workflows.participants import fit_participants
from models.checks import check_count, check_seed
from models.weights import (
    SOURCES,
    WeightData,
    check_choice_options,
    check_weight_data,
    weight_trials,
)

__all__ = ["fit_weight_model", "WeightModelFit"]

#: the NUTS tree depth limit of every fit (NumPyro's)
MAX_TREE_DEPTH = 10


class WeightModelFit:
    """A fitted weights model.

    Attributes:
        samples: ``{site: [chains, draws, ...]}`` NumPy draws: ``lambda`` ``[.., 3]``,
            ``choice_temperature`` (unless it was fixed) and the deterministic
            ``p_head`` ``[.., C]``.
        stats: ``{field: [chains, draws]}`` of the sampler
            (:attr:`inference.kernels.NUTS.extra_fields`: ``potential_energy``,
            ``diverging``, ``accept_prob``, ``num_steps``).
        conditions: the ``C`` condition names.
        head, trials: ``[C]`` the counts fitted.
        max_tree_depth: the NUTS tree depth limit of the run.
    """

    def __init__(self, samples, stats, conditions, head, trials, max_tree_depth):
        self.samples, self.stats = samples, stats
        self.conditions = tuple(conditions)
        self.head, self.trials = head, trials
        self.max_tree_depth = max_tree_depth

    @property
    def num_chains(self) -> int:
        return int(self.samples["lambda"].shape[0])

    @property
    def num_samples(self) -> int:
        """Draws per chain."""
        return int(self.samples["lambda"].shape[1])

    def get_samples(self, group_by_chain: bool = False) -> dict:
        """``{site: [chains * draws, ...]}`` (as ``numpyro.infer.MCMC.get_samples``), or
        ``[chains, draws, ...]`` with ``group_by_chain``."""
        if group_by_chain:
            return dict(self.samples)
        return {k: v.reshape(-1, *v.shape[2:]) for k, v in self.samples.items()}

    @functools.cached_property
    def idata(self):
        """The ArviZ ``DataTree``: ``posterior`` (``lambda`` over ``source``, ``p_head``
        over ``condition``), ``sample_stats`` (under ArviZ's names) and
        ``observed_data`` (``head`` over ``condition``)."""
        import arviz as az

        from inference.results.datatree import SAMPLE_STATS

        stats = {}
        for name, value in self.stats.items():
            if name in SAMPLE_STATS:
                stats[SAMPLE_STATS[name]] = -value if name == "potential_energy" else value
        if "n_steps" in stats:
            stats["tree_depth"] = np.log2(stats["n_steps"]).astype(int) + 1
            stats["reached_max_tree_depth"] = stats["tree_depth"] >= self.max_tree_depth
        return az.from_dict(
            {
                "posterior": dict(self.samples),
                "sample_stats": stats,
                "observed_data": {"head": np.asarray(self.head)},
            },
            coords={"source": list(SOURCES), "condition": list(self.conditions)},
            dims={"lambda": ["source"], "p_head": ["condition"], "head": ["condition"]},
        )


def fit_weight_model(
    data: WeightData,
    *,
    seed: int = 0,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 2,
    target_accept_prob: float = 0.95,
    **model_kwargs,
) -> WeightModelFit:
    """Fit ``lambda`` and the choice temperature to the counts of ``data`` by NUTS.

    The counts are fitted as the ``given_utilities`` model of
    :func:`~inference.workflows.participants.fit_participants` (module docstring).

    Args:
        data: the counts and the learners' utilities (two actions).
        seed: PRNG seed.
        num_warmup, num_samples, num_chains: MCMC sizes (per chain); the chains run in
            parallel where there are as many devices (:func:`inference.use_cpu_cores`),
            else one after the other.
        target_accept_prob: NUTS step-size adaptation target (high: the posterior is a
            curved ridge).
        model_kwargs: options of the count model (:data:`models.weights.CHOICE_OPTIONS`:
            ``concentration``, ``choice_temperature`` to fix it,
            ``choice_temperature_median``, ``choice_temperature_log_sd``).

    Returns:
        the :class:`WeightModelFit`.

    Raises:
        ValueError: bad data, counts, sizes, seed, target or model options.
        TypeError: an option the model does not have.
    """
    _, head, trials = check_weight_data(data)
    num_warmup = check_count("num_warmup", num_warmup, minimum=0)
    num_samples = check_count("num_samples", num_samples)
    num_chains = check_count("num_chains", num_chains)
    seed = check_seed(seed)
    check_choice_options(model_kwargs)  # names a bad option before the trials are built
    fit = fit_participants(
        weight_trials(data),
        "given_utilities",
        seed=seed,
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        target_accept_prob=target_accept_prob,
        max_tree_depth=MAX_TREE_DEPTH,
        utilities=data.utilities,
        choice_options=model_kwargs,
    )
    posterior, stats = fit.idata["posterior"], fit.idata["sample_stats"]
    samples = {
        name: np.asarray(posterior[name].values)
        for name in ("lambda", "choice_temperature")
        if name in posterior
    }
    samples["p_head"] = np.asarray(posterior["p_choice"].values)[..., data.action]
    return WeightModelFit(
        samples,
        {name: np.asarray(stats[name].values) for name in stats.data_vars},
        data.conditions,
        head,
        trials,
        MAX_TREE_DEPTH,
    )
