"""Simulation-based calibration of every sampler on a small MDP (beyond the paper).

Run as ``python -m experiments calibration [--out DIR] [--seed S] [--quick]``; in
Python, ``write(run(CalibrationConfig(num_simulations=N, seed=S)), out_dir)``.

The world is the 3-state, 2-action MDP with discount 0.9 of the tests (action 0
mostly stays, action 1 mostly moves on); every simulated demonstration shows one
Boltzmann action (``eta = 1``) in each state, :data:`VISITS` times: ``3 * VISITS``
pairs. For each sampler of :data:`SAMPLERS`, :func:`inference.workflows.calibration.calibrate`
draws ``num_simulations`` rewards from the prior, simulates a demonstration from
each, fits it, and ranks each reward component among ``L = num_ranks`` draws kept
equally spaced from the fit's draws:

* ``nuts``: NUTS on the rewards, prior ``Normal(0, 1)`` per state;
* ``mh``: adaptive random-walk Metropolis-Hastings on the rewards, the same prior;
* ``policywalk``: PolicyWalk with step 0.25 on the uniform box ``[-1, 1]^3``, whose
  posterior lives on the lattice of cell centres: its truths come from the uniform
  prior on that lattice (8 points per state);
* ``refractive-nuts``: RefractiveNUTS in value space (the stated posterior, exactly),
  the same prior;
* ``valuewalk``: NUTS in value space on ValueWalk's posterior, which drops the Jacobian
  (``p(r | H) / det(I - gamma P_pi(r))``), ranked against truths from the stated
  ``Normal(0, 1)`` prior: it targets another posterior, so it may show as
  miscalibrated.

Besides the three rewards, each sampler ranks one test quantity, the log Jacobian
``log det(I - gamma P_pi)`` of the reward's greedy policy (:func:`log_det_quantity`):
the factor by which ValueWalk's target differs from the stated one. The MDP is a
cycle of three states, and the Jacobian depends only on the cyclic orientation of
the rewards' order, so it leaves each reward's prior marginal as it is: only a function
of the policy can show ValueWalk's error here.

Every sampler gets the same seed: the same truths, the same demonstrations
(common random numbers; PolicyWalk's truths are lattice points and differ). The
random-walk samplers and ValueWalk make :data:`DRAWS_FACTOR` times as many
draws, so that the kept ones are about as independent as NUTS's.

Outputs (``DIR/calibration/``, written atomically by :func:`write`):

* ``calibration.csv`` and ``calibration.md``: per sampler and component, the
  p-values of ArviZ's ``pot_c`` uniformity test (``p_pot_c_fraction``) and of a
  chi-square test in equal bins (``p_chi_square_fraction``), the number of
  simulations and of kept draws, the median over fits of the smallest bulk ESS
  (``median_min_ess_draws``) and the percentage of fits whose ESS is below the
  number of kept draws (``fits_ess_below_kept_percent``);
* ``ecdf_<sampler>.png``: the rank ECDF minus the uniform CDF per component, with
  the simultaneous 95% band of Säilynoja, Bürkner & Vehtari (2022)
  (``arviz_plots.plot_ecdf_pit``);
* ``ranks.csv``: every rank (``sampler, simulation, component, rank, pit_fraction``).
"""

import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from experiments.entry import Experiment
from experiments.files import atomic_write_text, markdown_table, read_csv, write_csv
from experiments.piece import Piece, Run
from experiments.settings import SamplerSettings, config_from_sizes
from inference import MH, NUTS, PolicyWalk, RefractiveNUTS, Rewards, Values
from models.checks import check_count

__all__ = [
    "CalibrationConfig",
    "CalibrationResult",
    "SAMPLERS",
    "VISITS",
    "COLUMNS",
    "TABLE_COLUMNS",
    "run",
    "write",
    "EXPERIMENT",
]

#: times each state is shown in a simulated demonstration
VISITS = 4
#: PolicyWalk's lattice step on the box [-1, 1]
POLICYWALK_STEP = 0.25


