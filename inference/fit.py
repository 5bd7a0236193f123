"""``fit``: one call from an MDP and a demonstration to a reward posterior.

``fit`` is a thin layer over the objects that define a run: the problem
(:class:`~models.birl.BIRLProblem`), the data (a
:class:`~models.demonstration.Demonstration`), the kernel (:mod:`inference.kernels`),
the parameterisation (:mod:`inference.parameterisation`) and the metric
(:mod:`inference.tuning.metric`). It checks that they go together -- every option that does
not apply raises ``ValueError`` naming it -- pads the demonstration to its bucket
length, and runs the compiled program of that structure (:mod:`inference.runtime.sampling`,
:mod:`inference.runtime.programs`): a loop of fits of one structure compiles once.
"""

from collections.abc import Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from inference.kernels import MAP, NUTS, Kernel, MAPPlan, MCMCKernelSpec, RefractiveNUTS
from inference.kernels.map_estimate import find_map, find_value_space_map
from inference.parameterisation import Parameterisation, Rewards, Values
from inference.results.posterior import MAPFit, Posterior
from inference.runtime.distributed import run_batched
from inference.runtime.programs import count_trace
from inference.runtime.sampling import Plan, sample_chains
from inference.tuning.laplace import MAX_DIMENSION
from inference.tuning.metric import Dense, Diagonal, Laplace, Metric
from inference.tuning.shrinkage import MIN_WINDOW, adaptation_windows, shrinkage_window
from models.birl import BIRLProblem
from models.checks import check_count, check_seed, prng_key
from models.demonstration import Demonstration, bucket_length
from models.mdp import MDP
from models.priors import box_bounds
from models.rewards import LinearReward, RewardModel

__all__ = [
    "fit",
    "fit_batch",
    "default_choice",
    "default_route",
    "default_metric",
    "default_planning",
    "Route",
    "check_combination",
    "plan_chains",
    "BatchMAP",
    "make_problem",
    "resolve_chain_method",
    "CHAIN_METHODS",
]

CHAIN_METHODS = ("parallel", "sequential", "vectorized")


def resolve_chain_method(num_chains: int, chain_method: str | None) -> str:
    """NumPyro's ``chain_method``, checked; ``None`` picks parallel when it can."""
    devices = jax.local_device_count()
    if chain_method is None:
        # Parallel chains need one XLA device each (see inference.use_cpu_cores); without
        # them the chains run one after the other.
        return "parallel" if 1 < num_chains <= devices else "sequential"
    if chain_method not in CHAIN_METHODS:
        raise ValueError(f"chain_method must be one of {CHAIN_METHODS}, got {chain_method!r}")
    if chain_method == "parallel" and devices < num_chains:
        raise ValueError(
            f"chain_method='parallel' needs a device per chain: {num_chains} chains, "
            f"{devices} devices (call inference.use_cpu_cores before JAX starts)"
        )
    return chain_method


def _refuse(given: dict, reason: str) -> None:
    """``ValueError`` naming the first option of ``given`` that is not ``None``."""
    for name, value in given.items():
        if value is not None:
            raise ValueError(f"{name} {reason}")


def make_problem(
    mdp_or_problem, prior=None, *, eta=None, eta_prior=None, reward_model=None, planning=None
) -> BIRLProblem:
    """A :class:`BIRLProblem` from ``fit``'s arguments, or the given one unchanged."""
    if isinstance(mdp_or_problem, BIRLProblem):
        given = {"prior": prior, "eta": eta, "eta_prior": eta_prior}
        given |= {"reward_model": reward_model, "planning": planning}
        _refuse(given, "is part of the BIRLProblem given; do not pass it again")
        return mdp_or_problem
    if not isinstance(mdp_or_problem, MDP):
        raise ValueError(f"expected an MDP or a BIRLProblem, got {type(mdp_or_problem).__name__}")
    return BIRLProblem(
        mdp_or_problem,
        prior,
        eta=eta,
        eta_prior=eta_prior,
        reward_model=reward_model,
        planning=planning,
    )


#: the fewest free values of the default route's RefractiveNUTS row for a Normal prior
#: (:func:`default_choice`'s table)
MIN_REFRACTIVE_VALUES = 8

