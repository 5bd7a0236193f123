"""Priors over reward parameters, and how a user's prior is fitted to their shape.

Any NumPyro distribution whose shape broadcasts to the parameters is accepted;
a scalar distribution means i.i.d. components.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from numpyro.distributions import constraints
from numpyro.distributions.transforms import (
    AffineTransform,
    ComposeTransform,
    StickBreakingTransform,
    biject_to,
)

from models.checks import device_array

__all__ = ["box_bounds", "uniform_box", "normal", "laplace", "goal_prior", "prior_for_shape"]


def box_bounds(support):
    """``(low, high)`` of an interval support (possibly ``independent``), else ``None``.

    The bounds are returned as stored (not converted), so that callers running
    NumPy on concrete bounds keep them concrete inside a JAX trace.
    """
    base = getattr(support, "base_constraint", support)
    low = getattr(base, "lower_bound", None)
    high = getattr(base, "upper_bound", None)
    if low is None or high is None:
        return None
    return low, high


def _as_float(x):
    """A numeric leaf as an array of JAX's default float dtype; anything else as it is.

    Why: Python ints (``uniform_box(-2, 2)``) become int32 leaves, so a jitted function
    of the prior is traced again when the same prior later arrives with float leaves.
    """
    if isinstance(x, (bool, np.bool_)):
        return x
    if isinstance(x, (int, float, np.number)):
        return device_array(x, jnp.result_type(float))
    if isinstance(x, (np.ndarray, jax.Array)) and jnp.issubdtype(x.dtype, np.number):
        dtype = jnp.result_type(float)
        if isinstance(x, jax.core.Tracer):
            return x if x.dtype == dtype else jnp.asarray(x, dtype)
        # a concrete value converts on the host: no program to compile (device_array)
        return x if isinstance(x, jax.Array) and x.dtype == dtype else device_array(x, dtype)
    return x


def _with_float_leaves(prior: dist.Distribution) -> dist.Distribution:
    """``prior`` rebuilt with every numeric leaf a default-float array (itself if already)."""
    leaves, treedef = jax.tree.flatten(prior)
    converted = [_as_float(leaf) for leaf in leaves]
    if all(new is old for new, old in zip(converted, leaves)):
        return prior
    return jax.tree.unflatten(treedef, converted)


def uniform_box(low: float = -1.0, high: float = 1.0) -> dist.Distribution:
    """Each component uniform on ``[low, high]``: the paper's prior."""
    if not low < high:
        raise ValueError(f"uniform_box needs low < high, got low={low}, high={high}")
    return dist.Uniform(low, high)


def normal(loc: float = 0.0, scale: float = 1.0) -> dist.Distribution:
    """Each component ``Normal(loc, scale)``."""
    if not scale > 0:
        raise ValueError(f"normal prior needs scale > 0, got {scale}")
    return dist.Normal(loc, scale)


def laplace(loc: float = 0.0, scale: float = 1.0) -> dist.Distribution:
    """Each component ``Laplace(loc, scale)``: sparse rewards."""
    if not scale > 0:
        raise ValueError(f"laplace prior needs scale > 0, got {scale}")
    return dist.Laplace(loc, scale)


class _ScaledSimplex(constraints.Constraint):
    """``{scale * w : w in simplex}``: non-negative vectors summing to ``scale``."""

    event_dim = 1

    def __init__(self, scale):
        self.scale = scale

    def __call__(self, x):
        x = jnp.asarray(x)
        return jnp.all(x >= 0, axis=-1) & (
            jnp.abs(jnp.sum(x, axis=-1) - self.scale) < 1e-6 * jnp.maximum(1.0, self.scale)
        )

    def feasible_like(self, prototype):
        return jnp.full_like(prototype, self.scale / prototype.shape[-1])

    def tree_flatten(self):
        return (self.scale,), (("scale",), {})


