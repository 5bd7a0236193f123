"""Simulation-based calibration of the hierarchical trial-by-trial model.

The check of :mod:`inference.workflows.calibration` (Talts, Betancourt, Simpson,
Vehtari & Gelman, 2018), for :func:`models.participants.participants_model` fitted by
:func:`inference.workflows.participants.fit_participants`:

1. a fixed design (:class:`BanditDesign`): ``P`` participants, each with ``B`` blocks of
   ``T`` trials, one state per block, two options with fixed win probabilities, some
   blocks with a demonstrator watched on alternate trials (its choices drawn from a
   fixed policy) and some without (:func:`bandit_design`);
2. ``N`` draws of every site from the model's own prior (``numpyro.infer.Predictive``
   on the model, so the prior is the model's exactly: :func:`draw_prior`), turned
   into each participant's parameters in each block (:func:`block_parameters`);
3. each draw's choices and outcomes simulated forward by
   :func:`models.simulation.simulate_block`, vmapped over draws, participants and
   blocks in one compiled program (:func:`simulate`), and read as
   :class:`models.trials.Trials` (:func:`simulated_trials`);
4. each simulated data set fitted by ``fit_participants`` -- the same structure
   every time, so one compiled program serves every fit after the first;
5. from each fit, draws thinned by its effective sample size (:func:`ess_thinned`:
   about as many kept draws as the smallest ESS, so that the kept draws are nearly
   independent) and the rank of each population-level truth among them
   (:func:`inference.workflows.calibration.sbc_ranks`).

Calibrated ranks are uniform. With a number ``L_j`` of kept draws that differs
between fits, the ranks are put on one scale as randomised PIT values ``(rank_j +
U) / (L_j + 1)``, ``U ~ Uniform(0, 1)``, exactly uniform on ``(0, 1)`` when the
ranks are, and tested per site with
:func:`inference.workflows.calibration.uniformity_p_values` (ArviZ's ``pot_c`` and a
chi-square test in equal bins). With ``K`` sites and two tests each, the smallest
of the ``2K`` p-values falls below ``0.01`` with probability up to ``2K * 0.01`` even
when every site is calibrated: :attr:`ParticipantsCalibration.bonferroni_min_p` is
the smallest p times ``2K`` (Bonferroni, capped at 1), the test of all sites and both
tests together at its stated level.
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import Predictive

from inference.runtime.programs import count_trace, trace_counts
from inference.workflows.calibration import sbc_ranks, uniformity_p_values
from models.checks import check_count, check_seed
from models.learners import LEARNERS, LearnerParams
from models.participants import (
    demonstrated_conditions,
    model_inputs,
    participant_values,
    participants_model,
    population_sites,
)
from models.simulation import simulate_block
from models.trials import Trials

__all__ = [
    "BanditDesign",
    "ParticipantsCalibration",
    "bandit_design",
    "design_trials",
    "model_options",
    "draw_prior",
    "block_parameters",
    "simulate",
    "simulated_trials",
    "population_truths",
    "population_draws",
    "ess_thinned",
    "randomised_pit",
    "calibrate_participants",
]


class BanditDesign(NamedTuple):
    """What every simulated data set shares: who chooses when, and what pays.

    Attributes:
        states: ``[B, T]`` int state of each trial (the same for every participant).
        own: ``[B, T]`` bool, the participant chooses.
        watched: ``[B, T]`` bool, the participant watches the demonstrator choose.
        block_conditions: ``[B]`` int index into ``conditions``.
        conditions: the condition names.
        demonstrator_policy: ``[S, A]`` the probability that the demonstrator chooses
            each action in each state (fixed: it does not learn).
        win_probabilities: ``[S, A]`` the probability that an action's outcome is 1.
        num_participants: ``P``.
    """

    states: np.ndarray
    own: np.ndarray
    watched: np.ndarray
    block_conditions: np.ndarray
    conditions: tuple[str, ...]
    demonstrator_policy: np.ndarray
    win_probabilities: np.ndarray
    num_participants: int

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(participants, blocks, trials)``."""
        return (self.num_participants, *self.states.shape)


