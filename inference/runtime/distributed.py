"""Batches of independent fits over the devices of several processes.

JAX's multi-process runtime (:func:`jax.distributed.initialize`) joins processes --
on one machine or on several hosts -- into one program: every process runs the same
script, and ``jax.devices()`` lists the devices of all of them. :func:`run_batched`
puts the leading (batch) axis of its arguments on a mesh of those devices, so each
process computes only its own contiguous block of the batch, and hands every process
the whole result in the batch's order. :func:`inference.fit_batch` runs through it,
and so can any other batch of independent computations (e.g. the many fits of a
simulation-based calibration):

.. code-block:: python

    from inference.runtime import distributed

    distributed.initialize()  # first, before JAX starts; reads SLURM_* or its arguments
    # batch_fn(plan, problem, demonstrations, keys): a vmap over the demonstrations
    draws = distributed.run_batched(batch_fn, (demonstrations, keys), (problem,), (plan,))

The rule for a batch that does not divide: it is padded to a multiple of the number
of devices (over all processes) with copies of its last item, and their results are
dropped (:func:`padded_size`, :func:`process_block`). Per-item random keys must be made
from the seed *before* the batch is split, as :func:`inference.fit_batch` does, so the
results do not depend on the number of processes or devices.

On CPU the processes exchange data with Gloo collectives over TCP
(``jax_cpu_collectives_implementation``, set here unless already chosen).
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable, Sequence
from functools import partial
from typing import NamedTuple

import jax
import numpy as np

__all__ = [
    "Processes",
    "initialize",
    "global_devices",
    "padded_size",
    "process_block",
    "run_batched",
    "PROCESS_COUNT_VARIABLES",
    "PROCESS_ID_VARIABLES",
    "COORDINATOR_VARIABLE",
]

#: environment variables read, in this order, for the number of processes
PROCESS_COUNT_VARIABLES = ("SOCIALLEARNING_NUM_PROCESSES", "SLURM_NTASKS")
#: environment variables read, in this order, for this process's index
PROCESS_ID_VARIABLES = ("SOCIALLEARNING_PROCESS_ID", "SLURM_PROCID")
#: environment variable of the coordinator's ``host:port`` (JAX's own name)
COORDINATOR_VARIABLE = "JAX_COORDINATOR_ADDRESS"


class Processes(NamedTuple):
    """Where this process stands among the processes of one run."""

    process_id: int
    """This process's index, ``0 <= process_id < num_processes``."""
    num_processes: int
    """The number of processes of the run (1 without :func:`jax.distributed`)."""


def _from_environment(names: Sequence[str]) -> tuple[str, str] | None:
    for name in names:
        if os.environ.get(name, "").strip():
            return name, os.environ[name].strip()
    return None


def _count(name: str, value, minimum: int) -> int:
    if isinstance(value, str):
        try:
            value = int(value)
        except ValueError:
            raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_address(address: str) -> str:
    host, _, port = str(address).rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator_address must be 'host:port', got {address!r}")
    return address


