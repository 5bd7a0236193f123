"""The share of a refractive leapfrog step that the planes take (a benchmark measurement).

A leaf of :class:`~inference.kernels.RefractiveNUTS` drifts in a straight line and
meets every policy boundary and box wall on the way
(:mod:`inference.kernels.refractive.refraction`):
it searches the next plane (a Bellman sweep of the velocity and the crossing time of
every plane), refracts or reflects, and at a crossing updates the region's inverse
Jacobian (Sherman-Morrison). :func:`plane_time` times that leapfrog step against the
same step with the planes left out (a straight drift inside the start's region, the
same gradient), over the same number of steps from the same posterior draws, at the
fit's mean step size and with the draws' covariance (or variance) as the metric::

    plane_time_fraction = 1 - t_straight / t_refractive.

Both are timed once compiled, on one core, each the fastest of :data:`REPEATS` runs
(fewer once the runs have taken :data:`ONE_RUN_S`: at 1024 states one run takes
minutes), with their results materialised before the clock stops.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from numpyro.infer.hmc import momentum_generator
from numpyro.infer.hmc_util import IntegratorState

from inference.kernels import RefractiveNUTS
from inference.kernels.refractive.refraction import PiecewiseTarget, _apply, refractive_leapfrog
from inference.runtime.cores import single_threaded_blas
from inference.runtime.sampling import refractive_compiler_options
from inference.tuning.metric import Dense, Laplace
from inference.tuning.shrinkage import dense_factors

__all__ = ["PLANE_TIME_COLUMNS", "plane_time", "straight_leapfrog"]

PLANE_TIME_COLUMNS = ("leaf_time_us", "plane_time_fraction", "replay_events_per_leaf")
"""What :func:`plane_time` reports: the refractive leapfrog step's time (microseconds),
the fraction of it spent on the planes, and the plane events per step of the replay
(to compare with the fit's ``(refractions + reflections + wall_reflections) /
leapfrog_steps``)."""


#: runs of each replay, the fastest kept
REPEATS = 3
#: no further run once the runs of a replay have taken this long (seconds)
ONE_RUN_S = 5.0


def straight_leapfrog(target: PiecewiseTarget):
    """The leapfrog step of :func:`~inference.kernels.refractive.refraction.refractive_leapfrog`
    without planes.

    The drift is a straight line and the region stays the particle's: not a sampler,
    the timing baseline of :func:`plane_time`.
    """

    def update(step_size, inverse_mass, state):
        particle, momentum, _, grad = state
        momentum = momentum - 0.5 * step_size * grad
        velocity = _apply(inverse_mass, momentum)
        particle = particle._replace(values=particle.values + step_size * velocity)
        potential, grad = target.potential_and_grad(particle)
        momentum = momentum - 0.5 * step_size * grad
        return IntegratorState(particle, momentum, potential, grad)

    return update


def _replay(update, target, particles, momenta, step_size, inverse_mass, steps: int):
    """``(values [K, F], events [K])`` after ``steps`` leapfrog steps from each particle."""

    def trajectory(particle, momentum):
        potential, grad = target.potential_and_grad(particle)
        state = IntegratorState(particle, momentum, potential, grad)
        state = lax.fori_loop(0, steps, lambda _, s: update(step_size, inverse_mass, s), state)
        # the values keep the straight step's work live (its event count is always 0)
        return state.z.values, jnp.sum(state.z.counts[:3])

    # one trajectory after the other, as one chain runs its leaves
    return lax.map(lambda x: trajectory(*x), (particles, momenta))


def plane_time(post, *, trajectories: int = 32, steps: int = 64, seed: int = 0) -> dict:
    """``{column: value}`` of :data:`PLANE_TIME_COLUMNS` for a RefractiveNUTS fit.

    Args:
        post: the :class:`~inference.results.posterior.Posterior` of a ``RefractiveNUTS()`` fit.
        trajectories: how many posterior draws (spread over the chains' draws) to
            start from, each with its own momentum.
        steps: leapfrog steps from each.
        seed: for the momenta.
    """
    if not isinstance(post.kernel, RefractiveNUTS):
        raise ValueError(
            f"plane_time measures a RefractiveNUTS fit, got kernel {post.kernel.name!r}"
        )
    target = PiecewiseTarget(
        post.problem, post.demonstration, jacobian=post.parameterisation.posterior == "stated"
    )
    draws = np.asarray(post.samples["values"])
    draws = draws.reshape((-1, draws.shape[-1]))
    chosen = jnp.asarray(draws[np.linspace(0, len(draws) - 1, trajectories).astype(int)])
    if isinstance(post.metric, (Dense, Laplace)):
        inverse_mass = jnp.asarray(np.cov(draws.T), chosen.dtype)
        mass_sqrt = dense_factors(inverse_mass)[0]
    else:
        inverse_mass = jnp.asarray(draws.var(0), chosen.dtype)
        mass_sqrt = 1.0 / jnp.sqrt(inverse_mass)
    step_size = jnp.asarray(np.mean(post.stats["step_size"]), chosen.dtype)
    keys = jax.random.split(jax.random.key(seed), trajectories)
    momenta = jax.vmap(lambda v, k: momentum_generator(v, mass_sqrt, k))(chosen, keys)
    particles = jax.block_until_ready(jax.vmap(target.particle)(chosen))
    seconds = {}
    with single_threaded_blas():
        for name, update in (
            ("refractive", refractive_leapfrog(target, post.kernel.max_events)),
            ("straight", straight_leapfrog(target)),
        ):

            def replay(particles, momenta, update=update):
                return _replay(update, target, particles, momenta, step_size, inverse_mass, steps)

            # with the fit's own XLA options
            compiled = (
                jax.jit(replay).lower(particles, momenta).compile(refractive_compiler_options())
            )
            times = []
            while len(times) < REPEATS and sum(times) < ONE_RUN_S:
                began = time.perf_counter()
                values, events = jax.block_until_ready(compiled(particles, momenta))
                times.append(time.perf_counter() - began)
            seconds[name] = min(times)
            if name == "refractive":
                events_per_leaf = float(np.asarray(events).mean()) / steps
    return {
        "leaf_time_us": 1e6 * seconds["refractive"] / (trajectories * steps),
        "plane_time_fraction": 1.0 - seconds["straight"] / seconds["refractive"],
        "replay_events_per_leaf": events_per_leaf,
    }
