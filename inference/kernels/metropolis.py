"""The Metropolis accept step and the running acceptance mean, shared by MH and PolicyWalk."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import random

__all__ = ["metropolis_accept", "running_mean"]


def metropolis_accept(key, current, current_potential, proposal, proposal_potential):
    """Accept ``proposal`` with probability ``min(1, exp(U(current) - U(proposal)))``.

    For a symmetric proposal the Hastings ratio is the density ratio. A NaN ratio
    (a non-finite proposal) rejects; an infinite potential (outside the prior's
    support) has probability zero.

    Args:
        key: PRNG key.
        current, proposal: pytrees of the same structure (position and anything that
            travels with it, e.g. PolicyWalk's policy).
        current_potential, proposal_potential: scalars ``U = -log p``.

    Returns:
        ``(state, potential, accept_prob)``: the kept pytree, its potential, and the
        acceptance probability of the proposal.
    """
    log_ratio = current_potential - proposal_potential
    accept_prob = jnp.where(jnp.isnan(log_ratio), 0.0, jnp.minimum(1.0, jnp.exp(log_ratio)))
    accept = random.uniform(key) < accept_prob
    state, potential = jax.lax.cond(
        accept,
        lambda: (proposal, proposal_potential),
        lambda: (current, current_potential),
    )
    return state, potential, accept_prob


def running_mean(mean, value, i, num_warmup):
    """Running mean of ``value`` over iterations, restarted when sampling begins.

    Args:
        mean: the mean so far.
        value: the new value at iteration ``i`` (0-based, warm-up included).
        num_warmup: the number of warm-up iterations.
    """
    itr = i + 1
    n = jnp.where(i < num_warmup, itr, itr - num_warmup)
    return mean + (value - mean) / n
