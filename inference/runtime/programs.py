"""The compiled programs behind :func:`inference.fit`, cached by structure.

Each program is one ``jax.jit`` of a pure function whose arguments are the problem
and the demonstration (pytrees: their values are data) and whose static argument
is a hashable *plan* (the kernel, parameterisation and metric objects and the run's
sizes). JAX's own cache then keys a program on the plan and on the structure and
shapes of the problem and the demonstration: a second fit of the same structure
runs the compiled program again, with no tracing, no compiling and no new memory.

:func:`trace_counts` counts how often each program was traced (a trace precedes
every compilation), so a test can see that a loop of fits compiled once.
:func:`compile_seconds` adds up the time JAX spent making programs (tracing, lowering
and XLA's compilation), so a benchmark can say how much of a fit's wall time was the
fixed cost of compiling it.
"""

from __future__ import annotations

import bisect
import threading
from collections import Counter

import jax.monitoring

__all__ = ["trace_counts", "count_trace", "compile_seconds", "COMPILE_STAGES"]

_TRACES: Counter = Counter()

#: ``{stage: JAX's duration event}`` of the steps that turn a function into a program
#: (the event names of ``jax._src.dispatch``); a program loaded from the persistent
#: compilation cache records no ``"compile"``
COMPILE_STAGES = {
    "trace": "/jax/core/compile/jaxpr_trace_duration",
    "lower": "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "compile": "/jax/core/compile/backend_compile_duration",
}
_STAGE_OF = {event: stage for stage, event in COMPILE_STAGES.items()}


class _Spans:
    """The union of time intervals, as sorted disjoint ``[start, end]`` pairs.

    A jitted function traced inside another's trace (``jax.nn.log_softmax`` inside a
    fit) reports its own span within the outer one; adding durations would count it
    twice, the union counts it once.
    """

    def __init__(self):
        self.starts: list[float] = []
        self.ends: list[float] = []
        # JAX may report from another thread than the one that reads
        self._lock = threading.Lock()

    def add(self, start: float, end: float) -> None:
        with self._lock:
            # the spans that overlap or touch [start, end] are the run from low to high
            low = bisect.bisect_left(self.ends, start)
            high = bisect.bisect_right(self.starts, end)
            if low < high:
                start = min(start, self.starts[low])
                end = max(end, self.ends[high - 1])
            self.starts[low:high] = [start]
            self.ends[low:high] = [end]

    def seconds(self) -> float:
        with self._lock:
            return float(sum(e - s for s, e in zip(self.starts, self.ends)))


_SPANS = {stage: _Spans() for stage in (*COMPILE_STAGES, "total")}


def _on_span(event: str, start: float, end: float, **kwargs) -> None:
    stage = _STAGE_OF.get(event)
    if stage is not None:
        _SPANS[stage].add(start, end)
        _SPANS["total"].add(start, end)


# JAX's listeners are process-wide and cannot be removed: registered once, at import
jax.monitoring.register_event_time_span_listener(_on_span)


def count_trace(name: str) -> None:
    """Record one trace of program ``name`` (called from inside the traced function)."""
    _TRACES[name] += 1


def trace_counts() -> dict[str, int]:
    """``{program: number of traces}`` since the process started."""
    return dict(_TRACES)


def compile_seconds() -> dict[str, float]:
    """``{stage: seconds}`` spent in each of :data:`COMPILE_STAGES` since the import,
    and ``"total"``, the time spent in any of them.

    Every program of the process counts (the small helper programs too), each moment
    once: a program compiled while another is traced (a constant computed on the
    way) counts once in ``"total"``. Take the difference of two calls to time what
    happened between them.
    """
    return {stage: spans.seconds() for stage, spans in _SPANS.items()}
