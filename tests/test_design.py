"""A participants' design read from its table, and learners simulated on it: the win
probabilities, the ValueError for each bad input, and simulated runs whose choices have
the learners' likelihood."""

import csv
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro import handlers
from scipy import stats

from models.design import design_from_table, design_from_trials, simulate_design, simulated_trials
from models.learners import LEARNERS, LearnerParams, block_log_likelihood
from models.participants import (
    demonstrated_conditions,
    num_local_states,
    participants_data,
    participants_model,
)
from models.trials import NAJAR2020_COLUMNS, Columns

NAJAR = Path(__file__).resolve().parents[1] / "experiments" / "data" / "najar2020" / "task1.csv"
COLUMNS = Columns(condition="condition")
PROBABILITIES = ("p0", "p1")


# -- the Najar et al. (2020) table --------------------------------------------------------------


def _local(states, real):
    """Each block's states renumbered in order of appearance, written out again."""
    out = np.zeros_like(states)
    for index in np.ndindex(states.shape[:2]):
        order = {}
        for t in range(states.shape[2]):
            if real[index][t]:
                out[index][t] = order.setdefault(int(states[index][t]), len(order))
    return out


def test_the_najar_design_has_the_better_option_win_seven_times_in_ten():
    trials, design = design_from_table(
        NAJAR,
        num_states=12,
        num_actions=2,
        columns=NAJAR2020_COLUMNS,
        probabilities=("p2", "p1"),
    )
    assert design.shape == trials.shape == (24, 12, 40)
    for name in ("states", "own", "watched", "demonstrator_actions"):
        assert getattr(design, name).shape == (24, 12, 40)
    assert design.block_valid.all()
    np.testing.assert_array_equal(design.own, trials.own)
    np.testing.assert_array_equal(design.watched, trials.watched)
    np.testing.assert_array_equal(design.block_conditions, trials.block_conditions)
    np.testing.assert_array_equal(design.block_valid, trials.block_valid)
    np.testing.assert_array_equal(
        design.demonstrator_actions, np.where(trials.watched, trials.actions, 0)
    )
    real = trials.own | trials.watched
    np.testing.assert_array_equal(design.states, _local(trials.states, real))

    num_states = design.win_probabilities.shape[2]
    assert design.win_probabilities.shape == (24, 12, num_states, 2)
    shown = np.zeros((24, 12, num_states), bool)
    for p, b, t in np.argwhere(real):
        shown[p, b, design.states[p, b, t]] = True
    assert shown.sum() >= 24 * 12  # every block shows a state
    np.testing.assert_allclose(
        design.win_probabilities[shown], np.tile([0.3, 0.7], (shown.sum(), 1))
    )
    np.testing.assert_array_equal(design.win_probabilities[~shown], 0.0)

    # and against the file itself: each own row's p2 and p1 are its state's probabilities
    with open(NAJAR, newline="") as handle:
        rows = list(csv.DictReader(handle))
    for p, b, t in np.argwhere(trials.own)[::37]:
        row = rows[trials.rows[p, b, t]]
        expected = [float(row["p2"]), float(row["p1"])]
        np.testing.assert_allclose(design.win_probabilities[p, b, design.states[p, b, t]], expected)


# -- a hand-made table --------------------------------------------------------------------------


def _table(**changes):
    """p1: block 1 (states 3 and 5, one watched trial), block 2 (state 5 again, other
    probabilities); p2: one block (state 1, one watched trial). Watched rows have no
    probabilities."""
    table = {
        "participant": ["p1"] * 7 + ["p2"] * 3,
        "block": [1, 1, 1, 1, 1, 2, 2, 1, 1, 1],
        "trial": [1, 2, 3, 4, 5, 1, 2, 1, 2, 3],
        "state": [3, 5, 5, 3, 5, 5, 5, 1, 1, 1],
        "actor": ["self", "demonstrator", "self", "self", "self", "self", "self", "self",
                  "demonstrator", "self"],
        "action": [1, 0, 0, 1, 1, 0, 1, 0, 1, 1],
        "outcome": [1.0, "NA", 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, "NA", 1.0],
        "condition": ["demo"] * 5 + ["private"] * 2 + ["demo"] * 3,
        "p0": [0.2, "NA", 0.6, 0.2, 0.6, 0.9, 0.9, 0.5, "NA", 0.5],
        "p1": [0.8, "NA", 0.4, 0.8, 0.4, 0.1, 0.1, 0.5, "NA", 0.5],
    }  # fmt: skip
    for column, value in changes.items():
        if value is None:
            del table[column]
        else:
            table[column] = value
    return table


