"""Adam (Kingma & Ba, 2015) from ``optax``, with a projection after every step.

Used by the MAP search (:mod:`inference.map`) and to bring the Laplace step
(:mod:`inference.tuning.laplace`) near the mode before the quasi-Newton search, which
stalls on the kinks of the hard-max Bellman backup when started far away.

Library and hand-written parts: the moment estimates are ``optax.scale_by_adam``;
the step size of each step is multiplied in here (the ``[T]`` rates are data, so
one compiled scan serves any schedule, which ``optax.inject_hyperparams`` would
also allow at the cost of a state dict), and the projection is the caller's
``project``. Zeroing and counting non-finite gradient entries stays hand-written:
``optax.zero_nans`` zeroes NaNs but lets infinities through (the gradient of
``sqrt`` at 0, of a log-density at the edge of its support), and they too would
poison the second moment.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from jax import lax

__all__ = ["adam", "cosine_rates"]

_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-8


def cosine_rates(learning_rate: float, num_steps: int, final_fraction: float = 0.01):
    """``[num_steps]`` step sizes decaying on a cosine from ``learning_rate`` to
    ``final_fraction * learning_rate``: large steps travel, the last ones settle."""
    progress = jnp.arange(num_steps, dtype=jnp.result_type(float)) / max(num_steps - 1, 1)
    decay = 0.5 * (1 + jnp.cos(jnp.pi * progress))
    return learning_rate * (final_fraction + (1 - final_fraction) * decay)


def _finite_gradient(grad):
    """``(grad with non-finite entries set to 0, whether all entries were finite)``."""
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grad)]))
    return jax.tree.map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grad), finite


def adam(loss, z0: dict, learning_rates, project):
    """Adam with ``project`` after every update.

    Args:
        loss: scalar function of the pytree ``z``.
        z0: starting point.
        learning_rates: ``[T]`` step size of each of the ``T`` steps.
        project: maps ``z`` back to the feasible set (identity if unconstrained).

    Returns:
        ``(z_T, number of steps whose gradient had non-finite entries)``.
    """
    moments = optax.scale_by_adam(b1=_BETA1, b2=_BETA2, eps=_EPS)

    def step(carry, rate):
        z, state = carry
        # a NaN or infinite gradient (e.g. at a non-finite start) would poison the moments
        grad, finite = _finite_gradient(jax.grad(loss)(z))
        direction, state = moments.update(grad, state, z)
        z = project(jax.tree.map(lambda z, d: z - rate * d, z, direction))
        return (z, state), ~finite

    (z, _), nonfinite = lax.scan(step, (z0, moments.init(z0)), learning_rates)
    return z, jnp.sum(nonfinite)
