"""Compiled fits kept on disk, so that a new process loads them instead of compiling.

Within one process a fit compiles one program per structure (see
:mod:`inference.runtime.programs`). A new process (a restarted notebook, the next script of a
study, a worker of :mod:`inference.runtime.distributed`) traces the fit again and would compile
it again: on ValueWalk's 145-state task that is about 8 of the fit's 23 s. JAX's
persistent compilation cache keeps each compiled program in a directory, keyed by the
program, the compiler options, the devices and the JAX version, so the next process
that traces the same structure loads it instead. The draws are the same either way.

The cache is on by default: importing :mod:`inference` calls
:func:`use_default_compilation_cache`, which keeps the programs in the user's cache
directory (``$XDG_CACHE_HOME/sociallearning/jax``, else
``~/.cache/sociallearning/jax``), created owner-only. The environment variable
``SOCIALLEARNING_COMPILATION_CACHE`` moves it (a directory) or turns it off (``off``,
``0``, ``false``, ``no`` or empty); :func:`disable_compilation_cache` turns it off for
the rest of a process. A default directory that is not private to the user is not
used: the import warns and compiles as without a cache.
"""

from __future__ import annotations

import math
import os
import stat
import warnings
from pathlib import Path

import jax
import jax.monitoring
from jax.experimental.compilation_cache import compilation_cache

__all__ = [
    "use_compilation_cache",
    "use_default_compilation_cache",
    "disable_compilation_cache",
    "default_cache_directory",
    "programs_from_cache",
    "compilation_cache_settings",
    "CACHE_ENVIRONMENT_VARIABLE",
    "DEFAULT_MIN_COMPILE_TIME_S",
]

#: the environment variable that moves the default cache (a directory) or turns it off
CACHE_ENVIRONMENT_VARIABLE = "SOCIALLEARNING_COMPILATION_CACHE"
_OFF = ("", "0", "off", "false", "no")
#: the default cache's threshold: a fit's sampling program compiles in about a second on
#: a small MDP, under JAX's own default of 1 s on a fast machine, and it is the one
#: worth keeping; the many small helper programs compile in milliseconds
DEFAULT_MIN_COMPILE_TIME_S = 0.2

_HITS = "/jax/compilation_cache/cache_hits"
_SAVED = "/jax/compilation_cache/compile_time_saved_sec"
_counts = {"programs": 0, "saved_s": 0.0}
_listening = False


def _on_event(event: str, **kwargs) -> None:
    if event == _HITS:
        _counts["programs"] += 1


def _on_duration(event: str, duration: float, **kwargs) -> None:
    if event == _SAVED:
        _counts["saved_s"] += duration


def _listen() -> None:
    global _listening
    if not _listening:  # JAX's listeners are process-wide: register once
        jax.monitoring.register_event_listener(_on_event)
        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _listening = True


def _writable_by_others(mode: int) -> bool:
    return bool(mode & (stat.S_IWGRP | stat.S_IWOTH))


def _check_private(path: Path) -> None:
    """Raise ``ValueError`` unless ``path`` is this user's and writable by nobody else."""
    info = path.lstat()
    if info.st_uid != os.getuid():
        raise ValueError(
            f"compilation cache entry {str(path)!r} is owned by uid {info.st_uid}, not by "
            f"this user (uid {os.getuid()}): a program loaded from it would run as this user"
        )
    if _writable_by_others(info.st_mode):
        raise ValueError(
            f"compilation cache entry {str(path)!r} is writable by group or others (mode "
            f"{stat.S_IMODE(info.st_mode):04o}): anyone who can write it can plant a program "
            f"that the next fit runs; use a directory only you can write (chmod go-w)"
        )


def _nearest_existing(path: Path) -> Path:
    while not path.exists():
        path = path.parent
    return path


def _check_creatable_under(parent: Path) -> None:
    """Raise ``ValueError`` where a directory made in ``parent`` could be swapped by others."""
    mode = parent.stat().st_mode
    if _writable_by_others(mode) and not mode & stat.S_ISVTX:
        raise ValueError(
            f"the compilation cache would be created under {str(parent)!r}, which is writable "
            f"by group or others (mode {stat.S_IMODE(mode):04o}) without the sticky bit: "
            f"another user could replace it; choose a directory under one only you can write"
        )


def _make_private_directories(path: Path) -> None:
    """``mkdir -p`` with every directory it creates at ``0o700`` (whatever the umask)."""
    missing = []
    while not path.exists():
        missing.append(path)
        path = path.parent
    for directory in reversed(missing):
        directory.mkdir(mode=0o700)
        directory.chmod(0o700)  # mkdir's mode is masked by the umask


