"""NUTS on the social-learning weights model (:func:`models.weights.weights_model`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from inference.fit import resolve_chain_method
from models.checks import check_count, check_seed
from models.weights import WeightData, check_weight_data, weights_model

__all__ = ["fit_weight_model"]


def fit_weight_model(
    data: WeightData,
    *,
    seed: int = 0,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 2,
    target_accept_prob: float = 0.95,
    **model_kwargs,
):
    """Run NUTS on :func:`models.weights.weights_model` for ``data``.

    Args:
        data: the counts and the learners' utilities.
        seed: PRNG seed.
        num_warmup, num_samples, num_chains: MCMC sizes (per chain).
        target_accept_prob: NUTS step-size adaptation target (high: the posterior is a
            curved ridge).
        model_kwargs: further options of :func:`~models.weights.weights_model` (prior,
            fixed ``choice_temperature``).

    Returns:
        the run ``numpyro.infer.MCMC`` object.
    """
    from numpyro.infer import MCMC

    from inference.kernels import NUTS

    utilities, head, trials = check_weight_data(data)
    check_count("num_samples", num_samples)
    check_count("num_chains", num_chains)
    seed = check_seed(seed)
    fixed = model_kwargs.get("choice_temperature")
    if fixed is not None and not (np.isfinite(fixed) and fixed > 0):
        raise ValueError(f"a fixed choice_temperature must be positive, got {fixed}")
    mcmc = MCMC(
        NUTS(target_accept_prob=target_accept_prob).mcmc_kernel(model=weights_model),
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method=resolve_chain_method(num_chains, None),
        progress_bar=False,
    )
    mcmc.run(
        jax.random.key(seed),
        jnp.asarray(utilities),
        jnp.asarray(trials),
        jnp.asarray(head),
        action=data.action,
        **model_kwargs,
    )
    return mcmc
