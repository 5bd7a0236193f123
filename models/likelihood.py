"""The Boltzmann-rational demonstrator: ``L_r(x, a) = softmax_a(eta * Q_r(x, a))``."""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["boltzmann_log_policy", "pointwise_log_likelihood", "log_likelihood"]


def boltzmann_log_policy(q_values, eta):
    """``log L_r(x, a) = eta Q(x, a) - logsumexp_b eta Q(x, b)``, stable for large ``eta``.

    Args:
        q_values: ``[S, A]``.
        eta: scalar confidence.

    Returns:
        ``[S, A]`` log action probabilities.
    """
    return jax.nn.log_softmax(eta * q_values, axis=-1)


def pointwise_log_likelihood(q_values, eta, states, actions):
    """``log L_r(x_i, a_i)`` for each pair of the demonstration.

    Args:
        q_values: ``[S, A]``.
        eta: scalar.
        states, actions: ``[n]`` integer arrays.

    Returns:
        ``[n]``.
    """
    return boltzmann_log_policy(q_values, eta)[states, actions]


def log_likelihood(q_values, eta, states, actions):
    """``log L_r(H) = sum_i log L_r(x_i, a_i)``."""
    return jnp.sum(pointwise_log_likelihood(q_values, eta, states, actions))
