"""NUTS on a NumPyro model of the project, in one compiled program per structure.

:func:`sample_model` is the one sampling path of the project's NumPyro models that are
not a reward posterior: the hierarchical model of many participants
(:func:`inference.workflows.participants.fit_participants`), whose ``given_utilities``
case is the count model of the social-learning weights
(:func:`inference.workflows.weights.fit_weight_model`). It
initialises every chain from the prior's support, as NumPyro does, and runs
:class:`inference.kernels.NUTS`'s NumPyro kernel through the chain runtime of
:func:`inference.fit` (:func:`~inference.runtime.sampling.run_chain`,
:func:`~inference.runtime.sampling.map_chains`).

The program is one ``jax.jit`` whose static arguments are the model function, its
structural keywords and the :class:`~inference.runtime.sampling.Plan` (kernel, metric,
sizes), and whose data are arguments: a second fit of the same structure and shapes
runs the compiled program again.
"""

from __future__ import annotations

import functools

import jax
from numpyro.infer.util import initialize_model

from inference.kernels import NUTS
from inference.runtime.programs import count_trace
from inference.runtime.sampling import Plan, map_chains, run_chain
from inference.tuning.metric import Diagonal

__all__ = ["nuts_plan", "sample_model"]


def nuts_plan(kernel: NUTS, num_warmup: int, num_samples: int, num_chains: int) -> Plan:
    """The :class:`~inference.runtime.sampling.Plan` of a model's NUTS run: a diagonal
    metric, the chains in parallel where there are as many devices
    (:func:`inference.use_cpu_cores`), else one after the other."""
    parallel = 1 < num_chains <= jax.local_device_count()
    return Plan(
        kernel=kernel,
        parameterisation=None,
        metric=Diagonal(),
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method="parallel" if parallel else "sequential",
        start=False,
    )


@functools.partial(jax.jit, static_argnames=("name", "model", "options", "plan"))
def sample_model(name: str, model, options: tuple, plan: Plan, key, model_args, model_kwargs):
    """``(samples, stats)`` of every chain, ``{site: [chains, draws, ...]}``.

    Args:
        name: the program's name in :func:`inference.trace_counts`.
        model: a module-level NumPyro model function (hashable).
        options: its structural keywords, a sorted tuple of ``(name, value)`` pairs
            (static: a new value compiles a new program).
        plan: the kernel and sizes.
        key: PRNG key of the initial points and the chains.
        model_args, model_kwargs: the model's data (a tuple and a dict of arrays).
    """
    count_trace(name)
    model = functools.partial(model, **dict(options))
    key_init, key_chains = jax.random.split(key)
    keys = jax.random.split(key_chains, plan.num_chains)
    _, potential_fn, postprocess, _ = initialize_model(
        key_init, model, model_args=model_args, model_kwargs=model_kwargs
    )

    def initial(key):
        return initialize_model(key, model, model_args=model_args, model_kwargs=model_kwargs)[0].z

    # each chain's start from its own key, vmapped: one initialize_model call over the
    # chains' keys traces the search once, but the program it gives gathers the keys
    # across the parallel chains' devices (tests/test_chains.py), a collective XLA's CPU
    # runtime aborts when chains finish far apart
    starts = jax.vmap(initial)(keys)
    kernel = plan.kernel.mcmc_kernel(potential_fn=potential_fn, metric=plan.metric)
    chain = functools.partial(run_chain, kernel, plan, model_args=(), postprocess=postprocess)
    return map_chains(chain, plan, keys, starts)
