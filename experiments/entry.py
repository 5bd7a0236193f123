"""What one experiment declares for ``python -m experiments``: its :class:`Experiment` entry.

An experiment's module defines one ``EXPERIMENT = Experiment(...)`` and
:mod:`experiments.registry` lists it; the command, ``all`` and ``report.md`` read
nothing else.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from experiments.piece import Piece

__all__ = ["Experiment"]


@dataclass(frozen=True)
class Experiment:
    """One experiment of the command.

    Attributes:
        name: the command's name for it, also its folder under ``--out``.
        summary: what it shows, in a few words (the command's help lists it).
        config: its config class (``None`` where ``run`` takes keywords instead).
        full, quick: its sizes, the paper's and those of ``--quick``.
        pieces: ``pieces(sizes) -> [Piece, ...]``, from the sizes of every experiment
            (a piece may depend on another experiment's sizes and pieces).
        run, write: ``write(run(config), out_dir)`` in Python (``write`` is ``None``
            where ``run`` writes its own files).
        section: ``section(out, manifest) -> lines`` of ``report.md``.
        add_arguments: adds the experiment's own options to the command's parser.
        options: ``options(sizes, args) -> sizes``: its sizes with the command's options.
        check: ``check(args, names)`` raises ``ValueError`` for options that do not apply.
    """

    name: str
    summary: str
    config: type | None
    full: dict
    quick: dict
    pieces: Callable[[dict], list[Piece]] = field(repr=False)
    run: Callable = field(repr=False)
    write: Callable | None = field(repr=False)
    section: Callable[[Path, dict], list[str]] = field(repr=False)
    add_arguments: Callable[[argparse._ActionsContainer], None] | None = field(
        default=None, repr=False
    )
    options: Callable[[dict, argparse.Namespace], dict] | None = field(default=None, repr=False)
    check: Callable[[argparse.Namespace, list[str]], None] | None = field(default=None, repr=False)
