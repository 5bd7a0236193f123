"""Fitting lambda and the choice temperature to head/hand counts (models.weights)."""

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import fit_weights as experiment
from experiments import light_box
from models import weights as w

# The same small light-box learner as tests/test_light_box.py: the BIRL fits are cached
# per (config, seed), so both files share them within one pytest process.
SMALL = light_box.LightBoxConfig(num_warmup=300, num_samples=500, num_chains=2)
FIT_SEED = 11

TRUE_LAMBDA = np.array([0.15, 0.25, 0.6])
TRUE_TEMPERATURE = 0.1
TRIALS = np.array([400, 400])


@pytest.fixture(scope="module")
def reward_samples():
    return light_box.fit_goal_posteriors(SMALL, FIT_SEED)


@pytest.fixture(scope="module")
def data_template(reward_samples):
    return experiment.build_data(
        [0, 0], [1, 1], config=SMALL, seed=0, num_learners=400, reward_samples=reward_samples
    )


@pytest.mark.parametrize(
    "head, trials",
    [([1, 2], [3]), ([4, 1], [3, 3]), ([-1, 1], [3, 3]), ([1, 1], [0, 3]), ([1.5, 1], [3, 3])],
)
def test_counts_are_validated(head, trials):
    with pytest.raises(ValueError):
        w.check_counts(head, trials)


def test_p_head_is_a_smooth_function_of_lambda_and_temperature(data_template):
    utilities = jnp.asarray(data_template.utilities)
    assert utilities.shape == (2, 400, 3, 2)

    def total(params):
        lam = jax.nn.softmax(params[:3])
        return jnp.sum(w.predicted_p_head(lam, jnp.exp(params[3]), utilities))

    grad = jax.grad(total)(jnp.array([0.1, -0.3, 0.4, np.log(0.1)]))
    assert np.all(np.isfinite(grad)) and np.any(np.abs(grad) > 1e-3)
    p = np.asarray(w.predicted_p_head(jnp.asarray(TRUE_LAMBDA), TRUE_TEMPERATURE, utilities))
    assert np.all((0 < p) & (p < 1))
    # the model itself reproduces the paper: more imitation after a hands-free teacher
    assert p[0] > p[1] + 0.2
    # only Q_A (the hand is cheaper), nearly greedy: nobody uses the head
    only_costs = w.predicted_p_head(jnp.array([1.0, 0, 0]), 1e-3, utilities)
    np.testing.assert_allclose(only_costs, 0.0, atol=1e-6)


def test_fit_recovers_data_simulated_from_a_known_lambda(data_template):
    true_p = np.asarray(
        w.predicted_p_head(
            jnp.asarray(TRUE_LAMBDA), TRUE_TEMPERATURE, jnp.asarray(data_template.utilities)
        )
    )
    head = np.random.default_rng(5).binomial(TRIALS, true_p)
    data = w.WeightData(data_template.conditions, data_template.utilities, head, TRIALS)
    result = experiment.run_fit(data, seed=2, num_warmup=300, num_samples=300, num_chains=2)
    # the posterior predictive reproduces the simulated proportions ...
    for row, p in zip(result.rows, true_p):
        assert abs(row["predicted_p_head"] - row["observed_p_head"]) < 0.03
        assert row["ci_low"] <= row["observed_p_head"] <= row["ci_high"]
        assert row["ci_low"] <= p <= row["ci_high"]
    # ... and the known weights and temperature lie inside the 95% intervals
    summary = result.summary
    for name, value in zip(("action", "effect", "goal"), TRUE_LAMBDA):
        low, high = summary.loc[f"lambda[{name}]", ["eti95_lb", "eti95_ub"]]
        assert low <= value <= high, (name, low, value, high)
    low, high = summary.loc["temperature", ["eti95_lb", "eti95_ub"]]
    assert low <= TRUE_TEMPERATURE <= high
    assert summary["r_hat"].max() < 1.1
    draws = result.samples["lambda"]
    np.testing.assert_allclose(draws.sum(axis=1), 1.0, rtol=1e-5)


def test_weights_model_rejects_bad_inputs(data_template):
    with pytest.raises(ValueError):
        w.fit_weight_model(
            w.WeightData(data_template.conditions, data_template.utilities[:1], [1, 1], [2, 2])
        )
    with pytest.raises(ValueError):
        w.fit_weight_model(data_template, temperature=-1.0)
    with pytest.raises(ValueError):
        experiment.build_data([1, 2, 3], [4, 4, 4], reward_samples={})


def test_command_line_writes_the_three_outputs(tmp_path, reward_samples, monkeypatch):
    monkeypatch.setattr(experiment, "fit_goal_posteriors", lambda config, seed: reward_samples)
    out = tmp_path / "fit"
    experiment.main(
        [
            "--out",
            str(out),
            "--num-warmup",
            "150",
            "--num-samples",
            "150",
            "--num-chains",
            "1",
            "--learners",
            "200",
            "--head-free",
            "10",
            "--trials-free",
            "14",
        ]
    )
    with open(out / "fit_weights.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert [r["condition"] for r in table] == list(experiment.CONDITIONS)
    assert tuple(table[0])[:5] == (
        "condition",
        "observed_p_head",
        "predicted_p_head",
        "ci_low",
        "ci_high",
    )
    assert float(table[0]["observed_p_head"]) == pytest.approx(10 / 14, abs=1e-5)
    assert float(table[1]["observed_p_head"]) == pytest.approx(3 / 14, abs=1e-5)
    with open(out / "fit_weights_summary.csv", newline="") as handle:
        summary = {r["parameter"]: r for r in csv.DictReader(handle)}
    assert set(summary) == {"lambda[action]", "lambda[effect]", "lambda[goal]", "temperature"}
    assert (out / "fit_weights.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_command_line_rejects_impossible_counts(tmp_path):
    with pytest.raises(SystemExit):
        experiment.main(["--out", str(tmp_path), "--head-free", "20", "--trials-free", "13"])
