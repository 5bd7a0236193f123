"""NUTS on the social-learning weights model (:func:`models.weights.weights_model`).

:func:`fit_weight_model` samples the model through
:func:`inference.runtime.models.sample_model`, the sampling path it shares with the
participants' model (:func:`inference.workflows.participants.fit_participants`), and
returns a :class:`WeightModelFit`: the draws, the sampler's statistics and, on demand,
an ArviZ ``DataTree``.

The whole run (initialisation, warm-up, draws, every chain) is one compiled program
whose static arguments are the model's structure (the counted action, the prior's
settings, whether the choice temperature is fixed) and the
:class:`~inference.runtime.sampling.Plan` (kernel, metric, sizes), and whose data are
arguments: the utilities, the counts and a fixed choice temperature's value. A second
fit of the same structure and shapes -- other counts, another calibration dataset, the
next participant -- runs the compiled program again instead of compiling it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from inference.kernels import NUTS
from inference.runtime.models import nuts_plan, sample_model
from models.checks import check_count, check_seed
from models.weights import SOURCES, WeightData, check_weight_data, weights_model

__all__ = ["fit_weight_model", "WeightModelFit"]

#: the options of :func:`models.weights.weights_model` a fit may set, with their defaults
MODEL_OPTIONS = {
    "concentration": 1.0,
    "choice_temperature": None,
    "choice_temperature_median": 0.1,
    "choice_temperature_log_sd": 1.0,
}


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


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be positive, got {value}")
    return float(value)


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
    """Run NUTS on :func:`models.weights.weights_model` for ``data``.

    One compiled program per structure (see the module's docstring): fits that differ
    only in the counts, the utilities' values, a fixed choice temperature's value or
    the seed share it.

    Args:
        data: the counts and the learners' utilities.
        seed: PRNG seed.
        num_warmup, num_samples, num_chains: MCMC sizes (per chain); the chains run in
            parallel where there are as many devices (:func:`inference.use_cpu_cores`),
            else one after the other.
        target_accept_prob: NUTS step-size adaptation target (high: the posterior is a
            curved ridge).
        model_kwargs: further options of :func:`~models.weights.weights_model`
            (``concentration``, ``choice_temperature`` to fix it,
            ``choice_temperature_median``, ``choice_temperature_log_sd``).

    Returns:
        the :class:`WeightModelFit`.

    Raises:
        ValueError: bad data, counts, sizes, seed, target or model options.
        TypeError: an option the model does not have.
    """
    utilities, head, trials = check_weight_data(data)
    num_warmup = check_count("num_warmup", num_warmup, minimum=0)
    num_samples = check_count("num_samples", num_samples)
    num_chains = check_count("num_chains", num_chains)
    seed = check_seed(seed)
    unknown = sorted(set(model_kwargs) - set(MODEL_OPTIONS))
    if unknown:
        raise TypeError(f"fit_weight_model got options the model does not have: {unknown}")
    given = MODEL_OPTIONS | model_kwargs
    action = data.action
    if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
        raise ValueError(f"action must be an integer index, got {action!r}")
    if not 0 <= action < utilities.shape[-1]:
        raise ValueError(f"action must be in [0, {utilities.shape[-1]}), got {action}")
    fixed = given["choice_temperature"]
    if fixed is not None and not (np.isfinite(fixed) and fixed > 0):
        raise ValueError(f"a fixed choice_temperature must be positive, got {fixed}")
    options = {
        "action": int(action),
        "concentration": _positive("concentration", given["concentration"]),
        "fixed_temperature": fixed is not None,
    }
    if fixed is None:  # the prior's settings matter only when the temperature is inferred
        for name in ("choice_temperature_median", "choice_temperature_log_sd"):
            options[name] = _positive(name, given[name])
    kernel = NUTS(target_accept_prob=target_accept_prob)
    plan = nuts_plan(kernel, num_warmup, num_samples, num_chains)
    fixed_kwargs = {}
    if fixed is not None:
        fixed_kwargs["choice_temperature"] = jnp.asarray(float(fixed), jnp.result_type(float))
    model_options = {k: v for k, v in options.items() if k != "fixed_temperature"}
    samples, stats = sample_model(
        "weights",
        weights_model,
        tuple(sorted(model_options.items())),
        plan,
        jax.random.key(seed),
        (jnp.asarray(utilities), jnp.asarray(trials), jnp.asarray(head)),
        fixed_kwargs,
    )
    return WeightModelFit(
        {k: np.asarray(v) for k, v in samples.items()},
        {k: np.asarray(v) for k, v in stats.items()},
        data.conditions,
        head,
        trials,
        kernel.max_tree_depth,
    )
