"""Fig. 2 of the paper: imitation (head) vs emulation (hand) in the light-box task.

Run as ``python -m experiments light-box [--out DIR] [--seed S] [--quick]``; in Python,
``write(run(LightBoxConfig(...), reward_samples), out_dir)``.

Panels
------
* ``effect`` (left): ``lambda_A = 0``, ``lambda_E`` from 0 to 1, ``lambda_G = 1 - lambda_E``.
* ``goal`` (right): ``lambda_E = 0``, ``lambda_G`` from 0 to 1, ``lambda_A = 1 - lambda_G``.

Both panels use 11 values of ``lambda`` (0, 0.1, ..., 1) and both teachers
(``restricted``: hands occupied; ``unrestricted``: hands free).

What one run is
---------------
The BIRL posterior over the reward is fitted once per teacher condition, in that
teacher's world model (NUTS, ``2 x 1000`` draws after warm-up; ``eta = 5``; uniform
prior on ``[-1, 1]^3``; demonstration ``(off, head)`` shown 3 times). One run, for
one ``lambda`` and one teacher, then

1. takes its own ``draws_per_run = 3`` posterior draws of the reward, uniformly at
   random with replacement from that condition's pooled draws;
2. plans each in the learner's world model and averages their normalised tables into
   the run's ``Q_G`` (the run's estimate of the posterior expected goal utility);
3. forms ``Q* = lambda_A Q_A + lambda_E Q_E + lambda_G Q_G`` (Eq. 1) with the learner's
   ``Q_A`` (costs) and ``Q_E`` (the effect "light on", planned in its own world);
4. chooses its own action in ``off`` greedily on ``Q*`` (random among ties).

Every (``lambda``, teacher, run) has its own draws and its own choice; all runs are
simulated at once with ``jax.vmap``-style batching (:func:`models.social.simulate_choices`).

Why a few draws per run rather than one: with a single draw a run adopts one
hypothesis about the teacher's goal wholesale (probability matching), and the
restricted teacher's posterior -- a mixture of "light on by head" and "light on by
any means" hypotheses -- would only lower the *level* of imitation, not move the point
at which the effect takes over. Averaging a few draws is a Monte Carlo estimate of the
posterior expected goal utility, the Bayes decision under reward uncertainty, from a
small sample as each run of the paper's learner had its own finite MCMC estimate; the
remaining run-to-run spread comes from which draws a run got. ``draws_per_run = 1``
and large values are both available in :class:`LightBoxConfig`.

Outputs, written atomically by :func:`write` (``DIR/light-box/`` of the command):
``light_box.csv`` (columns ``panel, lambda, teacher, runs, p_head_fraction,
p_hand_fraction, ci_low_fraction, ci_high_fraction``: the fractions of runs using the
head and the hand, and the 95% Wilson interval of the first) and ``light_box.png``;
:func:`write_posteriors` writes the BIRL posteriors (``posterior_<teacher>.nc``) and
their diagnostics (``posterior_diagnostics.csv``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from experiments.entry import Experiment
from experiments.files import atomic_write_netcdf, write_csv
from experiments.intervals import wilson_interval
from experiments.piece import Piece, Run
from experiments.settings import SamplerSettings, config_from_sizes
from models.checks import check_count, check_seed

__all__ = [
    "PANELS",
    "TEACHERS",
    "CSV_COLUMNS",
    "LightBoxConfig",
    "LightBoxResult",
    "derive_seeds",
    "fit_seed",
    "choice_seeds",
    "panel_weights",
    "fit_goal_posteriors",
    "reward_samples_of",
    "write_posteriors",
    "read_reward_samples",
    "learner_utilities",
    "run",
    "write",
    "switch_lambda",
    "EXPERIMENT",
]

PANELS = ("effect", "goal")
TEACHERS = ("restricted", "unrestricted")
CSV_COLUMNS = (
    "panel",
    "lambda",
    "teacher",
    "runs",
    "p_head_fraction",
    "p_hand_fraction",
    "ci_low_fraction",
    "ci_high_fraction",
)
DIAGNOSTICS_COLUMNS = (
    "teacher",
    "chains",
    "draws",
    "max_rhat",
    "min_ess_bulk",
    "min_ess_tail",
    "divergences",
)
CSV_DIGITS = 6
"""Significant digits of the floats in ``light_box.csv``."""


@dataclass(frozen=True)
class LightBoxConfig(SamplerSettings):
    """Every setting of the experiment (the defaults are the full-size figure).

    Attributes:
        num_lambdas: points of the ``lambda`` grid ``linspace(0, 1, num_lambdas)``.
        eta: BIRL confidence of the teacher's Boltzmann likelihood.
        repetitions: how many times the demonstration ``(off, head)`` is shown.
        prior_low, prior_high: the uniform reward prior's box.
        num_warmup, num_samples, num_chains: NUTS sizes per teacher condition.
        target_accept_prob: NUTS step-size target. The hard-max Bellman backup makes
            the restricted teacher's log density kinked where ``r(on_by_head) = r(off)``
            (head-then-stay vs. stay); 0.8 gives dozens of divergences there, 0.95 none.
        draws_per_run: posterior draws each run averages into its ``Q_G``.
        rule, choice_temperature: the learner's decision rule on ``Q*`` (see
            :func:`models.social.learner_policy`).
        discount: ``gamma`` of both world models.
        head_success, hand_success: the learner's reliability of each action.
        head_cost, hand_cost: the learner's energetic costs.
        normalisation: how the utilities are put on one scale.
        runs: independent runs per (panel, ``lambda``, teacher).
        seed: master seed; the fits (:func:`fit_seed`) and the choices
            (:func:`choice_seeds`) derive their seeds from it.
    """

    num_lambdas: int = 11
    eta: float = 5.0
    repetitions: int = 3
    prior_low: float = -1.0
    prior_high: float = 1.0
    target_accept_prob: float = 0.95
    draws_per_run: int = 3
    rule: str = "greedy"
    choice_temperature: float = 0.05
    discount: float = 0.9
    head_success: float = 0.5
    hand_success: float = 1.0
    head_cost: float = 2.0
    hand_cost: float = 1.0
    normalisation: str = "minmax"
    runs: int = 2000

    def __post_init__(self):
        super().__post_init__()
        check_count("num_lambdas", self.num_lambdas, minimum=2)
        from models.social import NORMALISATIONS, RULES

        if self.rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {self.rule!r}")
        if self.normalisation not in NORMALISATIONS:
            raise ValueError(
                f"normalisation must be one of {NORMALISATIONS}, got {self.normalisation!r}"
            )
        for name in ("draws_per_run", "repetitions", "runs"):
            check_count(name, getattr(self, name))


class LightBoxResult(NamedTuple):
    """What :func:`run` returns."""

    rows: list[dict]
    """One dict per (panel, ``lambda``, teacher), ordered so, with the keys of
    ``CSV_COLUMNS``."""


def derive_seeds(seed: int, count: int) -> list[int]:
    """``count`` independent non-negative 31-bit seeds derived from ``seed``.

    The first seeds do not depend on ``count`` (a prefix of a longer list)."""
    state = np.random.SeedSequence(check_seed(seed)).generate_state(count)
    return [int(s) & 0x7FFFFFFF for s in state]


def fit_seed(seed: int) -> int:
    """The seed of the BIRL fits, derived from the master ``seed``.

    The light-box figure and the weight fit use the same posteriors, and both derive
    the seed of those fits here."""
    return derive_seeds(seed, 1)[0]


def choice_seeds(seed: int, count: int) -> list[int]:
    """``count`` seeds of simulated choices from the master ``seed``, independent of
    :func:`fit_seed` (one per teacher for the figure, one per condition for the weight
    fit)."""
    return derive_seeds(seed, 1 + count)[1:]


def panel_weights(panel: str, lambdas) -> np.ndarray:
    """``[L, 3]`` weight triples ``(lambda_A, lambda_E, lambda_G)`` of one panel.

    Args:
        panel: ``"effect"`` (``lambda_A = 0``, ``lambda_E = lambdas``) or ``"goal"``
            (``lambda_E = 0``, ``lambda_G = lambdas``).
        lambdas: ``[L]`` values in ``[0, 1]``.
    """
    lambdas = np.asarray(lambdas, dtype=float)
    if lambdas.ndim != 1 or np.any(~np.isfinite(lambdas)) or np.any((lambdas < 0) | (lambdas > 1)):
        raise ValueError(f"lambdas must be a 1-d array of values in [0, 1], got {lambdas}")
    zeros = np.zeros_like(lambdas)
    if panel == "effect":
        return np.stack([zeros, lambdas, 1.0 - lambdas], axis=-1)
    if panel == "goal":
        return np.stack([1.0 - lambdas, zeros, lambdas], axis=-1)
    raise ValueError(f"panel must be one of {PANELS}, got {panel!r}")


def fit_goal_posteriors(config: LightBoxConfig, seed: int) -> dict:
    """Fit the BIRL posterior once per teacher condition, in the teacher's world.

    Args:
        config: the settings (prior, ``eta``, NUTS sizes, world models).
        seed: the seed of the fits (:func:`fit_seed` of the master seed).

    Returns:
        ``{teacher: inference.Posterior}`` (draws with ``reward_samples()``, the ArviZ
        ``DataTree`` as ``idata``).
    """
    from inference import NUTS, fit
    from models.priors import uniform_box
    from models.social import check_same_spaces
    from models.worlds import light_box

    learner = light_box.learner_world(
        head_success=config.head_success,
        hand_success=config.hand_success,
        discount=config.discount,
    )
    seeds = derive_seeds(seed, len(TEACHERS))
    posteriors = {}
    for teacher, teacher_seed in zip(TEACHERS, seeds):
        mdp = light_box.teacher_world(teacher, discount=config.discount)
        check_same_spaces(mdp, learner)
        posteriors[teacher] = fit(
            mdp,
            light_box.demonstration(mdp, config.repetitions),
            uniform_box(config.prior_low, config.prior_high),
            eta=config.eta,
            kernel=NUTS(target_accept_prob=config.target_accept_prob),
            num_warmup=config.num_warmup,
            num_samples=config.num_samples,
            num_chains=config.num_chains,
            seed=teacher_seed,
        )
    return posteriors


def reward_samples_of(posteriors: dict) -> dict[str, np.ndarray]:
    """``{teacher: [draws, S]}`` pooled reward draws of :func:`fit_goal_posteriors`."""
    return {teacher: np.asarray(p.reward_samples()) for teacher, p in posteriors.items()}


def _posterior_file(teacher: str) -> str:
    return f"posterior_{teacher}.nc"


def write_posteriors(posteriors: dict, out_dir) -> list[Path]:
    """Write each teacher's ``DataTree`` as ``posterior_<teacher>.nc`` and one line of
    diagnostics per teacher as ``posterior_diagnostics.csv``, atomically.

    Args:
        posteriors: ``{teacher: inference.Posterior}`` (or anything with ``idata``).
        out_dir: the folder (created).

    Returns:
        the paths written.
    """
    from inference import diagnose

    out_dir = Path(out_dir)
    paths, rows = [], []
    for teacher, posterior in posteriors.items():
        tree = posterior.idata
        paths.append(atomic_write_netcdf(out_dir / _posterior_file(teacher), tree))
        d = diagnose(tree, ["reward"], warn=False)
        rows.append(
            {
                "teacher": teacher,
                "chains": d.num_chains,
                "draws": d.num_draws,
                "max_rhat": round(d.max_rhat, 4),
                "min_ess_bulk": round(d.min_ess_bulk, 1),
                "min_ess_tail": round(d.min_ess_tail, 1),
                "divergences": d.num_divergences,
            }
        )
    paths.append(write_csv(out_dir / "posterior_diagnostics.csv", rows, DIAGNOSTICS_COLUMNS))
    return paths


def read_reward_samples(out_dir) -> dict[str, np.ndarray]:
    """``{teacher: [draws, S]}`` reward draws from ``out_dir/posterior_<teacher>.nc``
    (as :func:`write_posteriors` wrote them), chains pooled."""
    import arviz as az

    draws = {}
    for teacher in TEACHERS:
        tree = az.from_netcdf(Path(out_dir) / _posterior_file(teacher))
        reward = np.asarray(tree["posterior"]["reward"].values)  # [chains, draws, S]
        draws[teacher] = reward.reshape((-1,) + reward.shape[2:])
    return draws


def learner_utilities(config: LightBoxConfig, reward_samples: np.ndarray):
    """The learner's normalised ``Q_A``, ``Q_E`` and ``Q_G`` (one table per draw)."""
    from models import social
    from models.worlds import light_box

    learner = light_box.learner_world(
        head_success=config.head_success,
        hand_success=config.hand_success,
        discount=config.discount,
    )
    return social.social_utilities(
        learner,
        costs=light_box.learner_costs(head_cost=config.head_cost, hand_cost=config.hand_cost),
        reward_samples=reward_samples,
        effect_states=light_box.EFFECT_STATES,
        normalisation=config.normalisation,
    )


