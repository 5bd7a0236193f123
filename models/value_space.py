"""The BIRL posterior in value space, in the spirit of ValueWalk (Bajgar et al., 2024).

For a state reward the Bellman optimality equation is a bijection between rewards
and optimal values. Given values ``V [S]``:

    hard backup:  r(x) = V(x) - gamma * max_a  sum_y P_a(x, y) V(y)
    soft backup:  r(x) = V(x) - tau * logsumexp_a(gamma * sum_y P_a(x, y) V(y) / tau)

and then ``Q(x, a) = r(x) + gamma sum_y P_a(x, y) V(y)`` with ``V = max_a Q`` (or the
soft maximum), so ``V`` is exactly the fixed point of the backup for ``r``. Sampling
``V`` instead of ``r`` replaces value iteration inside the likelihood by one Bellman
sweep.

Change of variables. ``r = g(V)`` with Jacobian ``dg/dV = I - gamma P_pi``, where
``pi`` is the greedy (hard) or softmax (soft) policy of ``gamma P_a V``. The density of
``V`` that gives the reward posterior is

    p(V | H) = p(r = g(V) | H) * |det(I - gamma P_pi)|,

and ``det(I - gamma P_pi) > 0`` (a strictly diagonally dominant M-matrix). Two
posteriors are offered (the ``posterior`` argument of the models):

* ``"stated"`` includes the Jacobian, so the draws of ``r`` are from the posterior
  the user wrote down, the same as sampling rewards. For the hard backup the
  Jacobian is piecewise constant in ``V`` (it changes only where the greedy policy
  does), and its jumps stall NUTS beyond a few dozen states (docs/design/refractive-nuts.md);
  NUTS with refraction at those boundaries (:mod:`inference.kernels.refractive.refraction`) samples
  it exactly. For the soft backup the Jacobian is smooth and NUTS is exact.
* ``"valuewalk"`` drops it, as ValueWalk does: a smooth target that NUTS samples
  fast, but the implied prior on ``r`` is ``p(r) / det(I - gamma P_pi(r))``, not the
  stated one. :func:`valuewalk_reward_model` samples that same posterior on rewards,
  so the two can be checked against each other.

Only state rewards qualify (``StateReward``, or ``PartialStateReward`` whose fixed
states are absorbing: there ``V(x) = r(x) / (1 - gamma)`` is known, only the free
states' values are sampled and the Jacobian is the free-by-free block), with priors
of unbounded support.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints

from models.birl import BIRLProblem, birl_model, observe_actions
from models.demonstration import Demonstration
from models.mdp import MDP
from models.planning import backup, backup_policy, bellman_q
from models.rewards import PartialStateReward, StateReward

__all__ = [
    "reward_from_values",
    "q_from_values",
    "log_abs_det_jacobian",
    "value_space_model",
    "valuewalk_reward_model",
    "POSTERIORS",
    "check_state_reward",
    "check_value_space",
    "value_space_free_states",
]


#: the two posteriors a value-space model can target
POSTERIORS = ("stated", "valuewalk")


def check_posterior(posterior: str) -> str:
    if posterior not in POSTERIORS:
        raise ValueError(f"posterior must be one of {POSTERIORS}, got {posterior!r}")
    return posterior


def reward_from_values(mdp: MDP, values, backup_kind: str = "hard", soft_temperature: float = 1.0):
    """``r = g(V)``: the state reward whose optimal values are ``values`` ``[S]``."""
    continuation = mdp.discount * mdp.expected_next(values)  # [S, A]
    return values - backup(continuation, backup_kind, soft_temperature)


def q_from_values(mdp: MDP, values, backup_kind: str = "hard", soft_temperature: float = 1.0):
    """``(r [S], Q [S, A])`` of the reward whose optimal values are ``values``."""
    reward = reward_from_values(mdp, values, backup_kind, soft_temperature)
    return reward, bellman_q(mdp, reward[:, None], values)


def log_abs_det_jacobian(
    mdp: MDP, values, backup_kind: str = "hard", soft_temperature: float = 1.0, free_states=None
):
    """``log det(I - gamma P_pi)``, the log Jacobian of ``V -> r`` (dense ``O(S^3)``).

    With ``free_states`` only that block: the Jacobian of ``V[free] -> r[free]``.
    """
    continuation = mdp.discount * mdp.expected_next(values)
    policy = backup_policy(continuation, backup_kind, soft_temperature)
    identity = jnp.eye(mdp.num_states, dtype=values.dtype)
    matrix = identity - mdp.discount * mdp.policy_transitions(policy)
    if free_states is not None:
        matrix = matrix[jnp.ix_(free_states, free_states)]
    return jnp.linalg.slogdet(matrix)[1]


def full_values(problem: BIRLProblem, free_values):
    """``V [S]`` from the sampled values: absorbing fixed states get ``r / (1 - gamma)``."""
    model = problem.reward_model
    if not isinstance(model, PartialStateReward):
        return free_values
    fixed = np.array([model.fixed[s] for s in model.fixed_states])
    values = jnp.zeros(model.num_states, free_values.dtype)
    values = values.at[model.fixed_states].set(fixed / (1 - problem.mdp.discount))
    return values.at[model.free_states].set(free_values)


def value_space_free_states(problem: BIRLProblem):
    """Indices of the states whose values are sampled (``None``: all of them)."""
    model = problem.reward_model
    return model.free_states if isinstance(model, PartialStateReward) else None


def check_state_reward(problem: BIRLProblem) -> None:
    """Raise ``ValueError`` unless ``V -> r`` is a bijection for ``problem``'s reward."""
    model = problem.reward_model
    if not isinstance(model, (StateReward, PartialStateReward)):
        raise ValueError(
            "value-space sampling needs a state reward r(x): only then is V -> r a bijection"
        )
    if isinstance(model, PartialStateReward):
        for state in model.fixed_states:
            # the stay probabilities only: the dense [A, S, S] tensor can be gigabytes
            stay = np.asarray(problem.mdp.stay_probabilities(state))
            if not np.allclose(stay, 1.0):
                raise ValueError(
                    f"value-space sampling needs fixed-reward states to be absorbing; state "
                    f"{state} is left with probability {1 - stay.min():.3g}"
                )


