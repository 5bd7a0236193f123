"""Hamiltonian dynamics in value space with refraction at the greedy-policy boundaries.

For a state reward and the hard backup the stated posterior over the optimal values
``V [F]`` (the free states' values) is

    p(V | H) = p(r(V)) L(H | Q(V)) det(I - gamma P_pi(V))_ff,

where ``pi(V)`` is the greedy policy of ``gamma P_a V``. Inside a *region* (a fixed
greedy policy) ``r = (I - gamma P_pi) V + const`` is affine, the prior and the
Boltzmann likelihood are smooth, and ``det`` is constant. Between regions the
potential ``U = -log p`` jumps by ``Delta U`` (only the determinant changes: ``r``
and ``Q`` are continuous), at the hyperplanes ``(P_a V)(x) = (P_pi(x) V)(x)``. A box
prior on ``r`` adds walls ``r_x(V) = low`` or ``high``, hyperplanes inside each region.

The drift of a leapfrog step moves in a straight line, so it meets these planes at
roots of affine functions of the drift time: found exactly, in order, by
:func:`refractive_drift`. At a policy boundary the momentum's component normal to it
pays ``Delta U`` (refraction) or, when it carries too little kinetic energy, is
reversed (reflection); a wall always reflects. This is the integrator of Mohasel
Afshar & Domke, "Reflection, Refraction, and Hamiltonian Monte Carlo" (NeurIPS 2015),
which is reversible and volume preserving, written for a mass matrix ``M``: with
``c`` the plane's normal (the gradient of its affine function),

    p' = p + (alpha - 1) (c . M^-1 p) / (c . M^-1 c) c,
    alpha = sqrt(1 - Delta U / K_n)  (refract, when K_n > Delta U),  -1 (reflect),

where ``K_n = (c . M^-1 p)^2 / (2 c . M^-1 c)`` is the normal kinetic energy (the
identity-mass rule in whitened coordinates).

The jump follows from the matrix determinant lemma: crossing into action ``a`` at
state ``x`` changes row ``x`` of ``A = (I - gamma P_pi)_ff`` by ``-c``, so
``det A' / det A = 1 - c . A^-1 e_x``; the particle carries ``A^-1``, updated by
Sherman-Morrison (``O(F^2)`` per crossing instead of a new ``O(F^3)`` factorisation).
Above :data:`MASKED_UPDATE_MAX_VALUES` free values a drift defers these updates and adds
them :data:`DEFERRED_UPDATES` at a time as one matrix product, reading the inverse
through the low-rank correction in between.

Planes of two states can be one hyperplane: on a gridworld ``V_y = V_z`` is a
boundary of every state with moves to both ``y`` and ``z``. The drift meets them at
once, as one boundary whose jump is the sum of theirs (both rows of ``A`` change), so
that the order in which rounding finds them does not decide the outcome
(:meth:`PiecewiseTarget.coincident_plane`); met one at a time, the leapfrog was not
reversible there.

With a diagonal mass matrix on successor lists the search for the next plane is
kinetic: an event changes the velocity on its normal's few values only, so only the
planes of their predecessors (and of its own state) change slope; the drift recomputes
those and keeps every other plane's crossing time (:func:`uses_kinetic_search`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from models.birl import BIRLProblem
from models.demonstration import Demonstration
from models.likelihood import boltzmann_log_policy
from models.priors import box_bounds
from models.value_space import value_space_free_states

__all__ = [
    "Particle",
    "PiecewiseTarget",
    "PlaneNormal",
    "crossing_times",
    "wall_times",
    "refract",
    "refractive_drift",
    "refractive_leapfrog",
    "NUM_COUNTERS",
    "MASKED_UPDATE_MAX_VALUES",
    "KINETIC_MIN_RATIO",
    "uses_kinetic_search",
]

#: up to this many free values every event runs the Sherman-Morrison update at once
#: (scaled by 0 at a reflection); above, a drift defers them (:data:`DEFERRED_UPDATES`)
MASKED_UPDATE_MAX_VALUES = 256

#: Sherman-Morrison updates a drift defers before adding them to the inverse in one
#: matrix product (above :data:`MASKED_UPDATE_MAX_VALUES` free values). An update costs
#: ``O(F^2)`` either way, but one at a time reads and writes the whole inverse per
#: crossing: with the kinetic search, a leaf of ValueWalk's 1025-state task (59
#: crossings of 75 events) took 8.1 ms updating at once (with a ``cond`` skipping the
#: update at a reflection) and 4.1-5.9 ms deferring 16; with 8, 32 and 64 it took 4.3,
#: 6.0 and 6.6 ms.
DEFERRED_UPDATES = 16

#: the drift's kinetic search (:func:`uses_kinetic_search`) is used where the states an
#: event may touch, ``2 K P + 1`` (``P`` predecessors a state), are at most this fraction
#: ``1 / KINETIC_MIN_RATIO`` of the states. On the gridworlds (51 touched) a leaf at 257
#: states (ValueWalk's task) took 346-429 us with it against 382-540 us without, run in
#: alternation; at 144 states (the goal task) the two were even within this machine's
#: spread (158-185 against 128-212 us), so it starts above.
KINETIC_MIN_RATIO = 4

#: counters a particle carries: refractions, reflections at policy boundaries,
#: reflections at prior walls, drifts cut short by the cap on events
NUM_COUNTERS = 4


class Particle(NamedTuple):
    """A position in value space and the region it is in.

    The policy is carried, not recomputed from ``values``: after a crossing the
    particle lies on the boundary, where ``argmax`` could pick either side.
    """

    values: jax.Array
    """``[F]`` the free states' values."""
    policy: jax.Array
    """``[S]`` int, the greedy action of every state (of the region)."""
    log_det: jax.Array
    """``log det(I - gamma P_pi)_ff`` of the region."""
    inverse: jax.Array
    """``[F, F]`` ``(I - gamma P_pi)_ff^-1``."""
    counts: jax.Array
    """``[NUM_COUNTERS]`` events since the trajectory began (see :data:`NUM_COUNTERS`)."""


