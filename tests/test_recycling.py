"""The recycling world (models.worlds.recycling) and Table 1 (experiments.recycling)."""

import csv

import numpy as np
import pytest

from experiments import recycling as table1
from models.worlds.recycling import (
    ACTIONS,
    GOAL_STATE,
    INVALID_STATE,
    STATE_LABELS,
    TABLE_STATES,
    recycling_world,
    state_index,
    task_reward,
)


def numpy_optimal_q(transitions: np.ndarray, reward: np.ndarray, discount: float) -> np.ndarray:
    """``Q*`` by Howard's policy iteration in plain NumPy (independent of models.planning).

    Args:
        transitions: ``[A, S, S]``.
        reward: ``[S]`` state reward.
        discount: ``gamma``.

    Returns:
        ``[S, A]`` optimal action values.
    """
    num_actions, num_states, _ = transitions.shape
    policy = np.zeros(num_states, dtype=int)
    for _ in range(100):
        p_pi = transitions[policy, np.arange(num_states)]  # [S, S]
        values = np.linalg.solve(np.eye(num_states) - discount * p_pi, reward)
        q = reward[:, None] + discount * np.einsum("axy,y->xa", transitions, values)
        current = q[np.arange(num_states), policy]
        better = q.max(axis=1) > current + 1e-12
        if not better.any():
            return q
        policy = np.where(better, q.argmax(axis=1), policy)
    raise AssertionError("policy iteration did not converge")


@pytest.fixture(scope="module")
def world():
    return recycling_world()


@pytest.fixture(scope="module")
def true_optimal(world):
    """``{state label: set of optimal action labels}`` for the task reward."""
    q = numpy_optimal_q(np.asarray(world.probs), task_reward(), float(world.discount))
    mask = q >= q.max(axis=1, keepdims=True) - 1e-9
    return {
        label: {ACTIONS[a] for a in np.flatnonzero(mask[x])} for x, label in enumerate(STATE_LABELS)
    }


def row(world, label, action):
    return np.asarray(world.probs)[world.action_index(action), world.state_index(label)]


def test_world_shape_and_labels(world):
    assert (world.num_actions, world.num_states) == (6, 17)
    assert world.action_labels == ("TcL", "TcR", "TpL", "TpR", "GrL", "GrR")
    assert world.state_labels[0] == GOAL_STATE == "(∅, ∅)"
    assert world.state_labels[16] == INVALID_STATE == "invalid"
    assert world.state_index("(Box, ball)") == state_index(3, 2) == 14
    np.testing.assert_allclose(np.asarray(world.probs).sum(-1), 1.0, atol=1e-12)


def test_transitions_follow_the_documented_diagrams(world):
    invalid, goal = world.state_index(INVALID_STATE), world.state_index(GOAL_STATE)
    for action in ACTIONS:
        assert row(world, INVALID_STATE, action)[invalid] == 1.0  # absorbing
        assert row(world, GOAL_STATE, action)[goal] == 1.0  # nothing left to do
    # right actions: touch always works, tap and grasp w.p. 0.9 (else nothing changes)
    assert row(world, "(Ball, Box)", "TcL")[world.state_index("(∅, Box)")] == 1.0
    p = row(world, "(Box, Ball)", "GrL")
    assert p[world.state_index("(∅, Ball)")] == pytest.approx(0.9)
    assert p[world.state_index("(Box, Ball)")] == pytest.approx(0.1)
    assert row(world, "(∅, ball)", "TpR")[goal] == pytest.approx(0.9)
    # wrong actions
    assert row(world, "(ball, ∅)", "GrL")[invalid] == 1.0  # small ball dropped mid-table
    assert row(world, "(∅, Ball)", "GrR")[invalid] == 1.0  # big ball cannot be held
    assert row(world, "(Box, ∅)", "TpL")[invalid] == 1.0  # tapped box pushed off its slot
    assert row(world, "(Ball, Box)", "TcR")[world.state_index("(Ball, Box)")] == 1.0
    assert row(world, "(Ball, ∅)", "TpL")[world.state_index("(Ball, ∅)")] == 1.0
    assert row(world, "(Ball, ∅)", "GrR")[world.state_index("(Ball, ∅)")] == 1.0  # empty slot
    # a right-hand small ball rolls into an occupied left slot
    assert row(world, "(Box, ball)", "TpR")[invalid] == pytest.approx(0.9)
    assert row(world, "(Box, ball)", "TpR")[world.state_index("(Box, ball)")] == pytest.approx(0.1)


