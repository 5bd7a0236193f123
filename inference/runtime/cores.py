"""Let parallel MCMC chains use the CPU cores."""

from __future__ import annotations

import os

import numpyro

__all__ = ["use_cpu_cores", "single_threaded_blas"]

_controller = None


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


def single_threaded_blas():
    """A context in which the loaded BLAS libraries run on one thread each.

    JAX's CPU linear algebra (``inv``, ``slogdet``, ``cholesky``, ``eigh``) calls
    LAPACK from the OpenBLAS that NumPy and SciPy ship. After each call OpenBLAS's
    worker threads spin, waiting for more work: a chain that calls LAPACK once per
    transition then keeps a second core busy, and two chains on two CPU devices run
    no faster than one after the other (measured with ``RefractiveNUTS`` at 145
    states: 0.92 s for 20,696 leaves in parallel, 0.57 s with one BLAS thread). XLA
    already gives each chain its own core; the matrices here are small, so one BLAS
    thread loses nothing. The limits are restored on leaving (``threadpoolctl``).
    """
    global _controller
    if _controller is None:  # inspects the loaded libraries: once per process
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")
