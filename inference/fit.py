"""``fit``: one call from an MDP and a demonstration to a reward posterior."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
from jax.flatten_util import ravel_pytree
from numpyro.infer import MCMC, NUTS

from inference.laplace import laplace_approximation, laplace_starts
from inference.map import find_map, find_value_space_map
from inference.mh import RandomWalkMH
from inference.policywalk import PolicyWalk
from inference.posterior import Posterior
from models.birl import BIRLProblem, birl_model
from models.demonstration import Demonstration
from models.mdp import MDP
from models.priors import box_bounds
from models.rewards import RewardModel
from models.value_space import check_state_reward, check_value_space, value_space_model

__all__ = ["fit", "fit_batch", "BatchMAP", "METHODS"]

METHODS = ("nuts", "mh", "policywalk", "map")

_EXTRA_FIELDS = {
    "nuts": ("potential_energy", "diverging", "accept_prob", "num_steps"),
    "mh": ("potential_energy", "accept_prob"),
    "policywalk": ("potential_energy", "accept_prob"),
}


def _check_positive_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


PARAMETERISATIONS = ("reward", "values")
MASS_MATRICES = ("diagonal", "dense", "laplace")


def _kernel(method: str, model, kernel_kwargs: dict):
    if method == "nuts":
        return NUTS(model, **kernel_kwargs)
    if method == "mh":
        return RandomWalkMH(model, **kernel_kwargs)
    return PolicyWalk(**kernel_kwargs)


def _problem(
    mdp, demonstration, prior, eta, eta_prior, reward_model, backup_kind, temperature, planning
) -> BIRLProblem:
    """The :class:`BIRLProblem` of ``fit``'s arguments (default prior: ``Uniform(-1, 1)``)."""
    planning = {"backup_kind": backup_kind, "temperature": temperature, **(planning or {})}
    return BIRLProblem(
        mdp,
        demonstration,
        dist.Uniform(-1.0, 1.0) if prior is None else prior,
        eta=eta,
        eta_prior=eta_prior,
        reward_model=reward_model,
        planning=planning,
    )


CHAIN_METHODS = ("parallel", "sequential", "vectorized")


def _chain_method(num_chains: int, chain_method: str | None) -> str:
    """NumPyro's ``chain_method``, checked; ``None`` picks parallel when it can."""
    devices = jax.local_device_count()
    if chain_method is None:
        # Parallel chains need one XLA device each (see inference.use_cpu_cores); without
        # them run the chains one after the other rather than let NumPyro warn.
        return "parallel" if devices >= num_chains else "sequential"
    if chain_method not in CHAIN_METHODS:
        raise ValueError(f"chain_method must be one of {CHAIN_METHODS}, got {chain_method!r}")
    if chain_method == "parallel" and devices < num_chains:
        raise ValueError(
            f"chain_method='parallel' needs a device per chain: {num_chains} chains, "
            f"{devices} devices (call inference.use_cpu_cores before JAX starts)"
        )
    return chain_method


