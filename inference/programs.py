"""The compiled programs behind :func:`inference.fit`, cached by structure.

Each program is one ``jax.jit`` of a pure function whose arguments are the problem
and the demonstration (pytrees: their values are data) and whose static argument
is a hashable *plan* (the kernel, parameterisation and metric objects and the run's
sizes). JAX's own cache then keys a program on the plan and on the structure and
shapes of the problem and the demonstration: a second fit of the same structure
runs the compiled program again, with no tracing, no compiling and no new memory.

:func:`trace_counts` counts how often each program was traced (a trace precedes
every compilation), so a test can see that a loop of fits compiled once.
"""

from __future__ import annotations

from collections import Counter

__all__ = ["trace_counts", "count_trace"]

_TRACES: Counter = Counter()


def count_trace(name: str) -> None:
    """Record one trace of program ``name`` (called from inside the traced function)."""
    _TRACES[name] += 1


def trace_counts() -> dict[str, int]:
    """``{program: number of traces}`` since the process started."""
    return dict(_TRACES)
