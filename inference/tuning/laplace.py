"""Laplace preconditioning: the posterior's mode and curvature set the MCMC metric.

Why. BIRL posteriors are badly scaled and strongly correlated. In value space
the prior on ``r = (I - gamma P_pi) V`` couples each value to its neighbours'
(scales from ``sigma`` down to ``(1 - gamma) sigma``), and the likelihood pins a
few value differences along the demonstrated path. A diagonal metric cannot
undo the correlations, and a dense one estimated from a short warm-up is too
noisy to. The Hessian ``H`` of the potential ``U = -log p`` at its mode is the
exact precision of the Gaussian part, obtained without sampling, so NUTS with
inverse mass matrix ``H^{-1}`` needs far shorter trees (measured in
``experiments/benchmark.py``).

What is computed, in the sampler's unconstrained space ``z [D]``:

1. the mode ``z*``: Adam from the model's initial point, then Newton's method with
   backtracking (``polish="newton"``, :func:`_newton`) or the lower end point of
   ``jax.scipy``'s and ``optimistix``'s BFGS (``polish="bfgs"``); see below;
2. ``H = d^2 U / dz^2`` at ``z*`` by forward-over-reverse differentiation (the
   implicit gradient of value iteration is itself differentiable): Newton's last
   iteration's, which does not move;
3. ``H = U diag(w) U^T`` and the metric ``H^{-1} = U diag(1 / max(|w|, floor)) U^T``:
   the absolute value and a floor relative to ``max |w|`` make it positive
   definite when ``z*`` sits on a kink of the hard max (where ``H`` is only
   piecewise defined) or BFGS stopped short;
4. with ``average = n``: ``H`` replaced by the mean Hessian at ``n`` draws of
   ``N(z*, H^{-1})`` (:func:`mean_hessian`), then regularised as in 3.

Why average. In value space the prior's curvature is ``(I - gamma P_pi)^T (I - gamma
P_pi) / sigma^2``, which depends on the greedy policy ``pi``: the mode's Hessian is
that of the mode's region only, and the posterior spreads over many regions (on the
145-state ValueWalk task 92 of the 144 free states change their greedy action between
two draws). There the stated posterior, whitened by the mode's metric, has standard
deviations from 0.29 to 3.6 (a condition number of 12); by the inverse of the mean
Hessian over 32 Laplace draws, 0.69 to 3.0 (4.3); over the posterior's own draws, 4.0.

The metric only changes how fast a chain mixes, never what it samples: NUTS with
any fixed positive-definite metric leaves the posterior invariant. Chains start
at independent draws from ``N(z*, H^{-1})``, so they do not all start at one point.
``H`` is a dense ``D x D`` matrix, so this is for ``D`` up to a few thousand.

Which BFGS. Measured (float64, 2 CPU cores) from the point Adam's 500 steps reach,
as the change of ``U`` and the time of the jitted search:

=====================  ========================  ========================  =====================
problem                ``jax.scipy`` BFGS        ``optax.lbfgs`` (zoom)    ``optimistix.BFGS``
=====================  ========================  ========================  =====================
Gaussian, D = 4        0 (at the mode), 0.1 ms   0, 0.0 ms                 0, 0.0 ms
3 states, rewards      0, 0.1 ms                 +2e-15, 0.2 ms            0, 0.2 ms
3 states, values       -6.45e-6, 0.2 ms          -6.45e-6, 0.1 ms          -6.45e-6, 0.1 ms
ValueWalk 5x5, D = 25  -1.49e-3, 13 ms (failed)  -1.63e-3, 1460 ms (cap)   -1.63e-3, 8 ms
ValueWalk 8x8, D = 64  **+0.34**, 2 ms (failed)  -3.0e-5, 3300 ms (cap)    -1.5e-4, 110 ms
goal 7x7, D = 49       **+0.12**, 2 ms (failed)  -2.7e-5, 2900 ms (cap)    -7.7e-6, 62 ms
=====================  ========================  ========================  =====================

On the hard-max kinks ``jax.scipy``'s line search can fail after one step with its
last point *worse* than the start (the 8x8 and 7x7 rows); ``optax.lbfgs`` descends
but never meets a gradient tolerance there (the gradient jumps across a kink), so it
runs to the iteration cap. ``optimistix.BFGS`` looked best in float64, but on the
145-state ValueWalk task in float32 (what the benchmark runs) it stopped at
``U = 535.785`` whatever its tolerance (1e-5 to 1e-9), where ``jax.scipy``'s BFGS
reached ``535.516``; from that mode NUTS took trees of 95-127 steps (ESS 1210-1353
of 2000 draws, 3.5 s a fit once compiled), from optimistix's 255-450 steps (ESS
795-934, 10.6 s). Neither dominates, and both are cheap next to the sampling, so
both run from Adam's point and the lower finite end point is kept (never one above
the start).

Which polish. Newton's method needs ``H`` at every iteration, which the metric needs
at the end anyway; each iteration takes ``H`` and the gradient in one pass. Its loop
compiles to far less than the two BFGS searches with their line searches: at 145
states of ValueWalk's task (float32, RefractiveNUTS with ``Laplace()``, 20 warm-up
steps) XLA compiled the fit in 6.6-6.8 s against 7.5-8.4 s, and tracing took 1.0-1.2
s against 1.6-1.7 s. Modes reached (``U``), measured with ``fit`` and 20 warm-up
steps, one chain (``float32`` as the benchmark runs; ``float64`` in brackets):

=========================  ==========================  ==========================
problem                    ``"newton"``                ``"bfgs"``
=========================  ==========================  ==========================
ValueWalk 5x5, values      131.7994 (141.8116)         131.8001 (141.8116)
ValueWalk 5x5, rewards     131.7999 (141.8116)         131.7999 (141.8116)
ValueWalk 8x8, values      268.0791 (**266.0463**)     268.0791 (266.0333)
ValueWalk 8x8, rewards     268.0729 (266.0334)         268.0729 (266.0333)
ValueWalk 12x12, values    **535.5119** (526.7509)     535.5147 (526.7509)
ValueWalk 16x16, values    **896.1699** (895.6327)     896.1748 (895.6327)
goal 7x7, values           63.5782 (68.4438)           63.5780 (68.4438)
goal 7x7, rewards          102.5963 (105.0883)         102.5963 (105.0883)
=========================  ==========================  ==========================

Newton stops on a kink where no step along its direction lowers ``U`` (the 8x8 values
row in float64, 0.013 above BFGS; two other cells are 1e-4 and 2e-4 above); in float32
it reached the lower mode at 145 and 257 states, where BFGS stopped short. From Newton's
mode at 145 states the adapted Laplace metric gave 0.0254 / 0.0233 / 0.0372 s per
effective sample (seeds 0 / 1 / 2, benchmark defaults, compilation included) against
0.0351 / 0.0282 / 0.0345 from the BFGS mode. Nothing here is hand-written but the
polishes, the choice between the BFGS end points and the metric's eigenvalue floor, for
which no library has an equivalent.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optimistix as optx
from jax import lax
from jax.flatten_util import ravel_pytree
from jax.scipy.optimize import minimize

from inference.tuning.adam import adam, cosine_rates

__all__ = [
    "LaplaceApproximation",
    "laplace_approximation",
    "laplace_starts",
    "mean_hessian",
    "MAX_DIMENSION",
    "POLISHES",
    "DEFAULT_ITERATIONS",
    "check_polish",
]

MAX_DIMENSION = 4096
"""Largest ``D`` for which a dense ``D x D`` Hessian is formed."""

POLISHES = ("newton", "bfgs")
"""The searches that polish Adam's point into the mode (:func:`laplace_approximation`)."""


