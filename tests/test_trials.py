"""Reading a table of trials: the arrays it gives, and the ValueError for each bad input."""

import numpy as np
import pytest

from models.trials import NAJAR2020_COLUMNS, Columns, trials_from_table


def _table(**changes):
    """Two participants, ragged: p1 two blocks of 3 trials, p2 one block of 2."""
    table = {
        "participant": ["p1"] * 6 + ["p2"] * 2,
        "block": [1, 1, 1, 2, 2, 2, 1, 1],
        "trial": [1, 2, 3, 1, 2, 3, 1, 2],
        "state": [0, 0, 0, 1, 1, 1, 0, 0],
        "actor": ["self", "demonstrator", "self", "self", "self", "demonstrator", "self", "self"],
        "action": [1, 0, 1, 0, 0, 1, 1, 0],
        "outcome": [1.0, "NA", 0.0, 1.0, "", "NA", 0.0, 1.0],
        "condition": ["a", "a", "a", "b", "b", "b", "b", "b"],
    }
    for column, value in changes.items():
        if value is None:
            del table[column]
        else:
            table[column] = value
    return table


COLUMNS = Columns(condition="condition")


def _read(table, **kwargs):
    return trials_from_table(table, num_states=2, num_actions=2, columns=COLUMNS, **kwargs)


def test_a_ragged_table_is_padded_with_trials_of_weight_zero():
    trials = _read(_table())
    assert trials.shape == (2, 2, 3)
    assert trials.participants == ("p1", "p2")
    assert trials.conditions == ("a", "b")
    np.testing.assert_array_equal(trials.block_valid, [[True, True], [True, False]])
    np.testing.assert_array_equal(trials.block_conditions, [[0, 1], [1, 0]])
    np.testing.assert_array_equal(trials.own[0], [[1, 0, 1], [1, 1, 0]])
    np.testing.assert_array_equal(trials.watched[0], [[0, 1, 0], [0, 0, 1]])
    np.testing.assert_array_equal(trials.own[1], [[1, 1, 0], [0, 0, 0]])
    np.testing.assert_array_equal(trials.seen[0], [[1, 0, 1], [1, 0, 0]])
    np.testing.assert_array_equal(trials.outcomes[0, 0], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(trials.rows[1], [[6, 7, -1], [-1, -1, -1]])
    assert not (trials.own | trials.watched)[trials.rows < 0].any()


def test_a_dataframe_and_a_csv_give_the_same_arrays(tmp_path):
    pandas = pytest.importorskip("pandas")
    frame = pandas.DataFrame(_table())
    path = tmp_path / "trials.csv"
    frame.to_csv(path, index=False)
    a, b = _read(frame), _read(path)
    for name in ("states", "actions", "own", "watched", "outcomes", "seen", "rows"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"actor": None}, r"no column \['actor'\]"),
        ({"actor": ["self", "teacher"] + ["self"] * 6}, r"column 'actor' .* rows \[1\]"),
        ({"action": [1, 0, 2, 0, 0, 1, 1, 0]}, r"column 'action': action outside .* rows \[2\]"),
        ({"action": [1, 0, "NA", 0, 0, 1, 1, 0]}, r"column 'action' has no action on rows \[2\]"),
        ({"state": [0, 0, 0, 1, 5, 1, 0, 0]}, r"column 'state': state outside .* rows \[4\]"),
        ({"trial": [1, 3, 2, 1, 2, 3, 1, 2]}, r"column 'trial': .* increasing .* rows \[2\]"),
        ({"outcome": [1.0, "NA", "won", 1, 0, "NA", 0, 1]}, r"column 'outcome' .* rows \[2\]"),
        ({"condition": ["a", "b"] + ["b"] * 6}, r"column 'condition' changes within"),
    ],
)
def test_bad_tables_are_refused_by_column_and_row(changes, message):
    with pytest.raises(ValueError, match=message):
        _read(_table(**changes))


def test_a_participant_without_own_choices_is_refused_by_name():
    table = _table(actor=["self"] * 6 + ["demonstrator"] * 2)
    with pytest.raises(ValueError, match="participant 'p2' .* has no own choices"):
        _read(table)


def test_the_najar_table_reads_as_its_design():
    trials = trials_from_table(
        _najar_path(),
        num_states=12,
        num_actions=2,
        columns=NAJAR2020_COLUMNS,
    )
    assert trials.shape == (24, 12, 40)
    assert set(trials.conditions) == {"private", "skilled.dem", "unskilled.dem"}
    # 240 own choices each (4 sessions x (20 private + 20 + 20)); 160 watched
    np.testing.assert_array_equal(trials.own_choice_counts(), 240)
    np.testing.assert_array_equal(np.asarray(trials.watched).sum((1, 2)), 160)
    skilled = np.asarray(trials.block_conditions) == trials.conditions.index("skilled.dem")
    shown = np.asarray(trials.actions)[skilled[..., None] & np.asarray(trials.watched)]
    np.testing.assert_allclose(shown.mean(), 16 / 20)  # the skilled one's better choices


def _najar_path():
    from pathlib import Path

    return Path(__file__).resolve().parents[1] / "experiments/data/najar2020/task1.csv"
