"""Fitting lambda and the choice temperature to head/hand counts (models.weights)."""

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import fit_weights as experiment
from experiments import light_box
from inference.runtime.programs import trace_counts
from inference.workflows.weights import WeightModelFit, fit_weight_model
from models import weights as w

# The same small light-box learner as tests/test_light_box.py
SMALL = light_box.LightBoxConfig(num_warmup=300, num_samples=500, num_chains=2)
FIT_SEED = 11

TRUE_LAMBDA = np.array([0.15, 0.25, 0.6])
TRUE_CHOICE_TEMPERATURE = 0.1
TRIALS = np.array([400, 400])


@pytest.fixture(scope="module")
def reward_samples():
    return light_box.reward_samples_of(light_box.fit_goal_posteriors(SMALL, FIT_SEED))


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


@pytest.mark.slow
def test_p_head_is_a_smooth_function_of_lambda_and_choice_temperature(data_template):
    utilities = jnp.asarray(data_template.utilities)
    assert utilities.shape == (2, 400, 3, 2)

    def total(params):
        lam = jax.nn.softmax(params[:3])
        return jnp.sum(w.predicted_p_head(lam, jnp.exp(params[3]), utilities))

    grad = jax.grad(total)(jnp.array([0.1, -0.3, 0.4, np.log(0.1)]))
    assert np.all(np.isfinite(grad)) and np.any(np.abs(grad) > 1e-3)
    p = np.asarray(w.predicted_p_head(jnp.asarray(TRUE_LAMBDA), TRUE_CHOICE_TEMPERATURE, utilities))
    assert np.all((0 < p) & (p < 1))
    # the model itself reproduces the paper: more imitation after a hands-free teacher
    assert p[0] > p[1] + 0.2
    # only Q_A (the hand is cheaper), nearly greedy: nobody uses the head
    only_costs = w.predicted_p_head(jnp.array([1.0, 0, 0]), 1e-3, utilities)
    np.testing.assert_allclose(only_costs, 0.0, atol=1e-6)


@pytest.mark.slow
def test_fit_recovers_data_simulated_from_a_known_lambda(data_template):
    true_p = np.asarray(
        w.predicted_p_head(
            jnp.asarray(TRUE_LAMBDA), TRUE_CHOICE_TEMPERATURE, jnp.asarray(data_template.utilities)
        )
    )
    head = np.random.default_rng(5).binomial(TRIALS, true_p)
    data = w.WeightData(data_template.conditions, data_template.utilities, head, TRIALS)
    result = experiment.run_fit(data, seed=2, num_warmup=300, num_samples=300, num_chains=2)
    # the posterior predictive reproduces the simulated proportions ...
    for row, p in zip(result.rows, true_p):
        observed = row["observed_p_head_fraction"]
        low, high = row["ci_low_fraction"], row["ci_high_fraction"]
        assert abs(row["predicted_p_head_fraction"] - observed) < 0.03
        assert low <= observed <= high
        assert low <= p <= high
    # ... and the known weights and choice temperature lie inside the 95% intervals
    summary = result.summary
    for name, value in zip(("action", "effect", "goal"), TRUE_LAMBDA):
        low, high = summary.loc[f"lambda[{name}]", ["eti95_lb", "eti95_ub"]]
        assert low <= value <= high, (name, low, value, high)
    low, high = summary.loc["choice_temperature", ["eti95_lb", "eti95_ub"]]
    assert low <= TRUE_CHOICE_TEMPERATURE <= high
    assert summary["r_hat"].max() < 1.1
    draws = result.samples["lambda"]
    np.testing.assert_allclose(draws.sum(axis=1), 1.0, rtol=1e-5)


@pytest.mark.slow  # a fitted posterior: seconds
def test_weights_model_rejects_bad_inputs(data_template):
    with pytest.raises(ValueError):
        fit_weight_model(
            w.WeightData(data_template.conditions, data_template.utilities[:1], [1, 1], [2, 2])
        )
    with pytest.raises(ValueError):
        fit_weight_model(data_template, choice_temperature=-1.0)
    with pytest.raises(ValueError, match="seed"):
        fit_weight_model(data_template, seed=-1)
    with pytest.raises(ValueError):
        experiment.build_data([1, 2, 3], [4, 4, 4], reward_samples={})


