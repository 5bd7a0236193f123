"""Kernels as objects: through NumPyro's ``MCMC`` directly and through ``fit``; bad combinations."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import (
    THREE_STATE_TRANSITIONS,
    assert_draws_agree,
    mean_and_mcse,
    three_state_exact_posterior,
)
from numpyro.infer import MCMC
from scipy import stats

from inference import (
    MAP,
    MH,
    NUTS,
    Dense,
    Laplace,
    MAPFit,
    PolicyWalk,
    PolicyWalkKernel,
    Rewards,
    Values,
    fit,
    fit_batch,
)
from models import MDP, BIRLProblem, Demonstration, birl_model
from models.priors import uniform_box

TRANSITIONS = THREE_STATE_TRANSITIONS
# a mean within Z Monte Carlo standard errors: two-sided, Bonferroni over up to three
# components, so a comparison fails wrongly at most 1e-3 of the time whatever their
# correlation
Z = stats.norm.ppf(1 - 0.001 / (2 * 3))


def test_mh_with_a_potential_fn_under_numpyro_mcmc():
    """Random-walk MH on a correlated Gaussian: means and sds within their MCSE."""
    mean = jnp.array([1.0, -2.0])
    cov = jnp.array([[1.0, 0.8], [0.8, 2.0]])
    precision = jnp.linalg.inv(cov)

    def potential(z):
        d = z["x"] - mean
        return 0.5 * d @ precision @ d

    kernel = MH().mcmc_kernel(potential_fn=potential, metric=Dense())
    mcmc = MCMC(kernel, num_warmup=2000, num_samples=20000, num_chains=2, progress_bar=False)
    mcmc.run(jax.random.key(0), init_params={"x": jnp.zeros((2, 2))})
    draws = np.asarray(mcmc.get_samples(group_by_chain=True)["x"])
    est, mcse = mean_and_mcse(draws)
    assert np.all(np.abs(est - np.asarray(mean)) < Z * mcse)
    np.testing.assert_allclose(draws.reshape(-1, 2).std(0), np.sqrt(np.diag(cov)), rtol=0.1)


@pytest.mark.slow
def test_nuts_object_under_numpyro_mcmc_matches_the_exact_posterior():
    mdp, demo, prior, exact, _ = three_state_exact_posterior()
    problem = BIRLProblem(mdp, prior, eta=1.0)
    mcmc = MCMC(
        NUTS().mcmc_kernel(model=birl_model),
        num_warmup=500,
        num_samples=2000,
        num_chains=2,
        chain_method="sequential",
        progress_bar=False,
    )
    mcmc.run(jax.random.key(1), problem, demo)
    est, mcse = mean_and_mcse(np.asarray(mcmc.get_samples(group_by_chain=True)["reward"]))
    assert np.all(np.abs(est - exact) < Z * mcse + 0.02)  # 0.02: the grid's midpoint error


@pytest.mark.slow
def test_policywalk_kernel_under_numpyro_mcmc_agrees_with_fit():
    mdp = MDP(TRANSITIONS, discount=0.9)
    demo = Demonstration(mdp, [0, 1, 1, 2, 0, 2], [1, 1, 1, 0, 1, 0])
    problem = BIRLProblem(mdp, uniform_box(-1.0, 1.0), eta=2.0)
    mcmc = MCMC(
        PolicyWalkKernel(0.2),
        num_warmup=500,
        num_samples=4000,
        num_chains=2,
        chain_method="sequential",
        progress_bar=False,
    )
    mcmc.run(jax.random.key(2), problem, demo)
    direct = np.asarray(mcmc.get_samples(group_by_chain=True)["reward"])
    post = fit(
        problem, demo, kernel=PolicyWalk(step_size=0.2), num_warmup=500, num_samples=4000, seed=3
    )
    assert_draws_agree(direct, post.samples["reward"], sds=False)


def test_map_gives_its_own_result_type():
    mdp = MDP(TRANSITIONS, discount=0.9)
    demo = Demonstration(mdp, [0, 1, 2], [1, 1, 0])
    best = fit(mdp, demo, kernel=MAP(num_steps=100))
    assert isinstance(best, MAPFit)
    assert best.restart_log_joints.shape == (8,)
    assert np.isclose(best.log_joint, best.restart_log_joints.max())
    assert best.policy().shape == (3,)


@pytest.mark.parametrize(
    "options, message",
    [
        ({"kernel": MAP(), "num_warmup": 10}, "num_warmup does not apply to MAP"),
        ({"kernel": MAP(), "metric": Dense()}, "metric does not apply to MAP"),
        ({"kernel": MH(), "metric": Laplace()}, "Laplace\\(\\) is not a metric of MH"),
        ({"kernel": PolicyWalk(), "metric": Dense()}, "PolicyWalk takes no metric"),
        ({"kernel": PolicyWalk(), "parameterisation": Values()}, "PolicyWalk samples Rewards"),
        ({"kernel": MH(), "chain_method": "vectorized"}, "vectorized' runs with NUTS"),
        ({"metric": Laplace(), "init_theta": np.zeros(3)}, "init_theta applies"),
        ({"kernel": PolicyWalk(), "init_theta": np.zeros(3)}, "init_theta applies"),
        ({"kernel": PolicyWalk(), "eta_prior": dist.Gamma(2.0, 1.0)}, "give a fixed eta"),
        ({"kernel": "nuts"}, "kernel must be one of"),
        ({"parameterisation": "values"}, "parameterisation must be"),
        ({"parameterisation": Values()}, "unbounded support"),
        ({"eta": 2.0, "eta_prior": dist.Gamma(2.0, 1.0)}, "not both"),
        ({"planning": {"temperature": 0.5}}, "planning option 'temperature'"),
        ({"num_chains": 0}, "num_chains must be an integer >= 1"),
        ({"seed": -1}, "seed must be a non-negative integer"),
    ],
)
def test_options_that_do_not_apply_raise(options, message):
    mdp = MDP(TRANSITIONS, discount=0.9)
    demo = Demonstration(mdp, [0, 1], [1, 1])
    with pytest.raises(ValueError, match=message):
        fit(mdp, demo, **options)


def test_objects_check_their_own_options():
    with pytest.raises(ValueError, match="posterior must be one of"):
        Values(posterior="exact")
    with pytest.raises(ValueError, match="record=True"):
        Rewards(posterior="valuewalk", record=True)
    with pytest.raises(ValueError, match="target_accept_prob"):
        NUTS(target_accept_prob=1.5)
    with pytest.raises(ValueError, match="num_restarts"):
        MAP(num_restarts=0)
    mdp = MDP(TRANSITIONS, discount=0.9)
    problem = BIRLProblem(mdp, uniform_box())
    with pytest.raises(ValueError, match="prior is part of the BIRLProblem"):
        fit(problem, Demonstration(mdp, [0], [1]), uniform_box())


def test_fit_batch_checks_its_keys():
    mdp = MDP(TRANSITIONS, discount=0.9)
    demos = [Demonstration(mdp, [0, 1], [1, 1]), Demonstration(mdp, [2], [0])]
    keys = jax.random.split(jax.random.key(0), 2)
    with pytest.raises(ValueError, match="give seed or keys, not both"):
        fit_batch(mdp, demos, kernel=MAP(num_steps=5), keys=keys, seed=3)
    with pytest.raises(ValueError, match="keys must be 2 typed PRNG keys"):
        fit_batch(mdp, demos, kernel=MAP(num_steps=5), keys=keys[:1])
    with pytest.raises(ValueError, match="fit_batch runs the MAP"):
        fit_batch(mdp, demos, kernel=NUTS())
    # one key for both: common random numbers give the same restarts to both fits
    same = fit_batch(
        mdp, [demos[0], demos[0]], kernel=MAP(num_steps=20), keys=keys[np.array([0, 0])]
    )
    np.testing.assert_array_equal(same.rewards[0], same.rewards[1])
