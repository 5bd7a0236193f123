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


def mean_and_mcse(draws):
    """Posterior mean and its Monte Carlo standard error (ArviZ, from the ESS).

    Args:
        draws: ``[chains, draws, ...]``.

    Returns:
        ``(mean [...], mcse [...])``.
    """
    import arviz as az

    draws = np.asarray(draws)
    idata = az.from_dict({"posterior": {"x": draws}})
    mcse = np.asarray(az.mcse(idata, method="mean")["x"])
    return draws.reshape((-1,) + draws.shape[2:]).mean(0), mcse
