"""The iterative multinomial NUTS trajectory (inference/kernels/refractive/tree.py).

Checked against a bit-by-bit count of the checkpoints, against NumPyro's
``build_tree`` (the distribution of trajectory lengths from the same starts), and
as a sampler of a correlated Gaussian (means and variances within Monte Carlo error).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer.hmc_util import build_tree, euclidean_kinetic_energy, velocity_verlet

from inference.kernels.refractive.tree import build_trajectory, checkpoint_range, is_turning

COVARIANCE = np.array([[1.0, 0.8], [0.8, 2.0]])
PRECISION = np.linalg.inv(COVARIANCE)


def potential(z):
    return 0.5 * z @ jnp.asarray(PRECISION) @ z


def test_checkpoint_range_counts_bits():
    for n in range(1024):
        i_max = bin(n >> 1).count("1")
        trailing = len(bin(n)) - len(bin(n).rstrip("1")) if n % 2 else 0
        low, high = checkpoint_range(jnp.array(n, jnp.int32))
        assert (int(low), int(high)) == (i_max - trailing + 1, i_max), n


def test_turning_criterion():
    inverse_mass = jnp.ones(2)
    forward = jnp.array([1.0, 0.0])
    assert not is_turning(inverse_mass, forward, forward, 3 * forward)
    assert is_turning(inverse_mass, forward, -forward, jnp.zeros(2))


def _trajectory_lengths(builder, starts, momenta, keys, step_size):
    update = velocity_verlet(potential, euclidean_kinetic_energy)[1]
    inverse_mass = jnp.ones(2)

    def one(z, r, key):
        pe, grad = jax.value_and_grad(potential)(z)
        if builder == "numpyro":
            tree = build_tree(
                update,
                euclidean_kinetic_energy,
                (z, r, pe, grad),
                inverse_mass,
                step_size,
                key,
                max_tree_depth=6,
            )
            return tree.num_proposals, tree.depth
        tree = build_trajectory(
            update, lambda z: z, z, r, pe, grad, inverse_mass, step_size, key, max_tree_depth=6
        )
        return tree.num_proposals, tree.depth

    return jax.jit(jax.vmap(one))(starts, momenta, keys)


@pytest.mark.slow
def test_trajectory_lengths_match_numpyro():
    # the same starts and momenta, independent direction choices: the lengths'
    # distributions must agree (compared in Monte Carlo standard errors)
    count = 4000
    starts = jax.random.normal(jax.random.key(0), (count, 2)) @ jnp.linalg.cholesky(COVARIANCE).T
    momenta = jax.random.normal(jax.random.key(1), (count, 2))
    ours = _trajectory_lengths(
        "ours", starts, momenta, jax.random.split(jax.random.key(2), count), 0.3
    )
    theirs = _trajectory_lengths(
        "numpyro", starts, momenta, jax.random.split(jax.random.key(3), count), 0.3
    )
    for mine, reference in zip(ours, theirs):
        mine, reference = np.asarray(mine, float), np.asarray(reference, float)
        se = np.hypot(mine.std(), reference.std()) / np.sqrt(count)
        assert abs(mine.mean() - reference.mean()) < 4 * se, (mine.mean(), reference.mean())
    assert np.asarray(ours[1]).max() > 2  # trees grew past a few leaves


@pytest.mark.slow
def test_trajectories_sample_a_gaussian():
    update = velocity_verlet(potential, euclidean_kinetic_energy)[1]
    inverse_mass = jnp.ones(2)

    def transition(z, key):
        momentum_key, tree_key = jax.random.split(key)
        pe, grad = jax.value_and_grad(potential)(z)
        r = jax.random.normal(momentum_key, (2,))
        tree = build_trajectory(update, lambda z: z, z, r, pe, grad, inverse_mass, 0.4, tree_key)
        return tree.proposal, tree.proposal

    def chain(key):
        return jax.lax.scan(transition, jnp.zeros(2), jax.random.split(key, 3000))[1]

    draws = np.asarray(jax.jit(jax.vmap(chain))(jax.random.split(jax.random.key(4), 4)))
    flat = draws[:, 200:].reshape(-1, 2)
    # NUTS draws of a Gaussian are close to independent; batch means give the MCSE
    batches = draws[:, 200:].reshape(4, 28, 100, 2).mean(2).reshape(-1, 2)
    mcse = batches.std(0, ddof=1) / np.sqrt(len(batches))
    assert np.all(np.abs(flat.mean(0)) < 4 * mcse)
    np.testing.assert_allclose(np.cov(flat.T), COVARIANCE, rtol=0.1, atol=0.05)
