"""Demonstrations as data: weights, padding, stacking, replaced actions."""

import numpy as np
import pytest
from conftest import THREE_STATE_TRANSITIONS

from models import MDP, BIRLProblem, Demonstration
from models.priors import uniform_box

TRANSITIONS = THREE_STATE_TRANSITIONS


@pytest.fixture
def mdp():
    return MDP(TRANSITIONS, discount=0.9)


def test_weights_scale_each_pair(mdp):
    problem = BIRLProblem(mdp, uniform_box(), eta=2.0)
    params = {"reward": np.array([0.2, -0.4, 0.9])}
    once = Demonstration(mdp, [0, 1, 2], [1, 0, 1])
    twice = Demonstration(mdp, [0, 0, 1, 2], [1, 1, 0, 1])
    weighted = Demonstration(mdp, [0, 1, 2], [1, 0, 1], weights=[2.0, 1.0, 1.0])
    np.testing.assert_allclose(
        float(problem.log_likelihood(params, weighted)),
        float(problem.log_likelihood(params, twice)),
        rtol=1e-6,
    )
    assert float(problem.log_likelihood(params, weighted)) < float(
        problem.log_likelihood(params, once)
    )


def test_padding_and_counts(mdp):
    demo = Demonstration(mdp, [2, 1], [1, 1])
    padded = demo.padded(5)
    assert len(padded) == 5
    np.testing.assert_array_equal(padded.weights, [1, 1, 0, 0, 0])
    np.testing.assert_array_equal(padded.counts(), demo.counts())  # padding is not counted
    with pytest.raises(ValueError, match="cannot pad 2 pairs to 1"):
        demo.padded(1)


def test_stack_pads_the_last_axis_and_replaces_actions(mdp):
    a = Demonstration(mdp, [0, 1, 2], [1, 0, 1])
    b = Demonstration(mdp, [2, 2, 0], [0, 0, 1])
    batch = Demonstration.stack([a, b])
    assert batch.batch_shape == (2,) and len(batch) == 3
    assert batch.padded(8).states.shape == (2, 8)
    other = a.with_actions(np.array([0, 0, 0]))
    np.testing.assert_array_equal(other.actions, [0, 0, 0])
    np.testing.assert_array_equal(other.states, a.states)
    with pytest.raises(ValueError, match="equally long"):
        Demonstration.stack([a, Demonstration(mdp, [0], [1])])
    with pytest.raises(ValueError, match="at least one"):
        Demonstration.stack([])


@pytest.mark.parametrize(
    "weights, message",
    [([1.0, -1.0], "non-negative"), ([1.0, np.nan], "finite"), ([1.0], "one entry per pair")],
)
def test_bad_weights(mdp, weights, message):
    with pytest.raises(ValueError, match=message):
        Demonstration(mdp, [0, 1], [1, 1], weights=weights)