class PlaneNormal(NamedTuple):
    """A plane's normal ``c [F]`` over the free values, as its nonzero terms.

    ``c = sum_k weights[k] e_{indices[k]}`` (repeated indices add up); ``indices`` is
    ``None`` for a dense ``c = weights``. On a sparse MDP a policy boundary's normal
    has the successors of one state only, so every product with an ``[F, F]`` matrix
    reads ``K`` of its rows or columns instead of all of them.
    """

    indices: jax.Array | None
    weights: jax.Array

    def dot(self, vector):
        """``c . vector``."""
        if self.indices is None:
            return jnp.dot(self.weights, vector)
        return jnp.dot(self.weights, vector[self.indices])

    def times_rows(self, matrix):
        """``[F]`` ``c^T matrix``."""
        if self.indices is None:
            return self.weights @ matrix
        return self.weights @ matrix[self.indices]

    def apply(self, inverse_mass):
        """``[F]`` ``M^-1 c`` for a dense ``[F, F]`` or diagonal ``[F]`` ``M^-1``."""
        if self.indices is None:
            return _apply(inverse_mass, self.weights)
        if inverse_mass.ndim == 2:
            return inverse_mass[:, self.indices] @ self.weights
        terms = inverse_mass[self.indices] * self.weights
        return jnp.zeros_like(inverse_mass).at[self.indices].add(terms)

    def add_to(self, vector, scale):
        """``vector + scale c``."""
        if self.indices is None:
            return vector + scale * self.weights
        return vector.at[self.indices].add(scale * self.weights)


