"""A :class:`~inference.results.posterior.Posterior` as an ArviZ ``DataTree``.

Groups ``posterior``, ``sample_stats`` (under ArviZ's names), ``log_likelihood``
(pointwise, for PSIS-LOO), ``log_prior`` (per sampled site, for power-scaling
sensitivity), ``observed_data`` and, once replicated demonstrations were drawn
(:meth:`~inference.results.posterior.Posterior.with_posterior_predictive`),
``posterior_predictive``: the observed and replicated ``actions`` share the name and
the ``pair`` dimension, as ArviZ's checks expect. Built from the arrays the compiled
run already returned, rather than by ``arviz.from_numpyro``, which runs the model
eagerly (about a second of compiling small operations per fit).
"""

from __future__ import annotations

import numpy as np

__all__ = ["to_datatree", "SAMPLE_STATS"]

SAMPLE_STATS = {  # NumPyro's state fields under ArviZ's names
    "potential_energy": "lp",
    "accept_prob": "acceptance_rate",
    "num_steps": "n_steps",
    "diverging": "diverging",
    # RefractiveNUTS's events per trajectory (no ArviZ name)
    "refractions": "refractions",
    "reflections": "reflections",
    "wall_reflections": "wall_reflections",
    "capped_drifts": "capped_drifts",
}


def to_datatree(posterior):
    import arviz as az

    problem, demo = posterior.problem, posterior.demonstration
    mdp = problem.mdp
    num_pairs = len(demo)
    coords = {"pair": np.arange(num_pairs)}
    dims = {"actions": ["pair"]}
    if mdp.state_labels is not None:
        coords["state"] = list(mdp.state_labels)
        if problem.reward_model.param_shape == (mdp.num_states,):
            dims[problem.param_site] = ["state"]
            dims["values"] = ["state"]
        if np.shape(posterior.reward_samples())[1:] == (mdp.num_states,):
            dims["reward"] = ["state"]
    stats = {}
    for name, value in posterior.stats.items():
        if name in SAMPLE_STATS:
            value = np.asarray(value)
            stats[SAMPLE_STATS[name]] = -value if name == "potential_energy" else value
    if "n_steps" in stats:
        stats["tree_depth"] = np.log2(stats["n_steps"]).astype(int) + 1
        max_depth = getattr(posterior.kernel, "max_tree_depth", None)
        if max_depth is not None:
            stats["reached_max_tree_depth"] = stats["tree_depth"] >= max_depth
    samples = {k: np.asarray(v) for k, v in posterior.samples.items()}
    if "values" in samples and np.shape(samples["values"])[2:] != (mdp.num_states,):
        dims.pop("values", None)
    data = {
        "posterior": samples,
        "sample_stats": stats,
        "log_likelihood": {"actions": posterior.pointwise_log_likelihood[..., :num_pairs]},
        "observed_data": {"actions": np.asarray(demo.actions)},
    }
    if posterior.posterior_predictive is not None:
        data["posterior_predictive"] = dict(posterior.posterior_predictive)
    tree = az.from_dict(data, coords=coords, dims=dims)
    # its own call: the log prior of a site is one number per draw, whatever the
    # site's dims in the posterior
    tree["log_prior"] = az.from_dict({"log_prior": posterior.log_prior_samples()})["log_prior"]
    return tree
