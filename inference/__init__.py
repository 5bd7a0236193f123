"""Fitting reward posteriors: NUTS, random-walk MH, PolicyWalk and MAP."""

from inference.cores import use_cpu_cores
from inference.diagnostics import ConvergenceWarning, Diagnostics, diagnose
from inference.fit import METHODS, BatchMAP, fit, fit_batch
from inference.map import MAPResult, find_map
from inference.mh import RandomWalkMH
from inference.policywalk import PolicyWalk
from inference.posterior import Posterior

__all__ = [
    "BatchMAP",
    "ConvergenceWarning",
    "Diagnostics",
    "MAPResult",
    "METHODS",
    "PolicyWalk",
    "Posterior",
    "RandomWalkMH",
    "diagnose",
    "find_map",
    "fit",
    "fit_batch",
    "use_cpu_cores",
]