class PiecewiseTarget:
    """The stated value-space posterior of a state-reward, hard-backup problem, by region.

    Built inside a trace from the problem and the (padded) demonstration; every
    method is a pure function of its arguments.
    """

    def __init__(self, problem: BIRLProblem, demonstration: Demonstration, jacobian: bool = True):
        mdp = problem.mdp
        #: whether the potential includes ``-log det`` (``False``: ValueWalk's posterior)
        self.with_jacobian = jacobian
        self.problem = problem
        self.demonstration = demonstration
        self.mdp = mdp
        self.num_states = mdp.num_states
        self.num_actions = mdp.num_actions
        free = value_space_free_states(problem)
        self.free = np.arange(mdp.num_states) if free is None else np.asarray(free)
        dtype = jnp.result_type(float)
        base = jnp.zeros(mdp.num_states, dtype)
        if free is not None:
            model = problem.reward_model
            fixed = jnp.asarray([model.fixed[s] for s in model.fixed_states], dtype)
            base = base.at[model.fixed_states].set(fixed / (1 - mdp.discount))
        self.base = base
        is_free = np.zeros(mdp.num_states, bool)
        is_free[self.free] = True
        self.is_free = jnp.asarray(is_free)
        free_index = np.zeros(mdp.num_states, np.int32)
        free_index[self.free] = np.arange(len(self.free))
        #: ``[S]`` each free state's position among the free values (0 for fixed ones)
        self.free_index = jnp.asarray(free_index)
        box = box_bounds(problem.prior.support)
        self.box = None
        if box is not None:
            shape = (len(self.free),)
            self.box = tuple(jnp.broadcast_to(jnp.asarray(b, dtype), shape) for b in box)
        #: ``[S, A, A]`` whether actions ``a`` and ``b`` of a free state have different
        #: rows, so that their regions meet at a plane: the MDP decided it on the host
        #: (:attr:`models.mdp.MDP.distinct_rows`), where it also pairs the planes
        self.distinct = (mdp.distinct_rows > 0.5) & self.is_free[:, None, None]
        #: the MDP's coincident planes (:attr:`models.mdp.MDP.plane_partners`), as indices
        self.partners = tuple(table.astype(jnp.int32) for table in mdp.plane_partners)
        # The drift's Bellman sweeps (one per event) read the successors by state. With
        # MDP.expected_next's [A, S, K] layout XLA transposes the probabilities at every
        # event for a batched dot; laid out [S, A, K] once, a sweep is an elementwise
        # product and a sum: a leaf of the 145-state ValueWalk task took 57-60 us against
        # 68-74 us, 1025 states 3.4-3.7 ms against 3.7-4.2 ms (with YNNPACK's fusions
        # off, below).
        self._by_state = None
        if mdp.is_sparse:
            successors = mdp.indices[0] if mdp.shared_successors else mdp.indices.swapaxes(0, 1)
            self._by_state = (successors, mdp.probs.swapaxes(0, 1))
        #: ``[S, P]`` the MDP's predecessor lists where the drift's kinetic search pays
        #: (:func:`uses_kinetic_search`), else ``None``
        self.predecessors = None
        if mdp.is_sparse and mdp.predecessors is not None:
            touched = 2 * mdp.num_successors * mdp.predecessors.shape[1] + 1
            if touched * KINETIC_MIN_RATIO <= mdp.num_states:
                self.predecessors = mdp.predecessors

    # -- maps between free values, full values and rewards -------------------------------
    def full(self, values):
        """``[S]`` values: the free ones sampled, the fixed absorbing ones known."""
        return self.base.at[self.free].set(values)

    def embed(self, velocity):
        """``[S]`` a direction in free values, zero on the fixed states."""
        return jnp.zeros(self.num_states, velocity.dtype).at[self.free].set(velocity)

    def continuation(self, full_values):
        """``[S, A]`` ``gamma (P_a V)(x)``."""
        if self._by_state is None:
            return self.mdp.discount * self.mdp.expected_next(full_values)
        successors, probs = self._by_state  # [S, K] or [S, A, K]; [S, A, K]
        return _backup(successors, probs, full_values, self.mdp.discount)

    def continuation_rows(self, states, full_values):
        """``[n, A]`` ``gamma (P_a V)(x)`` of the states ``states [n]`` (sparse MDPs only)."""
        successors, probs = self._by_state
        return _backup(successors[states], probs[states], full_values, self.mdp.discount)

    def greedy_policy(self, values):
        """``[S]`` the greedy action of each state at ``values`` (first among ties)."""
        return jnp.argmax(self.continuation(self.full(values)), axis=-1)

    def reward(self, values, policy):
        """``[S]`` ``r = V - gamma P_pi V``, affine in ``values`` inside a region."""
        full = self.full(values)
        own = jnp.take_along_axis(self.continuation(full), policy[:, None], -1)[:, 0]
        return full - own

    # -- the potential -----------------------------------------------------------------
    def smooth_potential(self, values, policy):
        """``-log p(r) - log L(H)`` in the region of ``policy`` (no determinant).

        Continuous across the region's boundaries; a box prior contributes only its
        constant inside the box (its walls are the integrator's).
        """
        full = self.full(values)
        continuation = self.continuation(full)
        own = jnp.take_along_axis(continuation, policy[:, None], -1)[:, 0]
        reward = full - own
        q_values = reward[:, None] + continuation
        demo = self.demonstration
        log_policy = boltzmann_log_policy(q_values, self.problem.eta)
        log_likelihood = jnp.sum(demo.weights * log_policy[demo.states, demo.actions])
        log_prior = jnp.sum(self.problem.prior.log_prob(reward[self.free]))
        return -(log_prior + log_likelihood)

    def potential_and_grad(self, particle: Particle):
        """``(U, dU/dV [F])`` at ``particle``, the determinant included in ``U``."""
        smooth, grad = jax.value_and_grad(self.smooth_potential)(particle.values, particle.policy)
        return (smooth - particle.log_det if self.with_jacobian else smooth), grad

    def jacobian(self, policy):
        """``[F, F]`` ``(I - gamma P_pi)_ff``."""
        one_hot = jax.nn.one_hot(policy, self.num_actions, dtype=self.base.dtype)
        transitions = self.mdp.policy_transitions(one_hot)
        matrix = jnp.eye(self.num_states, dtype=self.base.dtype) - self.mdp.discount * transitions
        return matrix[jnp.ix_(self.free, self.free)]

    def particle(self, values, policy=None) -> Particle:
        """The particle at ``values`` in the region of ``policy`` (default: greedy)."""
        policy = self.greedy_policy(values) if policy is None else policy
        matrix = self.jacobian(policy)
        return Particle(
            values,
            policy.astype(jnp.int32),
            jnp.linalg.slogdet(matrix)[1],
            jnp.linalg.inv(matrix),
            jnp.zeros(NUM_COUNTERS, values.dtype),
        )

    def inside(self, values) -> jax.Array:
        """Whether ``r(values)`` is inside the box prior (``True`` without one)."""
        if self.box is None:
            return jnp.array(True)
        reward = self.reward(values, self.greedy_policy(values))[self.free]
        low, high = self.box
        return jnp.all((reward > low) & (reward < high))

    # -- the planes --------------------------------------------------------------------
    def _free_row(self, action, state):
        """``P_action(state, .)`` on the free values, as :class:`PlaneNormal` terms."""
        mdp = self.mdp
        if not mdp.is_sparse:
            return PlaneNormal(None, mdp.probs[action, state][self.free])
        indices = mdp.indices[0 if mdp.shared_successors else action, state]
        weights = jnp.where(self.is_free[indices], mdp.probs[action, state], 0.0)
        return PlaneNormal(self.free_index[indices], weights)

    def boundary_normal(self, state, action, here) -> PlaneNormal:
        """``gamma (P_action - P_here)(state, .)``: the gradient of the plane's gap."""
        into, out = self._free_row(action, state), self._free_row(here, state)
        discount = self.mdp.discount
        if into.indices is None:
            return PlaneNormal(None, discount * (into.weights - out.weights))
        indices = jnp.concatenate([into.indices, out.indices])
        return PlaneNormal(indices, discount * jnp.concatenate([into.weights, -out.weights]))

    def wall_normal(self, wall, policy) -> PlaneNormal:
        """The gradient of ``r_x`` (row ``x = free[wall]`` of ``I - gamma P_pi``)."""
        state = jnp.asarray(self.free)[wall]
        out = self._free_row(policy[state], state)
        discount = self.mdp.discount
        if out.indices is None:
            return PlaneNormal(None, (-discount * out.weights).at[wall].add(1.0))
        indices = jnp.concatenate([wall[None], out.indices])
        weights = jnp.concatenate([jnp.ones(1, out.weights.dtype), -discount * out.weights])
        return PlaneNormal(indices, weights)

    def coincident_plane(self, policy, state, action):
        """The index ``y A + c`` of another state's plane that is this plane too, or -1.

        On a gridworld the plane ``V_y = V_z`` belongs to every state with moves to
        both ``y`` and ``z`` (two states: the slip terms cancel in ``P_a - P_pi``), and
        such planes are met at the same instant. One at a time, the crossing of the
        first decides whether the second is reached, in an order that does not reverse
        with time, so the drift would not be reversible: they are one boundary, with
        the sum of their jumps (:func:`_event_handler`). The MDP found them when it was
        built (:func:`models.planes.plane_partners`); here they are looked up, under
        ``policy``'s own actions. At most two states share a plane where this kernel
        runs (:func:`inference.kernels.refractive.sampler.check_refractive`).
        """
        states, actions = self.partners
        own = policy[state]
        other = states[state, action, own]
        some = jnp.maximum(other, 0)  # a valid index where there is no partner (masked)
        other_action = actions[state, action, own, policy[some]]
        paired = (other >= 0) & (other_action >= 0) & self.is_free[some]
        return jnp.where(paired, other * self.num_actions + other_action, -1).astype(jnp.int32)


