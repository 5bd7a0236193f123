"""A NumPyro distribution as a pytree whose leaves come in the order of their names.

NumPyro flattens a distribution in the iteration order of a ``set`` of its field
names (``Distribution.gather_pytree_data_fields``). A set of strings iterates in the
order of their hashes, and Python salts string hashes per process
(``PYTHONHASHSEED``). Within a process the order is fixed, so JAX's in-memory cache
is unaffected. But a program that takes a ``Normal(loc, scale)`` prior as an argument
receives ``(loc, scale)`` in one process and ``(scale, loc)`` in the next. These are
two different programs, so the persistent compilation cache
(:mod:`inference.runtime.compilation_cache`) misses about every other process. Sorting by
name gives every process the same program.
"""

from __future__ import annotations

import jax
import numpyro.distributions as dist

__all__ = ["SortedLeaves"]


def _wrap(child):
    return SortedLeaves(child) if isinstance(child, dist.Distribution) else child


def _unwrap(child):
    return child.distribution if isinstance(child, SortedLeaves) else child


@jax.tree_util.register_pytree_node_class
class SortedLeaves:
    """Holds ``distribution`` (or ``None``); flattens its fields sorted by name.

    Distributions nested in it (``Independent``'s base, ``ExpandedDistribution``'s)
    are flattened the same way.
    """

    def __init__(self, distribution: dist.Distribution | None):
        self.distribution = distribution

    def tree_flatten(self):
        d = self.distribution
        if d is None:
            return (), None
        data, aux = d.tree_flatten()
        names = type(d).gather_pytree_data_fields()  # the order of ``data``
        order = tuple(sorted(range(len(names)), key=names.__getitem__))
        return tuple(_wrap(data[i]) for i in order), (type(d), aux, order)

    @classmethod
    def tree_unflatten(cls, aux, children):
        if aux is None:
            return cls(None)
        kind, inner_aux, order = aux
        data = [None] * len(order)
        for position, child in zip(order, children, strict=True):
            data[position] = _unwrap(child)
        return cls(kind.tree_unflatten(inner_aux, tuple(data)))
