"""A fit's traced program kept on disk, so that a new process neither traces nor lowers it.

The persistent compilation cache (:mod:`inference.runtime.compilation_cache`) saves
the compiler's work, but its key is the lowered program, so a new process still traces
the fit's model, sampler and solver and lowers them before it can look the program up:
on the README's example about 1.1 of the 1.6 s a fit takes in a process that loads its
program from the cache. This store keeps the program as ``jax.export`` serialises it,
under a key computed without tracing (:func:`program_key`); a later process with the
same key deserialises it and calls it, and the compilation cache then supplies the
compiled program as before. The draws are the same to the last bit: the stored program
is the one the process would have traced.

The key is a SHA-256 of everything the program is a function of, other than its
arrays' values: the program's name, its static arguments (the sampler's plan), the
tree structure of its arguments with their auxiliary data, each array's shape and
dtype, the versions of JAX, jaxlib and NumPyro, the devices, the JAX settings that
change what is traced, and the source of :mod:`models` and :mod:`inference`. The
static parts are serialised by ``pickle`` (only to be hashed: nothing stored is ever
unpickled); a part that ``pickle`` cannot serialise, or that varies from one process
to the next, gives no key or another key, and the fit traces as it would without a
store. The store lives in the compilation cache's directory (``exported/``), is on
exactly when that cache is, and is checked as it is (owner-only entries).
"""

from __future__ import annotations

import functools
import hashlib
import io
import os
import pickle
import warnings
from pathlib import Path

import jax
import numpy as np

__all__ = ["call_program", "program_key", "store_directory", "STORE_SUBDIRECTORY"]

#: the store's directory inside the compilation cache's
STORE_SUBDIRECTORY = "exported"
#: bumped when what a stored entry holds changes
_FORMAT = 1

_loaded: dict = {}  # key -> (the jitted call of the stored program, its number of devices)


def store_directory() -> Path | None:
    """The store's directory: ``exported/`` in the compilation cache this process uses
    (:func:`inference.use_compilation_cache`), or ``None`` where there is none."""
    from inference.runtime.compilation_cache import compilation_cache_settings

    settings = compilation_cache_settings()
    if settings is None:
        return None
    return Path(settings["directory"]) / STORE_SUBDIRECTORY


@functools.cache
def _source_digest() -> bytes:
    """SHA-256 of the ``.py`` files of :mod:`models` and :mod:`inference` (a change to
    any of them may change a program)."""
    import inference
    import models

    digest = hashlib.sha256()
    for package in (models, inference):
        root = Path(package.__file__).parent
        for path in sorted(root.rglob("*.py")):
            digest.update(str(path.relative_to(root.parent)).encode())
            digest.update(path.read_bytes())
    return digest.digest()


def _environment() -> tuple:
    import jaxlib
    import numpyro

    devices = jax.devices()
    return (
        jax.__version__,
        jaxlib.__version__,
        numpyro.__version__,
        jax.default_backend(),
        len(devices),
        tuple(sorted({d.device_kind for d in devices})),
        bool(jax.config.jax_enable_x64),
        str(jax.config.jax_default_prng_impl),
        str(jax.config.jax_default_matmul_precision),
        os.environ.get("XLA_FLAGS", ""),
    )


class _Fingerprint(pickle.Pickler):
    """A pickler for hashing: objects that say they are all equal
    (:class:`models.mdp._HostRows`, carried in an MDP's auxiliary data and never read in
    a trace) are written as one token, so the key is that of the program's structure."""

    def persistent_id(self, obj):
        from models.mdp import _HostRows

        return "host-rows" if isinstance(obj, _HostRows) else None


def program_key(name: str, static, args: tuple) -> str | None:
    """The store's key of ``name`` with static arguments ``static`` on ``args`` (module
    docstring), or ``None`` where a part cannot be serialised."""
    leaves, treedef = jax.tree.flatten(args)
    avals = tuple((tuple(np.shape(x)), str(jax.numpy.result_type(x))) for x in leaves)
    buffer = io.BytesIO()
    try:
        _Fingerprint(buffer, protocol=5).dump((_FORMAT, name, static, treedef, avals))
    except Exception:  # a lambda, a closure, a lock: not a structure that can be keyed
        return None
    digest = hashlib.sha256(buffer.getvalue())
    digest.update(_source_digest())
    digest.update(repr(_environment()).encode())
    return digest.hexdigest()