def _backup(successors, probs, full_values, discount):
    """``[n, A]`` ``gamma sum_k probs[x, a, k] V[successors[x, (a,) k]]`` (by-state layout)."""
    gathered = full_values[successors]
    if gathered.ndim == 2:  # every action's successors shared
        gathered = gathered[:, None, :]
    return discount * jnp.sum(probs * gathered, axis=-1)


def crossing_times(gap, slope, allowed):
    """``[...]`` drift times at which ``gap + t slope`` reaches 0 from below (``inf``: never).

    ``gap <= 0`` up to rounding; a slightly positive gap (a plane just crossed by
    rounding) with a positive slope is crossed at once (time 0), so no crossing is
    missed and a reversed trajectory meets the plane it left at time 0.
    """
    toward = allowed & (slope > 0)
    safe = jnp.where(toward, slope, 1.0)
    return jnp.where(toward, jnp.maximum(-gap / safe, 0.0), jnp.inf)


def wall_times(reward, rate, low, high):
    """``[F]`` drift times at which ``reward + t rate`` leaves ``[low, high]`` (``inf``: never)."""
    up = rate > 0
    down = rate < 0
    safe = jnp.where(up | down, rate, 1.0)
    time = jnp.where(up, (high - reward) / safe, jnp.where(down, (low - reward) / safe, jnp.inf))
    return jnp.maximum(time, 0.0)


def refract(momentum, normal, inverse_mass, delta_potential):
    """``(momentum', crossed)`` at a plane with gradient ``normal [F]``, potential jump ``Delta U``.

    Crosses when the normal kinetic energy exceeds ``Delta U`` (then loses exactly
    ``Delta U``), else reflects; ``Delta U = inf`` (a wall) always reflects.
    """
    velocity = _apply(inverse_mass, momentum)
    momentum, _, crossed = _refract(
        momentum, velocity, PlaneNormal(None, normal), inverse_mass, delta_potential
    )
    return momentum, crossed


