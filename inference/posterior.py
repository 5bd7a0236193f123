"""The results of a fit: posterior draws (:class:`Posterior`) or a MAP (:class:`MAPFit`).

Both hold the problem and the demonstration they were fitted to and give the
paper's point estimate (the MAP reward), its action values and greedy policy. The
functions they evaluate are jitted once at module level with the problem as an
argument, so asking a thousand posteriors of one structure for their policy
compiles once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from inference.diagnostics import Diagnostics, diagnose
from inference.predictive import greedy_policy_predictive, q_value_draws
from models.birl import BIRLProblem
from models.demonstration import Demonstration, bucket_length
from models.mdp import MDP

__all__ = ["Posterior", "MAPFit"]


@jax.jit
def _q_values(problem: BIRLProblem, theta, mdp: MDP):
    return problem.solve(theta, mdp).q_values


@jax.jit
def _rewards(problem: BIRLProblem, theta):
    return jax.vmap(problem.reward)(theta)


@jax.jit
def _log_joints(problem: BIRLProblem, demonstration: Demonstration, params: dict):
    return jax.vmap(lambda p: problem.log_joint(p, demonstration))(params)


class _PointEstimate:
    """The MAP reward, its values and its greedy policy (needs ``map_params``)."""

    problem: BIRLProblem

    def map_params(self) -> dict:
        raise NotImplementedError

    def map_reward(self) -> np.ndarray:
        """The reward of the MAP parameters, ``[S]`` (or ``[S, A]``): the paper's choice."""
        theta = jnp.asarray(self.map_params()[self.problem.param_site])
        return np.asarray(self.problem.reward(theta))

    def q_values(self, mdp: MDP | None = None) -> np.ndarray:
        """``[S, A]`` values of the MAP reward, planned in ``mdp`` (default: the teacher's)."""
        theta = jnp.asarray(self.map_params()[self.problem.param_site])
        return np.asarray(_q_values(self.problem, theta, mdp or self.problem.mdp))

    def policy(self, mdp: MDP | None = None) -> np.ndarray:
        """``[S]`` greedy action per state for the MAP reward."""
        return np.argmax(self.q_values(mdp), axis=-1)


@dataclass(eq=False)
class MAPFit(_PointEstimate):
    """The MAP of a reward posterior (``fit(..., kernel=MAP())``).

    Attributes:
        problem, demonstration: what was fitted.
        kernel: the :class:`~inference.kernels.MAP` options used.
        params: ``{site: value}`` constrained MAP parameters (``reward`` or
            ``theta``, and ``eta`` when latent).
        log_joint: ``log p(params, H)`` at the optimum.
        restart_log_joints: ``[num_restarts]`` final log joint of every restart.
        nonfinite_steps: ``[num_restarts]`` steps whose gradient was not finite.
    """

    problem: BIRLProblem
    demonstration: Demonstration
    kernel: object
    params: dict
    log_joint: float
    restart_log_joints: np.ndarray
    nonfinite_steps: np.ndarray

    def map_params(self) -> dict:
        return self.params


@dataclass(eq=False)
class Posterior(_PointEstimate):
    """Posterior draws over the reward of a :class:`BIRLProblem`.

    Attributes:
        problem, demonstration: what was fitted.
        kernel, parameterisation, metric: the objects that sampled it.
        samples: ``{site: array [chains, draws, ...]}`` in the constrained space.
        stats: ``{field: [chains, draws]}`` NumPyro's per-draw kernel fields.
        pointwise_log_likelihood: ``[chains, draws, n]`` ``log L_r(x_i, a_i)``.
        laplace: the Laplace approximation of a Laplace metric (else ``None``).
    """

    problem: BIRLProblem
    demonstration: Demonstration
    kernel: object
    parameterisation: object
    metric: object
    samples: dict
    stats: dict
    pointwise_log_likelihood: np.ndarray
    laplace: object = None
    _idata: object = field(default=None, repr=False)
    _map_params: dict | None = field(default=None, repr=False)

    @property
    def method(self) -> str:
        """The kernel's name (``"nuts"``, ``"mh"``, ``"policywalk"``)."""
        return self.kernel.name

    @property
    def idata(self):
        """ArviZ ``DataTree`` (built on first use; see :func:`inference.datatree.to_datatree`)."""
        if self._idata is None:
            from inference.datatree import to_datatree

            self._idata = to_datatree(self)
        return self._idata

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
        return np.asarray(_rewards(self.problem, theta))

    def param_samples(self) -> dict:
        """``{site: [draws, ...]}`` for the reward parameters (and ``eta``), chains stacked."""
        names = [self.problem.param_site] + (["eta"] if self.problem.latent_eta else [])
        return {name: self._flat(name) for name in names}

    def log_joint_samples(self) -> np.ndarray:
        """``[draws]`` log joint density ``log p(theta, H)`` of every draw."""
        params = {k: jnp.asarray(v) for k, v in self.param_samples().items()}
        demo = self.demonstration.padded(bucket_length(len(self.demonstration)))
        return np.asarray(_log_joints(self.problem, demo, params))

    # -- point estimates ---------------------------------------------------------------
    def map_params(self) -> dict:
        """Parameters of the best draw (highest log joint): the sampled MAP."""
        if self._map_params is None:
            best = int(np.argmax(self.log_joint_samples()))
            self._map_params = {k: v[best] for k, v in self.param_samples().items()}
        return self._map_params

    def q_value_samples(self, mdp: MDP | None = None) -> np.ndarray:
        """``[draws, S, A]`` every draw's action values, planned in ``mdp`` (default: teacher's)."""
        theta = jnp.asarray(self._flat(self.problem.param_site))
        return np.asarray(q_value_draws(self.problem, theta, mdp or self.problem.mdp))

    def greedy_policy_predictive(self, mdp: MDP | None = None, atol: float = 1e-6) -> np.ndarray:
        """``[S, A]`` posterior probability that each action is optimal in each state.

        The posterior predictive of the greedy policy: over the draws, the share whose
        greedy policy picks the action (ties within ``atol`` split evenly). It is what
        a learner acting on the posterior does, and where it is unsure.
        """
        q_values = jnp.asarray(self.q_value_samples(mdp))
        return np.asarray(greedy_policy_predictive(q_values, atol))

    def mean_reward(self) -> np.ndarray:
        """Posterior mean reward ``[S]`` (or ``[S, A]``)."""
        return self.reward_samples().mean(axis=0)

    # -- diagnostics -------------------------------------------------------------------
    def diagnostics(self, warn: bool = True) -> Diagnostics:
        """R-hat (rank-normalised), bulk/tail ESS, divergences and acceptance rate.

        Warns (:class:`~inference.diagnostics.ConvergenceWarning`) when R-hat > 1.01,
        ESS per chain < 100, or there are divergences.
        """
        names = [self.problem.param_site] + (["eta"] if self.problem.latent_eta else [])
        return diagnose(self.idata, names, warn=warn)

    def summary(self):
        """ArviZ summary table of the sampled sites."""
        return self.diagnostics(warn=False).summary