def bandit_design(
    *,
    num_participants: int = 8,
    num_blocks: int = 4,
    num_trials: int = 20,
    demonstrated_blocks: tuple[int, ...] = (1, 3),
    win_probabilities: tuple[float, float] = (0.25, 0.75),
    demonstrator_better: float = 0.8,
) -> BanditDesign:
    """A design of one state per block and two options (action 1 the better one).

    In a demonstrated block the participant watches the demonstrator on every other
    trial (the first, third, ...) and chooses on the others; in a private block it
    chooses on every trial. Conditions: ``"private"`` and ``"demonstrator"``.

    Args:
        num_participants, num_blocks, num_trials: ``P``, ``B``, ``T``.
        demonstrated_blocks: the blocks with a demonstrator.
        win_probabilities: each option's probability of an outcome of 1 (in every
            state).
        demonstrator_better: the demonstrator's probability of choosing option 1.
    """
    for name, value in (
        ("num_participants", num_participants),
        ("num_blocks", num_blocks),
        ("num_trials", num_trials),
    ):
        check_count(name, value)
    demonstrated = np.isin(np.arange(num_blocks), demonstrated_blocks)
    if not demonstrated.any() or demonstrated.all():
        raise ValueError(
            f"demonstrated_blocks must name some but not all of the {num_blocks} blocks, "
            f"got {demonstrated_blocks}"
        )
    if not 0.0 < demonstrator_better < 1.0:
        raise ValueError(f"demonstrator_better must be in (0, 1), got {demonstrator_better}")
    watched_trial = np.arange(num_trials) % 2 == 0
    watched = demonstrated[:, None] & watched_trial[None, :]
    return BanditDesign(
        states=np.repeat(np.arange(num_blocks, dtype=np.int32)[:, None], num_trials, axis=1),
        own=~watched,
        watched=watched,
        block_conditions=demonstrated.astype(np.int32),
        conditions=("private", "demonstrator"),
        demonstrator_policy=np.tile(
            [1.0 - demonstrator_better, demonstrator_better], (num_blocks, 1)
        ),
        win_probabilities=np.tile(np.asarray(win_probabilities, float), (num_blocks, 1)),
        num_participants=int(num_participants),
    )


def design_trials(design: BanditDesign, actions=None, outcomes=None) -> Trials:
    """:class:`~models.trials.Trials` of one data set on ``design``.

    Args:
        design: the :class:`BanditDesign`.
        actions: ``[P, B, T]`` every trial's action (default zeros: a template whose
            structure, not its choices, is what is used).
        outcomes: ``[P, B, T]`` the outcome of each own trial (default zeros); every
            own trial's outcome is seen.
    """
    shape = design.shape
    actions = np.zeros(shape, np.int32) if actions is None else np.asarray(actions, np.int32)
    outcomes = np.zeros(shape) if outcomes is None else np.asarray(outcomes, float)
    own = np.broadcast_to(design.own, shape)
    num_participants, num_blocks, num_trials = shape
    return Trials(
        states=np.broadcast_to(design.states, shape).copy(),
        actions=actions,
        own=own.copy(),
        watched=np.broadcast_to(design.watched, shape).copy(),
        outcomes=np.where(own, outcomes, 0.0),
        seen=own.copy(),
        block_conditions=np.broadcast_to(design.block_conditions, shape[:2]).copy(),
        block_valid=np.ones(shape[:2], bool),
        participants=tuple(f"sim{p}" for p in range(num_participants)),
        block_labels=tuple(
            tuple((str(b),) for b in range(num_blocks)) for _ in range(num_participants)
        ),
        conditions=design.conditions,
        rows=np.arange(np.prod(shape)).reshape(shape),
        num_states=int(design.win_probabilities.shape[0]),
        num_actions=int(design.win_probabilities.shape[1]),
    )


def model_options(trials: Trials, learner: str, eta: float | None = 1.0) -> tuple[dict, dict]:
    """``(data, options)``: the model's data and keywords, as ``fit_participants`` builds them."""
    return model_inputs(trials, learner, eta=eta)


