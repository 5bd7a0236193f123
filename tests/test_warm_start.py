"""The planning option ``warm_start``: the same values and posterior, fewer sweeps.

Statistical tests state their false-failure rate, kept at most 1e-3 by design.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import THREE_STATE_TRANSITIONS, assert_draws_agree, mean_and_mcse

from experiments.benchmark import features_task
from inference import (
    MAP,
    MH,
    NUTS,
    Dense,
    Diagonal,
    PolicyWalk,
    RefractiveNUTS,
    Rewards,
    Values,
    fit,
)
from models import MDP, BIRLProblem, Demonstration
from models.birl import MAX_TANGENT_PARAMETERS, WARM_STARTS
from models.planning import value_iteration, value_jacobian
from models.rewards import LinearReward
from models.worlds.gridworld import gridworld


def _feature_problem(warm_start: str, size: int = 6, seed: int = 0):
    """The benchmark's ``features`` task on the ``size x size`` grid, with ``warm_start``."""
    mdp, demo, options = features_task(size, seed)
    return BIRLProblem(mdp, planning={"warm_start": warm_start}, **options), demo


def test_value_iteration_from_a_warm_start_gives_the_values_from_zeros():
    """Both stop at the same tolerance, so they differ by at most what the tolerance
    leaves: ``tol * scale / (1 - gamma)`` from the fixed point each."""
    mdp = gridworld(6, sparse=True, discount=0.95)
    rng = np.random.default_rng(0)
    reward = jnp.asarray(rng.uniform(-1, 1, mdp.num_states))
    nearby = reward + 0.05 * jnp.asarray(rng.normal(size=mdp.num_states))
    cold = value_iteration(mdp, nearby)
    warm = value_iteration(mdp, nearby, values_init=value_iteration(mdp, reward).values)
    assert bool(cold.converged) and bool(warm.converged)
    scale = float(jnp.max(jnp.abs(cold.values)))
    bound = 2 * 1e-10 * max(1.0, scale) / (1 - 0.95)
    np.testing.assert_allclose(warm.values, cold.values, rtol=0, atol=bound)
    assert int(warm.num_iterations) < int(cold.num_iterations)


@pytest.mark.parametrize("backup_kind", ["hard", "soft"])
def test_the_forward_value_jacobian_equals_reverse_mode_and_finite_differences(backup_kind):
    mdp = gridworld(4, sparse=True, discount=0.9)
    rng = np.random.default_rng(1)
    features = jnp.asarray(rng.integers(0, 2, size=(mdp.num_states, mdp.num_actions, 3)), float)
    reward = LinearReward(features)  # a state-action reward of 3 weights
    theta = jnp.asarray(rng.normal(size=3))
    options = dict(backup_kind=backup_kind, tolerance=1e-7)

    def solve(t):
        return value_iteration(mdp, reward(t), **options).values

    forward = value_jacobian(mdp, reward, theta, solve(theta), **options)
    assert forward.shape == (mdp.num_states, 3)
    np.testing.assert_allclose(forward, jax.jacrev(solve)(theta), rtol=1e-4, atol=1e-4)
    step = 1e-2  # central differences: O(step^2) away where the greedy policy is constant
    for p in range(3):
        e = jnp.zeros(3).at[p].set(step)
        central = (solve(theta + e) - solve(theta - e)) / (2 * step)
        np.testing.assert_allclose(forward[:, p], central, rtol=1e-2, atol=1e-2)


def _sweeps(problem, theta0, theta) -> int:
    """Forward sweeps of the likelihood's value iteration at ``theta``, from the
    problem's start with its reference at ``theta0``."""
    return int(
        jax.jit(lambda t0, t: problem.with_reference(t0).solve(t).num_iterations)(theta0, theta)
    )


@pytest.mark.slow
def test_the_sweeps_per_gradient_fall_from_zeros_to_reference_to_tangent():
    """Deterministic: the forward pass's sweeps at points near the reference."""
    problems = {ws: _feature_problem(ws)[0] for ws in WARM_STARTS}
    theta0 = jnp.asarray(np.random.default_rng(1).normal(size=6))
    step = jnp.asarray(np.random.default_rng(2).normal(size=6))
    sweeps = {
        ws: _sweeps(problem, theta0, theta0 + 0.01 * step) for ws, problem in problems.items()
    }
    assert sweeps["tangent"] < sweeps["reference"] < sweeps["zeros"]
    # on the reference's greedy-policy region the tangent prediction is the fixed point
    near = theta0 + 1e-4 * step
    policy = problems["zeros"].greedy_policy
    assert np.array_equal(policy(theta0), policy(near))
    assert _sweeps(problems["tangent"], theta0, near) <= 5 < 100 < sweeps["zeros"]