#: name -> (kernel, parameterisation) of each sampler calibrated
SAMPLERS = {
    "nuts": (NUTS(), Rewards()),
    "mh": (MH(), Rewards()),
    "policywalk": (PolicyWalk(step_size=POLICYWALK_STEP), Rewards()),
    "refractive-nuts": (RefractiveNUTS(), Values()),
    "valuewalk": (NUTS(), Values(posterior="valuewalk")),
}
#: draws per fit relative to ``num_samples`` (and ``num_warmup``): the random walks and
#: ValueWalk's NUTS mix more slowly than NUTS on the rewards, so that they make more
#: draws for the kept ones to be about as independent (see ``median_min_ess_draws``)
DRAWS_FACTOR = {"mh": 10, "policywalk": 10, "valuewalk": 4}
#: the test quantity ranked besides the reward components
QUANTITY = "log_det(I - gamma P_pi)"
#: the target each sampler is ranked against
TARGETS = {"valuewalk": "ValueWalk's, ranked against the stated prior"}

COLUMNS = [
    "sampler",
    "component",
    "p_pot_c_fraction",
    "p_chi_square_fraction",
    "simulations",
    "kept_draws",
    "draws_per_fit",
    "median_min_ess_draws",
    "fits_ess_below_kept_percent",
    "seconds",
]
TABLE_COLUMNS = ["sampler", "component", "p_pot_c_fraction", "p_chi_square_fraction"]


@dataclass(frozen=True)
class CalibrationConfig(SamplerSettings):
    """Sizes of the calibration experiment.

    Attributes:
        num_simulations: truths drawn from the prior, each with its demonstration and fit.
        num_ranks: draws kept per fit to rank the truth among.
        num_warmup, num_samples, num_chains: MCMC sizes of each fit (the random walks
            take :data:`DRAWS_FACTOR` times as many steps).
        batch_size: fits run at once.
        samplers: names from :data:`SAMPLERS`.
        seed: master seed (truths, demonstrations and fits).
    """

    num_warmup: int = 300
    num_samples: int = 500
    num_chains: int = 1
    num_simulations: int = 200
    num_ranks: int = 99
    batch_size: int = 100
    samplers: tuple[str, ...] = tuple(SAMPLERS)

    def __post_init__(self):
        super().__post_init__()
        for name in ("num_simulations", "num_ranks", "batch_size"):
            check_count(name, getattr(self, name))
        unknown = [s for s in self.samplers if s not in SAMPLERS]
        if unknown or not self.samplers:
            raise ValueError(f"samplers must be some of {tuple(SAMPLERS)}, got {self.samplers}")


class CalibrationResult(NamedTuple):
    config: CalibrationConfig
    calibrations: dict
    """``{sampler: inference.workflows.calibration.Calibration}``."""
    seconds: dict
    """``{sampler: wall time of its SBC}``, compilation included."""


