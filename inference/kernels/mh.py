"""Random-walk Metropolis-Hastings as a NumPyro ``MCMCKernel``.

Proposal ``z' = z + step_size * M^{-1/2} eps`` with ``eps ~ N(0, I)`` in the
unconstrained space of the model. During warm-up the step size is adapted by dual
averaging toward ``target_accept_prob`` (0.234, optimal for random-walk proposals in
moderate dimension) and the diagonal (or dense) proposal covariance ``M^{-1}`` by
windowed Welford estimates: NumPyro's own warm-up adapter, as its HMC and Barker
kernels use.
"""

from __future__ import annotations

from collections import namedtuple

import jax
import jax.numpy as jnp
from jax import random
from jax.flatten_util import ravel_pytree
from numpyro.infer.hmc_util import warmup_adapter
from numpyro.infer.initialization import init_to_uniform
from numpyro.infer.mcmc import MCMCKernel
from numpyro.infer.util import initialize_model
from numpyro.util import identity, is_prng_key

from inference.kernels.metropolis import metropolis_accept, running_mean

__all__ = ["RandomWalkMH", "RandomWalkMHState"]

RandomWalkMHState = namedtuple(
    "RandomWalkMHState",
    ["i", "z", "potential_energy", "accept_prob", "mean_accept_prob", "adapt_state", "rng_key"],
)
RandomWalkMHState.__doc__ = """State of :class:`RandomWalkMH`.

 - **i** - iteration, warm-up included.
 - **z** - current position (unconstrained), a dict keyed by site name.
 - **potential_energy** - ``-log p(z, data)`` at ``z``, Jacobian included.
 - **accept_prob** - acceptance probability of the last proposal.
 - **mean_accept_prob** - running mean of ``accept_prob`` (reset after warm-up).
 - **adapt_state** - NumPyro ``HMCAdaptState``: step size and proposal covariance.
 - **rng_key** - PRNG key.
"""


class RandomWalkMH(MCMCKernel):
    """Adaptive Gaussian random-walk Metropolis-Hastings.

    Args:
        model: a NumPyro model (or give ``potential_fn``).
        potential_fn: ``-log density`` over an unconstrained pytree.
        step_size: initial proposal scale (adapted during warm-up).
        target_accept_prob: acceptance rate aimed at during warm-up.
        adapt_step_size: adapt the scale during warm-up.
        adapt_mass_matrix: adapt the proposal covariance during warm-up.
        dense_mass: full instead of diagonal covariance.
        init_strategy: NumPyro initialisation strategy.
    """

    sample_field = "z"

    def __init__(
        self,
        model=None,
        potential_fn=None,
        step_size: float = 0.1,
        target_accept_prob: float = 0.234,
        adapt_step_size: bool = True,
        adapt_mass_matrix: bool = True,
        dense_mass: bool = False,
        init_strategy=init_to_uniform,
    ):
        if (model is None) == (potential_fn is None):
            raise ValueError("give exactly one of model and potential_fn")
        if not 0 < target_accept_prob < 1:
            raise ValueError(f"target_accept_prob must be in (0, 1), got {target_accept_prob}")
        if not step_size > 0:
            raise ValueError(f"step_size must be positive, got {step_size}")
        self._model = model
        self._potential_fn = potential_fn
        self._postprocess_fn = None
        self._step_size = float(step_size)
        self._target_accept_prob = target_accept_prob
        self._adapt_step_size = adapt_step_size
        self._adapt_mass_matrix = adapt_mass_matrix
        self._dense_mass = dense_mass
        self._init_strategy = init_strategy
        self._num_warmup = 0
        self._wa_update = None

    @property
    def model(self):
        return self._model

    @property
    def default_fields(self):
        return ("z",)

    def get_diagnostics_str(self, state):
        return (
            f"step size {state.adapt_state.step_size:.2e}. acc. prob={state.mean_accept_prob:.2f}"
        )

    def postprocess_fn(self, model_args, model_kwargs):
        if self._postprocess_fn is None:
            return identity
        return self._postprocess_fn(*model_args, **model_kwargs)

    def _init_state(self, rng_key, model_args, model_kwargs, init_params):
        if self._model is not None:
            params_info, potential_fn_gen, self._postprocess_fn, _ = initialize_model(
                rng_key,
                self._model,
                dynamic_args=True,
                init_strategy=self._init_strategy,
                model_args=model_args,
                model_kwargs=model_kwargs,
            )
            init_params = params_info[0]
            self._potential_fn = potential_fn_gen(*model_args, **(model_kwargs or {}))
        return init_params

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        if not is_prng_key(rng_key):
            raise ValueError(
                "RandomWalkMH runs with chain_method='parallel' or 'sequential', not 'vectorized'"
            )
        self._num_warmup = num_warmup
        rng_key, key_init, key_wa = random.split(rng_key, 3)
        init_params = self._init_state(key_init, model_args, model_kwargs, init_params)
        if init_params is None:
            raise ValueError("init_params must be given together with potential_fn")
        wa_init, self._wa_update = warmup_adapter(
            num_warmup,
            adapt_step_size=self._adapt_step_size,
            adapt_mass_matrix=self._adapt_mass_matrix,
            dense_mass=self._dense_mass,
            target_accept_prob=self._target_accept_prob,
        )
        size = ravel_pytree(init_params)[0].shape[0]
        wa_state = wa_init((init_params,), key_wa, self._step_size, mass_matrix_size=size)
        wa_state = wa_state._replace(rng_key=None)
        potential = self._potential_fn(init_params)
        zero = jnp.zeros((), potential.dtype)
        return RandomWalkMHState(
            jnp.array(0), init_params, potential, zero, zero, wa_state, rng_key
        )

    def sample(self, state, model_args, model_kwargs):
        i, z, potential, _, mean_accept_prob, adapt_state, rng_key = state
        z_flat, unravel = ravel_pytree(z)
        rng_key, key_eps, key_accept = random.split(rng_key, 3)
        eps = random.normal(key_eps, z_flat.shape, z_flat.dtype)
        # proposal covariance = inverse mass matrix = msi @ msi.T
        scale = adapt_state.mass_matrix_sqrt_inv
        step = scale @ eps if self._dense_mass else scale * eps
        proposal = unravel(z_flat + adapt_state.step_size * step)
        z, potential, accept_prob = metropolis_accept(
            key_accept, z, potential, proposal, self._potential_fn(proposal)
        )
        adapt_state = jax.lax.cond(
            i < self._num_warmup,
            lambda s: self._wa_update(i, accept_prob, (z,), s),
            identity,
            adapt_state,
        )
        mean_accept_prob = running_mean(mean_accept_prob, accept_prob, i, self._num_warmup)
        return RandomWalkMHState(
            i + 1, z, potential, accept_prob, mean_accept_prob, adapt_state, rng_key
        )

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_wa_update"] = None
        return state