#: the fewest free values of the default route's RefractiveNUTS row for a uniform box
MIN_REFRACTIVE_BOX_VALUES = 64

#: from this many free values the default route's metric (a Normal prior) is Laplace's
MIN_LAPLACE_METRIC_VALUES = 100

#: from this many free values the default route's metric (a Normal prior) is the averaged
#: Laplace metric, ``Laplace(average=AVERAGED_LAPLACE_DRAWS)``
MIN_AVERAGED_METRIC_VALUES = 513

#: the draws of the mode's Laplace Gaussian whose mean Hessian the averaged metric inverts
AVERAGED_LAPLACE_DRAWS = 32


class Route(NamedTuple):
    """What :func:`fit` runs when neither a kernel nor a parameterisation is given."""

    kernel: Kernel
    parameterisation: Parameterisation
    metric: Metric


#: the route of every problem outside the table's RefractiveNUTS and feature rows
ON_REWARDS = Route(NUTS(), Rewards(), Diagonal())

#: the route of a feature reward (:class:`~models.rewards.LinearReward`) of at most
#: :data:`MAX_DENSE_FEATURE_WEIGHTS` weights where the warm-up has an adaptation window
ON_FEATURE_WEIGHTS = Route(NUTS(), Rewards(), Dense())

#: the most weights of a feature reward on :data:`ON_FEATURE_WEIGHTS`: a dense metric is
#: ``W x W`` floats, adapted from a warm-up window's draws
MAX_DENSE_FEATURE_WEIGHTS = 64


def _prior_kind(prior: dist.Distribution) -> str | None:
    """``"normal"``, ``"box"`` (a uniform box) or ``None``: the column of the route's table."""
    base = prior
    while isinstance(base, (dist.Independent, dist.ExpandedDistribution)):
        base = base.base_dist
    if type(base) is dist.Normal:
        return "normal"
    return "box" if box_bounds(prior.support) is not None else None


#: the fewest free values of the table's RefractiveNUTS rows, by prior
_FEWEST_REFRACTIVE = {"normal": MIN_REFRACTIVE_VALUES, "box": MIN_REFRACTIVE_BOX_VALUES}


