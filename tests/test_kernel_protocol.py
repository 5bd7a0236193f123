"""A kernel with its own integrator state plugs into ``fit`` through the protocol alone.

``Walk`` is a random-walk Metropolis sampler whose state counts its accepted moves,
and whose spec runs its own chains (:meth:`~inference.kernels.MCMCKernelSpec.chains`),
as RefractiveNUTS does: nothing in ``fit``, ``sampling`` or ``calibration`` names it.
On the three-state problem its posterior means agree with the exact ones within 4
MCSE per component: each of the 3 fails by chance with probability 6.3e-5, so the
test fails by chance with probability under 2e-4 (the union bound).
"""

from collections import namedtuple
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import mean_and_mcse, three_state_exact_posterior
from jax.flatten_util import ravel_pytree
from numpyro.infer.mcmc import MCMCKernel
from numpyro.infer.util import initialize_model

from inference import Diagonal, fit
from inference.kernels import MCMCKernelSpec
from inference.runtime.sampling import Draws, map_chains, run_chain, scored

WalkState = namedtuple("WalkState", ["i", "z", "potential_energy", "accept_prob", "moves", "key"])


class RandomWalk(MCMCKernel):
    """Gaussian random-walk Metropolis of scale ``scale`` on ``potential_fn``."""

    sample_field = "z"

    def __init__(self, potential_fn, scale):
        self.potential_fn, self.scale = potential_fn, scale

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        return WalkState(0, init_params, self.potential_fn(init_params), 1.0, 0, rng_key)

    def sample(self, state, model_args, model_kwargs):
        key, step, uniform = jax.random.split(state.key, 3)
        flat, unravel = ravel_pytree(state.z)
        proposal = unravel(flat + self.scale * jax.random.normal(step, flat.shape))
        energy = self.potential_fn(proposal)
        accept_prob = jnp.exp(jnp.minimum(0.0, state.potential_energy - energy))
        accept = jax.random.uniform(uniform) < accept_prob
        z = jax.tree.map(partial(jnp.where, accept), proposal, state.z)
        energy = jnp.where(accept, energy, state.potential_energy)
        return WalkState(state.i + 1, z, energy, accept_prob, state.moves + accept, key)


@dataclass(frozen=True)
class Walk(MCMCKernelSpec):
    """:class:`RandomWalk` as a kernel of ``fit``, running its own chains."""

    scale: float = 1.0
    metrics = (Diagonal,)
    extra_fields = ("accept_prob", "moves")

    def chains(self, plan, args, key, keys, init_theta) -> Draws:
        model = plan.parameterisation.model()
        _, potential_fn, postprocess, _ = initialize_model(key, model, model_args=args)
        starts = jax.vmap(lambda k: initialize_model(k, model, model_args=args)[0].z)(keys)
        walk = RandomWalk(potential_fn, self.scale)
        chain = partial(run_chain, walk, plan, model_args=(), postprocess=postprocess)
        samples, stats, pointwise = map_chains(scored(chain, model, args), plan, keys, starts)
        return Draws(samples, stats, pointwise, None)


@pytest.mark.slow
def test_a_kernel_with_its_own_state_samples_the_exact_posterior_through_fit():
    mdp, demo, prior, exact, _ = three_state_exact_posterior()
    post = fit(mdp, demo, prior, kernel=Walk(), num_warmup=500, num_samples=20000, seed=0)
    mean, mcse = mean_and_mcse(post.samples["reward"])
    assert np.all(np.abs(mean - exact) < 4 * mcse), (mean, exact, mcse)
    assert post.method == "walk" and set(post.stats) == {"accept_prob", "moves"}
    assert np.all(np.diff(post.stats["moves"], axis=1) >= 0)  # the state's own counter
