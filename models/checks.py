"""Argument checks shared by the models, the samplers and the experiments.

Each raises ``ValueError`` naming the argument, before any JAX tracing.
"""

from __future__ import annotations

import numpy as np

__all__ = ["check_count", "check_seed", "prng_key", "device_array"]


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


def prng_key(seed: int):
    """``jax.random.key(seed)`` without running a program.

    ``jax.random.key`` compiles and runs a small program (about 25 ms in a fresh process,
    where nothing is compiled yet); the default threefry key of a seed below ``2**31`` is
    the key data ``(0, seed)``, which :func:`jax.random.wrap_key_data` wraps as it is.
    """
    import jax

    if jax.config.jax_default_prng_impl == "threefry2x32" and 0 <= seed < 2**31:
        return jax.random.wrap_key_data(np.array([0, seed], np.uint32))
    return jax.random.key(seed)


def device_array(value, dtype=None):
    """``jnp.asarray(value, dtype)`` that runs no program for a NumPy value.

    ``jnp.asarray`` of a host array runs a small conversion program, compiled on its
    first use in a process (5 to 25 ms each); converting on the host and copying the
    result to the device does not. A tracer goes through ``jnp.asarray``, and a JAX
    array of the dtype asked for is returned as it is.
    """
    import jax
    import jax.numpy as jnp

    if isinstance(value, jax.core.Tracer):
        return jnp.asarray(value, dtype)
    if isinstance(value, jax.Array) and (dtype is None or value.dtype == jnp.dtype(dtype)):
        return value
    host = np.asarray(value)
    target = jax.dtypes.canonicalize_dtype(host.dtype if dtype is None else dtype)
    return jax.device_put(host.astype(target, copy=False))
