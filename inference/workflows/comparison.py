"""Comparing hierarchical fits of trial-by-trial learners by PSIS-LOO, one block left out.

The unit left out is one participant's block: the block's own choices depend on each
other through learning, so a single trial cannot be left out on its own, while blocks
start afresh (:mod:`models.learners`). :func:`block_loo` runs ArviZ's PSIS-LOO on the
per-block log-likelihood of a fit (``log_likelihood["block"]``, ``[chains, draws,
participants, blocks]``, of :func:`inference.workflows.participants.fit_participants`)
and keeps the pointwise terms, so that every summary here is a function of them:

* :func:`elpd_summary`: elpd, its standard error and the Pareto k of a subset of
  blocks (a condition), ``elpd = sum_i elpd_i`` and ``se = sqrt(n var(elpd_i))``;
* :func:`stacking_weights`: Yao et al.'s (2018) stacking of the predictive
  distributions, the weights maximising ``sum_i log sum_k w_k exp(elpd_ik)`` on the
  simplex (ArviZ's optimisation, also on a subset of blocks);
* :func:`convergence`: the fit's worst R-hat, bulk ESS and divergences over the
  population-level sites, and whether they pass :data:`MAX_R_HAT`,
  :data:`MIN_ESS_BULK` and no divergence (an unconverged fit's elpd is not comparable);
* :func:`comparison_rows`: one row per model and group of blocks with all of these.
"""

from __future__ import annotations

import contextlib
import warnings
from typing import NamedTuple

import numpy as np

__all__ = [
    "MAX_R_HAT",
    "MIN_ESS_BULK",
    "PARETO_K_THRESHOLD",
    "COMPARISON_COLUMNS",
    "BlockLOO",
    "block_units",
    "block_loo",
    "elpd_summary",
    "stacking_weights",
    "convergence",
    "comparison_rows",
    "best_model",
]

#: a fit whose largest rank-normalised R-hat exceeds this is flagged unconverged
MAX_R_HAT = 1.01
#: ... and one whose smallest bulk ESS (over the population-level sites) is below this
MIN_ESS_BULK = 400
#: a block whose Pareto k exceeds this has an unreliable elpd term (Vehtari et al. 2024)
PARETO_K_THRESHOLD = 0.7

#: the columns of :func:`comparison_rows`
COMPARISON_COLUMNS = (
    "group",
    "model",
    "rank",
    "blocks",
    "elpd_nats",
    "se_nats",
    "elpd_diff_nats",
    "dse_nats",
    "p_loo",
    "stacking_weight_fraction",
    "max_pareto_k",
    "high_pareto_k_count",
    "max_r_hat",
    "min_ess_bulk",
    "divergences",
    "converged",
)


class BlockLOO(NamedTuple):
    """PSIS-LOO of one fit, pointwise over its blocks.

    Attributes:
        elpd_i: ``[N]`` each block's expected log predictive density, left out.
        p_i: ``[N]`` each block's effective number of parameters, ``lppd_i - elpd_i``.
        pareto_k: ``[N]`` each block's Pareto k.
        units: ``[N, 2]`` the ``(participant, block)`` of each term.
    """

    elpd_i: np.ndarray
    p_i: np.ndarray
    pareto_k: np.ndarray
    units: np.ndarray


def block_units(log_lik, valid=None) -> tuple[np.ndarray, np.ndarray]:
    """The real blocks of a ``[chains, draws, P, B]`` log-likelihood, flattened.

    Args:
        log_lik: ``[chains, draws, P, B]`` per-block log-likelihoods.
        valid: ``[P, B]`` bool, real blocks (default all); padding blocks, whose
            log-likelihood is 0 in every draw, are no data and are dropped.

    Returns:
        ``([chains, draws, N] float64, [N, 2] (participant, block))``, in row-major
        order of ``(participant, block)``.
    """
    log_lik = np.asarray(log_lik, dtype=float)
    if log_lik.ndim != 4:
        raise ValueError(f"log_lik must be [chains, draws, P, B], got shape {log_lik.shape}")
    valid = np.ones(log_lik.shape[2:], bool) if valid is None else np.asarray(valid, bool)
    if valid.shape != log_lik.shape[2:]:
        raise ValueError(f"valid must be [P, B] = {log_lik.shape[2:]}, got {valid.shape}")
    units = np.argwhere(valid)
    return log_lik[:, :, units[:, 0], units[:, 1]], units


@contextlib.contextmanager
def _quiet():
    # a block with a high Pareto k is reported in the table rather than warned about;
    # arviz_stats 1.3 reads DataTree.ds, which xarray has deprecated
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Estimated shape parameter of Pareto")
        warnings.filterwarnings("ignore", "DataTree.ds is deprecated", FutureWarning)
        yield


