"""Test set-up: two CPU devices for parallel chains, float64, a fixed seed per test."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The tests count compilations and compile times, which a program loaded from the
# user's persistent cache would not show; tests of the cache run their own processes.
os.environ["SOCIALLEARNING_COMPILATION_CACHE"] = "off"

from inference.runtime.cores import use_cpu_cores  # noqa: E402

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


def whitened_chi_squares(draws_a, draws_b):
    """Chi-square statistics of two samplers' disagreement in means and in sds.

    The draws are whitened together (by the Cholesky factor of their pooled
    covariance), so the components are uncorrelated under the posterior; each
    whitened component's difference of means (and of sds) is divided by its combined
    ArviZ MCSE, which counts each sampler's own autocorrelation. Where both samplers
    draw from one posterior, each sum of squares is close to chi-square with as many
    degrees of freedom as components, whatever the correlations of the raw components.

    Args:
        draws_a, draws_b: ``[chains, draws, k]``.

    Returns:
        ``(mean_statistic, sd_statistic, k)``.
    """
    a, b = np.asarray(draws_a, float), np.asarray(draws_b, float)
    k = a.shape[-1]
    pooled = np.concatenate([a.reshape(-1, k), b.reshape(-1, k)])
    centre = pooled.mean(0)
    unwhiten = np.linalg.cholesky(np.atleast_2d(np.cov(pooled, rowvar=False)))
    whiten = np.linalg.inv(unwhiten).T
    a, b = (a - centre) @ whiten, (b - centre) @ whiten

    def statistic(summary):
        (est_a, se_a), (est_b, se_b) = summary(a), summary(b)
        return float(np.sum(((est_a - est_b) / np.hypot(se_a, se_b)) ** 2))

    return statistic(mean_and_mcse), statistic(sd_and_mcse), k


def assert_draws_agree(draws_a, draws_b, *, false_failure_rate: float = 1e-3, sds: bool = True):
    """Assert that two samplers' draws have the same means (and sds), judged jointly.

    Each of the two chi-square statistics of :func:`whitened_chi_squares` is compared
    with its upper ``false_failure_rate / 2`` quantile (``false_failure_rate`` with
    ``sds=False``), so that a pass does not hinge on the correlations of the components
    or on one seed: the test fails wrongly at most that often, by design.
    """
    from scipy import stats

    mean_stat, sd_stat, k = whitened_chi_squares(draws_a, draws_b)
    rate = false_failure_rate / 2 if sds else false_failure_rate
    bound = stats.chi2.ppf(1 - rate, k)
    assert mean_stat <= bound, f"means differ: chi2 {mean_stat:.1f} > {bound:.1f} ({k} dof)"
    if sds:
        assert sd_stat <= bound, f"sds differ: chi2 {sd_stat:.1f} > {bound:.1f} ({k} dof)"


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
