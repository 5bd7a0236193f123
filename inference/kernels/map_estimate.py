"""Maximum a posteriori rewards by gradient ascent with several restarts.

The paper selects the MAP reward. The objective is the log joint density in the
*constrained* space, ``log p(theta) + log L_r(H)``, with no Jacobian term. With a
box prior (the paper's uniform) the MAP often lies on the boundary, which a
sigmoid reparameterisation only approaches asymptotically; box-constrained sites
are therefore optimised by projected Adam (clip to the box after every step), and
other sites on unconstrained ``z`` with ``theta = T(z)`` for the bijection ``T``
onto the prior's support. Everything is a pure JAX function of the problem and the
demonstration (both pytrees): ``jit`` it, and ``vmap`` it over a batch of
demonstrations to fit many at once (:func:`inference.fit_batch`).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from numpyro.distributions.transforms import biject_to

from inference.tuning.adam import adam, cosine_rates
from models.birl import BIRLProblem
from models.demonstration import Demonstration
from models.planning import value_iteration
from models.priors import box_bounds
from models.value_space import (
    check_value_space,
    full_values,
    q_from_values,
    value_space_free_states,
    value_space_model,
)

__all__ = ["MAPResult", "find_map", "find_value_space_map"]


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


def _project(sites: dict, z: dict) -> dict:
    return {name: sites[name].project(value) for name, value in z.items()}


def _best_restart(z_final: dict, log_joints):
    """``(z of the best restart, log joints with NaN as -inf, its index)``."""
    log_joints = jnp.where(jnp.isnan(log_joints), -jnp.inf, log_joints)
    best = jnp.argmax(log_joints)
    return jax.tree.map(lambda v: v[best], z_final), log_joints, best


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
    demonstration: Demonstration,
    key,
    *,
    num_restarts: int = 8,
    num_steps: int = 500,
    learning_rate: float = 0.05,
) -> MAPResult:
    """MAP estimate of the reward (and ``eta`` when latent) by Adam from several starts.

    Args:
        problem: the posterior to maximise.
        demonstration: the observed pairs.
        key: PRNG key for the restart points.
        num_restarts: independent starts; the best final point is returned.
        num_steps: Adam steps per start.
        learning_rate: Adam step size (in the box, or in unconstrained space).

    Returns:
        a :class:`MAPResult`.
    """
    sites = _sites(problem)

    def constrain(z):
        return {name: sites[name].constrain(value) for name, value in z.items()}

    def loss(z):
        return -problem.log_joint(constrain(z), demonstration)

    def run_one(z0):
        rates = jnp.full(num_steps, learning_rate, dtype=jnp.result_type(float))
        z, nonfinite = adam(loss, z0, rates, partial(_project, sites))
        return z, -loss(z), nonfinite

    z0 = _initial(key, problem, sites, num_restarts)
    z_final, log_joints, nonfinite = jax.vmap(run_one)(z0)
    z_best, log_joints, best = _best_restart(z_final, log_joints)
    return MAPResult(constrain(z_best), log_joints[best], log_joints, nonfinite)


def find_value_space_map(
    problem: BIRLProblem,
    demonstration: Demonstration,
    key,
    *,
    num_restarts: int = 8,
    num_steps: int = 4000,
    learning_rate: float = 0.3,
) -> MAPResult:
    """The same MAP as :func:`find_map`, searched over the optimal values ``V``.

    ``r = g(V)`` (:mod:`models.value_space`) is a bijection, and the MAP objective
    has no Jacobian term, so the ``V`` that maximises ``log p(g(V), H)`` gives the
    reward that maximises ``log p(r, H)``: the reward MAP, found without value
    iteration inside the loop (one Bellman sweep per gradient instead of a solve).
    State rewards and unbounded priors only (``check_value_space``).

    Each restart starts at the optimal values of a reward drawn as in
    :func:`find_map`; the Adam step size decays from ``learning_rate`` to 1% of it
    on a cosine, so that the last steps settle instead of oscillating at the
    scale of the step. The defaults reach the reward-space search's optimum on the
    10,001-state ValueWalk gridworld (log joint within 0.01; 2000 steps stop 0.15
    short) in a sixth of its time.

    Returns:
        a :class:`MAPResult` in reward space (``params`` holds the reward
        parameters, and ``eta`` when latent).
    """
    from numpyro.infer.util import log_density

    if not isinstance(problem.mdp.probs, jax.core.Tracer):  # traced: fit checked it
        check_value_space(problem)
    sites = _sites(problem)
    free_states = value_space_free_states(problem)
    kind, soft_temperature = problem.backup

    def loss(z):
        params = {"values": z["values"]}
        if problem.latent_eta:
            params["eta"] = sites["eta"].constrain(z["eta"])
        log_joint, _ = log_density(
            value_space_model, (problem, demonstration), {"posterior": "valuewalk"}, params
        )
        return -log_joint

    def start(theta):
        values = value_iteration(problem.mdp, problem.reward(theta), **problem.planning).values
        return values if free_states is None else values[free_states]

    z0 = _initial(key, problem, sites, num_restarts)
    z0["values"] = jax.vmap(start)(z0.pop(problem.param_site))
    rates = cosine_rates(learning_rate, num_steps)

    def run_one(z):
        z, nonfinite = adam(loss, z, rates, lambda z: z)
        return z, -loss(z), nonfinite

    z_final, log_joints, nonfinite = jax.vmap(run_one)(z0)
    z_best, log_joints, best = _best_restart(z_final, log_joints)
    reward, _ = q_from_values(
        problem.mdp, full_values(problem, z_best["values"]), kind, soft_temperature
    )
    params = {problem.param_site: reward if free_states is None else reward[free_states]}
    if problem.latent_eta:
        params["eta"] = sites["eta"].constrain(z_best["eta"])
    return MAPResult(params, log_joints[best], log_joints, nonfinite)


#: Adam steps of the short MAP search that places a warm start's reference
WARM_START_MAP_STEPS = 200


def warm_start_reference(problem: BIRLProblem, demonstration: Demonstration, key):
    """``[*P]`` the reference point of ``problem.warm_start``: a short MAP search.

    One start, :data:`WARM_START_MAP_STEPS` Adam steps: the reference needs to be
    near the posterior's bulk, not at its mode, since it changes the cost of each
    value iteration and not its answer.
    """
    found = find_map(problem, demonstration, key, num_restarts=1, num_steps=WARM_START_MAP_STEPS)
    return jax.lax.stop_gradient(found.params[problem.param_site])