@biject_to.register(_ScaledSimplex)
def _scaled_simplex_bijection(constraint):
    # _ScaleSimplex, not a plain AffineTransform: the latter would add S log(scale)
    # to the sampler's Jacobian, one log(scale) more than the map of S - 1 free coordinates
    return ComposeTransform([StickBreakingTransform(), _ScaleSimplex(constraint.scale)])


class _ScaleSimplex(AffineTransform):
    """``w -> scale * w`` on the simplex (NumPyro's affine map has no simplex codomain).

    A point of the ``(S - 1)``-dimensional simplex is given by its first ``S - 1``
    coordinates (the last is one minus their sum), and on those the map is
    ``scale * I``: its log-Jacobian is ``(S - 1) log(scale)``, one number per vector.
    NumPyro's ``AffineTransform`` returns ``log(scale)`` per coordinate, which a
    ``TransformedDistribution`` does not sum over an event it did not declare, so
    ``log_prob`` came out ``[S]``-shaped (the Dirichlet density counted ``S`` times).
    """

    def __init__(self, scale):
        scale = jnp.asarray(scale, jnp.result_type(float))
        super().__init__(jnp.zeros((), scale.dtype), scale, domain=constraints.simplex)

    @property
    def codomain(self):
        return _ScaledSimplex(self.scale)

    def log_abs_det_jacobian(self, x, y, intermediates=None):
        num_free = jnp.shape(x)[-1] - 1
        return jnp.broadcast_to(num_free * jnp.log(jnp.abs(self.scale)), jnp.shape(x)[:-1])


def goal_prior(num_states: int, scale: float = 1.0, concentration: float = 0.1):
    """The reward concentrated on one unknown goal state.

    ``r = scale * w`` with ``w ~ Dirichlet(concentration * 1)``: for small
    ``concentration`` nearly all mass of ``w`` sits on a single state, which one being
    uniformly uncertain. Being continuous, it works with NUTS and MH, but the
    smaller ``concentration``, the more the posterior splits into separate corners of
    the simplex, between which gradient-based chains rarely move: check R-hat, and
    prefer ``concentration`` near 1 with NUTS (or several chains, or MH).

    Its density, with respect to the first ``S - 1`` coordinates of ``r`` (the last is
    ``scale`` minus their sum), is ``log Dirichlet(r / scale) - (S - 1) log(scale)``.
    """
    if num_states < 2:
        raise ValueError(f"goal_prior needs num_states >= 2, got {num_states}")
    if not concentration > 0 or not scale > 0:
        raise ValueError(
            f"goal_prior needs concentration > 0 and scale > 0, got {concentration}, {scale}"
        )
    dtype = jnp.result_type(float)
    base = dist.Dirichlet(jnp.full(num_states, concentration, dtype))
    return dist.TransformedDistribution(base, _ScaleSimplex(jnp.asarray(scale, dtype)))


def prior_for_shape(prior: dist.Distribution, shape: tuple[int, ...]) -> dist.Distribution:
    """Make ``prior`` a distribution with event shape ``shape`` (i.i.d. where scalar).

    Its numeric parameters come back as arrays of JAX's default float dtype, so that
    jitted code sees the same types whether the user wrote ``-2`` or ``-2.0``.

    Raises:
        ValueError: when ``prior``'s shape does not broadcast to ``shape``.
    """
    if not isinstance(prior, dist.Distribution):
        raise ValueError(f"prior must be a numpyro Distribution, got {type(prior).__name__}")
    full = tuple(prior.batch_shape) + tuple(prior.event_shape)
    prior = _with_float_leaves(prior)
    if full == tuple(shape):
        return prior.to_event(len(prior.batch_shape)) if prior.batch_shape else prior
    if prior.event_shape:
        raise ValueError(
            f"prior has event shape {prior.event_shape} and batch shape {prior.batch_shape}; "
            f"the reward parameters have shape {shape}"
        )
    try:
        expanded = prior.expand(tuple(shape))
    except ValueError as err:
        raise ValueError(
            f"prior batch shape {prior.batch_shape} does not broadcast to the reward "
            f"parameter shape {shape}"
        ) from err
    return expanded.to_event(len(shape))
