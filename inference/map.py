"""Maximum a posteriori rewards by gradient ascent with several restarts.

The paper selects the MAP reward. The objective is the log joint density in the
*constrained* space, ``log p(theta) + log L_r(H)``, with no Jacobian term. With a
box prior (the paper's uniform) the MAP often lies on the boundary, which a
sigmoid reparameterisation only approaches asymptotically; box-constrained sites
are therefore optimised by projected Adam (clip to the box after every step), and
other sites on unconstrained ``z`` with ``theta = T(z)`` for the bijection ``T``
onto the prior's support. Everything is a pure JAX function: ``jit`` it, and
``vmap`` it over a batch of observed action arrays to fit many demonstrations at once.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from numpyro.distributions.transforms import biject_to

from models.birl import BIRLProblem
from models.priors import box_bounds

__all__ = ["MAPResult", "find_map"]

_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-8


class MAPResult(NamedTuple):
    """Best point found over the restarts."""

    params: dict
    """Constrained parameters: ``{site: value}`` (``reward`` or ``theta``, ``eta``)."""
    log_joint: jax.Array
    """``log p(params, H)`` at ``params``."""
    restart_log_joints: jax.Array
    """``[num_restarts]`` final log joint of every restart."""
    nonfinite_steps: jax.Array
    """``[num_restarts]`` steps whose gradient had NaN/inf entries (zeroed): a stalled
    search shows up here instead of passing silently."""


class _Site(NamedTuple):
    """How one site is optimised: ``constrain(z)`` and a projection after each step."""

    constrain: object
    project: object
    initial: object  # (key, shape) -> z


def _site(support) -> _Site:
    box = box_bounds(support)
    if box is not None:
        low, high = box

        def initial(key, shape):
            return jax.random.uniform(key, shape, minval=low, maxval=high)

        return _Site(lambda z: z, lambda z: jnp.clip(z, low, high), initial)
    transform = biject_to(support)

    def initial(key, shape):
        # uniform on (-2, 2) in unconstrained space, as ``init_to_uniform``
        shape = transform.inverse_shape(shape)
        return jax.random.uniform(key, shape, minval=-2.0, maxval=2.0)

    return _Site(transform, lambda z: z, initial)


def _sites(problem: BIRLProblem) -> dict:
    sites = {problem.param_site: _site(problem.prior.support)}
    if problem.latent_eta:
        sites["eta"] = _site(problem.eta_prior.support)
    return sites


def _initial(key, problem: BIRLProblem, sites: dict, num_restarts: int) -> dict:
    """Restart points: uniform in the box, or on ``(-2, 2)`` in unconstrained space."""
    shapes = {problem.param_site: problem.reward_model.param_shape}
    if problem.latent_eta:
        shapes["eta"] = ()
    keys = jax.random.split(key, len(shapes))
    return {
        name: sites[name].initial(sub, (num_restarts, *shape))
        for sub, (name, shape) in zip(keys, sorted(shapes.items()))
    }


def find_map(
    problem: BIRLProblem,
    key,
    *,
    num_restarts: int = 8,
    num_steps: int = 500,
    learning_rate: float = 0.05,
    actions=None,
    states=None,
) -> MAPResult:
    """MAP estimate of the reward (and ``eta`` when latent) by Adam from several starts.

    Args:
        problem: the posterior to maximise.
        key: PRNG key for the restart points.
        num_restarts: independent starts; the best final point is returned.
        num_steps: Adam steps per start.
        learning_rate: Adam step size (in the box, or in unconstrained space).
        actions, states: ``[n]`` pairs replacing the demonstration's (vmap over them to
            fit many demonstrations at once; see :func:`inference.fit_batch`).

    Returns:
        a :class:`MAPResult`.
    """
    sites = _sites(problem)

    def constrain(z):
        return {name: sites[name].constrain(value) for name, value in z.items()}

    def loss(z):
        return -problem.log_joint(constrain(z), actions=actions, states=states)

    def run_one(z0):
        # Adam (Kingma & Ba) written out: a projection step must follow every update
        def step(carry, t):
            z, m, v = carry
            value, grad = jax.value_and_grad(loss)(z)
            # a NaN gradient (e.g. at a non-finite start) would poison the moments
            finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grad)]))
            grad = jax.tree.map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grad)
            m = jax.tree.map(lambda m, g: _BETA1 * m + (1 - _BETA1) * g, m, grad)
            v = jax.tree.map(lambda v, g: _BETA2 * v + (1 - _BETA2) * g**2, v, grad)
            scale = learning_rate * jnp.sqrt(1 - _BETA2**t) / (1 - _BETA1**t)
            z = {
                name: sites[name].project(z[name] - scale * m[name] / (jnp.sqrt(v[name]) + _EPS))
                for name in z
            }
            return (z, m, v), ~finite

        zeros = jax.tree.map(jnp.zeros_like, z0)
        steps = jnp.arange(1, num_steps + 1, dtype=jnp.result_type(float))
        (z, _, _), nonfinite = lax.scan(step, (z0, zeros, zeros), steps)
        return z, -loss(z), jnp.sum(nonfinite)

    z0 = _initial(key, problem, sites, num_restarts)
    z_final, log_joints, nonfinite = jax.vmap(run_one)(z0)
    log_joints = jnp.where(jnp.isnan(log_joints), -jnp.inf, log_joints)
    best = jnp.argmax(log_joints)
    params = constrain(jax.tree.map(lambda v: v[best], z_final))
    return MAPResult(params, log_joints[best], log_joints, nonfinite)
