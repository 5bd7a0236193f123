"""``fit``'s chain options: ``init_theta`` (where chains start) and ``chain_method``."""

import numpy as np
import numpyro.distributions as dist
import pytest

from inference import MH, NUTS, Laplace, PolicyWalk, Rewards, Values, fit
from models import MDP, Demonstration

TRANSITIONS = np.array(
    [
        [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
        [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
    ]
)
# a frozen kernel (one tiny fixed step, no warm-up) draws its start back, up to 1e-5;
# without warm-up (and without NumPyro's heuristic search) the step size stays 1e-6
FROZEN = {"num_warmup": 0, "num_samples": 1, "num_chains": 1}
FROZEN_KERNEL = NUTS(step_size=1e-6, max_tree_depth=1)


@pytest.fixture(scope="module")
def task():
    mdp = MDP(TRANSITIONS, 0.9)
    return mdp, Demonstration(mdp, states=[0, 1, 2], actions=[1, 1, 0])


@pytest.mark.parametrize("parameterisation", [Rewards(), Values()], ids=["reward", "values"])
@pytest.mark.slow
def test_chains_start_at_init_theta(task, parameterisation):
    """In value space the start is the optimal values of ``init_theta``; its reward comes back."""
    mdp, demo = task
    theta = np.array([0.7, -1.2, 0.3])
    post = fit(
        mdp,
        demo,
        dist.Normal(0.0, 1.0),
        parameterisation=parameterisation,
        init_theta=theta,
        kernel=FROZEN_KERNEL,
        **FROZEN,
    )
    np.testing.assert_allclose(post.samples["reward"][0, 0], theta, atol=1e-3)


@pytest.mark.slow
def test_a_map_on_the_box_boundary_is_moved_inside(task):
    mdp, demo = task
    post = fit(
        mdp,
        demo,
        dist.Uniform(-1.0, 1.0),
        init_theta=np.array([1.0, -1.0, 0.0]),
        kernel=FROZEN_KERNEL,
        **FROZEN,
    )
    draw = post.samples["reward"][0, 0]
    assert np.all(np.abs(draw) < 1.0)
    np.testing.assert_allclose(draw, [1.0, -1.0, 0.0], atol=1e-3)


@pytest.mark.parametrize(
    "theta, options, match",
    [
        (np.zeros(2), {}, "shape"),
        (np.array([0.0, np.nan, 0.0]), {}, "non-finite"),
        (np.array([0.0, 3.0, 0.0]), {"prior": dist.Uniform(-1.0, 1.0)}, "support"),
        (np.zeros(3), {"metric": Laplace()}, "Laplace"),
        (np.zeros(3), {"kernel": PolicyWalk()}, "NUTS and MH"),
    ],
)
def test_bad_init_theta(task, theta, options, match):
    mdp, demo = task
    options = {"prior": dist.Normal(0.0, 1.0), **options}
    with pytest.raises(ValueError, match=match):
        fit(mdp, demo, init_theta=theta, **FROZEN, **options)


@pytest.mark.slow
def test_vectorized_chains_sample_the_exact_posterior():
    """Four chains in lockstep on one device (one vmap) match the grid posterior mean."""
    from conftest import mean_and_mcse, three_state_exact_posterior

    mdp, demo, prior, exact_mean, _ = three_state_exact_posterior()
    post = fit(
        mdp,
        demo,
        prior,
        eta=1.0,
        num_warmup=300,
        num_samples=1000,
        num_chains=4,
        chain_method="vectorized",
        seed=2,
    )
    assert post.samples["reward"].shape == (4, 1000, 3)
    assert post.diagnostics().max_rhat < 1.01
    estimate, mcse = mean_and_mcse(post.samples["reward"])
    assert np.all(np.abs(estimate - exact_mean) <= 4.0 * mcse + 2e-3), (estimate, exact_mean)


def test_bad_chain_method(task):
    mdp, demo = task
    with pytest.raises(ValueError, match="chain_method must be one of"):
        fit(mdp, demo, chain_method="threads", **FROZEN)
    with pytest.raises(ValueError, match="device per chain"):
        fit(mdp, demo, chain_method="parallel", num_warmup=0, num_samples=1, num_chains=64)
    with pytest.raises(ValueError, match="runs with NUTS, not MH"):
        fit(mdp, demo, kernel=MH(), chain_method="vectorized", **FROZEN)


@pytest.mark.parametrize("kernel", [MH(), PolicyWalk()], ids=["mh", "policywalk"])
@pytest.mark.slow  # compiles two programs: seconds
def test_parallel_chains_meet_in_no_gather_after_sampling(task, kernel):
    # XLA's CPU collectives abort a program whose devices reach a collective more than
    # 40 s apart, and parallel chains of a hard posterior finish minutes apart: each
    # chain scores its own draws, so nothing gathers them inside the program
    import re

    import jax
    import jax.numpy as jnp

    from inference import Diagonal
    from inference.kernels.policywalk import lattice_origin
    from inference.runtime.sampling import Plan, _compiled_for, _program
    from models import BIRLProblem

    mdp, demo = task
    problem = BIRLProblem(mdp, dist.Uniform(-1.0, 1.0), eta=2.0)
    policywalk = isinstance(kernel, PolicyWalk)
    plan = Plan(kernel, Rewards(), Diagonal(), 5, 5, 2, "parallel", policywalk)
    start = lattice_origin(problem, kernel.step_size) if policywalk else jnp.zeros(3)
    lowered = _compiled_for(_program, plan).lower(
        plan, problem, demo.padded(8), jax.random.key(0), start
    )
    collectives = set(re.findall(r"(all-gather|all-to-all)\(", lowered.compile().as_text()))
    assert collectives == set()
