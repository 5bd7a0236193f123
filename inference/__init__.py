"""Fitting reward posteriors: kernels, parameterisations and metrics as objects, one ``fit``."""

from inference.fit import BatchMAP, default_metric, default_route, fit, fit_batch, make_problem
from inference.kernels import MAP, MH, NUTS, Kernel, PolicyWalk, RefractiveNUTS
from inference.kernels.map_estimate import MAPResult, find_map, find_value_space_map
from inference.kernels.mh import RandomWalkMH
from inference.kernels.policywalk import PolicyWalkKernel
from inference.parameterisation import Parameterisation, Rewards, Values
from inference.results.diagnostics import ConvergenceWarning, Diagnostics, diagnose
from inference.results.posterior import MAPFit, Posterior
from inference.runtime.compilation_cache import (
    disable_compilation_cache,
    use_compilation_cache,
    use_default_compilation_cache,
)
from inference.runtime.cores import use_cpu_cores
from inference.runtime.programs import compile_seconds, trace_counts
from inference.tuning.metric import Dense, Diagonal, Laplace, Metric
from inference.workflows.calibration import Calibration, calibrate

__all__ = [
    "BatchMAP",
    "Calibration",
    "ConvergenceWarning",
    "Dense",
    "Diagnostics",
    "Diagonal",
    "Kernel",
    "Laplace",
    "MAP",
    "MAPFit",
    "MAPResult",
    "MH",
    "Metric",
    "NUTS",
    "Parameterisation",
    "PolicyWalk",
    "PolicyWalkKernel",
    "Posterior",
    "RandomWalkMH",
    "RefractiveNUTS",
    "Rewards",
    "Values",
    "calibrate",
    "diagnose",
    "find_map",
    "find_value_space_map",
    "fit",
    "fit_batch",
    "default_metric",
    "default_route",
    "make_problem",
    "trace_counts",
    "compile_seconds",
    "use_compilation_cache",
    "disable_compilation_cache",
    "use_cpu_cores",
]

# compiled fits persist between processes unless SOCIALLEARNING_COMPILATION_CACHE=off
# (inference.runtime.compilation_cache)
use_default_compilation_cache()
