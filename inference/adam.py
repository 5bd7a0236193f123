"""Adam (Kingma & Ba, 2015), written out so that a projection can follow every step.

Used by the MAP search (:mod:`inference.map`) and to bring the Laplace step
(:mod:`inference.laplace`) near the mode before BFGS, which stalls on the kinks
of the hard-max Bellman backup when started far away.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["adam", "cosine_rates"]

_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-8


def cosine_rates(learning_rate: float, num_steps: int, final_fraction: float = 0.01):
    """``[num_steps]`` step sizes decaying on a cosine from ``learning_rate`` to
    ``final_fraction * learning_rate``: large steps travel, the last ones settle."""
    progress = jnp.arange(num_steps, dtype=jnp.result_type(float)) / max(num_steps - 1, 1)
    decay = 0.5 * (1 + jnp.cos(jnp.pi * progress))
    return learning_rate * (final_fraction + (1 - final_fraction) * decay)


def adam(loss, z0: dict, learning_rates, project):
    """Adam (Kingma & Ba) written out, with ``project`` after every update.

    Args:
        loss: scalar function of the dict ``z``.
        z0: starting point.
        learning_rates: ``[T]`` step size of each of the ``T`` steps.
        project: maps ``z`` back to the feasible set (identity if unconstrained).

    Returns:
        ``(z_T, number of steps whose gradient had non-finite entries)``.
    """

    def step(carry, inputs):
        z, m, v = carry
        t, rate = inputs
        grad = jax.grad(loss)(z)
        # a NaN gradient (e.g. at a non-finite start) would poison the moments
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grad)]))
        grad = jax.tree.map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grad)
        m = jax.tree.map(lambda m, g: _BETA1 * m + (1 - _BETA1) * g, m, grad)
        v = jax.tree.map(lambda v, g: _BETA2 * v + (1 - _BETA2) * g**2, v, grad)
        scale = rate * jnp.sqrt(1 - _BETA2**t) / (1 - _BETA1**t)
        z = project(jax.tree.map(lambda z, m, v: z - scale * m / (jnp.sqrt(v) + _EPS), z, m, v))
        return (z, m, v), ~finite

    zeros = jax.tree.map(jnp.zeros_like, z0)
    steps = jnp.arange(1, learning_rates.shape[0] + 1, dtype=learning_rates.dtype)
    (z, _, _), nonfinite = lax.scan(step, (z0, zeros, zeros), (steps, learning_rates))
    return z, jnp.sum(nonfinite)
