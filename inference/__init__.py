"""Fitting reward posteriors: NUTS, random-walk MH, PolicyWalk and MAP."""

from inference.cores import use_cpu_cores
from inference.diagnostics import ConvergenceWarning, Diagnostics, diagnose
from inference.fit import METHODS, fit
from inference.map import MAPResult, find_map
from inference.mh import RandomWalkMH
from inference.policywalk import PolicyWalk
from inference.posterior import Posterior

__all__ = [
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
    "use_cpu_cores",
]