def use_compilation_cache(directory, *, min_compile_time_s: float = 1.0) -> Path:
    """Save this process's compiled programs under ``directory``; load them from there.

    Call it at the top of a script or notebook, before the first fit (a program
    already compiled in this process is not written). Every later process that calls
    it with the same directory, and traces a fit of the same structure with the same
    JAX, devices and options, loads the program instead of compiling it.

    The directory is trusted code: a program loaded from it runs as this user, so it
    must not be writable by anyone else. It is refused where it, or an entry in it, is
    not owned by this user or is writable by group or others; a missing directory is
    refused where the directory it would be created under is writable by group or
    others without the sticky bit (``/tmp``, sticky, is fine: nobody else can move an
    entry of ours there). The directories it creates are owner-only (``0o700``), so the
    files JAX writes in them are reachable by this user alone, whatever the umask.

    Args:
        directory: a directory, created if missing.
        min_compile_time_s: programs that compiled faster than this are not written
            (JAX's own default, 1 s, keeps the small helper programs out).

    Returns:
        the directory, resolved.

    Raises:
        ValueError: ``directory`` is empty, is a file or cannot be written, is not
            private to this user (above), or ``min_compile_time_s`` is negative or not
            finite.
    """
    if not isinstance(directory, str | os.PathLike) or not str(directory):
        raise ValueError(f"directory must be a non-empty path, got {directory!r}")
    if not isinstance(min_compile_time_s, int | float) or not (
        math.isfinite(min_compile_time_s) and min_compile_time_s >= 0
    ):
        raise ValueError(
            f"min_compile_time_s must be a finite number of seconds >= 0, "
            f"got {min_compile_time_s!r}"
        )
    path = Path(directory).expanduser().resolve()
    if path.exists() and not path.is_dir():
        raise ValueError(f"compilation cache {str(path)!r} exists and is not a directory")
    if not path.exists():
        _check_creatable_under(_nearest_existing(path))
    try:
        _make_private_directories(path)
    except OSError as error:
        raise ValueError(f"cannot create the compilation cache {str(path)!r}: {error}") from None
    _check_private(path)
    for entry in path.iterdir():  # an entry planted before this process would be loaded
        _check_private(entry)
    if not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"compilation cache {str(path)!r} is not writable")
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    # JAX opens its cache once, at the first compilation after a directory is set;
    # forgetting it lets a second call here move the cache to another directory
    compilation_cache.reset_cache()
    _listen()
    return path


def default_cache_directory() -> Path | None:
    """The default cache's directory, or ``None`` where the environment turns it off.

    ``$SOCIALLEARNING_COMPILATION_CACHE`` when set (``None`` for ``off``, ``0``,
    ``false``, ``no`` or an empty value), else ``$XDG_CACHE_HOME/sociallearning/jax``,
    else ``~/.cache/sociallearning/jax``.
    """
    given = os.environ.get(CACHE_ENVIRONMENT_VARIABLE)
    if given is not None:
        if given.strip().lower() in _OFF:
            return None
        return Path(given).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path("~/.cache").expanduser())
    return Path(base) / "sociallearning" / "jax"


def use_default_compilation_cache() -> Path | None:
    """Use :func:`default_cache_directory` as the persistent cache, unless it is off.

    Called when :mod:`inference` is imported. A process that already set a cache
    directory (JAX's own ``JAX_COMPILATION_CACHE_DIR``, say) keeps it. Where the
    default directory cannot be used (it is not private to this user, or cannot be
    created) the process warns and goes on without a cache, rather than fail to
    import.

    Returns:
        the directory in use, or ``None``.
    """
    directory = default_cache_directory()
    if directory is None:
        return None
    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    try:
        return use_compilation_cache(directory, min_compile_time_s=DEFAULT_MIN_COMPILE_TIME_S)
    except ValueError as error:
        warnings.warn(
            f"compiled programs are not cached between processes: {error} (set "
            f"{CACHE_ENVIRONMENT_VARIABLE} to a private directory, or to 'off')",
            stacklevel=2,
        )
        return None


def disable_compilation_cache() -> None:
    """Stop saving and loading compiled programs in this process (the default included)."""
    jax.config.update("jax_compilation_cache_dir", None)
    compilation_cache.reset_cache()


def programs_from_cache() -> dict:
    """How many programs this process loaded from the persistent cache, and the time saved.

    Counted from the first :func:`use_compilation_cache` call on.

    Returns:
        ``{"programs": int, "compile_time_saved_s": float}``: the compilation time the
        loaded programs had taken, less the time spent reading them.
    """
    return {"programs": _counts["programs"], "compile_time_saved_s": _counts["saved_s"]}


def compilation_cache_settings() -> dict | None:
    """The persistent cache this process uses, as keywords of :func:`use_compilation_cache`.

    ``None`` when it uses none. A worker process started with ``spawn`` does not
    inherit JAX's configuration; calling :func:`use_compilation_cache` with these
    there gives it the same cache.
    """
    directory = jax.config.jax_compilation_cache_dir
    if not directory:
        return None
    return {
        "directory": directory,
        "min_compile_time_s": float(jax.config.jax_persistent_cache_min_compile_time_secs),
    }
