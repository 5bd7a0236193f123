"""N x N gridworlds and Boltzmann-rational demonstrations in them.

Cells are numbered row-major with row 0 at the top. Five actions: stay, down,
right, up, left; a move off the grid stays put. The intended target is reached
with probability ``1 - slip``; with probability ``slip`` the agent lands on the
target of an action chosen uniformly among the five (so the intended cell gets
``1 - slip + slip / 5`` in all, and colliding targets add up).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from models.demonstration import Demonstration
from models.likelihood import boltzmann_log_policy
from models.mdp import MDP

__all__ = ["ACTIONS", "gridworld", "goal_reward", "rollout", "sample_demonstration"]

ACTIONS = ("stay", "down", "right", "up", "left")
_MOVES = np.array([(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1)])


def _targets(size: int) -> np.ndarray:
    """``[A, S]`` deterministic target of each action from each cell."""
    rows, cols = np.divmod(np.arange(size * size), size)
    r = np.clip(rows[None, :] + _MOVES[:, :1], 0, size - 1)
    c = np.clip(cols[None, :] + _MOVES[:, 1:], 0, size - 1)
    return r * size + c


def gridworld(
    size: int,
    *,
    slip: float = 0.1,
    discount: float = 0.9,
    sparse: bool = False,
    absorbing_goal: int | None = None,
) -> MDP:
    """The ``size x size`` gridworld.

    Args:
        size: ``N``; the MDP has ``N^2`` states (plus one if ``absorbing_goal``).
        slip: probability of the random-action outcome.
        discount: ``gamma``.
        sparse: give the MDP as ``K = 6`` successor lists; otherwise as a dense tensor,
            which :class:`~models.mdp.MDP` itself stores as successor lists where that
            is cheaper (``storage="auto"``, from 48 states).
        absorbing_goal: optional goal cell from which every action leads to an extra
            absorbing state (index ``N^2``), as in the ValueWalk benchmark.
    """
    if size < 1:
        raise ValueError(f"size must be >= 1, got {size}")
    if not 0 <= slip <= 1:
        raise ValueError(f"slip must be in [0, 1], got {slip}")
    n = size * size
    targets = _targets(size)  # [A, n]
    num_actions = len(ACTIONS)
    # successor k < A is "the target of action k" (slip / A each); k = A is the intent
    succ = np.concatenate(
        [
            np.broadcast_to(targets[None, :, :], (num_actions, num_actions, n)).transpose(0, 2, 1),
            targets[:, :, None],
        ],
        axis=-1,
    )  # [A, n, A + 1]
    probs = np.full(succ.shape, slip / num_actions)
    probs[..., -1] = 1.0 - slip
    labels = [f"({r},{c})" for r, c in zip(*np.divmod(np.arange(n), size))]
    if absorbing_goal is not None:
        if not 0 <= absorbing_goal < n:
            raise ValueError(f"absorbing_goal {absorbing_goal} is not a cell in [0, {n})")
        succ = np.concatenate([succ, np.full((num_actions, 1, succ.shape[-1]), n)], axis=1)
        probs = np.concatenate([probs, probs[:, :1, :]], axis=1)
        succ[:, absorbing_goal, :] = n
        labels.append("absorbing")
    if sparse:
        return MDP(
            successors=succ,
            successor_probs=probs,
            discount=discount,
            state_labels=labels,
            action_labels=ACTIONS,
        )
    s = succ.shape[1]
    dense = np.zeros((num_actions, s, s))
    a_idx = np.arange(num_actions)[:, None, None]
    x_idx = np.arange(s)[None, :, None]
    np.add.at(dense, (a_idx, x_idx, succ), probs)
    return MDP(dense, discount, state_labels=labels, action_labels=ACTIONS)


def goal_reward(num_states: int, goal: int, value: float = 1.0) -> np.ndarray:
    """``[S]`` reward that is ``value`` at ``goal`` and zero elsewhere."""
    reward = np.zeros(num_states)
    reward[goal] = value
    return reward


def rollout(key, mdp: MDP, q_values, eta: float, start: int, num_steps: int):
    """Simulate a Boltzmann-rational agent ``a ~ softmax(eta Q(x, .))``.

    Args:
        key: PRNG key.
        mdp: the world the agent acts in.
        q_values: ``[S, A]``.
        eta: the agent's rationality (the confidence ``eta`` of the BIRL likelihood).
        start: first state.
        num_steps: number of state-action pairs.

    Returns:
        ``(states [num_steps], actions [num_steps])`` int32 arrays.
    """
    log_policy = boltzmann_log_policy(jnp.asarray(q_values), eta)

    def successor(key, action, state):
        # sample among the stored successors: never builds the dense [A, S, S] tensor
        probs = mdp.probs[action, state]
        k = jax.random.categorical(key, jnp.log(probs))
        return mdp.indices[action, state, k] if mdp.is_sparse else k

    def step(state, key):
        key_a, key_y = jax.random.split(key)
        action = jax.random.categorical(key_a, log_policy[state])
        nxt = successor(key_y, action, state)
        return nxt.astype(jnp.int32), (state, action.astype(jnp.int32))

    _, (states, actions) = lax.scan(step, jnp.int32(start), jax.random.split(key, num_steps))
    return states, actions


def sample_demonstration(
    key,
    mdp: MDP,
    q_values,
    eta: float,
    start: int,
    num_pairs: int,
    episode_length: int | None = None,
    terminal: int | None = None,
) -> Demonstration:
    """Episodes from ``start`` under ``softmax(eta Q(x, .))``, concatenated to ``num_pairs``.

    An episode ends after ``episode_length`` pairs or on reaching ``terminal``
    (which is not recorded); the next episode starts again at ``start``.
    """
    if episode_length is None and terminal is None:
        states, actions = rollout(key, mdp, q_values, eta, start, num_pairs)
        return Demonstration(mdp, np.asarray(states), np.asarray(actions))
    length = episode_length or num_pairs
    out_s, out_a = [], []
    while len(out_s) < num_pairs:
        key, sub = jax.random.split(key)
        states, actions = (np.asarray(v) for v in rollout(sub, mdp, q_values, eta, start, length))
        if terminal is not None and np.any(states == terminal):
            cut = int(np.argmax(states == terminal))
            states, actions = states[:cut], actions[:cut]
        out_s.extend(states.tolist())
        out_a.extend(actions.tolist())
    return Demonstration(mdp, out_s[:num_pairs], out_a[:num_pairs])