def _synthetic_data(head=(5, 2), trials=(10, 10), *, num_learners=20, seed=0):
    """Two conditions of random utilities: the structure of the experiment's data."""
    utilities = np.random.default_rng(seed).normal(size=(2, num_learners, 3, 2))
    return w.WeightData(("a", "b"), utilities, np.asarray(head), np.asarray(trials), action=1)


@pytest.mark.parametrize(
    "kwargs, error",
    [
        ({"num_warmup": -1}, ValueError),
        ({"num_samples": 0}, ValueError),
        ({"num_chains": 1.5}, ValueError),
        ({"target_accept_prob": 1.0}, ValueError),
        ({"concentration": 0.0}, ValueError),
        ({"choice_temperature_log_sd": -1.0}, ValueError),
        ({"choice_temperature": np.inf}, ValueError),
        ({"temperature": 0.1}, TypeError),
    ],
)
def test_fit_options_are_refused_before_tracing(kwargs, error):
    before = trace_counts().get("participants", 0)
    with pytest.raises(error):
        fit_weight_model(_synthetic_data(), **kwargs)
    assert trace_counts().get("participants", 0) == before


@pytest.mark.parametrize("action", [2, -1, 0.5, True])
def test_the_counted_action_must_index_the_utilities(action):
    utilities = _synthetic_data().utilities
    with pytest.raises(ValueError, match="action"):
        fit_weight_model(w.WeightData(("a", "b"), utilities, [1, 1], [2, 2], action=action))


@pytest.mark.slow  # two small fits: seconds
def test_a_second_fit_of_the_same_structure_does_not_compile():
    sizes = dict(num_warmup=100, num_samples=50, num_chains=2)
    first = fit_weight_model(_synthetic_data(head=(5, 2)), seed=3, **sizes)
    before = trace_counts().get("participants", 0)
    second = fit_weight_model(_synthetic_data(head=(1, 8)), seed=3, **sizes)
    assert trace_counts().get("participants", 0) == before  # other counts: the same program
    again = fit_weight_model(_synthetic_data(head=(1, 8)), seed=3, **sizes)
    assert trace_counts().get("participants", 0) == before
    assert isinstance(second, WeightModelFit)
    for site in ("lambda", "choice_temperature", "p_head"):
        np.testing.assert_array_equal(second.samples[site], again.samples[site])
    # the counts are data, not constants of the program
    assert not np.array_equal(first.samples["lambda"], second.samples["lambda"])

    assert second.samples["lambda"].shape == (2, 50, 3)
    assert second.samples["p_head"].shape == (2, 50, 2)
    assert second.samples["choice_temperature"].shape == (2, 50)
    assert set(second.stats) >= {"diverging", "num_steps", "accept_prob", "potential_energy"}
    assert second.stats["diverging"].shape == (2, 50)
    flat = second.get_samples()
    assert flat["lambda"].shape == (100, 3)
    np.testing.assert_array_equal(flat["lambda"][50:], second.samples["lambda"][1])
    np.testing.assert_allclose(flat["lambda"].sum(axis=1), 1.0, rtol=1e-5)

    tree = second.idata
    assert {"posterior", "sample_stats", "observed_data"} <= set(tree.children)
    assert tree["posterior"]["lambda"].dims == ("chain", "draw", "source")
    assert list(tree["posterior"]["lambda"].coords["source"].values) == list(w.SOURCES)
    assert tree["posterior"]["p_head"].dims == ("chain", "draw", "condition")
    assert list(tree["observed_data"]["head"].values) == [1, 8]
    assert tree["observed_data"]["head"].dims == ("condition",)
    assert {"diverging", "n_steps", "lp", "acceptance_rate"} <= set(tree["sample_stats"])

    # a fixed choice temperature: its value is data too
    fixed = fit_weight_model(_synthetic_data(), choice_temperature=0.2, **sizes)
    before = trace_counts().get("participants", 0)
    other = fit_weight_model(_synthetic_data(), choice_temperature=0.5, **sizes)
    assert trace_counts().get("participants", 0) == before
    assert "choice_temperature" not in fixed.samples
    assert not np.array_equal(fixed.samples["p_head"], other.samples["p_head"])


