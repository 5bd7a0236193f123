"""Speed of posterior sampling and planning on N x N gridworlds (a benchmark, not a test).

Three tasks on the gridworld of :mod:`models.worlds.gridworld` (five actions stay, down,
right, up, left; the intended cell with probability 0.9, and each of the five
action targets another 0.02), stored as sparse successor lists, discount 0.9 (0.95 on
``features``):

``goal``
    The goal in the top-right cell with reward +1, 0 elsewhere. 50 demonstration
    pairs: episodes of length 2N from the top-left cell under ``softmax(eta Q)`` of
    the true reward. Posterior: uniform box prior on ``[-1, 1]`` per cell, the same
    ``eta = 5``. Default 500 warm-up and 1000 draws per chain.
``features``
    Feature rewards ``r = Phi theta`` (:class:`~models.rewards.LinearReward`) on the
    gridworld with discount 0.95: K random binary features (each cell on with
    probability 0.2, seeded; :func:`feature_count` gives K) and a goal feature on
    the top-right cell; true weights ``N(0, 1)``, the goal's +1. 200 pairs: states
    uniform over the cells, actions from ``softmax(5 Q)`` of the true reward.
    Posterior: ``N(0, 1)`` per weight, ``eta = 5``. Default 300 warm-up and 500
    draws per chain; the kernels ``nuts`` (value iteration from zeros),
    ``nuts-reference`` and ``nuts-tangent`` (the planning option ``warm_start``,
    :mod:`models.birl`) and ``nuts-tangent-bicgstab`` (also ``adjoint="bicgstab"``),
    each with the diagonal metric, then ``nuts-tangent-bicgstab:dense``, fit's default
    route for these weights (:func:`inference.fit.default_choice`); the rows add
    ``warm_start``, ``adjoint``, ``sweeps_per_gradient`` and ``draw_gradient_s``
    (:func:`warm_start_speed`). No size limit for the slow kernels: the weights, not
    the states, are sampled.
``valuewalk``
    ValueWalk's benchmark (Bajgar et al., UAI 2024): N^2 cells plus one absorbing
    state entered from the top-right goal cell, whose reward is fixed at 0 (not
    inferred); true reward +10 at the goal, -30 on an obstacle in column N//2, rows
    0 .. N//2 - 1, and -1 elsewhere. 50 pairs from whole episodes from the top-left
    cell under the Boltzmann policy with eta = 1, truncated at 50. Likelihood
    ``eta = 1``, prior ``N(0, 10^2)`` per cell reward. Default 100 warm-up and
    1000 draws per chain.

Kernels: ``nuts`` and ``mh`` sample the rewards (value iteration inside the
likelihood); ``nuts-values`` and ``mh-values`` sample the optimal values
(:mod:`models.value_space`, Jacobian included); ``refractive-nuts`` samples them with
:class:`~inference.RefractiveNUTS`, the stated posterior exactly. A ``-valuewalk``
suffix samples ValueWalk's posterior instead (``posterior="valuewalk"``: the
value-space Jacobian dropped, ValueWalk's default): ``nuts-values-valuewalk`` and
``mh-values-valuewalk`` in value space, ``nuts-valuewalk`` on the rewards (a check of
the value-space chains, which mixes badly beyond a few states: the dropped factor is
piecewise constant); ``policywalk`` walks the reward lattice; ``map`` is the MAP
search alone (wall time and memory only). The ``method`` column is the sampler
(``nuts``, ``mh``, ``refractive-nuts``, ...), the ``kernel`` column the name here. The NUTS
metric is the task's default for the parameterisation (on ``valuewalk``: Laplace in value space, see
:mod:`inference.tuning.laplace`, diagonal on rewards), or ``--mass-matrix``, or per kernel
as ``KERNEL:METRIC`` (e.g. ``nuts-values-valuewalk:diagonal``); it is recorded per row.
The ``SLOW_KERNELS`` are skipped above ``--max-slow-states``.
After the rows, ``agreement.csv`` compares every kernel's posterior mean and sd
with a converged kernel that samples the same posterior.

Each (size, kernel) runs in a fresh process, so ``peak_memory_mb`` is that run's
own peak resident memory and compilation is counted in ``wall_s`` (results
materialised before the clock stops). Where the calling process uses a persistent
compilation cache (:func:`inference.runtime.compilation_cache.use_compilation_cache`, or
``python -m experiments --compilation-cache DIR``), so does every row's process:
``programs_from_cache`` counts the programs it loaded instead of compiling, and
``compile_time_saved_s`` the compilation time they had taken. Chains run in parallel,
one per CPU core; ``s_per_ess`` is wall seconds over the minimum bulk ESS of the pooled chains, and
``max_rhat`` the rank-normalised R-hat over them. ``compile_s`` is the part of ``wall_s``
that JAX spent tracing, lowering and compiling programs (``"total"`` of
:func:`inference.compile_seconds`): the fixed cost of a fit's first run in a process,
which a second fit of the same structure does not pay; ``s_per_ess_without_compile``
is ``(wall_s - compile_s) / min_ess``. Per size also: one forward value
iteration and one gradient, and the bytes per second of one Bellman sweep next to
a NumPy matrix-vector product over a matrix of the same number of rows.
For ``refractive-nuts`` rows, after the fit (outside its wall time and memory): the time of
its leapfrog step and the fraction of it that the policy boundaries and box walls take
(:mod:`experiments.plane_time`).

``python -m experiments benchmark`` runs the goal task (one piece per size; sizes
and kernels in :data:`EXPERIMENT`). Every option is an argument of
:func:`run`::

    from experiments.benchmark import run
    run([3, 6, 12, 32], ["nuts", "mh", "policywalk"], "DIR")
    run([3, 6, 12, 32], out="DIR", task="valuewalk")
    run([100], ["map", "nuts-values-valuewalk"], "DIR", task="valuewalk", warmup=50, samples=50)
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from experiments.entry import Experiment
from experiments.piece import Piece, Run
from experiments.plane_time import PLANE_TIME_COLUMNS, plane_time
from inference import (
    MAP,
    MH,
    NUTS,
    Dense,
    Diagonal,
    Laplace,
    PolicyWalk,
    RefractiveNUTS,
    Rewards,
    Values,
    compile_seconds,
)
from inference.fit import AVERAGED_LAPLACE_DRAWS, check_combination, default_metric
from inference.kernels import MCMCKernelSpec

PLANNING_COLUMNS = (
    "forward_s",
    "gradient_s",
    "gradient_over_forward",
    "sweep_gb_s",
    "numpy_matvec_gb_s",
    "sweeps_from_zero",
    "sweeps_warm",
)
"""What :func:`planning_speed` measures; it depends on the size only."""
CROSSING_COLUMNS = (
    "leapfrog_steps",
    "refractions",
    "reflections",
    "wall_reflections",
    "capped_drifts",
)
"""Per trajectory (means over the draws): leapfrog steps, and the plane events of the
refractive kernel (policy boundaries crossed, reflected from; box walls; drifts cut
short by the event cap, which should be 0). Empty for kernels without them."""
WARM_START_COLUMNS = ("warm_start", "adjoint", "sweeps_per_gradient", "draw_gradient_s")
"""What :func:`warm_start_speed` measures for the :data:`WARM_START_KERNELS` rows."""
COLUMNS = [
    "task",
    "states",
    "method",
    "kernel",
    "mass_matrix",
    "start",
    "transitions",
    "warmup",
    "samples",
    "chains",
    "target_accept_prob",
    "wall_s",
    "min_ess",
    "s_per_ess",
    "max_rhat",
    "compile_s",
    "s_per_ess_without_compile",
    "peak_memory_mb",
    "programs_from_cache",
    "compile_time_saved_s",
    *CROSSING_COLUMNS,
    *PLANE_TIME_COLUMNS,
    *PLANNING_COLUMNS,
    *WARM_START_COLUMNS,
]
TABLE_COLUMNS = [
    "task",
    "states",
    "kernel",
    "mass_matrix",
    "start",
    "transitions",
    "wall_s",
    "min_ess",
    "s_per_ess",
    "max_rhat",
    "compile_s",
    "peak_memory_mb",
    "forward_s",
    "gradient_s",
    "sweep_gb_s",
    "numpy_matvec_gb_s",
    "sweeps_per_gradient",
    "draw_gradient_s",
]
KERNELS = {
    # name in the CSV's kernel column -> (kernel, parameterisation); PolicyWalk's
    # lattice step is the task's, so it is set in kernel_objects
    "map": (MAP(), Rewards()),
    "map-values": (MAP(), Values()),
    "nuts": (NUTS(), Rewards()),
    "nuts-reference": (NUTS(), Rewards()),
    "nuts-tangent": (NUTS(), Rewards()),
    "nuts-tangent-bicgstab": (NUTS(), Rewards()),
    "nuts-valuewalk": (NUTS(), Rewards(posterior="valuewalk")),
    "mh": (MH(), Rewards()),
    "policywalk": (PolicyWalk(), Rewards()),
    "nuts-values": (NUTS(), Values()),
    "mh-values": (MH(), Values()),
    "nuts-values-valuewalk": (NUTS(), Values(posterior="valuewalk")),
    "refractive-nuts": (RefractiveNUTS(), Values()),
    "mh-values-valuewalk": (MH(), Values(posterior="valuewalk")),
}
"""The benchmark's kernels by name: the objects that :func:`inference.fit` runs."""
WARM_START_KERNELS = {
    "nuts": {},
    "nuts-reference": {"warm_start": "reference"},
    "nuts-tangent": {"warm_start": "tangent"},
    "nuts-tangent-bicgstab": {"warm_start": "tangent", "adjoint": "bicgstab"},
}
"""The planning options of the kernels on rewards that differ in them only: the
``warm_start`` (:data:`models.birl.WARM_STARTS`) and the backward pass's ``adjoint``
(:func:`models.planning.value_iteration`)."""
METRICS = {
    "diagonal": Diagonal(),
    "dense": Dense(),
    "dense-shrunk": Dense(shrinkage=True),
    "laplace": Laplace(),
    "laplace-adapted": Laplace(adapt=True),
    # the same from the mode of the earlier polish, two BFGS searches (Newton's method
    # is Laplace's default), to compare the two (docs/design/default-route.md)
    "laplace-adapted-bfgs": Laplace(adapt=True, polish="bfgs"),
    # fit's default route's averaged metric (inference.default_metric)
    "laplace-averaged": Laplace(average=AVERAGED_LAPLACE_DRAWS),
}
FIT_METRIC = "fit"
"""A task default's metric name for :func:`inference.fit.default_metric`: the metric of
fit's default route for the problem and the warm-up's length."""
TASK_DEFAULTS = {
    "goal": {
        "warmup": 500,
        "samples": 1000,
        "methods": ["nuts", "mh", "policywalk"],
        "policywalk_step": 0.1,
        # the exact kernel: fit's default under a box (inference.default_metric), a
        # dense metric from each warm-up window's draws shrunk toward their diagonal;
        # at 144 states trees of 42-46 leaves against 112-140 for the diagonal one
        "mass_matrix": {"values": "diagonal", "reward": "diagonal", "refractive-nuts": FIT_METRIC},
    },
    "features": {
        "warmup": 300,
        "samples": 500,
        # the first four differ in the planning options only, the last in the metric:
        # fit's default route for these weights (inference.fit.default_choice)
        "methods": [
            "nuts",
            "nuts-reference",
            "nuts-tangent",
            "nuts-tangent-bicgstab",
            "nuts-tangent-bicgstab:dense",
        ],
        "policywalk_step": 0.1,
        "mass_matrix": {"values": "diagonal", "reward": "diagonal"},
        # the weights are sampled, not the states: no kernel is slow by the states
        "max_slow_states": None,
    },
    "valuewalk": {
        "warmup": 100,
        "samples": 1000,
        "methods": ["nuts", "nuts-values", "nuts-values-valuewalk", "policywalk"],
        "policywalk_step": 1.0,
        # chosen by measurement (docs/design/default-route.md): with 100 warm-up steps an
        # adapted diagonal metric leaves value-space NUTS with trees of ~270 steps and an ESS
        # of ~100 per 2000 draws at 145 states; the Laplace metric gives ~120 steps and ~1100.
        # At 1025 states the Laplace trees hit the depth cap (step size 0.004) and the
        # adapted diagonal metric is 2x cheaper per effective sample, hence the
        # size limit. On rewards the Laplace metric mixed worse than the diagonal one.
        # the exact kernel: fit's default route's metric (inference.default_metric): its
        # dense metric shrunk over the warm-up windows below MIN_LAPLACE_METRIC_VALUES free
        # values, then the Laplace metric reshaped by the warm-up's draws (the
        # determinant's jumps make the stated posterior unlike the Laplace Gaussian;
        # measured at 145 states: min ESS 547 instead of 292 at about the same tree
        # length, 311 and 318 leaves; no gain at 37 states), and from
        # MIN_AVERAGED_METRIC_VALUES the averaged Laplace one, up to the Laplace size
        # limit (docs/design/default-route.md)
        "mass_matrix": {
            "values": "laplace",
            "reward": "diagonal",
            "refractive-nuts": FIT_METRIC,
            "laplace_max_params": 512,
        },
    },
}
WARM_START_STEP = 0.1
"""The warm-start measurement's move: this fraction of the reward's sd per state."""
DENSE_COMPARISON_STATES = 4096
"""Above this many states the NumPy dense matrix-vector comparison is skipped."""
STARTS = ("prior", "map")
SLOW_KERNELS = ("nuts", "nuts-valuewalk", "mh", "policywalk", "nuts-values", "mh-values")
"""Kernels whose cost grows fast with the states (value iteration inside the likelihood,
lattice walks, or an exact Jacobian that stalls): skipped above ``max_slow_states``."""


