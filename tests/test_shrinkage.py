"""The shrinkage metrics: Ledoit-Wolf toward a reference or toward the draws' own
diagonal, against a direct computation, and the kernel that adapts them."""

import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer.hmc_util import _initialize_mass_matrix

from inference import MH, NUTS, Dense, Laplace, RefractiveNUTS, Rewards, Values, fit
from inference.tuning.shrinkage import (
    MIN_WINDOW,
    adaptation_windows,
    dense_factors,
    ledoit_wolf_to_identity,
    shrinkage_window,
    shrunk_covariance,
    shrunk_to_diagonal,
)


def _ledoit_wolf_loop(y):
    """The estimator term by term: a sum over draws of outer products."""
    n, size = y.shape
    centred = y - y.mean(0)
    sample = centred.T @ centred / n
    spread = sum(np.sum((np.outer(c, c) - sample) ** 2) for c in centred) / n**2
    intensity = min(1.0, spread / np.sum((sample - np.eye(size)) ** 2))
    return (1 - intensity) * sample + intensity * np.eye(size), intensity


@pytest.mark.parametrize("n", [8, 40, 400])
def test_ledoit_wolf_matches_the_sum_over_draws(rng, n):
    y = rng.normal(size=(n, 6)) * rng.uniform(0.3, 3.0, 6)
    covariance, intensity = ledoit_wolf_to_identity(jnp.asarray(y))
    expected, expected_intensity = _ledoit_wolf_loop(y)
    np.testing.assert_allclose(intensity, expected_intensity, rtol=1e-10)
    np.testing.assert_allclose(covariance, expected, rtol=1e-10, atol=1e-12)


def test_shrinkage_follows_the_draws_where_they_inform_and_the_reference_where_not(rng):
    size = 5
    # many draws of a covariance far from the reference: little shrinkage
    truth = np.diag([4.0, 0.25, 1.0, 9.0, 1.0])
    draws = rng.multivariate_normal(np.zeros(size), truth, 4000)
    reference = np.eye(size)
    _, intensity = ledoit_wolf_to_identity(jnp.asarray(draws))
    assert intensity < 0.05
    estimate = np.asarray(shrunk_covariance(jnp.asarray(draws), jnp.asarray(reference)))
    np.testing.assert_allclose(np.diag(estimate), np.diag(truth), rtol=0.1)
    # draws of the reference itself, few: nearly all shrinkage, the reference comes back
    other = np.array([[2.0, 0.6, 0, 0, 0], [0.6, 1.0, 0, 0, 0]] + [[0] * 5] * 3) + np.diag(
        [0, 0, 1.0, 3.0, 0.5]
    )
    draws = rng.multivariate_normal(np.zeros(size), other, 12)
    chol = np.linalg.cholesky(other)
    whitened = np.linalg.solve(chol, draws.T).T
    _, intensity = ledoit_wolf_to_identity(jnp.asarray(whitened))
    estimate = np.asarray(shrunk_covariance(jnp.asarray(draws), jnp.asarray(other)))
    expected = chol @ _ledoit_wolf_loop(whitened)[0] @ chol.T
    np.testing.assert_allclose(estimate, expected, rtol=1e-9, atol=1e-12)
    assert intensity > 0.5
    np.testing.assert_allclose(estimate, estimate.T)
    assert np.all(np.linalg.eigvalsh(estimate) > 0)


def test_dense_factors_are_numpyros(rng):
    a = rng.normal(size=(5, 5))
    inverse_mass = jnp.asarray(a @ a.T + np.eye(5))
    _, sqrt, sqrt_inv = _initialize_mass_matrix(jnp.zeros(5), inverse_mass, True)
    ours = dense_factors(inverse_mass)
    np.testing.assert_allclose(ours[0], sqrt, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours[1], sqrt_inv, rtol=1e-10, atol=1e-12)
    # momenta p = sqrt z have covariance M = inverse_mass^-1
    np.testing.assert_allclose(ours[0] @ ours[0].T, np.linalg.inv(inverse_mass), rtol=1e-8)


def test_the_window_lies_inside_the_warm_up():
    assert shrinkage_window(100) == (15, 80)
    assert shrinkage_window(14) == (0, 0)
    start, end = shrinkage_window(15)
    assert end - start == MIN_WINDOW
    for num_warmup in range(15, 400, 7):
        start, end = shrinkage_window(num_warmup)
        assert 0 < start and end - start >= MIN_WINDOW and end < num_warmup


def _three_state_problem():
    import numpyro.distributions as dist
    from conftest import THREE_STATE_TRANSITIONS

    from models import MDP, BIRLProblem, Demonstration

    mdp = MDP(THREE_STATE_TRANSITIONS, 0.9)
    demo = Demonstration(mdp, [0, 1, 1, 2], [1, 1, 1, 0])
    return BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0), demo


def test_laplace_adapt_is_refused_where_it_does_not_apply():
    mdp, demo = _three_state_problem()
    with pytest.raises(ValueError, match="applies to RefractiveNUTS, not NUTS"):
        fit(mdp, demo, kernel=NUTS(), parameterisation=Values(), metric=Laplace(adapt=True))
    with pytest.raises(ValueError, match="num_warmup=14 is too short"):
        fit(
            mdp,
            demo,
            kernel=RefractiveNUTS(),
            parameterisation=Values(),
            metric=Laplace(adapt=True),
            num_warmup=14,
        )