def check_polish(polish) -> None:
    """Raise ``ValueError`` unless ``polish`` is one of :data:`POLISHES`."""
    if polish not in POLISHES:
        raise ValueError(f"polish must be one of {POLISHES}, got {polish!r}")


#: each polish's iteration cap where none is given. Newton's is lower: an iteration
#: costs a Hessian, it converged in 2-19 iterations on the problems of the table above,
#: and where it stops on kinks it can crawl along them (ValueWalk's 8x8 task in float64:
#: 117 iterations of steps halved 7-28 times, decreases of 1e-9 to 1e-3 in ``U``)
DEFAULT_ITERATIONS = {"newton": 100, "bfgs": 1000}


class LaplaceApproximation(NamedTuple):
    """Gaussian approximation ``N(mode, inverse_mass_matrix)`` in unconstrained space."""

    mode: jax.Array
    """``[D]`` flattened unconstrained mode (sites in sorted order, as ``ravel_pytree``)."""
    inverse_mass_matrix: jax.Array
    """``[D, D]`` regularised inverse Hessian of the potential at ``mode`` (of the mean
    Hessian around it, with ``average``)."""
    potential: jax.Array
    """``U(mode)``, the potential energy at the mode."""
    converged: jax.Array
    """Whether the polish met its tolerance: Newton's decrement, or BFGS's on the steps'
    changes of ``z`` and ``U`` (a preconditioner is still usable if not; Newton stops
    short of it on a kink of the hard max)."""
    num_clipped: jax.Array
    """How many Hessian eigenvalues were non-positive or below the floor."""