def _best_time(fn, repeats: int = 5) -> float:
    """Minimum wall time of ``fn()`` (which must block on its result) over repeats."""
    fn()  # compile
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def goal_task(size: int, seed: int):
    """``(mdp, demonstration, fit options)`` of the goal gridworld of side ``size``."""
    import jax

    from models.planning import value_iteration
    from models.priors import uniform_box
    from models.worlds.gridworld import goal_reward, gridworld, sample_demonstration

    eta = 5.0
    mdp = gridworld(size, sparse=True, discount=0.9)
    q = value_iteration(mdp, goal_reward(mdp.num_states, size - 1)).q_values
    demo = sample_demonstration(
        jax.random.key(seed), mdp, q, eta, start=0, num_pairs=50, episode_length=2 * size
    )
    return mdp, demo, {"prior": uniform_box(-1.0, 1.0), "eta": eta}


def valuewalk_reward(size: int) -> np.ndarray:
    """``[N^2 + 1]`` true reward of ValueWalk's task (the absorbing state last, 0)."""
    reward = -np.ones(size * size + 1)
    reward[[row * size + size // 2 for row in range(size // 2)]] = -30.0
    reward[size - 1] = 10.0
    reward[-1] = 0.0
    return reward


def valuewalk_task(size: int, seed: int):
    """``(mdp, demonstration, fit options)`` of ValueWalk's gridworld of side ``size``."""
    import jax
    import numpyro.distributions as dist

    from models.planning import value_iteration
    from models.rewards import PartialStateReward
    from models.worlds.gridworld import gridworld, sample_demonstration

    mdp = gridworld(size, sparse=True, discount=0.9, absorbing_goal=size - 1)
    absorbing = size * size
    q = value_iteration(mdp, valuewalk_reward(size)).q_values
    demo = sample_demonstration(
        jax.random.key(seed),
        mdp,
        q,
        1.0,
        start=0,
        num_pairs=50,
        episode_length=10 * size * size,
        terminal=absorbing,
    )
    options = {
        "prior": dist.Normal(0.0, 10.0),
        "eta": 1.0,
        "reward_model": PartialStateReward(absorbing + 1, {absorbing: 0.0}),
    }
    return mdp, demo, options


FEATURE_DENSITY = 0.2
"""The probability that a cell has one of the ``features`` task's random features."""
FEATURE_PAIRS = 200
"""The ``features`` task's demonstration pairs."""


def feature_count(size: int) -> int:
    """K, the random features of the ``features`` task on the ``size x size`` grid: 5
    below 100 x 100, 10 from there."""
    return 5 if size < 100 else 10


def grid_features(size: int, num_features: int, rng) -> np.ndarray:
    """``[N^2, K + 1]`` binary features: ``K`` random ones (each cell on with
    probability :data:`FEATURE_DENSITY`), then the goal cell (top right)."""
    cells = size * size
    random = rng.random((cells, num_features)) < FEATURE_DENSITY
    goal = np.arange(cells)[:, None] == size - 1
    return np.concatenate([random, goal], axis=1).astype(float)


def boltzmann_pairs(mdp, q_values, eta: float, num_pairs: int, rng):
    """``(states, actions)`` ``[n]``: states uniform, ``a ~ softmax(eta Q(x, .))`` (Gumbel max)."""
    states = rng.integers(0, mdp.num_states, num_pairs)
    logits = eta * np.asarray(q_values, float)[states]
    actions = np.argmax(logits + rng.gumbel(size=logits.shape), axis=-1)
    return states, actions


def features_task(size: int, seed: int):
    """``(mdp, demonstration, fit options)`` of the feature-reward gridworld of side ``size``."""
    import numpyro.distributions as dist

    from models.demonstration import Demonstration
    from models.planning import value_iteration
    from models.rewards import LinearReward
    from models.worlds.gridworld import gridworld

    eta = 5.0
    rng = np.random.default_rng(seed)
    mdp = gridworld(size, sparse=True, discount=0.95)
    num_features = feature_count(size)
    features = grid_features(size, num_features, rng)
    weights = np.append(rng.normal(size=num_features), 1.0)
    q = value_iteration(mdp, features @ weights).q_values
    states, actions = boltzmann_pairs(mdp, q, eta, FEATURE_PAIRS, rng)
    options = {
        "prior": dist.Normal(0.0, 1.0),
        "eta": eta,
        "reward_model": LinearReward(features),
    }
    return mdp, Demonstration(mdp, states, actions), options


TASKS = {"goal": goal_task, "valuewalk": valuewalk_task, "features": features_task}


def planning_speed(mdp) -> dict:
    """Forward solve, gradient, and bandwidth of one Bellman sweep vs NumPy.

    Also the sweeps value iteration takes from zero and from a warm start: the
    values of a reward :data:`WARM_START_STEP` of its sd away in every state, as
    the previous leapfrog step of a sampler would leave them.
    """
    import jax
    import jax.numpy as jnp

    from models.planning import bellman_q, value_iteration

    # the MDP's own precision (float32 in the benchmark's processes), so that the
    # sweep loop's carry keeps its dtype
    dtype = mdp.probs.dtype
    reward = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, mdp.num_states), dtype)
    forward = jax.jit(lambda r: value_iteration(mdp, r).values)
    gradient = jax.jit(jax.grad(lambda r: jnp.sum(value_iteration(mdp, r).values)))
    forward_s = _best_time(lambda: forward(reward).block_until_ready())
    gradient_s = _best_time(lambda: gradient(reward).block_until_ready())

    noise = jax.random.normal(jax.random.key(1), reward.shape, reward.dtype)
    nearby = reward + WARM_START_STEP * jnp.std(reward) * noise
    sweeps_to = jax.jit(lambda r, v0: value_iteration(mdp, r, values_init=v0).num_iterations)
    sweeps_from_zero = int(sweeps_to(nearby, jnp.zeros_like(reward)))
    sweeps_warm = int(sweeps_to(nearby, forward(reward)))

    sweeps = 200
    reward_sa = jnp.broadcast_to(reward[:, None], (mdp.num_states, mdp.num_actions))

    @jax.jit
    def many_sweeps(values):
        return jax.lax.fori_loop(
            0, sweeps, lambda _, v: jnp.max(bellman_q(mdp, reward_sa, v), -1), values
        )

    values = jnp.zeros(mdp.num_states, dtype)
    sweep_s = _best_time(lambda: many_sweeps(values).block_until_ready()) / sweeps
    itemsize = dtype.itemsize
    # probabilities, successor indices (int32) and gathered values, plus the [S, A]
    # output; the shared form gathers one list per state, not one per action
    gathered = mdp.indices[0].size if mdp.shared_successors else mdp.probs.size
    sweep_bytes = (
        mdp.probs.size * itemsize
        + gathered * (4 + itemsize)
        + mdp.num_states * mdp.num_actions * itemsize
    )
    row = {
        "forward_s": forward_s,
        "gradient_s": gradient_s,
        "gradient_over_forward": gradient_s / forward_s,
        "sweep_gb_s": sweep_bytes / sweep_s / 1e9,
        "numpy_matvec_gb_s": "",
        "sweeps_from_zero": sweeps_from_zero,
        "sweeps_warm": sweeps_warm,
    }
    if mdp.num_states <= DENSE_COMPARISON_STATES:  # above, the dense matrix would not fit
        matrix = np.random.default_rng(0).random(
            (mdp.num_actions * mdp.num_states, mdp.num_states), dtype=np.float32
        )
        vector = np.ones(mdp.num_states, np.float32)
        matvec_s = _best_time(lambda: matrix @ vector, repeats=20)
        row["numpy_matvec_gb_s"] = matrix.nbytes / matvec_s / 1e9
    return row


