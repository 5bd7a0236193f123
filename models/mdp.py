"""Finite Markov decision processes: the world model of Eq. 2.

An :class:`MDP` holds the action-dependent transition probabilities
``P[X_{t+1} = y | X_t = x, A_t = a] = P_a(x, y)`` and the discount ``gamma``.
Two storage forms are supported:

* dense: ``transitions[a, x, y] = P_a(x, y)``, an array of shape ``[A, S, S]``;
* sparse successors: for each ``(a, x)`` the ``K`` successor indices
  ``successors[a, x, k]`` and their probabilities ``successor_probs[a, x, k]``,
  arrays of shape ``[A, S, K]``. A Bellman sweep then costs ``O(A S K)``
  instead of ``O(A S^2)``, which is what makes 100x100 gridworlds cheap.

The class is a JAX pytree (``jit``/``vmap`` see the arrays as leaves), and is
validated when built from concrete arrays; pytree reconstruction inside JAX
transformations skips validation because the leaves may be tracers.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["MDP", "ROW_SUM_TOLERANCE", "shared_successors"]

ROW_SUM_TOLERANCE = 1e-5


def _check_labels(labels, count: int, what: str) -> tuple[str, ...] | None:
    if labels is None:
        return None
    labels = tuple(str(label) for label in labels)
    if len(labels) != count:
        raise ValueError(f"{what}_labels has {len(labels)} entries but the MDP has {count} {what}s")
    seen = set()
    for label in labels:
        if label in seen:
            raise ValueError(f"{what}_labels must be unique; {label!r} appears more than once")
        seen.add(label)
    return labels


def _check_discount(discount) -> float:
    discount_value = np.asarray(discount, dtype=float)
    if discount_value.shape != ():
        raise ValueError(f"discount must be a scalar, got shape {discount_value.shape}")
    discount_value = float(discount_value)
    if not np.isfinite(discount_value) or not 0.0 <= discount_value < 1.0:
        raise ValueError(f"discount must satisfy 0 <= gamma < 1, got {discount_value}")
    return discount_value


def _check_probabilities(probs: np.ndarray, name: str, tolerance: float) -> None:
    """Rows ``probs[a, x, :]`` must be finite, non-negative and sum to one."""
    if not np.all(np.isfinite(probs)):
        a, x, k = np.argwhere(~np.isfinite(probs))[0]
        raise ValueError(f"{name}[{a}, {x}, {k}] is not finite ({probs[a, x, k]})")
    if np.any(probs < 0):
        a, x, k = np.argwhere(probs < 0)[0]
        raise ValueError(f"{name}[{a}, {x}, {k}] is negative ({probs[a, x, k]})")
    row_sums = probs.sum(axis=-1)
    bad = np.abs(row_sums - 1.0) > tolerance
    if np.any(bad):
        a, x = np.argwhere(bad)[0]
        raise ValueError(
            f"{name} is not stochastic: the row for action {a}, state {x} sums to "
            f"{row_sums[a, x]:.6g}, not 1"
        )


@jax.tree_util.register_pytree_node_class
class MDP:
    """A finite MDP ``(X, A, P, gamma)``; the reward is supplied separately.

    Args:
        transitions: dense ``[A, S, S]`` array with ``transitions[a, x, y] = P_a(x, y)``,
            or ``None`` when the sparse form is given.
        discount: ``gamma`` in ``[0, 1)``.
        successors: optional integer array ``[A, S, K]`` of successor states (sparse form).
        successor_probs: optional array ``[A, S, K]`` of their probabilities (sparse form).
        state_labels: optional ``S`` unique names of the states.
        action_labels: optional ``A`` unique names of the actions.
        tolerance: how far a row sum may be from one.
    """

    def __init__(
        self,
        transitions=None,
        discount: float = 0.9,
        *,
        successors=None,
        successor_probs=None,
        state_labels: Sequence[str] | None = None,
        action_labels: Sequence[str] | None = None,
        tolerance: float = ROW_SUM_TOLERANCE,
    ):
        dense = transitions is not None
        sparse = successors is not None or successor_probs is not None
        if dense == sparse:
            raise ValueError(
                "give either a dense transitions array [A, S, S] or both successors and "
                "successor_probs [A, S, K], not both and not neither"
            )
        if dense:
            probs = np.asarray(transitions, dtype=float)
            if probs.ndim != 3:
                raise ValueError(f"transitions must have rank 3 [A, S, S], got shape {probs.shape}")
            if probs.shape[1] != probs.shape[2]:
                raise ValueError(
                    f"transitions must be [A, S, S] with equal last two axes, got {probs.shape}"
                )
            if probs.shape[0] == 0 or probs.shape[1] == 0:
                raise ValueError(
                    f"transitions must have at least one action and state, got {probs.shape}"
                )
            _check_probabilities(probs, "transitions", tolerance)
            indices = shared = None
        else:
            if successors is None or successor_probs is None:
                raise ValueError("the sparse form needs both successors and successor_probs")
            indices = np.asarray(successors)
            probs = np.asarray(successor_probs, dtype=float)
            if indices.ndim != 3 or probs.shape != indices.shape:
                raise ValueError(
                    "successors and successor_probs must both be [A, S, K]; got "
                    f"{indices.shape} and {probs.shape}"
                )
            if not np.issubdtype(indices.dtype, np.integer):
                raise ValueError(
                    f"successors must hold integer state indices, got dtype {indices.dtype}"
                )
            num_states = indices.shape[1]
            if indices.size and (indices.min() < 0 or indices.max() >= num_states):
                a, x, k = np.argwhere((indices < 0) | (indices >= num_states))[0]
                raise ValueError(
                    f"successors[{a}, {x}, {k}] = {indices[a, x, k]} is not a state in "
                    f"[0, {num_states})"
                )
            _check_probabilities(probs, "successor_probs", tolerance)
            shared = shared_successors(indices, probs)
            if shared is not None:
                indices, probs = shared
            indices = jnp.asarray(indices, dtype=jnp.int32)
        self.probs = jnp.asarray(probs)
        self.indices = indices
        # every action's row of state x lists the same successors: gather them once
        self.shared_successors = shared is not None
        self.discount = jnp.asarray(_check_discount(discount), dtype=self.probs.dtype)
        self.state_labels = _check_labels(state_labels, self.num_states, "state")
        self.action_labels = _check_labels(action_labels, self.num_actions, "action")

    # -- pytree protocol ---------------------------------------------------------------
    def tree_flatten(self):
        aux = (self.state_labels, self.action_labels, self.shared_successors)
        return (self.probs, self.indices, self.discount), aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        mdp = object.__new__(cls)
        mdp.probs, mdp.indices, mdp.discount = children
        mdp.state_labels, mdp.action_labels, mdp.shared_successors = aux
        return mdp

    # -- shape -------------------------------------------------------------------------
    @property
    def is_sparse(self) -> bool:
        return self.indices is not None

    @property
    def num_actions(self) -> int:
        return self.probs.shape[-3]

    @property
    def num_states(self) -> int:
        return self.probs.shape[-2]

    @property
    def num_successors(self) -> int:
        """``K`` for the sparse form, ``S`` for the dense form."""
        return self.probs.shape[-1]

    def __repr__(self) -> str:
        form = f"sparse K={self.num_successors}" if self.is_sparse else "dense"
        return (
            f"MDP(states={self.num_states}, actions={self.num_actions}, {form}, "
            f"discount={float(self.discount):g})"
        )

    # -- maths -------------------------------------------------------------------------
    def expected_next(self, values):
        """``sum_y P_a(x, y) values[y]`` for every state and action.

        Args:
            values: ``[S]`` (or ``[S, ...]`` trailing batch axes are not supported).

        Returns:
            ``[S, A]`` array, indexed ``[x, a]``.
        """
        if self.shared_successors:
            return jnp.einsum("axk,xk->xa", self.probs, values[self.indices[0]])
        if self.is_sparse:
            return jnp.einsum("axk,axk->xa", self.probs, values[self.indices])
        return jnp.einsum("axy,y->xa", self.probs, values)

    def policy_transitions(self, policy):
        """State-to-state matrix ``P_pi(x, y) = sum_a pi(a | x) P_a(x, y)``.

        Args:
            policy: ``[S, A]`` action probabilities per state.

        Returns:
            dense ``[S, S]`` matrix (built by scatter for the sparse form).
        """
        if self.is_sparse:
            weights = jnp.einsum("xa,axk->axk", policy, self.probs)
            rows = jnp.broadcast_to(jnp.arange(self.num_states)[None, :, None], self.indices.shape)
            out = jnp.zeros((self.num_states, self.num_states), self.probs.dtype)
            return out.at[rows, self.indices].add(weights)
        return jnp.einsum("xa,axy->xy", policy, self.probs)

    def stay_probabilities(self, state: int) -> np.ndarray:
        """``[A]`` probabilities ``P_a(state, state)``, without forming the dense tensor.

        NumPy, for validation: it also works while a ``jit`` traces code that holds
        this (concrete) MDP.
        """
        probs = np.asarray(self.probs)[:, state, :]
        if not self.is_sparse:
            return probs[:, state]
        here = np.asarray(self.indices)[:, state, :] == state
        return np.sum(np.where(here, probs, 0.0), axis=-1)

    def dense_transitions(self):
        """The ``[A, S, S]`` dense tensor, whatever the storage form."""
        if not self.is_sparse:
            return self.probs
        num_actions, num_states, _ = self.probs.shape
        a = jnp.arange(num_actions)[:, None, None]
        x = jnp.arange(num_states)[None, :, None]
        out = jnp.zeros((num_actions, num_states, num_states), self.probs.dtype)
        return out.at[a, x, self.indices].add(self.probs)

    # -- labels ------------------------------------------------------------------------
    def state_index(self, state) -> int:
        return _lookup(state, self.state_labels, self.num_states, "state")

    def action_index(self, action) -> int:
        return _lookup(action, self.action_labels, self.num_actions, "action")


MAX_SHARED_WIDTH = 2
"""The shared form is used while its width is at most this many times ``K``."""


def shared_successors(successors: np.ndarray, probs: np.ndarray):
    """The sparse form re-indexed so that all actions of a state list the same successors.

    Args:
        successors: integer ``[A, S, K]`` successor states.
        probs: ``[A, S, K]`` their probabilities.

    Returns:
        ``(successors [A, S, K'], probs [A, S, K'])`` where ``successors[a, x]`` is,
        for every ``a``, the sorted union of the states that any action leads to from
        ``x`` (padded with ``x`` at probability 0), and ``probs`` the same distributions
        on it; or ``None`` when ``K'`` exceeds :data:`MAX_SHARED_WIDTH` ``* K``.

    Why: a backup then gathers ``V`` at ``S K'`` places instead of ``A S K`` (in a
    gridworld every action reaches the same neighbours), and the gather and its
    gradient, a scatter-add, dominate the cost of a sweep on CPU.
    """
    num_actions, num_states, width = successors.shape
    rows = np.swapaxes(successors, 0, 1).reshape(num_states, -1).astype(np.int64)
    positive = np.swapaxes(probs, 0, 1).reshape(num_states, -1) > 0
    keys = np.sort(np.where(positive, rows, num_states), axis=1)  # zero-probability last
    first = np.ones_like(keys, dtype=bool)
    first[:, 1:] = keys[:, 1:] != keys[:, :-1]
    first &= keys < num_states
    counts = first.sum(axis=1)
    shared_width = int(counts.max())
    if shared_width > MAX_SHARED_WIDTH * width:
        return None
    row, col = np.nonzero(first)
    union = np.repeat(np.arange(num_states)[:, None], shared_width, axis=1)
    union[row, (np.cumsum(first, axis=1) - 1)[row, col]] = keys[row, col]
    # where each positive (a, x, k) entry sits in its state's union row
    sorted_keys = row * num_states + keys[row, col]  # ascending: by state, then successor
    row_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    a, x, k = np.nonzero(probs > 0)
    slot = np.searchsorted(sorted_keys, x * num_states + successors[a, x, k]) - row_start[x]
    shared_probs = np.zeros((num_actions, num_states, shared_width), dtype=probs.dtype)
    np.add.at(shared_probs, (a, x, slot), probs[a, x, k])
    return np.broadcast_to(union, (num_actions,) + union.shape).copy(), shared_probs


def _lookup(item, labels, count: int, what: str) -> int:
    if isinstance(item, str):
        if labels is None:
            raise ValueError(f"{what} {item!r} given by name but the MDP has no {what}_labels")
        try:
            return labels.index(item)
        except ValueError:
            raise ValueError(f"unknown {what} label {item!r}; known: {list(labels)}") from None
    if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, np.integer)):
        raise ValueError(f"{what} must be an integer index or a label, got {item!r}")
    if not 0 <= int(item) < count:
        raise ValueError(f"{what} index {int(item)} is out of range [0, {count})")
    return int(item)