def run(config: LightBoxConfig, reward_samples: dict | None = None) -> LightBoxResult:
    """Simulate both panels for both teachers.

    Args:
        config: the settings (runs and master seed included).
        reward_samples: the BIRL posterior draws ``{teacher: [D, S]}``, e.g. from
            :func:`read_reward_samples`; by default fitted here
            (:func:`fit_goal_posteriors` with :func:`fit_seed`).

    Returns:
        :class:`LightBoxResult`.
    """
    from models import social
    from models.worlds import light_box

    if reward_samples is None:
        posteriors = fit_goal_posteriors(config, fit_seed(config.seed))
        reward_samples = reward_samples_of(posteriors)
    runs = config.runs
    lambdas = np.linspace(0.0, 1.0, config.num_lambdas)
    weights = np.concatenate([panel_weights(panel, lambdas) for panel in PANELS])  # [2L, 3]
    start = light_box.STATE_LABELS.index(light_box.START_STATE)
    head = light_box.ACTION_LABELS.index("head")
    hand = light_box.ACTION_LABELS.index("hand")
    counts = {}
    for teacher, choice_seed in zip(TEACHERS, choice_seeds(config.seed, len(TEACHERS))):
        utilities = learner_utilities(config, reward_samples[teacher])
        choices = social.simulate_choices(
            choice_seed,
            weights,
            utilities,
            start,
            num_runs=runs,
            draws_per_run=config.draws_per_run,
            rule=config.rule,
            choice_temperature=config.choice_temperature,
        )  # [2L, runs]
        counts[teacher] = ((choices == head).sum(axis=1), (choices == hand).sum(axis=1))
    rows = []
    for p, panel in enumerate(PANELS):
        for i, lam in enumerate(lambdas):
            for teacher in TEACHERS:
                num_head = int(counts[teacher][0][p * len(lambdas) + i])
                num_hand = int(counts[teacher][1][p * len(lambdas) + i])
                low, high = wilson_interval(num_head, runs)
                rows.append(
                    {
                        "panel": panel,
                        "lambda": float(np.round(lam, 10)),
                        "teacher": teacher,
                        "runs": runs,
                        "p_head_fraction": num_head / runs,
                        "p_hand_fraction": num_hand / runs,
                        "ci_low_fraction": float(low),
                        "ci_high_fraction": float(high),
                    }
                )
    return LightBoxResult(rows)


