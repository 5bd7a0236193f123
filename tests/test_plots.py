"""The shared plotting module: arrows point the right way, ranks are ranks, PNGs are whole."""

from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from experiments import plots  # noqa: E402
from models.worlds.gridworld import ACTIONS  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _arrows(ax):
    """``[(tail_xy, head_xy)]`` of the arrows ``policy_arrows`` drew."""
    return [(np.array(a.xyann), np.array(a.xy)) for a in ax.texts if hasattr(a, "xyann")]


def test_policy_arrows_point_where_each_action_moves():
    size = 3
    fig, ax = plt.subplots()
    plots.grid_heatmap(ax, np.zeros(size * size), size)
    # cell 4 is the centre (row 1, col 1); one action per cell in ACTIONS order, then stays
    actions = np.zeros(size * size, dtype=int)
    cells = {"down": 0, "right": 1, "up": 2, "left": 3}
    for name, cell in cells.items():
        actions[cell] = ACTIONS.index(name)
    plots.policy_arrows(ax, actions, size)
    arrows = _arrows(ax)
    assert len(arrows) == 4
    direction = {name: head - tail for (tail, head), name in zip(arrows, cells)}
    # image coordinates: x = column to the right, y = row downwards
    assert direction["down"][1] > 0 and direction["down"][0] == 0
    assert direction["up"][1] < 0 and direction["up"][0] == 0
    assert direction["right"][0] > 0 and direction["right"][1] == 0
    assert direction["left"][0] < 0 and direction["left"][1] == 0
    for (tail, head), (name, cell) in zip(arrows, cells.items()):
        row, col = divmod(cell, size)
        assert np.allclose((tail + head) / 2, (col, row - 0.12))  # centred on its cell
    assert len(ax.collections[-1].get_offsets()) == size * size - 4  # dots for "stay"
    # the image keeps row 0 at the top
    assert ax.get_ylim()[0] > ax.get_ylim()[1]


def test_grid_plots_reject_values_that_do_not_fill_the_grid():
    fig, ax = plt.subplots()
    with pytest.raises(ValueError, match="one value per cell"):
        plots.grid_heatmap(ax, np.zeros(8), 3)
    with pytest.raises(ValueError, match="one value per cell"):
        plots.policy_arrows(ax, np.zeros((3, 3)), 3)
    # an extra absorbing state past N^2 is allowed and not drawn
    image = plots.grid_heatmap(ax, np.arange(10.0), 3)
    assert image.get_array().shape == (3, 3)


def test_rank_normalise_ranks_pooled_draws_and_breaks_ties_at_random():
    draws = np.array([[0.3, 0.1, 0.9], [0.5, 0.2, 0.7]])
    np.testing.assert_array_equal(plots.rank_normalise(draws), [[2, 0, 5], [3, 1, 4]])
    lattice = np.zeros((2, 500))  # every draw tied
    ranks = plots.rank_normalise(lattice)
    assert sorted(ranks.ravel()) == list(range(1000))
    # random tie-breaking: both chains get ranks spread over the whole range
    assert abs(ranks[0].mean() - ranks[1].mean()) < 60
    np.testing.assert_array_equal(ranks, plots.rank_normalise(lattice))  # seeded


def test_simplex_grid():
    points = plots.simplex_grid(0.25)
    assert points.shape == (15, 3)
    np.testing.assert_allclose(points.sum(axis=1), 1.0)
    assert points.min() == 0.0 and len({tuple(p) for p in points}) == 15
    with pytest.raises(ValueError, match="integer"):
        plots.simplex_grid(0.3)


def test_save_figure_writes_a_png_atomically_and_closes_the_figure(tmp_path):
    fig, ax = plt.subplots()
    plots.interval_curve(ax, [0, 1, 2], [1, 2, 3], [0, 1, 2], [2, 3, 4], label="curve")
    path = plots.save_figure(fig, tmp_path / "sub" / "curve.png")
    assert path.read_bytes()[:8] == PNG
    assert not plt.fignum_exists(fig.number)
    assert [p.name for p in path.parent.iterdir()] == ["curve.png"]