def draw_prior(trials: Trials, learner: str, key, num_simulations: int, eta: float | None = 1.0):
    """``{site: [N, ...]}``: ``N`` draws of every site of the model from its prior.

    ``numpyro.infer.Predictive`` on :func:`~models.participants.participants_model`
    itself, without posterior samples: the prior is the model's, site by site
    (population locations and scales, participants' offsets, and the deterministic
    sites). The data's choices do not enter the prior; ``trials`` gives the shapes
    and the design (which conditions are demonstrated).
    """
    data, options = model_options(trials, learner, eta)
    model = functools.partial(participants_model, **options)
    draws = Predictive(model, num_samples=num_simulations)(key, data)
    return {name: np.asarray(value) for name, value in draws.items()}


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def block_parameters(
    draws: dict, trials: Trials, learner: str, eta: float | None = 1.0
) -> LearnerParams:
    """Every participant's :class:`~models.learners.LearnerParams` in every block.

    The model's transforms of its sites (the module docstring of
    :mod:`models.participants`, read by :func:`~models.participants.participant_values`):
    ``alpha = sigmoid(theta_alpha)``, ``beta = exp(theta_beta)``, the imitation parameter
    ``sigmoid(mu[c] + sd z)`` in a demonstrated condition ``c`` and 0 elsewhere, and
    ``eta`` (fixed, or ``exp(mu_eta + sd_eta z_eta)``).

    Args:
        draws: ``{site: [N, ...]}`` from :func:`draw_prior`.

    Returns:
        ``LearnerParams`` whose leaves are ``[N, P, B]`` (``weights`` ``[N, P, B, 2]``).
    """

    alpha = _sigmoid(participant_values(draws, "alpha"))  # [N, P]
    beta = np.exp(participant_values(draws, "beta"))
    num, num_participants = alpha.shape
    imitation = np.zeros((num, num_participants, len(trials.conditions)))  # [N, P, C]
    demonstrated = demonstrated_conditions(trials)
    if learner != "private" and demonstrated:
        name = "lambda_G" if learner == "goal_inference" else "alpha_i"
        imitation[:, :, list(demonstrated)] = _sigmoid(participant_values(draws, name))
    if learner == "goal_inference" and eta is None:
        eta_p = np.exp(participant_values(draws, "eta"))
    else:
        eta_p = np.full((num, num_participants), 1.0 if eta is None else float(eta))
    conditions = np.broadcast_to(np.asarray(trials.block_conditions), (num,) + trials.shape[:2])
    rate = np.take_along_axis(imitation, conditions, axis=2)  # [N, P, B]
    blocks = trials.shape[1]
    return LearnerParams(
        alpha=np.repeat(alpha[:, :, None], blocks, axis=2),
        beta=np.repeat(beta[:, :, None], blocks, axis=2),
        alpha_i=rate,
        weights=np.stack([1.0 - rate, rate], axis=-1),
        eta=np.repeat(eta_p[:, :, None], blocks, axis=2),
    )


@functools.partial(jax.jit, static_argnames=("learner",))
def _simulate(learner: str, params: LearnerParams, key, design_arrays):
    count_trace("participants-simulate")
    states, own, watched, policy, win = design_arrays
    num, num_participants, num_blocks = params.alpha.shape
    key_demo, key_learn = jax.random.split(key)
    # the demonstrator's choices: a draw from its fixed policy at every trial
    logits = jnp.log(policy)[states]  # [B, T, A]
    demo = jax.random.categorical(key_demo, logits, shape=(num, num_participants) + states.shape)
    keys = jax.random.split(key_learn, (num, num_participants, num_blocks))

    def one_block(p, k, s, o, w, d):
        return simulate_block(learner, p, k, s, o, w, d, win)

    over_blocks = jax.vmap(one_block, in_axes=(0, 0, 0, 0, 0, 0))
    over_participants = jax.vmap(over_blocks, in_axes=(0, 0, None, None, None, 0))
    over_draws = jax.vmap(over_participants, in_axes=(0, 0, None, None, None, 0))
    return over_draws(params, keys, states, own, watched, demo)


def simulate(learner: str, params: LearnerParams, design: BanditDesign, key):
    """Every draw's participants run through the design: one compiled program.

    Args:
        learner: one of :data:`~models.learners.LEARNERS`.
        params: ``[N, P, B]`` leaves (:func:`block_parameters`).
        design: the :class:`BanditDesign`.
        key: PRNG key (the demonstrator's choices, the learners' choices, outcomes).

    Returns:
        :class:`~models.simulation.SimulatedBlock` with ``[N, P, B, T]`` fields.
    """
    arrays = (
        jnp.asarray(design.states),
        jnp.asarray(design.own),
        jnp.asarray(design.watched),
        jnp.asarray(design.demonstrator_policy),
        jnp.asarray(design.win_probabilities),
    )
    params = jax.tree.map(jnp.asarray, params)
    return jax.tree.map(np.asarray, _simulate(learner, params, key, arrays))


def simulated_trials(design: BanditDesign, simulated, j: int) -> Trials:
    """The :class:`~models.trials.Trials` of simulation ``j`` of :func:`simulate`'s output."""
    return design_trials(design, simulated.actions[j], simulated.outcomes[j])


# -- truths, draws, ranks ----------------------------------------------------------------------


def _component_names(sites: tuple[str, ...], draws: dict, conditions, demonstrated) -> list:
    names = []
    for site in sites:
        value = np.asarray(draws[site])
        if value.ndim == 1:
            names.append(site)
        else:
            names += [f"{site}[{conditions[c]}]" for c in demonstrated]
    return names


