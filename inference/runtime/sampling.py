"""Running MCMC chains as one compiled program: initialise, warm up, sample, score.

:func:`sample_chains` is what :func:`inference.fit` runs for every MCMC kernel. The
whole run -- NumPyro's initialisation of each chain, a Laplace metric when asked
for, the warm-up, the draws, their pointwise log-likelihood -- is one ``jit`` of a
pure function of ``(problem, demonstration, key, init_theta)``, with the kernel,
parameterisation, metric and sizes as its static plan (:mod:`inference.runtime.programs`).
The kernels are NumPyro ``MCMCKernel`` objects used through their ``init`` and
``sample`` methods, as ``numpyro.infer.MCMC`` uses them.

Chains: ``"sequential"`` maps one chain after the other inside the program;
``"vectorized"`` runs them in lockstep (``vmap``); ``"parallel"`` gives each device
its chain (``shard_map`` over a one-axis mesh of the local devices).
"""

from __future__ import annotations

import functools
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from numpyro.infer import init_to_uniform, init_to_value, log_likelihood
from numpyro.infer.util import initialize_model

from inference.parameterisation import Parameterisation
from inference.runtime.cores import single_threaded_blas
from inference.runtime.program_store import call_program
from inference.runtime.programs import count_trace
from inference.tuning.metric import Metric, zeros_like_sites
from models.checks import device_array

__all__ = [
    "Plan",
    "Draws",
    "sample_chains",
    "sample_chains_batch",
    "batch_program",
    "potential_chains",
    "run_chain",
    "map_chains",
    "scored",
    "REFRACTIVE_COMPILER_OPTIONS",
    "refractive_compiler_options",
]


class Plan(NamedTuple):
    """The static part of a run: hashable, so it names a compiled program."""

    #: an :class:`~inference.kernels.MCMCKernelSpec`, whose ``chains`` the program runs
    kernel: object
    parameterisation: Parameterisation
    metric: Metric
    num_warmup: int
    num_samples: int
    num_chains: int
    chain_method: str
    #: whether chains start at given reward parameters (``init_theta``)
    start: bool


class Draws(NamedTuple):
    """What a run returns, every array ``[chains, draws, ...]``."""

    samples: dict
    """``{site: draws}`` in the constrained space, deterministic sites included."""
    stats: dict
    """``{field: draws}`` of the kernel's state fields (``Kernel.extra_fields``)."""
    pointwise_log_likelihood: jax.Array
    """``[chains, draws, n]`` ``log L_r(x_i, a_i)`` of each (padded) pair."""
    laplace: object
    """The :class:`~inference.tuning.laplace.LaplaceApproximation` of a Laplace metric, or
    ``None``."""


def run_chain(kernel, plan: Plan, key, z_init, model_args, postprocess):
    """Warm up and sample one chain; ``(samples, stats)`` of ``num_samples`` draws.

    One loop over the warm-up and the draws (the kernel adapts while its state's
    ``i`` is below ``num_warmup``), so the kernel's transition appears once in the
    compiled program: a second copy, for a separate warm-up loop, doubled the
    compilation time of the large kernels.
    """
    state = kernel.init(key, plan.num_warmup, z_init, model_args, {})

    def transition(state, _):
        state = kernel.sample(state, model_args, {})
        fields = {name: getattr(state, name) for name in plan.kernel.extra_fields}
        return state, (getattr(state, kernel.sample_field), fields)

    length = plan.num_warmup + plan.num_samples
    _, (draws, stats) = lax.scan(transition, state, None, length=length)
    kept = jax.tree.map(lambda x: x[plan.num_warmup :], (draws, stats))
    # deterministic sites of the kept draws only, one draw at a time (as in the loop)
    return lax.map(postprocess, kept[0]), kept[1]


def map_chains(chain, plan: Plan, keys, starts):
    """Run ``chain(key, start)`` for every chain by ``plan.chain_method``."""
    if plan.chain_method == "sequential":
        return lax.map(lambda x: chain(*x), (keys, starts))
    if plan.chain_method == "vectorized":
        return jax.vmap(chain)(keys, starts)
    from jax.sharding import Mesh, PartitionSpec

    mesh = Mesh(np.array(jax.local_devices()[: plan.num_chains]), ("chain",))
    spec = PartitionSpec("chain")

    def one_chain(keys, starts):
        # Each device runs one chain: called on it directly, not under a vmap of size
        # one. vmap turns every while loop whose predicate differs by chain into one
        # that computes the body and selects between it and the carry, which also
        # kept XLA from updating the refractive particle's [F, F] inverse in place:
        # a copy of it at every leaf (at 145 states a leaf took 87-96 us under the
        # vmap and 69-71 us without it).
        first = jax.tree.map(lambda x: x[0], (keys, starts))
        return jax.tree.map(lambda x: x[None], chain(*first))

    return jax.shard_map(
        one_chain,
        mesh=mesh,
        in_specs=(spec, spec),
        out_specs=spec,
        # the chains' while loops carry values that differ by chain from constants
        # that do not; that is what a chain is, not an error
        check_vma=False,
    )(keys, starts)