def _slurm_finds_coordinator() -> bool:
    # JAX derives the coordinator (the step's first node) from these in a SLURM job step
    return all(os.environ.get(v) for v in ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_LOCALID"))


def initialize(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    *,
    timeout_s: int = 300,
) -> Processes:
    """Join the other processes of this run (:func:`jax.distributed.initialize`).

    Call it at the top of the script, before anything touches a JAX device. Each
    argument left out is read from the environment: ``coordinator_address`` from
    ``JAX_COORDINATOR_ADDRESS``; ``num_processes`` from
    ``SOCIALLEARNING_NUM_PROCESSES``, else ``SLURM_NTASKS``; ``process_id`` from
    ``SOCIALLEARNING_PROCESS_ID``, else ``SLURM_PROCID``. In a SLURM job step JAX
    finds the coordinator itself (the first node of the step; port from the job id,
    or ``JAX_COORDINATOR_PORT``). With one process (nothing set, or a count of 1)
    nothing is initialised and the run is an ordinary single-process one.

    Args:
        coordinator_address: ``host:port`` of process 0, where it serves the others
            (the same on every process).
        num_processes: the number of processes.
        process_id: this process's index in ``0 .. num_processes - 1``.
        timeout_s: seconds to wait for every process to join; then JAX aborts the
            process.

    Returns:
        this process's :class:`Processes`.
    """
    sources = {}
    if num_processes is None and (found := _from_environment(PROCESS_COUNT_VARIABLES)):
        sources["num_processes"], num_processes = found
    if process_id is None and (found := _from_environment(PROCESS_ID_VARIABLES)):
        sources["process_id"], process_id = found
    if coordinator_address is None and os.environ.get(COORDINATOR_VARIABLE, "").strip():
        sources["coordinator_address"] = COORDINATOR_VARIABLE
        coordinator_address = os.environ[COORDINATOR_VARIABLE].strip()

    def named(argument: str) -> str:
        return f"{argument} (from {sources[argument]})" if argument in sources else argument

    timeout_s = _count("timeout_s", timeout_s, 1)
    if num_processes is None:
        if process_id is not None or coordinator_address is not None:
            raise ValueError(
                "num_processes is missing: give it, or set one of "
                f"{', '.join(PROCESS_COUNT_VARIABLES)}"
            )
        num_processes = 1
    num_processes = _count(named("num_processes"), num_processes, 1)
    if process_id is None:
        if num_processes > 1:
            raise ValueError(
                f"process_id is missing for a run of {num_processes} processes: give it, "
                f"or set one of {', '.join(PROCESS_ID_VARIABLES)}"
            )
        process_id = 0
    process_id = _count(named("process_id"), process_id, 0)
    if process_id >= num_processes:
        raise ValueError(
            f"{named('process_id')} must be below num_processes = {num_processes}, got {process_id}"
        )
    if coordinator_address is not None:
        _check_address(coordinator_address)
    elif num_processes > 1 and not _slurm_finds_coordinator():
        raise ValueError(
            f"a run of {num_processes} processes needs coordinator_address "
            f"(or {COORDINATOR_VARIABLE}): the 'host:port' of process 0"
        )
    if jax.distributed.is_initialized():
        raise RuntimeError("jax.distributed is already initialised in this process")
    if num_processes == 1:
        return Processes(0, 1)
    if jax.config.jax_cpu_collectives_implementation is None:
        # without it CPU devices of different processes cannot exchange data
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address,
        num_processes,
        process_id,
        initialization_timeout=timeout_s,
    )
    return Processes(jax.process_index(), jax.process_count())


def global_devices() -> list[jax.Device]:
    """Every process's devices, process by process: each process's block is contiguous."""
    return sorted(jax.devices(), key=lambda d: (d.process_index, d.id))