@pytest.mark.slow
def test_run_and_write_give_the_four_outputs(tmp_path, reward_samples):
    config = experiment.FitWeightsConfig(
        head=(10, 3),
        trials=(14, 14),
        num_warmup=150,
        num_samples=150,
        num_chains=1,
        num_learners=200,
        learner=SMALL,
    )
    out = tmp_path / "fit"
    paths = experiment.write(experiment.run(config, reward_samples), out)
    assert [p.name for p in paths] == [
        "fit_weights_summary.csv",
        "fit_weights.csv",
        "fit_weights.png",
        "fit_weights_posterior.nc",
    ]
    with open(out / "fit_weights.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert [r["condition"] for r in table] == list(experiment.CONDITIONS)
    assert tuple(table[0])[:5] == (
        "condition",
        "observed_p_head_fraction",
        "predicted_p_head_fraction",
        "ci_low_fraction",
        "ci_high_fraction",
    )
    assert float(table[0]["observed_p_head_fraction"]) == pytest.approx(10 / 14, abs=1e-5)
    assert float(table[1]["observed_p_head_fraction"]) == pytest.approx(3 / 14, abs=1e-5)
    with open(out / "fit_weights_summary.csv", newline="") as handle:
        summary = {r["parameter"]: r for r in csv.DictReader(handle)}
    assert set(summary) == {
        "lambda[action]",
        "lambda[effect]",
        "lambda[goal]",
        "choice_temperature",
    }
    assert (out / "fit_weights.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"head": (20, 3), "trials": (13, 14)},
        {"head": (1, 2, 3), "trials": (4, 4, 4)},
        {"num_learners": 0},
        {"num_warmup": -1},
        {"seed": -1},
        {"choice_temperature": 0.0},
    ],
)
def test_config_rejects_impossible_settings(kwargs):
    with pytest.raises(ValueError):
        experiment.FitWeightsConfig(**kwargs)


# -- the count model as the given_utilities case of the participants' model ------------------


def _numpy_log_likelihood(lam, temperature, utilities, head, trials, action):
    """Sum over the learners of log p(choice), written as a loop over learners."""
    total = 0.0
    for c in range(utilities.shape[0]):
        probs = np.zeros(utilities.shape[-1])
        for m in range(utilities.shape[1]):
            q = (
                lam[0] * utilities[c, m, 0]
                + lam[1] * utilities[c, m, 1]
                + lam[2] * utilities[c, m, 2]
            )
            e = np.exp((q - q.max()) / temperature)
            probs += e / e.sum()
        probs /= utilities.shape[1]
        for learner in range(trials[c]):
            chosen = action if learner < head[c] else 1 - action
            total += np.log(probs[chosen])
    return total


def test_the_given_utilities_likelihood_equals_a_loop_over_learners():
    from numpyro.handlers import substitute, trace

    from models.participants import given_utilities_inputs, participants_model

    data = _synthetic_data(head=(7, 2), trials=(9, 11))
    trials = w.weight_trials(data)
    assert trials.shape == (20, 1, 1) and trials.conditions == ("a", "b")
    inputs, options = given_utilities_inputs(trials, data.utilities)
    lam, temperature = np.array([0.2, 0.3, 0.5]), 0.7
    model = substitute(
        participants_model, {"lambda": jnp.asarray(lam), "choice_temperature": temperature}
    )
    sites = trace(model).get_trace(inputs, **options)
    got = float(sites["block_log_lik"]["value"].sum())
    want = _numpy_log_likelihood(lam, temperature, data.utilities, data.head, data.trials, 1)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # the deterministic choice probabilities are the counted model's p_head
    p_choice = np.asarray(sites["p_choice"]["value"])
    np.testing.assert_allclose(p_choice.sum(-1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(
        p_choice[:, 1], w.predicted_p_head(lam, temperature, data.utilities, action=1), rtol=1e-6
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(utilities=np.zeros((3, 4, 3, 2))), "utilities must be"),
        (dict(utilities=np.full((2, 4, 3, 2), np.nan)), "finite"),
        (dict(choice_options={"concentration": -1.0}), "concentration"),
        (dict(centred=("alpha",)), "centre"),
        (dict(eta=2.0), "eta"),
        (dict(utilities=None), "needs utilities"),
    ],
)
def test_given_utilities_refuses_what_does_not_apply(change, message):
    from inference.workflows.participants import fit_participants

    data = _synthetic_data()
    kwargs = dict(utilities=data.utilities) | change
    before = trace_counts().get("participants", 0)
    with pytest.raises(ValueError, match=message):
        fit_participants(w.weight_trials(data), "given_utilities", **kwargs)
    assert trace_counts().get("participants", 0) == before


