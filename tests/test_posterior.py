"""Posterior correctness against exact integration over a grid (3 states, 2 actions).

Every sampler is compared with the exact posterior mean; the tolerance is
``Z * MCSE`` with MCSE from the chains' effective sample size (ArviZ), plus the
quadrature error of the grid, which is orders of magnitude smaller.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import mean_and_mcse

from inference import MAP, MH, NUTS, ConvergenceWarning, PolicyWalk, fit
from models import MDP, BIRLProblem, Demonstration

# |N(0, 1)| > 4 has probability 6e-5: no false alarms over the few dozen comparisons
Z = 4.0

TRANSITIONS = np.array(
    [
        [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
        [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
    ]
)
ETA = 2.0


@pytest.fixture(scope="module")
def problem():
    mdp = MDP(TRANSITIONS, discount=0.9)
    return BIRLProblem(mdp, dist.Uniform(-1.0, 1.0), eta=ETA)


@pytest.fixture(scope="module")
def demo(problem):
    return Demonstration(problem.mdp, states=[0, 1, 1, 2], actions=[1, 1, 1, 0])


def grid_moments(problem, demo, axis_points):
    """Exact posterior mean and sd by summing the density over a product grid."""
    mesh = np.stack(np.meshgrid(*[axis_points] * 3, indexing="ij"), -1).reshape(-1, 3)
    log_joint = jax.jit(jax.vmap(lambda r: problem.log_joint({"reward": r}, demo)))
    logp = np.concatenate([np.asarray(log_joint(jnp.asarray(c))) for c in np.array_split(mesh, 8)])
    weights = np.exp(logp - logp.max())
    weights /= weights.sum()
    mean = weights @ mesh
    sd = np.sqrt(weights @ (mesh - mean) ** 2)
    return mean, sd, mesh[np.argmax(logp)], logp.max()


@pytest.fixture(scope="module")
def exact(problem, demo):
    """Midpoint rule on 60^3 cells; the 40^3 rule bounds its quadrature error."""
    fine = grid_moments(problem, demo, -1 + (np.arange(60) + 0.5) / 30)
    coarse = grid_moments(problem, demo, -1 + (np.arange(40) + 0.5) / 20)
    quadrature_error = np.abs(fine[0] - coarse[0])
    return fine[0], fine[1], quadrature_error


def assert_mean_matches(post, mean, quadrature_error):
    estimate, mcse = mean_and_mcse(post.samples["reward"])
    tolerance = Z * mcse + quadrature_error
    assert np.all(np.abs(estimate - mean) <= tolerance), (estimate, mean, tolerance)


@pytest.mark.slow
def test_grid_is_fine_enough(exact):
    mean, sd, quadrature_error = exact
    assert np.all(quadrature_error < 2e-3)
    assert np.all(sd > 0.3)  # a broad posterior: the test is not about a point mass


@pytest.mark.slow
def test_nuts_matches_exact_posterior(problem, demo, exact):
    post = fit(
        problem.mdp,
        demo,
        dist.Uniform(-1.0, 1.0),
        eta=ETA,
        kernel=NUTS(),
        num_warmup=500,
        num_samples=2000,
        num_chains=2,
        seed=1,
    )
    diagnostics = post.diagnostics()
    assert diagnostics.max_rhat < 1.01 and diagnostics.num_divergences == 0
    assert_mean_matches(post, exact[0], exact[2])
    sd = post.reward_samples().std(0)
    np.testing.assert_allclose(sd, exact[1], rtol=0.1)


@pytest.mark.slow
def test_mh_matches_exact_posterior(problem, demo, exact):
    post = fit(
        problem.mdp,
        demo,
        dist.Uniform(-1.0, 1.0),
        eta=ETA,
        kernel=MH(),
        num_warmup=2000,
        num_samples=20000,
        num_chains=2,
        seed=2,
    )
    diagnostics = post.diagnostics()
    assert diagnostics.max_rhat < 1.01
    assert 0.1 < diagnostics.accept_rate < 0.6
    assert_mean_matches(post, exact[0], exact[2])


@pytest.mark.slow
def test_policywalk_matches_exact_lattice_posterior(problem, demo):
    """PolicyWalk samples the posterior on its lattice; that is computed exactly."""
    step = 0.25
    centres = -1 + step * (np.arange(8) + 0.5)
    lattice_mean, _, _, _ = grid_moments(problem, demo, centres)
    post = fit(
        problem.mdp,
        demo,
        dist.Uniform(-1.0, 1.0),
        eta=ETA,
        kernel=PolicyWalk(step_size=step),
        num_warmup=500,
        num_samples=6000,
        num_chains=2,
        seed=3,
    )
    draws = post.reward_samples()
    on_lattice = np.abs((draws + 1) / step - 0.5 - np.round((draws + 1) / step - 0.5))
    assert on_lattice.max() < 1e-9
    assert post.diagnostics().max_rhat < 1.01
    assert_mean_matches(post, lattice_mean, 0.0)


def test_map_finds_the_grid_maximum(problem, demo):
    post = fit(
        problem.mdp,
        demo,
        dist.Uniform(-1.0, 1.0),
        eta=ETA,
        kernel=MAP(num_restarts=8, num_steps=1000),
        seed=0,
    )
    best = post.map_params()
    _, _, grid_best, grid_max = grid_moments(problem, demo, np.linspace(-1, 1, 41))
    assert float(problem.log_joint(best, demo)) >= grid_max - 1e-3
    np.testing.assert_allclose(post.map_reward(), grid_best, atol=0.1)


def test_log_joint_matches_numpyro_log_density(problem, demo):
    from numpyro.infer.util import log_density

    from models.birl import birl_model

    reward = jnp.array([0.3, -0.2, 0.7])
    expected, _ = log_density(birl_model, (problem, demo), {}, {"reward": reward})
    np.testing.assert_allclose(problem.log_joint({"reward": reward}, demo), expected, rtol=1e-12)


@pytest.mark.slow
def test_same_seed_same_draws(problem, demo):
    kwargs = dict(eta=ETA, num_warmup=50, num_samples=50, num_chains=2)
    for kernel in (NUTS(), MH(), PolicyWalk()):
        a = fit(problem.mdp, demo, kernel=kernel, seed=7, **kwargs)
        b = fit(problem.mdp, demo, kernel=kernel, seed=7, **kwargs)
        np.testing.assert_array_equal(a.reward_samples(), b.reward_samples())
    c = fit(problem.mdp, demo, kernel=kernel, seed=8, **kwargs)
    assert not np.array_equal(a.reward_samples(), c.reward_samples())


@pytest.mark.slow
def test_idata_and_diagnostics(problem, demo):
    post = fit(
        problem.mdp,
        demo,
        eta=ETA,
        kernel=NUTS(),
        num_warmup=20,
        num_samples=30,
        num_chains=2,
        seed=0,
    )
    ll = post.idata["log_likelihood"]["actions"]
    assert ll.shape == (2, 30, 4)
    assert "diverging" in post.idata["sample_stats"]
    with pytest.warns(ConvergenceWarning, match="ESS"):
        post.diagnostics()
    # the plate's pointwise log-likelihood is the Boltzmann log-probability
    draw = {"reward": jnp.asarray(post.samples["reward"][0, 0])}
    np.testing.assert_allclose(
        np.asarray(ll[0, 0]), problem.pointwise_log_likelihood(draw, demo), rtol=1e-10
    )


@pytest.mark.slow
def test_batched_map_gradients_stay_finite():
    """jit(vmap) over many demonstrations: no step may see a non-finite gradient."""
    from inference import find_map
    from models.worlds.gridworld import gridworld

    mdp = gridworld(3)
    problem = BIRLProblem(mdp, dist.Uniform(-1.0, 1.0), eta=2.0)
    actions = np.asarray(jax.random.randint(jax.random.key(0), (64, 9), 0, 5))
    demos = [Demonstration(mdp, np.arange(9), a) for a in actions]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *demos)
    batched = jax.jit(
        jax.vmap(lambda d: find_map(problem, d, jax.random.key(1), num_restarts=2, num_steps=20))
    )
    result = batched(stacked)
    assert result.log_joint.shape == (64,)
    assert int(result.nonfinite_steps.sum()) == 0
    assert np.all(np.isfinite(result.log_joint))