def _regularised_inverse(hessian, floor: float):
    """``U diag(1 / max(|w|, floor * max|w|)) U^T`` of a symmetric ``[D, D]`` matrix."""
    symmetric = 0.5 * (hessian + hessian.T)
    eigenvalues, eigenvectors = jnp.linalg.eigh(symmetric)
    threshold = floor * jnp.max(jnp.abs(eigenvalues))
    clipped = jnp.maximum(jnp.abs(eigenvalues), threshold)
    num_clipped = jnp.sum((eigenvalues <= 0) | (eigenvalues < threshold))
    return (eigenvectors / clipped) @ eigenvectors.T, num_clipped


#: step halvings of the Newton polish's backtracking before it stops where it is
MAX_HALVINGS = 30


def _newton_direction(hessian, gradient, floor: float):
    """``[D]`` ``-H^-1 g``: by Cholesky where ``H`` is positive definite, else through
    the regularised inverse (:func:`_regularised_inverse`, ``|w|`` floored), so that it
    always descends. On a hard-max kink ``H`` is one region's and may be indefinite."""
    symmetric = 0.5 * (hessian + hessian.T)
    factor = jnp.linalg.cholesky(symmetric)

    def by_cholesky(_):
        return -jax.scipy.linalg.cho_solve((factor, True), gradient)

    def by_eigenvalues(_):
        return -_regularised_inverse(symmetric, floor)[0] @ gradient

    return lax.cond(jnp.all(jnp.isfinite(factor)), by_cholesky, by_eigenvalues, None)