def switch_lambda(rows: list[dict], panel: str, teacher: str) -> float:
    """Where the learner's majority behaviour flips along a panel's ``lambda`` grid.

    ``effect`` panel: the smallest ``lambda_E`` with ``p_head_fraction < 0.5`` (switch
    to emulation). ``goal`` panel: the smallest ``lambda_G`` with ``p_head_fraction > 0.5``
    (switch to imitation). ``inf`` if it never flips.
    """
    if panel not in PANELS:
        raise ValueError(f"panel must be one of {PANELS}, got {panel!r}")
    points = sorted(
        (r["lambda"], r["p_head_fraction"])
        for r in rows
        if r["panel"] == panel and r["teacher"] == teacher
    )
    if not points:
        raise ValueError(f"no rows for panel {panel!r} and teacher {teacher!r}")
    for lam, p_head in points:
        if (p_head < 0.5) if panel == "effect" else (p_head > 0.5):
            return lam
    return float("inf")


# -- output ----------------------------------------------------------------------------------


def write(result: LightBoxResult, out_dir) -> list[Path]:
    """Write ``light_box.csv`` (floats with 6 significant digits) and ``light_box.png``
    (:func:`experiments.plots.light_box_figure`) into ``out_dir``, atomically."""
    from experiments import plots

    out_dir = Path(out_dir)
    return [
        write_csv(
            out_dir / "light_box.csv", result.rows, CSV_COLUMNS, significant_digits=CSV_DIGITS
        ),
        plots.save_figure(plots.light_box_figure(result.rows), out_dir / "light_box.png"),
    ]


