"""Every experiment of ``python -m experiments``, in order: one line per experiment.

The order is that of ``report.md``'s sections, of ``all`` and of the command's help;
a piece that needs another experiment's piece (``after``) comes later in it. An
experiment is a module that defines its :class:`~experiments.entry.Experiment` as
``EXPERIMENT``; adding one is that module and its line here.
"""

from __future__ import annotations

import copy

from experiments import (
    active_learning,
    benchmark,
    calibration,
    fit_weights,
    human_imitation,
    jacobian,
    light_box,
    participants_sbc,
    recognition_errors,
    recycling,
    sensitivity,
)
from experiments.entry import Experiment

__all__ = ["REGISTRY", "names", "entry", "sizes"]

REGISTRY: tuple[Experiment, ...] = (
    light_box.EXPERIMENT,
    fit_weights.EXPERIMENT,
    recycling.EXPERIMENT,
    recognition_errors.EXPERIMENT,
    benchmark.EXPERIMENT,
    calibration.EXPERIMENT,
    sensitivity.EXPERIMENT,
    active_learning.EXPERIMENT,
    jacobian.EXPERIMENT,
    participants_sbc.EXPERIMENT,
    human_imitation.EXPERIMENT,
)


def names() -> tuple[str, ...]:
    """The experiments' names, in order."""
    return tuple(experiment.name for experiment in REGISTRY)


def entry(name: str) -> Experiment:
    """The experiment called ``name``."""
    for experiment in REGISTRY:
        if experiment.name == name:
            return experiment
    raise KeyError(name)


def sizes() -> dict[str, dict[str, dict]]:
    """``{"full": {name: sizes}, "quick": {name: sizes}}`` of every experiment (copies)."""
    return copy.deepcopy(
        {
            "full": {e.name: e.full for e in REGISTRY},
            "quick": {e.name: e.quick for e in REGISTRY},
        }
    )
