"""The results of a fit: posterior draws (:class:`Posterior`) or a MAP (:class:`MAPFit`).

Both hold the problem and the demonstration they were fitted to and give the
paper's point estimate (the MAP reward), its action values and greedy policy. The
functions they evaluate are jitted once at module level with the problem as an
argument, so asking a thousand posteriors of one structure for their policy
compiles once.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from inference.results.diagnostics import Diagnostics, diagnose
from inference.workflows.predictive import (
    boltzmann_policy_predictive,
    greedy_policy_predictive,
    q_value_draws,
    replicated_actions,
)
from models.birl import BIRLProblem
from models.checks import check_seed
from models.demonstration import Demonstration, bucket_length
from models.mdp import MDP

__all__ = ["Posterior", "MAPFit"]


@jax.jit
def _q_values(problem: BIRLProblem, theta, mdp: MDP):
    return problem.solve(theta, mdp).q_values


@jax.jit
def _rewards(problem: BIRLProblem, theta):
    return jax.vmap(problem.reward)(theta)


def _log_density(distribution, value):
    # -inf off the support, as BIRLProblem.log_prior (NumPyro does not check it)
    return jnp.where(distribution.support.check(value), distribution.log_prob(value), -jnp.inf)


@jax.jit
def _log_priors(problem: BIRLProblem, params: dict) -> dict:
    """``{site: [draws]}`` each site's log prior density; they sum to ``problem.log_prior``."""
    out = {
        problem.param_site: jax.vmap(partial(_log_density, problem.prior))(
            params[problem.param_site]
        )
    }
    if problem.latent_eta:
        out["eta"] = jax.vmap(partial(_log_density, problem.eta_prior))(params["eta"])
    return out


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
        posterior_predictive: ``{"actions": [chains, draws, n]}`` replicated
            demonstrations (:meth:`with_posterior_predictive`), else ``None``.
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
    posterior_predictive: dict | None = field(default=None, repr=False)
    _idata: object = field(default=None, repr=False)
    _map_params: dict | None = field(default=None, repr=False)

    @property
    def method(self) -> str:
        """The kernel's name (``"nuts"``, ``"mh"``, ``"policywalk"``)."""
        return self.kernel.name

    @property
    def idata(self):
        """ArviZ ``DataTree`` (built on first use; see :func:`inference.results.datatree.to_datatree`)."""
        if self._idata is None:
            from inference.results.datatree import to_datatree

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

    def eta_samples(self) -> np.ndarray:
        """``[draws]`` the confidence of every draw (a fixed ``eta`` repeated), chains stacked."""
        if self.problem.latent_eta:
            return self._flat("eta")
        draws = np.shape(self.samples[self.problem.param_site])[:2]
        return np.full(int(np.prod(draws)), float(self.problem.eta))

    def log_prior_samples(self) -> dict:
        """``{site: [chains, draws]}`` log prior density of every draw, per sampled site.

        The reward parameters' (``reward`` or ``theta``) and, when latent, ``eta``'s:
        their sum is :meth:`~models.birl.BIRLProblem.log_prior`. ArviZ's ``log_prior``
        group, which power-scaling sensitivity (``arviz_stats.psense``) scales.
        """
        params = {k: jnp.asarray(v) for k, v in self.param_samples().items()}
        shape = np.shape(self.samples[self.problem.param_site])[:2]
        return {
            k: np.asarray(v).reshape(shape) for k, v in _log_priors(self.problem, params).items()
        }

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

    def boltzmann_policy_predictive(self, mdp: MDP | None = None) -> np.ndarray:
        """``[S, A]`` the posterior predictive policy ``E[softmax(eta Q_r(x, .))]``.

        The probability, averaged over the draws of the reward (and ``eta``), that the
        demonstrator picks each action in each state: what the replicated actions of
        :meth:`replicated_actions` are drawn from, state by state.
        """
        q_values = jnp.asarray(self.q_value_samples(mdp))
        eta = jnp.asarray(self.eta_samples(), q_values.dtype)
        return np.asarray(boltzmann_policy_predictive(q_values, eta))

    def replicated_actions(self, seed: int = 0) -> np.ndarray:
        """``[chains, draws, n]`` replicated demonstrations at the observed states.

        The posterior predictive of the actions: for every draw ``(r, eta)``, one action
        ``a_i ~ softmax(eta Q_r(x_i, .))`` at each demonstrated state ``x_i`` (in the
        teacher's world). The same ``seed`` gives the same actions.
        """
        key = jax.random.key(check_seed(seed))
        q_values = jnp.asarray(self.q_value_samples())
        eta = jnp.asarray(self.eta_samples(), q_values.dtype)
        actions = replicated_actions(key, q_values, eta, self.demonstration.states)
        shape = np.shape(self.samples[self.problem.param_site])[:2]
        return np.asarray(actions).reshape(shape + (len(self.demonstration),))

    def with_posterior_predictive(self, seed: int = 0) -> Posterior:
        """The same posterior with replicated demonstrations (:meth:`replicated_actions`).

        Its ``idata`` has a ``posterior_predictive`` group (``actions [chain, draw,
        pair]``, beside ``observed_data``), which posterior predictive and LOO-PIT plots
        (``arviz_plots.plot_ppc_rootogram``, ``plot_loo_pit``) read. Replicates cost one
        value iteration per draw, so a fit does not make them unasked.
        """
        predictive = {"actions": self.replicated_actions(seed)}
        return replace(self, posterior_predictive=predictive, _idata=None)

    def mean_reward(self) -> np.ndarray:
        """Posterior mean reward ``[S]`` (or ``[S, A]``)."""
        return self.reward_samples().mean(axis=0)

    # -- diagnostics -------------------------------------------------------------------
    def diagnostics(self, warn: bool = True) -> Diagnostics:
        """R-hat (rank-normalised), bulk/tail ESS, divergences and acceptance rate.

        Warns (:class:`~inference.results.diagnostics.ConvergenceWarning`) when R-hat > 1.01,
        ESS per chain < 100, or there are divergences.
        """
        names = [self.problem.param_site] + (["eta"] if self.problem.latent_eta else [])
        return diagnose(self.idata, names, warn=warn)

    def summary(self):
        """ArviZ summary table of the sampled sites."""
        return self.diagnostics(warn=False).summary
