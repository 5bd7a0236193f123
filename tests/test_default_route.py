"""fit's default kernel: the exact value-space sampler where it applies, else NUTS on rewards."""

import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import THREE_STATE_TRANSITIONS

from inference import NUTS, Laplace, RefractiveNUTS, Rewards, Values, default_route, fit
from models import MDP, BIRLProblem, Demonstration, PartialStateReward, StateActionReward
from models.priors import uniform_box

REFRACTIVE = (RefractiveNUTS(), Values())
ON_REWARDS = (NUTS(), Rewards())


def _ring(num_states=9, absorbing=False):
    """Action 0 stays, action 1 moves on (from the last state too, unless absorbing)."""
    stay = np.eye(num_states)
    move = np.roll(np.eye(num_states), 1, axis=1)
    if absorbing:
        move[-1] = stay[-1]
    return MDP(np.stack([stay, move]), discount=0.9)


@pytest.mark.parametrize(
    "options, route",
    [
        ({"prior": dist.Normal(0.0, 1.0)}, REFRACTIVE),
        ({"prior": dist.Normal(0.0, 1.0).expand([9]).to_event(1)}, REFRACTIVE),
        (
            {"prior": dist.Normal(0.0, 1.0), "reward_model": PartialStateReward(9, {8: 0.0})},
            REFRACTIVE,  # on the ring that ends in the absorbing state 8
        ),
        # the paper's box on 9 values: the exact kernel is slower there
        ({"prior": uniform_box(-1.0, 1.0)}, ON_REWARDS),
        ({"prior": dist.Laplace(0.0, 1.0)}, ON_REWARDS),  # not measured: stays on rewards
        ({"prior": dist.Normal(0.0, 1.0), "eta_prior": dist.Gamma(2.0, 1.0)}, ON_REWARDS),
        (
            {
                "prior": dist.Normal(0.0, 1.0),
                "planning": {"backup_kind": "soft", "soft_temperature": 0.5},
            },
            ON_REWARDS,
        ),
        ({"prior": dist.Normal(0.0, 1.0), "reward_model": StateActionReward(9, 2)}, ON_REWARDS),
    ],
)
def test_the_default_route_follows_the_problem(options, route):
    eta = {} if "eta_prior" in options else {"eta": 1.0}
    problem = BIRLProblem(_ring(absorbing="reward_model" in options), **options, **eta)
    assert default_route(problem) == route


def test_the_default_is_refractive_from_8_to_4096_free_values():
    from inference.fit import MIN_REFRACTIVE_VALUES
    from inference.tuning.laplace import MAX_DIMENSION

    def route(mdp):
        return default_route(BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0))

    assert route(MDP(THREE_STATE_TRANSITIONS, discount=0.9)) == ON_REWARDS
    assert route(_ring(MIN_REFRACTIVE_VALUES - 1)) == ON_REWARDS
    assert route(_ring(MIN_REFRACTIVE_VALUES)) == REFRACTIVE
    assert route(_ring(MAX_DIMENSION)) == REFRACTIVE
    assert route(_ring(MAX_DIMENSION + 1)) == ON_REWARDS


def test_under_a_box_the_default_is_refractive_from_64_to_4096_free_values():
    from inference.fit import MIN_REFRACTIVE_BOX_VALUES
    from inference.tuning.laplace import MAX_DIMENSION

    def route(mdp, prior=uniform_box(-1.0, 1.0)):
        return default_route(BIRLProblem(mdp, prior, eta=1.0))

    assert route(_ring(MIN_REFRACTIVE_BOX_VALUES - 1)) == ON_REWARDS
    assert route(_ring(MIN_REFRACTIVE_BOX_VALUES)) == REFRACTIVE
    assert route(_ring(MAX_DIMENSION)) == REFRACTIVE
    assert route(_ring(MAX_DIMENSION + 1)) == ON_REWARDS
    # the bound is the box's: a Normal prior on as many values is refractive already
    assert route(_ring(MIN_REFRACTIVE_BOX_VALUES - 1), dist.Normal(0.0, 1.0)) == REFRACTIVE


