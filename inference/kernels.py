"""Kernels as objects: what :func:`inference.fit` runs, each with its own options.

* :class:`NUTS` -- NumPyro's No-U-Turn sampler;
* :class:`RefractiveNUTS` -- NUTS in value space with refraction at the greedy-policy
  boundaries (:mod:`inference.exact_values`): the stated posterior, Jacobian and box
  priors included, sampled exactly;
* :class:`MH` -- adaptive random-walk Metropolis-Hastings (:mod:`inference.mh`);
* :class:`PolicyWalk` -- the classic BIRL sampler on a lattice (:mod:`inference.policywalk`);
* :class:`MAP` -- the maximum a posteriori reward, by Adam from several starts
  (:mod:`inference.map_estimate`); not a sampler, so it gives a
  :class:`~inference.posterior.MAPFit`.

A kernel is a frozen dataclass: hashable, so its options are part of a compiled
program's identity. An MCMC kernel builds the NumPyro ``MCMCKernel`` it names with
:meth:`mcmc_kernel`, which also runs under ``numpyro.infer.MCMC`` directly::

    MCMC(NUTS().mcmc_kernel(model=birl_model), num_warmup=500, num_samples=1000)

A new kernel is one more such class (what it supports: ``parameterisations``,
``metrics``, ``latent_eta``, ``vectorized``) and its ``mcmc_kernel``; nothing in
:func:`inference.fit` changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpyro.infer

from inference.metric import Dense, Diagonal, Laplace, Metric, shrinks
from inference.mh import RandomWalkMH
from inference.parameterisation import Rewards, Values
from inference.policywalk import PolicyWalkKernel
from models.checks import check_count

__all__ = ["Kernel", "MCMCKernelSpec", "NUTS", "RefractiveNUTS", "MH", "PolicyWalk", "MAP"]


class Kernel:
    """What every kernel declares: the combinations it supports."""

    #: parameterisation classes it samples
    parameterisations: tuple = (Rewards, Values)
    #: metric classes it accepts
    metrics: tuple = ()
    #: whether it samples a latent eta
    latent_eta: bool = True
    #: whether the ValueWalk posterior is available
    valuewalk: bool = True
    #: NumPyro state fields recorded per draw (ArviZ's names in inference.posterior)
    extra_fields: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return type(self).__name__.lower()

    def check(self, problem, parameterisation) -> None:
        """Raise ``ValueError`` where this kernel cannot sample ``problem`` this way."""
        parameterisation.check(problem)


class MCMCKernelSpec(Kernel):
    """A kernel that builds a NumPyro ``MCMCKernel``."""

    #: whether all chains may run in lockstep on one device (``chain_method="vectorized"``)
    vectorized: bool = False
    #: whether it takes a start (``init_theta``)
    takes_start: bool = True
    #: whether it adapts a metric to the draws by shrinkage (``Laplace(adapt=True)``,
    #: ``Dense(shrinkage=True)``)
    adapts_by_shrinkage: bool = False

    def takes_metric(self, metric: Metric) -> bool:
        """Whether ``metric`` is one this kernel runs with."""
        if shrinks(metric) and not self.adapts_by_shrinkage:
            return False
        return isinstance(metric, self.metrics)

    def mcmc_kernel(self, model=None, potential_fn=None, *, metric: Metric | None = None, **kw):
        raise NotImplementedError


@dataclass(frozen=True)
class NUTS(MCMCKernelSpec):
    """NumPyro's NUTS.

    Args:
        target_accept_prob: step-size adaptation target.
        max_tree_depth: the largest tree is ``2**max_tree_depth`` leapfrog steps.
        step_size: initial step size (adapted during warm-up).
    """

    target_accept_prob: float = 0.8
    max_tree_depth: int = 10
    step_size: float = 1.0
    metrics = (Diagonal, Dense, Laplace)
    vectorized = True
    extra_fields = ("potential_energy", "diverging", "accept_prob", "num_steps")

    def __post_init__(self):
        if not 0 < self.target_accept_prob < 1:
            raise ValueError(f"target_accept_prob must be in (0, 1), got {self.target_accept_prob}")
        check_count("max_tree_depth", self.max_tree_depth)
        if not self.step_size > 0:
            raise ValueError(f"step_size must be positive, got {self.step_size}")

    def mcmc_kernel(self, model=None, potential_fn=None, *, metric=None, **kw):
        options = (metric or Diagonal()).options() | kw
        return numpyro.infer.NUTS(
            model,
            potential_fn=potential_fn,
            target_accept_prob=self.target_accept_prob,
            max_tree_depth=self.max_tree_depth,
            step_size=self.step_size,
            **options,
        )


@dataclass(frozen=True)
class RefractiveNUTS(MCMCKernelSpec):
    """NUTS in value space with refraction and reflection (:mod:`inference.exact_values`).

    Samples ``Values(posterior="stated")`` exactly: the Jacobian
    ``log det(I - gamma P_pi)``, which jumps where the greedy policy changes, and a
    box prior's walls are met exactly along each leapfrog drift
    (:mod:`inference.refraction`). With ``Values(posterior="valuewalk")`` it samples
    ValueWalk's posterior (no jumps; the same as :class:`NUTS` there). State rewards
    (fixed ones on absorbing states), the hard backup, a fixed ``eta``, and priors
    with unbounded support (Normal, Laplace...) or a box (``uniform_box``).

    Args:
        target_accept_prob: step-size adaptation target.
        max_tree_depth: the largest tree is ``2**max_tree_depth`` leapfrog steps.
        step_size: initial step size (adapted during warm-up).
        max_events: boundary and wall events allowed in one drift; a drift that
            reaches it did not follow the dynamics, so its leaf is a divergence (no
            weight; the trajectory ends there), counted in ``capped_drifts`` and
            ``diverging`` (in float32 about 1 drift in 100,000 reaches it, at
            near-coincident planes).
    """

    target_accept_prob: float = 0.8
    max_tree_depth: int = 10
    step_size: float = 1.0
    max_events: int = 1000
    parameterisations = (Values,)
    metrics = (Diagonal, Dense, Laplace)
    adapts_by_shrinkage = True
    latent_eta = False
    vectorized = True
    extra_fields = (
        "potential_energy",
        "diverging",
        "accept_prob",
        "num_steps",
        "refractions",
        "reflections",
        "wall_reflections",
        "capped_drifts",
        "step_size",
    )

    def __post_init__(self):
        if not 0 < self.target_accept_prob < 1:
            raise ValueError(f"target_accept_prob must be in (0, 1), got {self.target_accept_prob}")
        check_count("max_tree_depth", self.max_tree_depth)
        check_count("max_events", self.max_events)
        if not self.step_size > 0:
            raise ValueError(f"step_size must be positive, got {self.step_size}")

    def check(self, problem, parameterisation) -> None:
        from inference.exact_values import check_refractive

        check_refractive(problem)

    def mcmc_kernel(self, model=None, potential_fn=None, *, metric=None, target=None, **kw):
        """The :class:`~inference.exact_values.RefractiveNUTSKernel` on ``target``."""
        from inference.exact_values import RefractiveNUTSKernel

        if model is not None or potential_fn is not None or target is None:
            raise ValueError(
                "RefractiveNUTS samples a PiecewiseTarget (inference.refraction), built from "
                "the BIRLProblem and Demonstration: give target=, not a model or potential_fn"
            )
        options = (metric or Diagonal()).options() | kw
        return RefractiveNUTSKernel(
            target,
            step_size=self.step_size,
            target_accept_prob=self.target_accept_prob,
            max_tree_depth=self.max_tree_depth,
            max_events=self.max_events,
            **options,
        )


@dataclass(frozen=True)
class MH(MCMCKernelSpec):
    """Adaptive Gaussian random-walk Metropolis-Hastings (:class:`~inference.mh.RandomWalkMH`).

    Args:
        step_size: initial proposal scale (adapted during warm-up).
        target_accept_prob: acceptance rate aimed at during warm-up.
    """

    step_size: float = 0.1
    target_accept_prob: float = 0.234
    metrics = (Diagonal, Dense)
    extra_fields = ("potential_energy", "accept_prob")

    def __post_init__(self):
        if not 0 < self.target_accept_prob < 1:
            raise ValueError(f"target_accept_prob must be in (0, 1), got {self.target_accept_prob}")
        if not self.step_size > 0:
            raise ValueError(f"step_size must be positive, got {self.step_size}")

    def mcmc_kernel(self, model=None, potential_fn=None, *, metric=None, **kw):
        options = (metric or Diagonal()).options() | kw
        return RandomWalkMH(
            model,
            potential_fn=potential_fn,
            step_size=self.step_size,
            target_accept_prob=self.target_accept_prob,
            **options,
        )


@dataclass(frozen=True)
class PolicyWalk(MCMCKernelSpec):
    """PolicyWalk (:class:`~inference.policywalk.PolicyWalkKernel`): the lattice walk of BIRL.

    Args:
        step_size: lattice spacing ``delta``.
        moves_per_sample: proposals between two recorded draws (default: one sweep).
    """

    step_size: float = 0.1
    moves_per_sample: int | None = None
    parameterisations = (Rewards,)
    latent_eta = False
    valuewalk = False
    takes_start = False
    extra_fields = ("potential_energy", "accept_prob")

    def __post_init__(self):
        if not self.step_size > 0:
            raise ValueError(f"step_size must be positive, got {self.step_size}")
        if self.moves_per_sample is not None:
            check_count("moves_per_sample", self.moves_per_sample)

    def mcmc_kernel(self, model=None, potential_fn=None, *, metric=None, **kw):
        if model is not None or potential_fn is not None or metric is not None or kw:
            raise ValueError(
                "PolicyWalk reads the BIRLProblem and Demonstration from the model arguments; "
                "it takes no model, potential_fn or metric"
            )
        return PolicyWalkKernel(self.step_size, self.moves_per_sample)


@dataclass(frozen=True)
class MAP(Kernel):
    """The MAP reward by Adam from several random starts (:mod:`inference.map_estimate`).

    Args:
        num_restarts: independent starts; the best end point is kept.
        num_steps: Adam steps per start (default 500 on rewards; 4000 in value space,
            where a step is one Bellman sweep rather than a value iteration).
        learning_rate: Adam step size (default 0.05 on rewards, 0.3 in value space,
            decayed on a cosine there).
    """

    num_restarts: int = 8
    num_steps: int | None = None
    learning_rate: float | None = None
    valuewalk = False

    def __post_init__(self):
        check_count("num_restarts", self.num_restarts)
        if self.num_steps is not None:
            check_count("num_steps", self.num_steps)
        if self.learning_rate is not None and not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")

    def settings(self, parameterisation) -> tuple[int, float]:
        """``(num_steps, learning_rate)`` with the defaults of ``parameterisation``."""
        if isinstance(parameterisation, Values):
            return self.num_steps or 4000, self.learning_rate or 0.3
        return self.num_steps or 500, self.learning_rate or 0.05