def default_choice(problem: BIRLProblem, num_warmup: int = 500) -> Route:
    """The :class:`Route` -- kernel, parameterisation, metric -- of :func:`fit`'s default.

    By the problem (and the warm-up's length) alone, never by the other options. With
    ``F`` free values (as the Laplace metric counts them), the RefractiveNUTS rows
    where :func:`~inference.kernels.refractive.sampler.check_refractive` accepts the problem (a
    state reward or fixed absorbing states, the hard backup, no policy boundary of
    three states) and ``eta`` is fixed; the stated posterior on every row:

    ======  ==============  ======================  ==================================  =====
    prior   free values F   kernel, parameterisation  metric                              seen
    ======  ==============  ======================  ==================================  =====
    Normal  8 <= F < 100    RefractiveNUTS, Values  ``Dense(shrinkage=True)`` [1]         a, c
    Normal  100 <= F < 513  RefractiveNUTS, Values  ``Laplace(adapt=True)`` [2]           c, d
    Normal  513 <= F        RefractiveNUTS, Values  ``Laplace(average=32)``               d
    box     64 <= F         RefractiveNUTS, Values  ``Dense(shrinkage=True)`` [3]         b, e
    any     features [4]    NUTS, Rewards           ``Dense()`` [5]                       f
    other   any             NUTS, Rewards           ``Diagonal()``                        a, b
    ======  ==============  ======================  ==================================  =====

    ``F`` at most :data:`~inference.tuning.laplace.MAX_DIMENSION` (4096) on every RefractiveNUTS
    row (beyond, each boundary crossing updates a dense inverse of that size); "box" is
    a uniform box prior (``uniform_box``), "other" every other problem. [1] where the
    warm-up has one of NumPyro's adaptation windows, else ``Laplace()``; [2] where it
    has a :func:`~inference.tuning.shrinkage.shrinkage_window`, else ``Laplace()``; [3] where
    it has an adaptation window, else ``Diagonal()`` (the Laplace Gaussian ignores the
    walls); [4] a :class:`~models.rewards.LinearReward` of at most
    :data:`MAX_DENSE_FEATURE_WEIGHTS` weights (these rows are never the RefractiveNUTS
    ones, which take state rewards); [5] where the warm-up has one of NumPyro's adaptation
    windows, else ``Diagonal()``. Measured (seconds per effective sample;
    ``experiments/benchmark.py``):

    a. 3 states: NUTS on the rewards compiles in half the time, both mix well; the
       10-state ValueWalk task (9 free values): NUTS 2.3x slower. 4-7 not measured.
    b. The goal task, 500 warm-up steps, 2 x 1000 draws, one sitting, at 36 / 64 /
       100 / 144 states: RefractiveNUTS 0.021 / 0.011 / 0.013 / 0.028, NUTS on the
       rewards 0.018 / 0.051 / 0.053 / 0.103. 37-63 not measured.
    c. ValueWalk's task, 500 warm-up steps, 2 x 1000 draws, seeds 0 / 1 / 2,
       dense-shrunk against ``Laplace(adapt=True)``: 9 free values 0.0077 / 0.0090 /
       0.0095 against 0.0126 / 0.0136 / 0.0097; 36: 0.0068 / 0.0090 / 0.0086 against
       0.0098 / 0.0185 / 0.0163; 64: 0.0074 / 0.0083 / 0.0140 against 0.0123 / 0.0126
       / 0.0180; 80: 0.0138 / 0.0129 / 0.0127 against 0.0206 / 0.0185 / 0.0173; 100:
       0.0326 / 0.0256 / 0.0192 against 0.0314 / 0.0228 / 0.0189; 144 (another
       sitting): 0.035 / 0.059 / 0.043 against 0.044 / 0.038 / 0.033. Some of the runs
       shared the machine with other work.
    d. ValueWalk's task, 100 warm-up steps, seed 0, averaged against adapted Laplace:
       1025 states (2 x 400 draws) 14.8 against 95.6 (every tree at the depth cap);
       577 states (2 x 1000) 1.81 against 2.10 (175 s and R-hat 1.028 against 623 s
       and 1.009); 257 states two seeds split (0.135 and 0.148 against 0.219 and
       0.118); 145 states the adapted one faster for three seeds of four.
    e. The goal task at 144 states, 500 warm-up steps, three seeds: dense-shrunk
       0.024-0.032 with trees of 42-46 leaves, the adapted diagonal metric
       0.036-0.047 and 112-140 leaves.
    f. The benchmark's 30 x 30 features task (900 states, 6 weights, 300 warm-up steps,
       2 x 500 draws, the tangent start and BiCGSTAB adjoint of :func:`default_planning`),
       seeds 0 / 1 / 2, on a quiet machine: ``Dense()`` 0.052 / 0.120 / 0.057 with 6.5-9
       leapfrog steps a draw, ``Diagonal()`` 0.23 / 0.67 / 0.41 with 15-22
       (docs/design/warm-start.md).

    The thresholds are :data:`MIN_REFRACTIVE_VALUES`, :data:`MIN_REFRACTIVE_BOX_VALUES`,
    :data:`MIN_LAPLACE_METRIC_VALUES`, :data:`MIN_AVERAGED_METRIC_VALUES`,
    :data:`MAX_DENSE_FEATURE_WEIGHTS` and :data:`AVERAGED_LAPLACE_DRAWS`.
    """
    from inference.kernels.refractive.sampler import check_refractive

    on_rewards = _rewards_route(problem, num_warmup)
    fewest = _FEWEST_REFRACTIVE.get(_prior_kind(problem.prior))
    if fewest is None or problem.latent_eta:
        return on_rewards
    if not fewest <= Values().size(problem) <= MAX_DIMENSION:
        return on_rewards
    try:
        check_refractive(problem)  # last: it reads the MDP's plane tables
    except ValueError:
        return on_rewards
    return Route(RefractiveNUTS(), Values(), default_metric(problem, num_warmup))


def _rewards_route(problem: BIRLProblem, num_warmup: int) -> Route:
    """:data:`ON_FEATURE_WEIGHTS` for a feature reward of few weights and a warm-up that
    adapts a metric, else :data:`ON_REWARDS`: the weights of a feature reward are few and
    correlated (the features overlap), which a diagonal metric leaves to longer trees."""
    if not 0 < _feature_weights(problem) <= MAX_DENSE_FEATURE_WEIGHTS:
        return ON_REWARDS
    return ON_FEATURE_WEIGHTS if adaptation_windows(num_warmup) else ON_REWARDS


