"""The result of a fit: posterior draws, the MAP reward, policies and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from inference.diagnostics import Diagnostics, diagnose
from models.birl import BIRLProblem
from models.mdp import MDP

__all__ = ["Posterior"]


@dataclass(eq=False)
class Posterior:
    """Posterior over the reward of a :class:`BIRLProblem`.

    Attributes:
        problem: what was fitted.
        method: ``"nuts"``, ``"mh"``, ``"policywalk"`` or ``"map"``.
        samples: ``{site: array [chains, draws, ...]}`` in the constrained space
            (for ``"map"``: one chain of one draw, the optimum).
        idata: ArviZ ``DataTree`` with ``posterior``, ``log_likelihood``,
            ``sample_stats`` and ``observed_data`` (``None`` for ``"map"``).
        mcmc: the ``numpyro.infer.MCMC`` object (``None`` for ``"map"``).
    """

    problem: BIRLProblem
    method: str
    samples: dict
    idata: object = None
    mcmc: object = None
    _map_params: dict | None = field(default=None, repr=False)

    # -- draws -------------------------------------------------------------------------
    @property
    def num_chains(self) -> int:
        return int(np.shape(self.samples[self.problem.param_site])[0])

    def _flat(self, name: str) -> np.ndarray:
        value = np.asarray(self.samples[name])
        return value.reshape((-1,) + value.shape[2:])

    def reward_samples(self) -> np.ndarray:
        """Rewards ``[draws, S]`` (or ``[draws, S, A]``), all chains stacked."""
        if "reward" in self.samples:
            return self._flat("reward")
        theta = jnp.asarray(self._flat(self.problem.param_site))
        return np.asarray(jax.vmap(self.problem.reward)(theta))

    def param_samples(self) -> dict:
        """``{site: [draws, ...]}`` for the sampled sites, chains stacked."""
        names = [self.problem.param_site] + (["eta"] if self.problem.latent_eta else [])
        return {name: self._flat(name) for name in names}

    def log_joint_samples(self, batch_size: int = 1024) -> np.ndarray:
        """``[draws]`` log joint density ``log p(theta, H)`` of every draw."""
        params = {k: jnp.asarray(v) for k, v in self.param_samples().items()}
        log_joint = jax.jit(jax.vmap(self.problem.log_joint))
        n = next(iter(params.values())).shape[0]
        parts = [
            np.asarray(log_joint({k: v[i : i + batch_size] for k, v in params.items()}))
            for i in range(0, n, batch_size)
        ]
        return np.concatenate(parts)

    # -- point estimates ---------------------------------------------------------------
    def map_params(self) -> dict:
        """Parameters of the MAP: the optimum (``"map"``) or the best draw (MCMC)."""
        if self._map_params is None:
            best = int(np.argmax(self.log_joint_samples()))
            self._map_params = {k: v[best] for k, v in self.param_samples().items()}
        return self._map_params

    def map_reward(self) -> np.ndarray:
        """The reward of the MAP parameters, ``[S]`` (or ``[S, A]``): the paper's choice."""
        theta = jnp.asarray(self.map_params()[self.problem.param_site])
        return np.asarray(self.problem.reward(theta))

    def mean_reward(self) -> np.ndarray:
        """Posterior mean reward ``[S]`` (or ``[S, A]``)."""
        return self.reward_samples().mean(axis=0)

    def q_values(self, mdp: MDP | None = None) -> np.ndarray:
        """``[S, A]`` values of the MAP reward, planned in ``mdp`` (default: the teacher's)."""
        theta = jnp.asarray(self.map_params()[self.problem.param_site])
        return np.asarray(self.problem.solve(theta, mdp).q_values)

    def policy(self, mdp: MDP | None = None) -> np.ndarray:
        """``[S]`` greedy action per state for the MAP reward."""
        return np.argmax(self.q_values(mdp), axis=-1)

    # -- diagnostics -------------------------------------------------------------------
    def diagnostics(self, warn: bool = True) -> Diagnostics:
        """R-hat (rank-normalised), bulk/tail ESS, divergences and acceptance rate.

        Warns (:class:`~inference.diagnostics.ConvergenceWarning`) when R-hat > 1.01,
        ESS per chain < 100, or there are divergences.
        """
        if self.idata is None:
            raise ValueError("a MAP fit has no chains to diagnose; use an MCMC method")
        names = [self.problem.param_site] + (["eta"] if self.problem.latent_eta else [])
        return diagnose(self.idata, names, warn=warn)

    def summary(self):
        """ArviZ summary table of the sampled sites."""
        return self.diagnostics(warn=False).summary