TRANSITIONS = ("successors", "dense-array", "dense")
"""How a task's MDP is given to ``fit``: as successor lists (``MDP(successors=...)``), as
the dense ``[A, S, S]`` array a user may have (``MDP(array)``, stored as the MDP's
default ``storage="auto"`` chooses), or as that array kept dense (``storage="dense"``)."""


def as_given(mdp, transitions: str):
    """The task's MDP as ``transitions`` (:data:`TRANSITIONS`) says a user gives it."""
    from models.mdp import MDP

    if transitions == "successors":
        return mdp
    labels = {"state_labels": mdp.state_labels, "action_labels": mdp.action_labels}
    storage = "dense" if transitions == "dense" else "auto"
    array = np.asarray(mdp.dense_transitions())
    return MDP(array, float(mdp.discount), storage=storage, **labels)


def parse_kernel(spec: str) -> tuple[str, str | None]:
    """``"KERNEL[:METRIC]"`` as ``(kernel, metric or None)``, checked."""
    kernel, _, metric = spec.partition(":")
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose from {list(KERNELS)}")
    if metric and metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r} in {spec!r}; choose from {list(METRICS)}")
    if metric:
        check_takes_metric(kernel, metric)
    return kernel, metric or None


def check_takes_metric(kernel: str, metric: str) -> None:
    """Raise ``ValueError`` unless the benchmark kernel ``kernel`` runs with the metric
    named ``metric`` (the kernel's own :meth:`~inference.kernels.MCMCKernelSpec.takes_metric`)."""
    sampler = KERNELS[kernel][0]
    if not isinstance(sampler, MCMCKernelSpec) or not sampler.metrics:
        raise ValueError(f"{kernel} takes no metric, got {metric!r}")
    if not sampler.takes_metric(METRICS[metric]):
        raise ValueError(f"{kernel} does not take the {metric} metric")


