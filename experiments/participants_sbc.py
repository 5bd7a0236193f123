"""Simulation-based calibration of the hierarchical trial-by-trial model (beyond the paper).

Run as ``python -m experiments participants-sbc [--out DIR] [--seed S] [--quick]``; in
Python, ``write(run(ParticipantsSBCConfig(num_simulations=N, seed=S)), out_dir)``.

The design (:func:`inference.workflows.participants_calibration.bandit_design`): 8
participants, 4 blocks of 20 trials, one state per block, two options that pay 1 with
probabilities 0.25 and 0.75; in blocks 2 and 4 the participant watches a
demonstrator on every other trial (a fixed policy that picks the better option with
probability 0.8), in blocks 1 and 3 it chooses alone. For each learner of
``config.learners`` (default the paper's combiner with a Bayesian goal,
``goal_inference``, with ``eta = 1``),
:func:`~inference.workflows.participants_calibration.calibrate_participants` draws
``num_simulations`` sets of population and participant parameters from the model's
prior, simulates every participant's choices and outcomes from them, fits each data
set by ``fit_participants`` (one compiled program for all of them), and ranks each
population-level truth among the fit's draws thinned to about its smallest ESS.

Outputs (``DIR/participants-sbc/``, written atomically by :func:`write`):

* ``summary.csv`` and ``summary.md``: per learner and population site, the p-values of
  ArviZ's ``pot_c`` test (``p_pot_c_fraction``) and of a chi-square test in equal bins
  (``p_chi_square_fraction``) of the randomised PIT values, the number of
  simulations, the median number of kept draws per fit, the percentage of fits with
  an R-hat above 1.01 or with divergences, and the run's wall time;
* ``ranks.csv``: every rank (``learner, simulation, component, truth, rank,
  kept_draws, pit_fraction``);
* ``rank_histograms_<learner>.png``: per site, the histogram of the PIT values with
  the 99% interval of each bin's count under uniformity;
* ``ecdf_<learner>.png``: the PIT ECDF minus the uniform CDF with its simultaneous 95%
  band (:func:`experiments.calibration.ecdf_figure`).
"""

import functools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from experiments.entry import Experiment
from experiments.files import atomic_write_text, markdown_table, read_csv, write_csv
from experiments.piece import Piece, Run
from experiments.settings import SamplerSettings, config_from_sizes
from models.checks import check_count
from models.learners import LEARNERS

__all__ = [
    "ParticipantsSBCConfig",
    "ParticipantsSBCResult",
    "COLUMNS",
    "run",
    "write",
    "EXPERIMENT",
]

NAME = "participants-sbc"

COLUMNS = [
    "learner",
    "component",
    "p_pot_c_fraction",
    "p_chi_square_fraction",
    "simulations",
    "median_kept_draws",
    "fits_rhat_above_1_01_percent",
    "fits_with_divergences_percent",
    "fit_program_traces",
    "seconds",
]
RANK_COLUMNS = [
    "learner",
    "simulation",
    "component",
    "truth",
    "rank",
    "kept_draws",
    "pit_fraction",
]
TABLE_COLUMNS = ["learner", "component", "p_pot_c_fraction", "p_chi_square_fraction"]
SECTION_COLUMNS = TABLE_COLUMNS + [
    "median_kept_draws",
    "fits_rhat_above_1_01_percent",
    "fits_with_divergences_percent",
]


@dataclass(frozen=True)
class ParticipantsSBCConfig(SamplerSettings):
    """Sizes of the participants' SBC.

    Attributes:
        num_simulations: prior draws, each with its simulated data set and fit.
        num_warmup, num_samples, num_chains: each fit's NUTS sizes.
        num_participants, num_blocks, num_trials: the design's sizes.
        learners: names from :data:`models.learners.LEARNERS`.
        seed: master seed (prior draws, simulations and fits).
    """

    num_warmup: int = 500
    num_samples: int = 500
    num_chains: int = 2
    num_simulations: int = 200
    num_participants: int = 8
    num_blocks: int = 4
    num_trials: int = 20
    learners: tuple[str, ...] = ("goal_inference",)

    def __post_init__(self):
        super().__post_init__()
        for name in ("num_simulations", "num_participants", "num_blocks", "num_trials"):
            check_count(name, getattr(self, name))
        if self.num_blocks < 2:
            raise ValueError(
                f"num_blocks must be at least 2 (private and watched), got {self.num_blocks}"
            )
        unknown = [name for name in self.learners if name not in LEARNERS]
        if unknown or not self.learners:
            raise ValueError(f"learners must be some of {LEARNERS}, got {self.learners}")


class ParticipantsSBCResult(NamedTuple):
    config: ParticipantsSBCConfig
    calibrations: dict
    """``{learner: ParticipantsCalibration}``."""
    seconds: dict
    """``{learner: wall time of its SBC}``, compiling included."""


