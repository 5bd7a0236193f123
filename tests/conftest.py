"""Test set-up: two CPU devices for parallel chains, float64, a fixed seed per test."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

from inference.cores import use_cpu_cores  # noqa: E402

use_cpu_cores(2)

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

# Exactness tests (finite differences, grid integrals) need double precision.
jax.config.update("jax_enable_x64", True)


#: ``transitions[a, x, y]`` of the 3-state, 2-action MDP the small tests share
THREE_STATE_TRANSITIONS = np.array(
    [
        [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
        [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
    ]
)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def random_mdp_arrays(rng, num_states: int, num_actions: int, sparsity: float = 0.0):
    """``[A, S, S]`` random stochastic transitions, with about ``sparsity`` zeros."""
    probs = rng.dirichlet(np.ones(num_states), size=(num_actions, num_states))
    if sparsity:
        mask = rng.random(probs.shape) < sparsity
        mask[..., 0] = False
        probs = np.where(mask, 0.0, probs)
        probs /= probs.sum(-1, keepdims=True)
    return probs


def _estimate_and_mcse(draws, method: str, estimate):
    """``(estimate over the pooled draws [...], its ArviZ MCSE [...])`` for ``method``."""
    import arviz as az

    draws = np.asarray(draws)
    idata = az.from_dict({"posterior": {"x": draws}})
    mcse = np.asarray(az.mcse(idata, method=method)["x"])
    return estimate(draws.reshape((-1,) + draws.shape[2:])), mcse


def mean_and_mcse(draws):
    """Posterior mean and its Monte Carlo standard error (ArviZ, from the ESS).

    Args:
        draws: ``[chains, draws, ...]``.

    Returns:
        ``(mean [...], mcse [...])``.
    """
    return _estimate_and_mcse(draws, "mean", lambda flat: flat.mean(0))


def sd_and_mcse(draws):
    """Posterior sd and its Monte Carlo standard error (ArviZ, from the tail ESS).

    Args:
        draws: ``[chains, draws, ...]``.

    Returns:
        ``(sd [...], mcse [...])``.
    """
    return _estimate_and_mcse(draws, "sd", lambda flat: flat.std(0))


def three_state_exact_posterior():
    """A 3-state, 2-action MDP with 4 pairs, prior ``N(0, 1)``, ``eta = 1``.

    Returns ``(mdp, demo, prior, exact_mean, exact_mean_no_jacobian)``: the reward
    posterior's mean by a midpoint grid over ``[-5, 5]^3`` (50 points per axis), and
    the mean of the density without the value-space Jacobian,
    ``p(r | H) / det(I - gamma P_pi(r))``.
    """
    import jax.numpy as jnp
    import numpyro.distributions as dist

    from models import MDP, BIRLProblem, Demonstration
    from models.planning import value_iteration
    from models.value_space import log_abs_det_jacobian

    mdp = MDP(THREE_STATE_TRANSITIONS, discount=0.9)
    demo = Demonstration(mdp, [0, 1, 1, 2], [1, 1, 1, 0])
    prior = dist.Normal(0.0, 1.0)
    problem = BIRLProblem(mdp, prior, eta=1.0)
    axis = -5 + (np.arange(50) + 0.5) * 0.2
    mesh = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)

    def on_mesh(fn):
        fn = jax.jit(jax.vmap(fn))
        return np.concatenate([np.asarray(fn(jnp.asarray(c))) for c in np.array_split(mesh, 5)])

    logp = on_mesh(lambda r: problem.log_joint({"reward": r}, demo))
    logdet = on_mesh(lambda r: log_abs_det_jacobian(mdp, value_iteration(mdp, r).values))

    def moments(logw):
        w = np.exp(logw - logw.max())
        return (w / w.sum()) @ mesh

    return mdp, demo, prior, moments(logp), moments(logp - logdet)


def numpy_policy_iteration(probs, reward, discount):
    """Howard's policy iteration with exact solves, written without the library."""
    num_actions, num_states, _ = probs.shape
    reward_sa = reward[:, None] * np.ones(num_actions) if reward.ndim == 1 else reward
    policy = np.zeros(num_states, int)
    for _ in range(1000):
        p_pi = probs[policy, np.arange(num_states)]
        r_pi = reward_sa[np.arange(num_states), policy]
        values = np.linalg.solve(np.eye(num_states) - discount * p_pi, r_pi)
        q = reward_sa + discount * np.einsum("axy,y->xa", probs, values)
        best = q.max(1)
        improved = np.where(best > q[np.arange(num_states), policy] + 1e-12, q.argmax(1), policy)
        if np.array_equal(improved, policy):
            return values, q, policy
        policy = improved
    raise AssertionError("policy iteration did not converge")
