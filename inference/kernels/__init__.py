"""Kernels as objects: what :func:`inference.fit` runs, each with its own options.

* :class:`NUTS` -- NumPyro's No-U-Turn sampler;
* :class:`RefractiveNUTS` -- NUTS in value space with refraction at the greedy-policy
  boundaries (:mod:`inference.kernels.refractive.sampler`): the stated posterior, Jacobian and box
  priors included, sampled exactly;
* :class:`MH` -- adaptive random-walk Metropolis-Hastings (:mod:`inference.kernels.mh`);
* :class:`PolicyWalk` -- the classic BIRL sampler on a lattice
(:mod:`inference.kernels.policywalk`);
* :class:`MAP` -- the maximum a posteriori reward, by Adam from several starts
  (:mod:`inference.kernels.map_estimate`); not a sampler, so it gives a
  :class:`~inference.results.posterior.MAPFit`.

A kernel is a frozen dataclass: hashable, so its options are part of a compiled
program's identity. An MCMC kernel builds the NumPyro ``MCMCKernel`` it names with
:meth:`mcmc_kernel`, which also runs under ``numpyro.infer.MCMC`` directly::

    MCMC(NUTS().mcmc_kernel(model=birl_model), num_warmup=500, num_samples=1000)

A new kernel is one more such class; nothing in :func:`inference.fit`,
:mod:`inference.runtime.sampling` or :func:`inference.workflows.calibration.calibrate` changes. What
they ask of a kernel, its protocol:

* what it supports: ``parameterisations``, ``metrics``, ``latent_eta``,
  ``valuewalk``, ``vectorized``, ``takes_start``, ``adapts_by_shrinkage``;
* :meth:`Kernel.validate` -- raise ``ValueError`` where it cannot sample a problem in a
  parameterisation (its own conditions in :meth:`Kernel.check`), and
  :meth:`MCMCKernelSpec.check_metric` where it does not run with a metric;
* :meth:`MCMCKernelSpec.start` -- its state prepared on the host, before tracing: the
  checked ``init_theta``, PolicyWalk's lattice origin, RefractiveNUTS's plane tables;
* :meth:`MCMCKernelSpec.chains` -- the program's body: the
:class:`~inference.runtime.sampling.Draws`
  of its chains, by default those of the NumPyro ``MCMCKernel`` that
  :meth:`MCMCKernelSpec.mcmc_kernel` builds on the model's potential (a kernel with
  its own integrator state, as RefractiveNUTS, runs its own), and
  :meth:`MCMCKernelSpec.compiler_options`, XLA's options for that program;
* for :func:`~inference.workflows.calibration.calibrate`: :meth:`Kernel.truth_prior` and
  :attr:`Kernel.tie_tolerance`;
* ``runs_chains``: ``False`` for :class:`MAP`, which is a search, not a sampler
  (:meth:`MAP.plan`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.infer

from inference.kernels.mh import RandomWalkMH
from inference.kernels.policywalk import PolicyWalkKernel, lattice_origin, lattice_prior
from inference.parameterisation import Rewards, Values
from inference.runtime.sampling import Draws, map_chains, potential_chains, run_chain, scored
from inference.tuning.metric import Dense, Diagonal, Laplace, Metric, shrinks
from models.checks import check_count
from models.priors import box_bounds

__all__ = [
    "Kernel",
    "MCMCKernelSpec",
    "NUTS",
    "RefractiveNUTS",
    "MH",
    "PolicyWalk",
    "MAP",
    "MAPPlan",
    "check_init_theta",
]


def check_init_theta(problem, theta) -> jax.Array:
    """``theta`` as the reward parameters of ``problem``, checked to be a start of its chains.

    A point on a face of a box prior (a MAP there) is allowed: it is moved inside.
    """
    theta = np.asarray(theta, dtype=float)
    shape = problem.reward_model.param_shape
    if theta.shape != shape:
        raise ValueError(f"init_theta must have shape {shape}, got {theta.shape}")
    if not np.all(np.isfinite(theta)):
        raise ValueError("init_theta has non-finite entries")
    box = box_bounds(problem.prior.support)
    inside = theta
    if box is not None:
        low, high = (np.asarray(b, dtype=float) for b in box)
        # only points on the closed box are moved; points outside it stay outside
        closed = (theta >= low) & (theta <= high)
        margin = 1e-6 * (high - low)
        inside = np.where(closed, np.clip(theta, low + margin, high - margin), theta)
    if not np.all(np.asarray(problem.prior.support(jnp.asarray(inside)))):
        raise ValueError("init_theta is outside the prior's support")
    return jnp.asarray(theta, jnp.result_type(float))


class Kernel:
    """What every kernel declares: the combinations it supports, and how it is run."""

    #: whether it runs MCMC chains (an :class:`MCMCKernelSpec`); :class:`MAP` does not
    runs_chains: bool = True
    #: how far a draw may be from a calibration truth and still tie with it
    tie_tolerance: float = 0.0

    #: parameterisation classes it samples
    parameterisations: tuple = (Rewards, Values)
    #: metric classes it accepts
    metrics: tuple = ()
    #: whether it samples a latent eta
    latent_eta: bool = True
    #: whether the ValueWalk posterior is available
    valuewalk: bool = True
    #: NumPyro state fields recorded per draw (ArviZ's names in inference.results.posterior)
    extra_fields: tuple[str, ...] = ()
    #: whether it sets the reference of the planning option ``warm_start`` (on Rewards())
    warm_starts: bool = False

    @property
    def name(self) -> str:
        return type(self).__name__.lower()

    def validate(self, problem, parameterisation) -> None:
        """Raise ``ValueError`` where this kernel cannot sample ``problem`` in ``parameterisation``:
        the declared combinations, then the kernel's own :meth:`check`."""
        name = type(self).__name__
        if not isinstance(parameterisation, self.parameterisations):
            raise ValueError(
                f"{name} samples {' or '.join(p.__name__ for p in self.parameterisations)}, "
                f"not {type(parameterisation).__name__}"
            )
        if parameterisation.posterior == "valuewalk" and not self.valuewalk:
            raise ValueError(f"posterior='valuewalk' is not available with {name}")
        if problem.latent_eta and not self.latent_eta:
            raise ValueError(f"{name} samples the reward only: give a fixed eta")
        if problem.warm_start != "zeros" and not (
            self.warm_starts and isinstance(parameterisation, Rewards)
        ):
            raise ValueError(
                f"planning option 'warm_start'={problem.warm_start!r} applies to NUTS on "
                f"Rewards(), not {name} on {type(parameterisation).__name__}()"
            )
        self.check(problem, parameterisation)

    def check(self, problem, parameterisation) -> None:
        """Raise ``ValueError`` where this kernel cannot sample ``problem`` this way (the
        conditions beyond the declared ones; by default the parameterisation's)."""
        parameterisation.check(problem)

    def truth_prior(self, problem):
        """The prior :func:`~inference.workflows.calibration.calibrate` draws truths from when none
        is given: ``None`` for the problem's own."""
        return None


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

    def check_metric(self, metric: Metric) -> None:
        """Raise ``ValueError`` unless this kernel runs with ``metric``."""
        name = type(self).__name__
        if self.metrics and not self.takes_metric(metric):
            if isinstance(metric, self.metrics):  # Laplace(adapt=True), Dense(shrinkage=True)
                raise ValueError(
                    f"{metric!r} applies to RefractiveNUTS, not {name}: use Laplace() or Dense()"
                )
            raise ValueError(f"{type(metric).__name__}() is not a metric of {name}")
        if not self.metrics and metric != Diagonal():
            raise ValueError(f"{name} takes no metric")

    def start(self, problem, init_theta, metric: Metric, hint: str = ""):
        """The chains' start, prepared on the host before tracing (``None``: none given).

        Args:
            problem: the :class:`~models.birl.BIRLProblem`.
            init_theta: the user's reward parameters to start every chain at, or ``None``.
            metric: the run's metric (one that sets the starts takes no ``init_theta``).
            hint: added to the message of a start refused.

        Returns:
            ``init_theta`` checked (:func:`check_init_theta`), or ``None``.
        """
        if init_theta is None:
            return None
        if not self.takes_start or metric.sets_starts:
            raise ValueError(
                "init_theta applies to NUTS and MH without the Laplace metric, which "
                f"starts from its own draws{hint}"
            )
        return check_init_theta(problem, init_theta)

    def chains(self, plan, args, key, keys, init_theta) -> Draws:
        """The :class:`~inference.runtime.sampling.Draws` of ``plan``'s chains, traced in its
        program.

        Args:
            plan: the :class:`~inference.runtime.sampling.Plan` (this kernel is ``plan.kernel``).
            args: ``(problem, demonstration)``, the model's arguments.
            key: PRNG key of the initialisation (and of a Laplace metric).
            keys: ``[chains]`` PRNG keys, one per chain.
            init_theta: what :meth:`start` prepared (zeros where it gave ``None``).

        By default the chains of :meth:`mcmc_kernel` on the model's potential
        (:func:`~inference.runtime.sampling.potential_chains`).
        """
        return potential_chains(plan, args, key, keys, init_theta)

    def compiler_options(self) -> dict:
        """XLA's compiler options for the program of this kernel's chains."""
        return {}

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
    warm_starts = True
    extra_fields = ("potential_energy", "diverging", "accept_prob", "num_steps")

    def __post_init__(self):
        if not 0 < self.target_accept_prob < 1:
            raise ValueError(f"target_accept_prob must be in (0, 1), got {self.target_accept_prob}")
        check_count("max_tree_depth", self.max_tree_depth)
        if not self.step_size > 0:
            raise ValueError(f"step_size must be positive, got {self.step_size}")

    def chains(self, plan, args, key, keys, init_theta) -> Draws:
        """The chains on the model's potential, with the problem's warm-start reference
        set first (:meth:`~models.birl.BIRLProblem.with_reference`): at ``init_theta``
        where one is given, else at a short MAP search
        (:func:`~inference.kernels.map_estimate.warm_start_reference`)."""
        problem, demonstration = args
        if problem.warm_start != "zeros" and problem.reference is None:
            if plan.start:
                theta = init_theta
            else:
                from inference.kernels.map_estimate import warm_start_reference

                # its own key: the chains' initialisation draws what it would without it
                theta = warm_start_reference(problem, demonstration, jax.random.fold_in(key, 1))
            problem = problem.with_reference(theta)
        return potential_chains(plan, (problem, demonstration), key, keys, init_theta)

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
    """NUTS in value space with refraction and reflection
    (:mod:`inference.kernels.refractive.sampler`).

    Samples ``Values(posterior="stated")`` exactly: the Jacobian
    ``log det(I - gamma P_pi)``, which jumps where the greedy policy changes, and a
    box prior's walls are met exactly along each leapfrog drift
    (:mod:`inference.kernels.refractive.refraction`). With ``Values(posterior="valuewalk")`` it
    samples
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
        from inference.kernels.refractive.sampler import check_refractive

        check_refractive(problem)

    def start(self, problem, init_theta, metric, hint=""):
        """The checked start, and the MDP's plane tables found now, on the host
        (:meth:`models.mdp.MDP.plane_tables`): from here on they are leaves of the MDP,
        data of the program whose drift looks them up."""
        problem.mdp.plane_tables()
        return super().start(problem, init_theta, metric, hint)

    def chains(self, plan, args, key, keys, init_theta) -> Draws:
        """Its own integrator's chains
        (:func:`~inference.kernels.refractive.sampler.refractive_chains`)."""
        from inference.kernels.refractive.sampler import refractive_chains

        return refractive_chains(plan, args, key, keys, init_theta)

    def compiler_options(self) -> dict:
        """:func:`~inference.runtime.sampling.refractive_compiler_options`: YNNPACK's fusions
        off."""
        from inference.runtime.sampling import refractive_compiler_options

        return refractive_compiler_options()

    def mcmc_kernel(self, model=None, potential_fn=None, *, metric=None, target=None, **kw):
        """The :class:`~inference.kernels.refractive.sampler.RefractiveNUTSKernel` on ``target``."""
        from inference.kernels.refractive.sampler import RefractiveNUTSKernel

        if model is not None or potential_fn is not None or target is None:
            raise ValueError(
                "RefractiveNUTS samples a PiecewiseTarget "
                "(inference.kernels.refractive.refraction), built from "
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
    """Adaptive Gaussian random-walk Metropolis-Hastings
    (:class:`~inference.kernels.mh.RandomWalkMH`).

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
    """PolicyWalk (:class:`~inference.kernels.policywalk.PolicyWalkKernel`): the lattice walk of
    BIRL.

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

    @property
    def tie_tolerance(self) -> float:
        """A quarter step: its draws are on the lattice, as its truths are."""
        return self.step_size / 4

    def check(self, problem, parameterisation) -> None:
        if problem.backup[0] != "hard":
            raise ValueError("PolicyWalk needs the hard (max) Bellman backup")
        parameterisation.check(problem)

    def truth_prior(self, problem):
        """Its lattice prior (:func:`~inference.kernels.policywalk.lattice_prior`)."""
        return lattice_prior(problem, self.step_size)

    def start(self, problem, init_theta, metric, hint=""):
        """The lattice origin (:func:`~inference.kernels.policywalk.lattice_origin`), checked
        against the box before tracing; it takes no ``init_theta``."""
        super().start(problem, init_theta, metric, hint)
        return lattice_origin(problem, self.step_size)

    def chains(self, plan, args, key, keys, init_theta) -> Draws:
        """Chains from the lattice origin ``init_theta``; the kernel reads ``args`` itself."""
        problem = args[0]
        model = plan.parameterisation.model()
        kernel = self.mcmc_kernel()
        starts = jnp.broadcast_to(init_theta, (plan.num_chains,) + init_theta.shape)

        def chain(key, start):
            return run_chain(kernel, plan, key, {problem.param_site: start}, args, lambda z: z)

        samples, stats, pointwise = map_chains(scored(chain, model, args), plan, keys, starts)
        return Draws(samples, stats, pointwise, None)

    def mcmc_kernel(self, model=None, potential_fn=None, *, metric=None, **kw):
        if model is not None or potential_fn is not None or metric is not None or kw:
            raise ValueError(
                "PolicyWalk reads the BIRLProblem and Demonstration from the model arguments; "
                "it takes no model, potential_fn or metric"
            )
        return PolicyWalkKernel(self.step_size, self.moves_per_sample)


@dataclass(frozen=True)
class MAP(Kernel):
    """The MAP reward by Adam from several random starts (:mod:`inference.kernels.map_estimate`).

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
    runs_chains = False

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

    def plan(self, parameterisation) -> MAPPlan:
        """The static part of its search in ``parameterisation`` (hashable: a program's name)."""
        num_steps, learning_rate = self.settings(parameterisation)
        values = isinstance(parameterisation, Values)
        return MAPPlan(values, self.num_restarts, num_steps, learning_rate)


class MAPPlan(NamedTuple):
    """What a :class:`MAP` search runs: in value space or not, its restarts and Adam's steps."""

    values: bool
    num_restarts: int
    num_steps: int
    learning_rate: float