def _feature_weights(problem: BIRLProblem) -> int:
    """The weights of ``problem``'s :class:`~models.rewards.LinearReward`, else 0."""
    if not isinstance(problem.reward_model, LinearReward):
        return 0
    return int(np.prod(problem.reward_model.param_shape))


#: the planning options fit's default route adds for feature rewards on NUTS in reward
#: space (:func:`default_planning`; measured in docs/design/warm-start.md: on the
#: benchmark's 900-state features task a gradient at the draws took 21.0 ms from zeros,
#: 12.7 ms from the tangent start and 5.0 ms with the BiCGSTAB adjoint too)
FEATURE_PLANNING = {"warm_start": "tangent"}

#: and above the dense adjoint's size (:data:`models.planning.DIRECT_ADJOINT_MAX_STATES`)
LARGE_FEATURE_PLANNING = {"adjoint": "bicgstab"}


def default_planning(problem: BIRLProblem, route: Route) -> BIRLProblem:
    """``problem`` with the planning options of :data:`FEATURE_PLANNING` where ``route``
    is NUTS on the rewards and the reward is :class:`~models.rewards.LinearReward` with
    at most :data:`~models.birl.MAX_TANGENT_PARAMETERS` weights, and those of
    :data:`LARGE_FEATURE_PLANNING` above the dense adjoint's size where no ``adjoint``
    is given; unchanged where the problem sets ``warm_start`` itself, and elsewhere."""
    from models.birl import MAX_TANGENT_PARAMETERS
    from models.planning import DIRECT_ADJOINT_MAX_STATES

    given = {name for name, _ in problem._planning}
    if route.kernel != NUTS() or not isinstance(route.parameterisation, Rewards):
        return problem
    if not 0 < _feature_weights(problem) <= MAX_TANGENT_PARAMETERS or "warm_start" in given:
        return problem
    options = dict(FEATURE_PLANNING)
    if problem.mdp.num_states > DIRECT_ADJOINT_MAX_STATES and "adjoint" not in given:
        options |= LARGE_FEATURE_PLANNING
    return problem.with_planning(**options)


def default_route(problem: BIRLProblem) -> tuple[Kernel, Parameterisation]:
    """``(kernel, parameterisation)`` of :func:`default_choice`: what :func:`fit` runs when
    neither is given."""
    return default_choice(problem)[:2]


def default_metric(problem: BIRLProblem, num_warmup: int) -> Metric:
    """The metric of :func:`default_choice`'s RefractiveNUTS rows for ``problem``."""
    windows = adaptation_windows(num_warmup)
    if _prior_kind(problem.prior) == "box":
        return Dense(shrinkage=True) if windows else Diagonal()
    num_values = Values().size(problem)
    if windows and num_values < MIN_LAPLACE_METRIC_VALUES:
        return Dense(shrinkage=True)
    if num_values >= MIN_AVERAGED_METRIC_VALUES:
        return Laplace(average=AVERAGED_LAPLACE_DRAWS)
    return Laplace(adapt=shrinkage_window(num_warmup) != (0, 0))


def check_combination(kernel: Kernel, parameterisation: Parameterisation, problem) -> None:
    """Raise ``ValueError`` unless ``kernel`` samples ``problem`` in ``parameterisation``."""
    if not isinstance(kernel, Kernel):
        raise ValueError(
            f"kernel must be one of inference.kernels (NUTS(), MH(), PolicyWalk(), MAP()), "
            f"got {kernel!r}"
        )
    if not isinstance(parameterisation, Parameterisation):
        raise ValueError(
            f"parameterisation must be Rewards() or Values(), got {parameterisation!r}"
        )
    kernel.validate(problem, parameterisation)


