"""Planning: value iteration (Eq. 3), policy evaluation and policy iteration.

The reward enters as ``r[x]`` (the paper's state reward) or ``r[x, a]``. With
``Q_r(x, a) = r(x, a) + gamma * sum_y P_a(x, y) V_r(y)`` the hard backup is
``V_r(x) = max_a Q_r(x, a)`` (Eq. 3) and the soft backup is
``V_r(x) = tau * logsumexp_a(Q_r(x, a) / tau)``.

Gradients of :func:`value_iteration` with respect to the reward (and to the
transition probabilities and the discount) are computed by implicit
differentiation at the fixed point ``V* = T(V*)``: if ``g`` is the cotangent of
``V*``, the backward pass solves ``(I - dT/dV)^T u = g`` and pulls ``u`` back
through one Bellman sweep. For both backups ``dT/dV = gamma * P_pi`` with
``pi`` the greedy (hard) or softmax (soft) policy, so the solve is
``(I - gamma P_pi)^T u = g``. Cost and memory of a gradient are therefore
independent of how many sweeps the forward pass took.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from models.mdp import MDP

__all__ = [
    "Solution",
    "state_action_reward",
    "bellman_q",
    "backup",
    "backup_policy",
    "value_iteration",
    "value_jacobian",
    "policy_evaluation",
    "policy_iteration",
    "optimal_actions",
]

# Measured: a dense LU beats the transposed fixed-point iteration only on small MDPs.
DIRECT_ADJOINT_MAX_STATES = 256

#: the most BiCGSTAB iterations of ``adjoint="bicgstab"`` before the contraction finishes
BICGSTAB_MAX_ITERATIONS = 1000

ADJOINTS = ("auto", "direct", "neumann", "bicgstab")


class Solution(NamedTuple):
    """Result of :func:`value_iteration`."""

    values: jax.Array
    """``[S]`` state values ``V_r``."""
    q_values: jax.Array
    """``[S, A]`` action values ``Q_r`` (Eq. 3)."""
    num_iterations: jax.Array
    """Number of Bellman sweeps the forward pass ran."""
    residual: jax.Array
    """``max_x |T(V)(x) - V(x)|`` at the returned values."""
    converged: jax.Array
    """Whether the residual met the tolerance before the iteration cap."""


def state_action_reward(reward, num_actions: int):
    """Broadcast a state reward ``[S]`` to ``[S, A]``; pass ``[S, A]`` through."""
    reward = jnp.asarray(reward)
    if reward.ndim == 1:
        return jnp.broadcast_to(reward[:, None], (reward.shape[0], num_actions))
    return reward


def bellman_q(mdp: MDP, reward_sa, values):
    """``Q(x, a) = r(x, a) + gamma * sum_y P_a(x, y) values(y)`` (Eq. 3).

    Args:
        mdp: the world model.
        reward_sa: ``[S, A]`` reward.
        values: ``[S]`` successor values.

    Returns:
        ``[S, A]`` action values.
    """
    return reward_sa + mdp.discount * mdp.expected_next(values)


def backup(q_values, kind: str = "hard", soft_temperature: float = 1.0):
    """Bellman backup over actions: ``max_a`` (hard) or ``tau * logsumexp_a(./tau)`` (soft).

    Args:
        q_values: ``[S, A]``.

    Returns:
        ``[S]``.
    """
    if kind == "hard":
        return greedy_max(q_values)
    if kind == "soft":
        return soft_temperature * jax.nn.logsumexp(q_values / soft_temperature, axis=-1)
    raise ValueError(f"backup must be 'hard' or 'soft', got {kind!r}")


@jax.custom_jvp
def greedy_max(q_values):
    """``max_a Q(x, a)``, ``[S, A] -> [S]``, whose derivative is :func:`backup_policy`'s
    one-hot greedy policy.

    ``jnp.max``'s own derivative splits a tie by ``q == max(q)`` and divides by the
    count; in a transposed sweep under jit XLA computed the indicator and the count from
    copies of ``q`` that rounded differently, so tied states got their cotangent twice
    (the implicit gradient of a 6 x 6 gridworld off by half, depending on the CPU's code
    generation). One argmax cannot count a state twice, and it is the subgradient the
    direct adjoint uses.
    """
    return jnp.max(q_values, axis=-1)


@greedy_max.defjvp
def _greedy_max_jvp(primals, tangents):
    (q_values,), (tangent,) = primals, tangents
    return greedy_max(q_values), jnp.sum(backup_policy(q_values) * tangent, axis=-1)


def backup_policy(q_values, kind: str = "hard", soft_temperature: float = 1.0):
    """``d backup / d Q``: the policy that the backup follows, ``[S, A]``.

    For the hard backup it is the greedy policy, one-hot on ``argmax`` (the first
    maximiser at ties, where the backup has no derivative and any greedy choice is a
    valid subgradient).
    """
    if kind == "hard":
        # Not ``q == max(q)``: under jit(vmap(grad)) XLA may fuse the comparison with a
        # recomputation of q that rounds differently, leave no action equal to the max,
        # and divide 0 by 0. A single argmax reduction cannot miss.
        return jax.nn.one_hot(
            jnp.argmax(q_values, axis=-1), q_values.shape[-1], dtype=q_values.dtype
        )
    return jax.nn.softmax(q_values / soft_temperature, axis=-1)


def _default_tolerance(dtype) -> float:
    # Near float32's resolution successive sweeps stop shrinking; 1e-6 relative
    # is well above that floor and far below anything a likelihood can see.
    return 1e-10 if jnp.finfo(dtype).bits == 64 else 1e-6


class _Config(NamedTuple):
    kind: str
    soft_temperature: float
    tolerance: float
    max_iterations: int
    adjoint: str
    solver: str = "value_iteration"


def _sweep(config: _Config, values, reward_sa, mdp: MDP):
    return backup(bellman_q(mdp, reward_sa, values), config.kind, config.soft_temperature)


def _contract(config: _Config, update, start):
    """Iterate ``x <- update(x)`` from ``start`` until successive iterates differ by at
    most ``tolerance * max(1, max|x|)`` or ``max_iterations`` is reached.

    Returns:
        ``(x, number of updates)``.
    """

    def keep_going(carry):
        _, change, scale, i = carry
        return (change > config.tolerance * jnp.maximum(1.0, scale)) & (i < config.max_iterations)

    def step(carry):
        x, _, _, i = carry
        new = update(x)
        return new, jnp.max(jnp.abs(new - x)), jnp.max(jnp.abs(new)), i + 1

    inf = jnp.asarray(jnp.inf, start.dtype)
    zero = jnp.zeros((), start.dtype)
    x, _, _, i = lax.while_loop(keep_going, step, (start, inf, zero, jnp.int32(0)))
    return x, i


def _iterate(config: _Config, reward_sa, mdp: MDP, values_init):
    return _contract(config, lambda v: _sweep(config, v, reward_sa, mdp), values_init)


def _policy_iterate(config: _Config, reward_sa, mdp: MDP, values_init):
    """Howard's policy iteration from the greedy policy of ``values_init``.

    Exact policy evaluation (a dense solve) replaces the ~log(tol)/log(gamma) sweeps
    of value iteration by a handful of solves: cheaper on small and medium MDPs.
    """
    start = jnp.argmax(bellman_q(mdp, reward_sa, values_init), axis=-1).astype(jnp.int32)
    _, values, _, evaluations = policy_iteration(
        mdp, reward_sa, start, max_iterations=config.max_iterations
    )
    return values, evaluations


def _solve(config: _Config, reward_sa, mdp: MDP, values_init):
    if config.solver == "policy_iteration":
        return _policy_iterate(config, reward_sa, mdp, values_init)
    return _iterate(config, reward_sa, mdp, values_init)


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _fixed_point(config: _Config, reward_sa, mdp: MDP, values_init):
    return _solve(config, reward_sa, mdp, values_init)


def _fixed_point_fwd(config, reward_sa, mdp, values_init):
    values, i = _solve(config, reward_sa, mdp, values_init)
    return (values, i), (values, reward_sa, mdp)


def _adjoint_direct(config, values, reward_sa, mdp, cotangent):
    policy = backup_policy(bellman_q(mdp, reward_sa, values), config.kind, config.soft_temperature)
    jacobian = mdp.discount * mdp.policy_transitions(policy)  # dT/dV = gamma P_pi
    identity = jnp.eye(values.shape[0], dtype=values.dtype)
    return jnp.linalg.solve((identity - jacobian).T, cotangent)


def _adjoint_neumann(config, values, reward_sa, mdp, cotangent):
    # u = g + (dT/dV)^T u, a contraction of modulus gamma: the same rate as the
    # forward pass, at the cost of one transposed sweep per iteration.
    _, vjp_values = jax.vjp(lambda v: _sweep(config, v, reward_sa, mdp), values)
    u, _ = _contract(config, lambda u: cotangent + vjp_values(u)[0], cotangent)
    return u


def _adjoint_bicgstab(config, values, reward_sa, mdp, cotangent):
    """BiCGSTAB on ``(I - dT/dV)^T u = g``, then the Neumann contraction from its answer.

    A Krylov method is not held to the contraction's rate ``gamma`` (on a 900-state
    gridworld with ``gamma = 0.95`` it met the tolerance several times sooner than the
    ~220 transposed sweeps). The contraction after it checks the answer by the same
    stopping rule as ``"neumann"`` (one or two sweeps where BiCGSTAB converged) and
    finishes it where BiCGSTAB broke down, so the gradient is never worse.
    """
    _, vjp_values = jax.vjp(lambda v: _sweep(config, v, reward_sa, mdp), values)

    def operator(u):
        return u - vjp_values(u)[0]

    maxiter = min(config.max_iterations, BICGSTAB_MAX_ITERATIONS)
    guess, _ = jax.scipy.sparse.linalg.bicgstab(
        operator, cotangent, tol=config.tolerance, atol=0.0, maxiter=maxiter
    )
    # a breakdown (a zero inner product) leaves NaNs: start the contraction afresh
    guess = jnp.where(jnp.all(jnp.isfinite(guess)), guess, cotangent)
    u, _ = _contract(config, lambda u: cotangent + vjp_values(u)[0], guess)
    return u


def _fixed_point_bwd(config, residuals, cotangents):
    values, reward_sa, mdp = residuals
    cotangent_values, _ = cotangents
    if config.adjoint == "direct":
        u = _adjoint_direct(config, values, reward_sa, mdp, cotangent_values)
    elif config.adjoint == "bicgstab":
        u = _adjoint_bicgstab(config, values, reward_sa, mdp, cotangent_values)
    else:
        u = _adjoint_neumann(config, values, reward_sa, mdp, cotangent_values)
    _, vjp_params = jax.vjp(lambda r, m: _sweep(config, values, r, m), reward_sa, mdp)
    reward_bar, mdp_bar = vjp_params(u)
    return reward_bar, mdp_bar, jnp.zeros_like(values)


_fixed_point.defvjp(_fixed_point_fwd, _fixed_point_bwd)


def _check_concrete_reward(reward) -> None:
    """Reject NaN or infinite rewards before tracing (tracers are checked by nobody)."""
    if isinstance(reward, jax.core.Tracer):
        return
    values = np.asarray(reward)
    if not np.all(np.isfinite(values)):
        index = tuple(int(i) for i in np.argwhere(~np.isfinite(values))[0])
        raise ValueError(f"reward{list(index)} is not finite ({values[index]})")


def value_iteration(
    mdp: MDP,
    reward,
    *,
    backup_kind: str = "hard",
    soft_temperature: float = 1.0,
    tolerance: float | None = None,
    max_iterations: int = 10_000,
    values_init=None,
    adjoint: str = "auto",
    solver: str = "value_iteration",
) -> Solution:
    """Solve Eq. 3 by value iteration, differentiably in the reward.

    Args:
        mdp: the world model.
        reward: ``[S]`` state reward or ``[S, A]`` state-action reward.
        backup_kind: ``"hard"`` (the paper's max) or ``"soft"`` (log-sum-exp).
        soft_temperature: ``tau`` of the soft backup.
        tolerance: stop when successive sweeps differ by at most
            ``tolerance * max(1, max|V|)``; default 1e-6 (float32) or 1e-10 (float64).
        max_iterations: cap on the number of sweeps; ``Solution.converged`` tells
            whether the tolerance was met before it.
        values_init: ``[S]`` warm start (zeros by default). It changes the cost, not
            the answer.
        adjoint: how the backward pass solves ``(I - gamma P_pi)^T u = g``:
            ``"direct"`` (dense LU), ``"neumann"`` (fixed-point iteration, for large
            sparse MDPs), ``"bicgstab"`` (a Krylov solve on the transposed sweep, then
            the fixed-point iteration from its answer: the same stopping rule, fewer
            sweeps on large MDPs) or ``"auto"`` (direct up to 256 states, else neumann).
        solver: the forward pass: ``"value_iteration"`` (sweeps to the tolerance) or
            ``"policy_iteration"`` (hard backup only: Howard's iteration with exact,
            dense policy evaluation, started from the greedy policy of
            ``values_init``; ``num_iterations`` then counts evaluations). The
            gradient is the same implicit one either way.

    Returns:
        a :class:`Solution`.
    """
    if backup_kind not in ("hard", "soft"):
        raise ValueError(f"backup_kind must be 'hard' or 'soft', got {backup_kind!r}")
    if adjoint == "auto":
        adjoint = "direct" if mdp.num_states <= DIRECT_ADJOINT_MAX_STATES else "neumann"
    if adjoint not in ADJOINTS:
        raise ValueError(f"adjoint must be one of {ADJOINTS}, got {adjoint!r}")
    if not soft_temperature > 0:
        raise ValueError(f"soft_temperature must be positive, got {soft_temperature}")
    if solver not in ("value_iteration", "policy_iteration"):
        raise ValueError(f"solver must be 'value_iteration' or 'policy_iteration', got {solver!r}")
    if solver == "policy_iteration" and backup_kind != "hard":
        raise ValueError("solver='policy_iteration' solves the hard (max) backup only")
    _check_concrete_reward(reward)
    reward_sa = state_action_reward(reward, mdp.num_actions)
    if reward_sa.shape != (mdp.num_states, mdp.num_actions):
        raise ValueError(
            f"reward must be [S]={mdp.num_states} or [S, A]=({mdp.num_states}, "
            f"{mdp.num_actions}), got shape {tuple(jnp.shape(reward))}"
        )
    dtype = jnp.result_type(reward_sa.dtype, mdp.probs.dtype)
    reward_sa = reward_sa.astype(dtype)
    if tolerance is None:
        tolerance = _default_tolerance(dtype)
    config = _Config(
        backup_kind, float(soft_temperature), float(tolerance), int(max_iterations), adjoint, solver
    )
    if values_init is None:
        values_init = jnp.zeros(mdp.num_states, dtype)
    values, num_iterations = _fixed_point(config, reward_sa, mdp, jnp.asarray(values_init, dtype))
    q_values = bellman_q(mdp, reward_sa, values)
    residual = lax.stop_gradient(
        jnp.max(jnp.abs(backup(q_values, backup_kind, soft_temperature) - values))
    )
    scale = lax.stop_gradient(jnp.maximum(1.0, jnp.max(jnp.abs(values))))
    # One sweep after stopping contracts the last change by gamma, so the residual
    # is within tolerance exactly when the loop stopped on the tolerance.
    converged = residual <= tolerance * scale
    return Solution(values, q_values, num_iterations, residual, converged)


def value_jacobian(
    mdp: MDP,
    reward_of,
    theta,
    values,
    *,
    backup_kind: str = "hard",
    soft_temperature: float = 1.0,
    tolerance: float | None = None,
    max_iterations: int = 10_000,
    **_solver_options,
) -> jax.Array:
    """``[S, *P]`` Jacobian ``dV/dtheta`` of the optimal values, by forward tangents.

    At a fixed point ``V = T(V, r(theta))`` the tangent of parameter ``p`` solves
    ``x = dT/dr . dr/dtheta_p + (dT/dV) x``, a contraction of modulus ``gamma`` that
    costs one Jacobian-vector sweep per iteration and holds ``[S]``: ``P`` of them,
    vmapped. A reverse-mode Jacobian (``jax.jacrev``) runs one adjoint solve per state
    instead and holds ``[S, S]`` cotangents: at 10,000 states it filled 20 GB.

    Args:
        mdp: the world model.
        reward_of: ``theta -> [S]`` or ``[S, A]`` reward (differentiable).
        theta: ``[*P]`` parameters; values: ``[S]`` the optimal values of their reward.
        backup_kind, soft_temperature, tolerance, max_iterations: as in
            :func:`value_iteration` (other solver options are accepted and unused: the
            tangent is the same whichever solver found ``values``).

    Returns:
        ``[S, *P]``, each column to the tolerance of :func:`value_iteration`.
    """
    theta = jnp.asarray(theta)
    dtype = jnp.result_type(values.dtype, mdp.probs.dtype)

    def reward_sa_of(t):
        return state_action_reward(reward_of(t), mdp.num_actions).astype(dtype)

    if tolerance is None:
        tolerance = _default_tolerance(dtype)
    config = _Config(
        backup_kind, float(soft_temperature), float(tolerance), int(max_iterations), "neumann"
    )
    reward_sa = reward_sa_of(theta)
    basis = jnp.eye(theta.size, dtype=theta.dtype).reshape((theta.size,) + theta.shape)

    def column(direction):
        reward_dot = jax.jvp(reward_sa_of, (theta,), (direction,))[1]
        source = jax.jvp(lambda r: _sweep(config, values, r, mdp), (reward_sa,), (reward_dot,))[1]

        def update(x):
            return source + jax.jvp(lambda v: _sweep(config, v, reward_sa, mdp), (values,), (x,))[1]

        return _contract(config, update, source)[0]

    columns = jax.vmap(column)(basis)  # [P, S]
    return jnp.moveaxis(columns, 0, -1).reshape(values.shape + theta.shape)


def policy_evaluation(mdp: MDP, reward, policy):
    """Exact ``V^pi = (I - gamma P_pi)^{-1} r_pi`` by a dense linear solve.

    Args:
        mdp: the world model.
        reward: ``[S]`` or ``[S, A]``.
        policy: ``[S, A]`` action probabilities (one-hot for a deterministic policy).

    Returns:
        ``[S]`` values of following ``policy``.
    """
    reward_sa = state_action_reward(reward, mdp.num_actions)
    reward_pi = jnp.sum(policy * reward_sa, axis=-1)
    identity = jnp.eye(mdp.num_states, dtype=reward_pi.dtype)
    return jnp.linalg.solve(identity - mdp.discount * mdp.policy_transitions(policy), reward_pi)


def policy_iteration(mdp: MDP, reward, policy_init=None, *, max_iterations: int = 1000):
    """Howard's policy iteration from ``policy_init`` (greedy on ``r`` if omitted).

    Starting from a good policy (as PolicyWalk does with the current policy) it
    usually stops after one or two evaluations.

    Args:
        mdp: the world model.
        reward: ``[S]`` or ``[S, A]``.
        policy_init: ``[S]`` integer actions.

    Returns:
        ``(policy [S] int, values [S], q_values [S, A], num_evaluations)``.
    """
    reward_sa = state_action_reward(reward, mdp.num_actions)
    if policy_init is None:
        policy_init = jnp.argmax(reward_sa, axis=-1)
    eye_a = jnp.eye(mdp.num_actions, dtype=reward_sa.dtype)

    def evaluate(policy):
        values = policy_evaluation(mdp, reward_sa, eye_a[policy])
        return values, bellman_q(mdp, reward_sa, values)

    def improve(policy, q_values):
        # Keep the current action unless another is strictly better: avoids cycling
        # between tied actions.
        best = jnp.argmax(q_values, axis=-1).astype(policy.dtype)
        current = jnp.take_along_axis(q_values, policy[:, None], axis=-1)[:, 0]
        # a few ulps: float32 rounding of exact ties must not count as an improvement
        eps = jnp.finfo(q_values.dtype).eps
        margin = 64 * eps * jnp.maximum(1.0, jnp.max(jnp.abs(q_values)))
        better = jnp.max(q_values, axis=-1) > current + margin
        return jnp.where(better, best, policy)

    def keep_going(carry):
        _, _, _, changed, i = carry
        return changed & (i < max_iterations)

    def step(carry):
        policy, _, _, _, i = carry
        values, q_values = evaluate(policy)
        new = improve(policy, q_values)
        return new, values, q_values, jnp.any(new != policy), i + 1

    policy_init = jnp.asarray(policy_init, jnp.int32)
    values0 = jnp.zeros(mdp.num_states, reward_sa.dtype)
    carry = (policy_init, values0, reward_sa, jnp.bool_(True), jnp.int32(0))
    policy, values, q_values, _, i = lax.while_loop(keep_going, step, carry)
    return policy, values, q_values, i


def optimal_actions(q_values, atol: float = 1e-6):
    """``[S, A]`` boolean mask of the actions within ``atol`` of the best (ties kept)."""
    q_values = jnp.asarray(q_values)
    return q_values >= jnp.max(q_values, axis=-1, keepdims=True) - atol
