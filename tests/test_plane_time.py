"""The benchmark's share of a refractive leapfrog step spent on the planes."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import random_mdp_arrays
from numpyro.infer.hmc_util import IntegratorState

from experiments.plane_time import PLANE_TIME_COLUMNS, plane_time, straight_leapfrog
from inference import NUTS, RefractiveNUTS, Values, fit
from inference.kernels.refractive.refraction import PiecewiseTarget, refractive_leapfrog
from models import MDP, BIRLProblem, Demonstration
from models.planning import value_iteration


def _target():
    rng = np.random.default_rng(5)
    mdp = MDP(random_mdp_arrays(rng, 4, 3, sparsity=0.4), 0.9)
    demo = Demonstration(mdp, rng.integers(0, 4, 10), rng.integers(0, 3, 10))
    target = PiecewiseTarget(BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0), demo)
    start = value_iteration(mdp, jnp.asarray(rng.uniform(-0.5, 0.5, 4))).values
    return target, start, jnp.asarray(rng.normal(size=4))


@pytest.mark.slow
def test_the_straight_step_is_the_refractive_one_until_a_plane_is_met():
    target, start, momentum = _target()
    inverse_mass = jnp.ones(4)

    def after(update, step_size):
        particle = target.particle(start)
        state = IntegratorState(particle, momentum, *target.potential_and_grad(particle))
        state = jax.lax.fori_loop(0, 5, lambda _, s: update(step_size, inverse_mass, s), state)
        return state.z, state.r

    # both step sizes in one program per step (one compilation each)
    sizes = jnp.array([1e-4, 1.0])
    refracted, p_refracted = jax.jit(
        jax.vmap(lambda h: after(refractive_leapfrog(target, 1000), h))
    )(sizes)
    straight, p_straight = jax.jit(jax.vmap(lambda h: after(straight_leapfrog(target), h)))(sizes)
    met = np.asarray(refracted.counts[:, :3].sum(-1))
    # no plane within 5e-4 of a drift: the same step
    assert met[0] == 0
    np.testing.assert_allclose(refracted.values[0], straight.values[0], rtol=1e-12)
    np.testing.assert_allclose(p_refracted[0], p_straight[0], rtol=1e-12)
    # planes were met, and the straight step went through them
    assert met[1] > 0
    assert not np.allclose(refracted.values[1], straight.values[1])


@pytest.mark.slow  # a fit and two replays compile: about 20 s
def test_plane_time_of_a_refractive_fit():
    target, _, _ = _target()
    mdp, demo = target.mdp, target.demonstration
    post = fit(
        mdp,
        demo,
        kernel=RefractiveNUTS(),
        parameterisation=Values(),
        num_warmup=50,
        num_samples=50,
        seed=0,
        prior=dist.Normal(0.0, 1.0),
        eta=1.0,
    )
    measured = plane_time(post, trajectories=4, steps=8)
    assert set(measured) == set(PLANE_TIME_COLUMNS)
    assert measured["leaf_time_us"] > 0 and measured["plane_time_fraction"] < 1
    fit_rate = np.mean(post.stats["refractions"] + post.stats["reflections"]) / np.mean(
        post.stats["num_steps"]
    )
    assert measured["replay_events_per_leaf"] > 0 and fit_rate > 0
    other = fit(mdp, demo, kernel=NUTS(), num_warmup=10, num_samples=10, seed=0)
    with pytest.raises(ValueError, match="RefractiveNUTS fit"):
        plane_time(other)