def fit(
    mdp: MDP,
    demonstration: Demonstration,
    prior: dist.Distribution | None = None,
    *,
    eta: float = 1.0,
    eta_prior: dist.Distribution | None = None,
    reward_model: RewardModel | None = None,
    method: str = "nuts",
    num_warmup: int = 500,
    num_samples: int = 1000,
    num_chains: int = 2,
    seed: int = 0,
    backup_kind: str = "hard",
    temperature: float = 1.0,
    planning: dict | None = None,
    kernel_kwargs: dict | None = None,
    num_restarts: int = 8,
    map_steps: int | None = None,
    record: bool = False,
    parameterisation: str = "reward",
    value_jacobian: bool = True,
    mass_matrix: str = "diagonal",
    init_theta=None,
    chain_method: str | None = None,
    progress_bar: bool = False,
) -> Posterior:
    """Fit the BIRL posterior over the reward.

    Args:
        mdp: the demonstrator's world model.
        demonstration: the observed state-action pairs.
        prior: NumPyro distribution over the reward parameters; a scalar one means
            i.i.d. components. Default ``Uniform(-1, 1)``, the paper's box.
        eta: fixed confidence ``eta`` of the Boltzmann likelihood.
        eta_prior: if given, ``eta`` is latent with this hyperprior (NUTS, MH, MAP).
        reward_model: parameterisation (state, state-action, linear); default state.
        method: ``"nuts"``, ``"mh"`` (adaptive random walk), ``"policywalk"`` or ``"map"``.
        num_warmup, num_samples, num_chains: MCMC sizes (per chain).
        seed: PRNG seed; the same seed gives the same draws.
        backup_kind, temperature: the Bellman backup (``"hard"`` max or ``"soft"``).
        planning: further options of :func:`models.planning.value_iteration`.
        kernel_kwargs: options of the kernel (``NUTS``, :class:`RandomWalkMH`,
            :class:`PolicyWalk` e.g. ``step_size``).
        num_restarts, map_steps: for ``"map"``: restarts and Adam steps per restart
            (default 500 on rewards, 4000 in value space, where a step is one Bellman
            sweep rather than a value iteration).
        record: keep deterministic ``q_values`` and ``policy`` sites (NUTS and MH).
        parameterisation: ``"reward"`` samples ``r`` (value iteration inside the
            likelihood); ``"values"`` samples the optimal values ``V`` and recovers ``r``
            by the Bellman equation (:mod:`models.value_space`; NUTS and MH, state
            rewards, unbounded priors). Both report the ``reward`` draws. With
            ``"map"``, ``"values"`` searches for the same reward MAP over ``V``
            (:func:`inference.map.find_value_space_map`).
        value_jacobian: ``True`` (default) samples the stated posterior; with
            ``"values"`` that includes the Jacobian ``log det(I - gamma P_pi)``. ``False``
            targets the posterior that value-space sampling without that Jacobian
            samples (ValueWalk's), ``p(r | H) / det(I - gamma P_pi(r))``, in either
            parameterisation (state rewards only), so the two can be checked
            against each other. On rewards that factor is piecewise constant (it
            jumps where the greedy policy changes), so NUTS mixes well only on
            small MDPs.
        mass_matrix: the NUTS metric (MH proposal covariance): ``"diagonal"`` or
            ``"dense"``, adapted over the warm-up; or, for NUTS, ``"laplace"``: the inverse
            Hessian at the mode, fixed, with chains started from the Laplace
            approximation (:mod:`inference.laplace`; the warm-up adapts the step size).
        init_theta: start every NUTS or MH chain at these reward parameters (the
            prior's space, e.g. a MAP's ``map_params()[problem.param_site]``); in value
            space at their optimal values. Default: NumPyro's uniform initialisation.
            Not with ``mass_matrix="laplace"``, which starts from its own draws.
        chain_method: NumPyro's: ``"parallel"`` (a device per chain), ``"sequential"``,
            or ``"vectorized"`` (all chains in lockstep on one device: one ``vmap``,
            the way to run many chains on one GPU); default parallel when there are
            enough devices, else sequential.
        progress_bar: show NumPyro's progress bar.

    Returns:
        a :class:`~inference.posterior.Posterior`.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if parameterisation not in PARAMETERISATIONS:
        raise ValueError(
            f"parameterisation must be one of {PARAMETERISATIONS}, got {parameterisation!r}"
        )
    if parameterisation == "values" and method not in ("nuts", "mh", "map"):
        raise ValueError(f"parameterisation='values' runs with nuts, mh or map, not {method!r}")
    if not value_jacobian and method not in ("nuts", "mh"):
        raise ValueError(f"value_jacobian=False runs with nuts or mh, not {method!r}")
    if mass_matrix not in MASS_MATRICES:
        raise ValueError(f"mass_matrix must be one of {MASS_MATRICES}, got {mass_matrix!r}")
    if mass_matrix == "dense" and method not in ("nuts", "mh"):
        raise ValueError(f"mass_matrix='dense' applies to nuts and mh, not {method!r}")
    if mass_matrix == "laplace" and method != "nuts":
        raise ValueError(f"mass_matrix='laplace' applies to nuts, not {method!r}")
    _check_positive_int("num_samples", num_samples)
    _check_positive_int("num_chains", num_chains)
    _check_positive_int("num_warmup", num_warmup, minimum=0)
    _check_positive_int("seed", seed, minimum=0)
    _check_positive_int("num_restarts", num_restarts)
    if chain_method == "vectorized" and method != "nuts":
        raise ValueError(f"chain_method='vectorized' runs with nuts, not {method!r}")
    chain_method = _chain_method(num_chains, chain_method)
    if map_steps is not None:
        _check_positive_int("map_steps", map_steps)
    problem = _problem(
        mdp, demonstration, prior, eta, eta_prior, reward_model, backup_kind, temperature, planning
    )
    key = jax.random.key(seed)
    if method == "map":
        if parameterisation == "values":
            check_value_space(problem)
            search = partial(find_value_space_map, num_steps=map_steps or 4000)
        else:
            search = partial(find_map, num_steps=map_steps or 500)
        result = jax.jit(lambda k: search(problem, k, num_restarts=num_restarts))(key)
        params = {k: np.asarray(v) for k, v in result.params.items()}
        samples = {k: v[None, None] for k, v in params.items()}
        if problem.param_site != "reward":
            samples["reward"] = np.asarray(problem.reward(jnp.asarray(params[problem.param_site])))[
                None, None
            ]
        return Posterior(problem, method, samples, _map_params=params)

    if parameterisation == "values":
        check_value_space(problem)
        model, model_kwargs = value_space_model, {"jacobian": value_jacobian}
    else:
        if not value_jacobian:
            check_state_reward(problem)
        model, model_kwargs = birl_model, {"record": record, "value_jacobian": value_jacobian}
    kernel_kwargs = dict(kernel_kwargs or {})
    if init_theta is not None:
        if method not in ("nuts", "mh") or mass_matrix == "laplace":
            raise ValueError(
                "init_theta applies to nuts and mh without the Laplace metric, which "
                "starts from its own draws"
            )
        kernel_kwargs.setdefault("init_strategy", _start_at(problem, init_theta, parameterisation))
    init_params = None
    key, key_laplace = jax.random.split(key)
    if mass_matrix == "dense":
        kernel_kwargs.setdefault("dense_mass", True)
    elif mass_matrix == "laplace":
        laplace_kwargs, init_params = _laplace_metric(
            key_laplace, model, problem, model_kwargs, num_chains
        )
        kernel_kwargs.update(laplace_kwargs)
    mcmc = MCMC(
        _kernel(method, model, kernel_kwargs),
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method=chain_method,
        progress_bar=progress_bar,
    )
    mcmc.run(
        key,
        problem,
        extra_fields=_EXTRA_FIELDS[method],
        init_params=init_params,
        **model_kwargs,
    )
    samples = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items()}
    idata = _to_datatree(mcmc, problem, samples, model, model_kwargs)
    return Posterior(problem, method, samples, idata=idata, mcmc=mcmc)


def _start_at(problem: BIRLProblem, theta, parameterisation: str):
    """``init_to_value`` at the reward parameters ``theta`` (checked), or their values."""
    from numpyro.infer import init_to_value

    from models.planning import value_iteration
    from models.value_space import value_space_free_states

    theta = np.asarray(theta, dtype=float)
    shape = problem.reward_model.param_shape
    if theta.shape != shape:
        raise ValueError(f"init_theta must have shape {shape}, got {theta.shape}")
    if not np.all(np.isfinite(theta)):
        raise ValueError("init_theta has non-finite entries")
    box = box_bounds(problem.prior.support)
    if box is not None:  # a MAP on the boundary: NUTS needs an interior point
        low, high = (np.asarray(b, dtype=float) for b in box)
        margin = 1e-6 * (high - low)
        theta = np.where(
            (theta >= low) & (theta <= high), np.clip(theta, low + margin, high - margin), theta
        )
    if not np.all(np.asarray(problem.prior.support(jnp.asarray(theta)))):
        raise ValueError("init_theta is outside the prior's support")
    if parameterisation == "reward":
        return init_to_value(values={problem.param_site: theta})
    values = value_iteration(problem.mdp, problem.reward(jnp.asarray(theta)), **problem.planning)
    free = value_space_free_states(problem)
    values = values.values if free is None else values.values[free]
    return init_to_value(values={"values": np.asarray(values)})


def _laplace_metric(key, model, problem: BIRLProblem, model_kwargs: dict, num_chains: int):
    """Kernel options for a fixed Laplace metric and per-chain starting points."""
    from numpyro.infer.util import initialize_model, potential_energy

    def potential(z):
        return potential_energy(model, (problem,), model_kwargs, z)

    # The unconstrained sites' shapes, found abstractly: run eagerly, initialize_model
    # compiles each of its operations on its own (seconds on a first call), and its
    # search for a valid random start would be compiled into the Laplace step too.
    # The search starts at z = 0 instead (the centre of a box prior, eta = 1 for a
    # positive one, V = 0 in value space).
    shapes = jax.eval_shape(
        lambda k: initialize_model(k, model, model_args=(problem,), model_kwargs=model_kwargs)[0].z,
        key,
    )
    start = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    laplace = jax.jit(lambda z: laplace_approximation(potential, z))(start)
    starts = laplace_starts(laplace, key, num_chains)
    unravel = ravel_pytree(start)[1]
    init_params = jax.vmap(unravel)(starts)
    if num_chains == 1:
        init_params = jax.tree.map(lambda x: x[0], init_params)
    # one dense block over all sites, in sorted order as ravel_pytree flattens them
    options = {
        "dense_mass": True,
        "inverse_mass_matrix": {tuple(sorted(start)): laplace.inverse_mass_matrix},
        "adapt_mass_matrix": False,
    }
    return options, init_params


_SAMPLE_STATS = {  # NumPyro's extra fields under ArviZ's names
    "potential_energy": "lp",
    "accept_prob": "acceptance_rate",
    "num_steps": "n_steps",
    "diverging": "diverging",
}


def _to_datatree(mcmc: MCMC, problem: BIRLProblem, samples: dict, model, model_kwargs: dict):
    """ArviZ ``DataTree``: ``posterior``, ``sample_stats``, ``log_likelihood``, ``observed_data``.

    Built here rather than by ``arviz.from_numpyro``, which runs the model eagerly to
    find its observed sites (about a second of compiling small operations) and lists
    ``numpyro.factor`` terms as observations. The pointwise log-likelihood of the
    ``actions`` comes from one jitted, vectorised pass over the draws.
    """
    import arviz as az
    from numpyro.infer import log_likelihood

    mdp = problem.mdp
    coords = {"pair": np.arange(len(problem.demonstration))}
    dims = {"actions": ["pair"]}
    if mdp.state_labels is not None:
        coords["state"] = list(mdp.state_labels)
        if problem.reward_model.param_shape == (mdp.num_states,):
            dims[problem.param_site] = ["state"]
            dims["values"] = ["state"]
        reward_shape = jax.eval_shape(problem.reward, jnp.zeros(problem.reward_model.param_shape))
        if reward_shape.shape == (mdp.num_states,):
            dims["reward"] = ["state"]

    stats = {}
    for field, value in mcmc.get_extra_fields(group_by_chain=True).items():
        if field in _SAMPLE_STATS:
            value = np.asarray(value)
            stats[_SAMPLE_STATS[field]] = -value if field == "potential_energy" else value
    if "n_steps" in stats:
        stats["tree_depth"] = np.log2(stats["n_steps"]).astype(int) + 1
        max_depth = getattr(mcmc.sampler, "_max_tree_depth", None)
        if max_depth is not None:
            stats["reached_max_tree_depth"] = stats["tree_depth"] >= max_depth

    pointwise = jax.jit(
        lambda draws: log_likelihood(model, draws, problem, batch_ndims=2, **model_kwargs)
    )(samples)
    data = {
        "posterior": samples,
        "sample_stats": stats,
        "log_likelihood": {"actions": np.asarray(pointwise["actions"])},
        "observed_data": {"actions": np.asarray(problem.demonstration.actions)},
    }
    return az.from_dict(data, coords=coords, dims=dims)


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


def fit_batch(
    mdp: MDP,
    demonstrations: Sequence[Demonstration],
    prior: dist.Distribution | None = None,
    *,
    eta: float = 1.0,
    eta_prior: dist.Distribution | None = None,
    reward_model: RewardModel | None = None,
    seed: int = 0,
    backup_kind: str = "hard",
    temperature: float = 1.0,
    planning: dict | None = None,
    num_restarts: int = 8,
    map_steps: int = 500,
    learning_rate: float = 0.05,
    devices: Sequence[jax.Device] | None = None,
) -> BatchMAP:
    """MAP rewards of many demonstrations at once: one ``jit(vmap(find_map))``.

    All demonstrations must have the same number of pairs (their states may differ).
    Each gets its own restart points (keys split from ``seed``), so the result does
    not depend on ``devices``.

    The batch axis is sharded over ``devices`` (default: all local devices, e.g. the
    CPU cores exposed by :func:`inference.use_cpu_cores`, or the GPUs): ``jit``
    partitions the vmapped search so that each device fits its share. A batch that
    does not divide evenly is padded with copies of the last demonstration, whose
    results are dropped.
    """
    demonstrations = list(demonstrations)
    if not demonstrations:
        raise ValueError("fit_batch needs at least one demonstration")
    lengths = {len(d) for d in demonstrations}
    if len(lengths) != 1:
        raise ValueError(f"all demonstrations must have the same length, got {sorted(lengths)}")
    _check_positive_int("seed", seed, minimum=0)
    problem = _problem(
        mdp,
        demonstrations[0],
        prior,
        eta,
        eta_prior,
        reward_model,
        backup_kind,
        temperature,
        planning,
    )
    for demo in demonstrations[1:]:
        dataclasses.replace(problem, demonstration=demo)  # validates each against the MDP
    states = jnp.stack([d.states for d in demonstrations])
    actions = jnp.stack([d.actions for d in demonstrations])
    keys = jax.random.split(jax.random.key(seed), len(demonstrations))

    def one(key, s, a):
        result = find_map(
            problem,
            key,
            num_restarts=num_restarts,
            num_steps=map_steps,
            learning_rate=learning_rate,
            actions=a,
            states=s,
        )
        theta = result.params[problem.param_site]
        reward = problem.reward(theta)
        policy = jnp.argmax(problem.solve(theta).q_values, axis=-1)
        return reward, policy, result.log_joint, result.params

    batch = len(demonstrations)
    inputs = _shard_batch((keys, states, actions), list(devices or jax.local_devices()))
    outputs = jax.jit(jax.vmap(one))(*inputs)
    rewards, policies, log_joints, params = jax.tree.map(lambda x: np.asarray(x)[:batch], outputs)
    return BatchMAP(rewards, policies, log_joints, params)


def _shard_batch(arrays, devices: list):
    """Pad the leading axis to a multiple of ``len(devices)`` and shard it over them."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    batch = arrays[0].shape[0]
    padded = -(-batch // len(devices)) * len(devices)

    def pad(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], padded - batch, axis=0)])

    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
    return [jax.device_put(pad(x), sharding) for x in arrays]