def _newton(flat_potential, start, max_iterations: int, floor: float):
    """``(mode [D], hessian [D, D], converged)``: Newton's method from ``start`` with
    backtracking, ending with the Hessian at the point it returns.

    Each iteration takes the gradient and Hessian in one forward-over-reverse pass,
    halves the Newton step until ``U`` decreases (:data:`MAX_HALVINGS` at most) and
    stops where none does (a kink of the hard-max backup) or where the Newton
    decrement ``-g . d`` is below the tolerance (``converged``). The last iteration does
    not move, so its Hessian is the mode's: the metric needs no Hessian of its own.
    ``U`` never increases, so the result is never worse than ``start``.
    """
    bits = jnp.finfo(start.dtype).bits
    tolerance = 1e-10 if bits == 64 else 1e-6

    def gradient_twice(z):
        gradient = jax.grad(flat_potential)(z)
        return gradient, gradient

    curvature = jax.jacfwd(gradient_twice, has_aux=True)  # z -> (H, g)

    def body(carry):
        z, value, _, iteration, _, _ = carry
        hessian, gradient = curvature(z)
        direction = _newton_direction(hessian, gradient, floor)
        converged = -jnp.dot(gradient, direction) <= tolerance * (1.0 + jnp.abs(value))

        def worse(search):
            _, trial, halvings = search
            return ~(trial < value) & (halvings <= MAX_HALVINGS)

        def halve(search):
            step, _, halvings = search
            step = 0.5 * step
            return step, flat_potential(z + step * direction), halvings + 1

        # from 2: the first halving tries the full step (one call site of U)
        start_search = (jnp.asarray(2.0, z.dtype), jnp.asarray(jnp.inf, z.dtype), 0)
        step, trial, _ = lax.while_loop(worse, halve, start_search)
        # a NaN trial compares false: no move
        moved = (trial < value) & ~converged & (iteration < max_iterations)
        z = jnp.where(moved, z + step * direction, z)
        return z, jnp.where(moved, trial, value), hessian, iteration + 1, ~moved, converged

    size = start.shape[0]
    carry = (start, flat_potential(start), jnp.zeros((size, size), start.dtype), 0)
    carry += (jnp.array(False), jnp.array(False))
    mode, _, hessian, _, _, converged = lax.while_loop(lambda c: ~c[4], body, carry)
    return mode, hessian, converged


def _bfgs(flat_potential, start, max_iterations: int):
    """``(z, converged)``: the lower end point of two BFGS searches from ``start [D]``.

    ``jax.scipy``'s and ``optimistix``'s each stop short on some kinks of the hard-max
    backup where the other does not (module docstring); ``z`` is never worse than
    ``start`` and never NaN.
    """
    scipy = minimize(flat_potential, start, method="BFGS", options={"maxiter": max_iterations})
    tolerance = 1e-8 if jnp.finfo(start.dtype).bits == 64 else 1e-5
    optimistix = optx.minimise(
        lambda z, _: flat_potential(z),
        optx.BFGS(rtol=tolerance, atol=tolerance),
        start,
        max_steps=max_iterations,
        throw=False,  # a failed search still leaves a usable point
    )
    points = jnp.stack([start, scipy.x, optimistix.value])
    values = jax.vmap(flat_potential)(points)
    values = jnp.where(jnp.all(jnp.isfinite(points), axis=1), values, jnp.inf)
    values = jnp.where(jnp.isnan(values), jnp.inf, values)
    best = jnp.argmin(values)  # the start wins ties: no search made it worse
    converged = jnp.where(
        best == 1, scipy.success, (best == 2) & (optimistix.result == optx.RESULTS.successful)
    )
    return points[best], converged


def mean_hessian(flat_potential, mode, inverse, key, count: int):
    """``(mean [D, D], kept)``: the mean Hessian of ``flat_potential`` around ``mode``.

    At ``count`` draws of ``N(mode, inverse)``, one Hessian at a time (memory of one
    ``[D, D]``). A draw whose Hessian is not finite is left out; ``kept`` counts the
    others (``mean`` is zeros where it is 0).
    """
    hessian = jax.hessian(flat_potential)

    def add(carry, point):
        total, kept = carry
        at_point = hessian(point)
        finite = jnp.all(jnp.isfinite(at_point))
        return (total + jnp.where(finite, at_point, 0.0), kept + finite), None

    start = (jnp.zeros_like(inverse), jnp.zeros((), mode.dtype))
    (total, kept), _ = lax.scan(add, start, _gaussian_draws(mode, inverse, key, count))
    return total / jnp.maximum(kept, 1.0), kept