def _light_box_rows():
    rows = []
    for panel in ("effect", "goal"):
        for lam in np.linspace(0, 1, 11):
            for teacher in ("restricted", "unrestricted"):
                p = float(lam if panel == "goal" else 1 - lam)
                rows.append(
                    {
                        "panel": panel,
                        "lambda": float(lam),
                        "teacher": teacher,
                        "runs": 100,
                        "p_head_fraction": p,
                        "p_hand_fraction": 1 - p,
                        "ci_low_fraction": max(0.0, p - 0.05),
                        "ci_high_fraction": min(1.0, p + 0.05),
                    }
                )
    return rows


def test_light_box_figure_has_both_panels_with_eleven_lambdas_per_teacher():
    fig = plots.light_box_figure(_light_box_rows())
    left, right = fig.axes
    assert len(left.patches) == len(right.patches) == 2 * 11
    assert [t.get_text() for t in left.get_xticklabels()][-1] == "1.0"
    assert "effect" in left.get_xlabel() and "goal" in right.get_xlabel()
    assert "head" in left.get_ylabel()
    assert len(right.get_legend().get_texts()) == 2


def test_experiment_figures_render(tmp_path):
    recognition = [
        {
            "error_rate_fraction": r,
            "trials": 5,
            "mean_policy_error_percent": 10 * r,
            "ci_low_percent": 0,
            "ci_high_percent": 20 * r,
        }
        for r in (0.0, 0.25, 0.5)
    ]
    fig = plots.recognition_errors_figure(recognition)
    assert "error rate" in fig.axes[0].get_xlabel()
    assert plots.save_figure(fig, tmp_path / "fig5.png").read_bytes()[:8] == PNG

    bench = [
        {"states": "9", "kernel": k, "wall_s": w, "s_per_ess": e}
        for k, w, e in (
            ("nuts", "2.0", "0.01"),
            ("mh", "1.0", "0.5"),
            ("policywalk", "skipped", ""),
        )
    ] + [{"states": "36", "kernel": "nuts", "wall_s": "4.0", "s_per_ess": "0.02"}]
    fig = plots.benchmark_figure(bench)
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    assert len(lines["nuts"].get_xdata()) == 2 and len(lines["policywalk"].get_xdata()) == 0
    assert plots.save_figure(fig, tmp_path / "bench.png").read_bytes()[:8] == PNG

    rng = np.random.default_rng(0)
    fit = SimpleNamespace(
        rows=[
            {
                "condition": c,
                "observed_p_head_fraction": k / n,
                "predicted_p_head_fraction": 0.5,
                "ci_low_fraction": 0.2,
                "ci_high_fraction": 0.8,
                "head": k,
                "trials": n,
            }
            for c, k, n in (("hands_free", 9, 13), ("hands_occupied", 3, 14))
        ],
        samples={
            "p_head": rng.uniform(0.2, 0.8, (50, 2)),
            "lambda": rng.dirichlet(np.ones(3), 50),
            "choice_temperature": rng.lognormal(-2, 1, 50),
        },
    )
    fig = plots.fit_weights_figure(fit)
    assert plots.save_figure(fig, tmp_path / "weights.png").read_bytes()[:8] == PNG


def test_trace_rank_figure_has_a_row_per_scalar():
    draws = np.random.default_rng(0).normal(size=(2, 100, 3))
    fig = plots.trace_rank_figure(draws, ["a", "b", "c"], title="t")
    assert len(fig.axes) == 6
    assert [fig.axes[2 * k].get_ylabel() for k in range(3)] == ["a", "b", "c"]
    with pytest.raises(ValueError, match="len\\(labels\\)"):
        plots.trace_rank_figure(draws, ["a", "b"])


def test_simplex_heatmap_and_reward_figure_render(tmp_path):
    fig, ax = plt.subplots()
    weights = plots.simplex_grid(0.1)
    plots.simplex_heatmap(ax, weights, weights[:, 2], label="value", title="t")
    assert plots.save_figure(fig, tmp_path / "simplex.png").read_bytes()[:8] == PNG
    fig = plots.reward_policy_figure(
        3, np.zeros(9), np.ones(9), np.zeros(9, int), true_reward=np.zeros(9), suptitle="s"
    )
    titles = [a.get_title() for a in fig.axes if a.get_title()]  # colour bars have none
    assert titles == ["posterior mean", "posterior sd", "truth"]
