"""Writing results so that an interrupted run never leaves a half-written file."""

from __future__ import annotations

import contextlib
import csv
import io
import os
import tempfile
from pathlib import Path

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_netcdf",
    "write_csv",
    "read_csv",
    "markdown_table",
]


@contextlib.contextmanager
def _atomic_path(path):
    """Yield a temporary path beside ``path``; on success rename it into place.

    On any failure (Ctrl-C included) the temporary file is removed, so ``path`` is
    either absent, the old file, or the complete new one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o644)  # mkstemp makes it owner-only; results are for everyone
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path``, then rename it into place."""
    with _atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
    return Path(path)


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) atomically, as :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode())


def atomic_write_netcdf(path, tree) -> Path:
    """Write an ArviZ ``DataTree`` (or xarray ``Dataset``) as netCDF, atomically.

    Read it back with ``arviz.from_netcdf(path)``.
    """
    with _atomic_path(path) as tmp:
        tree.to_netcdf(tmp)
    return Path(path)


def write_csv(
    path, rows: list[dict], columns=None, *, significant_digits: int | None = None
) -> Path:
    """Write ``rows`` (dicts) as CSV, atomically.

    Args:
        path: the file.
        rows: one dict per line; keys not in ``columns`` are left out.
        columns: the header, in order (default: the first row's keys).
        significant_digits: write floats with that many significant digits
            (default: Python's shortest round-tripping form, every digit kept).
    """
    columns = list(columns) if columns else (list(rows[0]) if rows else [])
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        if significant_digits is not None:
            row = {
                k: (f"{v:.{significant_digits}g}" if isinstance(v, float) else v)
                for k, v in row.items()
            }
        writer.writerow(row)
    return atomic_write_text(path, buffer.getvalue())


def read_csv(path) -> list[dict]:
    """The rows of a CSV file, numbers as ``int`` or ``float`` and the rest as text."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        for key, value in row.items():
            row[key] = _number(value)
    return rows


def _number(text: str):
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    """A GitHub-flavoured markdown table of ``rows``."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_cell(row.get(c, "")) for c in columns) + " |" for row in rows]
    return "\n".join(lines)