def plan_chains(
    problem: BIRLProblem,
    kernel: MCMCKernelSpec,
    parameterisation: Parameterisation,
    *,
    metric: Metric | None = None,
    num_warmup: int | None = None,
    num_samples: int | None = None,
    num_chains: int | None = None,
    chain_method: str | None = None,
    init_theta=None,
    hint: str = "",
):
    """``(plan, start)``: the :class:`~inference.runtime.sampling.Plan` of a run and its chains'
    start.

    The options checked as :func:`fit` checks them (``kernel`` and ``parameterisation``
    already checked together, :func:`check_combination`); ``None`` is fit's default
    (``Diagonal()``, 500, 1000, 2 and :func:`resolve_chain_method`'s). ``start`` is what
    the kernel prepared on the host (:meth:`~inference.kernels.MCMCKernelSpec.start`):
    ``init_theta`` checked, PolicyWalk's lattice origin, or ``None``. ``hint`` is added
    to the message of a start refused.
    """
    num_warmup = check_count("num_warmup", 500 if num_warmup is None else num_warmup, 0)
    metric = Diagonal() if metric is None else metric
    if not isinstance(metric, Metric):
        raise ValueError(f"metric must be Diagonal(), Dense() or Laplace(), got {metric!r}")
    kernel.check_metric(metric)
    num_samples = check_count("num_samples", 1000 if num_samples is None else num_samples)
    num_chains = check_count("num_chains", 2 if num_chains is None else num_chains)
    if chain_method == "vectorized" and not kernel.vectorized:
        raise ValueError(f"chain_method='vectorized' runs with NUTS, not {type(kernel).__name__}")
    chain_method = resolve_chain_method(num_chains, chain_method)
    if isinstance(metric, Laplace) and metric.adapt and shrinkage_window(num_warmup) == (0, 0):
        raise ValueError(
            f"Laplace(adapt=True) needs a warm-up window of {MIN_WINDOW} draws or more: "
            f"num_warmup={num_warmup} is too short"
        )
    start = kernel.start(problem, init_theta, metric, hint)
    if isinstance(metric, Laplace):
        size = parameterisation.size(problem)
        if size > MAX_DIMENSION:
            raise ValueError(
                f"a Laplace metric needs a dense {size} x {size} Hessian; use it up to "
                f"{MAX_DIMENSION} parameters and Diagonal() above"
            )
    plan = Plan(
        kernel,
        parameterisation,
        metric,
        num_warmup,
        num_samples,
        num_chains,
        chain_method,
        start is not None,
    )
    return plan, start