def padded_size(batch: int, num_devices: int) -> int:
    """The batch size after padding: the next multiple of ``num_devices``."""
    batch = _count("batch", batch, 1)
    num_devices = _count("num_devices", num_devices, 1)
    return -(-batch // num_devices) * num_devices


def process_block(batch: int, devices_per_process: Sequence[int], process_id: int) -> range:
    """The items of a batch of ``batch`` that process ``process_id`` computes.

    Args:
        batch: the number of items, ``B``.
        devices_per_process: how many devices of the mesh each process has, in order.
        process_id: the process asked about.

    Returns:
        a contiguous range of indices into the padded batch (indices ``>= B`` are
        copies of the last item, computed and dropped); the ranges of all processes
        cover ``0 .. padded_size(B, sum(devices_per_process)) - 1`` in order.
    """
    counts = [_count("devices_per_process", n, 0) for n in devices_per_process]
    if not 0 <= _count("process_id", process_id, 0) < len(counts):
        raise ValueError(f"process_id must be below {len(counts)}, got {process_id}")
    per_device = padded_size(batch, sum(counts)) // sum(counts)
    start = per_device * sum(counts[:process_id])
    return range(start, start + per_device * counts[process_id])


def _check_devices(devices) -> list:
    devices = list(global_devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices is empty: give at least one device")
    if len(set(devices)) != len(devices):
        raise ValueError(f"devices has repeats: {devices}")
    return devices


def _batch_size(batched) -> int:
    sizes = {np.shape(leaf)[0] if np.ndim(leaf) else None for leaf in jax.tree.leaves(batched)}
    if not sizes:
        raise ValueError("run_batched needs at least one batched array")
    if None in sizes or len(sizes) != 1:
        raise ValueError(
            f"every batched array needs the same leading (batch) axis, got sizes {sizes}"
        )
    size = sizes.pop()
    if size == 0:
        raise ValueError("the batch is empty")
    return size


def _fingerprint(trees) -> int:
    """A checksum of the values, dtypes and shapes of a pytree's leaves."""
    # (not of reprs of the structure, which may hold addresses of objects)
    checksums = []
    for leaf in jax.tree.leaves(trees):
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        leaf = np.ascontiguousarray(leaf)
        checksums.append(zlib.crc32(f"{leaf.dtype}{leaf.shape}".encode() + leaf.tobytes()))
    # sorted: some pytrees (NumPyro's distributions) order their leaves by string hashes,
    # which differ between processes
    return zlib.crc32(np.sort(np.array(checksums, dtype=np.uint32)).tobytes())


def _check_same_everywhere(trees) -> None:
    """``ValueError`` unless every process passed the same values (one small all-gather)."""
    from jax.experimental import multihost_utils

    mine = np.array([_fingerprint(trees)], dtype=np.uint32)
    everyone = np.asarray(multihost_utils.process_allgather(mine)).ravel()
    if np.any(everyone != everyone[0]):
        differ = [p for p, c in enumerate(everyone) if c != everyone[0]]
        raise ValueError(
            f"every process must pass the same batch and shared arguments; processes "
            f"{differ} differ from process 0 (e.g. another seed, or another list of "
            "demonstrations)"
        )


def _gather(x: jax.Array, batch: int) -> np.ndarray:
    if not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        # every process receives the blocks of all the others (Gloo on CPU)
        x = multihost_utils.process_allgather(x, tiled=True)
    return np.asarray(x)[:batch]


@partial(jax.jit, static_argnums=(0, 1, 2))
def _on_mesh(compute: Callable, static: tuple, mesh, shared: tuple, batched: tuple):
    from jax.sharding import PartitionSpec

    def block(shared, batched):
        return compute(*static, *shared, *batched)

    # shard_map, not a sharded jit: each device runs the batch function on its own
    # block alone. Partitioned by XLA instead, the batched while-loops (value
    # iteration, the optimiser) would stop only when every device's items had
    # converged, with an all-reduce over all processes at each iteration. No check of
    # values varying over the mesh (check_vma): the loops of value iteration start
    # from constants, which it refuses, and no value here crosses devices anyway.
    in_specs = (PartitionSpec(), PartitionSpec("batch"))
    out_specs = PartitionSpec("batch")
    on_blocks = jax.shard_map(
        block, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False
    )
    return on_blocks(shared, batched)


def run_batched(
    compute: Callable,
    batched: tuple,
    shared: tuple = (),
    static: tuple = (),
    *,
    devices: Sequence[jax.Device] | None = None,
):
    """``compute(*static, *shared, *batched)``, the batch split over every process's devices.

    Every process must call it with the same arguments (each process builds the
    whole batch, which is cheap for demonstrations and keys, and puts only its own
    block on its devices); a checksum exchanged before the run checks that they do.
    The program is compiled once per ``compute``, ``static``, device mesh and
    argument shapes.

    Args:
        compute: a batch function whose result item ``i`` depends only on item ``i``
            of the batched arguments, e.g. a ``jax.vmap`` of a fit; a module-level
            function (or a jitted one), so that it is the same object at each call.
        batched: a tuple of pytrees whose leaves share the leading batch axis
            ``[B, ...]`` (typed PRNG keys included).
        shared: a tuple of pytrees passed whole to every device (e.g. the problem),
            of host values or arrays not committed to a device.
        static: a tuple of hashable arguments fixed at compile time (e.g. sizes);
            give them here rather than through :func:`functools.partial`, whose new
            object at each call would compile the program again.
        devices: the mesh (default :func:`global_devices`, every device of every
            process); with devices of this process only, the whole batch is
            computed here.

    Returns:
        the pytree ``compute`` returns, as NumPy arrays ``[B, ...]`` in the batch's
        order, on every process; the padding of a batch that does not divide evenly
        over the devices is dropped.
    """
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    if not all(isinstance(a, tuple) for a in (batched, shared, static)):
        raise ValueError("batched, shared and static must be tuples of arguments of compute")
    devices = _check_devices(devices)
    batch = _batch_size(batched)
    padded = padded_size(batch, len(devices))
    mesh = Mesh(np.array(devices), ("batch",))
    local = all(d.process_index == jax.process_index() for d in devices)

    def pad(x):
        x = x if isinstance(x, jax.Array) else np.asarray(x)
        if padded == batch:
            return x
        xp = jax.numpy if isinstance(x, jax.Array) else np
        return xp.concatenate([x, xp.repeat(x[-1:], padded - batch, axis=0)])

    def place(x):
        sharding = NamedSharding(mesh, PartitionSpec("batch"))
        if local:
            return jax.device_put(x, sharding)
        # each process makes only its own devices' blocks of the (same) global value
        return jax.make_array_from_callback(np.shape(x), sharding, lambda index: x[index])

    if not local:
        _check_same_everywhere((batched, shared))
    batched = jax.tree.map(lambda x: place(pad(x)), batched)
    outputs = _on_mesh(compute, static, mesh, shared, batched)
    return jax.tree.map(lambda x: _gather(x, batch), outputs)
