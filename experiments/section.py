"""What every experiment's section of ``report.md`` shares: whether its pieces are done,
the line of its run's settings, and the line of an experiment not run yet."""

from __future__ import annotations

from pathlib import Path

__all__ = ["done", "run_line", "not_run"]


def done(manifest: dict, out: Path, *names: str) -> bool:
    """Whether the pieces ``names`` are finished and their outputs are in ``out``."""
    return all(
        name in manifest and all((out / o).is_file() for o in manifest[name]["outputs"])
        for name in names
    )


def _format(settings: dict) -> str:
    parts = []
    for key, value in settings.items():
        if isinstance(value, dict):
            parts.append(f"{key.replace('_', '-')} posteriors with {_format(value)}")
        elif isinstance(value, list):
            parts.append(f"{key} {' '.join(str(v) for v in value)}")
        else:
            parts.append(f"{key} = {value}")
    return ", ".join(parts)


def run_line(manifest: dict, *names: str) -> str:
    """One line: seed, sizes and time of the pieces ``names`` (the last one's settings)."""
    records = [manifest[name] for name in names]
    last = records[-1]
    parts = [f"seed {last['seed']}"]
    if last.get("quick"):
        parts.append("quick sizes")
    if last["settings"]:
        parts.append(_format(last["settings"]))
    seconds = sum(r["seconds"] for r in records)
    parts.append(f"{seconds:.0f} s, finished {last['finished']}")
    return "*Run: " + "; ".join(parts) + ".*"


def not_run(name: str) -> str:
    """The line of an experiment not run yet: the command that runs it."""
    return f"*Not run yet: `python -m experiments {name} --out DIR` (add `--quick` for a look).*"