def fit(
    mdp: MDP | BIRLProblem,
    demonstration: Demonstration,
    prior: dist.Distribution | None = None,
    *,
    eta: float | None = None,
    eta_prior: dist.Distribution | None = None,
    reward_model: RewardModel | None = None,
    planning: dict | None = None,
    kernel: Kernel | None = None,
    parameterisation: Parameterisation | None = None,
    metric: Metric | None = None,
    num_warmup: int | None = None,
    num_samples: int | None = None,
    num_chains: int | None = None,
    chain_method: str | None = None,
    init_theta=None,
    seed: int = 0,
) -> Posterior | MAPFit:
    """Fit the BIRL posterior over the reward.

    Args:
        mdp: the demonstrator's world model, or a whole :class:`BIRLProblem` (then
            ``prior``, ``eta``, ``eta_prior``, ``reward_model`` and ``planning`` are
            its own and must not be given).
        demonstration: the observed state-action pairs.
        prior: NumPyro distribution over the reward parameters; a scalar one means
            i.i.d. components. Default ``Uniform(-1, 1)``, the paper's box.
        eta: fixed confidence ``eta`` of the Boltzmann likelihood (default 1).
        eta_prior: ``eta`` is latent with this hyperprior instead (not PolicyWalk).
        reward_model: parameterisation of the reward (default: a state reward).
        planning: options of :func:`models.planning.value_iteration`, e.g.
            ``{"backup_kind": "soft", "soft_temperature": 0.5}``.
        kernel: :class:`~inference.kernels.NUTS`, ``RefractiveNUTS``, ``MH``,
            ``PolicyWalk`` or ``MAP`` from :mod:`inference.kernels`, each with its own
            options. With neither ``kernel`` nor ``parameterisation`` given, the
            problem's :func:`default_route`: ``RefractiveNUTS()`` in ``Values()`` for a
            Normal prior on a state reward (hard backup, fixed ``eta``, 8 to 4096 free
            values) or a uniform box (64 to 4096), else ``NUTS()`` on ``Rewards()``,
            with ``planning={"warm_start": "tangent"}`` (and ``adjoint="bicgstab"``
            above 256 states) added for a ``LinearReward`` that sets no
            ``warm_start`` (:func:`default_planning`).
        parameterisation: :class:`~inference.parameterisation.Rewards` (default with a
            given kernel) or ``Values``, each with ``posterior="stated"`` or
            ``"valuewalk"``.
        metric: :class:`~inference.tuning.metric.Diagonal` (default), ``Dense`` or, for NUTS
            and RefractiveNUTS, ``Laplace`` (MCMC kernels other than PolicyWalk);
            ``Laplace(adapt=True)`` and ``Dense(shrinkage=True)`` for RefractiveNUTS;
            ``Laplace(average=n)``. On the default route the default is
            :func:`default_metric`'s on RefractiveNUTS, and ``Dense()`` for a
            ``LinearReward`` of at most 64 weights (:func:`default_choice`).
        num_warmup, num_samples, num_chains: MCMC sizes per chain (default 500, 1000, 2).
        chain_method: ``"parallel"`` (a device per chain), ``"sequential"``, or
            ``"vectorized"`` (NUTS chains in lockstep on one device); default parallel
            when there is a device per chain, else sequential.
        init_theta: start every chain at these reward parameters (in value space at
            their optimal values); NUTS and MH without the Laplace metric.
        seed: PRNG seed; the same seed gives the same draws.

    Returns:
        a :class:`~inference.results.posterior.Posterior`, or a
        :class:`~inference.results.posterior.MAPFit` for ``kernel=MAP()``.
    """
    problem = make_problem(
        mdp, prior, eta=eta, eta_prior=eta_prior, reward_model=reward_model, planning=planning
    )
    hint = ""
    if kernel is None and parameterisation is None:
        checked = check_count("num_warmup", 500 if num_warmup is None else num_warmup, 0)
        route = default_choice(problem, checked)
        problem = default_planning(problem, route)
        kernel, parameterisation = route.kernel, route.parameterisation
        metric = route.metric if metric is None else metric
        if route.kernel != NUTS():
            hint = (
                f" ({type(route.kernel).__name__}() is fit's default for this problem: pass "
                "kernel=NUTS() for NUTS on the rewards)"
            )
    kernel = NUTS() if kernel is None else kernel
    parameterisation = Rewards() if parameterisation is None else parameterisation
    demonstration = problem.check_demonstration(demonstration)
    check_combination(kernel, parameterisation, problem)
    seed = check_seed(seed)
    key = prng_key(seed)
    padded = demonstration.padded(bucket_length(len(demonstration)))

    if not kernel.runs_chains:
        given = {"metric": metric, "num_warmup": num_warmup, "num_samples": num_samples}
        given |= {"num_chains": num_chains, "chain_method": chain_method, "init_theta": init_theta}
        _refuse(given, f"does not apply to {type(kernel).__name__}(), which runs no chains")
        result = _map_search(kernel.plan(parameterisation), problem, padded, key)
        result = jax.tree.map(np.asarray, result)
        return MAPFit(
            problem,
            demonstration,
            kernel,
            result.params,
            float(result.log_joint),
            result.restart_log_joints,
            result.nonfinite_steps,
        )

    plan, start = plan_chains(
        problem,
        kernel,
        parameterisation,
        metric=metric,
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method=chain_method,
        init_theta=init_theta,
        hint=hint,
    )
    draws = sample_chains(plan, problem, padded, key, start)
    return Posterior(
        problem,
        demonstration,
        kernel,
        parameterisation,
        plan.metric,
        draws.samples,
        draws.stats,
        draws.pointwise_log_likelihood[..., : len(demonstration)],
        draws.laplace,
    )


def _search(config: MAPPlan, problem, demonstration, key):
    search = find_value_space_map if config.values else find_map
    return search(
        problem,
        demonstration,
        key,
        num_restarts=config.num_restarts,
        num_steps=config.num_steps,
        learning_rate=config.learning_rate,
    )


@partial(jax.jit, static_argnums=0)
def _map_search(config: MAPPlan, problem, demonstration, key):
    count_trace("map")
    return _search(config, problem, demonstration, key)


