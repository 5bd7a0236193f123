"""Parameterisations: which space a sampler moves in, and which posterior it targets.

* :class:`Rewards` samples the reward parameters ``theta`` (value iteration inside the
  likelihood); the paper's route, any reward model and prior.
* :class:`Values` samples the optimal values ``V`` and recovers ``r`` by the Bellman
  equation (:mod:`models.value_space`): one sweep per likelihood instead of a solve;
  state rewards and priors of unbounded support only.

Each targets ``posterior="stated"`` (the posterior the user wrote down; in value space
with the Jacobian ``log det(I - gamma P_pi)``) or ``posterior="valuewalk"``
(ValueWalk's ``p(r | H) / det(I - gamma P_pi(r))``, state rewards only), so the two
spaces can be checked against each other on either target.

A parameterisation is a frozen dataclass, hashable, so it is part of a compiled
program's identity; it gives its NumPyro ``model(problem, demonstration)``, the
names of the sites it samples, and a start at given reward parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax.numpy as jnp
import numpy as np

from models.birl import BIRLProblem, birl_model
from models.planning import value_iteration
from models.priors import box_bounds
from models.value_space import (
    check_posterior,
    check_state_reward,
    check_value_space,
    value_space_free_states,
    value_space_model,
    valuewalk_reward_model,
)

__all__ = ["Parameterisation", "Rewards", "Values"]


class Parameterisation:
    """Interface of :class:`Rewards` and :class:`Values`."""

    posterior: str = "stated"

    def check(self, problem: BIRLProblem) -> None:
        """Raise ``ValueError`` where ``problem`` cannot be sampled this way."""

    def model(self):
        """The NumPyro model, called as ``model(problem, demonstration)``."""
        raise NotImplementedError

    def sites(self, problem: BIRLProblem) -> tuple[str, ...]:
        """The latent sites the model samples."""
        raise NotImplementedError

    def start(self, problem: BIRLProblem, theta) -> dict:
        """``{site: value}`` (constrained) of the model at reward parameters ``theta``."""
        raise NotImplementedError

    def size(self, problem: BIRLProblem) -> int:
        """How many numbers a chain samples: the reward's (or values') site, and ``eta``."""
        return int(np.prod(self.site_shape(problem))) + int(problem.latent_eta)

    def site_shape(self, problem: BIRLProblem) -> tuple[int, ...]:
        """The shape of the reward's (or values') site."""
        raise NotImplementedError


def _interior(problem: BIRLProblem, theta):
    """``theta`` moved off the faces of a box prior (NUTS needs an interior point)."""
    box = box_bounds(problem.prior.support)
    if box is None:
        return theta
    low, high = (jnp.asarray(b, theta.dtype) for b in box)
    margin = 1e-6 * (high - low)
    return jnp.where(
        (theta >= low) & (theta <= high), jnp.clip(theta, low + margin, high - margin), theta
    )


@dataclass(frozen=True)
class Rewards(Parameterisation):
    """Sample the reward parameters (``reward``, or ``theta`` for a mapped reward).

    Args:
        posterior: ``"stated"`` or ``"valuewalk"`` (state rewards only).
        record: keep deterministic ``q_values [S, A]`` and ``policy [S, A]`` sites.
    """

    posterior: str = "stated"
    record: bool = False

    def __post_init__(self):
        check_posterior(self.posterior)
        if self.record and self.posterior != "stated":
            raise ValueError("record=True keeps the sites of the stated posterior's model")

    def check(self, problem: BIRLProblem) -> None:
        if self.posterior == "valuewalk":
            check_state_reward(problem)

    def model(self):
        if self.posterior == "valuewalk":
            return valuewalk_reward_model
        return partial(birl_model, record=True) if self.record else birl_model

    def sites(self, problem: BIRLProblem) -> tuple[str, ...]:
        return (problem.param_site,) + (("eta",) if problem.latent_eta else ())

    def start(self, problem: BIRLProblem, theta) -> dict:
        return {problem.param_site: _interior(problem, theta)}

    def site_shape(self, problem: BIRLProblem) -> tuple[int, ...]:
        return tuple(problem.reward_model.param_shape)


@dataclass(frozen=True)
class Values(Parameterisation):
    """Sample the optimal values ``V`` (:mod:`models.value_space`).

    Args:
        posterior: ``"stated"`` (with the Jacobian; exact, but for the hard backup
            its jumps stall plain NUTS beyond a few dozen states:
            :class:`~inference.kernels.RefractiveNUTS` samples it exactly, box priors
            included) or ``"valuewalk"`` (without it; fast, but the implied prior on
            ``r`` is not the stated one).
    """

    posterior: str = "stated"

    def __post_init__(self):
        check_posterior(self.posterior)

    def check(self, problem: BIRLProblem) -> None:
        check_value_space(problem)

    def model(self):
        return partial(value_space_model, posterior=self.posterior)

    def sites(self, problem: BIRLProblem) -> tuple[str, ...]:
        return ("values",) + (("eta",) if problem.latent_eta else ())

    def start(self, problem: BIRLProblem, theta) -> dict:
        values = value_iteration(problem.mdp, problem.reward(theta), **problem.planning).values
        free = value_space_free_states(problem)
        return {"values": values if free is None else values[np.asarray(free)]}

    def site_shape(self, problem: BIRLProblem) -> tuple[int, ...]:
        return (problem.reward_model.param_shape[0],)
