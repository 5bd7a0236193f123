"""Argument checks shared by the models, the samplers and the experiments.

Each raises ``ValueError`` naming the argument, before any JAX tracing.
"""

from __future__ import annotations

import numpy as np

__all__ = ["check_count", "check_seed"]


def check_count(name: str, value, minimum: int = 1) -> int:
    """``value`` as an ``int``, checked to be an integer ``>= minimum`` (``bool`` is not)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_seed(seed, name: str = "seed") -> int:
    """A PRNG seed: a non-negative integer."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {seed!r}")
    return int(seed)