def _refract(momentum, velocity, normal: PlaneNormal, inverse_mass, delta_potential):
    """:func:`refract` given ``velocity = M^-1 momentum``; also returns the new velocity.

    The velocity changes along ``M^-1 c`` only, so it is updated, not recomputed.
    """
    mass_normal = normal.apply(inverse_mass)
    normal_speed = normal.dot(velocity)  # c . M^-1 p
    norm = normal.dot(mass_normal)  # c . M^-1 c
    normal_kinetic = 0.5 * normal_speed**2 / norm
    crossed = normal_kinetic > delta_potential
    ratio = jnp.where(crossed, delta_potential / jnp.where(crossed, normal_kinetic, 1.0), 0.0)
    alpha = jnp.where(crossed, jnp.sqrt(jnp.maximum(1.0 - ratio, 0.0)), -1.0)
    change = (alpha - 1.0) * normal_speed / norm
    return normal.add_to(momentum, change), velocity + change * mass_normal, crossed


def _apply(inverse_mass, vector):
    return inverse_mass @ vector if inverse_mass.ndim == 2 else inverse_mass * vector


def uses_kinetic_search(target: PiecewiseTarget, inverse_mass) -> bool:
    """Whether :func:`refractive_drift` searches the planes kinetically.

    With a diagonal mass matrix an event changes the velocity on the plane normal's
    few values only, so only the planes of their predecessors (and of the event's own
    state, whose action may change) change their slope: the drift recomputes their
    crossing times and keeps every other plane's (as times since the drift began),
    instead of sweeping all ``S A`` planes. It pays where that set is a small part of
    the states (:data:`KINETIC_MIN_RATIO`); a dense mass matrix moves every value.
    """
    return inverse_mass.ndim == 1 and target.predecessors is not None


class _Pending(NamedTuple):
    """Sherman-Morrison updates not yet applied: the inverse is ``inverse + left^T right``."""

    left: jax.Array
    """``[m, F]`` one update's column ``A^-1 e_x / ratio`` a row (zeros where unused)."""
    right: jax.Array
    """``[m, F]`` its row ``c^T A^-1``."""
    count: jax.Array
    """int, the rows in use."""


def _no_pending(target: PiecewiseTarget, dtype) -> _Pending | None:
    """An empty :class:`_Pending`, or ``None`` where the updates are applied at once."""
    if len(target.free) <= MASKED_UPDATE_MAX_VALUES:
        return None
    shape = (DEFERRED_UPDATES, len(target.free))
    return _Pending(jnp.zeros(shape, dtype), jnp.zeros(shape, dtype), jnp.array(0, jnp.int32))


def _run_events(keep_going, step, carry):
    """``lax.while_loop(keep_going, step, carry)``, folding ``carry[1]`` (a :class:`_Pending`).

    The events run in an inner loop until the drift ends or :data:`DEFERRED_UPDATES`
    updates wait; the outer loop then adds them to the particle's inverse in one
    matrix product. In between an event reads the inverse and writes only the
    ``[m, F]`` correction.
    """
    if carry[1] is None:
        return lax.while_loop(keep_going, step, carry)

    def inner_going(carry):
        # room for two more: a coincident pair's (see _event_handler)
        return keep_going(carry) & (carry[1].count < DEFERRED_UPDATES - 1)

    def fold(carry):
        particle, pending, *rest = lax.while_loop(inner_going, step, carry)

        # one product of all DEFERRED_UPDATES rows (the unused are zeros; in chunks of 8
        # or 4 rows a 1025-state leaf took 1.1x and 1.4x as long), none after no crossing
        def add(_, inverse):
            return inverse + pending.left.T @ pending.right

        inverse = lax.fori_loop(0, jnp.minimum(pending.count, 1), add, particle.inverse)
        empty = _Pending(
            jnp.zeros_like(pending.left), jnp.zeros_like(pending.right), 0 * pending.count
        )
        return (particle._replace(inverse=inverse), empty, *rest)

    return lax.while_loop(keep_going, fold, carry)