def kernel_objects(kernel: str, policywalk_step: float, target_accept_prob=None):
    """``(kernel, parameterisation)`` objects of the benchmark kernel ``kernel``.

    ``target_accept_prob`` replaces the kernel's own step-size target (``None``: keep
    it); a kernel without one (:func:`takes_target_accept_prob`) is an error.
    """
    sampler, parameterisation = KERNELS[kernel]
    if isinstance(sampler, PolicyWalk):
        sampler = PolicyWalk(step_size=policywalk_step)
    if target_accept_prob is not None:
        if not takes_target_accept_prob(kernel):
            takers = ", ".join(k for k in KERNELS if takes_target_accept_prob(k))
            raise ValueError(
                f"target_accept_prob applies to kernels that adapt a step size to an "
                f"acceptance rate ({takers}); {kernel} has none"
            )
        sampler = dataclasses.replace(sampler, target_accept_prob=target_accept_prob)
    return sampler, parameterisation


def kernel_method(kernel: str) -> str:
    """The sampler of the benchmark kernel ``kernel``: its name without the
    parameterisation's, the posterior's and the warm start's suffixes
    (``nuts-values-valuewalk``, ``nuts-tangent``: ``nuts``)."""
    for suffix in ("-bicgstab", "-reference", "-tangent"):
        kernel = kernel.removesuffix(suffix)
    return kernel.removesuffix("-valuewalk").removesuffix("-values")


def with_warm_start(task_options: dict, kernel: str) -> dict:
    """The task's fit options with the planning options of ``kernel``
    (:data:`WARM_START_KERNELS`; the task's options unchanged for the others)."""
    if not WARM_START_KERNELS.get(kernel):
        return task_options
    planning = dict(task_options.get("planning") or {})
    return {**task_options, "planning": planning | WARM_START_KERNELS[kernel]}


def warm_start_speed(post, seed: int, max_draws: int = 100) -> dict:
    """Sweeps and seconds of a log-density gradient at the posterior's draws.

    At up to ``max_draws`` draws spread over the pooled chains, with the problem's
    warm start set as :class:`~inference.NUTS` sets it (the same short MAP search
    from the same key): ``sweeps_per_gradient``, the mean number of forward Bellman
    sweeps of the likelihood's value iteration, and ``draw_gradient_s``, the mean
    wall time of one gradient of the log joint (one draw after another, materialised;
    the best of three passes).
    """
    import jax
    import jax.numpy as jnp

    from inference.kernels.map_estimate import warm_start_reference
    from models.demonstration import bucket_length

    problem, demo = post.problem, post.demonstration
    demo = demo.padded(bucket_length(len(demo)))  # as fit pads it
    site = problem.param_site
    draws = np.asarray(post.samples[site])
    draws = draws.reshape((-1,) + draws.shape[2:])
    picked = jnp.asarray(
        draws[np.linspace(0, len(draws) - 1, min(max_draws, len(draws))).astype(int)]
    )
    if problem.warm_start != "zeros":
        # NUTS.chains' key: the program's preparation key, folded
        key_prepare = jax.random.split(jax.random.key(seed))[0]
        reference = warm_start_reference(problem, demo, jax.random.fold_in(key_prepare, 1))
        problem = problem.with_reference(reference)

    def log_joint(theta):
        return problem.log_joint({site: theta}, demo)

    sweeps = jax.jit(jax.vmap(lambda t: problem.solve(t).num_iterations))(picked)
    gradients = jax.jit(lambda thetas: jax.lax.map(jax.grad(log_joint), thetas))
    total = _best_time(lambda: gradients(picked).block_until_ready(), repeats=3)
    return {
        "warm_start": problem.warm_start,
        "adjoint": problem.planning.get("adjoint", "auto"),
        "sweeps_per_gradient": float(np.mean(np.asarray(sweeps))),
        "draw_gradient_s": total / len(picked),
    }