def _program(plan: Plan, problem, demonstration, key, init_theta) -> Draws:
    count_trace("sample")
    key_prepare, key_chains = jax.random.split(key)
    keys = jax.random.split(key_chains, plan.num_chains)
    return plan.kernel.chains(plan, (problem, demonstration), key_prepare, keys, init_theta)


def potential_chains(plan: Plan, args, key, keys, init_theta) -> Draws:
    """The :class:`Draws` of chains of a kernel built on the model's potential.

    NumPyro initialises the model (at ``init_theta`` with ``plan.start``); a metric
    that sets the starts (:class:`~inference.tuning.metric.Laplace`) prepares them, and the
    kernel's options, from the mode near zero; else each chain is initialised from
    its own key. What :meth:`~inference.kernels.MCMCKernelSpec.chains` runs unless a
    kernel runs its own.

    Args:
        plan: the run's static part.
        args: ``(problem, demonstration)``, the model's arguments.
        key: PRNG key of the initialisation and the metric.
        keys: ``[chains]`` PRNG keys of the chains.
        init_theta: the reward parameters every chain starts at (with ``plan.start``).
    """
    model = plan.parameterisation.model()
    if plan.start:
        strategy = init_to_value(values=plan.parameterisation.start(args[0], init_theta))
    else:
        strategy = init_to_uniform
    options, laplace = {}, None
    if plan.metric.sets_starts:
        info, potential_fn, postprocess, _ = initialize_model(
            key, model, model_args=args, init_strategy=strategy
        )
        options, starts, laplace = plan.metric.prepare(
            potential_fn, zeros_like_sites(info.z), key, plan.num_chains
        )
    else:
        info, potential_fn, postprocess, _ = initialize_model(
            key, model, model_args=args, init_strategy=strategy
        )

        def initial(key):
            return initialize_model(key, model, model_args=args, init_strategy=strategy)[0].z

        # vmapped, not one initialize_model over the chains' keys: that traces the start
        # search once, but the program it gives gathers the keys across the parallel
        # chains' devices (tests/test_chains.py), a collective XLA's CPU runtime aborts
        # when chains finish far apart
        starts = jax.vmap(initial)(keys)
    # one jitted potential: the kernel's initial gradient and its leapfrog steps then
    # share one trace of the model and of its gradient instead of tracing it at each
    potential_fn = jax.jit(potential_fn)
    kernel = plan.kernel.mcmc_kernel(potential_fn=potential_fn, metric=plan.metric, **options)
    chain = partial(run_chain, kernel, plan, model_args=(), postprocess=postprocess)
    samples, stats, pointwise = map_chains(scored(chain, model, args), plan, keys, starts)
    return Draws(samples, stats, pointwise, laplace)


def scored(chain, model, args):
    """``chain`` that also returns its draws' pointwise log-likelihood ``[draws, n]``.

    Each chain scores its own draws, inside its device's block: scoring them after
    the parallel chains would gather them first, and XLA's CPU collectives abort a
    program whose devices arrive at a gather more than 40 s apart (chains of a hard
    posterior differ in run time by minutes).
    """

    def scored(key, start):
        samples, stats = chain(key, start)
        pointwise = log_likelihood(model, samples, *args, batch_ndims=1)["actions"]
        return samples, stats, pointwise

    return scored


#: XLA options of the RefractiveNUTS programs: YNNPACK's fusions off. XLA:CPU hands an
#: elementwise product and sum of more than about 4,000 elements (the drift's Bellman
#: sweep from 170 states) to YNNPACK, whose call costs more than the arithmetic inside
#: the drift's event loop: at 170 states of ValueWalk's task a leaf took 0.14 ms with
#: them and 0.09 ms without, at 1025 states 4.5-5.4 against 3.4-3.7 ms.
REFRACTIVE_COMPILER_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def refractive_compiler_options() -> dict:
    """:data:`REFRACTIVE_COMPILER_OPTIONS` where this XLA knows them, else none."""
    try:
        jax.jit(jnp.sin).lower(1.0).compile(REFRACTIVE_COMPILER_OPTIONS)
    except Exception:  # an XLA without YNNPACK: nothing to switch off
        return {}
    return REFRACTIVE_COMPILER_OPTIONS


@functools.cache
def _jitted(program, options: tuple):
    """``program`` jitted with its plan static and XLA's ``options`` (``(name, value)`` pairs)."""
    return jax.jit(program, static_argnums=0, compiler_options=dict(options) or None)


