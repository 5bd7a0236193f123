"""Laplace preconditioning: the metric is the inverse Hessian, the posterior unchanged."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import mean_and_mcse, three_state_exact_posterior

from inference import MAP, MH, NUTS, Dense, Laplace, PolicyWalk, Values, fit
from inference.tuning.laplace import (
    DEFAULT_ITERATIONS,
    MAX_DIMENSION,
    POLISHES,
    laplace_approximation,
    laplace_starts,
    mean_hessian,
)

# a component outside Z MCSE of its exact value has probability 6.3e-5 (two-sided), so an
# assertion over at most six components (three means and three sds) fails wrongly at most
# 3.8e-4 of the time, whatever their correlation (the union bound)
Z = 4.0


@pytest.fixture(scope="module")
def exact():
    return three_state_exact_posterior()


@pytest.mark.parametrize("polish", POLISHES)
def test_gaussian_potential_gives_its_mean_and_covariance(rng, polish):
    mean = rng.normal(size=4)
    factor = rng.normal(size=(4, 4))
    covariance = factor @ factor.T + 0.1 * np.eye(4)
    precision = jnp.asarray(np.linalg.inv(covariance))

    def potential(z):
        d = z["x"] - mean
        return 0.5 * d @ precision @ d

    laplace = jax.jit(lambda z: laplace_approximation(potential, z, polish=polish))(
        {"x": jnp.zeros(4)}
    )
    assert bool(laplace.converged)
    assert int(laplace.num_clipped) == 0
    np.testing.assert_allclose(laplace.mode, mean, atol=1e-5)
    np.testing.assert_allclose(laplace.inverse_mass_matrix, covariance, rtol=1e-5, atol=1e-8)
    starts = laplace_starts(laplace, jax.random.key(0), 20000)
    assert starts.shape == (20000, 4)
    # the starts are draws from N(mode, covariance): sample covariance within 5%
    np.testing.assert_allclose(
        np.cov(np.asarray(starts).T), covariance, atol=0.05 * covariance.max()
    )


def test_mean_hessian_of_a_piecewise_quadratic_is_its_expectation():
    """``U = |z|^2 / 2 + 1.5 sum relu(z - b)^2`` has Hessian ``diag(1 + 3 [z > b])``:
    over ``N(0, I)`` its mean is ``1 + 3 P(z_i > b_i)`` (the normal tail), within 4 MCSE."""
    from scipy.stats import norm

    kinks = jnp.asarray([0.0, 0.5, 1.0])

    def potential(z):
        return 0.5 * jnp.sum(z**2) + 1.5 * jnp.sum(jax.nn.relu(z - kinks) ** 2)

    count = 4000
    mean, kept = mean_hessian(potential, jnp.zeros(3), jnp.eye(3), jax.random.key(0), count)
    assert int(kept) == count
    mean = np.asarray(mean)
    tail = norm.sf(np.asarray(kinks))
    mcse = 3.0 * np.sqrt(tail * (1 - tail) / count)
    assert np.all(np.abs(np.diag(mean) - (1 + 3 * tail)) <= Z * mcse), (np.diag(mean), tail)
    np.testing.assert_array_equal(mean - np.diag(np.diag(mean)), 0.0)  # separable


def test_mean_hessian_leaves_out_non_finite_draws():
    """Where ``z_0 > 1.5`` the Hessian is infinite: the mean is over the other draws."""

    def potential(z):
        return 0.5 * jnp.where(z[0] > 1.5, jnp.inf, 1.0) * z[0] ** 2 + 0.5 * z[1] ** 2

    noise = jax.random.normal(jax.random.key(1), (500, 2))  # the draws, as mean_hessian's
    mean, kept = mean_hessian(potential, jnp.zeros(2), jnp.eye(2), jax.random.key(1), 500)
    assert int(kept) == int(np.sum(np.asarray(noise[:, 0]) <= 1.5)) < 500
    np.testing.assert_allclose(mean, np.eye(2), atol=1e-12)


def test_averaged_metric_of_a_gaussian_is_its_covariance(rng):
    """A quadratic potential's Hessian is the same everywhere: averaging changes nothing."""
    factor = rng.normal(size=(3, 3))
    covariance = factor @ factor.T + 0.1 * np.eye(3)
    precision = jnp.asarray(np.linalg.inv(covariance))

    def potential(z):
        return 0.5 * z["x"] @ precision @ z["x"]

    options, starts, laplace = Laplace(average=16).prepare(
        potential, {"x": jnp.zeros(3)}, jax.random.key(0), 2
    )
    np.testing.assert_allclose(laplace.inverse_mass_matrix, covariance, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(options["inverse_mass_matrix"], covariance, rtol=1e-6, atol=1e-9)
    # the starts come from the same key with or without averaging
    plain = Laplace().prepare(potential, {"x": jnp.zeros(3)}, jax.random.key(0), 2)[1]
    np.testing.assert_allclose(starts["x"], plain["x"], rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("average", [-1, 2.5, True, "8"])
def test_average_is_checked(average):
    with pytest.raises(ValueError, match="average"):
        Laplace(average=average)


def test_averaging_needs_a_key():
    with pytest.raises(ValueError, match="PRNG key"):
        laplace_approximation(lambda z: jnp.sum(z["x"] ** 2), {"x": jnp.zeros(2)}, average=4)


def test_indefinite_hessian_is_made_positive_definite():
    """A saddle at the start: |eigenvalues| with a floor, and the clipped ones counted."""

    def potential(z):
        x, y = z["x"]
        return 0.5 * x**2 - 0.5 * y**2

    laplace = laplace_approximation(potential, {"x": jnp.zeros(2)}, max_iterations=0)
    np.testing.assert_allclose(np.diag(laplace.inverse_mass_matrix), [1.0, 1.0], rtol=1e-6)
    assert int(laplace.num_clipped) == 1
    assert np.all(np.linalg.eigvalsh(np.asarray(laplace.inverse_mass_matrix)) > 0)


def test_too_many_parameters_for_a_dense_hessian():
    with pytest.raises(ValueError, match="dense"):
        laplace_approximation(lambda z: jnp.sum(z["x"] ** 2), {"x": jnp.zeros(MAX_DIMENSION + 1)})


@pytest.mark.parametrize(
    "options",
    [
        {"kernel": NUTS()},
        {"kernel": NUTS(), "parameterisation": Values()},
        {"kernel": NUTS(), "parameterisation": Values(posterior="valuewalk")},
        {"kernel": NUTS(), "parameterisation": Values(), "metric": Laplace(average=16)},
    ],
    ids=["nuts-reward", "nuts-values", "nuts-values-nojac", "nuts-values-averaged"],
)
@pytest.mark.slow
def test_laplace_metric_samples_the_exact_posterior(exact, options):
    """The grid posterior's mean (or the no-Jacobian one's) within MCSE."""
    mdp, demo, prior, exact_mean, exact_mean_no_jacobian = exact
    options = dict(options)
    post = fit(
        mdp,
        demo,
        prior,
        eta=1.0,
        metric=options.pop("metric", Laplace()),
        num_warmup=300,
        num_samples=2000,
        num_chains=2,
        seed=3,
        **options,
    )
    assert post.diagnostics().max_rhat < 1.01
    stated = options.get("parameterisation", Values()).posterior == "stated"
    target = exact_mean if stated else exact_mean_no_jacobian
    estimate, mcse = mean_and_mcse(post.samples["reward"])
    # 2e-3: the grid's truncation and quadrature error
    assert np.all(np.abs(estimate - target) <= Z * mcse + 2e-3), (estimate, target)


@pytest.mark.slow
def test_laplace_metric_is_the_inverse_hessian_at_the_mode(exact):
    """The fit's fixed metric is ``H^{-1}`` at the mode, found here anew; warm-up keeps it."""
    from jax.scipy.optimize import minimize
    from numpyro.infer import MCMC

    mdp, demo, prior, *_ = exact
    post = fit(mdp, demo, prior, metric=Laplace(), num_warmup=50, num_samples=10, num_chains=1)
    metric = np.asarray(post.laplace.inverse_mass_matrix)

    def potential(r):
        return -post.problem.log_joint({"reward": r}, demo)

    mode = minimize(potential, jnp.zeros(3), method="BFGS").x
    expected = np.linalg.inv(np.asarray(jax.hessian(potential)(mode)))
    np.testing.assert_allclose(metric, expected, rtol=1e-3, atol=1e-6)
    # the kernel built from the Laplace metric's options adapts only its step size:
    # after warm-up its inverse mass matrix is still the one it was given
    options, starts, _ = Laplace().prepare(
        lambda z: potential(z["reward"]), {"reward": jnp.zeros(3)}, jax.random.key(0), 1
    )
    kernel = NUTS().mcmc_kernel(
        potential_fn=lambda z: potential(z["reward"]), metric=Laplace(), **options
    )
    mcmc = MCMC(kernel, num_warmup=50, num_samples=10, progress_bar=False)
    mcmc.run(jax.random.key(1), init_params=jax.tree.map(lambda x: x[0], starts))
    adapted = mcmc.last_state.adapt_state.inverse_mass_matrix
    if isinstance(adapted, dict):
        (adapted,) = adapted.values()
    assert mcmc.last_state.adapt_state.step_size != 1.0  # the warm-up did run
    np.testing.assert_allclose(adapted, options["inverse_mass_matrix"], rtol=1e-12)
    np.testing.assert_allclose(adapted, expected, rtol=1e-3, atol=1e-6)


def test_mass_matrix_is_checked(exact):
    mdp, demo, prior, *_ = exact
    with pytest.raises(ValueError, match="metric must be Diagonal"):
        fit(mdp, demo, prior, metric="full")
    with pytest.raises(ValueError, match=r"Laplace\(\) is not a metric of MH"):
        fit(mdp, demo, prior, kernel=MH(), metric=Laplace())
    with pytest.raises(ValueError, match="PolicyWalk takes no metric"):
        fit(mdp, demo, prior, kernel=PolicyWalk(), metric=Dense())
    with pytest.raises(ValueError, match="metric does not apply to MAP"):
        fit(mdp, demo, prior, kernel=MAP(), metric=Laplace())


@pytest.mark.parametrize("polish", POLISHES)
def test_polish_on_a_kink_ends_no_higher_than_adam(polish):
    """A kinked potential (as the hard-max backup makes): the polish may stop short of
    its tolerance, but its mode is never above the point Adam handed it."""
    target = jnp.array([1.0, 0.8, -0.5])

    def potential(z):
        x = z["x"]
        return 0.5 * jnp.sum((x - target) ** 2) + 0.7 * jnp.maximum(x[0], x[1])

    start = {"x": jnp.zeros(3)}
    adam_only = laplace_approximation(potential, start, max_iterations=0)
    laplace = jax.jit(lambda z: laplace_approximation(potential, z, polish=polish))(start)
    assert float(laplace.potential) <= float(adam_only.potential)
    # the minimiser sits on the kink x0 = x1 = (1 + 0.8 - 0.7) / 2, x2 = -0.5
    np.testing.assert_allclose(laplace.mode, [0.55, 0.55, -0.5], atol=1e-4)
    assert np.all(np.isfinite(np.asarray(laplace.inverse_mass_matrix)))


def _cosh_potential(z):
    """``sum cosh(z - 1)``: convex, not quadratic; gradient ``sinh``, Hessian ``diag(cosh)``."""
    return jnp.sum(jnp.cosh(z["x"] - 1.0))


def test_newton_ends_with_the_hessian_at_its_mode():
    """Converged from Adam-free starts far out: the mode is 1 and the metric the inverse
    of the Hessian there, computed anew (not the Hessian of an earlier iterate)."""
    start = {"x": jnp.array([-1.5, 0.0, 2.5])}
    laplace = jax.jit(
        lambda z: laplace_approximation(_cosh_potential, z, adam_steps=0, polish="newton")
    )(start)
    assert bool(laplace.converged)
    np.testing.assert_allclose(laplace.mode, 1.0, atol=1e-5)
    expected = np.linalg.inv(
        np.asarray(jax.hessian(lambda x: _cosh_potential({"x": x}))(laplace.mode))
    )
    np.testing.assert_allclose(laplace.inverse_mass_matrix, expected, rtol=1e-6)


def test_newton_iteration_cap_keeps_the_hessian_of_its_last_point():
    """One iteration allowed: one full Newton step ``x - tanh(x - 1)`` (it lowers every
    ``cosh``), not converged, with the metric ``diag(1 / cosh)`` at that point."""
    x = np.array([-1.0, 0.5, 2.0])
    laplace = laplace_approximation(
        _cosh_potential, {"x": jnp.asarray(x)}, adam_steps=0, max_iterations=1, polish="newton"
    )
    stepped = x - np.tanh(x - 1.0)
    np.testing.assert_allclose(laplace.mode, stepped, rtol=1e-6)
    assert not bool(laplace.converged)
    np.testing.assert_allclose(
        np.diag(laplace.inverse_mass_matrix), 1.0 / np.cosh(stepped - 1.0), rtol=1e-6
    )


def test_newton_descends_from_a_saddle_region():
    """``x^2 / 2 - y^2 / 2 + y^4 / 4`` from a point where the Hessian is indefinite: the
    floored ``|H|`` direction still descends, to the minimum at ``(0, 1)``."""

    def potential(z):
        x, y = z["x"]
        return 0.5 * x**2 - 0.5 * y**2 + 0.25 * y**4

    start = {"x": jnp.array([0.4, 0.2])}
    laplace = laplace_approximation(potential, start, adam_steps=0, polish="newton")
    assert bool(laplace.converged)
    np.testing.assert_allclose(laplace.mode, [0.0, 1.0], atol=1e-5)
    # the Hessian at the minimum, diag(1, 2), is positive definite: nothing clipped
    assert int(laplace.num_clipped) == 0
    np.testing.assert_allclose(np.diag(laplace.inverse_mass_matrix), [1.0, 0.5], rtol=1e-5)


def test_polish_is_checked():
    with pytest.raises(ValueError, match="polish"):
        Laplace(polish="lbfgs")
    with pytest.raises(ValueError, match="polish"):
        laplace_approximation(lambda z: jnp.sum(z["x"] ** 2), {"x": jnp.zeros(2)}, polish="sgd")


def test_newton_default_cap_is_the_polish_own():
    """``sum x^8`` from 1: each Newton step multiplies ``x`` by 6/7, so 5 iterations stop
    short; the default (``max_iterations=None``: :data:`DEFAULT_ITERATIONS`) converges."""

    def potential(z):
        return jnp.sum(z["x"] ** 8)

    start = {"x": jnp.ones(2)}
    capped = laplace_approximation(potential, start, adam_steps=0, max_iterations=5)
    np.testing.assert_allclose(capped.mode, (6 / 7) ** 5, rtol=1e-6)
    assert not bool(capped.converged)
    default = laplace_approximation(potential, start, adam_steps=0)
    assert bool(default.converged)
    assert Laplace().max_iterations is None
    assert DEFAULT_ITERATIONS["newton"] > 5
    assert float(default.potential) < float(capped.potential)