def test_given_utilities_refuses_watched_trials_more_states_and_learners_options():
    from inference.workflows.participants import fit_participants
    from models.trials import trials_from_table

    utilities = np.zeros((1, 2, 3, 2))

    def table(actors, states):
        n = len(actors)
        rows = dict(participant=[0] * n, block=[0] * n, trial=list(range(n)), state=states)
        return trials_from_table(
            rows | dict(actor=actors, action=[0] * n, outcome=[""] * n), num_states=2, num_actions=2
        )

    watched = table(["demonstrator", "self"], [0, 0])
    with pytest.raises(ValueError, match="watched"):
        fit_participants(watched, "given_utilities", utilities=utilities)
    with pytest.raises(ValueError, match="one choice state"):
        fit_participants(table(["self", "self"], [0, 1]), "given_utilities", utilities=utilities)
    with pytest.raises(ValueError, match="apply to 'given_utilities' only"):
        fit_participants(watched, "private", utilities=utilities)
    with pytest.raises(TypeError, match="no options"):
        fit_participants(
            table(["self"], [0]), "given_utilities", utilities=utilities, choice_options={"t": 1}
        )


def test_counts_of_one_action_of_three_are_refused():
    utilities = np.zeros((2, 4, 3, 3))
    with pytest.raises(ValueError, match="two actions"):
        fit_weight_model(w.WeightData(("a", "b"), utilities, [1, 1], [2, 2]))


def _grid_posterior_mean(utilities, head, trials, action, temperature, points=400):
    """Posterior mean of lambda under the flat Dirichlet prior, by a grid on the simplex."""
    from scipy.stats import binom

    step = 1.0 / points
    a, e = np.meshgrid((np.arange(points) + 0.5) * step, (np.arange(points) + 0.5) * step)
    inside = a + e < 1.0
    lam = np.stack([a[inside], e[inside], 1.0 - a[inside] - e[inside]], axis=-1)  # [G, 3]
    p = np.asarray(
        jax.vmap(lambda x: w.predicted_p_head(x, temperature, utilities, action))(jnp.asarray(lam))
    )
    log_post = binom.logpmf(head, trials, p).sum(-1)
    weight = np.exp(log_post - log_post.max())
    return (weight[:, None] * lam).sum(0) / weight.sum()


@pytest.mark.slow  # a fit of 2 x 2000 draws: seconds
def test_the_weights_posterior_matches_a_grid_on_the_simplex():
    # fixed temperature: lambda's posterior is 2-d, exact on a grid. Each of the two free
    # coordinates is judged within 4 of its MCSE (two-sided normal 6.3e-5 each, so the
    # false-failure rate is at most 1.3e-4 by the union bound)
    import arviz as az

    data = _synthetic_data(head=(14, 3), trials=(20, 20))
    fit = fit_weight_model(data, seed=5, num_warmup=500, num_samples=2000, choice_temperature=0.5)
    exact = _grid_posterior_mean(data.utilities, data.head, data.trials, data.action, 0.5)
    draws = fit.samples["lambda"]
    for k in (0, 1):
        mean = draws[..., k].mean()
        mcse = float(az.mcse(draws[..., k], method="mean"))
        assert abs(mean - exact[k]) < 4 * mcse, (k, mean, exact[k], mcse)


def test_counts_of_two_conditions_of_one_name_are_refused():
    utilities = np.zeros((2, 4, 3, 2))
    with pytest.raises(ValueError, match="condition names must be distinct"):
        w.weight_trials(w.WeightData(("a", "a"), utilities, [1, 1], [2, 2]))
