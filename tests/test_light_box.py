"""The light-box world, its BIRL posteriors and the paper's Fig. 2 result (small runs)."""

import csv
from dataclasses import replace

import numpy as np
import pytest

from experiments import light_box as experiment
from models.social import check_same_spaces
from models.worlds import light_box as lb

# Small enough for the test budget, large enough for the qualitative result.
SMALL = experiment.LightBoxConfig(num_warmup=300, num_samples=500, num_chains=2)
FIT_SEED = 11
RUNS = 500


@pytest.fixture(scope="module")
def posteriors():
    return experiment.fit_goal_posteriors(SMALL, FIT_SEED)


@pytest.fixture(scope="module")
def reward_samples(posteriors):
    return experiment.reward_samples_of(posteriors)


@pytest.fixture(scope="module")
def rows(reward_samples):
    return experiment.run(replace(SMALL, runs=RUNS, seed=3), reward_samples).rows


# -- world models ------------------------------------------------------------------------------


def _p(mdp, state, action, next_state):
    return float(
        mdp.probs[mdp.action_index(action), mdp.state_index(state), mdp.state_index(next_state)]
    )


def test_teacher_worlds_differ_only_in_whether_the_hand_works():
    free = lb.teacher_world("unrestricted")
    occupied = lb.teacher_world("restricted")
    for mdp in (free, occupied):
        assert _p(mdp, "off", "head", "on_by_head") == 1.0
        for on in ("on_by_head", "on_by_hand"):
            for action in lb.ACTION_LABELS:
                assert _p(mdp, on, action, on) == 1.0  # the light stays on
    assert _p(free, "off", "hand", "on_by_hand") == 1.0
    assert _p(occupied, "off", "hand", "off") == 1.0
    with pytest.raises(ValueError):
        lb.teacher_world("tied")


def test_learner_world_both_actions_work_with_its_own_reliabilities():
    learner = lb.learner_world()
    assert _p(learner, "off", "hand", "on_by_hand") == lb.DEFAULT_HAND_SUCCESS
    assert _p(learner, "off", "head", "on_by_head") == lb.DEFAULT_HEAD_SUCCESS
    assert lb.DEFAULT_HEAD_SUCCESS < lb.DEFAULT_HAND_SUCCESS
    custom = lb.learner_world(head_success=0.9, hand_success=0.8)
    assert _p(custom, "off", "head", "off") == pytest.approx(0.1)
    for condition in lb.CONDITIONS:
        check_same_spaces(lb.teacher_world(condition), learner)
    with pytest.raises(ValueError):
        lb.learner_world(head_success=1.5)


def test_costs_and_demonstration():
    costs = lb.learner_costs()
    assert costs[lb.ACTION_LABELS.index("head")] > costs[lb.ACTION_LABELS.index("hand")]
    with pytest.raises(ValueError):
        lb.learner_costs(hand_cost=-1.0)
    demo = lb.demonstration(lb.teacher_world("restricted"), repetitions=3)
    assert len(demo) == 3
    assert set(np.asarray(demo.states)) == {lb.STATE_LABELS.index("off")}
    assert set(np.asarray(demo.actions)) == {lb.ACTION_LABELS.index("head")}
    with pytest.raises(ValueError):
        lb.demonstration(lb.teacher_world("restricted"), repetitions=0)


@pytest.mark.slow
def test_birl_reads_the_means_into_the_goal_only_when_the_hand_was_available(reward_samples):
    head, hand = lb.STATE_LABELS.index("on_by_head"), lb.STATE_LABELS.index("on_by_hand")
    prefers_head = {t: np.mean(r[:, head] > r[:, hand]) for t, r in reward_samples.items()}
    # unrestricted: the head use is explained by a goal that includes the means
    assert prefers_head["unrestricted"] > 0.9
    # restricted: the hand was not available, so r(on_by_hand) stays broad
    assert prefers_head["restricted"] < prefers_head["unrestricted"] - 0.15
    assert np.std(reward_samples["restricted"][:, hand]) > 0.45  # Uniform(-1, 1): 0.577


# -- Fig. 2 --------------------------------------------------------------------------------------


def _p_head(rows, panel, teacher, lam):
    (row,) = [
        r
        for r in rows
        if r["panel"] == panel and r["teacher"] == teacher and np.isclose(r["lambda"], lam)
    ]
    return row["p_head_fraction"]


@pytest.mark.slow  # the Fig. 2 sweep's fits
def test_restricted_teacher_makes_the_learner_emulate_at_a_smaller_lambda_effect(rows):
    restricted = experiment.switch_lambda(rows, "effect", "restricted")
    unrestricted = experiment.switch_lambda(rows, "effect", "unrestricted")
    assert restricted < unrestricted < np.inf
    # and at every lambda_E the restricted teacher's learner imitates no more often
    for lam in np.linspace(0, 1, SMALL.num_lambdas):
        assert (
            _p_head(rows, "effect", "restricted", lam)
            <= _p_head(rows, "effect", "unrestricted", lam) + 0.05
        )


