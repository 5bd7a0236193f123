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


@pytest.mark.slow
def test_goal_prior_runs_under_mcmc():
    from inference import MH, fit
    from models import Demonstration
    from models.worlds.gridworld import gridworld

    mdp = gridworld(2)
    demo = Demonstration(mdp, [0, 1, 2, 3], [2, 1, 2, 0])  # heading for cell 3
    post = fit(
        mdp,
        demo,
        goal_prior(4, scale=1.0, concentration=0.2),
        eta=10.0,
        kernel=MH(),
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


@pytest.mark.parametrize("num_states, scale, concentration", [(3, 1.0, 0.1), (4, 2.5, 0.7)])
@pytest.mark.slow
def test_goal_prior_density_is_the_scaled_dirichlet(num_states, scale, concentration):
    """``log p(r) = log Dirichlet(r / scale) - (S - 1) log(scale)``, one number per draw."""
    from scipy.stats import dirichlet

    prior = goal_prior(num_states, scale=scale, concentration=concentration)
    draws = np.asarray(prior.sample(jax.random.key(1), (5,)), dtype=np.float64)
    draws = scale * draws / draws.sum(-1, keepdims=True)  # exactly on the scaled simplex
    logp = np.asarray(prior.log_prob(jnp.asarray(draws)))
    assert logp.shape == (5,)
    alpha = np.full(num_states, concentration)
    expected = [dirichlet.logpdf(w, alpha) for w in draws / scale]
    expected = np.asarray(expected) - (num_states - 1) * np.log(scale)
    np.testing.assert_allclose(logp, expected, rtol=1e-10)
    assert prior.log_prob(jnp.asarray(draws[0])).shape == ()


def test_goal_prior_in_a_model_has_a_scalar_log_density():
    import numpyro
    from numpyro.infer.util import log_density, potential_energy

    scale = 2.0
    prior = goal_prior(3, scale=scale, concentration=0.5)

    def model():
        numpyro.sample("r", prior)

    r = jnp.array([0.5, 1.2, 0.3])
    logp, _ = log_density(model, (), {}, {"r": r})
    expected = dist.Dirichlet(jnp.full(3, 0.5)).log_prob(r / scale) - 2 * np.log(scale)
    assert jnp.shape(logp) == ()
    np.testing.assert_allclose(logp, expected, rtol=1e-10)
    # In the sampler's unconstrained space the scale cancels: U(z) is minus the log
    # Dirichlet density of w = stick_breaking(z) plus its Jacobian, for any scale.
    z = jnp.array([0.3, -0.4])
    stick = dist.transforms.StickBreakingTransform()
    w = stick(z)
    expected_u = -(dist.Dirichlet(jnp.full(3, 0.5)).log_prob(w) + stick.log_abs_det_jacobian(z, w))
    u = potential_energy(model, (), {}, {"r": z})
    np.testing.assert_allclose(u, expected_u, rtol=1e-10)


def test_prior_parameters_are_default_floats():
    """Integer parameters would be int32 leaves and retrace a jitted function given floats."""
    for prior in (uniform_box(-2, 2), normal(0, 1), dist.Laplace(jnp.arange(3), 1)):
        leaves = jax.tree.leaves(prior_for_shape(prior, (3,)))
        assert leaves and all(jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) for x in leaves)
        assert all(jnp.asarray(x).dtype == jnp.result_type(float) for x in leaves)
    prior = prior_for_shape(uniform_box(-2, 2), (3,))
    np.testing.assert_allclose(prior.log_prob(jnp.zeros(3)), -3 * np.log(4.0))
    assert all(isinstance(x, jax.Array) for x in jax.tree.leaves(goal_prior(3)))