def _read(table, probabilities=PROBABILITIES):
    return design_from_table(
        table, num_states=6, num_actions=2, columns=COLUMNS, probabilities=probabilities
    )


def _with(column, row, value):
    values = list(_table()[column])
    values[row] = value
    return {column: values}


def test_a_hand_made_table_gives_each_blocks_states_their_probabilities():
    trials, design = _read(_table())
    assert design.shape == (2, 2, 5)
    np.testing.assert_array_equal(design.block_valid, [[True, True], [True, False]])
    np.testing.assert_array_equal(
        design.states[0], [[0, 1, 1, 0, 1], [0, 0, 0, 0, 0]]
    )  # 3 -> 0, 5 -> 1; block 2's 5 -> 0
    np.testing.assert_array_equal(design.demonstrator_actions[0, 0], [0, 0, 0, 0, 0])
    np.testing.assert_array_equal(design.demonstrator_actions[1, 0], [0, 1, 0, 0, 0])
    np.testing.assert_array_equal(design.watched[1, 0], [0, 1, 0, 0, 0])
    expected = np.zeros((2, 2, 2, 2))
    expected[0, 0] = [[0.2, 0.8], [0.6, 0.4]]
    expected[0, 1, 0] = [0.9, 0.1]  # state 5 of another block: its own probabilities
    expected[1, 0, 0] = [0.5, 0.5]
    np.testing.assert_allclose(design.win_probabilities, expected)
    # the same from Trials read beforehand
    again = design_from_trials(trials, _table(), PROBABILITIES)
    np.testing.assert_array_equal(again.win_probabilities, design.win_probabilities)


def test_probabilities_on_watched_rows_are_not_read():
    changes = _with("p0", 1, 7.0) | _with("p1", 8, -3.0)
    _, design = _read(_table(**changes))
    assert design.win_probabilities.max() <= 1.0 and design.win_probabilities.min() >= 0.0


@pytest.mark.parametrize(
    "changes, probabilities, message",
    [
        ({"p1": None}, PROBABILITIES, r"no probability column \['p1'\]"),
        ({}, ("p0", "p1", "p2"), r"one column per action \(2\)"),
        ({}, ("p0",), r"one column per action \(2\)"),
        ({}, "p0", r"sequence of column names"),
        (_with("p1", 2, 1.5), PROBABILITIES, r"column 'p1' must hold probabilities in \[0, 1\]; "
                                             r"bad rows \[2\]"),
        (_with("p0", 9, -0.1), PROBABILITIES, r"column 'p0' must hold probabilities .* rows \[9\]"),
        (_with("p0", 4, "NA"), PROBABILITIES, r"column 'p0' has no probability on own-trial "
                                              r"rows \[4\]"),
        (_with("p1", 3, "high"), PROBABILITIES, r"column 'p1' must hold numbers.* rows \[3\]"),
        (_with("p0", 3, 0.3), PROBABILITIES, r"column 'p0' changes within participant 'p1''s "
                                             r"block \['1'\]"),
        (_with("p1", 6, 0.2), PROBABILITIES, r"column 'p1' changes within participant 'p1''s "
                                             r"block \['2'\]"),
    ],
)  # fmt: skip
def test_bad_probabilities_are_refused_by_column(changes, probabilities, message):
    with pytest.raises(ValueError, match=message):
        _read(_table(**changes), probabilities)


