"""Simulation-based calibration (Talts, Betancourt, Simpson, Vehtari & Gelman, 2018).

A sampler targets the posterior it was given when, for truths drawn from the prior
and data simulated from them, the rank of each truth among the posterior draws is
uniform. :func:`calibrate` does this for a :class:`~models.birl.BIRLProblem`:

1. draw ``N`` truths ``theta_j`` (and ``eta_j`` when ``eta`` is latent) from the prior,
   with the seed (:func:`draw_truths`);
2. simulate one demonstration per truth at a *fixed* list of states -- the same
   ``states`` every time, the design being part of the problem -- with actions from
   the Boltzmann policy ``softmax(eta_j Q_{r_j}(x, .))`` (:func:`simulate_demonstrations`);
3. fit each one with the kernel and parameterisation, all ``N`` in batches of one
   ``vmap`` program (:func:`fit_demonstrations`);
4. keep ``L`` draws equally spaced over the chains' ``num_chains * num_samples``
   draws (a fixed thinning factor) and count, per component and per test quantity
   (any scalar function of the reward, e.g. one of its greedy policy), how many are
   below the truth (:func:`sbc_ranks`): a rank in ``0..L``.

The ranks are uniform on ``0..L`` when the sampler is exact and the kept draws are
independent; correlated draws bend the rank ECDF as an over-dispersed posterior
would, so :attr:`Calibration.min_ess` (each fit's smallest bulk ESS) says whether
``L`` draws were about independent (ESS at least ``L``). Uniformity is tested per
component with ArviZ's ``pot_c`` test on randomised PIT values ``(rank + U) / (L +
1)``, ``U ~ Uniform(0, 1)`` -- exactly uniform on ``(0, 1)`` when the ranks are
uniform, so a continuous test applies -- and with a chi-square test of those values
in equal bins. Plot them with ``arviz_plots.plot_ecdf_pit(result.datatree())``.

PolicyWalk samples the posterior on a lattice, so its truths come from its lattice
prior (:func:`lattice_prior`); a draw equal to the truth (within a quarter step) is a
tie, broken uniformly at random.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from inference.fit import check_combination, plan_chains
from inference.kernels import NUTS, Kernel, MCMCKernelSpec
from inference.kernels.policywalk import LatticeUniform, lattice_prior
from inference.parameterisation import Parameterisation, Rewards
from inference.runtime.distributed import run_batched
from inference.runtime.programs import count_trace
from inference.runtime.sampling import Plan, batch_program
from inference.tuning.metric import Diagonal
from models.birl import BIRLProblem
from models.checks import check_count, check_seed
from models.demonstration import Demonstration
from models.priors import prior_for_shape

__all__ = [
    "Calibration",
    "LatticeUniform",
    "calibrate",
    "draw_truths",
    "fit_demonstrations",
    "lattice_prior",
    "sbc_ranks",
    "simulate_demonstrations",
    "uniformity_p_values",
]


class Calibration(NamedTuple):
    """The result of :func:`calibrate`."""

    ranks: np.ndarray
    """``[N, K]`` rank of each truth component among the ``L`` kept draws, in ``0..L``."""
    num_ranks: int
    """``L``, the number of kept draws per simulation."""
    components: tuple[str, ...]
    """``K`` names: ``reward[i]`` (or ``theta[i]``), ``eta`` when latent, the test quantities."""
    p_values: np.ndarray
    """``[K]`` ArviZ ``pot_c`` uniformity test of the randomised PIT values."""
    chi_square_p_values: np.ndarray
    """``[K]`` chi-square test of the randomised PIT values in equal bins."""
    pit: np.ndarray
    """``[N, K]`` randomised PIT values ``(rank + U) / (L + 1)``."""
    truths: np.ndarray
    """``[N, K]`` the truths drawn from the prior (and their test quantities)."""
    min_ess: np.ndarray
    """``[N]`` each fit's smallest bulk ESS over the components (all its draws)."""
    thinning: float
    """Draws per kept draw, ``num_chains * num_samples / L``."""

    @property
    def num_simulations(self) -> int:
        return int(self.ranks.shape[0])

    def datatree(self):
        """The PIT values as the ``prior_sbc`` group of a ``DataTree`` (``sample`` dimension).

        ``arviz_plots.plot_ecdf_pit(result.datatree(), sample_dims=["sample"])`` draws the
        rank ECDFs.
        """
        import xarray as xr

        dataset = xr.Dataset(
            {name: ("sample", self.pit[:, k]) for k, name in enumerate(self.components)}
        )
        return xr.DataTree.from_dict({"prior_sbc": dataset})