def test_the_default_metric_follows_the_size_and_the_prior():
    """The dense metric shrunk toward the windows' diagonals on small problems; Laplace
    adapted to the warm-up (fixed where the warm-up is too short for its window) from
    fit's size for the Laplace metric, averaged from its size for the averaged one;
    under a box the dense shrunk one (diagonal without a window)."""
    from inference import Dense, Diagonal
    from inference.fit import (
        AVERAGED_LAPLACE_DRAWS,
        MIN_AVERAGED_METRIC_VALUES,
        MIN_LAPLACE_METRIC_VALUES,
        default_metric,
    )

    normal = dist.Normal(0.0, 1.0)
    small = BIRLProblem(_ring(MIN_LAPLACE_METRIC_VALUES - 1), normal)
    assert default_metric(small, num_warmup=500) == Dense(shrinkage=True)
    assert default_metric(small, num_warmup=100) == Dense(shrinkage=True)  # one window
    assert default_metric(small, num_warmup=10) == Laplace()  # no window: the fixed one
    assert default_metric(BIRLProblem(_ring(MIN_LAPLACE_METRIC_VALUES), normal), 500) == (
        Laplace(adapt=True)
    )
    below = BIRLProblem(_ring(MIN_AVERAGED_METRIC_VALUES - 1), normal)
    at = BIRLProblem(_ring(MIN_AVERAGED_METRIC_VALUES), normal)
    assert default_metric(below, num_warmup=500) == Laplace(adapt=True)
    assert default_metric(below, num_warmup=10) == Laplace()
    assert default_metric(at, num_warmup=500) == Laplace(average=AVERAGED_LAPLACE_DRAWS)
    boxed = BIRLProblem(_ring(MIN_AVERAGED_METRIC_VALUES), uniform_box(-1.0, 1.0))
    assert default_metric(boxed, num_warmup=500) == Dense(shrinkage=True)
    assert default_metric(boxed, num_warmup=19) == Diagonal()  # no window to adapt in


@pytest.mark.slow
def test_under_a_box_the_default_metric_is_dense_and_shrunk():
    from inference import Dense
    from inference.fit import MIN_REFRACTIVE_BOX_VALUES

    mdp = _ring(MIN_REFRACTIVE_BOX_VALUES)
    demo = Demonstration(mdp, [0, 1, 2, 1], [1, 1, 0, 1])
    post = fit(mdp, demo, uniform_box(-1.0, 1.0), eta=1.0, num_warmup=20, num_samples=10)
    ran = (post.kernel, post.parameterisation, post.metric)
    assert ran == REFRACTIVE + (Dense(shrinkage=True),)
    reward = np.asarray(post.samples["reward"])
    assert np.all(np.abs(reward) <= 1.0)


def test_options_of_the_other_route_name_the_default():
    from inference.fit import MIN_LAPLACE_METRIC_VALUES

    mdp = _ring(MIN_LAPLACE_METRIC_VALUES)  # the Laplace metric, which sets the starts
    demo = Demonstration(mdp, [0, 1, 2], [1, 1, 0])
    normal = dist.Normal(0.0, 1.0)
    with pytest.raises(ValueError, match="init_theta.*RefractiveNUTS.*default.*kernel=NUTS"):
        fit(mdp, demo, normal, init_theta=np.zeros(MIN_LAPLACE_METRIC_VALUES))
    mdp = _ring()
    demo = Demonstration(mdp, [0, 1, 2], [1, 1, 0])
    # a metric given with the default route is the refractive kernel's own, checked as such
    with pytest.raises(ValueError, match="Laplace.adapt=True. needs a warm-up window"):
        fit(mdp, demo, normal, metric=Laplace(adapt=True), num_warmup=10)


@pytest.mark.slow
def test_a_short_warm_up_keeps_the_fixed_laplace_metric():
    mdp = _ring()
    demo = Demonstration(mdp, [0, 1, 2, 1], [1, 1, 0, 1])
    post = fit(mdp, demo, dist.Normal(0.0, 1.0), num_warmup=10, num_samples=10, num_chains=1)
    assert (post.kernel, post.parameterisation, post.metric) == REFRACTIVE + (Laplace(),)