def _compiler_options(plan: Plan) -> tuple:
    """The XLA options ``plan``'s kernel asks for, as sorted ``(name, value)`` pairs."""
    return tuple(sorted(plan.kernel.compiler_options().items()))


def _compiled_for(program, plan: Plan):
    """The jitted ``program`` (:func:`_program` or :func:`batch_program`) that runs ``plan``,
    with the XLA options its kernel asks for (``plan.kernel.compiler_options()``)."""
    return _jitted(program, _compiler_options(plan))


def sample_chains(plan: Plan, problem, demonstration, key, init_theta=None) -> Draws:
    """Run ``plan`` on ``(problem, demonstration)`` (one compiled program per structure).

    Args:
        plan: kernel, parameterisation, metric and sizes.
        problem: a :class:`~models.birl.BIRLProblem`.
        demonstration: a (padded) :class:`~models.demonstration.Demonstration`.
        key: PRNG key.
        init_theta: reward parameters to start every chain at (with ``plan.start``;
            PolicyWalk's lattice origin).

    Returns:
        the :class:`Draws`, as NumPy arrays.
    """
    if init_theta is None:
        # made on the host: jnp.zeros is a program compiled on its first use
        init_theta = device_array(
            np.zeros(problem.reward_model.param_shape), jnp.result_type(float)
        )
    with single_threaded_blas():  # inside: the draws are materialised before leaving
        draws = call_program(
            "sample",
            _program,
            plan,
            (problem, demonstration, key, init_theta),
            jitted=_compiled_for(_program, plan),
            encode=encode_draws,
            decode=decode_draws,
            compiler_options=dict(_compiler_options(plan)),
        )
        return jax.tree.map(np.asarray, draws)


def encode_draws(draws: Draws) -> dict:
    """``draws`` as a flat ``{name: array}`` (what :mod:`~inference.runtime.program_store`
    keeps a program's output as): ``samples/<site>``, ``stats/<field>``, ``pointwise``
    and ``laplace/<field>``."""
    flat = {f"samples/{k}": v for k, v in draws.samples.items()}
    flat |= {f"stats/{k}": v for k, v in draws.stats.items()}
    flat["pointwise"] = draws.pointwise_log_likelihood
    if draws.laplace is not None:
        flat |= {f"laplace/{k}": v for k, v in draws.laplace._asdict().items()}
    return flat


def decode_draws(flat: dict) -> Draws:
    """The :class:`Draws` that :func:`encode_draws` made ``flat`` from."""
    from inference.tuning.laplace import LaplaceApproximation

    parts = {"samples": {}, "stats": {}, "laplace": {}}
    for name, value in flat.items():
        if name == "pointwise":
            continue
        group, field = name.split("/", 1)
        parts[group][field] = value
    laplace = LaplaceApproximation(**parts["laplace"]) if parts["laplace"] else None
    return Draws(parts["samples"], parts["stats"], flat["pointwise"], laplace)


def batch_program(plan: Plan, problem, demonstrations, keys, init_theta) -> Draws:
    """The program of ``plan`` vmapped over ``[B]`` demonstrations and keys (not jitted)."""
    count_trace("sample_batch")
    return jax.vmap(lambda demo, key: _program(plan, problem, demo, key, init_theta))(
        demonstrations, keys
    )


def sample_chains_batch(plan: Plan, problem, demonstrations, keys, init_theta=None) -> Draws:
    """Run ``plan`` on each of a batch of demonstrations at once (``vmap`` of the program).

    The fits are independent (each its own key); they run in lockstep, so a batch
    costs about its slowest member's number of leapfrog steps times the batch size
    in arithmetic. ``plan.chain_method`` must not be ``"parallel"``: the batch, not
    the chains, is what is spread out.

    Args:
        plan: kernel, parameterisation, metric and sizes (one program per plan).
        problem: the :class:`~models.birl.BIRLProblem` shared by every fit.
        demonstrations: a stacked :class:`~models.demonstration.Demonstration`, ``[B, n]``.
        keys: ``[B]`` PRNG keys.
        init_theta: as in :func:`sample_chains`, shared by every fit.

    Returns:
        the :class:`Draws` with a leading ``[B]`` axis, as NumPy arrays.
    """
    if plan.chain_method == "parallel":
        raise ValueError("a batch of fits runs its chains 'sequential' or 'vectorized'")
    if init_theta is None:
        # made on the host: jnp.zeros is a program compiled on its first use
        init_theta = device_array(
            np.zeros(problem.reward_model.param_shape), jnp.result_type(float)
        )
    with single_threaded_blas():
        draws = _compiled_for(batch_program, plan)(plan, problem, demonstrations, keys, init_theta)
        return jax.tree.map(np.asarray, draws)
