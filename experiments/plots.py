"""The plots that the experiments and the notebooks share (matplotlib).

Building blocks draw on a given ``Axes``:

* :func:`grid_heatmap` -- a value per cell of an ``N x N`` gridworld (state
  ``row * N + col``, row 0 at the top), with a colour bar;
* :func:`policy_arrows` -- one arrow per cell for the action of a policy over the
  gridworld actions ``("stay", "down", "right", "up", "left")`` (a dot for "stay");
* :func:`lambda_sweep_bars` -- grouped bars of a proportion per ``lambda`` with
  interval whiskers (the light-box figure);
* :func:`interval_curve` -- a curve with a shaded interval band (Fig. 5);
* :func:`simplex_scatter` -- draws of ``(lambda_A, lambda_E, lambda_G)`` on the simplex;
* :func:`simplex_heatmap` -- a value at each point of a grid on that simplex.

Whole figures return a ``matplotlib.figure.Figure`` (shown inline in a notebook):
:func:`reward_policy_figure`, :func:`trace_rank_figure`, :func:`light_box_figure`,
:func:`recognition_errors_figure`, :func:`fit_weights_figure` and
:func:`benchmark_figure`. :func:`save_figure` writes one as PNG atomically and
closes it.

Nothing here chooses a matplotlib backend: the command line picks ``Agg``, a
notebook keeps its inline one.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from experiments.intervals import wilson_interval

__all__ = [
    "GRID_MOVES",
    "TEACHER_COLOURS",
    "save_figure",
    "grid_heatmap",
    "policy_arrows",
    "reward_policy_figure",
    "jacobian_figure",
    "rank_normalise",
    "trace_rank_figure",
    "lambda_sweep_bars",
    "interval_curve",
    "simplex_scatter",
    "simplex_grid",
    "simplex_heatmap",
    "light_box_figure",
    "recognition_errors_figure",
    "fit_weights_figure",
    "benchmark_figure",
]

GRID_MOVES = {"stay": (0, 0), "down": (0, 1), "right": (1, 0), "up": (0, -1), "left": (-1, 0)}
"""``(d_col, d_row)`` of each gridworld action, in image coordinates (row 0 at the top)."""
TEACHER_COLOURS = {"unrestricted": "#1f77b4", "restricted": "#d62728"}
TEACHER_NAMES = {
    "unrestricted": "hands free (unrestricted)",
    "restricted": "hands occupied (restricted)",
}


def _pyplot():
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, dpi: int = 120) -> Path:
    """Write ``fig`` as a PNG to ``path`` atomically (temp file, then rename); close it.

    ``bbox_inches="tight"`` keeps every label, title and legend inside the image.
    """
    from experiments.files import atomic_write_bytes

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    _pyplot().close(fig)
    return atomic_write_bytes(path, buffer.getvalue())


# -- gridworlds -----------------------------------------------------------------------------------


def _grid(values, size: int) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.shape[0] < size * size:
        raise ValueError(
            f"need one value per cell ([S] with S >= {size * size} for a {size}x{size} grid), "
            f"got shape {values.shape}"
        )
    return values[: size * size].reshape(size, size)  # an extra absorbing state is not drawn


def grid_heatmap(
    ax,
    values,
    size: int,
    *,
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
    label: str | None = None,
    title: str | None = None,
    annotate: bool | None = None,
    fmt: str = "{:.2f}",
):
    """A value per gridworld cell as an image with a colour bar.

    Args:
        ax: the axes.
        values: ``[S]`` values, ``S >= N^2`` (state ``row * N + col``; states past
            ``N^2``, e.g. an absorbing one, are not drawn).
        size: ``N``.
        cmap, vmin, vmax: the colour map and its range.
        label: the colour bar's label.
        title: the axes title.
        annotate: write each value in its cell (default: when ``N <= 6``).
        fmt: format of the written values.

    Returns:
        the ``AxesImage``.
    """
    grid = _grid(values, size)
    image = ax.imshow(grid, cmap=cmap, vmin=vmin, vmax=vmax, origin="upper")
    colourbar = ax.figure.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    if label:
        colourbar.set_label(label)
    ticks = np.arange(size)
    step = max(1, size // 8)
    ax.set_xticks(ticks[::step])
    ax.set_yticks(ticks[::step])
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    if title:
        ax.set_title(title)
    if annotate if annotate is not None else size <= 6:
        for row in range(size):
            for col in range(size):
                value = grid[row, col]
                red, green, blue, _ = image.cmap(image.norm(value))
                light = 0.299 * red + 0.587 * green + 0.114 * blue > 0.5  # perceived brightness
                ax.text(
                    col,
                    row + 0.32,
                    fmt.format(value),
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="black" if light else "white",
                )
    return image


def policy_arrows(
    ax,
    actions,
    size: int,
    *,
    action_labels=("stay", "down", "right", "up", "left"),
    strength=None,
    color: str = "white",
    edgecolor: str = "black",
):
    """One arrow per cell pointing where the policy's action moves (a dot for "stay").

    Args:
        ax: axes showing the grid in image coordinates (as :func:`grid_heatmap` draws).
        actions: ``[S]`` action index per state (``S >= N^2``).
        size: ``N``.
        action_labels: the labels of the action indices (the gridworld's by default).
        strength: optional ``[S]`` values in ``[0, 1]`` (e.g. the action's probability)
            that scale each arrow's length.
        color, edgecolor: arrow fill and outline.
    """
    actions = np.asarray(actions)
    grid = _grid(actions, size).astype(int)
    moves = np.array([GRID_MOVES[label] for label in action_labels], dtype=float)
    rows, cols = np.divmod(np.arange(size * size), size)
    d = moves[grid.ravel()]
    scale = np.ones(size * size) if strength is None else _grid(strength, size).ravel()
    scale = 0.25 + 0.45 * np.clip(scale, 0.0, 1.0)
    moving = np.any(d != 0, axis=1)
    for i in np.flatnonzero(moving):
        dx, dy = d[i] * scale[i]
        ax.annotate(
            "",
            xy=(cols[i] + 0.5 * dx, rows[i] - 0.12 + 0.5 * dy),
            xytext=(cols[i] - 0.5 * dx, rows[i] - 0.12 - 0.5 * dy),
            arrowprops={
                "arrowstyle": "simple,head_width=0.7,head_length=0.6,tail_width=0.25",
                "facecolor": color,
                "edgecolor": edgecolor,
                "linewidth": 0.6,
            },
        )
    if np.any(~moving):
        ax.scatter(
            cols[~moving],
            rows[~moving] - 0.12,
            s=40 * scale[~moving],
            color=color,
            edgecolors=edgecolor,
            linewidths=0.6,
            zorder=3,
        )
    ax.set_xlim(-0.5, size - 0.5)
    ax.set_ylim(size - 0.5, -0.5)


def reward_policy_figure(
    size: int,
    mean,
    sd,
    policy,
    *,
    true_reward=None,
    true_policy=None,
    suptitle: str | None = None,
):
    """Posterior mean and sd of a gridworld reward, with the resulting policy as arrows.

    Args:
        size: ``N``.
        mean, sd: ``[S]`` posterior mean and standard deviation of the reward.
        policy: ``[S]`` actions of the learned policy (drawn on the mean panel).
        true_reward, true_policy: optional ``[S]`` ground truth, drawn as a third panel.
        suptitle: the figure title.
    """
    plt = _pyplot()
    panels = 3 if true_reward is not None else 2
    fig, axes = plt.subplots(1, panels, figsize=(4.6 * panels, 4.4))
    grid_heatmap(axes[0], mean, size, cmap="viridis", label="reward", title="posterior mean")
    policy_arrows(axes[0], policy, size)
    grid_heatmap(axes[1], sd, size, cmap="magma", vmin=0.0, label="reward sd", title="posterior sd")
    if true_reward is not None:
        grid_heatmap(axes[2], true_reward, size, cmap="viridis", label="reward", title="truth")
        if true_policy is not None:
            policy_arrows(axes[2], true_policy, size)
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    return fig


def jacobian_figure(cells: list[dict], size: int, wasserstein: float):
    """The stated posterior and ValueWalk's per cell: means (top), sds (bottom), differences.

    Args:
        cells: the rows of :func:`experiments.jacobian.run` (keys ``stated_mean``,
            ``stated_sd``, ``valuewalk_mean``, ``valuewalk_sd``, ``mean_difference_sd``,
            ``sd_ratio``), in cell order.
        size: the grid's side ``N``.
        wasserstein: the two posteriors' diagonal-Gaussian 2-Wasserstein distance (title).
    """
    plt = _pyplot()

    def column(name):
        return np.array([cell[name] for cell in cells], dtype=float)

    means = np.concatenate([column("stated_mean"), column("valuewalk_mean")])
    top_sd = float(max(column("stated_sd").max(), column("valuewalk_sd").max()))
    bound = float(np.max(np.abs(column("mean_difference_sd"))))
    log_ratio = np.log2(column("sd_ratio"))
    spread = float(np.max(np.abs(log_ratio)))
    titles = {"stated": "stated posterior", "valuewalk": "ValueWalk's (no Jacobian)"}
    fig, axes = plt.subplots(2, 3, figsize=(14.0, 8.6))
    for i, (name, title) in enumerate(titles.items()):
        grid_heatmap(
            axes[0, i],
            column(f"{name}_mean"),
            size,
            vmin=float(means.min()),
            vmax=float(means.max()),
            label="reward, posterior mean",
            title=f"{title}: mean",
        )
        grid_heatmap(
            axes[1, i],
            column(f"{name}_sd"),
            size,
            cmap="magma",
            vmin=0.0,
            vmax=top_sd,
            label="reward, posterior sd",
            title=f"{title}: sd",
        )
    grid_heatmap(
        axes[0, 2],
        column("mean_difference_sd"),
        size,
        cmap="RdBu_r",
        vmin=-bound,
        vmax=bound,
        label="ValueWalk's mean − stated mean (stated sds)",
        title="difference of the means",
    )
    grid_heatmap(
        axes[1, 2],
        log_ratio,
        size,
        cmap="PuOr_r",
        vmin=-spread,
        vmax=spread,
        label="log2(ValueWalk's sd / stated sd)",
        title="ratio of the sds",
    )
    fig.suptitle(
        f"ValueWalk's task, {size * size + 1} states: the reward posterior with and without "
        f"the Jacobian (diagonal-Gaussian W2 = {wasserstein:.2f})"
    )
    fig.tight_layout()
    return fig


# -- MCMC -----------------------------------------------------------------------------------------


def rank_normalise(draws, seed: int = 0) -> np.ndarray:
    """Ranks ``[C, D]`` (0-based) of ``[C, D]`` draws among all of them pooled.

    Ties are broken at random (seeded): a lattice sampler such as PolicyWalk repeats
    values, and random tie-breaking keeps the ranks of agreeing chains uniform
    instead of piling them on the tied values.
    """
    draws = np.asarray(draws, dtype=float)
    flat = draws.ravel()
    jitter = np.random.default_rng(seed).random(flat.shape)
    order = np.lexsort((jitter, flat))  # by value, ties by the random key
    ranks = np.empty(flat.shape)
    ranks[order] = np.arange(flat.size)
    return ranks.reshape(draws.shape)


def trace_rank_figure(draws, labels, *, title: str | None = None, num_bins: int = 20):
    """Trace plots and rank plots, one row per scalar, one colour per chain.

    A rank plot histograms, for each chain, the ranks of its draws among all chains'
    pooled draws: chains that sample the same distribution give flat histograms
    around the dashed line (the uniform expectation); a chain stuck in one region
    shows up as a histogram piled at one end.

    Args:
        draws: ``[C, D, K]`` draws of ``K`` scalars (``C`` chains of ``D`` draws).
        labels: ``K`` names.
        title: the figure title.
        num_bins: rank histogram bins.
    """
    draws = np.asarray(draws, dtype=float)
    if draws.ndim == 2:
        draws = draws[..., None]
    if draws.ndim != 3 or draws.shape[-1] != len(labels):
        raise ValueError(f"draws must be [C, D, K] with K = len(labels), got {draws.shape}")
    num_chains, num_draws, num_vars = draws.shape
    plt = _pyplot()
    fig, axes = plt.subplots(
        num_vars, 2, figsize=(10, 1.9 * num_vars + 0.6), squeeze=False, sharex="col"
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    edges = np.linspace(0, num_chains * num_draws, num_bins + 1)
    expected = num_draws / num_bins
    for k, label in enumerate(labels):
        ranks = rank_normalise(draws[:, :, k])
        for c in range(num_chains):
            colour = colours[c % len(colours)]
            axes[k, 0].plot(draws[c, :, k], lw=0.6, color=colour, alpha=0.8, label=f"chain {c}")
            counts, _ = np.histogram(ranks[c], bins=edges)
            axes[k, 1].stairs(counts, edges, color=colour, lw=1.2, baseline=None)
        axes[k, 0].set_ylabel(label)
        axes[k, 1].axhline(expected, color="grey", ls="--", lw=0.8)
        axes[k, 1].set_ylim(0, max(2.2 * expected, axes[k, 1].get_ylim()[1]))
        axes[k, 1].set_ylabel("draws per bin")
    axes[0, 0].set_title("trace")
    axes[0, 1].set_title("rank plot (flat = chains agree)")
    axes[-1, 0].set_xlabel("draw")
    axes[-1, 1].set_xlabel("rank among all chains' draws")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.suptitle(title or "Trace and rank plots")
    fig.tight_layout()
    fig.legend(handles, names, loc="upper right", fontsize=8, ncols=min(num_chains, 4))
    return fig


# -- bars and curves ------------------------------------------------------------------------------


def lambda_sweep_bars(
    ax,
    lambdas,
    series,
    *,
    xlabel: str,
    ylabel: str | None = None,
    title: str | None = None,
    reference: float | None = 0.5,
):
    """Grouped bars of a proportion per ``lambda`` value, with interval whiskers.

    Args:
        ax: the axes.
        lambdas: ``[L]`` the swept weights (tick labels).
        series: a list of dicts, one per group member: ``label``, ``color``,
            ``value`` ``[L]`` and optional ``low``, ``high`` ``[L]`` interval bounds.
        xlabel, ylabel, title: the labels.
        reference: a dashed horizontal line (e.g. 0.5, the majority), or ``None``.
    """
    lambdas = np.asarray(lambdas, dtype=float)
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(lambdas))
    for k, s in enumerate(series):
        value = np.asarray(s["value"], dtype=float)
        err = None
        if s.get("low") is not None:
            err = np.array(
                [value - np.asarray(s["low"], float), np.asarray(s["high"], float) - value]
            )
        ax.bar(
            x + (k - 0.5 * (len(series) - 1)) * width,
            value,
            width,
            color=s["color"],
            label=s["label"],
            yerr=err,
            capsize=2,
            error_kw={"elinewidth": 0.8},
        )
    ax.set_xticks(x, [f"{v:.1f}" for v in lambdas])
    if reference is not None:
        ax.axhline(reference, color="grey", lw=0.8, ls="--")
    ax.set_ylim(0, 1.05)
    ax.set_xlabel(xlabel)
    if ylabel:
        ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)


def interval_curve(
    ax,
    x,
    mean,
    low,
    high,
    *,
    label: str,
    band_label: str | None = "95% interval",
    color: str = "tab:blue",
    marker: str = "o",
):
    """A curve with a shaded interval band.

    Args:
        ax: the axes.
        x, mean, low, high: ``[n]`` abscissae, the curve and its interval bounds.
        label, band_label: legend entries of the curve and the band.
        color, marker: the style.
    """
    ax.fill_between(x, low, high, color=color, alpha=0.25, linewidth=0, label=band_label)
    ax.plot(x, mean, marker=marker, ls="-", color=color, label=label)


def simplex_scatter(ax, weights, labels=(r"$\lambda_A$", r"$\lambda_E$", r"$\lambda_G$")):
    """Draws ``[D, 3]`` of a point on the simplex, in barycentric coordinates.

    The corners are ``labels`` = 1; the star is the mean.
    """
    weights = np.asarray(weights, dtype=float)
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, np.sqrt(3) / 2]])
    xy = weights @ corners
    ax.plot(*np.vstack([corners, corners[:1]]).T, color="black", lw=1)
    ax.scatter(xy[:, 0], xy[:, 1], s=3, alpha=0.25, color="#08519c")
    mean = weights.mean(axis=0) @ corners
    ax.plot(*mean, marker="*", ms=14, color="#e6550d", ls="none", label="posterior mean")
    for (cx, cy), name, dy in zip(corners, labels, (-0.07, -0.07, 0.03)):
        ax.text(cx, cy + dy, f"{name} = 1", ha="center", fontsize=10)
    ax.set_xlim(-0.12, 1.12)
    ax.set_ylim(-0.12, 0.97)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.legend(fontsize=8, loc="upper left")


def simplex_grid(step: float = 0.05) -> np.ndarray:
    """``[P, 3]`` weight triples on the simplex with coordinates that are multiples of
    ``step`` (``1 / step`` must be an integer): ``(n + 1)(n + 2) / 2`` points."""
    n = round(1.0 / step)
    if n < 1 or not np.isclose(n * step, 1.0):
        raise ValueError(f"1 / step must be a positive integer, got step = {step}")
    points = [(i, j, n - i - j) for i in range(n + 1) for j in range(n + 1 - i)]
    return np.array(points, dtype=float) / n


def simplex_heatmap(
    ax,
    weights,
    values,
    *,
    labels=(r"$\lambda_A$", r"$\lambda_E$", r"$\lambda_G$"),
    cmap: str = "RdBu_r",
    vmin: float = 0.0,
    vmax: float = 1.0,
    label: str | None = None,
    title: str | None = None,
):
    """A value at each point of a grid on the simplex, interpolated between the points.

    Args:
        ax: the axes.
        weights: ``[P, 3]`` points (e.g. :func:`simplex_grid`).
        values: ``[P]`` the value at each.
        labels: the corner names (``label = 1`` at each corner).
        cmap, vmin, vmax: the colour map and its range.
        label: the colour bar's label.
        title: the axes title.
    """
    import matplotlib.tri as mtri

    weights = np.asarray(weights, dtype=float)
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, np.sqrt(3) / 2]])
    xy = weights @ corners
    mesh = ax.tripcolor(
        mtri.Triangulation(xy[:, 0], xy[:, 1]),
        np.asarray(values, dtype=float),
        shading="gouraud",
        cmap=cmap,
        vmin=vmin,
        vmax=vmax,
    )
    ax.plot(*np.vstack([corners, corners[:1]]).T, color="black", lw=1)
    for (cx, cy), name, dy in zip(corners, labels, (-0.07, -0.07, 0.03)):
        ax.text(cx, cy + dy, f"{name} = 1", ha="center", fontsize=10)
    colourbar = ax.figure.colorbar(mesh, ax=ax, fraction=0.046, pad=0.02)
    if label:
        colourbar.set_label(label)
    ax.set_xlim(-0.12, 1.12)
    ax.set_ylim(-0.12, 0.97)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title)
    return mesh


# -- the experiments' figures ---------------------------------------------------------------------


def light_box_figure(rows: list[dict]):
    """Fig. 2: the fraction of runs using the head per ``lambda``, both panels and teachers.

    Args:
        rows: the rows of :func:`experiments.light_box.run` (keys ``panel, lambda,
            teacher, runs, p_head_fraction, ci_low_fraction, ci_high_fraction``).
    """
    plt = _pyplot()
    titles = {
        "effect": r"$\lambda_A = 0$, $\lambda_G = 1 - \lambda_E$",
        "goal": r"$\lambda_E = 0$, $\lambda_A = 1 - \lambda_G$",
    }
    xlabels = {
        "effect": r"$\lambda_E$ (weight on replicating the effect)",
        "goal": r"$\lambda_G$ (weight on the inferred goal)",
    }
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), sharey=True)
    for ax, panel in zip(axes, ("effect", "goal")):
        series, lambdas = [], None
        for teacher in ("unrestricted", "restricted"):
            sel = sorted(
                (r for r in rows if r["panel"] == panel and r["teacher"] == teacher),
                key=lambda r: r["lambda"],
            )
            lambdas = [r["lambda"] for r in sel]
            series.append(
                {
                    "label": TEACHER_NAMES[teacher],
                    "color": TEACHER_COLOURS[teacher],
                    "value": [r["p_head_fraction"] for r in sel],
                    "low": [r["ci_low_fraction"] for r in sel],
                    "high": [r["ci_high_fraction"] for r in sel],
                }
            )
        lambda_sweep_bars(ax, lambdas, series, xlabel=xlabels[panel], title=titles[panel])
    axes[0].set_ylabel("fraction of runs using the head (imitation)")
    axes[1].legend(loc="upper left", fontsize=9)
    fig.suptitle(
        f"Light box: imitation vs emulation ({rows[0]['runs']} runs per bar; 95% Wilson CI)"
    )
    fig.tight_layout()
    return fig


def recognition_errors_figure(rows: list[dict]):
    """Fig. 5: mean policy error and its 95% interval against the recognition error rate.

    Args:
        rows: the rows of :func:`experiments.recognition_errors.run` (keys
            ``error_rate_fraction, trials, mean_policy_error_percent, ci_low_percent,
            ci_high_percent``).
    """
    plt = _pyplot()
    rate = 100.0 * np.array([row["error_rate_fraction"] for row in rows])
    mean = np.array([row["mean_policy_error_percent"] for row in rows])
    low = np.array([row["ci_low_percent"] for row in rows])
    high = np.array([row["ci_high_percent"] for row in rows])
    fig, ax = plt.subplots(figsize=(6.0, 4.0), dpi=150)
    ax.axvspan(10, 15, color="0.93", zorder=0, label="robot's recogniser (10–15%)")
    interval_curve(
        ax, rate, mean, low, high, label=f"mean of {rows[0]['trials']} trials", band_label="95% CI"
    )
    ax.set_xlabel("action-recognition error rate (%)")
    ax.set_ylabel("wrong actions in learned policy (% of 15 states)")
    ax.set_title("Recycling game: learned policy vs recognition errors")
    ax.set_xlim(rate.min() - 1, rate.max() + 1)
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    return fig


def fit_weights_figure(result):
    """Predictive vs observed head use, the ``lambda`` posterior on the simplex, and the
    choice temperature's posterior.

    Args:
        result: a :class:`experiments.fit_weights.WeightFit`.
    """
    plt = _pyplot()
    rows = result.rows
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), gridspec_kw={"width_ratios": [1, 1.1, 1]})

    ax = axes[0]
    x = np.arange(len(rows))
    pred = np.array([r["predicted_p_head_fraction"] for r in rows])
    low = [r["ci_low_fraction"] for r in rows]
    err = np.array([pred - low, [r["ci_high_fraction"] for r in rows] - pred])
    ax.bar(x, pred, 0.5, color="#9ecae1", label="posterior predictive (95% interval)")
    ax.errorbar(x, pred, yerr=err, fmt="none", ecolor="#08519c", capsize=5)
    p_low = np.quantile(result.samples["p_head"], 0.025, axis=0)
    p_high = np.quantile(result.samples["p_head"], 0.975, axis=0)
    ax.vlines(x + 0.08, p_low, p_high, color="#6a51a3", lw=3, label=r"$p_{head}$ 95% interval")
    obs = np.array([r["observed_p_head_fraction"] for r in rows])
    o_low, o_high = wilson_interval([r["head"] for r in rows], [r["trials"] for r in rows])
    ax.errorbar(
        x - 0.12,
        obs,
        yerr=[obs - o_low, o_high - obs],
        fmt="o",
        color="black",
        capsize=4,
        label="observed (95% Wilson)",
    )
    ax.set_xticks(
        x, [f"{r['condition'].replace('_', ' ')}\n{r['head']}/{r['trials']}" for r in rows]
    )
    ax.set_ylim(0, 1)
    ax.set_ylabel("proportion using the head")
    ax.set_title("Head use: data vs fitted model")
    ax.legend(fontsize=8, loc="upper right")

    simplex_scatter(axes[1], result.samples["lambda"])
    axes[1].set_title(r"Posterior of $\lambda$ on the simplex")

    ax = axes[2]
    if "choice_temperature" in result.samples:
        temperature = result.samples["choice_temperature"]
        bins = np.geomspace(temperature.min(), temperature.max(), 40)
        ax.hist(temperature, bins=bins, color="#9ecae1", edgecolor="#08519c")
        ax.set_xscale("log")
        ax.set_xlabel("choice temperature (units of the normalised utilities)")
        ax.set_ylabel("posterior draws")
        ax.set_title("Posterior of the choice temperature")
    else:
        ax.axis("off")
        ax.set_title("choice temperature fixed")
    fig.tight_layout()
    return fig


def _number(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def benchmark_figure(rows: list[dict]):
    """Wall time and seconds per effective sample against the number of states.

    Args:
        rows: benchmark rows (keys ``states``, ``kernel`` or ``method``, ``wall_s``,
            ``s_per_ess``; values may be strings as read from ``benchmark.csv``;
            non-numeric cells such as ``"skipped"`` are left out).
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    key = "kernel" if rows and "kernel" in rows[0] else "method"
    methods = list(dict.fromkeys(r[key] for r in rows))
    for method in methods:
        sel = sorted((r for r in rows if r[key] == method), key=lambda r: int(r["states"]))
        states = np.array([int(r["states"]) for r in sel])
        for ax, column in zip(axes, ("wall_s", "s_per_ess")):
            values = np.array([_number(r[column]) for r in sel])
            keep = np.isfinite(values)
            ax.plot(states[keep], values[keep], marker="o", label=method)
    from matplotlib.ticker import FuncFormatter, NullFormatter

    plain = FuncFormatter(lambda value, _: f"{value:g}")  # 0.1 and 6, not 10^-1 or 6x10^0

    all_states = sorted({int(r["states"]) for r in rows})
    for ax, ylabel, title in zip(
        axes,
        ("wall time (s, compilation included)", "seconds per effective sample"),
        ("Time of one fit", "Cost per effective sample (min bulk ESS)"),
    ):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(all_states, [str(n) for n in all_states])
        ax.xaxis.set_minor_formatter(NullFormatter())
        low, high = ax.get_ylim()
        ax.yaxis.set_major_formatter(plain)
        # within one decade there is at most one major tick: label the minor ones too
        ax.yaxis.set_minor_formatter(plain if high < 10 * low else NullFormatter())
        ax.set_xlabel("states of the gridworld")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