def check_value_space(problem: BIRLProblem) -> None:
    """Raise ``ValueError`` unless ``problem`` can be sampled in value space."""
    check_state_reward(problem)
    support = problem.prior.support
    unbounded = support is constraints.real_vector or (
        getattr(support, "base_constraint", None) is constraints.real
    )
    if not unbounded:
        raise ValueError(
            "value-space sampling needs a prior with unbounded support (e.g. Normal, Laplace); "
            f"got support {problem.prior.support}"
        )


def value_space_model(
    problem: BIRLProblem, demonstration: Demonstration, posterior: str = "stated"
):
    """NumPyro model of the reward posterior, parameterised by the optimal values.

    Sites: ``values`` (improper flat base, reweighted by the factors), the
    deterministic ``reward``, ``eta`` when latent, and the observed ``actions`` in
    the plate ``pairs``, as in :func:`models.birl.birl_model`. ``posterior``:
    ``"stated"`` (with the Jacobian) or ``"valuewalk"`` (without).
    """
    kind, soft_temperature = problem.backup
    mdp = problem.mdp
    free = problem.reward_model.param_shape[0]
    free_values = numpyro.sample(
        "values", dist.ImproperUniform(constraints.real_vector, (), (free,))
    )
    values = full_values(problem, free_values)
    reward, q_values = q_from_values(mdp, values, kind, soft_temperature)
    numpyro.deterministic("reward", reward)
    free_states = value_space_free_states(problem)
    some_fixed = free_states is not None
    theta = reward[free_states] if some_fixed else reward
    if some_fixed:
        numpyro.deterministic("theta", theta)
    numpyro.factor("reward_prior", problem.prior.log_prob(theta))
    if posterior == "stated":
        numpyro.factor(
            "jacobian", log_abs_det_jacobian(mdp, values, kind, soft_temperature, free_states)
        )
    eta = numpyro.sample("eta", problem.eta_prior) if problem.latent_eta else problem.eta
    observe_actions(demonstration, eta * q_values)


def valuewalk_reward_model(problem: BIRLProblem, demonstration: Demonstration):
    """ValueWalk's posterior ``p(r | H) / det(I - gamma P_pi(r))``, sampled on rewards.

    The reward-space twin of ``value_space_model(posterior="valuewalk")`` (state
    rewards only). The factor is piecewise constant in ``r`` (it jumps where the
    greedy policy changes), so NUTS mixes well on it only on small MDPs.
    """
    values = birl_model(problem, demonstration).values
    kind, soft_temperature = problem.backup
    log_det = log_abs_det_jacobian(
        problem.mdp, values, kind, soft_temperature, value_space_free_states(problem)
    )
    numpyro.factor("valuewalk_correction", -log_det)