def design_of(config: ParticipantsSBCConfig):
    """The :class:`~inference.workflows.participants_calibration.BanditDesign` of ``config``:
    every other block (the 2nd, 4th, ...) with a demonstrator."""
    from inference.workflows.participants_calibration import bandit_design

    return bandit_design(
        num_participants=config.num_participants,
        num_blocks=config.num_blocks,
        num_trials=config.num_trials,
        demonstrated_blocks=tuple(range(1, config.num_blocks, 2)),
    )


def run(config: ParticipantsSBCConfig, progress=None) -> ParticipantsSBCResult:
    """The SBC of each learner of ``config.learners`` (the module docstring).

    Args:
        config: the sizes and seed.
        progress: an optional ``progress(learner, j, N)`` called after each fit.
    """
    from inference.workflows.participants_calibration import calibrate_participants

    calibrations, seconds = {}, {}
    for learner in config.learners:
        start = time.perf_counter()
        calibrations[learner] = calibrate_participants(
            learner,
            design_of(config),
            num_simulations=config.num_simulations,
            num_warmup=config.num_warmup,
            num_samples=config.num_samples,
            num_chains=config.num_chains,
            # every learner the same prior draws' seed: their differences are the learners'
            seed=config.seed,
            progress=None if progress is None else functools.partial(progress, learner),
        )
        seconds[learner] = time.perf_counter() - start
    return ParticipantsSBCResult(config, calibrations, seconds)


def rows(result: ParticipantsSBCResult) -> list[dict]:
    """One row of :data:`COLUMNS` per learner and population site."""
    out = []
    for learner, sbc in result.calibrations.items():
        for k, component in enumerate(sbc.components):
            out.append(
                {
                    "learner": learner,
                    "component": component,
                    "p_pot_c_fraction": float(sbc.p_values[k]),
                    "p_chi_square_fraction": float(sbc.chi_square_p_values[k]),
                    "simulations": sbc.num_simulations,
                    "median_kept_draws": float(np.median(sbc.num_kept)),
                    "fits_rhat_above_1_01_percent": 100 * float(np.mean(sbc.max_rhat > 1.01)),
                    "fits_with_divergences_percent": 100 * float(np.mean(sbc.divergences > 0)),
                    "fit_program_traces": sbc.traces,
                    "seconds": round(result.seconds[learner], 1),
                }
            )
    return out