def population_truths(draws: dict, sites: tuple[str, ...]) -> np.ndarray:
    """``[N, K]`` the population sites' prior draws, vector sites flattened in order."""
    return np.concatenate([np.asarray(draws[s]).reshape(len(draws[s]), -1) for s in sites], axis=1)


def population_draws(posterior, sites: tuple[str, ...]) -> np.ndarray:
    """``[chains, draws, K]`` the posterior's population sites, as :func:`population_truths`."""
    parts = []
    for site in sites:
        value = np.asarray(posterior[site])
        parts.append(value.reshape(value.shape[:2] + (-1,)))
    return np.concatenate(parts, axis=-1)


def ess_thinned(draws) -> tuple[np.ndarray, float]:
    """``([L, K] kept draws, ESS)``: about as many draws as the smallest ESS, equally spaced.

    Args:
        draws: ``[chains, draws, K]`` one fit's draws of ``K`` quantities.

    Returns:
        the ``L = max(1, floor(ESS))`` draws equally spaced over the pooled chains, where
        ``ESS`` is the smallest bulk or tail ESS over the ``K`` quantities: draws
        ``n / ESS`` apart are nearly independent, which uniform ranks need (correlated
        draws bend the ranks as an over-dispersed posterior would).
    """
    from arviz_stats.base import array_stats

    draws = np.asarray(draws, float)
    chains, num_draws, _ = draws.shape
    moved = np.moveaxis(draws, -1, 0)  # [K, chains, draws]
    bulk = array_stats.ess(moved, chain_axis=-2, draw_axis=-1, method="bulk")
    # the tail ESS of the 5% and 95% quantiles, as ArviZ's summary reports it
    tail = array_stats.ess(moved, chain_axis=-2, draw_axis=-1, method="tail", prob=0.05)
    ess = float(min(np.min(bulk), np.min(tail)))
    total = chains * num_draws
    kept = int(np.clip(np.floor(ess), 1, total)) if np.isfinite(ess) else 1
    pooled = draws.reshape(total, -1)
    return pooled[(np.arange(kept) * total) // kept], ess


def randomised_pit(ranks, num_kept, key) -> np.ndarray:
    """``[N, K]`` ``(rank + U) / (L_j + 1)``, ``U ~ Uniform(0, 1)``: uniform on ``(0, 1)``
    when each rank is uniform on ``0..L_j``.

    Args:
        ranks: ``[N, K]`` ranks in ``0..L_j``.
        num_kept: ``[N]`` ``L_j``, the draws simulation ``j`` was ranked among.
        key: PRNG key.
    """
    ranks = np.asarray(ranks, float)
    noise = np.asarray(jax.random.uniform(key, ranks.shape))
    return (ranks + noise) / (np.asarray(num_kept, float)[:, None] + 1.0)


# -- the whole -------------------------------------------------------------------------------------


class ParticipantsCalibration(NamedTuple):
    """The result of :func:`calibrate_participants`."""

    learner: str
    components: tuple[str, ...]
    """``K`` names: the population sites, a vector site per demonstrated condition."""
    truths: np.ndarray
    """``[N, K]`` the prior draws."""
    ranks: np.ndarray
    """``[N, K]`` rank of each truth among its fit's kept draws, in ``0..L_j``."""
    num_kept: np.ndarray
    """``[N]`` ``L_j``, each fit's kept draws (its smallest ESS)."""
    pit: np.ndarray
    """``[N, K]`` randomised PIT values (:func:`randomised_pit`)."""
    p_values: np.ndarray
    """``[K]`` ArviZ ``pot_c`` uniformity test of the PIT values."""
    chi_square_p_values: np.ndarray
    """``[K]`` chi-square test of the PIT values in equal bins."""
    max_rhat: np.ndarray
    """``[N]`` each fit's largest rank-normalised R-hat over the components."""
    divergences: np.ndarray
    """``[N]`` each fit's divergent transitions after warm-up."""
    traces: int
    """Times the fit's program was traced during the run (1 on a fresh process, 0 when
    an earlier run of the same structure compiled it): every fit but the first reuses it."""
    seconds: np.ndarray
    """``[N]`` each fit's wall time (the first one's includes compiling)."""

    @property
    def num_simulations(self) -> int:
        return int(self.ranks.shape[0])

    @property
    def min_p(self) -> float:
        """The smallest p-value over the components and both tests."""
        return float(min(np.min(self.p_values), np.min(self.chi_square_p_values)))

    @property
    def bonferroni_min_p(self) -> float:
        """``min(1, 2 K min_p)``: the smallest p corrected for its ``K`` sites and two tests."""
        return float(min(1.0, 2 * len(self.components) * self.min_p))

    def datatree(self):
        """The PIT values as the ``prior_sbc`` group of a ``DataTree`` (``sample`` dim),
        for ``arviz_plots.plot_ecdf_pit``."""
        import xarray as xr

        dataset = xr.Dataset({n: ("sample", self.pit[:, k]) for k, n in enumerate(self.components)})
        return xr.DataTree.from_dict({"prior_sbc": dataset})


def calibrate_participants(
    learner: str = "goal_inference",
    design: BanditDesign | None = None,
    *,
    eta: float | None = 1.0,
    num_simulations: int = 200,
    num_warmup: int = 500,
    num_samples: int = 500,
    num_chains: int = 2,
    seed: int = 0,
    progress=None,
) -> ParticipantsCalibration:
    """SBC of ``fit_participants`` for ``learner`` on ``design`` (the module docstring).

    Args:
        learner: one of :data:`~models.learners.LEARNERS`.
        design: the :class:`BanditDesign` (default :func:`bandit_design`'s).
        eta: the demonstrator's rationality goal inference assumes (fixed, as in the
            fit), or ``None`` for the latent one.
        num_simulations: ``N``, prior draws, simulated data sets and fits.
        num_warmup, num_samples, num_chains: each fit's NUTS sizes.
        seed: master seed; the same seed gives the same ranks.
        progress: an optional ``progress(j, N)`` called after each fit.
    """
    from inference.workflows.participants import fit_participants

    if learner not in LEARNERS:
        raise ValueError(f"learner must be one of {LEARNERS}, got {learner!r}")
    num_simulations = check_count("num_simulations", num_simulations)
    seed = check_seed(seed)
    design = bandit_design() if design is None else design
    template = design_trials(design)
    key_prior, key_simulate, key_fits, key_pit = jax.random.split(jax.random.key(seed), 4)
    draws = draw_prior(template, learner, key_prior, num_simulations, eta)
    params = block_parameters(draws, template, learner, eta)
    simulated = simulate(learner, params, design, key_simulate)
    sites = population_sites(learner, eta)
    demonstrated = demonstrated_conditions(template)
    components = _component_names(sites, draws, template.conditions, demonstrated)
    truths = population_truths(draws, sites)
    fit_seeds = np.asarray(jax.random.randint(key_fits, (num_simulations,), 0, 2**31 - 1))

    ranks = np.zeros(truths.shape, np.int64)
    num_kept = np.zeros(num_simulations, np.int64)
    max_rhat = np.zeros(num_simulations)
    divergences = np.zeros(num_simulations, np.int64)
    seconds = np.zeros(num_simulations)
    before = trace_counts().get("participants", 0)
    for j in range(num_simulations):
        start = time.perf_counter()
        fit = fit_participants(
            simulated_trials(design, simulated, j),
            learner,
            eta=eta,
            num_warmup=num_warmup,
            num_samples=num_samples,
            num_chains=num_chains,
            seed=int(fit_seeds[j]),
        )
        posterior = population_draws(fit.idata.posterior, sites)  # [chains, draws, K]
        kept, _ = ess_thinned(posterior)
        ranks[j] = sbc_ranks(truths[j : j + 1], kept[None])[0]
        num_kept[j] = kept.shape[0]
        max_rhat[j] = _max_rhat(posterior)
        divergences[j] = int(np.asarray(fit.idata.sample_stats["diverging"]).sum())
        seconds[j] = time.perf_counter() - start
        if progress is not None:
            progress(j + 1, num_simulations)
    traces = trace_counts().get("participants", 0) - before
    pit = randomised_pit(ranks, num_kept, key_pit)
    p_values, chi_square = uniformity_p_values(pit)
    return ParticipantsCalibration(
        learner=learner,
        components=tuple(components),
        truths=truths,
        ranks=ranks,
        num_kept=num_kept,
        pit=pit,
        p_values=p_values,
        chi_square_p_values=chi_square,
        max_rhat=max_rhat,
        divergences=divergences,
        traces=traces,
        seconds=seconds,
    )


def _max_rhat(draws) -> float:
    """The largest rank-normalised R-hat of ``[chains, draws, K]`` (NaN with one chain)."""
    from arviz_stats.base import array_stats

    if draws.shape[0] < 2:
        return float("nan")
    moved = np.moveaxis(np.asarray(draws, float), -1, 0)
    return float(np.max(array_stats.rhat(moved, chain_axis=-2, draw_axis=-1)))
