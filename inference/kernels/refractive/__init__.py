"""RefractiveNUTS: NUTS in value space, refracted at the greedy policy's boundaries.

:mod:`~inference.kernels.refractive.refraction` holds the piecewise-smooth target and
the refractive leapfrog step, :mod:`~inference.kernels.refractive.tree` the NUTS tree
builder that carries the integrator's own state, and
:mod:`~inference.kernels.refractive.sampler` the kernel and its chains.
"""