def three_state_problem(box: bool):
    """The 3-state MDP's problem: ``Normal(0, 1)`` prior, or the box ``[-1, 1]``."""
    import numpyro.distributions as dist

    from models import MDP, BIRLProblem

    transitions = np.array(
        [
            [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
            [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
        ]
    )
    prior = dist.Uniform(-1.0, 1.0) if box else dist.Normal(0.0, 1.0)
    return BIRLProblem(MDP(transitions, discount=0.9), prior, eta=1.0)


def log_det_quantity(problem):
    """``theta -> log det(I - gamma P_pi(r))`` of the greedy policy: ValueWalk's factor.

    A test quantity (a function of the greedy policy, so of few values): ValueWalk's
    target divides the stated posterior by ``det(I - gamma P_pi(r))``, which by the
    symmetry of this MDP leaves each reward's marginal alone but moves this.
    """
    from models.value_space import log_abs_det_jacobian

    return lambda theta: log_abs_det_jacobian(problem.mdp, problem.solve(theta).values)


def run(config: CalibrationConfig) -> CalibrationResult:
    """SBC of each sampler of ``config.samplers`` (see the module docstring)."""
    from inference.workflows.calibration import calibrate

    calibrations, seconds = {}, {}
    for name in config.samplers:
        kernel, parameterisation = SAMPLERS[name]
        problem = three_state_problem(box=name == "policywalk")
        factor = DRAWS_FACTOR.get(name, 1)
        start = time.perf_counter()
        calibrations[name] = calibrate(
            problem,
            np.tile(np.arange(problem.mdp.num_states), VISITS),
            kernel=kernel,
            parameterisation=parameterisation,
            num_simulations=config.num_simulations,
            num_ranks=config.num_ranks,
            num_warmup=config.num_warmup * factor,
            num_samples=config.num_samples * factor,
            num_chains=config.num_chains,
            batch_size=config.batch_size,
            quantities={QUANTITY: log_det_quantity(problem)},
            # common random numbers: every sampler ranks the same truths on the same
            # demonstrations (PolicyWalk's lattice truths aside), so a deviation that
            # all share is the data set's and one of a single sampler is the sampler's
            seed=config.seed,
        )
        seconds[name] = time.perf_counter() - start
    return CalibrationResult(config, calibrations, seconds)


def rows(result: CalibrationResult) -> list[dict]:
    """One row of :data:`COLUMNS` per sampler and component."""
    out = []
    for name, sbc in result.calibrations.items():
        factor = DRAWS_FACTOR.get(name, 1)
        for k, component in enumerate(sbc.components):
            out.append(
                {
                    "sampler": name,
                    "component": component,
                    "p_pot_c_fraction": float(sbc.p_values[k]),
                    "p_chi_square_fraction": float(sbc.chi_square_p_values[k]),
                    "simulations": sbc.num_simulations,
                    "kept_draws": sbc.num_ranks,
                    "draws_per_fit": result.config.num_samples * factor,
                    "median_min_ess_draws": float(np.median(sbc.min_ess)),
                    "fits_ess_below_kept_percent": 100
                    * float(np.mean(sbc.min_ess < sbc.num_ranks)),
                    "seconds": round(result.seconds[name], 2),
                }
            )
    return out


def ecdf_figure(sbc, title: str):
    """The rank ECDF minus the uniform CDF per component, with simultaneous 95% bands.

    ``arviz_plots.plot_ecdf_pit`` draws the curves and its ``pot_c`` p-value (points that
    stand out in orange); the band is ArviZ's simulated simultaneous band
    (``arviz_stats.ecdf_utils.ecdf_pit``, Säilynoja et al. 2022) for as many
    independent uniform values. ``plot_ecdf_pit``'s own band (``method="envelope"``)
    fails in this ArviZ version, so the band is added to its axes.
    """
    from arviz_plots import plot_ecdf_pit
    from arviz_stats.ecdf_utils import ecdf_pit

    collection = plot_ecdf_pit(
        sbc.datatree(),
        sample_dims=["sample"],
        envelope_prob=0.95,
        backend="matplotlib",
        visuals={
            "xlabel": {"text": "fractional rank (PIT)"},
            "ylabel": {"text": "rank ECDF - uniform CDF"},
        },
    )
    figure = collection.get_viz("figure")
    figure = getattr(figure, "item", lambda: figure)()
    uniform = np.linspace(0, 1, sbc.num_simulations)
    x, _, lower, upper = ecdf_pit(uniform, 0.95, 1000, rng=np.random.default_rng(0))
    for ax in figure.axes:
        if not ax.lines:
            continue
        ax.fill_between(x, lower - x, upper - x, step="post", color="0.8", alpha=0.5, zorder=0)
        low, high = ax.get_ylim()
        reach = max(abs(low), abs(high), float(np.max(upper - x)), float(np.max(x - lower)))
        ax.set_ylim(-1.1 * reach, 1.1 * reach)
    figure.suptitle(title + "; grey: simultaneous 95% band", y=1.08)
    return figure


def write(result: CalibrationResult, out) -> None:
    """Write the table, the rank ECDF plots and the ranks to ``out`` (atomically)."""
    from experiments.plots import save_figure

    out = Path(out)
    table = rows(result)
    write_csv(out / "calibration.csv", table, COLUMNS)
    atomic_write_text(out / "calibration.md", markdown_table(table, TABLE_COLUMNS) + "\n")
    ranks = []
    for name, sbc in result.calibrations.items():
        for j in range(sbc.num_simulations):
            for k, component in enumerate(sbc.components):
                ranks.append(
                    {
                        "sampler": name,
                        "simulation": j,
                        "component": component,
                        "rank": int(sbc.ranks[j, k]),
                        "pit_fraction": float(sbc.pit[j, k]),
                    }
                )
        target = TARGETS.get(name, "stated posterior")
        title = f"{name} ({target}): {sbc.num_simulations} simulations, L = {sbc.num_ranks}"
        save_figure(ecdf_figure(sbc, title), out / f"ecdf_{name}.png")
    write_csv(
        out / "ranks.csv", ranks, ["sampler", "simulation", "component", "rank", "pit_fraction"]
    )


# -- the command's piece and report section -----------------------------------------------------


def _sbc_piece(command: Run) -> dict:
    config = config_from_sizes(CalibrationConfig, command.sizes["calibration"], command.seed)
    result = run(config)
    write(result, command.out / "calibration")
    # the smallest p-value over components, per sampler
    return {name: round(float(min(sbc.p_values)), 4) for name, sbc in result.calibrations.items()}


def pieces(sizes: dict) -> list[Piece]:
    """One calibration of every sampler."""
    settings = sizes["calibration"]
    samplers = tuple(settings.get("samplers", SAMPLERS))
    outputs = (
        "calibration/calibration.csv",
        "calibration/calibration.md",
        "calibration/ranks.csv",
    ) + tuple(f"calibration/ecdf_{name}.png" for name in samplers)
    return [Piece("calibration/sbc", outputs, _sbc_piece, settings)]


SHOWS = (
    "**Shows:** for truths drawn from the prior and a demonstration simulated from each "
    "(the 3-state cycle MDP, 4 Boltzmann actions per state, eta = 1), the rank of each true "
    "reward component, and of the log Jacobian log det(I - gamma P_pi) of its greedy "
    "policy, among L draws kept from the sampler's fit. A calibrated sampler gives "
    "uniform ranks: the rank ECDF minus the uniform CDF stays inside the grey "
    "simultaneous 95% band. All samplers see the same truths and demonstrations, "
    "except PolicyWalk, ranked against its lattice prior. ValueWalk's target (without "
    "that Jacobian) is ranked against the stated Normal prior, which it does not "
    "sample; on this symmetric MDP it leaves the rewards' marginals alone and shows in "
    "the policy's quantity."
)

SECTION_COLUMNS = [
    "sampler",
    "component",
    "p_pot_c_fraction",
    "p_chi_square_fraction",
    "median_min_ess_draws",
    "fits_ess_below_kept_percent",
]
"""The columns of the report's table."""


def section(out: Path, manifest: dict) -> list[str]:
    """The calibration's section of ``report.md``."""
    from experiments.section import done, not_run, run_line

    lines = ["## Simulation-based calibration of the samplers (beyond the paper)", ""]
    if not done(manifest, out, "calibration/sbc"):
        return lines + [not_run("calibration"), ""]
    table = read_csv(out / "calibration/calibration.csv")
    samplers = list(dict.fromkeys(r["sampler"] for r in table))
    worst = {s: min(r["p_pot_c_fraction"] for r in table if r["sampler"] == s) for s in samplers}
    found = "; ".join(
        f"{s} {'calibrated' if worst[s] > 0.01 else 'off'} (min p {worst[s]:.3g})" for s in samplers
    )
    simulations = table[0]["simulations"]
    lines += [
        SHOWS,
        "",
        "**Paper:** no calibration (the paper samples with PolicyWalk's MCMC).",
        "",
        f"**Here** ({simulations} simulations per sampler; a sampler counts as calibrated "
        f"when the smallest pot_c p-value over its components is above 0.01): "
        f"{found}.",
        "",
        markdown_table(table, SECTION_COLUMNS),
        "",
    ]
    for s in samplers:
        lines += [f"![rank ECDF of {s}](calibration/ecdf_{s}.png)", ""]
    return lines + [
        "Data: [calibration.csv](calibration/calibration.csv), "
        "[ranks.csv](calibration/ranks.csv). " + run_line(manifest, "calibration/sbc"),
        "",
    ]


EXPERIMENT = Experiment(
    name="calibration",
    summary="simulation-based calibration of every sampler",
    config=CalibrationConfig,
    full={"num_simulations": 200, "num_ranks": 99, "num_warmup": 300, "num_samples": 500},
    quick={"num_simulations": 40, "num_ranks": 19, "num_warmup": 100, "num_samples": 100},
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""The calibration's entry in :mod:`experiments.registry`."""