def takes_target_accept_prob(kernel: str) -> bool:
    """Whether the benchmark kernel ``kernel`` adapts its step size to an acceptance rate."""
    return hasattr(KERNELS[kernel][0], "target_accept_prob")


def metric_name(metric) -> str:
    """The :data:`METRICS` name of the metric object ``metric``."""
    for name, candidate in METRICS.items():
        if candidate == metric:
            return name
    raise ValueError(f"{metric!r} is none of the benchmark's metrics ({', '.join(METRICS)})")


def kernel_mass_matrix(kernel: str, mass_matrix, problem, num_warmup: int) -> str:
    """The name of the metric a kernel runs with (``"none"`` for MAP and PolicyWalk).

    ``mass_matrix`` is one metric, asked for (a kernel that does not take it is an
    error; :func:`inference.fit` refuses a size it does not fit), or a task's default,
    ``{parameterisation: metric}`` (a kernel's name as a key overrides its
    parameterisation's) with an optional ``"laplace_max_params"``: the default applies
    where the kernel takes it and the problem has at most that many parameters (a dense
    metric: Laplace's or an adapted one), else the diagonal metric. The name
    :data:`FIT_METRIC` is fit's default route's metric for ``problem`` and ``num_warmup``
    warm-up steps (:func:`inference.fit.default_metric`), up to the Laplace size limit
    (:data:`~inference.tuning.laplace.MAX_DIMENSION`) whatever ``"laplace_max_params"``.
    """
    from inference.tuning.laplace import MAX_DIMENSION

    sampler, parameterisation = KERNELS[kernel]
    if not sampler.metrics:
        return "none"
    if not isinstance(mass_matrix, dict):
        check_takes_metric(kernel, mass_matrix)
        return mass_matrix
    limit = mass_matrix.get("laplace_max_params", MAX_DIMENSION)
    name = mass_matrix["values" if isinstance(parameterisation, Values) else "reward"]
    name = mass_matrix.get(kernel, name)
    if name == FIT_METRIC:
        name, limit = metric_name(default_metric(problem, num_warmup)), MAX_DIMENSION
    large = Values().size(problem) > min(limit, MAX_DIMENSION)
    # a dense metric (Laplace's, or adapted) beyond its size: F x F floats, and a
    # Cholesky factor at every window's end
    if not sampler.takes_metric(METRICS[name]) or (
        isinstance(METRICS[name], Laplace | Dense) and large
    ):
        name = "diagonal"
    return name


def kernel_start(kernel: str, mass_matrix: str, start: str) -> str:
    """Where a kernel's chains start: ``"map"`` or ``"prior"`` (NumPyro's uniform
    initialisation) as asked, ``"laplace"`` (draws of the Laplace approximation)
    with that metric, ``"none"`` for the MAP search and PolicyWalk (its own start)."""
    if not KERNELS[kernel][0].metrics:
        return "none"
    laplace = isinstance(METRICS.get(mass_matrix), Laplace)
    return "laplace" if laplace else start


def sample_speed(
    mdp,
    demo,
    task_options,
    kernel,
    *,
    warmup,
    samples,
    chains,
    seed,
    mass_matrix="diagonal",
    policywalk_step=0.1,
    start="prior",
    target_accept_prob=None,
) -> dict:
    """Fit once and report wall time, ESS, R-hat (the caller times nothing else).

    ``start="map"`` (see :func:`kernel_start`) first runs the MAP search in the
    kernel's parameterisation and starts the chains there; its time is included.
    Also ``moments``: the posterior mean, sd and MCSE of the mean of every inferred
    reward (:func:`draw_moments`), for :func:`agreement`, and ``posterior``, the fit
    (neither a CSV column).
    """
    from inference import fit

    sampler, parameterisation = kernel_objects(kernel, policywalk_step, target_accept_prob)
    options = {"kernel": sampler, "parameterisation": parameterisation}
    task_options = with_warm_start(task_options, kernel)
    compiled_before = compile_seconds()["total"]
    began = time.perf_counter()
    if isinstance(sampler, MAP):
        found = fit(mdp, demo, seed=seed, **task_options, **options)
        np.asarray(found.map_reward())  # materialised
        return {
            "wall_s": time.perf_counter() - began,
            "min_ess": "",
            "s_per_ess": "",
            "max_rhat": "",
            "compile_s": compile_seconds()["total"] - compiled_before,
            "s_per_ess_without_compile": "",
        }
    if mass_matrix != "none":
        options["metric"] = METRICS[mass_matrix]
    if start == "map":
        # the reward MAP, searched in the kernel's space (the ValueWalk posterior's
        # mode is not the reward MAP, and the MAP search targets the stated one)
        space = Values() if isinstance(parameterisation, Values) else Rewards()
        found = fit(mdp, demo, kernel=MAP(), parameterisation=space, seed=seed, **task_options)
        options["init_theta"] = found.map_params()[found.problem.param_site]
    post = fit(
        mdp,
        demo,
        num_warmup=warmup,
        num_samples=samples,
        num_chains=chains,
        seed=seed,
        **task_options,
        **options,
    )
    draws = np.asarray(post.samples[post.problem.param_site])  # materialised
    wall = time.perf_counter() - began
    compiling = compile_seconds()["total"] - compiled_before
    with warnings.catch_warnings():
        # a chain stuck at one point has zero variance: ArviZ warns and R-hat is inf,
        # which the row reports
        warnings.simplefilter("ignore", RuntimeWarning)
        diagnostics = post.diagnostics(warn=False)
        moments = draw_moments(draws)
    stats = {"num_steps": "leapfrog_steps"} | {name: name for name in CROSSING_COLUMNS[1:]}
    crossings = {
        column: float(np.mean(post.stats[name]))
        for name, column in stats.items()
        if name in post.stats
    }
    return {
        **crossings,
        "wall_s": wall,
        "min_ess": diagnostics.min_ess_bulk,
        "s_per_ess": wall / diagnostics.min_ess_bulk,
        "max_rhat": diagnostics.max_rhat,
        "compile_s": compiling,
        # what a second fit of the same structure in this process costs: no compiling
        "s_per_ess_without_compile": (wall - compiling) / diagnostics.min_ess_bulk,
        "moments": moments,
        "posterior": post,
    }


