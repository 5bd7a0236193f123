"""Value iteration against an independent NumPy policy iteration; implicit gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import numpy_policy_iteration, random_mdp_arrays

from models import MDP, policy_iteration, value_iteration
from models.planning import optimal_actions, policy_evaluation
from models.worlds.gridworld import gridworld


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("reward_kind", ["state", "state_action"])
def test_value_iteration_matches_policy_iteration(seed, reward_kind):
    rng = np.random.default_rng(seed)
    num_states, num_actions = 7, 3
    probs = random_mdp_arrays(rng, num_states, num_actions, sparsity=0.4)
    shape = (num_states,) if reward_kind == "state" else (num_states, num_actions)
    reward = rng.normal(size=shape)
    discount = 0.95
    values, q, policy = numpy_policy_iteration(probs, reward, discount)
    sol = value_iteration(MDP(probs, discount), reward)
    assert bool(sol.converged)
    np.testing.assert_allclose(sol.values, values, atol=1e-8)
    np.testing.assert_allclose(sol.q_values, q, atol=1e-8)
    np.testing.assert_array_equal(np.argmax(sol.q_values, 1), policy)
    pi_policy, pi_values, _, _ = policy_iteration(MDP(probs, discount), reward)
    np.testing.assert_allclose(pi_values, values, atol=1e-8)
    np.testing.assert_array_equal(pi_policy, policy)


def test_soft_backup_is_the_soft_bellman_fixed_point(rng):
    probs = random_mdp_arrays(rng, 6, 4)
    reward = rng.normal(size=6)
    mdp = MDP(probs, 0.9)
    sol = value_iteration(mdp, reward, backup_kind="soft", soft_temperature=0.5)
    q = reward[:, None] + 0.9 * np.einsum("axy,y->xa", probs, np.asarray(sol.values))
    soft_v = 0.5 * np.log(np.exp(q / 0.5).sum(1))
    np.testing.assert_allclose(sol.values, soft_v, atol=1e-8)
    # small temperatures approach the hard backup
    cold = value_iteration(mdp, reward, backup_kind="soft", soft_temperature=1e-3)
    hard = value_iteration(mdp, reward)
    np.testing.assert_allclose(cold.values, hard.values, atol=1e-2)


def test_sparse_and_dense_backups_agree():
    reward = np.random.default_rng(1).normal(size=16)
    dense = value_iteration(gridworld(4), reward)
    sparse = value_iteration(gridworld(4, sparse=True), reward)
    np.testing.assert_allclose(dense.values, sparse.values, atol=1e-9)
    grad_dense = jax.grad(lambda r: value_iteration(gridworld(4), r).values.sum())(reward)
    grad_sparse = jax.grad(lambda r: value_iteration(gridworld(4, sparse=True), r).values.sum())(
        reward
    )
    np.testing.assert_allclose(grad_dense, grad_sparse, atol=1e-8)


def test_not_converged_is_reported(rng):
    mdp = MDP(random_mdp_arrays(rng, 5, 2), 0.99)
    sol = value_iteration(mdp, rng.normal(size=5), max_iterations=3)
    assert int(sol.num_iterations) == 3
    assert not bool(sol.converged)


def _finite_difference(f, x, eps=1e-5):
    grad = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        step = np.zeros_like(x)
        step[i] = eps
        grad[i] = (f(x + step) - f(x - step)) / (2 * eps)
    return grad


@pytest.mark.parametrize("backup_kind", ["hard", "soft"])
@pytest.mark.parametrize("adjoint", ["direct", "neumann"])
@pytest.mark.parametrize("sparse", [False, True])
def test_gradient_matches_finite_differences(backup_kind, adjoint, sparse):
    rng = np.random.default_rng(3)
    probs = random_mdp_arrays(rng, 6, 3, sparsity=0.3)
    if sparse:
        succ = np.tile(np.arange(6), (3, 6, 1))
        mdp = MDP(successors=succ, successor_probs=probs, discount=0.9)
    else:
        mdp = MDP(probs, 0.9)
    reward = rng.normal(size=6)
    weights = rng.normal(size=(6, 3))

    @jax.jit  # one compiled program for the gradient's 12 finite-difference evaluations
    def f(r):
        q = value_iteration(mdp, r, backup_kind=backup_kind, adjoint=adjoint).q_values
        return jnp.sum(weights * q)

    if backup_kind == "hard":
        # finite differences are only meaningful away from ties in the max
        q = np.asarray(value_iteration(mdp, reward).q_values)
        top2 = np.sort(q, 1)[:, -2:]
        assert np.min(top2[:, 1] - top2[:, 0]) > 1e-3
    grad = jax.grad(lambda r: f(r))(jnp.asarray(reward))
    fd = _finite_difference(lambda r: float(f(jnp.asarray(r))), reward)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)


def test_the_implicit_gradient_at_tied_actions_is_the_finite_difference():
    """A 6 x 6 slip gridworld: in its corners two actions bump into the walls with the
    same successors, so their values tie exactly and the backup's derivative must give
    each state its cotangent once, whichever adjoint."""
    mdp = gridworld(6, sparse=True, discount=0.95)
    rng = np.random.default_rng(4)
    reward = rng.uniform(-1, 1, mdp.num_states)
    q = np.sort(np.asarray(value_iteration(mdp, jnp.asarray(reward)).q_values), 1)
    assert np.any(q[:, -1] == q[:, -2])  # exact ties
    weights = jnp.asarray(rng.normal(size=mdp.num_states))

    def loss(r, adjoint="direct"):
        return jnp.sum(weights * value_iteration(mdp, r, adjoint=adjoint).values)

    direct = jax.jit(loss)  # one program for the 72 evaluations of the differences
    fd = _finite_difference(lambda r: float(direct(jnp.asarray(r))), reward)
    for adjoint in ("direct", "neumann", "bicgstab"):
        # jitted: in eager mode the tie split was right, under jit it was not
        gradient = jax.jit(jax.grad(lambda r, a=adjoint: loss(r, a)))
        np.testing.assert_allclose(gradient(jnp.asarray(reward)), fd, rtol=1e-5, atol=1e-6)


def test_gradient_in_transitions_and_discount(rng):
    probs = random_mdp_arrays(rng, 4, 2)
    reward = rng.normal(size=4)

    def f(mdp):
        return value_iteration(mdp, reward, backup_kind="soft").values.sum()

    grad = jax.grad(f)(MDP(probs, 0.8))
    fd_gamma = (f(MDP(probs, 0.8 + 1e-6)) - f(MDP(probs, 0.8 - 1e-6))) / 2e-6
    np.testing.assert_allclose(grad.discount, fd_gamma, rtol=1e-5)
    step = np.zeros_like(probs)
    step[1, 2, 3] = 1e-6  # within the row-sum tolerance
    fd_p = (f(MDP(probs + step, 0.8)) - f(MDP(probs - step, 0.8))) / 2e-6
    np.testing.assert_allclose(grad.probs[1, 2, 3], fd_p, rtol=1e-5)


def test_gradient_cost_is_independent_of_sweeps(rng):
    """The backward pass holds no per-sweep residuals: its jaxpr has no scan/loop."""
    mdp = MDP(random_mdp_arrays(rng, 5, 2), 0.9)
    jaxpr = jax.make_jaxpr(jax.grad(lambda r: value_iteration(mdp, r).values.sum()))(jnp.ones(5))
    text = str(jaxpr)
    # one while loop: the forward solve; the direct adjoint is a linear solve
    assert text.count("while[") == 1


def test_value_iteration_vmaps(rng):
    mdp = MDP(random_mdp_arrays(rng, 5, 2), 0.9)
    rewards = rng.normal(size=(4, 5))
    batched = jax.vmap(lambda r: value_iteration(mdp, r).values)(rewards)
    for r, v in zip(rewards, batched):
        np.testing.assert_allclose(v, value_iteration(mdp, r).values, atol=1e-12)


def test_policy_evaluation_and_optimal_actions(rng):
    probs = random_mdp_arrays(rng, 5, 3)
    reward = rng.normal(size=5)
    values, q, policy = numpy_policy_iteration(probs, reward, 0.9)
    mdp = MDP(probs, 0.9)
    v = policy_evaluation(mdp, reward, np.eye(3)[policy])
    np.testing.assert_allclose(v, values, atol=1e-10)
    mask = optimal_actions(q)
    assert mask[np.arange(5), policy].all() and mask.sum() == 5


def test_nan_and_badly_shaped_rewards_are_rejected(rng):
    mdp = MDP(random_mdp_arrays(rng, 3, 2), 0.9)
    with pytest.raises(ValueError, match=r"reward\[1\] is not finite \(nan\)"):
        value_iteration(mdp, np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="reward must be"):
        value_iteration(mdp, np.zeros(4))
    with pytest.raises(ValueError, match="backup_kind"):
        value_iteration(mdp, np.zeros(3), backup_kind="mean")


@pytest.mark.parametrize("seed", range(3))
def test_policy_iteration_solver_gives_the_same_solution_and_gradient(seed):
    rng = np.random.default_rng(seed)
    probs = random_mdp_arrays(rng, 8, 3, sparsity=0.3)
    mdp = MDP(probs, 0.95)
    reward = jnp.asarray(rng.normal(size=8))
    values, q, _ = numpy_policy_iteration(probs, np.asarray(reward), 0.95)
    sol = value_iteration(mdp, reward, solver="policy_iteration")
    np.testing.assert_allclose(sol.values, values, atol=1e-10)
    np.testing.assert_allclose(sol.q_values, q, atol=1e-10)
    assert bool(sol.converged) and int(sol.num_iterations) < 10

    def loss(r, solver):
        return jnp.sum(jnp.sin(value_iteration(mdp, r, solver=solver).q_values))

    np.testing.assert_allclose(
        jax.grad(loss)(reward, "policy_iteration"),
        jax.grad(loss)(reward, "value_iteration"),
        # value iteration stops at 1e-10 relative change, so its V is off by up to
        # gamma / (1 - gamma) * 1e-10 * |V|, amplified ~1 / (1 - gamma) in the gradient
        rtol=1e-6,
        atol=1e-6,
    )
    with pytest.raises(ValueError, match="hard"):
        value_iteration(mdp, reward, solver="policy_iteration", backup_kind="soft")
