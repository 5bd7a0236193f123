"""What a new kernel takes: one class in one file, nothing in ``fit`` changes.

NumPyro's Barker proposal MH, added here as a test kernel, runs through
:func:`inference.fit` (rewards and values, diagonal and dense metrics, compiled once)
and samples the exact posterior of the three-state problem.
"""

from dataclasses import dataclass

import numpy as np
import numpyro.infer
import pytest
from conftest import mean_and_mcse, three_state_exact_posterior
from scipy import stats

from inference import Dense, Diagonal, Laplace, fit, trace_counts
from inference.kernels import MCMCKernelSpec


@dataclass(frozen=True)
class Barker(MCMCKernelSpec):
    """NumPyro's ``BarkerMH`` as a kernel of ``fit``."""

    target_accept_prob: float = 0.4
    metrics = (Diagonal, Dense)
    extra_fields = ("potential_energy", "accept_prob")

    def mcmc_kernel(self, model=None, potential_fn=None, *, metric=None, **options):
        options = (metric or Diagonal()).options() | options
        return numpyro.infer.BarkerMH(
            model,
            potential_fn=potential_fn,
            target_accept_prob=self.target_accept_prob,
            **options,
        )


@pytest.mark.slow
def test_a_new_kernel_samples_the_exact_posterior_through_fit():
    mdp, demo, prior, exact, _ = three_state_exact_posterior()
    post = fit(mdp, demo, prior, kernel=Barker(), num_warmup=1000, num_samples=8000, seed=0)
    est, mcse = mean_and_mcse(post.samples["reward"])
    z = stats.norm.ppf(1 - 0.001 / 2)
    assert np.all(np.abs(est - exact) < z * mcse + 0.02)  # 0.02: the grid's midpoint error
    assert post.method == "barker"
    assert set(post.stats) == {"potential_energy", "accept_prob"}
    before = trace_counts()
    fit(mdp, demo, prior, kernel=Barker(), num_warmup=1000, num_samples=8000, seed=1)
    assert trace_counts() == before


def test_a_new_kernel_gets_the_combination_checks():
    mdp, demo, prior, _, _ = three_state_exact_posterior()
    with pytest.raises(ValueError, match="Laplace\\(\\) is not a metric of Barker"):
        fit(mdp, demo, prior, kernel=Barker(), metric=Laplace())
    with pytest.raises(ValueError, match="vectorized' runs with NUTS"):
        fit(mdp, demo, prior, kernel=Barker(), chain_method="vectorized")
