"""The value-space parameterisation samples the same reward posterior."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import (
    assert_draws_agree,
    mean_and_mcse,
    random_mdp_arrays,
    three_state_exact_posterior,
)

from inference import MAP, NUTS, PolicyWalk, Rewards, Values, fit
from models import MDP, Demonstration
from models.planning import value_iteration
from models.value_space import log_abs_det_jacobian, q_from_values, reward_from_values

# a component outside Z MCSE of its exact value has probability 6.3e-5 (two-sided), so an
# assertion over at most six components (three means and three sds) fails wrongly at most
# 3.8e-4 of the time, whatever their correlation (the union bound)
Z = 4.0


@pytest.mark.parametrize("backup_kind", ["hard", "soft"])
def test_values_to_reward_inverts_value_iteration(rng, backup_kind):
    mdp = MDP(random_mdp_arrays(rng, 6, 3), 0.9)
    reward = rng.normal(size=6)
    sol = value_iteration(mdp, reward, backup_kind=backup_kind)
    recovered, q = q_from_values(mdp, sol.values, backup_kind)
    np.testing.assert_allclose(recovered, reward, atol=1e-8)
    np.testing.assert_allclose(q, sol.q_values, atol=1e-8)


@pytest.mark.parametrize("backup_kind", ["hard", "soft"])
def test_jacobian_matches_autodiff(rng, backup_kind):
    mdp = MDP(random_mdp_arrays(rng, 5, 2), 0.8)
    values = jnp.asarray(rng.normal(size=5))
    jac = jax.jacfwd(lambda v: reward_from_values(mdp, v, backup_kind))(values)
    expected = np.linalg.slogdet(np.asarray(jac))
    assert expected[0] > 0
    np.testing.assert_allclose(
        log_abs_det_jacobian(mdp, values, backup_kind), expected[1], rtol=1e-10
    )


@pytest.mark.slow
def test_value_space_nuts_matches_exact_posterior():
    """3 states, Normal(0, 1) prior: exact moments by a grid over [-5, 5]^3."""
    mdp, demo, prior, exact_mean, exact_mean_no_jacobian = three_state_exact_posterior()
    assert np.max(np.abs(exact_mean - exact_mean_no_jacobian)) > 0.05  # a real difference
    post = fit(
        mdp,
        demo,
        prior,
        eta=1.0,
        kernel=NUTS(),
        parameterisation=Values(),
        num_warmup=1000,
        num_samples=4000,
        num_chains=2,
        seed=0,
    )
    assert post.diagnostics().max_rhat < 1.01
    assert_matches(post, exact_mean)
    biased = fit(
        mdp,
        demo,
        prior,
        eta=1.0,
        kernel=NUTS(),
        parameterisation=Values(posterior="valuewalk"),
        num_warmup=500,
        num_samples=2000,
        num_chains=2,
        seed=0,
    )
    assert_matches(biased, exact_mean_no_jacobian)


@pytest.mark.slow
def test_reward_space_without_value_jacobian_matches_value_space():
    """``Rewards(posterior="valuewalk")``: the grid mean of p(r | H) / det(I - gamma P_pi)."""
    mdp, demo, prior, _, exact_mean_no_jacobian = three_state_exact_posterior()
    post = fit(
        mdp,
        demo,
        prior,
        eta=1.0,
        parameterisation=Rewards(posterior="valuewalk"),
        num_warmup=500,
        num_samples=2000,
        num_chains=2,
        seed=5,
    )
    assert post.diagnostics().max_rhat < 1.01
    assert_matches(post, exact_mean_no_jacobian)
    with pytest.raises(ValueError, match="'valuewalk' is not available with MAP"):
        fit(mdp, demo, prior, kernel=MAP(), parameterisation=Rewards(posterior="valuewalk"))
    with pytest.raises(ValueError, match="'valuewalk' is not available with PolicyWalk"):
        fit(mdp, demo, prior, kernel=PolicyWalk(), parameterisation=Rewards(posterior="valuewalk"))


def assert_matches(post, exact_mean):
    estimate, mcse = mean_and_mcse(post.samples["reward"])
    # 2e-3: the grid's truncation and quadrature error
    assert np.all(np.abs(estimate - exact_mean) <= Z * mcse + 2e-3), (estimate, exact_mean)


def _three_state_normal_problem(eta_prior=None):
    from models import BIRLProblem

    mdp = MDP(
        np.array(
            [
                [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
                [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
            ]
        ),
        0.9,
    )
    demo = Demonstration(mdp, states=[0, 1, 1, 2, 0], actions=[1, 1, 1, 0, 1])
    eta = None if eta_prior is not None else 2.0
    return BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=eta, eta_prior=eta_prior), demo


@pytest.mark.slow
def test_value_space_map_finds_the_grid_maximum():
    """Searching over V finds the reward MAP: at least the best of a 61^3 reward grid."""
    problem, demo = _three_state_normal_problem()
    post = fit(problem, demo, kernel=MAP(), parameterisation=Values(), seed=0)
    axis = np.linspace(-3.0, 3.0, 61)
    mesh = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    log_joint = np.asarray(
        jax.jit(jax.vmap(lambda r: problem.log_joint({"reward": r}, demo)))(mesh)
    )
    found = float(problem.log_joint(post.map_params(), demo))
    assert found >= log_joint.max() - 1e-4
    np.testing.assert_allclose(post.map_reward(), mesh[np.argmax(log_joint)], atol=0.1)


@pytest.mark.slow
def test_value_space_map_agrees_with_the_reward_space_search():
    """Latent eta too: both searches reach the same log joint and the same optimum."""
    problem, demo = _three_state_normal_problem(eta_prior=dist.Gamma(2.0, 1.0))
    from inference.kernels.map_estimate import find_map, find_value_space_map

    key = jax.random.key(1)
    on_rewards = jax.jit(lambda k: find_map(problem, demo, k, num_steps=3000))(key)
    on_values = jax.jit(lambda k: find_value_space_map(problem, demo, k))(key)
    np.testing.assert_allclose(float(on_values.log_joint), float(on_rewards.log_joint), atol=1e-3)
    np.testing.assert_allclose(
        float(problem.log_joint(on_values.params, demo)), float(on_values.log_joint), atol=1e-4
    )
    for site in ("reward", "eta"):
        np.testing.assert_allclose(on_values.params[site], on_rewards.params[site], atol=0.02)


def test_value_space_rejects_what_it_cannot_do():
    # the actions differ (a state reward must be able to tell them apart)
    mdp = MDP(np.array([[[0.5, 0.5], [0.5, 0.5]], [[0.9, 0.1], [0.1, 0.9]]]), 0.5)
    demo = Demonstration(mdp, [0], [1])
    with pytest.raises(ValueError, match="unbounded support"):
        fit(mdp, demo, dist.Uniform(-1.0, 1.0), parameterisation=Values())
    with pytest.raises(ValueError, match="PolicyWalk samples Rewards, not Values"):
        fit(mdp, demo, dist.Normal(0.0, 1.0), kernel=PolicyWalk(), parameterisation=Values())
    with pytest.raises(ValueError, match="unbounded support"):
        fit(mdp, demo, dist.Uniform(-1.0, 1.0), kernel=MAP(), parameterisation=Values())
    from models import StateActionReward

    with pytest.raises(ValueError, match="state reward"):
        fit(
            mdp,
            demo,
            dist.Normal(0.0, 1.0),
            reward_model=StateActionReward(2, 2),
            parameterisation=Values(),
        )
    with pytest.raises(ValueError, match="state reward"):  # the same check on rewards
        fit(
            mdp,
            demo,
            dist.Normal(0.0, 1.0),
            reward_model=StateActionReward(2, 2),
            parameterisation=Rewards(posterior="valuewalk"),
        )


@pytest.mark.slow
def test_partial_reward_with_absorbing_state_in_value_space():
    """Fixed absorbing reward: value-space and reward-space NUTS agree within MCSE."""
    from models import PartialStateReward
    from models.worlds.gridworld import gridworld

    mdp = gridworld(2, absorbing_goal=1, discount=0.9)  # 4 cells + absorbing state 4
    demo = Demonstration(mdp, [0, 0, 2, 3, 1], [2, 2, 3, 3, 0])
    model = PartialStateReward(5, {4: 0.0})
    kwargs = dict(eta=1.0, reward_model=model, num_warmup=500, num_samples=2000, num_chains=2)
    prior = dist.Normal(0.0, 3.0)
    by_values = fit(mdp, demo, prior, parameterisation=Values(), seed=0, **kwargs)
    by_reward = fit(mdp, demo, prior, seed=1, **kwargs)
    assert np.all(by_values.reward_samples()[:, 4] == 0.0)
    assert_draws_agree(by_values.samples["theta"], by_reward.samples["theta"], sds=False)
    with pytest.raises(ValueError, match="absorbing"):
        fit(
            mdp,
            demo,
            prior,
            reward_model=PartialStateReward(5, {0: 0.0}),
            parameterisation=Values(),
        )