def test_without_a_reference_the_iteration_starts_from_zeros():
    problem, _ = _feature_problem("tangent")
    cold, _ = _feature_problem("zeros")
    theta = jnp.ones(6)
    assert problem.values_init(theta) is None
    assert int(problem.solve(theta).num_iterations) == int(cold.solve(theta).num_iterations)


def test_the_gradient_of_the_log_joint_is_unchanged():
    """Implicit gradients at the fixed point: the start only moves it within tolerance."""
    cold, demo = _feature_problem("zeros")
    warm, _ = _feature_problem("tangent")
    theta0 = jnp.asarray(np.random.default_rng(1).normal(size=6))
    theta = theta0 + 0.2 * jnp.asarray(np.random.default_rng(3).normal(size=6))

    @jax.jit
    def gradients(theta0, theta):
        def gradient(problem):
            return jax.grad(lambda t: problem.log_joint({"theta": t}, demo))(theta)

        return gradient(warm.with_reference(theta0)), gradient(cold)

    warm_gradient, cold_gradient = gradients(theta0, theta)
    np.testing.assert_allclose(warm_gradient, cold_gradient, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize(
    "kernel, parameterisation",
    [
        (MH(), Rewards()),
        (PolicyWalk(), Rewards()),
        (MAP(), Rewards()),
        (NUTS(), Values(posterior="valuewalk")),
        (RefractiveNUTS(), Values()),
    ],
)
def test_warm_start_is_refused_where_it_does_not_apply(kernel, parameterisation):
    mdp = gridworld(3, sparse=True, discount=0.9)
    demo = Demonstration(mdp, [0, 1, 2], [1, 2, 1])
    with pytest.raises(ValueError, match="'warm_start'"):
        fit(
            mdp,
            demo,
            dist.Normal(0.0, 1.0),
            planning={"warm_start": "reference"},
            kernel=kernel,
            parameterisation=parameterisation,
        )


def test_bad_warm_starts_are_refused_before_tracing():
    mdp = gridworld(3, sparse=True, discount=0.9)
    with pytest.raises(ValueError, match="'warm_start' must be one of"):
        BIRLProblem(mdp, planning={"warm_start": "previous"})
    states = (MAX_TANGENT_PARAMETERS + 1) ** 0.5
    big = gridworld(int(np.ceil(states)), sparse=True, discount=0.9)
    with pytest.raises(ValueError, match="'warm_start'='tangent'.*use 'reference'"):
        BIRLProblem(big, planning={"warm_start": "tangent"})
    BIRLProblem(big, planning={"warm_start": "reference"})  # any size


def test_the_warm_start_is_no_option_of_value_iteration():
    """``problem.planning`` is what value_iteration takes; the start is apart."""
    problem, _ = _feature_problem("reference", size=3)
    assert "warm_start" not in problem.planning and problem.warm_start == "reference"
    value_iteration(problem.mdp, jnp.zeros(problem.mdp.num_states), **problem.planning)


def _fits_agree(mdp, demo, options: dict, warm_start: str, **sizes):
    """Cold and warm-started NUTS on rewards, independent seeds; the rate of a wrong
    failure is at most 5e-4 (joint chi-square, means and sds) plus 6.4e-5 per
    component (each mean within 4 combined MCSE, two-sided)."""
    cold = fit(mdp, demo, seed=1, planning={"warm_start": "zeros"}, **options, **sizes)
    warm = fit(mdp, demo, seed=2, planning={"warm_start": warm_start}, **options, **sizes)
    site = cold.problem.param_site
    a, b = np.asarray(cold.samples[site]), np.asarray(warm.samples[site])
    assert_draws_agree(a, b, false_failure_rate=5e-4)
    (mean_a, se_a), (mean_b, se_b) = mean_and_mcse(a), mean_and_mcse(b)
    assert np.all(np.abs(mean_a - mean_b) <= 4 * np.hypot(se_a, se_b))
    assert type(warm.kernel) is NUTS and warm.problem.warm_start == warm_start


@pytest.mark.slow
def test_warm_started_draws_agree_with_cold_ones_on_three_states():
    """3 components: at most 5e-4 + 3 * 6.4e-5 < 1e-3 wrong failures."""
    mdp = MDP(THREE_STATE_TRANSITIONS, discount=0.9)
    demo = Demonstration(mdp, [0, 1, 1, 2], [1, 1, 1, 0])
    options = {"prior": dist.Normal(0.0, 1.0), "eta": 1.0}
    _fits_agree(mdp, demo, options, "tangent", num_warmup=300, num_samples=1500)


@pytest.mark.slow
def test_warm_started_draws_agree_with_cold_ones_on_36_states():
    """The benchmark's feature task on 6 x 6: 6 weights, at most 5e-4 + 6 * 6.4e-5 <
    1e-3 wrong failures."""
    mdp, demo, options = features_task(6, seed=0)
    _fits_agree(mdp, demo, options, "tangent", num_warmup=300, num_samples=1000)
    assert isinstance(options["reward_model"], LinearReward)


def test_the_bicgstab_adjoint_gives_the_direct_gradient():
    """A Krylov backward solve, checked by the contraction's stopping rule: the
    gradient of the dense solve to the tolerance's accuracy."""
    mdp = gridworld(6, sparse=True, discount=0.95)
    rng = np.random.default_rng(4)
    reward = jnp.asarray(rng.uniform(-1, 1, mdp.num_states))
    weights = jnp.asarray(rng.normal(size=(mdp.num_states, mdp.num_actions)))

    @jax.jit
    def gradients(reward):
        def gradient(adjoint):
            def loss(r):
                return jnp.sum(weights * value_iteration(mdp, r, adjoint=adjoint).q_values)

            return jax.grad(loss)(reward)

        return gradient("direct"), gradient("bicgstab"), gradient("neumann")

    direct, bicgstab, neumann = gradients(reward)
    scale = float(jnp.max(jnp.abs(direct)))
    np.testing.assert_allclose(bicgstab, direct, rtol=0, atol=1e-7 * scale)
    np.testing.assert_allclose(neumann, direct, rtol=0, atol=1e-7 * scale)


def test_the_default_route_warm_starts_feature_rewards():
    """LinearReward on NUTS in reward space: the tangent start unless the problem says."""
    from inference.fit import default_choice, default_planning

    problem, _ = _feature_problem("zeros", size=3)
    plain = BIRLProblem(problem.mdp, problem.prior, eta=5.0, reward_model=problem.reward_model)
    route = default_choice(plain)
    assert type(route.kernel) is NUTS and isinstance(route.parameterisation, Rewards)
    assert default_planning(plain, route).warm_start == "tangent"
    assert default_planning(problem, route).warm_start == "zeros"  # its own choice kept
    assert "adjoint" not in default_planning(plain, route).planning  # 9 states: direct
    big, _ = _feature_problem("zeros", size=17)
    big = BIRLProblem(big.mdp, big.prior, eta=5.0, reward_model=big.reward_model)
    assert default_planning(big, default_choice(big)).planning["adjoint"] == "bicgstab"
    state_reward = BIRLProblem(problem.mdp, dist.Normal(0.0, 1.0), eta=5.0)
    assert default_planning(state_reward, default_choice(state_reward)).warm_start == "zeros"


def test_the_default_route_adapts_a_dense_metric_for_few_feature_weights():
    """Dense() for a LinearReward of at most MAX_DENSE_FEATURE_WEIGHTS weights where the
    warm-up adapts a metric; the diagonal one for more weights, no adaptation window, or
    another reward."""
    from inference.fit import MAX_DENSE_FEATURE_WEIGHTS, default_choice

    problem, _ = _feature_problem("zeros", size=3)
    plain = BIRLProblem(problem.mdp, problem.prior, eta=5.0, reward_model=problem.reward_model)
    assert default_choice(plain).metric == Dense()
    assert default_choice(plain, num_warmup=300).metric == Dense()
    assert default_choice(plain, num_warmup=10).metric == Diagonal()  # no window
    many = np.random.default_rng(0).integers(0, 2, (9, MAX_DENSE_FEATURE_WEIGHTS + 1))
    wide = BIRLProblem(problem.mdp, dist.Normal(0.0, 1.0), eta=5.0, reward_model=LinearReward(many))
    assert default_choice(wide).metric == Diagonal()
    state_reward = BIRLProblem(problem.mdp, dist.Uniform(-1.0, 1.0), eta=5.0)
    assert default_choice(state_reward).metric == Diagonal()


def test_a_bad_adjoint_is_refused():
    mdp = gridworld(3, sparse=True, discount=0.9)
    with pytest.raises(ValueError, match="adjoint must be one of"):
        value_iteration(mdp, jnp.zeros(9), adjoint="cg")
