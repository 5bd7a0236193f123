"""Metrics: the NUTS mass matrix (the MH proposal covariance), and where chains start.

* :class:`Diagonal` and :class:`Dense` are adapted over the warm-up (NumPyro's
  windowed adaptation); chains start at NumPyro's uniform initialisation, or at the
  ``init_theta`` given to :func:`inference.fit`. ``Dense(shrinkage=True)``
  (RefractiveNUTS): over the same windows, each window's covariance shrunk toward its
  diagonal (:func:`inference.tuning.shrinkage.shrunk_to_diagonal`) instead of toward
  ``1e-3 I`` as NumPyro regularises it.
* :class:`Laplace` fixes the metric at the inverse Hessian of the potential at its
  mode (:mod:`inference.tuning.laplace`; with ``average``, of the mean Hessian at draws
  around it) and starts chains at independent draws from that
  Gaussian; the warm-up adapts only the step size. NUTS and RefractiveNUTS.
  ``Laplace(adapt=True)`` (RefractiveNUTS): the warm-up's middle draws then replace
  it by their covariance shrunk toward it (:mod:`inference.tuning.shrinkage`).

A metric is a frozen dataclass (part of a compiled program's identity).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from inference.tuning.laplace import check_polish, laplace_approximation, laplace_starts

__all__ = ["Metric", "Diagonal", "Dense", "Laplace", "shrinks"]


class Metric:
    """Interface: ``options`` for the kernel and, for :class:`Laplace`, the starts."""

    #: whether :meth:`prepare` chooses the chains' starting points
    sets_starts: bool = False

    def options(self) -> dict:
        """Kernel keyword options (``dense_mass``...)."""
        return {}


@dataclass(frozen=True)
class Diagonal(Metric):
    """A diagonal metric adapted over the warm-up."""

    def options(self) -> dict:
        return {"dense_mass": False}


@dataclass(frozen=True)
class Dense(Metric):
    """A dense metric adapted over the warm-up.

    Args:
        shrinkage: (RefractiveNUTS only) at the end of each of NumPyro's slow warm-up
            windows, the covariance of the window's draws shrunk toward its diagonal
            by the Ledoit-Wolf intensity, where NumPyro shrinks it toward ``1e-3 I``
            with a fixed weight. A few hundred draws then estimate a 144-dimensional
            metric: the metric of ``fit``'s default route under a box prior.
    """

    shrinkage: bool = False

    def options(self) -> dict:
        if self.shrinkage:
            return {"dense_mass": True, "diagonal_shrinkage": True}
        return {"dense_mass": True}


@dataclass(frozen=True)
class Laplace(Metric):
    """The inverse Hessian at the mode, fixed; chains start from the Laplace Gaussian.

    For :class:`~inference.kernels.RefractiveNUTS` the mode searched is that of the
    posterior without the determinant (:func:`inference.runtime.sampling.sample_chains`): the
    Hessian is the same, and the determinant's jumps would stop the search.

    Args:
        adam_steps: Adam steps toward the mode before the polish.
        max_iterations: iteration cap of the polish after Adam (``None``: the polish's
            own, :data:`inference.tuning.laplace.DEFAULT_ITERATIONS`).
        polish: the search that polishes Adam's point into the mode: ``"newton"``
            (Newton's method with backtracking, whose last Hessian is the metric's) or
            ``"bfgs"`` (the lower end point of ``jax.scipy``'s and ``optimistix``'s
            BFGS). :mod:`inference.tuning.laplace` compares them.
        average: where positive, the metric inverts the mean Hessian of the potential
            at this many draws of the mode's Laplace Gaussian instead of the mode's
            Hessian (:func:`~inference.tuning.laplace.mean_hessian`): in value space the
            curvature changes with the greedy policy, and the mode's region is one of
            many the posterior spans.
        adapt: (RefractiveNUTS only) once, at the end of the warm-up's
            :func:`~inference.tuning.shrinkage.shrinkage_window`, replace the Laplace metric
            by the covariance of the window's draws shrunk toward it (Ledoit-Wolf),
            then adapt the step size afresh. For posteriors the Laplace Gaussian
            describes badly, such as the stated value-space posterior, whose
            determinant jumps at the policy boundaries.
    """

    adam_steps: int = 500
    max_iterations: int | None = None
    polish: str = "newton"
    adapt: bool = False
    average: int = 0
    sets_starts = True

    def __post_init__(self):
        check_polish(self.polish)
        if isinstance(self.average, bool) or not isinstance(self.average, int) or self.average < 0:
            raise ValueError(
                f"Laplace(average=...) is a number of draws (an int >= 0), got {self.average!r}"
            )

    def prepare(self, potential_fn, z_start: dict, key, num_chains: int):
        """``(kernel options, [num_chains] starts)`` from the mode near ``z_start``.

        Args:
            potential_fn: ``U(z)`` over the unconstrained sites.
            z_start: ``{site: array}`` where the search for the mode starts.
            key: PRNG key for the starts.
            num_chains: how many starts.
        """
        laplace = laplace_approximation(
            potential_fn,
            z_start,
            adam_steps=self.adam_steps,
            max_iterations=self.max_iterations,
            polish=self.polish,
            average=self.average,
            key=jax.random.fold_in(key, 1),  # the starts keep ``key``
        )
        unravel = ravel_pytree(z_start)[1]
        starts = jax.vmap(unravel)(laplace_starts(laplace, key, num_chains))
        options = {
            "dense_mass": True,
            # over the flattened sites, in the order ravel_pytree flattens them
            "inverse_mass_matrix": laplace.inverse_mass_matrix,
            "adapt_mass_matrix": False,
        }
        if self.adapt:
            options["shrinkage_adaptation"] = True
        return options, starts, laplace


def shrinks(metric: Metric) -> bool:
    """Whether ``metric`` is adapted by RefractiveNUTS's shrinkage (no other kernel's)."""
    return (isinstance(metric, Laplace) and metric.adapt) or (
        isinstance(metric, Dense) and metric.shrinkage
    )


def zeros_like_sites(z: dict) -> dict:
    """The search start of :class:`Laplace`: ``z = 0`` (a box's centre, ``V = 0``)."""
    return jax.tree.map(jnp.zeros_like, z)