def draw_moments(draws) -> dict:
    """``{"mean", "sd", "mcse"}`` ``[...]`` of ``draws [chains, draws, ...]``.

    The mean and sd of the pooled draws and ArviZ's Monte Carlo standard error of the
    mean, for comparing two samplers' means in combined MCSE (:func:`agreement`).
    """
    import arviz as az

    draws = np.asarray(draws)
    flat = draws.reshape((-1,) + draws.shape[2:])
    mcse = np.asarray(az.mcse(az.from_dict({"posterior": {"x": draws}}), method="mean")["x"])
    return {"mean": flat.mean(0), "sd": flat.std(0), "mcse": mcse}


def _peak_memory_mb() -> float:
    """The peak resident memory of this process's own program, in MB.

    Linux's ``VmHWM``: ``ru_maxrss`` is no measure here, since Linux carries it over
    ``exec``, so a spawned row's process would report its parent's size when that
    is larger (the command's, after the experiments before the benchmark). Elsewhere
    ``ru_maxrss`` (KiB on Linux, bytes on macOS).
    """
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0**2 if sys.platform == "darwin" else 1024.0)


def _measure(task: str, size: int, spec: str, settings: dict, planning: dict | None) -> dict:
    """One benchmark row, in a fresh process (so that memory and compilation are its own).

    ``spec`` is ``KERNEL[:METRIC]``; ``planning`` the size's planning speed if an
    earlier row measured it.
    """
    from inference import use_cpu_cores
    from inference.fit import make_problem
    from inference.runtime.compilation_cache import programs_from_cache, use_compilation_cache

    use_cpu_cores(settings["chains"])
    if settings["compilation_cache"] is not None:  # a spawned process has JAX's defaults
        use_compilation_cache(**settings["compilation_cache"])
    kernel, metric = parse_kernel(spec)
    mdp, demo, task_options = TASKS[task](size, settings["seed"])
    mdp = as_given(mdp, settings["transitions"])
    problem = make_problem(mdp, **task_options)
    check_combination(*KERNELS[kernel], problem)
    mass_matrix = kernel_mass_matrix(
        kernel, metric or settings["mass_matrix"], problem, settings["warmup"]
    )
    start = kernel_start(kernel, mass_matrix, settings["start"])
    row = {
        "task": task,
        "states": mdp.num_states,
        "method": kernel_method(kernel),
        "kernel": kernel,
        "start": start,
        "transitions": settings["transitions"],
        "warmup": settings["warmup"],
        "samples": settings["samples"],
        "chains": settings["chains"],
        # the step-size target the kernel ran with (its own unless asked for)
        "target_accept_prob": getattr(
            kernel_objects(kernel, 1.0, settings["target_accept_prob"])[0],
            "target_accept_prob",
            "",
        ),
        "mass_matrix": mass_matrix,
        **(planning or planning_speed(mdp)),
    }
    slow_limit = settings["max_slow_states"]
    if kernel in SLOW_KERNELS and slow_limit is not None and mdp.num_states > slow_limit:
        row.update(wall_s="skipped", min_ess="", s_per_ess="", max_rhat="")
    else:
        row.update(
            sample_speed(
                mdp,
                demo,
                task_options,
                kernel,
                warmup=settings["warmup"],
                samples=settings["samples"],
                chains=settings["chains"],
                seed=settings["seed"],
                mass_matrix=mass_matrix,
                policywalk_step=settings["policywalk_step"],
                start=start,
                target_accept_prob=settings["target_accept_prob"],
            )
        )
    row["peak_memory_mb"] = _peak_memory_mb()
    if settings["compilation_cache"] is not None:
        loaded = programs_from_cache()
        row["programs_from_cache"] = loaded["programs"]
        row["compile_time_saved_s"] = round(loaded["compile_time_saved_s"], 2)
    post = row.pop("posterior", None)
    if post is not None and isinstance(post.kernel, RefractiveNUTS):
        row.update(plane_time(post, seed=settings["seed"]))
    if post is not None and kernel in WARM_START_KERNELS:
        row.update(warm_start_speed(post, settings["seed"]))
    return row


def run(
    sizes,
    methods=None,
    out="results/benchmark",
    *,
    task="goal",
    warmup=None,
    samples=None,
    chains=2,
    seed=0,
    mass_matrix=None,
    policywalk_step=None,
    max_slow_states=None,
    start="prior",
    transitions="successors",
    target_accept_prob=None,
    quiet=False,
) -> list[dict]:
    """Run every (size, kernel), writing ``benchmark.csv`` after each and ``benchmark.md``.

    Then ``agreement.csv`` / ``agreement.md``: every kernel's posterior mean and sd
    against a reference kernel sampling the same posterior (see :func:`agreement`).
    ``mass_matrix`` defaults to the task's (recorded per row); ``max_slow_states``
    skips :data:`SLOW_KERNELS` on larger MDPs (default the task's, else 145);
    ``start="map"`` starts NUTS and MH chains (other than Laplace-metric ones) at the
    MAP (:func:`kernel_start`);
    ``transitions`` says how the task's MDP reaches ``fit`` (:data:`TRANSITIONS`);
    ``target_accept_prob`` replaces every kernel's step-size target (each kernel must
    have one: NUTS, MH, RefractiveNUTS);
    ``quiet`` prints nothing (by default a line per row and the tables).
    """
    from experiments.files import atomic_write_text, markdown_table, write_csv
    from inference.runtime.compilation_cache import compilation_cache_settings
    from models.checks import check_seed

    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    check_seed(seed)

    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
    defaults = TASK_DEFAULTS[task]
    methods = list(methods or defaults["methods"])
    for spec in methods:
        parse_kernel(spec)
    if target_accept_prob is not None:
        # before any row runs: a kernel without a target, or the kernel's own range check
        for spec in methods:
            kernel_objects(parse_kernel(spec)[0], 1.0, target_accept_prob)
    settings = {
        "warmup": defaults["warmup"] if warmup is None else warmup,
        "samples": defaults["samples"] if samples is None else samples,
        "chains": chains,
        "seed": seed,
        "mass_matrix": mass_matrix or defaults["mass_matrix"],
        "policywalk_step": policywalk_step or defaults["policywalk_step"],
        "max_slow_states": (
            defaults.get("max_slow_states", 145) if max_slow_states is None else max_slow_states
        ),
        "start": start,
        "transitions": transitions,
        "target_accept_prob": target_accept_prob,
        "compilation_cache": compilation_cache_settings(),
    }
    if transitions not in TRANSITIONS:
        raise ValueError(f"transitions must be one of {TRANSITIONS}, got {transitions!r}")
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    if isinstance(settings["mass_matrix"], str) and settings["mass_matrix"] not in METRICS:
        raise ValueError(f"mass_matrix must be one of {list(METRICS)}, got {mass_matrix!r}")
    out = Path(out)
    rows = []
    context = multiprocessing.get_context("spawn")
    for size in sizes:
        planning = None  # planning speed depends on the size only: measure it once
        for kernel in methods:
            with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
                row = pool.submit(_measure, task, size, kernel, settings, planning).result()
            planning = {k: row[k] for k in PLANNING_COLUMNS}
            rows.append(row)
            # every finished row is on disk before the next one starts
            write_csv(out / "benchmark.csv", rows, COLUMNS)
            say(f"done: {task} {row['states']} states, {kernel}: {row['wall_s']}")
    table = markdown_table(rows, TABLE_COLUMNS)
    atomic_write_text(out / "benchmark.md", table + "\n")
    say(table)
    agreeing = agreement(rows)
    if agreeing:
        write_csv(out / "agreement.csv", agreeing, AGREEMENT_COLUMNS)
        agreement_table = markdown_table(agreeing, AGREEMENT_COLUMNS)
        atomic_write_text(out / "agreement.md", agreement_table + "\n")
        say(agreement_table)
    return rows


