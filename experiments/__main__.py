"""Run the experiments: ``python -m experiments NAME [NAME ...] [options]``.

Names: those of :mod:`experiments.registry` (``python -m experiments --help`` lists
them with what each shows), or ``all``. Options:

``--out DIR``   where everything goes (default ``results``): one folder per experiment
                and ``DIR/report.md``, an index of every figure and table.
``--seed S``    master seed (default 0); every random result derives from it.
``--quick``     small settings for a first look (:data:`SIZES`); a few minutes for ``all``
                on 2 CPU cores.
``--resume``    skip the pieces already finished with the same seed and sizes.
``--quiet``     no progress bar and no per-piece lines.
``--compilation-cache DIR``  keep the compiled fits in DIR, so that the next command
                loads them instead of compiling (the benchmark's rows then count what
                they loaded; :mod:`inference.runtime.compilation_cache`).

Pieces and resuming
-------------------
Each experiment is a few *pieces* (the light box's posteriors, then its figure;
one piece per benchmark size, then the benchmark table; ...). Every file a piece
writes is written atomically (a temporary file beside it, then a rename), and
after the piece the manifest ``DIR/.done.json`` records it as finished, with its
seed, its sizes and its outputs (also written atomically). An interrupted run
therefore leaves only whole files, and ``--resume`` continues with the first
piece not recorded as finished (with the same seed and sizes) or whose outputs
are gone. A piece that runs again drops the record of every piece that depends on
it, so nothing stale is kept. Temporary files of a killed run are removed at the
next start. Do not run two commands into the same ``DIR`` at once.

A piece may need another experiment's piece: ``fit-weights`` uses the light box's
BIRL posteriors, so ``python -m experiments fit-weights`` reuses
``light-box/posterior_*.nc`` when they are finished with the same seed and sizes,
and computes them otherwise (without ``--resume`` only the named experiments'
own pieces are recomputed). Either way the fit reads them from those files and gets
them as an argument (:func:`experiments.fit_weights.run`); nothing is shared in memory.

Each experiment module has ``run(config) -> result`` and ``write(result, out_dir)``,
and declares its config class, sizes, pieces and ``report.md`` section in one
:class:`~experiments.entry.Experiment` entry, listed in :mod:`experiments.registry`;
the command, ``all`` and the report read the registry only.

Outputs (``DIR/<experiment>/``): figures as PNG, tables as CSV (and markdown),
posteriors as netCDF (ArviZ ``DataTree``; read with ``arviz.from_netcdf``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

from experiments.piece import Piece, Run
from experiments.registry import REGISTRY
from experiments.registry import names as _names
from experiments.registry import sizes as _sizes

__all__ = ["EXPERIMENTS", "SIZES", "MANIFEST", "Piece", "pieces", "load_manifest", "main"]

EXPERIMENTS = _names()
"""The experiments' names, in the order of :data:`experiments.registry.REGISTRY`."""
MANIFEST = ".done.json"

SIZES = _sizes()
"""Sizes per experiment (``SIZES["full"][name]``, ``SIZES["quick"][name]``), from each
experiment's entry. Quick keeps every ``lambda`` (11 per panel) and every error rate
(11), with fewer runs, trials and draws; the full sizes are the paper's."""


# -- the pieces -----------------------------------------------------------------------------------


def pieces(sizes: dict) -> list[Piece]:
    """Every piece of every experiment, in an order that respects ``after``."""
    return [piece for experiment in REGISTRY for piece in experiment.pieces(sizes)]


def command_sizes(sizes: dict, args) -> dict:
    """``sizes`` of every experiment with the command's options of each applied."""
    sizes = dict(sizes)
    for experiment in REGISTRY:
        if experiment.options is not None:
            sizes[experiment.name] = experiment.options(sizes[experiment.name], args)
    return sizes


def select(all_pieces: list[Piece], names: list[str]) -> list[Piece]:
    """The pieces of the named experiments and, before them, the pieces they need."""
    by_name = {p.name: p for p in all_pieces}
    wanted: set[str] = set()

    def need(name: str) -> None:
        if name not in wanted:
            wanted.add(name)
            for dependency in by_name[name].after:
                need(dependency)

    for piece in all_pieces:
        if piece.experiment in names:
            need(piece.name)
    return [p for p in all_pieces if p.name in wanted]


def _dependents(all_pieces: list[Piece], name: str) -> set[str]:
    found, frontier = set(), {name}
    while frontier:
        frontier = {p.name for p in all_pieces if set(p.after) & frontier} - found
        found |= frontier
    return found


# -- the manifest ---------------------------------------------------------------------------------


def load_manifest(out: Path) -> dict:
    """``{piece name: record}`` from ``out/.done.json`` (empty when there is none)."""
    path = Path(out) / MANIFEST
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError:
        return {}  # cannot happen with atomic writes; start afresh rather than fail
    return data.get("pieces", {})


def _save_manifest(out: Path, manifest: dict) -> None:
    from experiments.files import atomic_write_text

    text = json.dumps({"version": 1, "pieces": manifest}, indent=2, sort_keys=True)
    atomic_write_text(out / MANIFEST, text + "\n")


def _jsonable(value):
    return json.loads(json.dumps(value))


def _is_done(piece: Piece, record: dict | None, seed: int, out: Path) -> bool:
    return (
        record is not None
        and record.get("seed") == seed
        and record.get("settings") == _jsonable(piece.settings)
        and all((out / name).is_file() for name in piece.outputs)
    )


