"""``fit``: one call from an MDP and a demonstration to a reward posterior.

``fit`` is a thin layer over the objects that define a run: the problem
(:class:`~models.birl.BIRLProblem`), the data (a
:class:`~models.demonstration.Demonstration`), the kernel (:mod:`inference.kernels`),
the parameterisation (:mod:`inference.parameterisation`) and the metric
(:mod:`inference.metric`). It checks that they go together -- every option that does
not apply raises ``ValueError`` naming it -- pads the demonstration to its bucket
length, and runs the compiled program of that structure (:mod:`inference.sampling`,
:mod:`inference.programs`): a loop of fits of one structure compiles once.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from inference.distributed import run_batched
from inference.kernels import MAP, NUTS, Kernel, MCMCKernelSpec, PolicyWalk, RefractiveNUTS
from inference.laplace import MAX_DIMENSION
from inference.map_estimate import find_map, find_value_space_map
from inference.metric import Dense, Diagonal, Laplace, Metric
from inference.parameterisation import Parameterisation, Rewards, Values
from inference.policywalk import lattice_origin
from inference.posterior import MAPFit, Posterior
from inference.programs import count_trace
from inference.sampling import Plan, sample_chains
from inference.shrinkage import MIN_WINDOW, adaptation_windows, shrinkage_window
from models.birl import BIRLProblem
from models.checks import check_count, check_seed
from models.demonstration import Demonstration, bucket_length
from models.mdp import MDP
from models.priors import box_bounds
from models.rewards import RewardModel

__all__ = [
    "fit",
    "fit_batch",
    "default_route",
    "default_metric",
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


#: the fewest free values for which :func:`default_route` picks RefractiveNUTS: on a
#: 3-state MDP NUTS on the rewards is faster (its program compiles in half the time and
#: both mix well); on the 10-state ValueWalk task (9 free values) NUTS is 2.3x slower per
#: effective sample; sizes between were not measured
MIN_REFRACTIVE_VALUES = 8

#: the fewest free values for which :func:`default_route` picks RefractiveNUTS under a
#: uniform box prior (with ``Dense(shrinkage=True)``: the Laplace Gaussian ignores the
#: walls). On the goal task of ``experiments/benchmark.py`` (500 warm-up steps, 2 x 1000
#: draws, one sitting) it took 0.021 / 0.011 / 0.013 / 0.028 s per effective sample at
#: 36 / 64 / 100 / 144 states, NUTS on the rewards 0.018 / 0.051 / 0.053 / 0.103; sizes
#: between 36 and 64 were not measured
MIN_REFRACTIVE_BOX_VALUES = 64

#: from this many free values fit's default RefractiveNUTS route (a Normal prior) takes a
#: Laplace metric; below it ``Dense(shrinkage=True)``, which needs no Laplace search (about
#: half the program's compilation). On ValueWalk's task (``experiments/benchmark.py``, 500
#: warm-up steps, 2 x 1000 draws, seeds 0 / 1 / 2) s per effective sample, dense-shrunk
#: against Laplace(adapt=True): 9 free values 0.0077 / 0.0090 / 0.0095 against 0.0126 /
#: 0.0136 / 0.0097; 36: 0.0068 / 0.0090 / 0.0086 against 0.0098 / 0.0185 / 0.0163; 64:
#: 0.0074 / 0.0083 / 0.0140 against 0.0123 / 0.0126 / 0.0180; 80: 0.0138 / 0.0129 / 0.0127
#: against 0.0206 / 0.0185 / 0.0173; 100: 0.0326 / 0.0256 / 0.0192 against 0.0314 / 0.0228
#: / 0.0189; 144 (another sitting): 0.035 / 0.059 / 0.043 against 0.044 / 0.038 / 0.033.
#: Some of the runs shared the machine with other work
MIN_LAPLACE_METRIC_VALUES = 100

#: from this many free values fit's default RefractiveNUTS route (a Normal prior) takes
#: the averaged Laplace metric, ``Laplace(average=AVERAGED_LAPLACE_DRAWS)``, instead of
#: ``Laplace(adapt=True)``. On ValueWalk's task (``experiments/benchmark.py``, 100
#: warm-up steps, seed 0) at 1025 states (2 x 400 draws) the averaged metric took 14.8 s
#: per effective sample, the adapted one 95.6 (every tree at the depth cap); at 577
#: states (2 x 1000 draws) 1.81 against 2.10 (175 s and R-hat 1.028 against 623 s and
#: 1.009); at 257 states two seeds split (0.135 and 0.148 against 0.219 and 0.118),
#: and at 145 states the adapted one was faster for three seeds of four.
MIN_AVERAGED_METRIC_VALUES = 513

#: the draws of the mode's Laplace Gaussian whose mean Hessian the averaged metric inverts
AVERAGED_LAPLACE_DRAWS = 32

_DEFAULT_HINT = (
    " (RefractiveNUTS() is fit's default for this problem: pass kernel=NUTS() for NUTS "
    "on the rewards)"
)


def _is_normal(prior: dist.Distribution) -> bool:
    base = prior
    while isinstance(base, (dist.Independent, dist.ExpandedDistribution)):
        base = base.base_dist
    return type(base) is dist.Normal


def default_route(problem: BIRLProblem) -> tuple[Kernel, Parameterisation]:
    """``(kernel, parameterisation)`` that :func:`fit` uses when neither is given.

    The exact value-space sampler, ``RefractiveNUTS()`` in ``Values()``, where it applies
    and was measured faster per effective sample than NUTS on the rewards: a state
    reward (or fixed absorbing states), the hard backup, a fixed ``eta``, and a Normal
    prior with from :data:`MIN_REFRACTIVE_VALUES` (a uniform box: from
    :data:`MIN_REFRACTIVE_BOX_VALUES`) to :data:`~inference.laplace.MAX_DIMENSION` free
    values (where its Laplace metric applies; beyond, each boundary crossing updates a
    dense inverse of that size). Everywhere else ``NUTS()`` on the rewards. Both sample
    the stated posterior.
    """
    from inference.exact_values import check_refractive

    try:
        check_refractive(problem)
    except ValueError:
        return NUTS(), Rewards()
    if problem.latent_eta:
        return NUTS(), Rewards()
    if _is_normal(problem.prior):
        fewest = MIN_REFRACTIVE_VALUES
    elif box_bounds(problem.prior.support) is not None:
        fewest = MIN_REFRACTIVE_BOX_VALUES
    else:
        return NUTS(), Rewards()
    # the free values, counted as fit's Laplace-metric size check counts them
    if not fewest <= _num_params(problem, Values()) <= MAX_DIMENSION:
        return NUTS(), Rewards()
    return RefractiveNUTS(), Values()


def default_metric(problem: BIRLProblem, num_warmup: int) -> Metric:
    """The metric :func:`fit` gives the default ``RefractiveNUTS()`` route when none is given.

    Under a uniform box, and for a Normal prior below :data:`MIN_LAPLACE_METRIC_VALUES`
    free values, a dense metric adapted over the warm-up's windows by shrinkage toward
    each window's diagonal, ``Dense(shrinkage=True)`` (the Laplace Gaussian ignores the
    walls; small problems do not repay its search); ``Diagonal()`` under the box where
    the warm-up has no such window. From :data:`MIN_AVERAGED_METRIC_VALUES` free values
    the averaged Laplace metric; else the Laplace metric adapted to the warm-up's draws,
    where the warm-up has room for its window (``Laplace()`` where not).
    """
    windows = adaptation_windows(num_warmup)
    if box_bounds(problem.prior.support) is not None:
        # on the goal task at 144 states (benchmark, 500 warm-up steps, three seeds)
        # 0.024-0.032 s per effective sample with trees of 42-46 leaves, against
        # 0.036-0.047 and 112-140 leaves for the adapted diagonal metric
        return Dense(shrinkage=True) if windows else Diagonal()
    num_values = _num_params(problem, Values())
    if windows and num_values < MIN_LAPLACE_METRIC_VALUES:
        return Dense(shrinkage=True)
    if num_values >= MIN_AVERAGED_METRIC_VALUES:
        return Laplace(average=AVERAGED_LAPLACE_DRAWS)
    return Laplace(adapt=shrinkage_window(num_warmup) != (0, 0))


def _check_combination(kernel: Kernel, parameterisation: Parameterisation, problem) -> None:
    if not isinstance(kernel, Kernel):
        raise ValueError(
            f"kernel must be one of inference.kernels (NUTS(), MH(), PolicyWalk(), MAP()), "
            f"got {kernel!r}"
        )
    if not isinstance(parameterisation, Parameterisation):
        raise ValueError(
            f"parameterisation must be Rewards() or Values(), got {parameterisation!r}"
        )
    if not isinstance(parameterisation, kernel.parameterisations):
        raise ValueError(
            f"{type(kernel).__name__} samples "
            f"{' or '.join(p.__name__ for p in kernel.parameterisations)}, "
            f"not {type(parameterisation).__name__}"
        )
    if parameterisation.posterior == "valuewalk" and not kernel.valuewalk:
        raise ValueError(f"posterior='valuewalk' is not available with {type(kernel).__name__}")
    if problem.latent_eta and not kernel.latent_eta:
        raise ValueError(f"{type(kernel).__name__} samples the reward only: give a fixed eta")
    if isinstance(kernel, PolicyWalk) and problem.backup[0] != "hard":
        raise ValueError("PolicyWalk needs the hard (max) Bellman backup")
    kernel.check(problem, parameterisation)


def _check_init_theta(problem: BIRLProblem, theta) -> jax.Array:
    theta = np.asarray(theta, dtype=float)
    shape = problem.reward_model.param_shape
    if theta.shape != shape:
        raise ValueError(f"init_theta must have shape {shape}, got {theta.shape}")
    if not np.all(np.isfinite(theta)):
        raise ValueError("init_theta has non-finite entries")
    box = box_bounds(problem.prior.support)
    inside = theta
    if box is not None:  # a MAP on a face of the box is allowed: it is moved inside
        low, high = (np.asarray(b, dtype=float) for b in box)
        # only points on the closed box are moved; points outside it stay outside
        closed = (theta >= low) & (theta <= high)
        margin = 1e-6 * (high - low)
        inside = np.where(closed, np.clip(theta, low + margin, high - margin), theta)
    if not np.all(np.asarray(problem.prior.support(jnp.asarray(inside)))):
        raise ValueError("init_theta is outside the prior's support")
    return jnp.asarray(theta, jnp.result_type(float))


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
            values) or a uniform box (64 to 4096), else ``NUTS()`` on ``Rewards()``.
        parameterisation: :class:`~inference.parameterisation.Rewards` (default with a
            given kernel) or ``Values``, each with ``posterior="stated"`` or
            ``"valuewalk"``.
        metric: :class:`~inference.metric.Diagonal` (default), ``Dense`` or, for NUTS
            and RefractiveNUTS, ``Laplace`` (MCMC kernels other than PolicyWalk);
            ``Laplace(adapt=True)`` and ``Dense(shrinkage=True)`` for RefractiveNUTS;
            ``Laplace(average=n)``. On the default route the default is
            :func:`default_metric`'s.
        num_warmup, num_samples, num_chains: MCMC sizes per chain (default 500, 1000, 2).
        chain_method: ``"parallel"`` (a device per chain), ``"sequential"``, or
            ``"vectorized"`` (NUTS chains in lockstep on one device); default parallel
            when there is a device per chain, else sequential.
        init_theta: start every chain at these reward parameters (in value space at
            their optimal values); NUTS and MH without the Laplace metric.
        seed: PRNG seed; the same seed gives the same draws.

    Returns:
        a :class:`~inference.posterior.Posterior`, or a
        :class:`~inference.posterior.MAPFit` for ``kernel=MAP()``.
    """
    problem = make_problem(
        mdp, prior, eta=eta, eta_prior=eta_prior, reward_model=reward_model, planning=planning
    )
    # the default route is chosen by the problem only, never by the other options
    defaulted = kernel is None and parameterisation is None
    if defaulted:
        kernel, parameterisation = default_route(problem)
    kernel = NUTS() if kernel is None else kernel
    parameterisation = Rewards() if parameterisation is None else parameterisation
    demonstration = problem.check_demonstration(demonstration)
    _check_combination(kernel, parameterisation, problem)
    seed = check_seed(seed)
    key = jax.random.key(seed)
    padded = demonstration.padded(bucket_length(len(demonstration)))

    if isinstance(kernel, MAP):
        given = {"metric": metric, "num_warmup": num_warmup, "num_samples": num_samples}
        given |= {"num_chains": num_chains, "chain_method": chain_method, "init_theta": init_theta}
        _refuse(given, "does not apply to MAP(), which runs no chains")
        result = _map_search(_map_config(kernel, parameterisation), problem, padded, key)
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

    assert isinstance(kernel, MCMCKernelSpec)
    num_warmup = check_count("num_warmup", 500 if num_warmup is None else num_warmup, 0)
    if metric is None and defaulted and isinstance(kernel, RefractiveNUTS):
        metric = default_metric(problem, num_warmup)
    metric = Diagonal() if metric is None else metric
    if not isinstance(metric, Metric):
        raise ValueError(f"metric must be Diagonal(), Dense() or Laplace(), got {metric!r}")
    if kernel.metrics and not kernel.takes_metric(metric):
        if isinstance(metric, kernel.metrics):  # Laplace(adapt=True), Dense(shrinkage=True)
            raise ValueError(
                f"{metric!r} applies to RefractiveNUTS, not {type(kernel).__name__}: "
                "use Laplace() or Dense()"
            )
        raise ValueError(f"{type(metric).__name__}() is not a metric of {type(kernel).__name__}")
    if not kernel.metrics and metric != Diagonal():
        raise ValueError(f"{type(kernel).__name__} takes no metric")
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
    if init_theta is not None:
        if not kernel.takes_start or metric.sets_starts:
            hint = _DEFAULT_HINT if defaulted and isinstance(kernel, RefractiveNUTS) else ""
            raise ValueError(
                "init_theta applies to NUTS and MH without the Laplace metric, which "
                f"starts from its own draws{hint}"
            )
        init_theta = _check_init_theta(problem, init_theta)
    if isinstance(kernel, PolicyWalk):
        init_theta = lattice_origin(problem, kernel.step_size)
    if isinstance(metric, Laplace):
        size = _num_params(problem, parameterisation)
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
        init_theta is not None,
    )
    draws = sample_chains(plan, problem, padded, key, init_theta)
    return Posterior(
        problem,
        demonstration,
        kernel,
        parameterisation,
        metric,
        draws.samples,
        draws.stats,
        draws.pointwise_log_likelihood[..., : len(demonstration)],
        draws.laplace,
    )


