"""MCMC diagnostics from ArviZ: rank-normalised R-hat, bulk and tail ESS, divergences."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import arviz as az
import numpy as np

__all__ = ["ConvergenceWarning", "Diagnostics", "diagnose", "RHAT_THRESHOLD", "ESS_PER_CHAIN"]

RHAT_THRESHOLD = 1.01
ESS_PER_CHAIN = 100


class ConvergenceWarning(UserWarning):
    """The chains show signs of not having converged or mixed."""


@dataclass(frozen=True)
class Diagnostics:
    """Worst-case convergence numbers over all reward components (and ``eta``)."""

    max_rhat: float
    min_ess_bulk: float
    min_ess_tail: float
    num_divergences: int
    accept_rate: float
    num_chains: int
    num_draws: int
    summary: object
    """The ArviZ summary table (mean, sd, intervals, ESS, R-hat per component)."""

    @property
    def problems(self) -> list[str]:
        out = []
        if self.num_chains > 1 and not self.max_rhat <= RHAT_THRESHOLD:
            out.append(f"R-hat {self.max_rhat:.3f} > {RHAT_THRESHOLD}")
        needed = ESS_PER_CHAIN * self.num_chains
        for kind, ess in (("bulk", self.min_ess_bulk), ("tail", self.min_ess_tail)):
            if not ess >= needed:
                out.append(
                    f"{kind} ESS {ess:.0f} < {needed} ({ESS_PER_CHAIN} per chain x "
                    f"{self.num_chains} chains)"
                )
        if self.num_divergences > 0:
            out.append(f"{self.num_divergences} divergent transitions")
        return out

    def __str__(self) -> str:
        lines = [
            f"chains={self.num_chains} draws={self.num_draws}",
            f"max R-hat={self.max_rhat:.4f}  min ESS bulk={self.min_ess_bulk:.0f} "
            f"tail={self.min_ess_tail:.0f}",
            f"divergences={self.num_divergences}  acceptance={self.accept_rate:.3f}",
        ]
        return "\n".join(lines)


def _min(dataset) -> float:
    return float(min(np.nanmin(np.asarray(v)) for v in dataset.data_vars.values()))


def _max(dataset) -> float:
    return float(max(np.nanmax(np.asarray(v)) for v in dataset.data_vars.values()))


def diagnose(idata, var_names, warn: bool = True) -> Diagnostics:
    """Convergence diagnostics of the posterior group of ``idata``.

    Args:
        idata: ArviZ ``DataTree`` with ``posterior`` (and ``sample_stats``).
        var_names: the sampled variables to check.
        warn: emit a :class:`ConvergenceWarning` listing every threshold missed:
            R-hat > 1.01, bulk or tail ESS below 100 per chain, any divergence.
    """
    posterior = idata["posterior"].to_dataset()[list(var_names)]
    num_chains = posterior.sizes["chain"]
    num_draws = posterior.sizes["draw"]
    rhat = az.rhat(posterior, method="rank") if num_chains > 1 else None
    ess_bulk = az.ess(posterior, method="bulk")
    ess_tail = az.ess(posterior, method="tail")
    stats = idata["sample_stats"].to_dataset() if "sample_stats" in idata.children else None
    divergences = 0
    accept = float("nan")
    if stats is not None:
        if "diverging" in stats:
            divergences = int(np.asarray(stats["diverging"]).sum())
        if "acceptance_rate" in stats:
            accept = float(np.asarray(stats["acceptance_rate"]).mean())
    result = Diagnostics(
        max_rhat=_max(rhat) if rhat is not None else float("nan"),
        min_ess_bulk=_min(ess_bulk),
        min_ess_tail=_min(ess_tail),
        num_divergences=divergences,
        accept_rate=accept,
        num_chains=num_chains,
        num_draws=num_draws,
        summary=az.summary(posterior),
    )
    if warn and result.problems:
        warnings.warn("; ".join(result.problems), ConvergenceWarning, stacklevel=2)
    return result
