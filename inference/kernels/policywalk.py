"""PolicyWalk (Ramachandran & Amir, 2007): the classic BIRL sampler, as an ``MCMCKernel``.

Metropolis-Hastings on the lattice ``theta in origin + delta * Z^d``: each step picks
one component uniformly and moves it by ``+delta`` or ``-delta`` (a symmetric
proposal). The action values of the proposed reward are found by policy iteration
*started from the current policy*, which is what makes the walk cheap: a small move
rarely changes the optimal policy, so one policy evaluation usually confirms it.

The chain samples the posterior restricted to the lattice, i.e. the continuous
posterior discretised with cell size ``delta``. For a box prior ``[low, high]`` the
lattice is the set of cell centres ``low + delta (k + 1/2)``. Only the hard backup
(the paper's) and a fixed ``eta`` are supported. Samples are in the constrained
space (no transform), so ``postprocess_fn`` is the identity.
"""

from __future__ import annotations

from collections import namedtuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jax import random
from numpyro.distributions import constraints
from numpyro.infer.mcmc import MCMCKernel
from numpyro.util import is_prng_key

from inference.kernels.metropolis import metropolis_accept, running_mean
from models.birl import BIRLProblem
from models.demonstration import Demonstration
from models.planning import policy_iteration
from models.priors import box_bounds

__all__ = [
    "LatticeUniform",
    "PolicyWalkKernel",
    "PolicyWalkState",
    "lattice_origin",
    "lattice_prior",
]

PolicyWalkState = namedtuple(
    "PolicyWalkState",
    ["i", "z", "potential_energy", "accept_prob", "mean_accept_prob", "policy", "rng_key"],
)
PolicyWalkState.__doc__ = """State of :class:`PolicyWalkKernel`.

 - **i** - iteration, warm-up included.
 - **z** - ``{site: theta}``, a lattice point (constrained space).
 - **potential_energy** - ``-log p(theta, H)``.
 - **accept_prob** - acceptance probability of the last proposal.
 - **mean_accept_prob** - running mean of ``accept_prob`` (reset after warm-up).
 - **policy** - ``[S]`` optimal policy for the current reward.
 - **rng_key** - PRNG key.
"""


def lattice_origin(problem: BIRLProblem, step_size: float):
    """A lattice point near the prior's centre: a cell centre for a bounded box prior."""
    box = box_bounds(problem.prior.support)
    shape = problem.reward_model.param_shape
    if box is not None:
        low, high = box
        low = np.broadcast_to(np.asarray(low, float), shape)
        high = np.broadcast_to(np.asarray(high, float), shape)
        cells = np.floor((high - low) / step_size)
        if np.any(cells < 1):
            raise ValueError(f"step_size {step_size} is larger than the prior's box {high - low}")
        centre = np.floor(cells / 2)
        return jnp.asarray(low + step_size * (centre + 0.5))
    return jnp.zeros(shape)


class LatticeUniform(dist.Distribution):
    """Uniform on the lattice points ``low + step * (k + 1/2)``, ``k = 0..num_points - 1``.

    Each of the ``event_shape`` components independently; PolicyWalk's prior on a box.
    """

    arg_constraints = {}
    pytree_data_fields = ("low", "step")
    pytree_aux_fields = ("num_points",)

    def __init__(self, low, step, num_points: tuple[int, ...]):
        self.low = jnp.asarray(low)
        self.step = jnp.asarray(step)
        self.num_points = tuple(int(n) for n in num_points)
        super().__init__(batch_shape=(), event_shape=self.low.shape)

    @constraints.dependent_property(is_discrete=True, event_dim=1)
    def support(self):
        high = self.low + self.step * jnp.asarray(self.num_points)
        return constraints.independent(constraints.interval(self.low, high), 1)

    def sample(self, key, sample_shape=()):
        shape = tuple(sample_shape) + self.event_shape
        index = jax.random.randint(key, shape, 0, jnp.asarray(self.num_points))
        return self.low + self.step * (index + 0.5)

    def log_prob(self, value):
        return jnp.broadcast_to(
            -jnp.sum(jnp.log(jnp.asarray(self.num_points, float))), jnp.shape(value)[:-1]
        )


def lattice_prior(problem: BIRLProblem, step_size: float) -> LatticeUniform:
    """PolicyWalk's prior: the problem's uniform box prior restricted to its lattice.

    The lattice is the one PolicyWalk walks on (:func:`~inference.kernels.policywalk.lattice_origin`
    plus multiples of ``step_size``); its points inside the box are the cell centres
    ``low + step_size * (k + 1/2)``, each equally likely.
    """
    box = box_bounds(problem.prior.support)
    base = problem.prior
    while hasattr(base, "base_dist"):  # Independent, ExpandedDistribution
        base = base.base_dist
    if box is None or not isinstance(base, dist.Uniform):
        raise ValueError("PolicyWalk's lattice prior needs a uniform box prior")
    shape = problem.reward_model.param_shape
    low, high = (np.broadcast_to(np.asarray(b, float), shape) for b in box)
    lattice_origin(problem, step_size)  # checks that every component has a cell
    # points low + step (k + 1/2) <= high
    num_points = np.floor((high - low) / step_size + 0.5 + 1e-9).astype(int)
    return LatticeUniform(low, step_size, tuple(num_points.ravel()))