AGREEMENT_COLUMNS = [
    "task",
    "states",
    "posterior",
    "kernel",
    "reference",
    "max_z_mean",
    "max_sd_ratio_error",
    "kernel_rhat",
    "reference_rhat",
]


def _label(row: dict) -> str:
    return f"{row['kernel']}:{row['mass_matrix']}"


def agreement(rows: list[dict]) -> list[dict]:
    """Each kernel's posterior mean and sd against a reference with the same target.

    Two posteriors are sampled, named as the parameterisation's ``posterior``: the
    stated one (``stated``: every kernel but the ``-valuewalk`` ones) and ValueWalk's,
    which drops the value-space Jacobian (``valuewalk``).
    Within each (task, states, posterior) the reference is the converged kernel
    (R-hat < 1.01) with the largest minimum ESS. ``max_z_mean`` is the largest
    ``|mean_k - mean_ref| / sqrt(mcse_k^2 + mcse_ref^2)`` over the rewards (about 4
    or below when the two agree, for 144 rewards), ``max_sd_ratio_error`` the largest
    ``|sd_k / sd_ref - 1|``.
    """
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        if "moments" not in row:
            continue
        target = KERNELS[row["kernel"]][1].posterior
        groups.setdefault((row["task"], row["states"], target), []).append(row)
    out = []
    for (task, states, target), members in groups.items():
        converged = [r for r in members if r["max_rhat"] < 1.01]
        if not converged or len(members) < 2:
            continue
        reference = max(converged, key=lambda r: r["min_ess"])
        ref = reference["moments"]
        for row in members:
            if row is reference:
                continue
            mine = row["moments"]
            z = np.abs(mine["mean"] - ref["mean"]) / np.hypot(mine["mcse"], ref["mcse"])
            out.append(
                {
                    "task": task,
                    "states": states,
                    "posterior": target,
                    "kernel": _label(row),
                    "reference": _label(reference),
                    "max_z_mean": float(np.max(z)),
                    "max_sd_ratio_error": float(np.max(np.abs(mine["sd"] / ref["sd"] - 1))),
                    "kernel_rhat": row["max_rhat"],
                    "reference_rhat": reference["max_rhat"],
                }
            )
    return out


def add_arguments(parser) -> None:
    """The benchmark's options of ``python -m experiments benchmark``."""
    parser.add_argument(
        "--task",
        choices=sorted(TASKS) + ["fit-loop"],
        default=None,
        help="benchmark: the gridworld task (default goal), or fit-loop: a loop of fits "
        "of one structure (experiments/fit_loop.py)",
    )
    parser.add_argument("--fits", type=int, default=None, help="fit-loop: fits per kernel")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="benchmark: N of N x N")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=None,
        help=f"benchmark: kernels to run, KERNEL or KERNEL:METRIC (default: the task's); "
        f"kernels: {', '.join(KERNELS)}; metrics: {', '.join(METRICS)}",
    )
    parser.add_argument("--warmup", type=int, default=None, help="benchmark: warm-up steps")
    parser.add_argument("--samples", type=int, default=None, help="benchmark: draws per chain")
    parser.add_argument("--chains", type=int, default=None, help="benchmark: chains (default 2)")
    parser.add_argument(
        "--mass-matrix",
        choices=list(METRICS),
        default=None,
        help="benchmark: NUTS metric (MH: proposal covariance; laplace is NUTS only); "
        "default: the task's",
    )
    parser.add_argument("--policywalk-step", type=float, default=None)
    parser.add_argument(
        "--transitions",
        choices=TRANSITIONS,
        default=None,
        help="benchmark: how the MDP is given to fit: successor lists (default), the dense "
        "[A, S, S] array (stored as storage='auto' chooses), or that array kept dense",
    )
    parser.add_argument(
        "--max-slow-states",
        type=int,
        default=None,
        help=f"benchmark: skip {', '.join(SLOW_KERNELS)} on MDPs with more states (145)",
    )
    parser.add_argument(
        "--target-accept-prob",
        type=float,
        default=None,
        help="benchmark: the step-size adaptation's acceptance target of every kernel run "
        "(NUTS, MH, refractive-nuts; default: each kernel's own)",
    )
    parser.add_argument(
        "--start",
        choices=STARTS,
        default=None,
        help="benchmark: where NUTS and MH chains start (the MAP search is timed with the "
        "row); Laplace-metric chains start from the Laplace draws",
    )


#: ``python -m experiments`` option -> keyword of :func:`run`
OPTIONS = {
    "task": "task",
    "sizes": "sizes",
    "methods": "methods",
    "warmup": "warmup",
    "samples": "samples",
    "chains": "chains",
    "mass_matrix": "mass_matrix",
    "policywalk_step": "policywalk_step",
    "transitions": "transitions",
    "max_slow_states": "max_slow_states",
    "start": "start",
    "target_accept_prob": "target_accept_prob",
    "fits": "fits",
}


# -- the command's options, pieces and report section --------------------------------------------


def command_sizes(defaults: dict, args) -> dict:
    """The benchmark's sizes: ``defaults`` with the command's benchmark options.

    A task other than the default ``goal`` keeps only the sizes of ``defaults``; its
    kernels and run lengths are the task's (:data:`TASK_DEFAULTS`).
    """
    given = {key: getattr(args, name) for name, key in OPTIONS.items()}
    given = {key: value for key, value in given.items() if value is not None}
    if given.get("task", "goal") != "goal":
        defaults = {"sizes": defaults["sizes"]}
    return {**defaults, **given}


def _flags(names) -> str:
    return ", ".join("--" + name.replace("_", "-") for name in names)