# -- the command's pieces and report section ----------------------------------------------------

FIT_SETTINGS = ("num_warmup", "num_samples", "num_chains")
"""The sizes the posteriors depend on (the figure depends on all of them)."""

POSTERIORS_PIECE = "light-box/posteriors"
"""The piece that writes the posteriors (other experiments read them)."""


def config_of(command: Run) -> LightBoxConfig:
    """The config at a command's sizes and seed."""
    return config_from_sizes(LightBoxConfig, command.sizes["light-box"], command.seed)


def fit_settings(sizes: dict) -> dict:
    """The light box's sizes that its posteriors depend on (``sizes``: of every experiment)."""
    return {key: sizes["light-box"][key] for key in FIT_SETTINGS}


def _posteriors_piece(command: Run) -> dict:
    from experiments.files import read_csv

    config = config_of(command)
    posteriors = fit_goal_posteriors(config, fit_seed(config.seed))
    write_posteriors(posteriors, command.out / "light-box")
    rows = read_csv(command.out / "light-box/posterior_diagnostics.csv")
    return {"max_rhat": max(r["max_rhat"] for r in rows)}


def _figure_piece(command: Run) -> dict:
    # the posteriors piece is finished (it comes first): its files are the input
    draws = read_reward_samples(command.out / "light-box")
    result = run(config_of(command), reward_samples=draws)
    write(result, command.out / "light-box")
    return {
        f"switch_{panel}_{teacher}": switch_lambda(result.rows, panel, teacher)
        for panel in PANELS
        for teacher in TEACHERS
    }


