"""Documentation pages generated from the experiments' outputs.

``docs/benchmarks.md`` is never edited by hand: it is the markdown rendering of the
``benchmark.csv`` that ``python -m experiments benchmark`` writes
(``DIR/benchmark/benchmark.csv``), made by::

    python -m experiments.docs benchmarks CSV [--out docs/benchmarks.md] [--produced-by CMD]

The page has a header saying that it is generated and by which command, the columns
with their units, and one table of the rows. Columns that are empty in every row are
left out of the table (and listed as such). In Python: ``benchmarks_page(rows, ...)``
with the rows of :func:`experiments.files.read_csv`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["BENCHMARK_COLUMNS", "benchmarks_page", "main", "write_benchmarks_page"]

#: the command that regenerates ``docs/benchmarks.md`` (named in the page's header)
COMMAND = "python -m experiments.docs benchmarks {csv} --out {out}"

BENCHMARK_COLUMNS = {
    "task": (
        "",
        "`goal` (one goal cell, uniform box prior), `valuewalk` (ValueWalk's task) or "
        "`features` (linear feature rewards)",
    ),
    "states": (
        "states",
        "states of the N x N gridworld (N² cells, plus one absorbing state on `valuewalk`)",
    ),
    "method": ("", "the `--methods` entry of the row, `KERNEL` or `KERNEL:METRIC`"),
    "kernel": ("", "the benchmark's kernel name (`experiments.benchmark.KERNELS`)"),
    "mass_matrix": ("", "the NUTS metric (`none` for kernels without one)"),
    "start": ("", "where the chains started: `prior`, `map`, `laplace` or `none`"),
    "transitions": ("", "how the MDP was given: successor lists, or a dense array"),
    "warmup": ("iterations", "warm-up iterations per chain"),
    "samples": ("draws", "draws kept per chain"),
    "chains": ("chains", "chains, run in parallel, one per CPU device"),
    "target_accept_prob": ("", "the step-size adaptation's acceptance target"),
    "wall_s": ("s", "wall time of the fit in a fresh process, compilation included"),
    "min_ess": ("draws", "smallest bulk effective sample size over the parameters, chains pooled"),
    "s_per_ess": ("s", "`wall_s / min_ess`: wall seconds per effective sample"),
    "max_rhat": ("", "largest rank-normalised R-hat over the parameters"),
    "compile_s": ("s", "the part of `wall_s` that JAX spent tracing, lowering and compiling"),
    "s_per_ess_without_compile": ("s", "`(wall_s - compile_s) / min_ess`"),
    "peak_memory_mb": ("MB", "peak resident memory of the row's process"),
    "programs_from_cache": (
        "programs",
        "programs loaded from the persistent compilation cache instead of compiled",
    ),
    "compile_time_saved_s": ("s", "compilation time of the programs loaded from the cache"),
    "leapfrog_steps": ("steps", "leapfrog steps per trajectory (mean over the draws)"),
    "refractions": ("events", "policy boundaries crossed per trajectory (RefractiveNUTS)"),
    "reflections": ("events", "policy boundaries reflected from per trajectory"),
    "wall_reflections": ("events", "reflections at the box prior's walls per trajectory"),
    "capped_drifts": ("drifts", "drifts cut short by the event cap per trajectory (should be 0)"),
    "leaf_time_us": ("µs", "one refractive leapfrog step, compiled, on one core"),
    "plane_time_fraction": ("fraction, 0 to 1", "share of that step spent on the planes"),
    "replay_events_per_leaf": ("events", "plane events per step in the timed replay"),
    "forward_s": ("s", "one forward value iteration (best of 5)"),
    "gradient_s": ("s", "one gradient of value iteration (best of 5)"),
    "gradient_over_forward": ("ratio", "`gradient_s / forward_s`"),
    "sweep_gb_s": ("GB/s", "bytes per second of one sparse Bellman sweep"),
    "numpy_matvec_gb_s": ("GB/s", "a dense NumPy matrix-vector product with as many rows"),
    "sweeps_from_zero": ("sweeps", "value-iteration sweeps to the tolerance from zero"),
    "sweeps_warm": ("sweeps", "the same from the values of a nearby reward"),
    "warm_start": ("", "the planning option `warm_start`: `zeros`, `reference` or `tangent`"),
    "adjoint": ("", "the planning option `adjoint` of the backward pass (`auto` by default)"),
    "sweeps_per_gradient": (
        "sweeps",
        "forward sweeps of the likelihood's value iteration at the draws (mean)",
    ),
    "draw_gradient_s": ("s", "one gradient of the log joint at the draws (mean, best of 3)"),
}
"""``{column: (unit, meaning)}`` for every column of ``benchmark.csv``
(``experiments.benchmark.COLUMNS``; a test checks that none is missing)."""


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value).replace("|", "\\|")


def _empty(value) -> bool:
    return value is None or value == ""


def benchmarks_page(
    rows: list[dict],
    *,
    csv_name: str = "benchmark.csv",
    out_name: str = "docs/benchmarks.md",
    produced_by: str = "python -m experiments benchmark",
) -> str:
    """The markdown page of ``benchmark.csv``'s rows.

    Args:
        rows: the CSV's rows (:func:`experiments.files.read_csv`).
        csv_name: the CSV as the regenerating command names it.
        out_name: the page as the regenerating command names it.
        produced_by: the command that wrote the CSV.

    Returns:
        the page's text, ending in a newline.
    """
    if not rows:
        raise ValueError("the benchmark CSV has no rows")
    unknown = [c for c in rows[0] if c not in BENCHMARK_COLUMNS]
    if unknown:
        raise ValueError(f"columns without a unit in experiments.docs: {unknown}")
    present = [c for c in rows[0] if any(not _empty(row.get(c)) for row in rows)]
    empty = [c for c in rows[0] if c not in present]
    command = COMMAND.format(csv=csv_name, out=out_name)
    lines = [
        "# Benchmark rows",
        "",
        f"Generated by `{command}` from the `benchmark.csv` that `{produced_by}` wrote; "
        "do not edit it by hand, run the command again. What the benchmark measures, "
        "and the measurements behind each default, are in "
        "[the design notes](design/benchmark-history.md).",
        "",
        "## Columns",
        "",
    ]
    for column in present:
        unit, meaning = BENCHMARK_COLUMNS[column]
        lines.append(f"- `{column}`" + (f" ({unit})" if unit else "") + f": {meaning}.")
    if empty:
        lines += [
            "",
            "Empty in every row, so left out: " + ", ".join(f"`{c}`" for c in empty) + ".",
        ]
    lines += [
        "",
        "## Rows",
        "",
        "| " + " | ".join(present) + " |",
        "|" + "---|" * len(present),
    ]
    for row in rows:
        lines.append("| " + " | ".join(_cell(row.get(c, "")) for c in present) + " |")
    return "\n".join(lines) + "\n"


def write_benchmarks_page(csv_path, out_path, *, produced_by: str, csv_name=None) -> Path:
    """Render ``csv_path`` into ``out_path`` (atomically); returns ``out_path``."""
    from experiments.files import atomic_write_text, read_csv

    text = benchmarks_page(
        read_csv(csv_path),
        csv_name=csv_name or str(csv_path),
        out_name=str(out_path),
        produced_by=produced_by,
    )
    return atomic_write_text(out_path, text)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.docs", description="documentation pages from outputs"
    )
    commands = parser.add_subparsers(dest="command", required=True)
    bench = commands.add_parser("benchmarks", help="docs/benchmarks.md from benchmark.csv")
    bench.add_argument("csv", help="a benchmark.csv (DIR/benchmark/benchmark.csv)")
    bench.add_argument("--out", default="docs/benchmarks.md", help="the page to write")
    bench.add_argument(
        "--produced-by",
        default="python -m experiments benchmark --quick",
        help="the command that wrote the CSV, named in the page's header",
    )
    args = parser.parse_args(argv)
    path = write_benchmarks_page(args.csv, args.out, produced_by=args.produced_by)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