def block_loo(idata, valid=None) -> BlockLOO:
    """PSIS-LOO (``arviz_stats.loo``) of a fit, one participant's block left out.

    Args:
        idata: a DataTree with ``posterior`` (for the relative efficiency of the
            draws, as ArviZ computes it) and ``log_likelihood["block"]`` ``[chains,
            draws, P, B]``.
        valid: ``[P, B]`` real blocks (default all; ``trials.block_valid``).
    """
    import arviz as az
    from arviz_stats import loo
    from scipy.special import logsumexp

    log_lik, units = block_units(idata["log_likelihood"]["block"].values, valid)
    posterior = {k: np.asarray(v.values) for k, v in idata["posterior"].data_vars.items()}
    tree = az.from_dict(
        {"posterior": posterior, "log_likelihood": {"block": log_lik}},
        dims={"block": ["unit"]},
    )
    draws = log_lik.shape[0] * log_lik.shape[1]
    flat = log_lik.reshape(draws, -1)
    lppd_i = logsumexp(flat, axis=0) - np.log(draws)
    try:
        with _quiet():
            result = loo(tree, pointwise=True, var_name="block")
    except ValueError as error:
        # PSIS cannot fit a Pareto tail to identical values: draws that did not move
        # (a stuck chain). The plain importance-sampling estimate is then returned
        # with every Pareto k infinite, so that every table flags the fit
        if "tail values are the same" not in str(error):
            raise
        elpd_i = -(logsumexp(-flat, axis=0) - np.log(draws))
        return BlockLOO(elpd_i, lppd_i - elpd_i, np.full(elpd_i.shape, np.inf), units)
    elpd_i = np.asarray(result.elpd_i.values, dtype=float).ravel()
    pareto_k = np.asarray(result.pareto_k.values, dtype=float).ravel()
    return BlockLOO(elpd_i, lppd_i - elpd_i, pareto_k, units)


def elpd_summary(loo: BlockLOO, mask=None) -> dict:
    """elpd, se, effective parameters and Pareto k of the blocks in ``mask``.

    Args:
        loo: :func:`block_loo` of a fit.
        mask: ``[N]`` bool, the blocks summed (default all).

    Returns:
        ``{blocks, elpd_nats, se_nats, p_loo, max_pareto_k, high_pareto_k_count}``:
        ``elpd = sum_i elpd_i``, ``se = sqrt(n var(elpd_i))`` (the sample variance,
        ``ddof = 1``), ``p_loo = sum_i p_i``, and the count of Pareto k above
        :data:`PARETO_K_THRESHOLD`.
    """
    mask = np.ones(len(loo.elpd_i), bool) if mask is None else np.asarray(mask, bool)
    terms = loo.elpd_i[mask]
    if terms.size == 0:
        raise ValueError("elpd_summary: the mask selects no block")
    k = loo.pareto_k[mask]
    return {
        "blocks": int(terms.size),
        "elpd_nats": float(terms.sum()),
        "se_nats": float(np.sqrt(terms.size * np.var(terms, ddof=1))) if terms.size > 1 else 0.0,
        "p_loo": float(loo.p_i[mask].sum()),
        "max_pareto_k": float(np.max(k)),
        "high_pareto_k_count": int(np.sum(k > PARETO_K_THRESHOLD)),
    }


def stacking_weights(elpd_i) -> np.ndarray:
    """Stacking weights of ``K`` models from their pointwise elpd.

    Maximises ``sum_i log(sum_k w_k exp(elpd_ik))`` over the simplex (Yao, Vehtari,
    Simpson & Gelman 2018) by SLSQP from equal weights, as ``arviz_stats.compare``
    does; each column is shifted by the row's maximum first (a constant per row does
    not move the optimum), so that ``exp`` of a large negative elpd does not underflow.

    Args:
        elpd_i: ``[N, K]`` each model's elpd of each left-out block.

    Returns:
        ``[K]`` weights, non-negative, summing to 1.
    """
    from scipy.optimize import Bounds, LinearConstraint, minimize

    elpd_i = np.asarray(elpd_i, dtype=float)
    if elpd_i.ndim != 2 or elpd_i.shape[1] < 1:
        raise ValueError(f"elpd_i must be [N, K], got shape {elpd_i.shape}")
    num_models = elpd_i.shape[1]
    if num_models == 1:
        return np.ones(1)
    density = np.exp(elpd_i - elpd_i.max(axis=1, keepdims=True))  # [N, K]

    def negative_score(w):
        return -np.sum(np.log(density @ w))

    def gradient(w):
        return -np.sum(density / (density @ w)[:, None], axis=0)

    found = minimize(
        negative_score,
        np.full(num_models, 1.0 / num_models),
        jac=gradient,
        bounds=Bounds(np.zeros(num_models), np.ones(num_models)),
        constraints=LinearConstraint(np.ones(num_models), 1.0, 1.0),
    )
    weights = np.clip(found.x, 0.0, None)
    return weights / weights.sum()