def laplace_approximation(
    potential_fn,
    init_params: dict,
    *,
    adam_steps: int = 500,
    adam_learning_rate: float = 0.3,
    max_iterations: int | None = None,
    polish: str = "newton",
    floor: float = 1e-8,
    average: int = 0,
    key=None,
) -> LaplaceApproximation:
    """Mode and regularised inverse Hessian of ``potential_fn`` (pure; ``jit`` it).

    Args:
        potential_fn: ``U(z)``, minus the log density over the unconstrained dict ``z``.
        init_params: ``{site: value}`` where the search starts.
        adam_steps, adam_learning_rate: Adam steps (cosine-decayed step size) before
            BFGS. Started far from the mode, BFGS stops on the first kink of a hard-max
            backup whose line search fails; at 145 states of the ValueWalk task that
            left it 3 nats short and gave NUTS trees of 840 steps instead of 120.
        max_iterations: iteration cap of the polish after Adam (0: none; ``None``: the
            polish's :data:`DEFAULT_ITERATIONS`).
        polish: ``"newton"`` (:func:`_newton`, the default) or ``"bfgs"`` (the lower
            end point of two BFGS searches, :func:`_bfgs`). Newton's method needs the
            Hessian at every iteration, which the metric needs anyway at the end.
        floor: smallest eigenvalue kept, relative to the largest in absolute value.
        average: where positive, the metric inverts the mean Hessian at this many draws
            of the mode's Laplace Gaussian (:func:`mean_hessian`) instead of the
            mode's Hessian.
        key: PRNG key of those draws (with ``average``).
    """
    check_polish(polish)
    if max_iterations is None:
        max_iterations = DEFAULT_ITERATIONS[polish]
    start, unravel = ravel_pytree(init_params)
    if start.shape[0] > MAX_DIMENSION:
        raise ValueError(
            f"a Laplace metric needs a dense {start.shape[0]} x {start.shape[0]} Hessian; "
            f"use it up to {MAX_DIMENSION} parameters and a diagonal metric above"
        )

    def flat_potential(z):
        return potential_fn(unravel(z))

    if adam_steps:
        rates = cosine_rates(adam_learning_rate, adam_steps)
        nearer, _ = adam(flat_potential, start, rates.astype(start.dtype), lambda z: z)
        start = jnp.where(flat_potential(nearer) < flat_potential(start), nearer, start)
    if max_iterations and polish == "newton":
        mode, hessian, converged = _newton(flat_potential, start, max_iterations, floor)
    else:
        mode, converged = start, jnp.array(False)
        if max_iterations:
            mode, converged = _bfgs(flat_potential, start, max_iterations)
        hessian = jax.hessian(flat_potential)(mode)
    inverse, num_clipped = _regularised_inverse(hessian, floor)
    if average:
        if key is None:
            raise ValueError("laplace_approximation(average=...) needs a PRNG key")
        mean, kept = mean_hessian(flat_potential, mode, inverse, key, average)
        # no finite Hessian among the draws: the mode's metric stays
        hessian = jnp.where(kept > 0, mean, hessian)
        inverse, num_clipped = _regularised_inverse(hessian, floor)
    return LaplaceApproximation(mode, inverse, flat_potential(mode), converged, num_clipped)


def laplace_starts(laplace: LaplaceApproximation, key, num_chains: int) -> jax.Array:
    """``[num_chains, D]`` independent draws from ``N(mode, inverse_mass_matrix)``."""
    return _gaussian_draws(laplace.mode, laplace.inverse_mass_matrix, key, num_chains)


def _gaussian_draws(mean, covariance, key, count: int) -> jax.Array:
    """``[count, D]`` independent draws from ``N(mean [D], covariance [D, D])``."""
    scale = jnp.linalg.cholesky(covariance)
    noise = jax.random.normal(key, (count, mean.shape[0]), mean.dtype)
    return mean + noise @ scale.T
