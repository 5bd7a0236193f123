"""A dense metric from a few warm-up draws: their covariance shrunk toward a reference.

With ``n`` draws in ``F`` dimensions and ``n`` not much larger than ``F`` (50 to 100
draws of 144 values) the sample covariance is singular or nearly so, and NumPyro's
regularisation (toward ``1e-3 I``) then gives a metric with tiny directions and a
tiny step size. Here the draws are whitened by a reference metric ``Sigma_0`` (the
Laplace one: right about the smooth part of the posterior), and their covariance
``C`` is shrunk toward the identity, i.e. toward ``Sigma_0``, by the Ledoit-Wolf
intensity (Ledoit & Wolf, "A well-conditioned estimator for large-dimensional
covariance matrices", J. Multivariate Anal. 2004)::

    Sigma = L ((1 - a) C + a I) L^T,    L L^T = Sigma_0,
    a = min(1, sum_i ||y_i y_i^T - C||^2 / (n^2 ||C - I||^2)).

The draws decide the directions where they carry information; the reference keeps
the rest. Without a reference (:func:`shrunk_to_diagonal`, the metric of
``Dense(shrinkage=True)``) the draws are whitened by their own variances, i.e. their
correlation matrix is shrunk toward the identity: at 144 states of the box's goal
task, 325 draws gave a metric under which the posterior's condition number (of the
square root) is 3.4, where the draws' variances alone leave 27.

All arrays are ``float`` JAX arrays; the functions are pure and jittable.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular
from numpyro.infer.hmc_util import build_adaptation_schedule

__all__ = [
    "shrinkage_window",
    "adaptation_windows",
    "ledoit_wolf_to_identity",
    "shrunk_covariance",
    "shrunk_to_diagonal",
    "dense_factors",
]

#: the least number of draws a shrinkage window may hold
MIN_WINDOW = 10


def shrinkage_window(num_warmup: int) -> tuple[int, int]:
    """``(start, end)``: the warm-up iterations whose draws estimate the metric.

    The first 15% let the chain reach the typical set and the step size settle under
    the reference metric; the last 20% re-adapt the step size to the new metric.
    ``end - start`` is 0 when the warm-up is too short for a window of
    :data:`MIN_WINDOW` draws.
    """
    start, end = int(0.15 * num_warmup), int(0.8 * num_warmup)
    return (start, end) if end - start >= MIN_WINDOW else (0, 0)


def adaptation_windows(num_warmup: int) -> tuple[tuple[int, int], ...]:
    """``((start, end), ...)``, half-open: NumPyro's slow windows of a warm-up.

    The windows over which NumPyro's own adaptation estimates a metric (75 fast
    iterations first, windows doubling from 25 draws, 50 fast ones last); none for a
    warm-up under 20 iterations.
    """
    windows = build_adaptation_schedule(num_warmup)[1:-1]
    return tuple((int(w.start), int(w.end) + 1) for w in windows)


def _centred(draws, count):
    """``[K, F]``: the first ``count`` rows of ``draws [K, F]`` less their mean, the rest 0."""
    rows = (jnp.arange(draws.shape[0]) < count)[:, None]
    mean = jnp.sum(jnp.where(rows, draws, 0.0), axis=0) / count
    return jnp.where(rows, draws - mean, 0.0)


def ledoit_wolf_to_identity(whitened, count=None):
    """``(covariance [F, F], intensity)`` of ``whitened [n, F]`` draws, shrunk toward ``I``.

    With ``count``, only the first ``count`` rows are draws (the rest are ignored).
    """
    n = whitened.shape[0] if count is None else count
    centred = _centred(whitened, n)
    sample = centred.T @ centred / n
    # sum_i ||y_i y_i^T - C||_F^2 = sum_i ||y_i||^4 - n ||C||_F^2 (centred y_i)
    spread = (jnp.sum(jnp.sum(centred**2, axis=1) ** 2) - n * jnp.sum(sample**2)) / n**2
    identity = jnp.eye(sample.shape[0], dtype=sample.dtype)
    distance = jnp.sum((sample - identity) ** 2)
    intensity = jnp.clip(spread / jnp.maximum(distance, jnp.finfo(sample.dtype).tiny), 0.0, 1.0)
    return (1.0 - intensity) * sample + intensity * identity, intensity


def shrunk_covariance(draws, reference):
    """``[F, F]`` the covariance of ``draws [n, F]`` shrunk toward ``reference [F, F]``."""
    chol = jnp.linalg.cholesky(reference)
    whitened = solve_triangular(chol, draws.T, lower=True).T
    shrunk, _ = ledoit_wolf_to_identity(whitened)
    covariance = chol @ shrunk @ chol.T
    return (covariance + covariance.T) / 2


def shrunk_to_diagonal(draws, count):
    """``[F, F]``: the covariance of the first ``count`` of ``draws [K, F]``, shrunk
    toward its diagonal.

    NaN where a coordinate did not move over the draws (its variance is zero).
    """
    centred = _centred(draws, count)
    scale = jnp.sqrt(jnp.sum(centred**2, axis=0) / count)
    scale = jnp.where(scale > 0, scale, jnp.nan)
    correlation, _ = ledoit_wolf_to_identity(centred / scale, count)
    covariance = scale[:, None] * correlation * scale[None, :]
    return (covariance + covariance.T) / 2


def dense_factors(inverse_mass):
    """``(mass_matrix_sqrt, mass_matrix_sqrt_inv)`` of ``inverse_mass [F, F]``, as NumPyro's.

    ``mass_matrix_sqrt_inv`` is the lower-triangular ``R`` with ``R^T R =
    inverse_mass``, and ``mass_matrix_sqrt = R^-1`` (momenta ``p = R^-1 z`` have
    covariance ``M = inverse_mass^-1``).
    """
    flipped = jnp.linalg.cholesky(inverse_mass[::-1, ::-1])[::-1, ::-1]
    sqrt_inv = flipped.T
    identity = jnp.eye(inverse_mass.shape[0], dtype=inverse_mass.dtype)
    return solve_triangular(sqrt_inv, identity, lower=True), sqrt_inv