def check_command(args, names: list[str]) -> None:
    """Refuse benchmark options without the benchmark, or with a task they do not fit."""
    given = [name for name in OPTIONS if getattr(args, name) is not None]
    if given and "benchmark" not in names:
        raise ValueError(f"{_flags(given)} applies to the benchmark only; name it: benchmark")
    if args.fits is not None and args.task != "fit-loop":
        raise ValueError("--fits applies to --task fit-loop only")
    if args.task == "fit-loop":
        gridworld = [name for name in given if name not in ("task", "fits")]
        if gridworld:
            raise ValueError(
                f"{_flags(gridworld)} applies to the gridworld tasks, not --task fit-loop"
            )


def _run_options(sizes: dict) -> dict:
    """The benchmark's sizes that :func:`run` takes as keywords (and a size piece depends on)."""
    return {k: v for k, v in sizes.items() if k not in ("sizes", "fits")}


def _size_piece(size: int):
    def compute(command: Run) -> dict:
        import os
        import shutil

        from experiments.files import write_csv

        options = _run_options(command.sizes["benchmark"])
        methods = options.pop("methods", None)
        folder = command.out / "benchmark"
        stage = folder / f".stage-{size}"
        shutil.rmtree(stage, ignore_errors=True)
        (folder / "sizes").mkdir(parents=True, exist_ok=True)
        rows = run(
            [size],
            None if methods is None else list(methods),
            stage,
            seed=command.seed,
            quiet=True,  # its own table and lines; the command says when a piece is done
            **options,
        )
        # each kernel's posterior against a reference on the same target (needs the
        # draws' moments, which the rows' CSV does not keep: written per size here)
        write_csv(stage / "agreement.csv", agreement(rows), AGREEMENT_COLUMNS)
        os.replace(stage / "agreement.csv", folder / f"sizes/{size}-agreement.csv")
        # the staged CSV is complete now; one rename puts it in place
        os.replace(stage / "benchmark.csv", folder / f"sizes/{size}.csv")
        shutil.rmtree(stage, ignore_errors=True)
        return {"states": rows[0]["states"]}

    return compute


def _table_piece(command: Run) -> dict:
    from experiments import plots
    from experiments.files import atomic_write_text, markdown_table, read_csv, write_csv

    folder = command.out / "benchmark"
    rows, agreeing = [], []
    for size in command.sizes["benchmark"]["sizes"]:
        rows += read_csv(folder / f"sizes/{size}.csv")
        agreeing += read_csv(folder / f"sizes/{size}-agreement.csv")
    write_csv(folder / "benchmark.csv", rows, COLUMNS)
    atomic_write_text(folder / "benchmark.md", markdown_table(rows, TABLE_COLUMNS) + "\n")
    write_csv(folder / "agreement.csv", agreeing, AGREEMENT_COLUMNS)
    atomic_write_text(
        folder / "agreement.md",
        (markdown_table(agreeing, AGREEMENT_COLUMNS) if agreeing else "") + "\n",
    )
    plots.save_figure(plots.benchmark_figure(rows), folder / "benchmark.png")
    return {"rows": len(rows)}


def _fit_loop_piece(command: Run) -> dict:
    from experiments import fit_loop

    fits = command.sizes["benchmark"].get("fits", 1000)
    rows = fit_loop.run(fit_loop.FitLoopConfig(num_fits=fits, seed=command.seed))
    fit_loop.write(rows, command.out / "benchmark")
    return {row["kernel"]: row["later_fit_median_s"] for row in rows}


TABLE_OUTPUTS = tuple(
    f"benchmark/{name}"
    for name in ("benchmark.csv", "benchmark.md", "benchmark.png", "agreement.csv", "agreement.md")
)


def pieces(sizes: dict) -> list[Piece]:
    """One piece per size, then the table of all; with ``task`` ``fit-loop``, the loop."""
    bm = sizes["benchmark"]
    if bm.get("task") == "fit-loop":
        settings = {"fits": bm.get("fits", 1000)}
        outputs = ("benchmark/fit_loop.csv", "benchmark/fit_loop.md")
        return [Piece("benchmark/fit-loop", outputs, _fit_loop_piece, settings)]
    options = _run_options(bm)
    out = [
        Piece(
            f"benchmark/size-{size}",
            (f"benchmark/sizes/{size}.csv", f"benchmark/sizes/{size}-agreement.csv"),
            _size_piece(size),
            options,
        )
        for size in bm["sizes"]
    ]
    table = Piece(
        "benchmark/table",
        TABLE_OUTPUTS,
        _table_piece,
        {**options, "sizes": list(bm["sizes"])},
        after=tuple(piece.name for piece in out),
    )
    return out + [table]


SHOWS = (
    "**Shows:** for NUTS, random-walk MH and PolicyWalk on N x N goal gridworlds, the "
    "wall time of a fit (compilation included; `compile_s` is the part of it spent "
    "tracing and compiling) and the seconds per effective sample (minimum bulk ESS "
    "over the reward components), with the planning speed."
)

AGREEMENT_INTRODUCTION = (
    "Each kernel's posterior mean (largest difference over the rewards, in units of "
    "the combined Monte Carlo standard error) and sd against the converged kernel "
    "with the largest ESS that samples the same posterior:"
)


def section(out: Path, manifest: dict) -> list[str]:
    """The benchmark's section of ``report.md``."""
    from experiments.section import done, not_run, run_line

    lines = ["## Sampler speed on gridworlds (beyond the paper)", ""]
    if not done(manifest, out, "benchmark/table"):
        return lines + [not_run("benchmark"), ""]
    lines += [
        "![wall time and seconds per effective sample](benchmark/benchmark.png)",
        "",
        SHOWS,
        "",
        "**Paper:** no timings (the paper uses MCMC without reporting its cost).",
        "",
        (out / "benchmark/benchmark.md").read_text().strip(),
        "",
    ]
    agreeing = (out / "benchmark/agreement.md").read_text().strip()
    if agreeing:
        lines += [AGREEMENT_INTRODUCTION, "", agreeing, ""]
    return lines + [
        "Data: [benchmark.csv](benchmark/benchmark.csv), [agreement.csv](benchmark/agreement.csv). "
        + run_line(manifest, "benchmark/table"),
        "",
    ]


EXPERIMENT = Experiment(
    name="benchmark",
    summary="sampler speed",
    config=None,  # run takes its settings as keywords (OPTIONS)
    full={
        "sizes": [3, 6, 12, 32],
        "methods": ["nuts", "mh", "policywalk"],
        "warmup": 500,
        "samples": 1000,
    },
    quick={
        "sizes": [3, 6],
        "methods": ["nuts", "mh", "policywalk"],
        "warmup": 200,
        "samples": 300,
    },
    pieces=pieces,
    run=run,
    write=None,  # run writes its own tables
    section=section,
    add_arguments=add_arguments,
    options=command_sizes,
    check=check_command,
)
"""The benchmark's entry in :mod:`experiments.registry`."""