def test_trials_of_another_table_are_refused():
    trials, _ = _read(_table())
    shorter = {column: values[:7] for column, values in _table().items()}
    with pytest.raises(ValueError, match="fewer rows"):
        design_from_trials(trials, shorter, PROBABILITIES)
    with pytest.raises(ValueError, match="must be models.trials.Trials"):
        design_from_trials(_table(), _table(), PROBABILITIES)


# -- simulations --------------------------------------------------------------------------------

#: per condition, the block's two table states and their probabilities (p0, p1): a
#: state where action 1 always wins, one where action 0 always wins, and states where
#: both win with probability 0.3 whatever is chosen
_BLOCKS = {
    "private": ((4, (0.0, 1.0)), (2, (1.0, 0.0))),
    "good": ((3, (0.3, 0.3)), (4, (0.0, 1.0))),
    "bad": ((0, (0.3, 0.3)), (5, (1.0, 0.0))),
}


def _sim_table():
    """Three participants; the last has two blocks (one of them shorter): padding both in
    blocks and trials. Every third trial of a demonstrated block is watched."""
    rng = np.random.default_rng(0)
    names = ("participant", "block", "trial", "state", "actor", "action", "outcome",
             "condition", "p0", "p1")  # fmt: skip
    rows = {name: [] for name in names}
    for p in range(3):
        blocks = list(_BLOCKS.items()) if p < 2 else list(_BLOCKS.items())[:2]
        for b, (condition, states) in enumerate(blocks):
            length = 9 if (p, b) == (2, 1) else 12
            for t in range(length):
                state, probs = states[t % 2]
                watched = condition != "private" and t % 3 == 1
                rows["participant"].append(f"p{p}")
                rows["block"].append(b)
                rows["trial"].append(t)
                rows["state"].append(state)
                rows["actor"].append("demonstrator" if watched else "self")
                rows["action"].append(int(rng.integers(0, 2)))
                rows["outcome"].append("NA" if watched else float(rng.integers(0, 2)))
                rows["condition"].append(condition)
                rows["p0"].append("NA" if watched else probs[0])
                rows["p1"].append("NA" if watched else probs[1])
    return rows


@functools.cache
def _sim_design():
    return design_from_table(
        _sim_table(), num_states=6, num_actions=2, columns=COLUMNS, probabilities=PROBABILITIES
    )


def _params(shape, seed=0):
    """Random parameters of every learner, leaves ``shape`` (weights ``shape + (2,)``)."""
    rng = np.random.default_rng(seed)
    rate = rng.uniform(0.1, 0.6, shape)
    return LearnerParams(
        alpha=jnp.asarray(rng.uniform(0.2, 0.8, shape)),
        beta=jnp.asarray(rng.uniform(1.0, 4.0, shape)),
        alpha_i=jnp.asarray(rate),
        weights=jnp.asarray(np.stack([1.0 - rate, rate], axis=-1)),
        eta=jnp.asarray(rng.uniform(0.5, 2.0, shape)),
    )


@functools.cache
def _likelihood(learner, num_states, leading):
    """Every block's log-likelihood, ``[..., P, B]``, jitted once per learner."""

    def one(params, block):
        return block_log_likelihood(learner, params, block, num_states=num_states, num_actions=2)

    run = one
    for _ in range(2):
        run = jax.vmap(run)
    for _ in range(leading):  # draws share nothing with each other but the design
        run = jax.vmap(run, in_axes=(0, (None, 0, None, None, 0, 0)))
    return jax.jit(run)


def _block_log_liks(learner, params, design, simulated, leading=0):
    block = (
        jnp.asarray(design.states),
        simulated.actions,
        jnp.asarray(design.own),
        jnp.asarray(design.watched),
        simulated.outcomes,
        simulated.seen,
    )
    num_states = design.win_probabilities.shape[2]
    return np.asarray(_likelihood(learner, num_states, leading)(params, block))


