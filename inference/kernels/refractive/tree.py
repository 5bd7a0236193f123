"""The multinomial NUTS trajectory, built iteratively, for integrators with a heavy state.

The same trajectory as NumPyro's ``build_tree`` (Hoffman & Gelman 2014; Betancourt
2017's multinomial sampling and generalised U-turn criterion; the iterative
construction with momentum checkpoints of Phan, Pradhan & Jankowiak 2019), with
one difference in what it stores. NumPyro keeps three copies of the position
``z`` in its tree (both ends and the proposal) and selects among them with
``cond`` at every leaf. The refractive integrator's position carries the region's
``[F, F]`` inverse Jacobian, so each such copy moves ``4 F^2`` bytes: at 145
states that is half the time of a leaf. Here only the two ends hold ``z``, the
end being extended is the loop's carry (updated in place), and the proposal is a
light projection of a leaf (``light(z)``: for the refractive integrator its
values and policy), selected with ``where``.

Leaves, weights, transitions and the U-turn checks follow the algorithm:

* a leaf's log weight is ``-(H_leaf - H_0)``; it diverges when that energy error
  exceeds ``max_delta_energy`` (NaN counts as divergent);
* inside a subtree the proposal moves to the new leaf with probability
  ``w_leaf / W_subtree`` (uniform progressive sampling); the tree moves to the new
  subtree's proposal with probability ``min(1, W_subtree / W_tree)`` unless the
  subtree turned or diverged (biased progressive sampling);
* a subtree of ``2^d`` leaves is checked for U-turns at every leaf, over each of
  its complete sub-subtrees that end there (their first momenta and momentum
  sums kept in ``d`` checkpoints), and the whole tree at every doubling:
  ``v_left . (rho - (p_left + p_right) / 2) <= 0`` or the same at the right,
  ``rho`` the momentum sum.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax, random

__all__ = ["Trajectory", "build_trajectory", "is_turning", "checkpoint_range"]


class Trajectory(NamedTuple):
    """A finished NUTS trajectory (the fields of NumPyro's ``TreeInfo`` a kernel reads)."""

    z_left: Any
    """The leftmost position (heavy)."""
    z_right: Any
    """The rightmost position (heavy)."""
    proposal: Any
    """``light(z)`` of the proposed leaf."""
    proposal_pe: jax.Array
    """Its potential energy."""
    proposal_grad: jax.Array
    """``[F]`` its potential's gradient."""
    depth: jax.Array
    """Doublings done."""
    turning: jax.Array
    diverging: jax.Array
    sum_accept_probs: jax.Array
    """Sum over the leaves of ``min(1, exp(-(H_leaf - H_0)))``."""
    num_proposals: jax.Array
    """Leaves built (integrator steps)."""


class _End(NamedTuple):
    z: Any
    r: jax.Array
    grad: jax.Array


class _Subtree(NamedTuple):
    end: _End  # the last leaf built, where the next one starts
    proposal: Any
    proposal_pe: jax.Array
    proposal_grad: jax.Array
    weight: jax.Array  # log of the summed leaf weights
    r_sum: jax.Array
    turning: jax.Array
    diverging: jax.Array
    sum_accept_probs: jax.Array
    num_proposals: jax.Array
    r_ckpts: jax.Array
    r_sum_ckpts: jax.Array
    key: jax.Array


def _apply(inverse_mass, vector):
    return inverse_mass @ vector if inverse_mass.ndim == 2 else inverse_mass * vector


def is_turning(inverse_mass, r_left, r_right, r_sum) -> jax.Array:
    """Betancourt's generalised U-turn criterion for momenta ``[F]`` and their sum."""
    rho = r_sum - 0.5 * (r_left + r_right)
    return (jnp.dot(_apply(inverse_mass, r_left), rho) <= 0) | (
        jnp.dot(_apply(inverse_mass, r_right), rho) <= 0
    )


def checkpoint_range(n):
    """``(i_min, i_max)``: the checkpoints to check at leaf ``n`` (0-based) of a subtree.

    ``i_max`` is the number of set bits of ``n >> 1``; the leaves ending a complete
    sub-subtree at ``n`` are as many as ``n``'s trailing set bits.
    """
    i_max = lax.population_count(n >> 1)
    trailing = lax.population_count(n & ~(n + 1))  # trailing ones of n
    return i_max - trailing + 1, i_max


def _iterative_turning(inverse_mass, r, r_sum, r_ckpts, r_sum_ckpts, i_min, i_max):
    def check(carry):
        i, _ = carry
        subtree_r_sum = r_sum - r_sum_ckpts[i] + r_ckpts[i]
        return i - 1, is_turning(inverse_mass, r_ckpts[i], r, subtree_r_sum)

    _, turning = lax.while_loop(
        lambda carry: (carry[0] >= i_min) & ~carry[1], check, (i_max, jnp.array(False))
    )
    return turning


def build_trajectory(
    update: Callable,
    light: Callable,
    z,
    r,
    potential_energy,
    grad,
    inverse_mass,
    step_size,
    key,
    *,
    max_tree_depth: int = 10,
    max_delta_energy: float = 1000.0,
) -> Trajectory:
    """One NUTS trajectory from ``(z, r)``.

    Args:
        update: ``update(step_size, inverse_mass, (z, r, pe, grad)) -> (z, r, pe, grad)``,
            a reversible volume-preserving step (negative ``step_size``: backwards).
        light: ``light(z)``, what of a position the proposal keeps (a pytree).
        z: the starting position.
        r: ``[F]`` the momentum.
        potential_energy: ``U(z)``.
        grad: ``[F]`` ``dU/dz`` (as the integrator defines it).
        inverse_mass: ``[F]`` or ``[F, F]``.
        step_size: the leapfrog step size.
        key: PRNG key.
        max_tree_depth: at most ``2**max_tree_depth - 1`` leaves.
        max_delta_energy: the energy error that counts as a divergence.
    """
    dtype = r.dtype
    energy_0 = potential_energy + 0.5 * jnp.dot(r, _apply(inverse_mass, r))
    size = r.shape[0]

    def leaf(end: _End, going_right):
        signed = jnp.where(going_right, step_size, -step_size)
        z_new, r_new, pe_new, grad_new = update(signed, inverse_mass, (end.z, end.r, 0.0, end.grad))
        delta = pe_new + 0.5 * jnp.dot(r_new, _apply(inverse_mass, r_new)) - energy_0
        delta = jnp.where(jnp.isnan(delta), jnp.inf, delta)
        accept = jnp.minimum(jnp.exp(-delta), 1.0)
        return _End(z_new, r_new, grad_new), pe_new, -delta, delta > max_delta_energy, accept

    def subtree(start: _End, depth, going_right, key) -> _Subtree:
        """Up to ``2^depth`` leaves from ``start``, stopping at a U-turn or divergence."""
        num_leaves = jnp.left_shift(jnp.array(1, jnp.int32), depth)
        first = _Subtree(
            start,
            light(start.z),
            jnp.zeros((), dtype),
            jnp.zeros_like(grad),
            jnp.array(-jnp.inf, dtype),
            jnp.zeros_like(r),
            jnp.array(False),
            jnp.array(False),
            jnp.zeros((), dtype),
            jnp.array(0, jnp.int32),
            jnp.zeros((max_tree_depth, size), dtype),
            jnp.zeros((max_tree_depth, size), dtype),
            key,
        )

        def more(tree: _Subtree):
            return (tree.num_proposals < num_leaves) & ~tree.turning & ~tree.diverging

        def grow(tree: _Subtree) -> _Subtree:
            key, transition_key = random.split(tree.key)
            end, pe, log_w, diverging, accept = leaf(tree.end, going_right)
            weight = jnp.logaddexp(tree.weight, log_w)
            # uniform progressive sampling inside a subtree (the first leaf: always)
            take = random.bernoulli(transition_key, jnp.exp(log_w - weight))
            proposal = jax.tree.map(
                lambda new, old: jnp.where(take, new, old), light(end.z), tree.proposal
            )
            r_sum = tree.r_sum + end.r
            n = tree.num_proposals
            i_min, i_max = checkpoint_range(n)
            even = n % 2 == 0
            r_ckpts = jnp.where(even, tree.r_ckpts.at[i_max].set(end.r), tree.r_ckpts)
            r_sum_ckpts = jnp.where(even, tree.r_sum_ckpts.at[i_max].set(r_sum), tree.r_sum_ckpts)
            turning = _iterative_turning(
                inverse_mass, end.r, r_sum, r_ckpts, r_sum_ckpts, i_min, i_max
            )
            return _Subtree(
                end,
                proposal,
                jnp.where(take, pe, tree.proposal_pe),
                jnp.where(take, end.grad, tree.proposal_grad),
                weight,
                r_sum,
                turning,
                diverging,
                tree.sum_accept_probs + accept,
                n + 1,
                r_ckpts,
                r_sum_ckpts,
                key,
            )

        return lax.while_loop(more, grow, first)

    class _Tree(NamedTuple):
        left: _End
        right: _End
        proposal: Any
        proposal_pe: jax.Array
        proposal_grad: jax.Array
        weight: jax.Array
        r_sum: jax.Array
        depth: jax.Array
        turning: jax.Array
        diverging: jax.Array
        sum_accept_probs: jax.Array
        num_proposals: jax.Array
        key: jax.Array

    start = _End(z, r, grad)
    tree = _Tree(
        start,
        start,
        light(z),
        jnp.asarray(potential_energy, dtype),
        grad,
        jnp.zeros((), dtype),  # the starting point's weight: exp(0)
        r,
        jnp.array(0, jnp.int32),
        jnp.array(False),
        jnp.array(False),
        jnp.zeros((), dtype),
        jnp.array(0, jnp.int32),
        key,
    )

    def keep_doubling(tree: _Tree):
        return (tree.depth < max_tree_depth) & ~tree.turning & ~tree.diverging

    def double(tree: _Tree) -> _Tree:
        key, direction_key, subtree_key, transition_key = random.split(tree.key, 4)
        going_right = random.bernoulli(direction_key)
        start = jax.tree.map(lambda a, b: jnp.where(going_right, a, b), tree.right, tree.left)
        new = subtree(start, tree.depth, going_right, subtree_key)
        # biased progressive sampling between the old tree and the new subtree
        stopped = new.turning | new.diverging
        probability = jnp.where(stopped, 0.0, jnp.minimum(1.0, jnp.exp(new.weight - tree.weight)))
        take = random.bernoulli(transition_key, probability)
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(take, x, y), a, b)  # noqa: E731
        left = jax.tree.map(lambda a, b: jnp.where(going_right, a, b), tree.left, new.end)
        right = jax.tree.map(lambda a, b: jnp.where(going_right, a, b), new.end, tree.right)
        r_sum = tree.r_sum + new.r_sum
        return _Tree(
            left,
            right,
            pick(new.proposal, tree.proposal),
            jnp.where(take, new.proposal_pe, tree.proposal_pe),
            jnp.where(take, new.proposal_grad, tree.proposal_grad),
            jnp.logaddexp(tree.weight, new.weight),
            r_sum,
            tree.depth + 1,
            new.turning | is_turning(inverse_mass, left.r, right.r, r_sum),
            new.diverging,
            tree.sum_accept_probs + new.sum_accept_probs,
            tree.num_proposals + new.num_proposals,
            key,
        )

    tree = lax.while_loop(keep_doubling, double, tree)
    return Trajectory(
        tree.left.z,
        tree.right.z,
        tree.proposal,
        tree.proposal_pe,
        tree.proposal_grad,
        tree.depth,
        tree.turning,
        tree.diverging,
        tree.sum_accept_probs,
        tree.num_proposals,
    )