def test_task_reward():
    reward = task_reward()
    assert reward.shape == (17,)
    assert reward[STATE_LABELS.index(GOAL_STATE)] == 1.0
    assert reward[STATE_LABELS.index(INVALID_STATE)] == -1.0
    assert np.count_nonzero(reward) == 2


def test_optimal_actions_are_the_papers_demo1_column(true_optimal):
    assert tuple(table1.DEMO1) == TABLE_STATES
    assert set(TABLE_STATES) == set(STATE_LABELS) - {GOAL_STATE, INVALID_STATE}
    for state in TABLE_STATES:
        assert set(table1.DEMO1[state]) == true_optimal[state], state


def test_demo2_is_incomplete_and_inaccurate(world, true_optimal):
    assert table1.DEMO2["(∅, Ball)"] == ()
    assert table1.DEMO2["(Ball, Ball)"] == ("GrR",)
    wrong = [s for s, a in table1.DEMO2.items() if a and not set(a) <= true_optimal[s]]
    assert wrong == ["(Ball, Ball)"]
    assert len(table1.table_demonstration(world, table1.DEMO2)) == 14
    assert len(table1.table_demonstration(world, table1.DEMO1)) == 21


@pytest.mark.parametrize(
    "call",
    [
        lambda: recycling_world(success=0.0),
        lambda: recycling_world(success=1.5),
        lambda: recycling_world(discount=1.0),
        lambda: task_reward(goal=0.0),
        lambda: task_reward(invalid=0.5),
        lambda: state_index(4, 0),
        lambda: state_index(0, 1.0),
        lambda: table1.table_demonstration(recycling_world(), {"(∅, Box)": "GrR"}),
        lambda: table1.table_demonstration(recycling_world(), {"(∅, Box)": ("Jump",)}),
        lambda: table1.run_table1(seed=-1),
        lambda: table1.Table1Config(seed=-1),
    ],
)
def test_invalid_inputs_raise(call):
    with pytest.raises(ValueError):
        call()


@pytest.fixture(scope="module")
def table1_outputs(tmp_path_factory):
    out = tmp_path_factory.mktemp("table1") / "nested"
    paths = table1.write(table1.run(table1.Table1Config(seed=0)), out)
    assert [p.name for p in paths] == ["table1.csv", "table1.md"]
    return out


@pytest.mark.slow
def test_table1_outputs(table1_outputs):
    assert sorted(p.name for p in table1_outputs.iterdir()) == ["table1.csv", "table1.md"]
    with open(table1_outputs / "table1.csv", encoding="utf-8", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0]) == ("state", "demo1", "learned1", "demo2", "learned2")
    assert [r["state"] for r in rows] == list(TABLE_STATES)
    assert rows[4]["demo1"] == "TcL|TcR" and rows[4]["demo2"] == "GrR" and rows[0]["demo2"] == ""
    text = (table1_outputs / "table1.md").read_text(encoding="utf-8")
    assert "| (Ball, Ball) | TcL, TcR |" in text


def test_learned_policies_are_optimal_in_every_state(table1_outputs, true_optimal):
    with open(table1_outputs / "table1.csv", encoding="utf-8", newline="") as handle:
        rows = list(csv.DictReader(handle))
    for r in rows:
        for column in ("learned1", "learned2"):
            learned = set(r[column].split("|"))
            assert learned and learned <= true_optimal[r["state"]], (r["state"], column, learned)