def rank_histograms(sbc, title: str, num_bins: int | None = None):
    """Per site, the histogram of the PIT values and each bin's 99% interval if uniform.

    Under calibration each bin's count is Binomial(``N``, 1 / bins); the grey band is its
    central 99% interval, per bin (a pointwise band: with many bins, a bin or two
    outside it is expected).
    """
    import matplotlib.pyplot as plt
    from scipy import stats

    num = sbc.num_simulations
    num_bins = num_bins or max(2, min(20, num // 10))
    lower, upper = stats.binom.interval(0.99, num, 1.0 / num_bins)
    columns = min(3, len(sbc.components))
    rows_ = -(-len(sbc.components) // columns)
    fig, axes = plt.subplots(rows_, columns, figsize=(3.6 * columns, 2.8 * rows_), squeeze=False)
    for k, component in enumerate(sbc.components):
        ax = axes.flat[k]
        ax.axhspan(lower, upper, color="0.85", zorder=0)
        ax.axhline(num / num_bins, color="0.5", lw=1)
        ax.hist(sbc.pit[:, k], bins=num_bins, range=(0, 1), color="C0", edgecolor="white")
        ax.set_title(f"{component}\npot_c p = {sbc.p_values[k]:.2g}", fontsize=9)
        ax.set_xlabel("fractional rank (randomised PIT)")
        ax.set_ylabel("simulations per bin")
    for ax in axes.flat[len(sbc.components) :]:
        ax.set_visible(False)
    fig.suptitle(title + "; grey: each bin's 99% interval under uniform ranks", y=1.02)
    fig.tight_layout()
    return fig


def write(result: ParticipantsSBCResult, out) -> None:
    """Write the summary, the ranks and the figures to ``out`` (atomically)."""
    from experiments.calibration import ecdf_figure
    from experiments.plots import save_figure

    out = Path(out)
    table = rows(result)
    write_csv(out / "summary.csv", table, COLUMNS)
    atomic_write_text(out / "summary.md", markdown_table(table, TABLE_COLUMNS) + "\n")
    ranks = []
    for learner, sbc in result.calibrations.items():
        for j in range(sbc.num_simulations):
            for k, component in enumerate(sbc.components):
                ranks.append(
                    {
                        "learner": learner,
                        "simulation": j,
                        "component": component,
                        "truth": float(sbc.truths[j, k]),
                        "rank": int(sbc.ranks[j, k]),
                        "kept_draws": int(sbc.num_kept[j]),
                        "pit_fraction": float(sbc.pit[j, k]),
                    }
                )
        title = f"{learner}: {sbc.num_simulations} simulations, draws thinned to the ESS"
        save_figure(rank_histograms(sbc, title), out / f"rank_histograms_{learner}.png")
        save_figure(ecdf_figure(sbc, title), out / f"ecdf_{learner}.png")
    write_csv(out / "ranks.csv", ranks, RANK_COLUMNS)


# -- the command's piece and report section -----------------------------------------------------


def _piece(command: Run) -> dict:
    config = config_from_sizes(ParticipantsSBCConfig, _sizes(command.sizes), command.seed)
    result = run(config, progress=None if command.quiet else _say_progress)
    write(result, command.out / NAME)
    return {
        learner: {
            "min_p": round(sbc.min_p, 4),
            "bonferroni_min_p": round(sbc.bonferroni_min_p, 4),
            "simulations": sbc.num_simulations,
            "seconds": round(result.seconds[learner], 1),
        }
        for learner, sbc in result.calibrations.items()
    }


def _say_progress(learner: str, done: int, total: int) -> None:
    # a line every tenth of the fits (the command's own bar counts pieces, not fits)
    if done == total or done % max(1, total // 10) == 0:
        from tqdm.auto import tqdm

        tqdm.write(f"{NAME}: {learner}, {done} of {total} fits")


def _sizes(sizes: dict) -> dict:
    # a size table without this experiment's entry runs it at its quick sizes
    return sizes.get(NAME, QUICK)


def pieces(sizes: dict) -> list[Piece]:
    """One SBC of every learner."""
    settings = _sizes(sizes)
    learners = tuple(settings.get("learners", ParticipantsSBCConfig.learners))
    outputs = tuple(f"{NAME}/{f}" for f in ("summary.csv", "summary.md", "ranks.csv")) + tuple(
        f"{NAME}/{kind}_{learner}.png"
        for learner in learners
        for kind in ("rank_histograms", "ecdf")
    )
    return [Piece(f"{NAME}/sbc", outputs, _piece, settings)]


SHOWS = (
    "**Shows:** for population and participant parameters drawn from the hierarchical "
    "model's prior and every participant's choices simulated from them (8 participants, "
    "4 blocks of 20 trials, two options paying with probability 0.25 and 0.75, a skilled "
    "demonstrator watched on alternate trials of every other block), the rank of each "
    "population-level truth among the hierarchical fit's draws, thinned to about the "
    "fit's smallest ESS so that they are nearly independent. A calibrated fit gives "
    "uniform ranks: flat histograms, ECDFs inside the grey band."
)


def section(out: Path, manifest: dict) -> list[str]:
    """The participants' SBC section of ``report.md``."""
    from experiments.section import done, not_run, run_line

    lines = [
        "## Simulation-based calibration of the participants' model (beyond the paper)",
        "",
    ]
    if not done(manifest, out, f"{NAME}/sbc"):
        return lines + [not_run(NAME), ""]
    table = read_csv(out / f"{NAME}/summary.csv")
    learners = list(dict.fromkeys(r["learner"] for r in table))
    found = []
    for learner in learners:
        mine = [r for r in table if r["learner"] == learner]
        worst = min(min(r["p_pot_c_fraction"], r["p_chi_square_fraction"]) for r in mine)
        tests = 2 * len(mine)
        found.append(
            f"{learner}: smallest p {worst:.3g} over {len(mine)} sites and two tests "
            f"(Bonferroni over the {tests}: {min(1.0, tests * worst):.3g}), "
            f"{mine[0]['simulations']} simulations, {mine[0]['seconds']:.0f} s"
        )
    lines += [
        SHOWS,
        "",
        "**Paper:** no hierarchical model of participants.",
        "",
        "**Here** (no sign of miscalibration when the smallest p-value is above 0.01; "
        "its Bonferroni adjustment tests every site and test at once): " + "; ".join(found) + ".",
        "",
        markdown_table(table, SECTION_COLUMNS),
        "",
    ]
    for learner in learners:
        lines += [
            f"![rank histograms of {learner}]({NAME}/rank_histograms_{learner}.png)",
            "",
            f"![rank ECDF of {learner}]({NAME}/ecdf_{learner}.png)",
            "",
        ]
    return lines + [
        f"Data: [summary.csv]({NAME}/summary.csv), [ranks.csv]({NAME}/ranks.csv). "
        + run_line(manifest, f"{NAME}/sbc"),
        "",
    ]


FULL = {"num_simulations": 200, "num_warmup": 500, "num_samples": 500}
QUICK = {"num_simulations": 12, "num_warmup": 100, "num_samples": 100}

EXPERIMENT = Experiment(
    name=NAME,
    summary="simulation-based calibration of the hierarchical participants' model",
    config=ParticipantsSBCConfig,
    full=FULL,
    quick=QUICK,
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""The participants' SBC entry in :mod:`experiments.registry`."""
