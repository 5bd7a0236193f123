"""The demonstration ``H = {(x_1, a_1), ..., (x_n, a_n)}`` of state-action pairs."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from models.mdp import MDP

__all__ = ["Demonstration"]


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

    Attributes:
        states: ``[n]`` int32 array.
        actions: ``[n]`` int32 array.
    """

    def __init__(self, mdp: MDP, states: Sequence, actions: Sequence):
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
        self.states = jnp.asarray(states)
        self.actions = jnp.asarray(actions)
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

    def counts(self):
        """``[S, A]`` number of times each action was shown in each state."""
        return (
            jnp.zeros((self.num_states, self.num_actions), jnp.int32)
            .at[self.states, self.actions]
            .add(1)
        )

    def tree_flatten(self):
        return (self.states, self.actions), (self.num_states, self.num_actions)

    @classmethod
    def tree_unflatten(cls, aux, children):
        demo = object.__new__(cls)
        demo.states, demo.actions = children
        demo.num_states, demo.num_actions = aux
        return demo
