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

and ``det(I - gamma P_pi) > 0`` (a strictly diagonally dominant M-matrix). The
Jacobian term is included by default (``jacobian=True``), so the draws of ``r``
are from the same posterior as NUTS on rewards; for the hard backup it is piecewise
constant in ``V`` (it changes only where the greedy policy does). ``jacobian=False``
drops it: cheaper on large MDPs, but then the implied prior on ``r`` is no longer
the stated one.

Only state rewards (``StateReward``) and priors with unbounded support qualify.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from numpyro.distributions import constraints

from models.birl import BIRLProblem
from models.mdp import MDP
from models.planning import backup, backup_policy, bellman_q
from models.rewards import StateReward

__all__ = [
    "reward_from_values",
    "q_from_values",
    "log_abs_det_jacobian",
    "value_space_model",
    "check_value_space",
]


def reward_from_values(mdp: MDP, values, backup_kind: str = "hard", temperature: float = 1.0):
    """``r = g(V)``: the state reward whose optimal values are ``values`` ``[S]``."""
    continuation = mdp.discount * mdp.expected_next(values)  # [S, A]
    return values - backup(continuation, backup_kind, temperature)


def q_from_values(mdp: MDP, values, backup_kind: str = "hard", temperature: float = 1.0):
    """``(r [S], Q [S, A])`` of the reward whose optimal values are ``values``."""
    reward = reward_from_values(mdp, values, backup_kind, temperature)
    return reward, bellman_q(mdp, reward[:, None], values)


def log_abs_det_jacobian(mdp: MDP, values, backup_kind: str = "hard", temperature: float = 1.0):
    """``log det(I - gamma P_pi)``, the log Jacobian of ``V -> r`` (dense ``O(S^3)``)."""
    continuation = mdp.discount * mdp.expected_next(values)
    policy = backup_policy(continuation, backup_kind, temperature)
    identity = jnp.eye(mdp.num_states, dtype=values.dtype)
    return jnp.linalg.slogdet(identity - mdp.discount * mdp.policy_transitions(policy))[1]


def check_value_space(problem: BIRLProblem) -> None:
    """Raise ``ValueError`` unless ``problem`` can be sampled in value space."""
    if not isinstance(problem.reward_model, StateReward):
        raise ValueError(
            "value-space sampling needs a state reward r(x): only then is V -> r a bijection"
        )
    support = problem.prior.support
    unbounded = support is constraints.real_vector or (
        getattr(support, "base_constraint", None) is constraints.real
    )
    if not unbounded:
        raise ValueError(
            "value-space sampling needs a prior with unbounded support (e.g. Normal, Laplace); "
            f"got support {problem.prior.support}"
        )


def value_space_model(problem: BIRLProblem, actions=None, jacobian: bool = True):
    """NumPyro model of the reward posterior, parameterised by the optimal values.

    Sites: ``values`` (improper flat base, reweighted by the factors), the
    deterministic ``reward``, ``eta`` when latent, and the observed ``actions`` in
    the plate ``pairs``, as in :func:`models.birl.birl_model`.
    """
    kind = problem.planning.get("backup_kind", "hard")
    temperature = problem.planning.get("temperature", 1.0)
    mdp = problem.mdp
    actions = problem.demonstration.actions if actions is None else actions
    values = numpyro.sample(
        "values", dist.ImproperUniform(constraints.real_vector, (), (mdp.num_states,))
    )
    reward, q_values = q_from_values(mdp, values, kind, temperature)
    numpyro.deterministic("reward", reward)
    numpyro.factor("reward_prior", problem.prior.log_prob(reward))
    if jacobian:
        numpyro.factor("jacobian", log_abs_det_jacobian(mdp, values, kind, temperature))
    eta = numpyro.sample("eta", problem.eta_prior) if problem.latent_eta else problem.eta
    states = problem.demonstration.states
    with numpyro.plate("pairs", states.shape[0]):
        numpyro.sample("actions", dist.Categorical(logits=eta * q_values[states]), obs=actions)
