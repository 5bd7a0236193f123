"""What dropping the Jacobian costs: the stated posterior next to ValueWalk's, per cell.

Run as ``python -m experiments jacobian [--out DIR] [--seed S] [--quick]`` (ValueWalk's
task of :mod:`experiments.benchmark` on a 6 x 6 grid, 37 states; 3 x 3 with ``--quick``);
in Python ``write(run(JacobianConfig(size=3)), out_dir)``.

In value space the optimal values ``V`` stand for the rewards ``r = (I - gamma P_pi) V``.
The stated posterior (a prior on ``r``) carries the change of variables' Jacobian
``det(I - gamma P_pi)``; ValueWalk's target drops it, which is fast but implies another
prior on ``r``. Both are fitted to the same demonstration (the task's ``N(0, 10^2)``
prior, ``eta = 1``, 2 chains each): the stated one by ``RefractiveNUTS()`` with
``Laplace(adapt=True)`` (exact, :mod:`inference.kernels.refractive.sampler`), ValueWalk's by
value-space
NUTS with ``Values(posterior="valuewalk")`` and ``Laplace()``.

Outputs (``DIR/jacobian/``), written atomically by :func:`write`:

- ``cells.csv``, one row per cell: ``row``, ``column``, ``stated_mean``, ``stated_sd``,
  ``valuewalk_mean``, ``valuewalk_sd`` (reward units), ``mean_difference_sd`` (ValueWalk's
  mean minus the stated one, in stated posterior sds), ``mean_difference_z`` (the same
  difference over its Monte Carlo standard error, ``sqrt(mcse_a^2 + mcse_b^2)``: beyond
  about 3 it is more than sampling noise) and ``sd_ratio`` (ValueWalk's sd over the
  stated one);
- ``summary.csv``: ``states``, ``wasserstein`` (reward units: the 2-Wasserstein distance
  between the two posteriors' diagonal Gaussian approximations,
  ``sqrt(sum (m_a - m_b)^2 + (s_a - s_b)^2)``), ``max_abs_mean_difference_sd``,
  ``max_abs_mean_difference_z``, and per
  posterior ``max_rhat``, ``min_ess`` (bulk) and ``seconds`` (wall time of the fit);
- ``jacobian.png``: the means, the sds and their differences as grids.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from experiments.entry import Experiment
from experiments.files import read_csv, write_csv
from experiments.piece import Piece, Run
from experiments.settings import SamplerSettings, config_from_sizes
from models.checks import check_count

__all__ = [
    "JacobianConfig",
    "JacobianResult",
    "run",
    "write",
    "CELL_COLUMNS",
    "SUMMARY_COLUMNS",
    "EXPERIMENT",
]

POSTERIORS = ("stated", "valuewalk")

CELL_COLUMNS = (
    "row",
    "column",
    "stated_mean",
    "stated_sd",
    "valuewalk_mean",
    "valuewalk_sd",
    "mean_difference_sd",
    "mean_difference_z",
    "sd_ratio",
)

SUMMARY_COLUMNS = (
    "states",
    "wasserstein",
    "max_abs_mean_difference_sd",
    "max_abs_mean_difference_z",
    "stated_max_rhat",
    "stated_min_ess",
    "stated_seconds",
    "valuewalk_max_rhat",
    "valuewalk_min_ess",
    "valuewalk_seconds",
)


@dataclass(frozen=True)
class JacobianConfig(SamplerSettings):
    """The settings of the comparison.

    Attributes:
        size: the grid's side ``N`` (``N^2`` cells and the absorbing state).
        num_warmup, num_samples, num_chains: the MCMC sizes of both posteriors.
        seed: the demonstration's and the chains' seed.
    """

    num_warmup: int = 300
    size: int = 6

    def __post_init__(self):
        from inference.tuning.shrinkage import shrinkage_window

        super().__post_init__()
        check_count("size", self.size, minimum=2)
        check_count("num_warmup", self.num_warmup)
        if shrinkage_window(self.num_warmup) == (0, 0):
            raise ValueError(
                f"num_warmup={self.num_warmup} leaves the adapted Laplace metric of the "
                "stated posterior no warm-up window: use at least 15"
            )
        check_count("num_samples", self.num_samples, minimum=2)


class JacobianResult(NamedTuple):
    """What :func:`run` returns."""

    size: int
    cells: list[dict]
    """One dict per cell with the keys of :data:`CELL_COLUMNS`."""
    summary: dict
    """The keys of :data:`SUMMARY_COLUMNS`."""


def wasserstein_diagonal(mean_a, sd_a, mean_b, sd_b) -> float:
    """2-Wasserstein distance between ``N(mean_a, diag sd_a^2)`` and ``N(mean_b, diag sd_b^2)``."""
    return float(np.sqrt(np.sum((mean_a - mean_b) ** 2 + (sd_a - sd_b) ** 2)))


def _fits(config: JacobianConfig) -> dict:
    from experiments.benchmark import valuewalk_task
    from inference import NUTS, Laplace, RefractiveNUTS, Values, fit

    mdp, demo, options = valuewalk_task(config.size, config.seed)
    sizes = {k: getattr(config, k) for k in ("num_warmup", "num_samples", "num_chains")}
    routes = {
        "stated": {"kernel": RefractiveNUTS(), "metric": Laplace(adapt=True)},
        "valuewalk": {"kernel": NUTS(), "metric": Laplace()},
    }
    spaces = {"stated": Values(), "valuewalk": Values(posterior="valuewalk")}
    out = {}
    for name in POSTERIORS:
        began = time.perf_counter()
        post = fit(
            mdp,
            demo,
            parameterisation=spaces[name],
            seed=config.seed,
            **routes[name],
            **options,
            **sizes,
        )
        draws = np.asarray(post.samples["theta"])  # [chains, draws, N^2]: materialised
        out[name] = (post, draws, time.perf_counter() - began)
    return out


def run(config: JacobianConfig) -> JacobianResult:
    """Fit both posteriors and compare them cell by cell (see the module docstring)."""
    from experiments.benchmark import draw_moments

    size = config.size
    fits = _fits(config)
    moments, summary = {}, {"states": size * size + 1}
    for name, (post, draws, seconds) in fits.items():
        with warnings.catch_warnings():
            # a stuck chain has zero variance; its R-hat is reported, not warned about
            warnings.simplefilter("ignore", RuntimeWarning)
            diagnostics = post.diagnostics(warn=False)
            moments[name] = draw_moments(draws)
        summary |= {
            f"{name}_max_rhat": float(diagnostics.max_rhat),
            f"{name}_min_ess": float(diagnostics.min_ess_bulk),
            f"{name}_seconds": float(seconds),
        }
    stated, valuewalk = moments["stated"], moments["valuewalk"]
    mean_a, sd_a = stated["mean"], stated["sd"]
    mean_b, sd_b = valuewalk["mean"], valuewalk["sd"]
    difference = (mean_b - mean_a) / sd_a
    z = (mean_b - mean_a) / np.hypot(stated["mcse"], valuewalk["mcse"])
    summary["wasserstein"] = wasserstein_diagonal(mean_a, sd_a, mean_b, sd_b)
    summary["max_abs_mean_difference_sd"] = float(np.max(np.abs(difference)))
    summary["max_abs_mean_difference_z"] = float(np.max(np.abs(z)))
    cells = [
        {
            "row": cell // size,
            "column": cell % size,
            "stated_mean": float(mean_a[cell]),
            "stated_sd": float(sd_a[cell]),
            "valuewalk_mean": float(mean_b[cell]),
            "valuewalk_sd": float(sd_b[cell]),
            "mean_difference_sd": float(difference[cell]),
            "mean_difference_z": float(z[cell]),
            "sd_ratio": float(sd_b[cell] / sd_a[cell]),
        }
        for cell in range(size * size)
    ]
    return JacobianResult(size, cells, summary)


def write(result: JacobianResult, out_dir) -> list[Path]:
    """Write ``cells.csv``, ``summary.csv`` and ``jacobian.png`` (:func:`experiments.plots.
    jacobian_figure`) into ``out_dir``, atomically."""
    from experiments import plots

    out_dir = Path(out_dir)
    figure = plots.jacobian_figure(result.cells, result.size, result.summary["wasserstein"])
    return [
        write_csv(out_dir / "cells.csv", result.cells, CELL_COLUMNS),
        write_csv(out_dir / "summary.csv", [result.summary], SUMMARY_COLUMNS),
        plots.save_figure(figure, out_dir / "jacobian.png", dpi=130),
    ]


# -- the command's piece and report section -----------------------------------------------------

OUTPUTS = tuple(f"jacobian/{name}" for name in ("cells.csv", "summary.csv", "jacobian.png"))


def _posteriors_piece(command: Run) -> dict:
    result = run(config_from_sizes(JacobianConfig, command.sizes["jacobian"], command.seed))
    write(result, command.out / "jacobian")
    return {"wasserstein": round(result.summary["wasserstein"], 4)}


def pieces(sizes: dict) -> list[Piece]:
    """Both posteriors and their comparison, in one piece."""
    return [Piece("jacobian/posteriors", OUTPUTS, _posteriors_piece, sizes["jacobian"])]


SHOWS = (
    "with the change of variables' Jacobian `det(I − γP_π)` (the posterior stated by "
    "the prior, `RefractiveNUTS()`) and without it (ValueWalk's target, value-space "
    "NUTS): means, sds, the difference of the means in stated sds and the sds' ratio."
)


def section(out: Path, manifest: dict) -> list[str]:
    """The comparison's section of ``report.md``."""
    from experiments.section import done, not_run, run_line

    lines = ["## What dropping the Jacobian costs (value space)", ""]
    if not done(manifest, out, "jacobian/posteriors"):
        return lines + [not_run("jacobian"), ""]
    summary = read_csv(out / "jacobian/summary.csv")[0]
    ratios = [c["sd_ratio"] for c in read_csv(out / "jacobian/cells.csv")]
    return lines + [
        "![The stated posterior next to ValueWalk's, per cell](jacobian/jacobian.png)",
        "",
        f"**Shows:** on ValueWalk's task ({summary['states']} states) the reward posterior "
        + SHOWS,
        "",
        "**Paper:** not in the paper (it samples rewards; ValueWalk, Bajgar et al. 2024, "
        "samples values without the Jacobian).",
        "",
        f"**Here:** diagonal-Gaussian 2-Wasserstein distance {summary['wasserstein']:.2f} "
        "(reward units); the means differ by up to "
        f"{summary['max_abs_mean_difference_sd']:.2f} stated sds, "
        f"{summary['max_abs_mean_difference_z']:.1f} Monte Carlo standard errors (about 3 "
        "is what sampling noise alone reaches over a grid's cells); ValueWalk's sds are "
        f"{min(ratios):.2f}–{max(ratios):.2f} times the stated ones. R-hat "
        f"{summary['stated_max_rhat']:.3f} (stated) and {summary['valuewalk_max_rhat']:.3f}.",
        "",
        "Data: [cells.csv](jacobian/cells.csv), [summary.csv](jacobian/summary.csv). "
        + run_line(manifest, "jacobian/posteriors"),
        "",
    ]


EXPERIMENT = Experiment(
    name="jacobian",
    summary="the stated value-space posterior next to ValueWalk's, which drops the Jacobian",
    config=JacobianConfig,
    full={"size": 6, "num_warmup": 300, "num_samples": 1000},
    quick={"size": 3, "num_warmup": 200, "num_samples": 500},
    pieces=pieces,
    run=run,
    write=write,
    section=section,
)
"""The comparison's entry in :mod:`experiments.registry`."""
