"""The human-imitation experiment: its data options, its learning curves and its tables."""

import argparse
import json

import numpy as np
import pytest

from experiments import human_imitation as hi
from inference.workflows.comparison import BlockLOO


def _args(**given):
    names = ("data", "columns", "num_states", "num_actions", "probabilities")
    return argparse.Namespace(**{name: given.get(name) for name in names})


def test_the_shipped_data_load_with_its_mapping_and_a_participant_subset():
    trials, design = hi.load(hi.HumanImitationConfig(max_participants=3))
    assert trials.shape == (3, 12, 40)
    assert trials.participants == ("3", "4", "5")  # the table's first three
    assert set(trials.conditions) == {"skilled.dem", "unskilled.dem", "private"}
    assert design.win_probabilities.max() == pytest.approx(0.7)


def test_config_refuses_what_does_not_apply():
    with pytest.raises(ValueError, match="at least two"):
        hi.HumanImitationConfig(learners=("private",))
    with pytest.raises(ValueError, match="unknown fields \\['actors'\\]"):
        hi.HumanImitationConfig(columns={"actors": "id"})
    with pytest.raises(ValueError, match="eta must be positive"):
        hi.HumanImitationConfig(eta=0.0)
    with pytest.raises(ValueError, match="no such file"):
        hi.load(hi.HumanImitationConfig(data="/nonexistent/trials.csv"))


def test_command_options_map_to_the_config_and_are_refused_elsewhere(tmp_path):
    mapping = {"participant": "subject", "block": ["session", "cond"], "state_offset": 1}
    path = tmp_path / "mapping.json"
    path.write_text(json.dumps(mapping))
    table = tmp_path / "trials.csv"
    table.write_text("subject\n1\n")
    sizes = hi.command_sizes({"num_warmup": 5}, _args(columns=str(path), data=str(table)))
    assert sizes["columns"] == mapping and sizes["num_warmup"] == 5
    assert sizes["data"] == str(table.resolve())
    inline = hi.command_sizes({}, _args(columns=json.dumps(mapping), num_states=4))
    assert inline == {"columns": mapping, "num_states": 4}
    with pytest.raises(ValueError, match="JSON object"):
        hi.command_sizes({}, _args(columns="participant=subject"))
    with pytest.raises(ValueError, match="unknown fields"):
        hi.command_sizes({}, _args(columns='{"subjects": "s"}'))
    with pytest.raises(ValueError, match="--data: no such file"):
        hi.command_sizes({}, _args(data=str(tmp_path / "missing.csv")))
    with pytest.raises(ValueError, match="applies to human-imitation only"):
        hi.check_command(_args(data=str(table)), ["light-box"])
    hi.check_command(_args(data=str(table)), ["human-imitation"])


def test_learning_curves_are_the_fraction_of_better_choices_at_each_own_trial():
    trials, design = hi.load(hi.HumanImitationConfig(max_participants=4))
    curves = hi.curve_fractions(trials.actions, design, trials)
    # an independent loop: for each condition and k, the k-th own trial of every real
    # block in that condition, and whether its action has the larger win probability
    own = np.asarray(trials.own)
    for c, name in enumerate(trials.conditions):
        hits = {}
        for p, b in np.ndindex(trials.shape[:2]):
            if not trials.block_valid[p, b] or trials.block_conditions[p, b] != c:
                continue
            for k, t in enumerate(np.flatnonzero(own[p, b])):
                win = design.win_probabilities[p, b, design.states[p, b, t]]
                hits.setdefault(k, []).append(win[trials.actions[p, b, t]] == win.max())
        expected = [np.mean(hits[k]) for k in sorted(hits)]
        np.testing.assert_allclose(curves[name], expected, rtol=0, atol=1e-12)
    # a leading axis of replications gives one curve per replication
    stacked = np.stack([trials.actions, trials.actions])
    again = hi.curve_fractions(stacked, design, trials)
    np.testing.assert_allclose(again["private"][1], curves["private"])


def test_participant_best_counts_each_participants_highest_elpd_per_condition():
    units = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])

    class _Trials:
        block_conditions = np.array([[0, 1], [0, 1]])
        conditions = ("a", "b")

    loos = {
        "one": BlockLOO(np.array([-1.0, -5.0, -3.0, -1.0]), np.zeros(4), np.zeros(4), units),
        "two": BlockLOO(np.array([-2.0, -1.0, -1.0, -2.0]), np.zeros(4), np.zeros(4), units),
    }
    rows = {(r["condition"], r["model"]): r for r in hi.participant_best_rows(loos, _Trials())}
    # condition a: participant 0 prefers one, 1 prefers two; b: 0 two, 1 one
    assert rows["a", "one"]["participants_best_fraction"] == 0.5
    assert rows["b", "two"]["participants_best_fraction"] == 0.5
    assert rows["a", "one"]["participants"] == 2


def test_fresh_participants_keep_the_population_and_redraw_the_participants():
    rng = np.random.default_rng(0)
    draws = {
        "mu_alpha": rng.normal(size=5),
        "sd_alpha": np.full(5, 0.5),
        "theta_alpha": rng.normal(size=(5, 4000)),
        "mu_lambda_G": rng.normal(size=(5, 2)),
        "sd_lambda_G": np.ones(5),
        "z_lambda_G": rng.normal(size=(5, 4000)),
    }
    new = hi.fresh_participants(draws, 2, key=1)
    assert new["mu_alpha"][0] == draws["mu_alpha"][2]
    assert not np.allclose(new["theta_alpha"], draws["theta_alpha"][2])
    # theta ~ N(mu, sd) over 4000 participants: the sample mean is within 4.5 standard
    # errors (0.5 / sqrt(4000)) of mu but for a probability below 1e-5
    assert abs(new["theta_alpha"].mean() - draws["mu_alpha"][2]) < 4.5 * 0.5 / np.sqrt(4000)
    assert abs(new["z_lambda_G"].mean()) < 4.5 / np.sqrt(4000)


def test_the_report_section_says_how_to_run_it_when_not_run(tmp_path):
    lines = hi.section(tmp_path, {})
    assert any("python -m experiments human-imitation" in line for line in lines)


def test_a_condition_named_all_is_refused_before_any_fit(tmp_path):
    text = hi.DATA.read_text()
    assert '"private"' in text  # a condition of the shipped table
    path = tmp_path / "renamed.csv"
    path.write_text(text.replace("private", "all"))
    with pytest.raises(ValueError, match="may not be named 'all'"):
        hi.load(hi.HumanImitationConfig(data=str(path), max_participants=2))