# -- the truths ------------------------------------------------------------------------------------


def _check_sampleable(prior, what: str, shape: tuple[int, ...]):
    """``prior`` fitted to ``shape`` and checked to give finite draws, before tracing."""
    if not isinstance(prior, dist.Distribution):
        raise ValueError(f"{what} must be a numpyro Distribution, got {type(prior).__name__}")
    prior = prior if isinstance(prior, LatticeUniform) else prior_for_shape(prior, shape)
    try:
        draws = np.asarray(prior.sample(jax.random.key(0), (2,)))
    except NotImplementedError as error:
        raise ValueError(
            f"{what} {type(prior).__name__} cannot be sampled (an improper prior?): "
            "SBC draws its truths from it"
        ) from error
    if draws.shape != (2,) + tuple(shape):
        raise ValueError(f"{what} gives draws of shape {draws.shape[1:]}, expected {shape}")
    if not np.all(np.isfinite(draws)):
        raise ValueError(f"{what} gives non-finite draws")
    return prior


def draw_truths(problem: BIRLProblem, key, num_simulations: int, prior=None) -> dict:
    """``{site: [N, ...]}`` truths from the prior (``prior``, default the problem's).

    Also ``eta [N]`` from the problem's ``eta_prior`` when ``eta`` is latent.
    """
    prior = problem.prior if prior is None else prior
    key_theta, key_eta = jax.random.split(key)
    truths = {problem.param_site: prior.sample(key_theta, (num_simulations,))}
    if problem.latent_eta:
        truths["eta"] = problem.eta_prior.sample(key_eta, (num_simulations,))
    return truths


def _simulate(problem: BIRLProblem, truths: dict, states, key):
    count_trace("simulate")
    theta = truths[problem.param_site]
    eta = truths["eta"] if problem.latent_eta else jnp.broadcast_to(problem.eta, theta.shape[:1])
    q_values = jax.vmap(lambda t: problem.solve(t).q_values)(theta)
    logits = eta[:, None, None] * q_values[:, states]  # [N, n, A]
    return jax.random.categorical(key, logits).astype(jnp.int32)


_simulate_compiled = jax.jit(_simulate)


def simulate_demonstrations(problem: BIRLProblem, truths: dict, states, key) -> Demonstration:
    """``[N, n]`` demonstrations: at each of the ``n`` states, one Boltzmann action per truth.

    Action ``a ~ softmax(eta_j Q_{r_j}(x, .))``, the likelihood of
    :func:`~models.birl.birl_model`, with ``Q`` by the problem's own planning.

    Args:
        problem: the problem (world, reward model, planning, ``eta``).
        truths: ``{site: [N, ...]}`` from :func:`draw_truths`.
        states: ``[n]`` state indices (one demonstration's design).
        key: PRNG key.
    """
    states = jnp.asarray(states, jnp.int32)
    actions = _simulate_compiled(problem, truths, states, key)
    template = Demonstration(problem.mdp, np.asarray(states), np.zeros(states.shape, int))
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, actions.shape[:1] + x.shape), template)
    return batch.with_actions(actions)


# -- the fits --------------------------------------------------------------------------------------