def _event_handler(target: PiecewiseTarget, inverse_mass):
    """``handle(particle, pending, momentum, velocity, index)`` of the plane ``index`` just reached.

    ``pending``: the :class:`_Pending` updates of the inverse (``None``: applied at
    once). Returns ``(particle, pending, momentum, velocity, touched, states, planes)``:
    ``touched [2K]`` the free values whose velocity changed (the normal's terms,
    repeated to a fixed length; ``None`` on a dense MDP), ``states [2]`` the states
    whose plane it was and ``planes [2]`` the planes met: the second a coincident
    plane of another state (:meth:`PiecewiseTarget.coincident_plane`), met with the
    first as one boundary, or the first again.
    """
    num_states, num_actions = target.num_states, target.num_actions
    free = jnp.asarray(target.free)

    def read(matrix, pending, column):
        """``[F]`` column ``column`` of ``matrix + left^T right`` (``pending`` may be None)."""
        out = matrix[:, column]
        return out if pending is None else out + pending.right[:, column] @ pending.left

    def read_rows(matrix, pending, normal):
        """``[F]`` ``c^T (matrix + left^T right)``."""
        out = normal.times_rows(matrix)
        return out if pending is None else out + normal.dot(pending.left.T) @ pending.right

    def at_boundary(particle, pending, momentum, velocity, index):
        state, action = index // num_actions, index % num_actions
        policy = particle.policy
        normal = target.boundary_normal(state, action, policy[state])
        partner = target.coincident_plane(policy, state, action)
        paired = partner >= 0
        other = jnp.where(paired, partner // num_actions, state)
        other_action = jnp.where(paired, partner % num_actions, action)
        # Two rows change together: first ``state``'s (Sherman-Morrison), then
        # ``other``'s through the once-updated inverse. The determinant ratio is the
        # product, whatever the order; the jump is paid at the two planes as one.
        column = read(particle.inverse, pending, target.free_index[state])
        ratio = 1.0 - normal.dot(column)  # det A' / det A > 0
        rows = read_rows(particle.inverse, pending, normal)  # c^T A^-1

        def second(_, unpaired):
            """The partner's column, ratio and rows through the once-updated inverse."""
            other_normal = target.boundary_normal(other, other_action, policy[other])
            other_index = target.free_index[other]
            other_column = read(particle.inverse, pending, other_index)
            other_column = other_column + column * (rows[other_index] / ratio)
            other_rows = read_rows(particle.inverse, pending, other_normal)
            other_rows = other_rows + other_normal.dot(column) / ratio * rows
            return other_column, 1.0 - other_normal.dot(other_column), other_rows

        unpaired = (jnp.zeros_like(column), jnp.ones_like(ratio), jnp.zeros_like(rows))
        if pending is None:  # small: computed and masked (a loop cost a 144-state leaf 1.5x)
            other_column, other_ratio, other_rows = second(0, unpaired)
            other_ratio = jnp.where(paired, other_ratio, 1.0)
        else:  # a loop of 0 or 1 trips, which unlike a cond still skips the reads under vmap
            trips = paired.astype(jnp.int32)
            other_column, other_ratio, other_rows = lax.fori_loop(0, trips, second, unpaired)
        log_ratio = jnp.log(ratio) + jnp.log(other_ratio)
        jump = -log_ratio if target.with_jacobian else jnp.zeros_like(log_ratio)
        momentum, velocity, crossed = _refract(momentum, velocity, normal, inverse_mass, jump)
        switched = policy.at[state].set(action.astype(policy.dtype))
        switched = switched.at[other].set(other_action.astype(policy.dtype))
        particle = Particle(
            particle.values,
            jnp.where(crossed, switched, policy),
            particle.log_det + jnp.where(crossed, log_ratio, 0.0),
            particle.inverse,
            particle.counts.at[jnp.where(crossed, 0, 1)].add(1.0),
        )
        scale = jnp.where(crossed, 1.0 / ratio, 0.0)
        both = crossed & paired
        other_scale = jnp.where(both, 1.0 / other_ratio, 0.0)
        if pending is None:  # Sherman-Morrison: O(F^2), scaled by 0 at a reflection
            # The columns and rows are computed first: read from the inverse inside the
            # update's fusion, they stopped XLA from updating it in place, and every
            # event copied the [F, F] inverse (at 145 states a leaf took 107-118 us with
            # the copy, 87-96 us without it, chains under vmap as they were then).
            column, rows, other_column, other_rows = lax.optimization_barrier(
                (column, rows, other_column, other_rows)
            )
            # two outer products, the second zero unless paired (as one [F, 2] x [2, F]
            # product XLA:CPU took a 144-state leaf from 0.2 to 0.75 ms)
            first = jnp.outer(scale * column, rows)
            inverse = particle.inverse + first + jnp.outer(other_scale * other_column, other_rows)
            particle = particle._replace(inverse=inverse)
        else:  # deferred: two slots (the second zeros unless paired), O(F m)
            slot = pending.count  # a reflection writes zeros there, overwritten later
            left = pending.left.at[slot].set(scale * column)
            right = pending.right.at[slot].set(jnp.where(crossed, rows, 0.0))
            left = left.at[slot + 1].set(other_scale * other_column)
            right = right.at[slot + 1].set(jnp.where(both, other_rows, 0.0))
            count = crossed.astype(slot.dtype) + both.astype(slot.dtype)
            pending = _Pending(left, right, pending.count + count)
        # the partner's state and plane second (``state``'s and ``index`` again unpaired)
        planes = jnp.stack([index, jnp.where(paired, partner, index)])
        return (
            particle,
            pending,
            momentum,
            velocity,
            normal.indices,
            jnp.stack([state, other]),
            planes,
        )

    def at_wall(particle, pending, momentum, velocity, index):
        wall = index - num_states * num_actions
        normal = target.wall_normal(wall, particle.policy)
        momentum, velocity, _ = _refract(momentum, velocity, normal, inverse_mass, jnp.inf)
        particle = particle._replace(counts=particle.counts.at[2].add(1.0))
        touched = normal.indices
        if touched is not None:  # [1 + K], as long as a boundary's [2K]
            touched = jnp.concatenate([touched, jnp.full(touched.shape[0] - 2, wall)])
        state = free[wall].astype(index.dtype)
        states, planes = jnp.stack([state, state]), jnp.stack([index, index])
        return particle, pending, momentum, velocity, touched, states, planes

    def handle(particle, pending, momentum, velocity, index):
        if target.box is None:
            return at_boundary(particle, pending, momentum, velocity, index)
        is_boundary = index < num_states * num_actions
        return lax.cond(
            is_boundary, at_boundary, at_wall, particle, pending, momentum, velocity, index
        )

    return handle


def _event_times(target: PiecewiseTarget, particle, velocity, continuation, rate, states=None):
    """``(planes [n, A], walls [n] | None)``: the drift times from now to each plane and wall.

    For the states ``states [n]`` (all ``S`` where ``None``), given their rows
    ``continuation`` and ``rate [n, A]`` of ``gamma P_a V`` and ``gamma P_a v``: the
    plane ``(x, a)`` is where action ``a``'s continuation meets the own action's, the
    wall of ``x`` where ``r_x = V_x - gamma (P_pi V)(x)`` leaves the box (``None``
    without a box; meaningless at fixed states, which have no wall).
    """

    def rows(array):
        return array if states is None else array[states]

    policy = rows(particle.policy)[:, None]
    own = jnp.take_along_axis(continuation, policy, -1)
    own_rate = jnp.take_along_axis(rate, policy, -1)
    allowed = jnp.take_along_axis(rows(target.distinct), policy[:, :, None], 1)[:, 0, :]
    planes = crossing_times(continuation - own, rate - own_rate, allowed)
    if target.box is None:
        return planes, None
    column = rows(target.free_index)
    reward = particle.values[column] - own[:, 0]
    reward_rate = velocity[column] - own_rate[:, 0]
    low, high = (bound[column] for bound in target.box)
    return planes, wall_times(reward, reward_rate, low, high)


def refractive_drift(
    target: PiecewiseTarget, particle: Particle, momentum, inverse_mass, duration, max_events
):
    """Move ``particle`` for ``duration`` at velocity ``M^-1 momentum``, meeting every plane.

    Returns ``(particle, momentum)``. Events are met in time order, in a
    ``while_loop`` of at most ``max_events`` per drift; a drift cut short by the cap
    finishes in a straight line (inexact) and counts in ``counts[3]``.

    Every plane is an affine function of the values, so along the drift the loop
    carries the continuations ``gamma P_a V`` and their rates ``gamma P_a v``
    ``[S, A]`` and moves them on linearly: an event costs one Bellman sweep (of the
    new velocity), and the next event is known before the loop decides to go on.
    With a diagonal mass matrix on a sparse MDP the search is kinetic instead
    (:func:`uses_kinetic_search`).
    """
    if uses_kinetic_search(target, inverse_mass):
        return _kinetic_drift(target, particle, momentum, inverse_mass, duration, max_events)
    free = jnp.asarray(target.free)
    dtype = particle.values.dtype
    handle = _event_handler(target, inverse_mass)

    def first_event(particle, velocity, continuation, rate, last):
        """``(index, time)`` of the first plane met (the one of the last event excluded)."""
        planes, walls = _event_times(target, particle, velocity, continuation, rate)
        times = planes.reshape(-1)
        if walls is not None:
            times = jnp.concatenate([times, walls[free]])
        # A straight line meets a plane once: the plane of the last event is not met
        # again before another event. Excluding it keeps a grazing reflection, whose
        # reversed normal speed may round to the old sign, from repeating forever.
        times = times.at[last].set(jnp.inf, mode="drop")
        index = jnp.argmin(times).astype(jnp.int32)
        return index, times[index]

    def keep_going(carry):
        *_, remaining, events, _, time = carry
        return (time < remaining) & (events < max_events)

    def step(carry):
        particle, pending, momentum, velocity, continuation, rate, *rest = carry
        remaining, events, index, time = rest
        particle = particle._replace(values=particle.values + time * velocity)
        continuation = continuation + time * rate
        particle, pending, momentum, velocity, _, _, planes = handle(
            particle, pending, momentum, velocity, index
        )
        rate = target.continuation(target.embed(velocity))
        following, wait = first_event(particle, velocity, continuation, rate, planes)
        return (
            particle,
            pending,
            momentum,
            velocity,
            continuation,
            rate,
            remaining - time,
            events + 1,
            following,
            wait,
        )

    velocity = _apply(inverse_mass, momentum)
    continuation = target.continuation(target.full(particle.values))
    rate = target.continuation(target.embed(velocity))
    nothing = jnp.full(2, continuation.size + len(target.free), jnp.int32)  # dropped
    index, time = first_event(particle, velocity, continuation, rate, nothing)
    start = (
        particle,
        _no_pending(target, dtype),
        momentum,
        velocity,
        continuation,
        rate,
        jnp.asarray(duration, dtype),
        jnp.array(0, jnp.int32),
        index,
        time,
    )
    particle, _, momentum, velocity, _, _, remaining, _, _, time = _run_events(
        keep_going, step, start
    )
    capped = time < remaining  # the loop stopped at the cap with an event still due
    particle = particle._replace(
        values=particle.values + remaining * velocity,
        counts=particle.counts.at[3].add(capped.astype(dtype)),
    )
    return particle, momentum


def _kinetic_drift(target, particle, momentum, inverse_mass, duration, max_events):
    """:func:`refractive_drift` recomputing only the planes an event changes.

    The loop carries every plane's crossing time counted from the drift's start
    (``inf``: not met on the present line). After an event at state ``x`` whose
    normal has the values ``J``, the planes whose gap changed slope are those of
    ``x`` (its action may have changed) and of the predecessors of ``J`` (their
    backups read the velocity there); their times are recomputed from the present
    values, and the next event is the earliest time of all.
    """
    num_states, num_actions = target.num_states, target.num_actions
    num_planes = num_states * num_actions
    free = jnp.asarray(target.free)
    num_free = len(target.free)
    dtype = particle.values.dtype
    handle = _event_handler(target, inverse_mass)

    def with_times(times, states, particle, velocity, now):
        """``times`` with the planes (and walls) of ``states [n]`` due from ``now``."""
        continuation = target.continuation_rows(states, target.full(particle.values))
        rate = target.continuation_rows(states, target.embed(velocity))
        planes, walls = _event_times(target, particle, velocity, continuation, rate, states)
        slots = states[:, None] * num_actions + jnp.arange(num_actions)
        times = times.at[slots.reshape(-1)].set(now + planes.reshape(-1))
        if walls is not None:
            # fixed states have no wall: their slots fall outside and are dropped
            column = target.free_index[states]
            slot = jnp.where(target.is_free[states], num_planes + column, times.shape[0])
            times = times.at[slot].set(now + walls, mode="drop")
        return times

    def keep_going(carry):
        *_, events, _, due = carry
        return (due < duration) & (events < max_events)

    def step(carry):
        particle, pending, momentum, velocity, times, now, events, index, due = carry
        particle = particle._replace(values=particle.values + (due - now) * velocity)
        particle, pending, momentum, velocity, touched, event_states, planes = handle(
            particle, pending, momentum, velocity, index
        )
        # a coincident pair's normals are parallel: the same values touched
        states = jnp.concatenate([target.predecessors[free[touched]].reshape(-1), event_states])
        times = with_times(times, states, particle, velocity, due)
        # the plane just met is not met again on this line (see refractive_drift)
        times = times.at[planes].set(jnp.inf)
        following = jnp.argmin(times).astype(jnp.int32)
        following_due = times[following]
        return (
            particle,
            pending,
            momentum,
            velocity,
            times,
            due,
            events + 1,
            following,
            following_due,
        )

    velocity = _apply(inverse_mass, momentum)
    size = num_planes + (num_free if target.box is not None else 0)
    times = jnp.full(size, jnp.inf, dtype)
    times = with_times(times, jnp.arange(num_states), particle, velocity, jnp.zeros((), dtype))
    index = jnp.argmin(times).astype(jnp.int32)
    start = (particle, _no_pending(target, dtype), momentum, velocity, times)
    start += (jnp.zeros((), dtype), jnp.array(0, jnp.int32), index, times[index])
    particle, _, momentum, velocity, _, now, _, _, due = _run_events(keep_going, step, start)
    capped = due < duration  # the loop stopped at the cap with an event still due
    particle = particle._replace(
        values=particle.values + (duration - now) * velocity,
        counts=particle.counts.at[3].add(capped.astype(dtype)),
    )
    return particle, momentum


def refractive_leapfrog(target: PiecewiseTarget, max_events: int):
    """A NumPyro ``verlet_update(step_size, inverse_mass, state)`` with refraction.

    ``state`` is ``(particle, momentum, potential_energy, grad)``, as
    :func:`inference.kernels.refractive.tree.build_trajectory` (or NumPyro's tree builder) passes
    it. A negative ``step_size`` (the
    tree growing backwards) drifts with the momentum reversed, which refraction
    and reflection commute with.
    """
    from numpyro.infer.hmc_util import IntegratorState

    def update(step_size, inverse_mass, state):
        particle, momentum, _, grad = state
        capped_before = particle.counts[3]
        momentum = momentum - 0.5 * step_size * grad
        sign = jnp.sign(step_size)
        particle, momentum = refractive_drift(
            target, particle, sign * momentum, inverse_mass, jnp.abs(step_size), max_events
        )
        momentum = sign * momentum
        potential, grad = target.potential_and_grad(particle)
        momentum = momentum - 0.5 * step_size * grad
        # a drift cut short by the cap did not follow the dynamics: an infinite energy
        # makes its leaf a divergence, with no weight, and ends the trajectory there
        capped = particle.counts[3] > capped_before
        potential = jnp.where(capped, jnp.inf, potential)
        return IntegratorState(particle, momentum, potential, grad)

    return update
