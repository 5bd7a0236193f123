"""Fig. 5: learning the recycling policy from misrecognised demonstrations (small sizes)."""

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from experiments import recognition_errors as fig5
from models.worlds.recycling import TABLE_STATES, recycling_world


@pytest.fixture(scope="module")
def world():
    return recycling_world()


@pytest.fixture(scope="module")
def optimal(world):
    return fig5.task_optimal_actions(world)


def test_demonstration_states(world):
    states = fig5.demonstration_states(world)
    assert states.shape == (45,)
    assert [world.state_labels[x] for x in states[:15]] == list(TABLE_STATES)
    np.testing.assert_array_equal(states[:15], states[30:])
    with pytest.raises(ValueError):
        fig5.demonstration_states(world, 0)


def test_sampled_demonstrations_are_optimal_and_use_every_optimal_action(world, optimal):
    states = jnp.asarray(np.repeat(fig5.demonstration_states(world, 1), 200))
    actions = np.asarray(fig5.sample_demonstrations(jax.random.key(0), optimal, states))
    assert optimal[np.asarray(states), actions].all()
    for x in np.unique(np.asarray(states)):
        shown = set(actions[np.asarray(states) == x])
        assert shown == set(np.flatnonzero(optimal[x])), world.state_labels[x]


def test_misrecognise_rates_uniform_wrong_actions_and_nesting():
    n = 60_000
    actions = jnp.asarray(np.random.default_rng(0).integers(0, 6, n), jnp.int32)
    key = jax.random.key(3)
    np.testing.assert_array_equal(fig5.misrecognise(key, actions, 0.0, 6), actions)
    assert bool(jnp.all(fig5.misrecognise(key, actions, 1.0, 6) != actions))
    low = np.asarray(fig5.misrecognise(key, actions, 0.1, 6))
    high = np.asarray(fig5.misrecognise(key, actions, 0.3, 6))
    changed_low, changed_high = low != np.asarray(actions), high != np.asarray(actions)
    assert abs(changed_high.mean() - 0.3) < 0.01
    assert not np.any(changed_low & ~changed_high)  # same pairs, superset at higher rate
    np.testing.assert_array_equal(low[changed_low], high[changed_low])
    shift = (high[changed_high] - np.asarray(actions)[changed_high]) % 6
    counts = np.bincount(shift, minlength=6)
    assert counts[0] == 0
    expected = changed_high.sum() / 5
    assert np.all(np.abs(counts[1:] - expected) < 5 * np.sqrt(expected))


def test_summarise():
    errors = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 20.0, 0.0, 20.0], [100.0, 100.0, 90.0, 100.0]])
    s = fig5.summarise(errors)
    np.testing.assert_allclose(s["mean"], [0.0, 10.0, 97.5])
    half = stats.t.ppf(0.975, 3) * errors[1].std(ddof=1) / 2
    np.testing.assert_allclose([s["ci_low"][1], s["ci_high"][1]], [0.0, 10 + half], rtol=1e-4)
    assert s["ci_low"][0] == s["ci_high"][0] == 0.0
    assert s["ci_high"][2] == 100.0  # clipped
    with pytest.raises(ValueError):
        fig5.summarise(np.zeros((3, 1)))
    with pytest.raises(ValueError):
        fig5.summarise(errors, level=1.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"error_rates": ()},
        {"error_rates": (0.1, 1.5)},
        {"num_trials": 0},
        {"num_trials": 2.0},
        {"seed": -1},
    ],
)
def test_policy_errors_validates(kwargs):
    with pytest.raises(ValueError):
        fig5.policy_errors(**kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [{"error_rates": ()}, {"error_rates": (0.1, 1.5)}, {"trials": 1}, {"seed": -1}],
)
def test_config_validates(kwargs):
    with pytest.raises(ValueError):
        fig5.RecognitionErrorsConfig(**kwargs)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig5") / "nested"
    config = fig5.RecognitionErrorsConfig(error_rates=(0.0, 0.15, 0.5), trials=4, seed=1)
    result = fig5.run(config)
    assert result.errors.shape == (3, 4)
    fig5.write(result, out)
    return out


@pytest.mark.slow
def test_outputs(small_run):
    assert sorted(p.name for p in small_run.iterdir()) == [
        "recognition_errors.csv",
        "recognition_errors.png",
    ]
    png = (small_run / "recognition_errors.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000
    with open(small_run / "recognition_errors.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0]) == fig5.CSV_COLUMNS
    assert [float(r["error_rate_fraction"]) for r in rows] == [0.0, 0.15, 0.5]
    assert all(int(r["trials"]) == 4 for r in rows)
    for r in rows:
        low, mean, high = (
            float(r[c]) for c in ("ci_low_percent", "mean_policy_error_percent", "ci_high_percent")
        )
        assert 0.0 <= low <= mean <= high <= 100.0
        # each trial's error is a multiple of 1/15 of the states
        assert 4 * 15 * mean / 100 == pytest.approx(round(4 * 15 * mean / 100), abs=1e-9)


@pytest.mark.slow  # a run of the experiment
def test_error_free_demonstrations_give_the_optimal_policy(small_run):
    with open(small_run / "recognition_errors.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert float(rows[0]["mean_policy_error_percent"]) == 0.0
    assert float(rows[0]["ci_high_percent"]) == 0.0
    # loose checks of the paper's shape: few errors at 15%, most states right at 50%
    assert float(rows[1]["mean_policy_error_percent"]) <= 10.0
    assert float(rows[2]["mean_policy_error_percent"]) < 50.0