def _fit_block(plan: Plan, problem, init_theta, demonstrations, keys) -> dict:
    """``{site: [b, chains, draws, ...]}``: one device's block of fits (for ``run_batched``)."""
    return batch_program(plan, problem, demonstrations, keys, init_theta).samples


def fit_demonstrations(plan: Plan, problem, demonstrations, keys, *, batch_size: int, init_theta):
    """``{site: [B, chains, draws, ...]}``: the fits of a batch of ``B`` demonstrations.

    Runs the vmapped program on consecutive chunks of ``batch_size`` (the last one
    padded with copies of the last demonstration, whose fits are dropped), each
    chunk split over every device of every process joined by
    :func:`inference.runtime.distributed.initialize`
    (:func:`inference.runtime.distributed.run_batched`;
    on one process, its local devices, e.g. the CPU cores of
    :func:`inference.use_cpu_cores`), so every chunk runs one compiled program and
    every process gets all the fits. The fits are independent given their keys: in
    float64 any split of the batch -- over chunks, devices or processes -- gives the
    same draws; in float32 the batched arithmetic rounds differently with the block's
    size and the chains amplify it, so only the same split gives the same draws.
    """
    if init_theta is None:
        init_theta = jnp.zeros(problem.reward_model.param_shape)
    total = keys.shape[0]
    padded = -(-total // batch_size) * batch_size

    def pad(x):
        return jnp.concatenate([x, jnp.repeat(x[-1:], padded - total, axis=0)])

    demonstrations, keys = jax.tree.map(pad, (demonstrations, keys))
    chunks = []
    for start in range(0, padded, batch_size):
        part = jax.tree.map(lambda x: x[start : start + batch_size], (demonstrations, keys))
        chunks.append(run_batched(_fit_block, part, (problem, init_theta), (plan,)))
    return {site: np.concatenate([c[site] for c in chunks])[:total] for site in chunks[0]}


# -- ranks and tests -------------------------------------------------------------------------------


def sbc_ranks(truths, draws, key=None, atol: float = 0.0) -> np.ndarray:
    """``[N, K]`` ranks: how many of the ``L`` draws lie below each truth, ties split at random.

    Args:
        truths: ``[N, K]``.
        draws: ``[N, L, K]`` posterior draws of each simulation.
        key: PRNG key for the ties (needed only when there are ties).
        atol: a draw within ``atol`` of the truth is a tie (``0``: exactly equal); a
            number or ``[K]``, one per component.

    Returns:
        integer ranks in ``0..L``: ``#{draws < truth - atol} + U{0..#ties}``.
    """
    truths, draws, atol = np.asarray(truths), np.asarray(draws), np.asarray(atol)
    below = np.sum(draws < truths[:, None] - atol, axis=1)
    ties = np.sum(np.abs(draws - truths[:, None]) <= atol, axis=1)
    if not np.any(ties):
        return below
    if key is None:
        raise ValueError("draws tie with the truth: give a key to break the ties")
    share = np.asarray(jax.random.uniform(key, ties.shape))
    return below + np.floor(share * (ties + 1)).astype(below.dtype)


def uniformity_p_values(pit, num_bins: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``([K], [K])`` p-values of ArviZ's ``pot_c`` test and of a chi-square test, per column.

    Args:
        pit: ``[N, K]`` values uniform on ``(0, 1)`` under calibration.
        num_bins: chi-square bins (default ``min(20, N // 5)``, at least 2: about five
            or more expected per bin).
    """
    from arviz_stats.base import array_stats
    from scipy import stats

    pit = np.asarray(pit, float)
    pot_c, _, _ = array_stats.uniformity_test(pit.T, axis=-1, method="pot_c")
    num_bins = num_bins or max(2, min(20, pit.shape[0] // 5))
    counts = np.stack(
        [np.histogram(column, bins=num_bins, range=(0.0, 1.0))[0] for column in pit.T]
    )
    chi_square = stats.chisquare(counts, axis=1).pvalue
    return np.asarray(pot_c, float), np.asarray(chi_square, float)


def _min_bulk_ess(draws) -> np.ndarray:
    """``[N]`` smallest bulk ESS over components, from ``[N, chains, draws, K]``."""
    from arviz_stats.base import array_stats

    ess = array_stats.ess(np.moveaxis(draws, -1, 1), chain_axis=-2, draw_axis=-1)
    return np.min(np.asarray(ess), axis=1)


# -- the whole -------------------------------------------------------------------------------------


def _evaluate(quantities: dict, names: tuple, theta) -> np.ndarray:
    """``[N, L, Q]`` each quantity at each of ``theta [N, L, ...]``."""

    def one(t):
        return jnp.stack([jnp.asarray(quantities[name](t), float) for name in names])

    return np.asarray(jax.jit(jax.vmap(jax.vmap(one)))(jnp.asarray(theta)))


def _component_names(problem: BIRLProblem) -> tuple[str, ...]:
    size = int(np.prod(problem.reward_model.param_shape))
    names = tuple(f"{problem.param_site}[{i}]" for i in range(size))
    return names + (("eta",) if problem.latent_eta else ())


def _check_states(problem: BIRLProblem, states) -> np.ndarray:
    states = np.asarray(states)
    if states.ndim != 1 or states.size == 0 or not np.issubdtype(states.dtype, np.integer):
        raise ValueError(f"states must be a non-empty list of state indices, got {states!r}")
    if states.min() < 0 or states.max() >= problem.mdp.num_states:
        raise ValueError(f"states must be in 0..{problem.mdp.num_states - 1}, got {states}")
    return states


def calibrate(
    problem: BIRLProblem,
    states,
    *,
    kernel: MCMCKernelSpec | None = None,
    parameterisation: Parameterisation | None = None,
    prior: dist.Distribution | None = None,
    num_simulations: int = 200,
    num_ranks: int = 99,
    num_warmup: int = 500,
    num_samples: int = 1000,
    num_chains: int = 1,
    batch_size: int = 100,
    quantities: dict | None = None,
    seed: int = 0,
) -> Calibration:
    """Simulation-based calibration of ``kernel`` on ``problem`` (see the module docstring).

    Args:
        problem: the :class:`~models.birl.BIRLProblem` whose posterior is sampled.
        states: ``[n]`` the states of every simulated demonstration (one action each).
        kernel: an MCMC kernel of :mod:`inference.kernels` (default ``NUTS()``).
        parameterisation: ``Rewards()`` (default) or ``Values()``, with its target.
        prior: where the truths come from (default the problem's prior; PolicyWalk's
            lattice prior, :func:`lattice_prior`, for PolicyWalk). A prior other than
            the one the sampler targets is how a miscalibration is shown on purpose.
        num_simulations: ``N``, truths and fits.
        num_ranks: ``L``, draws kept per fit (ranks in ``0..L``).
        num_warmup, num_samples, num_chains: each fit's MCMC sizes (``num_chains *
            num_samples >= L``); chains run one after the other in each fit.
        batch_size: fits run together in one ``vmap`` program.
        quantities: ``{name: f}``, test quantities ranked besides the components:
            ``f(theta)`` a scalar (JAX-traceable) of the reward parameters, e.g. a
            function of the greedy policy. Values within ``1e-6`` of each other tie.
        seed: PRNG seed; the same seed gives the same ranks.

    Returns:
        a :class:`Calibration`.
    """
    if not isinstance(problem, BIRLProblem):
        raise ValueError(f"problem must be a BIRLProblem, got {type(problem).__name__}")
    kernel = NUTS() if kernel is None else kernel
    if not isinstance(kernel, Kernel) or not kernel.runs_chains:
        raise ValueError(f"calibrate needs an MCMC kernel (NUTS, MH, PolicyWalk), got {kernel!r}")
    parameterisation = Rewards() if parameterisation is None else parameterisation
    check_combination(kernel, parameterisation, problem)
    num_simulations = check_count("num_simulations", num_simulations)
    num_ranks = check_count("num_ranks", num_ranks)
    num_warmup = check_count("num_warmup", num_warmup, 0)
    num_samples = check_count("num_samples", num_samples)
    num_chains = check_count("num_chains", num_chains)
    batch_size = check_count("batch_size", batch_size)
    seed = check_seed(seed)
    if num_chains * num_samples < num_ranks:
        raise ValueError(
            f"num_ranks = {num_ranks} draws cannot be kept from num_chains * num_samples = "
            f"{num_chains * num_samples}"
        )
    states = _check_states(problem, states)
    quantities = dict(quantities or {})
    for name, quantity in quantities.items():
        if not isinstance(name, str) or not callable(quantity):
            raise ValueError(f"quantities maps names to functions of theta, got {name!r}")
    shape = problem.reward_model.param_shape
    if prior is None:
        prior = kernel.truth_prior(problem)
    prior = _check_sampleable(problem.prior if prior is None else prior, "prior", shape)
    if problem.latent_eta:
        _check_sampleable(problem.eta_prior, "eta_prior", ())

    key_truth, key_demo, key_fit, key_ties, key_pit = jax.random.split(jax.random.key(seed), 5)
    truths = draw_truths(problem, key_truth, num_simulations, prior)
    inside = problem.prior.support.check(truths[problem.param_site])
    if not np.all(np.asarray(inside)):
        raise ValueError("the prior gives truths outside the support of the problem's prior")
    demonstrations = simulate_demonstrations(problem, truths, states, key_demo)

    plan, init_theta = plan_chains(
        problem,
        kernel,
        parameterisation,
        metric=Diagonal(),
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method="sequential",
    )
    keys = jax.random.split(key_fit, num_simulations)
    samples = fit_demonstrations(
        plan,
        problem,
        demonstrations,
        keys,
        batch_size=min(batch_size, num_simulations),
        init_theta=init_theta,
    )
    # [N, chains, draws, K]: the reward parameters, then eta
    draws = samples[problem.param_site].reshape(num_simulations, num_chains, num_samples, -1)
    truth = np.asarray(truths[problem.param_site]).reshape(num_simulations, -1)
    if problem.latent_eta:
        draws = np.concatenate([draws, samples["eta"][..., None]], axis=-1)
        truth = np.concatenate([truth, np.asarray(truths["eta"])[:, None]], axis=-1)
    pooled = draws.reshape(num_simulations, num_chains * num_samples, -1)
    keep = (np.arange(num_ranks) * pooled.shape[1]) // num_ranks
    kept = pooled[:, keep]
    atol = np.full(truth.shape[1], kernel.tie_tolerance)
    if quantities:
        theta = samples[problem.param_site].reshape((num_simulations, -1) + shape)[:, keep]
        names = tuple(quantities)
        kept = np.concatenate([kept, _evaluate(quantities, names, theta)], axis=-1)
        truth = np.concatenate(
            [truth, _evaluate(quantities, names, truths[problem.param_site][:, None])[:, 0]], -1
        )
        atol = np.concatenate([atol, np.full(len(names), 1e-6)])
    ranks = sbc_ranks(truth, kept, key_ties, atol)
    pit = (ranks + np.asarray(jax.random.uniform(key_pit, ranks.shape))) / (num_ranks + 1)
    p_values, chi_square = uniformity_p_values(pit)
    return Calibration(
        ranks=ranks,
        num_ranks=num_ranks,
        components=_component_names(problem) + tuple(quantities),
        p_values=p_values,
        chi_square_p_values=chi_square,
        pit=pit,
        truths=truth,
        min_ess=_min_bulk_ess(draws),
        thinning=num_chains * num_samples / num_ranks,
    )