@pytest.mark.slow  # the Fig. 2 sweep's fits
def test_large_lambda_goal_imitates_clearly_more_after_an_unrestricted_teacher(rows):
    gaps = []
    for lam in (0.7, 0.8, 0.9, 1.0):
        free = _p_head(rows, "goal", "unrestricted", lam)
        occupied = _p_head(rows, "goal", "restricted", lam)
        assert free > 0.9
        assert free - occupied > 0.1, (lam, free, occupied)
        gaps.append(free - occupied)
    assert np.mean(gaps) > 0.25, gaps


@pytest.mark.slow  # the Fig. 2 sweep's fits
def test_pure_sources_behave_as_their_utility_says(rows):
    for teacher in experiment.TEACHERS:
        # only Q_E (the hand is the more reliable way to get the light on): hand
        assert _p_head(rows, "effect", teacher, 1.0) == 0.0
        # only Q_A (the hand is cheaper): hand
        assert _p_head(rows, "goal", teacher, 0.0) == 0.0
    # lambda_G = 1 is the same learner on both panels
    for teacher in experiment.TEACHERS:
        left = _p_head(rows, "effect", teacher, 0.0)
        right = _p_head(rows, "goal", teacher, 1.0)
        assert abs(left - right) < 4 * np.sqrt(0.25 / RUNS) * np.sqrt(2)


@pytest.mark.slow  # the Fig. 2 sweep's fits
def test_rows_are_complete_and_consistent(rows):
    assert len(rows) == 2 * SMALL.num_lambdas * 2
    for row in rows:
        assert set(row) == set(experiment.CSV_COLUMNS)
        assert row["runs"] == RUNS
        assert row["p_head_fraction"] + row["p_hand_fraction"] == pytest.approx(1.0)
        assert row["ci_low_fraction"] <= row["p_head_fraction"] <= row["ci_high_fraction"]


@pytest.mark.slow  # the Fig. 2 sweep's fits (its fixture)
def test_runs_are_reproducible_from_the_seed(reward_samples, rows):
    again = experiment.run(replace(SMALL, runs=RUNS, seed=3), reward_samples).rows
    assert again == rows
    other = experiment.run(replace(SMALL, runs=RUNS, seed=4), reward_samples).rows
    assert other != rows


def test_seeds_of_the_fits_and_the_choices_are_one_rule():
    # the fit seed is the first of the derived seeds, whatever follows it
    for seed in (0, 7):
        first, *rest = experiment.derive_seeds(seed, 3)
        assert experiment.fit_seed(seed) == first
        assert experiment.choice_seeds(seed, 2) == rest
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        experiment.fit_seed(-1)
    with pytest.raises(ValueError, match="runs"):
        experiment.LightBoxConfig(runs=0)
    with pytest.raises(ValueError, match="seed"):
        experiment.LightBoxConfig(seed=-2)


def test_panel_weights_are_the_papers_sweeps():
    lam = np.linspace(0, 1, 11)
    effect = experiment.panel_weights("effect", lam)
    goal = experiment.panel_weights("goal", lam)
    np.testing.assert_allclose(effect, np.stack([0 * lam, lam, 1 - lam], axis=1))
    np.testing.assert_allclose(goal, np.stack([1 - lam, 0 * lam, lam], axis=1))
    with pytest.raises(ValueError):
        experiment.panel_weights("actions", lam)


def test_posteriors_are_written_and_read_back(tmp_path, posteriors, reward_samples):
    paths = experiment.write_posteriors(posteriors, tmp_path)
    assert sorted(p.name for p in paths) == [
        "posterior_diagnostics.csv",
        "posterior_restricted.nc",
        "posterior_unrestricted.nc",
    ]
    back = experiment.read_reward_samples(tmp_path)
    for teacher in experiment.TEACHERS:
        np.testing.assert_array_equal(back[teacher], reward_samples[teacher])
    with open(tmp_path / "posterior_diagnostics.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert [r["teacher"] for r in table] == list(experiment.TEACHERS)
    assert tuple(table[0]) == experiment.DIAGNOSTICS_COLUMNS


def test_write_writes_csv_and_png(tmp_path, reward_samples):
    out = tmp_path / "new" / "dir"
    result = experiment.run(replace(SMALL, runs=50, seed=1), reward_samples)
    paths = experiment.write(result, out)
    assert [p.name for p in paths] == ["light_box.csv", "light_box.png"]
    with open(out / "light_box.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert tuple(table[0]) == experiment.CSV_COLUMNS
    assert len(table) == 44
    assert {r["panel"] for r in table} == {"effect", "goal"}
    assert {r["teacher"] for r in table} == {"restricted", "unrestricted"}
    assert (out / "light_box.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left
