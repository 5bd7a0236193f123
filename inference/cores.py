"""Let parallel MCMC chains use the CPU cores."""

from __future__ import annotations

import os

import numpyro

__all__ = ["use_cpu_cores"]


def use_cpu_cores(count: int | None = None) -> int:
    """Expose ``count`` CPU cores as XLA devices so chains run in parallel.

    Must run before JAX first touches a device (call it at the top of a script or
    notebook); later calls have no effect on an initialised backend.

    Returns:
        the number of devices asked for.
    """
    count = count or os.cpu_count() or 1
    numpyro.set_host_device_count(count)
    return count