def _remove_stale_temporaries(out: Path) -> None:
    """Delete what a killed run left half-done: ``.NAME.*.tmp`` files and benchmark stages."""
    if not out.exists():
        return
    # only where this command writes: DIR itself and its experiment folders
    stale = list(out.glob(".*.tmp"))
    for name in EXPERIMENTS:
        stale += (out / name).rglob(".*.tmp")
    for path in stale:
        if path.is_file():
            path.unlink()
    for name in EXPERIMENTS:
        for path in (out / name).glob(".stage-*"):
            shutil.rmtree(path, ignore_errors=True)


# -- the command ----------------------------------------------------------------------------------


def _experiment_list() -> str:
    """The command's help on the names: one line per experiment, with what it shows."""
    width = max(len(name) for name in EXPERIMENTS)
    lines = [f"  {e.name:<{width}}  {e.summary}" for e in REGISTRY]
    return "experiments:\n" + "\n".join(lines) + f"\n  {'all':<{width}}  every one of them"


def _parse(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m experiments",
        description="Run the paper's experiments and write figures, tables, posteriors and "
        "a report.md index.",
        epilog=_experiment_list(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "names", nargs="+", metavar="NAME", help=f"one or more of {', '.join(EXPERIMENTS)}, or all"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("results"),
        metavar="DIR",
        help="output folder (default results); DIR/report.md indexes what is in it",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="master seed (default 0)")
    parser.add_argument(
        "--quick", action="store_true", help="small settings for a first look (a few minutes)"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="skip the pieces already finished with the same seed and sizes (DIR/.done.json)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or messages")
    parser.add_argument(
        "--compilation-cache",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep compiled fits in DIR; a later command loads them instead of compiling",
    )
    for experiment in REGISTRY:
        if experiment.add_arguments is not None:
            title = f"{experiment.name} options (with NAME {experiment.name} only)"
            experiment.add_arguments(parser.add_argument_group(title))
    return parser.parse_args(argv)


def _check(args) -> list[str]:
    names = []
    for name in args.names:
        if name == "all":
            names.extend(EXPERIMENTS)
        elif name in EXPERIMENTS:
            names.append(name)
        else:
            raise ValueError(
                f"unknown experiment {name!r}; choose from {', '.join(EXPERIMENTS)} or all"
            )
    from models.checks import check_seed

    check_seed(args.seed, "--seed")
    for experiment in REGISTRY:
        if experiment.check is not None:
            experiment.check(args, names)
    return list(dict.fromkeys(names))


def _raise_on_sigterm(signum, frame):
    raise SystemExit(128 + signum)  # unwinds, so the temporary file being written is removed


def _catch_sigterm():
    """Make SIGTERM unwind like Ctrl-C; returns the previous handler (``None``: not set)."""
    if threading.current_thread() is not threading.main_thread():
        return None  # signal handlers can only be set from the main thread
    return signal.signal(signal.SIGTERM, _raise_on_sigterm)


def main(argv=None) -> dict:
    """Run the command; returns the manifest (``{piece: record}``).

    Raises:
        ValueError: an unknown experiment name or a negative seed.
    """
    args = _parse(argv)
    names = _check(args)
    from inference import use_cpu_cores

    use_cpu_cores(min(2, os.cpu_count() or 1))  # before JAX starts (no effect after)
    if args.compilation_cache is not None:
        from inference.runtime.compilation_cache import use_compilation_cache

        use_compilation_cache(args.compilation_cache)
    from tqdm.auto import tqdm

    from experiments.report import write_report

    sizes = command_sizes(SIZES["quick" if args.quick else "full"], args)
    run = Run(args.out, args.seed, sizes, args.quiet)
    args.out.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(args.out)
    all_pieces = pieces(sizes)
    todo = select(all_pieces, names)
    manifest = load_manifest(args.out)
    previous = _catch_sigterm()
    say = (lambda text: None) if args.quiet else tqdm.write
    start = time.perf_counter()
    try:
        bar = tqdm(todo, desc="experiments", unit="piece", disable=args.quiet, leave=True)
        for piece in bar:
            bar.set_postfix_str(piece.name)
            # a piece only pulled in for another experiment is reused whenever it is done
            reuse = args.resume or piece.experiment not in names
            if reuse and _is_done(piece, manifest.get(piece.name), args.seed, args.out):
                say(f"{piece.name}: already done, reused")
                continue
            for name in {piece.name} | _dependents(all_pieces, piece.name):
                manifest.pop(name, None)
            _save_manifest(args.out, manifest)
            piece_start = time.perf_counter()
            summary = piece.compute(run)
            seconds = time.perf_counter() - piece_start
            manifest[piece.name] = {
                "seed": args.seed,
                "quick": args.quick,
                "settings": _jsonable(piece.settings),
                "outputs": list(piece.outputs),
                "seconds": round(seconds, 2),
                "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "summary": _jsonable(summary),
            }
            _save_manifest(args.out, manifest)
            say(f"{piece.name}: done in {seconds:.1f} s")
    finally:
        write_report(args.out, manifest)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    say(f"all done in {time.perf_counter() - start:.1f} s; see {args.out / 'report.md'}")
    return manifest


if __name__ == "__main__":
    import matplotlib

    matplotlib.use("Agg")
    try:
        main(sys.argv[1:])
    except ValueError as error:
        print(f"python -m experiments: error: {error}", file=sys.stderr)
        sys.exit(2)