class BatchMAP(NamedTuple):
    """MAP fits of a batch of ``B`` demonstrations (one problem, vmapped)."""

    rewards: np.ndarray
    """``[B, S]`` (or ``[B, S, A]``) MAP rewards."""
    policies: np.ndarray
    """``[B, S]`` greedy actions of each MAP reward, in the fitted world model."""
    log_joints: np.ndarray
    """``[B]`` log joint density at each optimum."""
    params: dict
    """``{site: [B, ...]}`` MAP parameters."""


@partial(jax.jit, static_argnums=0)
def _map_batch(config: MAPPlan, problem, demonstrations, keys):
    count_trace("map_batch")

    def one(demonstration, key):
        result = _search(config, problem, demonstration, key)
        theta = result.params[problem.param_site]
        policy = jnp.argmax(problem.solve(theta).q_values, axis=-1)
        return problem.reward(theta), policy, result.log_joint, result.params

    return jax.vmap(one)(demonstrations, keys)


def fit_batch(
    mdp: MDP | BIRLProblem,
    demonstrations: Sequence[Demonstration],
    prior: dist.Distribution | None = None,
    *,
    eta: float | None = None,
    eta_prior: dist.Distribution | None = None,
    reward_model: RewardModel | None = None,
    planning: dict | None = None,
    kernel: MAP | None = None,
    parameterisation: Parameterisation | None = None,
    seed: int = 0,
    keys=None,
    devices: Sequence[jax.Device] | None = None,
) -> BatchMAP:
    """MAP rewards of many demonstrations at once: one ``jit(vmap(...))`` program.

    ``demonstrations`` is a sequence of :class:`Demonstration` (they may differ in
    length: all are padded, with pairs of weight zero, to the bucket length of the
    longest) or one stacked batch (``Demonstration.stack``, or ``[B, n]`` arrays made
    inside a jitted function, e.g. simulated ones). Each gets its own restart points:
    ``keys`` (``[B]`` PRNG keys; give the same key to several demonstrations for
    common random numbers across conditions) or keys split from ``seed``, so the
    result does not depend on ``devices``.

    The batch axis is sharded over ``devices`` (default: every device of every
    process, e.g. the CPU cores exposed by :func:`inference.use_cpu_cores`, or the
    GPUs, of each process joined by :func:`inference.runtime.distributed.initialize`); each
    process fits its own contiguous block and every process receives the whole
    result (:func:`inference.runtime.distributed.run_batched`). A batch that does not divide
    evenly over the devices is padded with copies of the last demonstration, whose
    results are dropped.
    """
    kernel = MAP() if kernel is None else kernel
    if not isinstance(kernel, Kernel) or kernel.runs_chains:
        raise ValueError(f"fit_batch runs the MAP() kernel, got {kernel!r}")
    parameterisation = Rewards() if parameterisation is None else parameterisation
    problem = make_problem(
        mdp, prior, eta=eta, eta_prior=eta_prior, reward_model=reward_model, planning=planning
    )
    if isinstance(demonstrations, Demonstration) and demonstrations.batch_shape:
        problem.check_demonstration(demonstrations)
        length = bucket_length(len(demonstrations))
        stacked = demonstrations.padded(length)
    else:
        demonstrations = list(demonstrations)
        if not demonstrations:
            raise ValueError("fit_batch needs at least one demonstration")
        for demo in demonstrations:
            problem.check_demonstration(demo)
        length = bucket_length(max(len(d) for d in demonstrations))
        stacked = Demonstration.stack([d.padded(length) for d in demonstrations])
    check_combination(kernel, parameterisation, problem)
    batch = stacked.batch_shape[0] if len(stacked.batch_shape) == 1 else None
    if batch is None:
        raise ValueError(f"a batch of demonstrations has one batch axis, got {stacked.batch_shape}")
    if keys is None:
        keys = jax.random.split(jax.random.key(check_seed(seed)), batch)
    elif seed != 0:
        raise ValueError("give seed or keys, not both")
    elif jnp.shape(keys) != (batch,) or not jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
        raise ValueError(f"keys must be {batch} typed PRNG keys (jax.random.split), got {keys!r}")
    static = (kernel.plan(parameterisation),)
    outputs = run_batched(_map_batch, (stacked, keys), (problem,), static, devices=devices)
    rewards, policies, log_joints, params = outputs
    return BatchMAP(rewards, policies, log_joints, params)
