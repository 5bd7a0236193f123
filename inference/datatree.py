"""A :class:`~inference.posterior.Posterior` as an ArviZ ``DataTree``.

Groups ``posterior``, ``sample_stats`` (under ArviZ's names), ``log_likelihood``
(pointwise, for PSIS-LOO) and ``observed_data``. Built from the arrays the compiled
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
    return az.from_dict(data, coords=coords, dims=dims)
