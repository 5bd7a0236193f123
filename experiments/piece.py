"""The command's unit of work (:class:`Piece`) and what every piece of one command shares."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Run", "Piece"]


@dataclass(frozen=True)
class Run:
    """What every piece of one command shares.

    Attributes:
        out: the command's ``--out`` folder.
        seed: the master seed.
        sizes: ``{experiment name: sizes}`` of every experiment (quick or full, with
            the command's options applied).
        quiet: no output of the pieces' own.
    """

    out: Path
    seed: int
    sizes: dict
    quiet: bool = True


@dataclass(frozen=True)
class Piece:
    """One resumable unit of work.

    Attributes:
        name: ``"<experiment>/<part>"``.
        outputs: the files it writes, relative to ``--out``.
        compute: ``compute(run) -> dict`` writes the outputs (each atomically) and
            returns a small JSON-able summary for the manifest.
        settings: what its result depends on besides the code (recorded; ``--resume``
            reuses a finished piece only when they match).
        after: names of the pieces whose outputs it reads.
    """

    name: str
    outputs: tuple[str, ...]
    compute: Callable[[Run], dict] = field(repr=False)
    settings: dict = field(default_factory=dict)
    after: tuple[str, ...] = ()

    @property
    def experiment(self) -> str:
        """The experiment the piece belongs to."""
        return self.name.split("/")[0]