def _site_sizes(problem: BIRLProblem, parameterisation: Parameterisation):
    shape = problem.reward_model.param_shape
    if isinstance(parameterisation, Values):
        shape = (shape[0],)
    return [shape] + ([()] if problem.latent_eta else [])


def _num_params(problem: BIRLProblem, parameterisation: Parameterisation) -> int:
    """How many numbers a chain samples (the reward's or values' sites, and ``eta``)."""
    return sum(int(np.prod(s)) for s in _site_sizes(problem, parameterisation))


class _MAPConfig(NamedTuple):
    values: bool
    num_restarts: int
    num_steps: int
    learning_rate: float


def _map_config(kernel: MAP, parameterisation: Parameterisation) -> _MAPConfig:
    num_steps, learning_rate = kernel.settings(parameterisation)
    return _MAPConfig(
        isinstance(parameterisation, Values), kernel.num_restarts, num_steps, learning_rate
    )


def _search(config: _MAPConfig, problem, demonstration, key):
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
def _map_search(config: _MAPConfig, problem, demonstration, key):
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
def _map_batch(config: _MAPConfig, problem, demonstrations, keys):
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
    GPUs, of each process joined by :func:`inference.distributed.initialize`); each
    process fits its own contiguous block and every process receives the whole
    result (:func:`inference.distributed.run_batched`). A batch that does not divide
    evenly over the devices is padded with copies of the last demonstration, whose
    results are dropped.
    """
    kernel = MAP() if kernel is None else kernel
    if not isinstance(kernel, MAP):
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
    _check_combination(kernel, parameterisation, problem)
    batch = stacked.batch_shape[0] if len(stacked.batch_shape) == 1 else None
    if batch is None:
        raise ValueError(f"a batch of demonstrations has one batch axis, got {stacked.batch_shape}")
    if keys is None:
        keys = jax.random.split(jax.random.key(check_seed(seed)), batch)
    elif seed != 0:
        raise ValueError("give seed or keys, not both")
    elif jnp.shape(keys) != (batch,) or not jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
        raise ValueError(f"keys must be {batch} typed PRNG keys (jax.random.split), got {keys!r}")
    static = (_map_config(kernel, parameterisation),)
    outputs = run_batched(_map_batch, (stacked, keys), (problem,), static, devices=devices)
    rewards, policies, log_joints, params = outputs
    return BatchMAP(rewards, policies, log_joints, params)