class PolicyWalkKernel(MCMCKernel):
    """PolicyWalk over the reward parameters of a :class:`BIRLProblem`.

    The problem and the demonstration are read from the model arguments, so it runs
    as ``MCMC(PolicyWalkKernel(step_size), ...).run(key, problem, demonstration)``.
    It needs no NumPyro model: the log joint is the problem's, with the action values
    from policy iteration warm-started at the current policy.

    Args:
        step_size: lattice spacing ``delta``.
        moves_per_sample: proposals made between two recorded draws (default: one per
            reward component, a full sweep). Single-component moves make consecutive
            proposals strongly correlated; recording every one would waste memory.
    """

    sample_field = "z"

    def __init__(self, step_size: float = 0.1, moves_per_sample: int | None = None):
        if not step_size > 0:
            raise ValueError(f"step_size must be positive, got {step_size}")
        if moves_per_sample is not None and moves_per_sample < 1:
            raise ValueError(f"moves_per_sample must be >= 1, got {moves_per_sample}")
        self.step_size = float(step_size)
        self.moves_per_sample = moves_per_sample
        self._num_warmup = 0
        self._problem = None

    @property
    def model(self):
        # it evaluates the problem's log joint itself and runs no NumPyro model, so it
        # names none (ArviZ's converter then skips the model-derived groups)
        return None

    @property
    def default_fields(self):
        return ("z",)

    def get_diagnostics_str(self, state):
        return f"acc. prob={state.mean_accept_prob:.2f}"

    def _problem_from(self, model_args) -> tuple[BIRLProblem, Demonstration]:
        if (
            len(model_args) != 2
            or not isinstance(model_args[0], BIRLProblem)
            or not isinstance(model_args[1], Demonstration)
        ):
            raise ValueError("PolicyWalk needs the model arguments (BIRLProblem, Demonstration)")
        problem, demonstration = model_args
        if problem.latent_eta:
            raise ValueError("PolicyWalk samples the reward only: give a fixed eta")
        if problem.backup[0] != "hard":
            raise ValueError("PolicyWalk needs the hard (max) Bellman backup")
        return problem, demonstration

    def _evaluate(self, problem: BIRLProblem, demonstration: Demonstration, theta, policy):
        """``(-log p(theta, H), optimal policy)`` with policy iteration from ``policy``."""
        new_policy, _, q_values, _ = policy_iteration(problem.mdp, problem.reward(theta), policy)
        params = {problem.param_site: theta}
        log_joint = problem.log_prior(params) + problem.log_likelihood(
            params, demonstration, q_values
        )
        return -log_joint, new_policy

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        if not is_prng_key(rng_key):
            raise ValueError(
                "PolicyWalk runs with chain_method='parallel' or 'sequential', not 'vectorized'"
            )
        self._num_warmup = num_warmup
        problem, demonstration = self._problem_from(model_args)
        if init_params is not None:
            theta = jnp.asarray(init_params[problem.param_site])
        else:
            theta = lattice_origin(problem, self.step_size)
        policy = jnp.zeros(problem.mdp.num_states, jnp.int32)
        potential, policy = self._evaluate(problem, demonstration, theta, policy)
        zero = jnp.zeros((), potential.dtype)
        z = {problem.param_site: theta}
        return PolicyWalkState(jnp.array(0), z, potential, zero, zero, policy, rng_key)

    def _move(self, problem: BIRLProblem, demonstration: Demonstration, carry, key):
        """One Metropolis-Hastings step on the lattice."""
        theta, potential, policy = carry
        key_index, key_sign, key_accept = random.split(key, 3)
        index = random.randint(key_index, (), 0, theta.size)
        sign = jnp.where(random.bernoulli(key_sign), 1.0, -1.0)
        proposal = (theta.ravel().at[index].add(sign * self.step_size)).reshape(theta.shape)
        # the potential is +inf outside the prior's support, so such steps are rejected
        proposal_potential, proposal_policy = self._evaluate(
            problem, demonstration, proposal, policy
        )
        (theta, policy), potential, accept_prob = metropolis_accept(
            key_accept, (theta, policy), potential, (proposal, proposal_policy), proposal_potential
        )
        return (theta, potential, policy), accept_prob

    def sample(self, state, model_args, model_kwargs):
        problem, demonstration = self._problem_from(model_args)
        i, z, potential, _, mean_accept_prob, policy, rng_key = state
        theta = z[problem.param_site]
        moves = self.moves_per_sample or theta.size
        rng_key, key_moves = random.split(rng_key)
        (theta, potential, policy), accept_probs = jax.lax.scan(
            lambda carry, key: self._move(problem, demonstration, carry, key),
            (theta, potential, policy),
            random.split(key_moves, moves),
        )
        accept_prob = jnp.mean(accept_probs)
        mean_accept_prob = running_mean(mean_accept_prob, accept_prob, i, self._num_warmup)
        return PolicyWalkState(
            i + 1,
            {problem.param_site: theta},
            potential,
            accept_prob,
            mean_accept_prob,
            policy,
            rng_key,
        )
