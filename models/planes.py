"""Coincident policy boundaries: two states whose boundary is the same hyperplane in V.

The greedy action of state ``x`` changes from ``b`` to ``a`` on the hyperplane
``((P_a - P_b)(x, .)) . V = 0``. On a gridworld the plane ``V_y = V_z`` belongs to
every state with moves to both ``y`` and ``z`` (the slip terms cancel in
``P_a - P_b``), so a drift through value space meets two states' planes at the same
instant, and the refractive sampler (:mod:`inference.kernels.refractive.refraction`) must meet
them as
one boundary to stay reversible. Which planes coincide is a property of the
transitions alone, so it is found once, on the host, when the MDP is built.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["PlanePartners", "plane_partners", "probe_vectors"]

#: how far two unit row differences may be apart and still be one normal: well
#: above float32 rounding of the probabilities (about 1e-7), far below the distance
#: of two different normals' generic projections
TOLERANCE = 1e-6


class PlanePartners(NamedTuple):
    """The coincident planes of an MDP, as lookup tables (``-1``: none)."""

    states: np.ndarray
    """``[S, A, A]`` int32: for the plane of ``x`` from its action ``b`` into ``a``
    (``states[x, a, b]``), the other state ``y`` whose boundary it also is."""
    actions: np.ndarray
    """``[S, A, A, A]`` int32: ``actions[x, a, b, d]`` is the action ``c`` for which
    ``y``'s plane from ``d`` into ``c`` is the same hyperplane, crossed the same way."""
    sharing: int
    """The most states whose planes are one hyperplane (1: none coincide)."""
    distinct: np.ndarray
    """``[S, A, A]`` bool: whether ``P_a(x, .)`` and ``P_b(x, .)`` differ, so that the
    two actions' regions meet at a plane (equal rows, a move into a wall and staying
    put, share one region)."""


def probe_vectors(num_states: int) -> np.ndarray:
    """``[T, S]`` the fixed, generic vectors the row differences are projected on."""
    ramp = np.arange(num_states, dtype=np.float64)
    # two different normals agree on all eight only by a coincidence of measure zero
    frequencies = (0.731, 1.913, 2.657, 3.271, 0.419, 1.377, 2.213, 2.977)
    return np.stack([np.cos(k * ramp + 0.25) for k in frequencies])


def plane_partners(projections: np.ndarray) -> PlanePartners:
    """The coincident planes of the MDP whose rows project to ``projections``, and
    which of each state's actions have different rows at all (``distinct``).

    Args:
        projections: ``[T, A, S]`` float64 ``P_a(x, .) . u_t`` for the vectors of
            :func:`probe_vectors`.

    Two planes are the same hyperplane, crossed in the same direction, where their
    normals ``(P_a - P_b)(x, .)`` are positive multiples of each other: their
    projections, scaled to unit length, agree within :data:`TOLERANCE`.
    """
    _, num_actions, num_states = projections.shape
    by_state = np.moveaxis(projections, 0, -1).swapaxes(0, 1)  # [S, A, T]
    normals = by_state[:, :, None, :] - by_state[:, None, :, :]  # [S, a, b, T]
    length = np.linalg.norm(normals, axis=-1)
    # rows that differ (equal rows, a move into a wall and staying, share a region),
    # relative to the projections' scale
    plane = length > 1e-9 * (1.0 + np.abs(by_state).max(axis=(1, 2)))[:, None, None]
    x, a, b = np.nonzero(plane)
    unit = normals[x, a, b] / length[x, a, b, None]
    i, j = _close_pairs(unit, TOLERANCE)
    other = x[i] != x[j]
    i, j = i[other], j[other]
    states = np.full((num_states, num_actions, num_actions), -1, np.int32)
    states[x[i], a[i], b[i]] = x[j]
    # of actions with equal rows (one region), the first, as the greedy policy takes
    actions = np.full((num_states,) + (num_actions,) * 3, num_actions, np.int32)
    np.minimum.at(actions, (x[i], a[i], b[i], b[j]), a[j].astype(np.int32))
    actions[actions == num_actions] = -1
    sharing = 1
    if i.size:  # 1 + the most other states whose plane is one plane's
        partners = np.unique(np.stack([i, x[j]]), axis=1)[0]
        sharing = 1 + int(np.bincount(partners).max())
    return PlanePartners(states, actions, sharing, plane)


def _close_pairs(points: np.ndarray, tolerance: float):
    """``(i, j)``: every ordered pair ``i != j`` of rows of ``points [N, T]`` within
    ``tolerance`` in every coordinate (a window of the first coordinate, sorted)."""
    order = np.argsort(points[:, 0], kind="stable")
    first = points[order, 0]
    low = np.searchsorted(first, first - tolerance, side="left")
    high = np.searchsorted(first, first + tolerance, side="right")
    size = high - low
    left = np.repeat(np.arange(len(order)), size)
    right = low[left] + np.arange(left.size) - np.repeat(np.cumsum(size) - size, size)
    i, j = order[left], order[right]
    close = (i != j) & np.all(np.abs(points[i] - points[j]) <= tolerance, axis=1)
    return i[close], j[close]
