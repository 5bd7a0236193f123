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
        aux_names = type(d).gather_pytree_aux_fields()  # the order of ``aux``: a set's too
        # both in the order of the names, so that the aux data, like the leaves, is the
        # same in every process (the program store's key hashes it)
        children = tuple(_wrap(data[i]) for i in _by_name(names))
        return children, (type(d), tuple(aux[i] for i in _by_name(aux_names)))

    @classmethod
    def tree_unflatten(cls, aux, children):
        if aux is None:
            return cls(None)
        kind, sorted_aux = aux
        names = kind.gather_pytree_data_fields()
        aux_names = kind.gather_pytree_aux_fields()
        data = _in_order(names, [_unwrap(child) for child in children])
        return cls(kind.tree_unflatten(_in_order(aux_names, sorted_aux), data))


def _by_name(names: tuple[str, ...]) -> tuple[int, ...]:
    """The positions of ``names`` in the order of the names."""
    return tuple(sorted(range(len(names)), key=names.__getitem__))


def _in_order(names: tuple[str, ...], sorted_values) -> tuple:
    """Values given in the order of the sorted ``names``, in the order of ``names``."""
    values = [None] * len(names)
    for position, value in zip(_by_name(names), sorted_values, strict=True):
        values[position] = value
    return tuple(values)
