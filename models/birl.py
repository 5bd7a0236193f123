"""Bayesian inverse reinforcement learning as a NumPyro model.

Generative story: ``theta ~ prior``; ``r = reward_model(theta)``; ``Q_r`` by value
iteration in the (teacher's) world model; optionally ``eta ~ eta_prior``; each
observed action ``a_i ~ Categorical(logits = eta * Q_r(x_i, .))``. The observed
actions sit in a plate, so pointwise log-likelihoods (for PSIS-LOO) come for free.

Model and data apart: a :class:`BIRLProblem` is the static part (world model, reward
model, prior, the likelihood's ``eta``, planning options) and the
:class:`~models.demonstration.Demonstration` is the data; every density takes both,
``log_joint(params, demonstration)``. Both are pytrees. Their *structure* (the
MDP's size, the reward model, the prior's family, the planning options, whether
``eta`` is latent, the number of pairs) decides a compiled program; their *values*
(transition probabilities, prior parameters, a fixed ``eta``, the pairs) are its
arguments. A loop of fits of one structure therefore compiles once.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jax import lax

from models.checks import device_array
from models.demonstration import Demonstration
from models.likelihood import pointwise_log_likelihood
from models.mdp import MDP
from models.planning import optimal_actions, value_iteration, value_jacobian
from models.priors import prior_for_shape
from models.rewards import RewardModel, StateReward
from models.sorted_leaves import SortedLeaves

__all__ = [
    "BIRLProblem",
    "birl_model",
    "PLANNING_OPTIONS",
    "WARM_STARTS",
    "Reference",
    "MAX_TANGENT_PARAMETERS",
]

#: options of :func:`models.planning.value_iteration` a problem may fix
SOLVER_OPTIONS = (
    "backup_kind",
    "soft_temperature",
    "tolerance",
    "max_iterations",
    "adjoint",
    "solver",
)

#: the planning options: the solver's, and where each value iteration starts
PLANNING_OPTIONS = SOLVER_OPTIONS + ("warm_start",)

#: where each value iteration of the likelihood starts (planning option ``warm_start``):
#: ``"zeros"``; ``"reference"``, the values ``V(theta_0)`` of a reference point; or
#: ``"tangent"``, their first-order prediction ``V(theta_0) + J (theta - theta_0)``
#: with ``J = dV/dtheta`` at ``theta_0`` (exact while the greedy policy is that of
#: ``theta_0``: under the hard backup ``V`` is linear in ``r`` on each policy's region)
WARM_STARTS = ("zeros", "reference", "tangent")

#: the most reward parameters of ``warm_start="tangent"``: its ``[S, P]`` Jacobian takes
#: ``P`` forward tangent solves to build and ``S * P`` floats to keep
MAX_TANGENT_PARAMETERS = 64


class Reference(NamedTuple):
    """The point that ``warm_start`` starts value iteration from (a pytree of arrays)."""

    theta: jax.Array
    """``[*P]`` reference reward parameters ``theta_0``."""
    values: jax.Array
    """``[S]`` their optimal values ``V(theta_0)``."""
    tangent: jax.Array | None
    """``[S, *P]`` ``dV/dtheta`` at ``theta_0`` (``warm_start="tangent"``), else ``None``."""


def _float_leaves(tree):
    """Numeric leaves as arrays of the default float dtype, not weakly typed.

    ``uniform_box(-2, 2)`` holds Python ints and ``uniform_box()`` Python floats; jit
    would see ``i32``, weak ``f32`` or ``f32`` and compile a program for each.
    """
    dtype = jnp.result_type(float)

    def convert(x):
        x = jnp.asarray(x)
        if jnp.issubdtype(x.dtype, jnp.integer) or jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(x, dtype)
        return x

    return jax.tree.map(convert, tree)


def _check_eta_prior(eta_prior) -> None:
    if not isinstance(eta_prior, dist.Distribution):
        raise ValueError(
            f"eta_prior must be a numpyro Distribution, got {type(eta_prior).__name__}"
        )
    if eta_prior.batch_shape or eta_prior.event_shape:
        raise ValueError("eta_prior must be a scalar distribution")
    if float(getattr(eta_prior.support, "lower_bound", -np.inf)) < 0:
        raise ValueError(
            f"eta_prior must have non-negative support (eta > 0), got {eta_prior.support}"
        )


def _check_planning(planning) -> tuple:
    planning = dict(planning or {})
    for name, value in planning.items():
        if name not in PLANNING_OPTIONS:
            raise ValueError(f"planning option {name!r} is not one of {PLANNING_OPTIONS}")
        try:
            hash(value)
        except TypeError:
            raise ValueError(f"planning option {name!r} must be a plain value, got {value!r}")
    if planning.get("warm_start", "zeros") not in WARM_STARTS:
        raise ValueError(
            f"planning option 'warm_start' must be one of {WARM_STARTS}, "
            f"got {planning['warm_start']!r}"
        )
    return tuple(sorted(planning.items()))


def _check_warm_start(planning: tuple, param_shape: tuple) -> None:
    """Refuse ``warm_start="tangent"`` where its Jacobian would be too large to build."""
    size = int(np.prod(param_shape))
    if dict(planning).get("warm_start") == "tangent" and size > MAX_TANGENT_PARAMETERS:
        raise ValueError(
            f"planning option 'warm_start'='tangent' keeps an [S, P] Jacobian, built by P "
            f"forward tangent solves: P = {size} reward parameters, more than "
            f"{MAX_TANGENT_PARAMETERS}; use 'reference'"
        )


@jax.tree_util.register_pytree_node_class
class BIRLProblem:
    """Everything that defines a reward posterior, except the demonstration.

    Args:
        mdp: the demonstrator's (teacher's) world model.
        prior: NumPyro distribution over ``theta``; scalar means i.i.d. components.
            Default ``Uniform(-1, 1)``, the paper's box.
        eta: fixed confidence ``eta > 0`` of the Boltzmann likelihood.
        eta_prior: hyperprior over ``eta`` (positive support); ``eta`` is then latent
            and ``eta`` above is not used (give one or the other).
        reward_model: maps ``theta`` to the reward (default: state reward).
        planning: options of :func:`models.planning.value_iteration`
            (:data:`PLANNING_OPTIONS`), e.g. ``{"backup_kind": "soft"}``, and
            ``warm_start`` (:data:`WARM_STARTS`): where each value iteration of the
            likelihood starts once a :class:`Reference` is set
            (:meth:`with_reference`; :class:`~inference.kernels.NUTS` sets it at a
            short MAP search). It changes the cost, not the answer: the same tolerance.
    """

    def __init__(
        self,
        mdp: MDP,
        prior: dist.Distribution | None = None,
        *,
        eta: float | None = None,
        eta_prior: dist.Distribution | None = None,
        reward_model: RewardModel | None = None,
        planning: dict | None = None,
    ):
        if not isinstance(mdp, MDP):
            raise ValueError(f"mdp must be an MDP, got {type(mdp).__name__}")
        reward_model = reward_model or StateReward(mdp.num_states)
        if not isinstance(reward_model, RewardModel):
            raise ValueError(
                f"reward_model must be a RewardModel, got {type(reward_model).__name__}"
            )
        prior = dist.Uniform(-1.0, 1.0) if prior is None else prior
        prior = _float_leaves(prior_for_shape(prior, reward_model.param_shape))
        if eta_prior is not None:
            _check_eta_prior(eta_prior)
            if eta is not None:
                raise ValueError("give a fixed eta or an eta_prior, not both")
            eta = 1.0  # a placeholder leaf: the latent eta is sampled
        eta = 1.0 if eta is None else eta
        eta_value = np.asarray(eta, dtype=float)
        if eta_value.shape != () or not np.isfinite(eta_value) or eta_value <= 0:
            raise ValueError(f"eta must be a positive finite number, got {eta}")
        self.mdp = mdp
        self.prior = prior
        self.eta = device_array(float(eta_value), jnp.result_type(float))
        self.eta_prior = None if eta_prior is None else _float_leaves(eta_prior)
        self.reward_model = reward_model
        self._planning = _check_planning(planning)
        _check_warm_start(self._planning, reward_model.param_shape)
        self.reference = None
        parameters = jax.ShapeDtypeStruct(reward_model.param_shape, jnp.result_type(float))
        reward = jax.eval_shape(reward_model, parameters)
        if reward.shape not in ((mdp.num_states,), (mdp.num_states, mdp.num_actions)):
            raise ValueError(
                f"reward_model gives rewards of shape {reward.shape}; expected "
                f"[{mdp.num_states}] or [{mdp.num_states}, {mdp.num_actions}]"
            )
        if reward.shape == (mdp.num_states,) and mdp.num_actions > 1:
            if mdp.actions_differ() is False:
                raise ValueError(
                    "a state reward cannot tell this MDP's actions apart: every action "
                    "leads to the same successor distribution in every state, so Q_r(x, a) "
                    "is the same for all a and a demonstration says nothing about r (the "
                    "posterior would be the prior); use "
                    f"StateActionReward({mdp.num_states}, {mdp.num_actions}), or features "
                    "of the actions in LinearReward"
                )

    # -- pytree ------------------------------------------------------------------------
    def tree_flatten(self):
        # the priors' leaves sorted by name: the same program in every process
        prior, eta_prior = SortedLeaves(self.prior), SortedLeaves(self.eta_prior)
        return (self.mdp, prior, self.eta, eta_prior, self.reference), (
            self.reward_model,
            self._planning,
        )

    @classmethod
    def tree_unflatten(cls, aux, children):
        problem = object.__new__(cls)
        problem.mdp, prior, problem.eta, eta_prior, problem.reference = children
        problem.prior, problem.eta_prior = prior.distribution, eta_prior.distribution
        problem.reward_model, problem._planning = aux
        return problem

    def __repr__(self) -> str:
        eta = "latent" if self.latent_eta else float(self.eta)
        return (
            f"BIRLProblem(states={self.mdp.num_states}, actions={self.mdp.num_actions}, "
            f"prior={type(self.prior).__name__}, eta={eta}, "
            f"reward_model={type(self.reward_model).__name__})"
        )

    # -- names -------------------------------------------------------------------------
    @property
    def planning(self) -> dict:
        """Options of :func:`models.planning.value_iteration` for this problem (the
        solver's; not ``warm_start``, which is :attr:`warm_start`)."""
        return {k: v for k, v in self._planning if k in SOLVER_OPTIONS}

    @property
    def warm_start(self) -> str:
        """Where the likelihood's value iterations start (:data:`WARM_STARTS`)."""
        return dict(self._planning).get("warm_start", "zeros")

    def with_planning(self, **options) -> BIRLProblem:
        """This problem with the planning options ``options`` added (checked as at
        construction; a reference set is dropped, since it was for the old options)."""
        planning = _check_planning(dict(self._planning) | options)
        _check_warm_start(planning, self.reward_model.param_shape)
        return self._replace(_planning=planning, reference=None)

    def _replace(self, **attributes) -> BIRLProblem:
        """A shallow copy with ``attributes`` set (the construction's checks not rerun)."""
        problem = object.__new__(type(self))
        problem.__dict__.update(self.__dict__ | attributes)
        return problem

    def with_reference(self, theta) -> BIRLProblem:
        """This problem with its :class:`Reference` at ``theta`` (traceable).

        Args:
            theta: ``[*P]`` reward parameters (a mode, say); with ``warm_start="zeros"``
                the problem is returned unchanged.
        """
        if self.warm_start == "zeros":
            return self
        theta = jnp.asarray(theta, jnp.result_type(float))
        values = self.solve(theta).values
        tangent = None
        if self.warm_start == "tangent":
            # P forward tangents of the fixed point, each [S] (not jacrev's S adjoints)
            tangent = value_jacobian(self.mdp, self.reward, theta, values, **self.planning)
        return self._replace(reference=Reference(theta, lax.stop_gradient(values), tangent))

    def values_init(self, theta):
        """``[S]`` start of the value iteration for ``theta`` (``None``: zeros).

        The reference's values, or their first-order prediction at ``theta``; no
        gradient flows through it (the solve's gradient is the implicit one).
        """
        reference = self.reference
        if self.warm_start == "zeros" or reference is None:
            return None
        if reference.tangent is None:
            return reference.values
        step = jnp.asarray(theta) - reference.theta
        axes = (tuple(range(1, reference.tangent.ndim)), tuple(range(step.ndim)))
        return lax.stop_gradient(reference.values + jnp.tensordot(reference.tangent, step, axes))

    @property
    def param_site(self) -> str:
        """Name of the sampled reward parameter: ``reward``, or ``theta`` when mapped."""
        return "reward" if self.reward_model.is_identity else "theta"

    @property
    def latent_eta(self) -> bool:
        return self.eta_prior is not None

    @property
    def backup(self) -> tuple[str, float]:
        """``(backup_kind, soft_temperature)`` of the Bellman backup."""
        planning = self.planning
        return planning.get("backup_kind", "hard"), planning.get("soft_temperature", 1.0)

    def check_demonstration(self, demonstration: Demonstration) -> Demonstration:
        """``demonstration``, checked to be one of this problem's world."""
        if not isinstance(demonstration, Demonstration):
            raise ValueError(
                f"demonstration must be a Demonstration, got {type(demonstration).__name__}"
            )
        seen = (demonstration.num_states, demonstration.num_actions)
        if seen != (self.mdp.num_states, self.mdp.num_actions):
            raise ValueError(
                f"the demonstration was built for {seen[0]} states and {seen[1]} actions, "
                f"the MDP has {self.mdp.num_states} and {self.mdp.num_actions}"
            )
        return demonstration

    # -- pure functions ----------------------------------------------------------------
    def reward(self, theta):
        """``[S]`` or ``[S, A]`` reward for parameters ``theta``."""
        return self.reward_model(theta)

    def solve(self, theta, mdp: MDP | None = None):
        """Value iteration for the reward of ``theta`` (in ``mdp``, default the teacher's,
        from the :meth:`values_init` there)."""
        values_init = None if mdp is not None else self.values_init(theta)
        return value_iteration(
            mdp or self.mdp, self.reward(theta), values_init=values_init, **self.planning
        )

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

    def pointwise_log_likelihood(self, params, demonstration: Demonstration, q_values=None):
        """``[n]`` ``log L_r(x_i, a_i)`` of each pair (unweighted)."""
        if q_values is None:
            q_values = self.solve(params[self.param_site]).q_values
        return pointwise_log_likelihood(
            q_values, self.eta_of(params), demonstration.states, demonstration.actions
        )

    def log_likelihood(self, params, demonstration: Demonstration, q_values=None):
        """``sum_i w_i log L_r(x_i, a_i)`` (the weights drop padded pairs)."""
        pointwise = self.pointwise_log_likelihood(params, demonstration, q_values)
        return jnp.sum(demonstration.weights * pointwise)

    def log_joint(self, params, demonstration: Demonstration):
        """``log p(theta, eta) + log L_r(H)`` in the constrained space (no Jacobian)."""
        return self.log_prior(params) + self.log_likelihood(params, demonstration)

    def greedy_policy(self, theta, mdp: MDP | None = None):
        """``[S]`` argmax action of ``Q_r`` (the first among ties)."""
        return jnp.argmax(self.solve(theta, mdp).q_values, axis=-1)

    def optimal_action_sets(self, theta, mdp: MDP | None = None, atol: float = 1e-6):
        """``[S, A]`` mask of all optimal actions for the reward of ``theta``."""
        return optimal_actions(self.solve(theta, mdp).q_values, atol)


def observe_actions(demonstration: Demonstration, logits):
    """The observed ``actions`` site: ``a_i ~ Categorical(logits[x_i])``, weighted by ``w_i``.

    Args:
        demonstration: the pairs (``[n]`` states, actions, weights).
        logits: ``[S, A]`` ``eta * Q``.
    """
    with numpyro.plate("pairs", demonstration.states.shape[0]):
        with numpyro.handlers.scale(scale=demonstration.weights):
            numpyro.sample(
                "actions",
                dist.Categorical(logits=logits[demonstration.states]),
                obs=demonstration.actions,
            )


def birl_model(problem: BIRLProblem, demonstration: Demonstration, record: bool = False):
    """The NumPyro model of a reward posterior, sampled in reward space.

    Sites: ``reward`` (or ``theta`` plus a deterministic ``reward``), ``eta`` when
    latent, and the observed ``actions`` inside the plate ``pairs``. With
    ``record=True`` also deterministic ``q_values [S, A]`` and ``policy [S, A]``
    (the Boltzmann policy).

    Returns:
        the :class:`~models.planning.Solution` of the sampled reward.
    """
    theta = numpyro.sample(problem.param_site, problem.prior)
    reward = problem.reward(theta)
    if not problem.reward_model.is_identity:
        numpyro.deterministic("reward", reward)
    eta = numpyro.sample("eta", problem.eta_prior) if problem.latent_eta else problem.eta
    values_init = problem.values_init(theta)
    solution = value_iteration(problem.mdp, reward, values_init=values_init, **problem.planning)
    q_values = solution.q_values
    logits = eta * q_values
    if record:
        numpyro.deterministic("q_values", q_values)
        numpyro.deterministic("policy", jax.nn.softmax(logits, axis=-1))
    observe_actions(demonstration, logits)
    return solution