def test_the_kernel_shrinks_only_toward_a_given_dense_fixed_metric():
    from inference.kernels.refractive.refraction import PiecewiseTarget
    from inference.kernels.refractive.sampler import RefractiveNUTSKernel

    problem, demo = _three_state_problem()
    target = PiecewiseTarget(problem, demo.padded(16))
    fixed = {"adapt_mass_matrix": False, "shrinkage_adaptation": True}
    for options in (
        {"dense_mass": True, **fixed},  # nothing to shrink toward
        {"dense_mass": False, "inverse_mass_matrix": jnp.ones(3), **fixed},  # diagonal
        {"dense_mass": True, "inverse_mass_matrix": jnp.eye(3), "shrinkage_adaptation": True},
    ):
        with pytest.raises(ValueError, match="shrinks toward a given dense inverse_mass_matrix"):
            RefractiveNUTSKernel(target, **options)
    RefractiveNUTSKernel(target, dense_mass=True, inverse_mass_matrix=jnp.eye(3), **fixed)


@pytest.mark.parametrize("count", [5, 30, 300])
def test_shrinkage_toward_the_diagonal_is_ledoit_wolf_on_the_correlations(rng, count):
    """The first ``count`` rows, standardised by their own sds, shrunk toward I by the
    term-by-term estimator and scaled back; the padding rows change nothing."""
    truth = np.array([[4.0, 1.2, 0.0, 0.3], [1.2, 1.0, 0.2, 0.0], [0.0, 0.2, 0.25, 0.0]])
    truth = np.vstack([truth, [0.3, 0.0, 0.0, 9.0]])
    draws = rng.multivariate_normal(np.zeros(4), truth, count)
    padded = np.vstack([draws, rng.normal(size=(7, 4)) * 100.0])
    estimate = np.asarray(shrunk_to_diagonal(jnp.asarray(padded), count))
    scale = draws.std(0)
    correlation, _ = _ledoit_wolf_loop((draws - draws.mean(0)) / scale)
    np.testing.assert_allclose(estimate, scale[:, None] * correlation * scale, rtol=1e-9)
    # the draws' own variances are kept whatever the intensity
    np.testing.assert_allclose(np.diag(estimate), draws.var(0), rtol=1e-9)
    assert np.all(np.linalg.eigvalsh(estimate) > 0)


def test_shrinkage_toward_the_diagonal_is_nan_where_a_value_never_moved(rng):
    draws = rng.normal(size=(20, 3))
    draws[:, 1] = 0.5
    assert np.all(np.isnan(np.asarray(shrunk_to_diagonal(jnp.asarray(draws), 20))[1]))


def test_the_adaptation_windows_are_numpyros_slow_windows():
    assert adaptation_windows(500) == ((75, 100), (100, 150), (150, 250), (250, 450))
    assert adaptation_windows(100) == ((15, 90),)
    assert adaptation_windows(19) == ()
    for num_warmup in range(20, 2000, 37):
        windows = adaptation_windows(num_warmup)
        assert windows and windows[-1][1] < num_warmup
        assert all(a[1] == b[0] for a, b in zip(windows[:-1], windows[1:]))


@pytest.mark.slow
def test_the_metric_after_the_warm_up_is_the_last_windows_draws_shrunk_to_their_diagonal():
    """RefractiveNUTSKernel with diagonal_shrinkage, run through its warm-up: the metric
    it ends with is recomputed from the draws of NumPyro's last slow window."""
    import jax
    from jax import lax

    from inference.kernels.refractive.refraction import PiecewiseTarget
    from inference.kernels.refractive.sampler import RefractiveNUTSKernel

    problem, demo = _three_state_problem()
    target = PiecewiseTarget(problem, demo.padded(16))
    kernel = RefractiveNUTSKernel(target, dense_mass=True, diagonal_shrinkage=True)
    num_warmup = 150
    state = kernel.init(jax.random.key(0), num_warmup, jnp.zeros(3), (), {})
    np.testing.assert_array_equal(state.adapt_state.inverse_mass_matrix, np.eye(3))

    def step(state, _):
        state = kernel.sample(state, (), {})
        return state, state.values

    state, values = lax.scan(step, state, None, length=num_warmup)
    start, end = adaptation_windows(num_warmup)[-1]
    expected = shrunk_to_diagonal(values[start:end], end - start)
    np.testing.assert_allclose(state.adapt_state.inverse_mass_matrix, expected, rtol=1e-6)
    assert not np.allclose(expected, np.diag(np.diag(expected)))  # a dense metric
    inverse = state.adapt_state.mass_matrix_sqrt_inv
    np.testing.assert_allclose(inverse.T @ inverse, expected, rtol=1e-6, atol=1e-9)


def test_dense_shrinkage_is_refused_where_it_does_not_apply():
    from inference.kernels.refractive.refraction import PiecewiseTarget
    from inference.kernels.refractive.sampler import RefractiveNUTSKernel

    problem, demo = _three_state_problem()
    for kernel, parameterisation in ((NUTS(), Values()), (MH(), Rewards())):
        with pytest.raises(ValueError, match=r"Dense\(shrinkage=True\) applies to RefractiveNUTS"):
            fit(
                problem,
                demo,
                kernel=kernel,
                parameterisation=parameterisation,
                metric=Dense(shrinkage=True),
            )
    target = PiecewiseTarget(problem, demo.padded(16))
    for options in (
        {"dense_mass": False, "diagonal_shrinkage": True},
        {
            "dense_mass": True,
            "inverse_mass_matrix": jnp.eye(3),
            "adapt_mass_matrix": False,
            "shrinkage_adaptation": True,
            "diagonal_shrinkage": True,
        },
    ):
        with pytest.raises(ValueError, match="diagonal_shrinkage adapts a dense metric"):
            RefractiveNUTSKernel(target, **options)
