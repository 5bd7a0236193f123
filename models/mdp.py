"""Finite Markov decision processes: the world model of Eq. 2.

An :class:`MDP` holds the action-dependent transition probabilities
``P[X_{t+1} = y | X_t = x, A_t = a] = P_a(x, y)`` and the discount ``gamma``.
Two storage forms are supported:

* dense: ``transitions[a, x, y] = P_a(x, y)``, an array of shape ``[A, S, S]``;
* sparse successors: for each ``(a, x)`` the ``K`` successor indices
  ``successors[a, x, k]`` and their probabilities ``successor_probs[a, x, k]``,
  arrays of shape ``[A, S, K]``. A Bellman sweep then costs ``O(A S K)``
  instead of ``O(A S^2)``, which is what makes 100x100 gridworlds cheap.

A dense array that is mostly zeros is stored as successor lists automatically
(``storage="auto"``, see :func:`prefers_sparse`); ``storage="dense"`` or
``"sparse"`` forces either form. ``probs`` is the stored array, ``[A, S, S]`` or
``[A, S, K]`` (so a gradient with respect to the MDP comes in the stored layout,
with no entries for the zeros that the sparse form drops); :meth:`MDP.dense_transitions`
gives ``[A, S, S]`` whatever the storage.

Why the threshold. Jitted, float32, on 2 shared CPU cores (XLA CPU, jax 0.12), per
Bellman sweep (soft backup, averaged over 100 sweeps in a ``fori_loop``), per VJP of
a sweep, and for ``value_iteration`` plus its reward gradient (implicit adjoint),
in microseconds, dense / sparse. ``K`` is the stored width; grids are gridworlds
(A = 5, the shared form: every action of a state lists the same successors, so a
sweep gathers ``S K`` values), random ones have ``K`` random successors per
``(a, x)`` (A = 5, per-action lists: ``A S K`` gathered values)::

    MDP            S     K   sweep d/s     vjp d/s      VI+grad d/s
    grid 3x3       9     5   0.9 / 0.6    0.3 / 0.5     120 / 170
    grid 4x4      17     5   1.7 / 0.8    0.6 / 0.9     222 / 198
    grid 5x5      25     5   3.8 / 1.1    1.1 / 1.3     514 / 243
    grid 6x6      36     5   2.8 / 1.4    1.2 / 1.3     247 / 334
    grid 7x7      49     5  11.8 / 3.0    1.9 / 2.1    1076 / 352
    grid 12x12   145     5  62.5 / 5.5   10.0 / 4.4    6043 / 1161
    grid 32x32  1024     5  8864 / 40    1077 / 39    1.24e6 / 7668
    random        32     4   1.4 / 0.9    0.5 / 0.8     151 / 129
    random        32     8   1.1 / 1.2    0.5 / 1.2     155 / 169
    random        48     6   2.6 / 2.3    1.6 / 4.4     386 / 279
    random        64     5   4.9 / 1.9    1.6 / 3.6     666 / 356
    random        64    16   6.5 / 6.2    1.3 / 4.6     762 / 770
    random       128    16  18.6 / 17.2   4.4 / 10.8   2435 / 1591
    random       128    32  20.6 / 23.9   4.5 / 15.9   2867 / 2334
    random       256     5   144 / 16     20 / 15     20212 / 2383
    random       256    32   175 / 53     20 / 33     20011 / 7782
    random       256    64   149 / 114    24 / 183    21247 / 13680
    random       512    64  1448 / 148   175 / 303   151094 / 56381
    random       512   128  1480 / 366   202 / 606   145321 / 94466
    shared       128   128  19.7 / 33.9   4.4 / 37.7   2440 / 5734
    dense random 145   145  47.3 / 52.4   7.8 / 50.0   6080 / 7245

A gathered value (and its scatter-add in the VJP) costs several times a dense
multiply-add, so sparse storage pays once it gathers at most an eighth of the
``A S^2`` dense entries: ``K <= S / 8`` for per-action lists, ``K <= A S / 8`` for
the shared form. Below about 48 states the winner flips from run to run (a sweep
takes 1-4 microseconds either way: grid 3x3 and 6x6 favour dense, 4x4 and 5x5
sparse), so small MDPs stay dense, which also keeps hand-built worlds in the
layout their ``probs[a, x, y]`` readers index. The dense VJP is the cheapest
column: code dominated by backward sweeps alone would prefer dense for longer.

The class is a JAX pytree (``jit``/``vmap`` see the arrays as leaves), and is
validated when built from concrete arrays; pytree reconstruction inside JAX
transformations skips validation because the leaves may be tracers.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from models.checks import device_array
from models.planes import plane_partners, probe_vectors

__all__ = [
    "MDP",
    "ROW_SUM_TOLERANCE",
    "MIN_SPARSE_STATES",
    "SPARSE_GATHER_FRACTION",
    "prefers_sparse",
    "shared_successors",
]

ROW_SUM_TOLERANCE = 1e-5

STORAGE = ("auto", "dense", "sparse")

MIN_SPARSE_STATES = 48
"""``storage="auto"`` keeps MDPs with fewer states dense (measured: no consistent winner)."""

SPARSE_GATHER_FRACTION = 1 / 8
"""``storage="auto"`` goes sparse when a sweep gathers at most this fraction of ``A S^2``."""


def prefers_sparse(num_actions: int, num_states: int, gathered: int) -> bool:
    """Whether successor lists beat the dense tensor (the measurements in the module docstring).

    Args:
        num_actions: ``A``.
        num_states: ``S``.
        gathered: values of ``V`` one sweep of the sparse form gathers: ``S K`` for the
            shared form, ``A S K`` for per-action lists.
    """
    dense_entries = num_actions * num_states**2
    return num_states >= MIN_SPARSE_STATES and gathered <= SPARSE_GATHER_FRACTION * dense_entries


def _successor_lists(probs: np.ndarray):
    """Dense ``[A, S, S]`` to ``(successors [A, S, K], probs [A, S, K])``.

    ``K`` is the largest number of non-zero entries in a row; shorter rows are padded
    with their own state at probability 0. Only exact zeros are dropped, so the
    lists describe exactly the same distributions.
    """
    positive = probs > 0
    width = max(int(positive.sum(-1).max()), 1)
    # stable sort: each row's non-zero columns first, in increasing order
    order = np.argsort(~positive, axis=-1, kind="stable")[..., :width]
    taken = np.take_along_axis(probs, order, axis=-1)
    own = np.arange(probs.shape[1])[None, :, None]
    return np.where(taken > 0, order, own), taken


def _dense_from_lists(successors: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """Successor lists ``[A, S, K]`` to the dense ``[A, S, S]`` tensor (NumPy)."""
    num_actions, num_states, _ = successors.shape
    dense = np.zeros((num_actions, num_states, num_states), probs.dtype)
    a = np.arange(num_actions)[:, None, None]
    x = np.arange(num_states)[None, :, None]
    np.add.at(dense, (a, x, successors), probs)
    return dense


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


class _HostRows:
    """The float64 rows an MDP was built from, kept on the host for its plane tables.

    Every one equals every other: carried in the pytree's aux data through ``jit`` and
    ``tree.map``, they do not make MDPs of one structure different programs (inside a
    trace they are never read).
    """

    __slots__ = ("probs", "indices")

    def __init__(self, probs: np.ndarray, indices: np.ndarray | None):
        self.probs, self.indices = probs, indices

    def __eq__(self, other) -> bool:
        return isinstance(other, _HostRows)

    def __hash__(self) -> int:
        return 0


def _find_plane_tables(probs: np.ndarray, indices: np.ndarray | None, dtype) -> tuple:
    """``(plane_partners, plane_sharing, distinct_rows)`` of the float64 rows ``probs``
    (``[A, S, S]``, or ``[A, S, K]`` with successor ``indices``), in ``dtype``."""
    probes = probe_vectors(probs.shape[1])  # [T, S]
    if indices is None:
        projections = np.einsum("axy,ty->tax", probs, probes)
    else:
        projections = np.sum(probs * probes[:, indices], axis=-1)
    found = plane_partners(projections)
    # Data, not structure (tables of -1 where none coincide): fits of MDPs that differ
    # in this run the same compiled program. Stored as floats (exact below 2^24) so that
    # a dense MDP stays differentiable: jax.grad over an MDP needs every leaf inexact.
    tables = tuple(jnp.asarray(t, dtype=dtype) for t in (found.states, found.actions))
    return (
        tables,
        jnp.asarray(found.sharing, dtype=dtype),
        jnp.asarray(found.distinct, dtype=dtype),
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
        storage: ``"auto"`` (default: a dense array is stored as successor lists when
            :func:`prefers_sparse` says so; successor lists stay lists), ``"dense"``
            or ``"sparse"`` to force the stored form whichever was given.

    Attributes:
        probs: the stored probabilities, ``[A, S, S]`` (dense) or ``[A, S, K]``.
        indices: ``[A, S, K]`` int32 successor states, ``None`` when dense.
        shared_successors: whether every action of a state lists the same successors.
        predecessors: ``[S, P]`` int32, for the sparse form, the states from which some
            action reaches each state (:func:`predecessor_lists`); ``None`` when dense.
        plane_partners: ``(states [S, A, A], actions [S, A, A, A])``, the policy
            boundaries that are also another state's (:func:`models.planes.plane_partners`;
            ``-1`` where none is), integers stored in ``probs``' dtype. This and the next
            two are found on the host on first use (the refractive sampler's; read
            before tracing) and kept, from a float64 copy of the rows given.
        plane_sharing: scalar, the most states that share one policy boundary (1: none
            do), in ``probs``' dtype.
        distinct_rows: ``[S, A, A]``, 1 where ``P_a(x, .)`` and ``P_b(x, .)`` differ (their
            regions meet at a plane), 0 where the rows are equal, in ``probs``' dtype.
        discount: ``gamma``, a scalar of ``probs``' dtype.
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
        storage: str = "auto",
    ):
        if storage not in STORAGE:
            raise ValueError(f"storage must be 'auto', 'dense' or 'sparse', got {storage!r}")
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
            if storage != "dense":
                lists = _successor_lists(probs)
                shared = shared_successors(*lists)
                candidate = lists if shared is None else shared
                num_actions, num_states, width = candidate[0].shape
                gathered = num_states * width if shared is not None else candidate[0].size
                if storage == "sparse" or prefers_sparse(num_actions, num_states, gathered):
                    indices, probs = candidate
                    indices = device_array(indices, jnp.int32)
                else:
                    shared = None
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
            if storage == "dense":
                probs = _dense_from_lists(indices, probs)
                indices = shared = None
            else:
                shared = shared_successors(indices, probs)
                if shared is not None:
                    indices, probs = shared
                indices = device_array(indices, jnp.int32)
        # on the device without a conversion program (device_array): a fresh process
        # compiles each such program once
        self.probs = device_array(probs)
        self.indices = indices
        self.predecessors = None
        if indices is not None:
            lists = predecessor_lists(np.asarray(indices), np.asarray(probs))
            self.predecessors = device_array(lists, jnp.int32)
        # every action's row of state x lists the same successors: gather them once
        self.shared_successors = shared is not None
        # the refractive sampler's plane tables, found from these float64 rows on first use
        self._rows = _HostRows(probs, None if indices is None else np.asarray(indices))
        self._planes = None
        self.discount = device_array(_check_discount(discount), self.probs.dtype)
        self.state_labels = _check_labels(state_labels, self.num_states, "state")
        self.action_labels = _check_labels(action_labels, self.num_actions, "action")

    def plane_tables(self) -> tuple:
        """``(plane_partners, plane_sharing, distinct_rows)``, found on the host on first use
        (only the refractive sampler reads them) and kept: from the float64 rows given,
        which stored as float32 would differ by rounding."""
        if self._planes is None:
            if self._rows is None or isinstance(self.probs, jax.core.Tracer):
                raise ValueError(
                    "an MDP's plane tables are found on the host, from the rows it was built "
                    "from: read MDP.plane_sharing before tracing"
                )
            self._planes = _find_plane_tables(
                self._rows.probs, self._rows.indices, self.probs.dtype
            )
        return self._planes

    def actions_differ(self) -> bool | None:
        """Whether some state has two actions with different successor distributions.

        ``False`` means a state reward cannot tell the actions apart: ``Q_r(x, a)`` is
        then the same for every ``a``. ``None`` where the rows are not on the host (an
        MDP rebuilt inside a trace). Rows are compared to within ``1e-12``, as sets of
        ``(successor, probability)`` pairs for successor lists.
        """
        if self._rows is None:
            return None
        probs = np.asarray(self._rows.probs, dtype=float)
        if self._rows.indices is None:
            return not np.allclose(probs, probs[:1], rtol=0.0, atol=1e-12)
        indices = np.broadcast_to(np.asarray(self._rows.indices), probs.shape)
        keyed = np.where(probs > 0, indices, -1)  # padding of weight zero sorts first
        order = np.argsort(keyed, axis=-1, kind="stable")
        keyed = np.take_along_axis(keyed, order, axis=-1)
        probs = np.take_along_axis(probs, order, axis=-1)
        same = (keyed == keyed[:1]).all() and np.allclose(probs, probs[:1], rtol=0.0, atol=1e-12)
        return not same

    @property
    def plane_partners(self) -> tuple:
        return self.plane_tables()[0]

    @property
    def plane_sharing(self):
        return self.plane_tables()[1]

    @property
    def distinct_rows(self):
        return self.plane_tables()[2]

    # -- pytree protocol ---------------------------------------------------------------
    def tree_flatten(self):
        # the plane tables, once found, are leaves (None before); the host rows ride in
        # the aux data, equal for every MDP, so that they are no part of a program's name
        aux = (self.state_labels, self.action_labels, self.shared_successors, self._rows)
        children = (self.probs, self.indices, self.discount, self.predecessors, self._planes)
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        mdp = object.__new__(cls)
        mdp.probs, mdp.indices, mdp.discount, mdp.predecessors, mdp._planes = children
        mdp.state_labels, mdp.action_labels, mdp.shared_successors, mdp._rows = aux
        return mdp

    # -- shape -------------------------------------------------------------------------
    @property
    def is_sparse(self) -> bool:
        return self.indices is not None

    @property
    def storage(self) -> str:
        """``"sparse"`` (successor lists) or ``"dense"``: the form ``probs`` is in."""
        return "sparse" if self.is_sparse else "dense"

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


def predecessor_lists(successors: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """``[S, P]`` for each state ``y``, the states ``x`` with ``P_a(x, y) > 0`` for some ``a``.

    Each listed once, in increasing order, and the rows padded with ``y`` itself
    (``P`` is the most predecessors of any state, at least 1). Why: a change of the
    values at ``y`` changes the backups ``(P_a V)(x)`` of these states only, which lets
    the refractive drift (:mod:`inference.kernels.refractive.refraction`) recompute those and no
    others.

    Args:
        successors: integer ``[A, S, K]`` successor states.
        probs: ``[A, S, K]`` their probabilities.
    """
    num_states = successors.shape[1]
    a, x, k = np.nonzero(probs > 0)
    pairs = np.unique(successors[a, x, k].astype(np.int64) * num_states + x)
    target, source = np.divmod(pairs, num_states)
    counts = np.bincount(target, minlength=num_states)
    width = max(int(counts.max(initial=0)), 1)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    lists = np.repeat(np.arange(num_states)[:, None], width, axis=1)
    lists[target, np.arange(len(target)) - start[target]] = source
    return lists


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
