"""Priors: shape handling and the goal prior."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from models.priors import goal_prior, laplace, normal, prior_for_shape, uniform_box


def test_scalar_prior_means_iid_components():
    prior = prior_for_shape(dist.Normal(0.0, 2.0), (4,))
    assert prior.event_shape == (4,) and prior.batch_shape == ()
    x = jnp.array([0.1, -0.3, 1.0, 2.0])
    expected = np.sum(-0.5 * (np.asarray(x) / 2.0) ** 2 - np.log(2.0 * np.sqrt(2 * np.pi)))
    np.testing.assert_allclose(prior.log_prob(x), expected, rtol=1e-12)


def test_broadcastable_prior_keeps_per_component_parameters():
    prior = prior_for_shape(dist.Normal(jnp.arange(3.0), 1.0), (3,))
    np.testing.assert_allclose(prior.mean, [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="does not broadcast"):
        prior_for_shape(dist.Normal(jnp.zeros(2), 1.0), (3,))
    with pytest.raises(ValueError, match="event shape"):
        prior_for_shape(dist.Dirichlet(jnp.ones(2)), (3,))
    with pytest.raises(ValueError, match="numpyro Distribution"):
        prior_for_shape("uniform", (3,))


def test_ready_made_priors_validate():
    assert uniform_box(-2.0, 3.0).low == -2.0
    with pytest.raises(ValueError, match="low < high"):
        uniform_box(1.0, 1.0)
    with pytest.raises(ValueError, match="scale > 0"):
        normal(0.0, 0.0)
    with pytest.raises(ValueError, match="scale > 0"):
        laplace(0.0, -1.0)


def test_goal_prior_puts_the_mass_on_one_state():
    prior = goal_prior(5, scale=2.0, concentration=0.05)
    draws = np.asarray(prior.sample(jax.random.key(0), (4000,)))
    np.testing.assert_allclose(draws.sum(-1), 2.0, rtol=1e-5)
    top = draws.max(-1) / 2.0
    assert np.mean(top > 0.9) > 0.6  # mostly all of the reward on a single state
    winners = np.bincount(draws.argmax(-1), minlength=5) / 4000
    np.testing.assert_allclose(winners, 0.2, atol=0.03)  # which state is uniform
    assert prior_for_shape(prior, (5,)) is prior


def test_goal_prior_runs_under_mcmc():
    from inference import fit
    from models import Demonstration
    from models.worlds.gridworld import gridworld

    mdp = gridworld(2)
    demo = Demonstration(mdp, [0, 1, 2, 3], [2, 1, 2, 0])  # heading for cell 3
    post = fit(
        mdp,
        demo,
        goal_prior(4, scale=1.0, concentration=0.2),
        eta=10.0,
        method="mh",
        num_warmup=1000,
        num_samples=2000,
        num_chains=2,
        seed=0,
    )
    rewards = post.reward_samples()
    np.testing.assert_allclose(rewards.sum(-1), 1.0, rtol=1e-6)
    assert np.argmax(rewards.mean(0)) == 3


def test_box_bounds():
    from models.priors import box_bounds

    low, high = box_bounds(prior_for_shape(uniform_box(-2.0, 3.0), (4,)).support)
    assert (float(low), float(high)) == (-2.0, 3.0)
    assert box_bounds(prior_for_shape(normal(), (4,)).support) is None
    assert box_bounds(dist.Gamma(2.0, 1.0).support) is None  # bounded below only