# "private" is checked with a leading draws axis below (each learner's simulation compiles
# once per number of leading axes, a few seconds each)
@pytest.mark.parametrize("learner", [name for name in LEARNERS if name != "private"])
def test_simulated_choices_have_the_learners_block_log_likelihood(learner):
    trials, design = _sim_design()
    P, B, T = design.shape
    assert (P, B, T) == (3, 3, 12)
    params = _params((P, B))
    simulated = simulate_design(learner, params, jax.random.key(1), design)
    for field in simulated:
        assert field.shape == (P, B, T)
    expected = _block_log_liks(learner, params, design, simulated)
    np.testing.assert_allclose(simulated.log_probs.sum(-1), expected, atol=1e-8, rtol=0)
    own = design.own
    assert np.all(np.asarray(simulated.log_probs)[own] < 0.0)
    np.testing.assert_array_equal(np.asarray(simulated.log_probs)[~own], 0.0)
    np.testing.assert_array_equal(simulated.seen, own)
    np.testing.assert_array_equal(
        np.asarray(simulated.actions)[design.watched], design.demonstrator_actions[design.watched]
    )


def test_simulated_choices_have_the_hierarchical_models_block_log_likelihood():
    """At matching parameters, the model's ``block_log_lik`` of the simulated trials is
    the simulation's log-probabilities summed over each block (the model numbers the
    states of the simulated trials itself)."""
    trials, design = _sim_design()
    P, B, _ = design.shape
    rng = np.random.default_rng(4)
    demonstrated = demonstrated_conditions(trials)
    assert [trials.conditions[c] for c in demonstrated] == ["good", "bad"]
    sites = {
        "theta_alpha": rng.normal(0.0, 0.5, P),
        "theta_beta": rng.normal(1.0, 0.3, P),
        "mu_alpha_i": rng.normal(-0.5, 0.5, len(demonstrated)),
        "sd_alpha_i": np.asarray(0.7),
        "z_alpha_i": rng.normal(size=P),
    }
    alpha = 1.0 / (1.0 + np.exp(-sites["theta_alpha"]))
    beta = np.exp(sites["theta_beta"])
    rate = np.zeros((P, B))
    for p, b in np.ndindex(P, B):
        c = int(trials.block_conditions[p, b])
        if c in demonstrated and trials.block_valid[p, b]:
            x = sites["mu_alpha_i"][demonstrated.index(c)] + 0.7 * sites["z_alpha_i"][p]
            rate[p, b] = 1.0 / (1.0 + np.exp(-x))
    params = LearnerParams(
        alpha=jnp.asarray(np.repeat(alpha[:, None], B, 1)),
        beta=jnp.asarray(np.repeat(beta[:, None], B, 1)),
        alpha_i=jnp.asarray(rate),
        weights=jnp.asarray(np.stack([1.0 - rate, rate], -1)),
        eta=jnp.ones((P, B)),
    )
    simulated = simulate_design("value_shaping", params, jax.random.key(2), design)
    fitted = simulated_trials(trials, simulated)
    data = participants_data(fitted, eta=None, learner="value_shaping")
    model = functools.partial(
        participants_model,
        learner="value_shaping",
        num_states=num_local_states(data),
        num_actions=2,
        num_conditions=len(trials.conditions),
        demonstrated=demonstrated,
        eta=None,
        centred=("alpha", "beta"),
    )
    conditioned = handlers.condition(model, {k: jnp.asarray(v) for k, v in sites.items()})
    trace = handlers.trace(handlers.seed(conditioned, 0)).get_trace(data)
    expected = np.where(design.block_valid, np.asarray(simulated.log_probs).sum(-1), 0.0)
    np.testing.assert_allclose(trace["block_log_lik"]["value"], expected, atol=1e-8, rtol=0)


