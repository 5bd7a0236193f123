"""Bayesian inverse reinforcement learning as a NumPyro model.

Generative story: ``theta ~ prior``; ``r = reward_model(theta)``; ``Q_r`` by value
iteration in the (teacher's) world model; optionally ``eta ~ eta_prior``; each
observed action ``a_i ~ Categorical(logits = eta * Q_r(x_i, .))``. The observed
actions sit in a plate, so pointwise log-likelihoods (for PSIS-LOO) come for free.

:class:`BIRLProblem` gathers what defines one posterior and offers both the NumPyro
model (for NUTS and MH) and the same log joint density as a pure JAX function
(for MAP, PolicyWalk and batched fits).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from models.demonstration import Demonstration
from models.likelihood import pointwise_log_likelihood
from models.mdp import MDP
from models.planning import optimal_actions, value_iteration
from models.priors import prior_for_shape
from models.rewards import RewardModel, StateReward

__all__ = ["BIRLProblem", "birl_model"]


@dataclass(frozen=True, eq=False)
class BIRLProblem:
    """Everything that defines a reward posterior.

    Args:
        mdp: the demonstrator's (teacher's) world model.
        demonstration: the observed pairs.
        prior: NumPyro distribution over ``theta``; scalar means i.i.d. components.
        eta: fixed confidence ``eta > 0`` (ignored when ``eta_prior`` is given).
        eta_prior: optional hyperprior over ``eta`` (positive support).
        reward_model: maps ``theta`` to the reward (default: state reward).
        planning: keyword options of :func:`models.planning.value_iteration`.
    """

    mdp: MDP
    demonstration: Demonstration
    prior: dist.Distribution
    eta: float = 1.0
    eta_prior: dist.Distribution | None = None
    reward_model: RewardModel | None = None
    planning: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.mdp, MDP):
            raise ValueError(f"mdp must be an MDP, got {type(self.mdp).__name__}")
        if not isinstance(self.demonstration, Demonstration):
            raise ValueError(
                f"demonstration must be a Demonstration, got {type(self.demonstration).__name__}"
            )
        demo = self.demonstration
        if (demo.num_states, demo.num_actions) != (self.mdp.num_states, self.mdp.num_actions):
            raise ValueError(
                f"the demonstration was built for {demo.num_states} states and "
                f"{demo.num_actions} actions, the MDP has {self.mdp.num_states} and "
                f"{self.mdp.num_actions}"
            )
        reward_model = self.reward_model or StateReward(self.mdp.num_states)
        object.__setattr__(self, "reward_model", reward_model)
        object.__setattr__(self, "prior", prior_for_shape(self.prior, reward_model.param_shape))
        if self.eta_prior is None:
            eta = np.asarray(self.eta, dtype=float)
            if eta.shape != () or not np.isfinite(eta) or eta <= 0:
                raise ValueError(f"eta must be a positive finite number, got {self.eta}")
            object.__setattr__(self, "eta", float(eta))
        elif not isinstance(self.eta_prior, dist.Distribution):
            raise ValueError(
                f"eta_prior must be a numpyro Distribution, got {type(self.eta_prior).__name__}"
            )
        elif self.eta_prior.batch_shape or self.eta_prior.event_shape:
            raise ValueError("eta_prior must be a scalar distribution")
        elif float(getattr(self.eta_prior.support, "lower_bound", -np.inf)) < 0:
            raise ValueError(
                f"eta_prior must have non-negative support (eta > 0), got {self.eta_prior.support}"
            )
        reward = reward_model(self.prior.sample(jax.random.key(0)))
        if reward.shape not in (
            (self.mdp.num_states,),
            (self.mdp.num_states, self.mdp.num_actions),
        ):
            raise ValueError(
                f"reward_model gives rewards of shape {reward.shape}; expected "
                f"[{self.mdp.num_states}] or [{self.mdp.num_states}, {self.mdp.num_actions}]"
            )

    # -- names -------------------------------------------------------------------------
    @property
    def param_site(self) -> str:
        """Name of the sampled reward parameter: ``reward``, or ``theta`` when mapped."""
        return "reward" if self.reward_model.is_identity else "theta"

    @property
    def latent_eta(self) -> bool:
        return self.eta_prior is not None

    @property
    def backup(self) -> tuple[str, float]:
        """``(backup_kind, temperature)`` of the Bellman backup in ``planning``."""
        return self.planning.get("backup_kind", "hard"), self.planning.get("temperature", 1.0)

    # -- pure functions ----------------------------------------------------------------
    def reward(self, theta):
        """``[S]`` or ``[S, A]`` reward for parameters ``theta``."""
        return self.reward_model(theta)

    def solve(self, theta, mdp: MDP | None = None):
        """Value iteration for the reward of ``theta`` (in ``mdp``, default the teacher's)."""
        return value_iteration(mdp or self.mdp, self.reward(theta), **self.planning)

    def eta_of(self, params):
        return params["eta"] if self.latent_eta else self.eta

    def log_prior(self, params):
        """``log p(theta) [+ log p(eta)]``; ``-inf`` outside the prior's support."""
        theta = params[self.param_site]
        # NumPyro does not check supports by default; samplers that move in the
        # constrained space (PolicyWalk) rely on this to reject steps off the box.
        lp = jnp.where(self.prior.support.check(theta), self.prior.log_prob(theta), -jnp.inf)
        if self.latent_eta:
            eta = params["eta"]
            lp = lp + jnp.where(
                self.eta_prior.support.check(eta), self.eta_prior.log_prob(eta), -jnp.inf
            )
        return lp

    def pointwise_log_likelihood(self, params, actions=None, states=None):
        """``[n]`` log-likelihood of each pair; ``actions``/``states`` may replace H's."""
        actions = self.demonstration.actions if actions is None else actions
        states = self.demonstration.states if states is None else states
        q_values = self.solve(params[self.param_site]).q_values
        return pointwise_log_likelihood(q_values, self.eta_of(params), states, actions)

    def log_joint(self, params, actions=None, states=None):
        """``log p(theta, eta) + log L_r(H)`` in the constrained space (no Jacobian).

        ``actions`` and ``states`` (``[n]`` each) replace the demonstration's, so one
        problem can be ``vmap``-ed over many demonstrations of the same length.
        """
        return self.log_prior(params) + jnp.sum(
            self.pointwise_log_likelihood(params, actions, states)
        )

    def greedy_policy(self, theta, mdp: MDP | None = None):
        """``[S]`` argmax action of ``Q_r`` (the first among ties)."""
        return jnp.argmax(self.solve(theta, mdp).q_values, axis=-1)

    def optimal_action_sets(self, theta, mdp: MDP | None = None, atol: float = 1e-6):
        """``[S, A]`` mask of all optimal actions for the reward of ``theta``."""
        return optimal_actions(self.solve(theta, mdp).q_values, atol)


def birl_model(
    problem: BIRLProblem, actions=None, record: bool = False, value_jacobian: bool = True
):
    """The NumPyro model of a :class:`BIRLProblem`.

    Sites: ``reward`` (or ``theta`` plus a deterministic ``reward``), ``eta`` when
    latent, and the observed ``actions`` inside the plate ``pairs``. With
    ``record=True`` also deterministic ``q_values [S, A]`` and ``policy [S, A]``
    (the Boltzmann policy).

    Args:
        problem: the posterior's definition.
        actions: ``[n]`` observed actions (default: the demonstration's).
        record: add the deterministic sites.
        value_jacobian: ``False`` adds the factor ``-log det(I - gamma P_pi(r))``, so
            that the rewards follow the posterior that value-space sampling without
            its Jacobian targets (:mod:`models.value_space`; state rewards only).
    """
    actions = problem.demonstration.actions if actions is None else actions
    theta = numpyro.sample(problem.param_site, problem.prior)
    reward = problem.reward(theta)
    if not problem.reward_model.is_identity:
        numpyro.deterministic("reward", reward)
    eta = numpyro.sample("eta", problem.eta_prior) if problem.latent_eta else problem.eta
    solution = value_iteration(problem.mdp, reward, **problem.planning)
    q_values = solution.q_values
    if not value_jacobian:
        from models.value_space import log_abs_det_jacobian, value_space_free_states

        kind, temperature = problem.backup
        log_det = log_abs_det_jacobian(
            problem.mdp, solution.values, kind, temperature, value_space_free_states(problem)
        )
        numpyro.factor("value_jacobian", -log_det)
    logits = eta * q_values
    if record:
        numpyro.deterministic("q_values", q_values)
        numpyro.deterministic("policy", jax.nn.softmax(logits, axis=-1))
    states = problem.demonstration.states
    with numpyro.plate("pairs", states.shape[0]):
        numpyro.sample("actions", dist.Categorical(logits=logits[states]), obs=actions)