def convergence(idata, var_names) -> dict:
    """The fit's worst convergence numbers over ``var_names`` and whether they pass.

    Args:
        idata: DataTree with ``posterior`` and ``sample_stats`` (``diverging``).
        var_names: the population-level sites (``ParticipantsFit.population``).

    Returns:
        ``{max_r_hat, min_ess_bulk, divergences, converged}``: rank-normalised R-hat
        (NaN with one chain), bulk ESS, divergent transitions after warm-up, and
        ``converged`` when R-hat <= :data:`MAX_R_HAT` (or one chain), ESS >=
        :data:`MIN_ESS_BULK` and no divergence.
    """
    from inference.results.diagnostics import diagnose

    with _quiet():
        found = diagnose(idata, var_names, warn=False)
    r_hat_ok = found.num_chains == 1 or found.max_rhat <= MAX_R_HAT
    return {
        "max_r_hat": float(found.max_rhat),
        "min_ess_bulk": float(found.min_ess_bulk),
        "divergences": int(found.num_divergences),
        "converged": bool(
            r_hat_ok and found.min_ess_bulk >= MIN_ESS_BULK and found.num_divergences == 0
        ),
    }


def comparison_rows(loos: dict, groups=None, *, flags: dict) -> list[dict]:
    """One row per group of blocks and model: elpd, se, differences, stacking weights,
    and the model's convergence.

    Args:
        loos: ``{model: BlockLOO}``, every model fitted to the same blocks (the same
            ``units``).
        groups: ``[N]`` a label per block (a condition); rows for ``"all"`` and for
            each label in order of first appearance (default: ``"all"`` only). No label
            may be ``"all"`` itself.
        flags: ``{model: convergence(idata, fit.population)}`` for every model, copied
            into its rows: a comparison of fits that did not converge says so.

    Returns:
        dicts with the keys of :data:`COMPARISON_COLUMNS`, within each group best
        first (rank 0): ``elpd_diff`` is the model's elpd less the group's best, and
        ``dse = sqrt(n var(elpd_i - elpd_best_i))``.
    """
    names = list(loos)
    if not names:
        raise ValueError("comparison_rows needs at least one model")
    units = loos[names[0]].units
    for name in names[1:]:
        if not np.array_equal(loos[name].units, units):
            raise ValueError(f"model {name!r} was fitted to other blocks than {names[0]!r}")
    labels = np.full(len(units), "all", dtype=object) if groups is None else np.asarray(groups)
    if labels.shape != (len(units),):
        raise ValueError(f"groups must have one label per block ({len(units)}), got {labels.shape}")
    if groups is not None and any(label == "all" for label in labels.tolist()):
        raise ValueError(
            "groups may not be labelled 'all', the name of the rows over every block: "
            "rename that condition"
        )
    missing = [name for name in names if name not in (flags or {})]
    if missing:
        raise ValueError(
            f"flags must give every model's convergence(idata, fit.population); missing {missing}"
        )
    elpd_i = np.stack([loos[name].elpd_i for name in names], axis=1)  # [N, K]
    rows = []
    for group in ["all"] + [g for g in dict.fromkeys(labels.tolist()) if g != "all"]:
        mask = np.ones(len(units), bool) if group == "all" else labels == group
        summaries = [elpd_summary(loos[name], mask) for name in names]
        weights = stacking_weights(elpd_i[mask])
        order = np.argsort([-s["elpd_nats"] for s in summaries], kind="stable")
        best = elpd_i[mask][:, order[0]]
        for rank, k in enumerate(order):
            diff = elpd_i[mask][:, k] - best
            dse = float(np.sqrt(diff.size * np.var(diff, ddof=1))) if diff.size > 1 else 0.0
            rows.append(
                {
                    "group": group,
                    "model": names[k],
                    "rank": rank,
                    **summaries[k],
                    "elpd_diff_nats": float(diff.sum()),
                    "dse_nats": dse,
                    "stacking_weight_fraction": float(weights[k]),
                    **flags[names[k]],
                }
            )
    return rows


def best_model(rows: list[dict], group: str = "all") -> str:
    """The model of rank 0 in ``group`` of :func:`comparison_rows`."""
    for row in rows:
        if row["group"] == group and row["rank"] == 0:
            return row["model"]
    raise ValueError(f"no row of group {group!r}")