def pieces(sizes: dict) -> list[Piece]:
    """The posteriors, then the figure that reads them."""
    posteriors = tuple(f"light-box/{_posterior_file(t)}" for t in ("restricted", "unrestricted"))
    return [
        Piece(
            POSTERIORS_PIECE,
            posteriors + ("light-box/posterior_diagnostics.csv",),
            _posteriors_piece,
            fit_settings(sizes),
        ),
        Piece(
            "light-box/figure",
            ("light-box/light_box.csv", "light-box/light_box.png"),
            _figure_piece,
            sizes["light-box"],
            after=(POSTERIORS_PIECE,),
        ),
    ]


def _lambda(value) -> str:
    return "never" if value == float("inf") or value == "inf" else f"{float(value):.1f}"


def section(out: Path, manifest: dict) -> list[str]:
    """The light box's section of ``report.md``."""
    from experiments.files import markdown_table, read_csv
    from experiments.section import done, not_run, run_line

    lines = ["## Light box: imitation or emulation (Fig. 2)", ""]
    if not done(manifest, out, "light-box/figure", POSTERIORS_PIECE):
        return lines + [not_run("light-box"), ""]
    rows = read_csv(out / "light-box/light_box.csv")
    effect = {t: switch_lambda(rows, "effect", t) for t in TEACHERS}
    goal = {t: switch_lambda(rows, "goal", t) for t in TEACHERS}
    diagnostics = read_csv(out / "light-box/posterior_diagnostics.csv")
    return lines + [
        "![Fig. 2: fraction of runs using the head per lambda](light-box/light_box.png)",
        "",
        "**Shows:** the fraction of simulated learners that press the light with the head "
        "(imitation) rather than the hand (emulation), after a demonstrator whose hands were "
        "free (blue) or occupied (red); left: more weight on replicating the effect "
        "(lambda_E, with lambda_A = 0); right: more weight on the inferred goal (lambda_G, "
        "with lambda_E = 0). Whiskers: 95% Wilson intervals.",
        "",
        "**Paper:** after a restricted teacher (hands occupied) the learner switches to "
        "emulation much sooner as lambda_E grows, as the infants of Gergely et al. did; on "
        "the right the learner tends to replicate the effect and disregard the actions, "
        "most clearly after a restricted teacher (2,000 runs per bar).",
        "",
        f"**Here:** the majority switches to the hand at lambda_E = "
        f"{_lambda(effect['restricted'])} after the restricted teacher and at "
        f"{_lambda(effect['unrestricted'])} after the unrestricted one; on the right it "
        f"imitates from lambda_G = {_lambda(goal['restricted'])} (restricted) and "
        f"{_lambda(goal['unrestricted'])} (unrestricted).",
        "",
        "BIRL posteriors of the teacher's reward (NUTS; netCDF "
        "[restricted](light-box/posterior_restricted.nc), "
        "[unrestricted](light-box/posterior_unrestricted.nc)):",
        "",
        markdown_table(diagnostics, list(diagnostics[0])),
        "",
        "Data: [light_box.csv](light-box/light_box.csv). "
        + run_line(manifest, POSTERIORS_PIECE, "light-box/figure"),
        "",
    ]


EXPERIMENT = Experiment(
    name="light-box",
    summary="Fig. 2: imitation or emulation in the light box",
    config=LightBoxConfig,
    full={"num_warmup": 500, "num_samples": 1000, "num_chains": 2, "runs": 2000},
    quick={"num_warmup": 300, "num_samples": 500, "num_chains": 2, "runs": 200},
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""The light box's entry in :mod:`experiments.registry`."""
