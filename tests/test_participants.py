"""The hierarchical model's wiring, and a second fit of the same structure not compiling."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro import handlers

from inference import trace_counts
from inference.workflows.participants import fit_participants
from models.learners import LearnerParams, trial_log_likelihoods
from models.participants import (
    demonstrated_conditions,
    num_local_states,
    participants_data,
    participants_model,
)
from models.trials import Columns, trials_from_table


def _design(seed=0, participants=3):
    """Each participant: a private block (state 0), a demonstrated one (state 1) and a
    demonstrated one in another condition (state 2); 10 trials each, every third watched."""
    rng = np.random.default_rng(seed)
    rows = {
        k: []
        for k in (
            "participant",
            "block",
            "trial",
            "state",
            "actor",
            "action",
            "outcome",
            "condition",
        )
    }
    for p in range(participants):
        for block, (state, condition) in enumerate([(0, "private"), (1, "good"), (2, "bad")]):
            for t in range(10):
                watched = condition != "private" and t % 3 == 1
                rows["participant"].append(f"p{p}")
                rows["block"].append(block)
                rows["trial"].append(t)
                rows["state"].append(state)
                rows["actor"].append("demonstrator" if watched else "self")
                rows["action"].append(int(rng.integers(0, 2)))
                rows["outcome"].append("NA" if watched else float(rng.integers(0, 2)))
                rows["condition"].append(condition)
    return trials_from_table(
        rows, num_states=3, num_actions=2, columns=Columns(condition="condition")
    )


@pytest.mark.parametrize("learner", ["private", "value_shaping", "goal_inference"])
def test_block_log_likelihoods_are_each_participants_learner(learner):
    trials = _design()
    data = participants_data(trials, eta=2.0)
    options = dict(
        learner=learner,
        num_states=num_local_states(data),
        num_actions=2,
        num_conditions=len(trials.conditions),
        demonstrated=demonstrated_conditions(trials),
        eta=2.0,
    )
    model = functools.partial(participants_model, **options)
    trace = handlers.trace(handlers.seed(model, 0)).get_trace(data)
    values = {name: site["value"] for name, site in trace.items() if site["type"] == "sample"}
    block = np.asarray(trace["block_log_lik"]["value"])
    alpha = jax.nn.sigmoid(values["mu_alpha"] + values["sd_alpha"] * values["z_alpha"])
    beta = jnp.exp(values["mu_beta"] + values["sd_beta"] * values["z_beta"])
    name = "lambda_G" if learner == "goal_inference" else "alpha_i"
    for p in range(trials.shape[0]):
        for b in range(trials.shape[1]):
            condition = trials.conditions[trials.block_conditions[p, b]]
            rate = 0.0
            if learner != "private" and condition != "private":
                at = demonstrated_conditions(trials).index(trials.block_conditions[p, b])
                rate = jax.nn.sigmoid(
                    values[f"mu_{name}"][at] + values[f"sd_{name}"] * values[f"z_{name}"][p]
                )
            params = LearnerParams(
                alpha=alpha[p],
                beta=beta[p],
                alpha_i=jnp.asarray(rate),
                weights=jnp.stack([1.0 - rate, jnp.asarray(rate)]),
                eta=jnp.asarray(2.0),
            )
            # the table's own states: the model renumbers them per block, which must not
            # change anything
            arrays = tuple(
                np.asarray(getattr(trials, f))[p, b]
                for f in ("states", "actions", "own", "watched", "outcomes", "seen")
            )
            expected = trial_log_likelihoods(
                learner, params, arrays, num_states=3, num_actions=2
            ).sum()
            np.testing.assert_allclose(block[p, b], expected, rtol=1e-6, atol=1e-9)


def test_demonstrated_conditions_leave_the_private_one_out():
    trials = _design()
    assert [trials.conditions[c] for c in demonstrated_conditions(trials)] == ["good", "bad"]


@pytest.mark.slow
def test_a_second_fit_of_the_same_structure_does_not_compile():
    sizes = dict(num_warmup=20, num_samples=20, num_chains=2)
    first = fit_participants(_design(0), "value_shaping", seed=0, **sizes)
    before = trace_counts().get("participants", 0)
    second = fit_participants(_design(1), "value_shaping", seed=1, **sizes)
    assert trace_counts()["participants"] == before
    assert first.idata.log_likelihood["block"].shape == (2, 20, 3, 3)
    a = first.idata.posterior["mu_alpha"].values
    b = second.idata.posterior["mu_alpha"].values
    assert not np.allclose(a, b)  # other data, other draws


def test_eta_is_refused_where_the_learner_does_not_use_it():
    with pytest.raises(ValueError, match="eta applies to the goal_inference learner only"):
        fit_participants(_design(), "private", eta=3.0)


@pytest.mark.parametrize(
    "learner", ["private", "goal_inference", "decision_biasing", "value_shaping"]
)
def test_dropping_watched_trials_keeps_every_block_log_likelihood(learner):
    # private, goal inference with eta fixed and decision biasing with its bias read
    # from the data ignore watched trials: the compact data (own trials only, a
    # shorter scan) must give every block the same log-likelihood as the memory's
    trials = _design()
    full = participants_data(trials, eta=2.0)
    compact = participants_data(trials, eta=2.0, learner=learner)
    own = compact["own"]
    assert own.sum() == full["own"].sum() and not compact["watched"].any()
    # each block's own trials come first: a block's count of them is a prefix of trues
    counts = own.sum(-1, keepdims=True)
    assert np.array_equal(own, np.arange(own.shape[-1]) < counts)
    options = dict(
        learner=learner,
        num_states=num_local_states(full),
        num_actions=2,
        num_conditions=len(trials.conditions),
        demonstrated=demonstrated_conditions(trials),
        eta=2.0,
    )
    model = functools.partial(participants_model, **options)
    logs = [
        np.asarray(
            handlers.trace(handlers.seed(model, 3)).get_trace(data)["block_log_lik"]["value"]
        )
        for data in (full, compact)
    ]
    np.testing.assert_allclose(logs[1], logs[0], rtol=1e-6, atol=1e-9)


def test_centred_and_non_centred_models_agree_where_their_parameters_do():
    # the same participants' values, drawn centred (theta) or as mu + sd z: the same
    # block log-likelihoods
    trials = _design()
    data = participants_data(trials, eta=2.0)
    options = dict(
        learner="value_shaping",
        num_states=num_local_states(data),
        num_actions=2,
        num_conditions=len(trials.conditions),
        demonstrated=demonstrated_conditions(trials),
        eta=2.0,
    )
    plain = functools.partial(participants_model, centred=(), **options)
    trace = handlers.trace(handlers.seed(plain, 5)).get_trace(data)
    values = {k: v["value"] for k, v in trace.items() if v["type"] == "sample"}
    for name in ("alpha", "beta"):
        values[f"theta_{name}"] = values[f"mu_{name}"] + values[f"sd_{name}"] * values.pop(
            f"z_{name}"
        )
    centred = handlers.condition(
        functools.partial(participants_model, centred=("alpha", "beta"), **options), values
    )
    again = handlers.trace(handlers.seed(centred, 6)).get_trace(data)
    np.testing.assert_allclose(
        again["block_log_lik"]["value"], trace["block_log_lik"]["value"], rtol=1e-6, atol=1e-9
    )
    with pytest.raises(ValueError, match="centred may name"):
        fit_participants(trials, "private", centred=("alpha_i",))


def test_auto_centring_follows_the_fewest_own_choices(monkeypatch):
    import models.participants as participants

    trials = _design()  # 24 own choices per participant: far fewer than the threshold
    fewest = int(trials.own_choice_counts().min())
    assert participants.resolve_centred("auto", trials) == ()
    monkeypatch.setattr(participants, "AUTO_CENTRED_MIN_OWN_CHOICES", fewest)
    assert participants.resolve_centred("auto", trials) == participants.CENTRED
    monkeypatch.setattr(participants, "AUTO_CENTRED_MIN_OWN_CHOICES", fewest + 1)
    assert participants.resolve_centred("auto", trials) == ()
    assert participants.resolve_centred(("beta",), trials) == ("beta",)
    with pytest.raises(ValueError, match="centred may name"):
        participants.resolve_centred("automatic", trials)