def _is_key(x) -> bool:
    return jax.dtypes.issubdtype(jax.numpy.result_type(x), jax.dtypes.prng_key)


def _flat_program(program, static, treedef, key_leaves: tuple, encode):
    """``program(static, *args)`` as a function of the arguments' leaves (PRNG keys as
    their key data) returning ``encode(output)``, a flat ``{name: array}``."""

    def flat(*leaves):
        leaves = [
            jax.random.wrap_key_data(x) if is_key else x for x, is_key in zip(leaves, key_leaves)
        ]
        return encode(program(static, *jax.tree.unflatten(treedef, leaves)))

    return flat


def _inputs(leaves, key_leaves, num_devices: int) -> list:
    """The leaves as the stored program takes them: key data for keys, and replicated
    on the program's devices (a program of parallel chains spans several)."""
    leaves = [jax.random.key_data(x) if k else x for x, k in zip(leaves, key_leaves)]
    if num_devices == 1:
        return leaves
    mesh = jax.sharding.Mesh(np.array(jax.devices()[:num_devices]), ("store",))
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    return [jax.device_put(x, replicated) for x in leaves]


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, readable and writable by this user only."""
    scratch = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    descriptor = os.open(scratch, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "wb") as handle:
        handle.write(data)
    os.replace(scratch, path)


def _load(directory: Path, key: str):
    """The stored ``jax.export.Exported`` of ``key``, or ``None`` where there is none."""
    from inference.runtime.compilation_cache import _check_private

    path = directory / f"{key}.bin"
    if not path.is_file():
        return None
    _check_private(path)  # a planted entry would run as this user
    try:
        return jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception as error:  # a truncated or foreign file: trace instead
        raise ValueError(f"{path.name} cannot be read back ({type(error).__name__})") from None


def _make_private_directory(directory: Path) -> None:
    """The store's directory, made owner-only as the cache's own, and checked."""
    from inference.runtime.compilation_cache import _check_private, _make_private_directories

    _make_private_directories(directory)
    _check_private(directory)


def call_program(
    name: str, program, static, args: tuple, *, jitted, encode, decode, compiler_options=None
):
    """``jitted(static, *args)``, through the store where it is on and the key exists.

    Args:
        name: the program's name (part of the key).
        program: the function ``jitted`` jits, ``program(static, *args)``.
        static: its static argument (hashable and picklable for the store).
        args: its array arguments (pytrees).
        jitted: the jitted program, called where the store does not apply.
        encode: the program's output as a flat ``{name: array}`` (traced);
        decode: that dict back to the output.
        compiler_options: the XLA options ``jitted`` compiles with (the stored
            program compiles with them too: they change its arithmetic).

    Returns:
        the program's output.
    """
    directory = store_directory()
    key = None
    if directory is not None:
        key = program_key(name, (static, sorted((compiler_options or {}).items())), args)
    if key is None:
        return jitted(static, *args)
    leaves, treedef = jax.tree.flatten(args)
    key_leaves = tuple(_is_key(x) for x in leaves)
    if key not in _loaded:
        try:
            _make_private_directory(directory)
            entry = _load(directory, key)
        except (OSError, ValueError) as error:
            warnings.warn(f"the stored program {key[:12]} is not used: {error}", stacklevel=3)
            return jitted(static, *args)
        if entry is None:
            flat = _flat_program(program, static, treedef, key_leaves, encode)
            try:
                entry = jax.export.export(jax.jit(flat))(*_inputs(leaves, key_leaves, 1))
                blob = entry.serialize()
            except Exception:  # a program jax.export cannot keep: trace it each time
                return jitted(static, *args)
            try:
                _write_private(directory / f"{key}.bin", bytes(blob))
            except OSError as error:  # a full disk: this process still uses it
                warnings.warn(f"the fit's program is not stored: {error}", stacklevel=3)
        # one jitted call per entry: the next fit of this structure runs it again
        call = jax.jit(entry.call, compiler_options=compiler_options or None)
        _loaded[key] = (call, entry.nr_devices)
    call, num_devices = _loaded[key]
    return decode(call(*_inputs(leaves, key_leaves, num_devices)))