def test_draws_of_parameters_give_a_run_per_draw_and_the_key_fixes_the_run():
    trials, design = _sim_design()
    P, B, T = design.shape
    N = 200
    params = _params((N, P, B), seed=5)
    key = jax.random.key(3)
    simulated = simulate_design("private", params, key, design)
    for field in simulated:
        assert field.shape == (N, P, B, T)
    expected = _block_log_liks("private", params, design, simulated, leading=1)
    np.testing.assert_allclose(simulated.log_probs.sum(-1), expected, atol=1e-8, rtol=0)

    again = simulate_design("private", params, key, design)
    for first, second in zip(simulated, again, strict=True):
        np.testing.assert_array_equal(first, second)
    other = simulate_design("private", params, jax.random.key(4), design)
    # the outcomes of the 0.3 states alone are over 3000 independent Bernoulli(0.3) draws
    # (checked below): two keys agree on each with probability 0.58, on all below 0.58^3000
    assert not np.array_equal(np.asarray(other.outcomes), np.asarray(simulated.outcomes))

    # outcomes follow the chosen action's probability: exactly where it is 0 or 1
    actions = np.asarray(simulated.actions)
    outcomes = np.asarray(simulated.outcomes)
    win = design.win_probabilities  # [P, B, S, A]
    p, b = np.meshgrid(np.arange(P), np.arange(B), indexing="ij")
    chosen = win[p[None, :, :, None], b[None, :, :, None], design.states[None], actions]
    own = np.broadcast_to(design.own, actions.shape)
    certain = own & ((chosen == 0.0) | (chosen == 1.0))
    assert certain.sum() > 1000
    np.testing.assert_array_equal(outcomes[certain], chosen[certain])
    # ... and where both actions win with probability 0.3, on trials the design fixes
    # (not chosen by the learner), the wins are Binomial(n, 0.3): the two-sided test at
    # level 1e-3 fails wrongly at most 1e-3 of the time, whatever the seed
    fair = (
        own
        & (chosen == 0.3)
        & (win[p[..., None], b[..., None], design.states].min(-1) == 0.3)[None]
    )
    n, wins = int(fair.sum()), int(outcomes[fair].sum())
    assert n == N * int(fair[0].sum()) and n > 3000
    low, high = stats.binom.ppf(5e-4, n, 0.3), stats.binom.isf(5e-4, n, 0.3)
    assert low <= wins <= high, f"{wins} wins of {n} outside [{low}, {high}]"


def test_simulated_trials_keep_the_demonstrators_choices_and_take_the_simulated_own_ones():
    trials, design = _sim_design()
    simulated = simulate_design(
        "value_shaping", _params(design.shape[:2]), jax.random.key(6), design
    )
    fitted = simulated_trials(trials, simulated)
    own, watched = np.asarray(trials.own), np.asarray(trials.watched)
    actions = np.asarray(simulated.actions)
    np.testing.assert_array_equal(fitted.actions[own], actions[own])
    np.testing.assert_array_equal(fitted.actions[watched], trials.actions[watched])
    np.testing.assert_array_equal(
        fitted.actions[~(own | watched)], trials.actions[~(own | watched)]
    )
    np.testing.assert_array_equal(fitted.seen, own)
    np.testing.assert_array_equal(fitted.outcomes[own], np.asarray(simulated.outcomes)[own])
    np.testing.assert_array_equal(fitted.outcomes[~own], 0.0)
    for name in ("states", "own", "watched", "block_conditions", "block_valid", "rows"):
        np.testing.assert_array_equal(getattr(fitted, name), getattr(trials, name))
    assert fitted.participants == trials.participants
    draws = type(simulated)(*(np.stack([np.asarray(f)] * 2) for f in simulated))
    with pytest.raises(ValueError, match="a simulated run of shape"):
        simulated_trials(trials, draws)


@pytest.mark.parametrize("shape", [(3,), (3, 2), (2, 3), (4, 3, 2)])
def test_parameters_of_another_shape_are_refused(shape):
    _, design = _sim_design()
    with pytest.raises(ValueError, match=r"params must be \[\.\.\., P, B\] = \[\.\.\., 3, 3\]"):
        simulate_design("private", _params(shape), jax.random.key(0), design)
