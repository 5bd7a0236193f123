"""``DIR/report.md``: an index of the results of ``python -m experiments``.

One section per experiment of :mod:`experiments.registry`, in its order, each
written by the experiment's own ``section``: the figure or table (embedded by a
path relative to ``DIR``), one line on what it shows, what the paper reported, and
what this run found, read from the files the run wrote (so the report can be
rebuilt from ``DIR`` alone, e.g. after ``--resume``). An experiment not run yet gets
the command that runs it.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from experiments.files import atomic_write_text
from experiments.registry import REGISTRY

__all__ = ["write_report", "render_report"]


def render_report(out: Path, manifest: dict) -> str:
    """The text of ``report.md`` for the results in ``out`` (see the module docstring)."""
    out = Path(out)
    when = datetime.now(timezone.utc).isoformat(timespec="seconds")
    lines = [
        "# Results",
        "",
        f"Written by `python -m experiments` on {when}. Each section shows a figure or "
        "table, what it shows, what the paper reported and what this run found (with the "
        "run's seed and sizes). Paths are relative to this file.",
        "",
    ]
    for experiment in REGISTRY:
        lines += experiment.section(out, manifest)
    return "\n".join(lines).rstrip() + "\n"


def write_report(out, manifest: dict) -> Path:
    """Write ``out/report.md`` atomically; returns its path."""
    out = Path(out)
    return atomic_write_text(out / "report.md", render_report(out, manifest))
