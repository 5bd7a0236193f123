"""The demonstration ``H = {(x_1, a_1), ..., (x_n, a_n)}`` of state-action pairs.

A demonstration is a pytree of three ``[n]`` arrays (states, actions, per-pair
weights), so it is an *argument* of compiled programs, never a constant baked into
them: a second fit on other pairs of the same length reuses the program, and many
demonstrations at once are a ``vmap``. Lengths are padded to a few bucket sizes
(:func:`bucket_length`) with pairs of weight zero, so demonstrations of different
lengths share programs too.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from models.checks import device_array
from models.mdp import MDP

__all__ = ["Demonstration", "bucket_length", "MIN_BUCKET"]

#: the smallest padded length; above it lengths are padded to the next power of two
MIN_BUCKET = 8


def bucket_length(num_pairs: int) -> int:
    """The padded length of ``num_pairs`` pairs: ``max(8, next power of two)``.

    At most twice the pairs are evaluated, and a loop over lengths 1..1000 compiles
    eight programs rather than a thousand.
    """
    return max(MIN_BUCKET, 1 << max(0, int(num_pairs) - 1).bit_length())


def _as_indices(items, lookup, what: str) -> np.ndarray:
    if isinstance(items, (str, bytes)) or np.ndim(items) == 0:
        raise ValueError(f"{what}s must be a sequence of indices or labels, got {items!r}")
    if isinstance(items, np.ndarray) and np.issubdtype(items.dtype, np.floating):
        raise ValueError(f"{what}s must be integer indices or labels, got dtype {items.dtype}")
    return np.asarray([lookup(item) for item in list(items)], dtype=np.int32)


@jax.tree_util.register_pytree_node_class
class Demonstration:
    """Observed state-action pairs, validated against the MDP they were seen in.

    Args:
        mdp: the world in which the pairs are interpreted (gives range and labels).
        states: ``n`` state indices or state labels.
        actions: ``n`` action indices or action labels.
        weights: optional ``n`` non-negative weights of the pairs in the likelihood,
            ``sum_i w_i log L_r(x_i, a_i)`` (default all one; zero drops a pair).

    Attributes:
        states: ``[n]`` int32 array.
        actions: ``[n]`` int32 array.
        weights: ``[n]`` float array.
    """

    def __init__(self, mdp: MDP, states: Sequence, actions: Sequence, weights=None):
        if not isinstance(mdp, MDP):
            raise ValueError(f"Demonstration needs an MDP, got {type(mdp).__name__}")
        states = _as_indices(states, mdp.state_index, "state")
        actions = _as_indices(actions, mdp.action_index, "action")
        if states.shape != actions.shape:
            raise ValueError(
                f"states and actions must pair up: got {states.size} states and "
                f"{actions.size} actions"
            )
        if states.size == 0:
            raise ValueError("the demonstration is empty: give at least one (state, action) pair")
        if weights is None:
            weights = np.ones(states.shape)
        weights = np.asarray(weights, dtype=float)
        if weights.shape != states.shape:
            raise ValueError(
                f"weights must have one entry per pair ({states.size}), got {weights.shape}"
            )
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError("weights must be finite and non-negative")
        self.states = device_array(states)
        self.actions = device_array(actions)
        self.weights = device_array(weights, jnp.result_type(float))
        self.num_states = mdp.num_states
        self.num_actions = mdp.num_actions

    @classmethod
    def from_pairs(cls, mdp: MDP, pairs: Sequence[tuple]) -> Demonstration:
        """Build from ``[(state, action), ...]``."""
        pairs = list(pairs)
        if not pairs:
            raise ValueError("the demonstration is empty: give at least one (state, action) pair")
        states, actions = zip(*pairs)
        return cls(mdp, states, actions)

    def __len__(self) -> int:
        return int(self.states.shape[-1])

    def __repr__(self) -> str:
        return f"Demonstration(pairs={len(self)})"

    def padded(self, length: int) -> Demonstration:
        """The same pairs followed by ``length - n`` pairs ``(0, 0)`` of weight zero.

        Pads the last axis, so a batch of demonstrations (``[B, n]`` arrays) pads too.
        """
        extra = int(length) - len(self)
        if extra < 0:
            raise ValueError(f"cannot pad {len(self)} pairs to {length}")
        if extra == 0:
            return self

        def pad(x):
            if isinstance(x, jax.core.Tracer):
                return jnp.concatenate([x, jnp.zeros(x.shape[:-1] + (extra,), x.dtype)], axis=-1)
            # on the host: jnp's zeros and concatenate are programs compiled on first use
            x = np.asarray(x)
            return device_array(np.concatenate([x, np.zeros(x.shape[:-1] + (extra,), x.dtype)], -1))

        return jax.tree.map(pad, self)

    def with_actions(self, actions) -> Demonstration:
        """The same states and weights with other ``[n]`` actions (not checked: for
        actions computed inside a jitted function, e.g. misrecognised ones)."""
        return jax.tree_util.tree_unflatten(
            jax.tree.structure(self), (self.states, jnp.asarray(actions, jnp.int32), self.weights)
        )

    @classmethod
    def stack(cls, demonstrations) -> Demonstration:
        """A batch: ``[B, n]`` arrays from ``B`` demonstrations of one world and length."""
        demonstrations = list(demonstrations)
        if not demonstrations:
            raise ValueError("stack needs at least one demonstration")
        worlds = {(d.num_states, d.num_actions) for d in demonstrations}
        if len(worlds) != 1:
            raise ValueError(f"the demonstrations come from different worlds: {sorted(worlds)}")
        lengths = {len(d) for d in demonstrations}
        if len(lengths) != 1:
            raise ValueError(f"stack needs equally long demonstrations, got {sorted(lengths)}")
        return jax.tree.map(lambda *x: jnp.stack(x), *demonstrations)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """``()`` for one demonstration, ``(B,)`` for a stacked batch."""
        return tuple(self.states.shape[:-1])

    def counts(self):
        """``[S, A]`` number of times each action was shown in each state (weight > 0)."""
        return (
            jnp.zeros((self.num_states, self.num_actions), jnp.int32)
            .at[self.states, self.actions]
            .add((self.weights > 0).astype(jnp.int32))
        )

    def tree_flatten(self):
        return (self.states, self.actions, self.weights), (self.num_states, self.num_actions)

    @classmethod
    def tree_unflatten(cls, aux, children):
        demo = object.__new__(cls)
        demo.states, demo.actions, demo.weights = children
        demo.num_states, demo.num_actions = aux
        return demo
