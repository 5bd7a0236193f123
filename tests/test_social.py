"""The combiner of Eq. 1: the three utilities, their scale, the mixing and the policy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from models import MDP
from models import social as s
from models.planning import value_iteration

TRANSITIONS = np.array(
    [
        [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
        [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
    ]
)


@pytest.fixture(scope="module")
def mdp():
    return MDP(TRANSITIONS, 0.9, state_labels=("a", "b", "c"), action_labels=("x", "y"))


@pytest.fixture(scope="module")
def utilities(mdp):
    return s.social_utilities(
        mdp,
        costs=[1.0, 2.0],
        reward_samples=np.random.default_rng(1).uniform(-1, 1, (50, 3)),
        effect_states=["c"],
    )


# -- weights on the simplex --------------------------------------------------------------


def test_weights_on_the_simplex_pass():
    np.testing.assert_allclose(s.check_weights([0.2, 0.3, 0.5]), [0.2, 0.3, 0.5])
    batch = s.check_weights([[1, 0, 0], [0, 0.5, 0.5]])
    assert batch.shape == (2, 3)
    # round-off below the tolerance is clipped, not rejected
    assert s.check_weights([-1e-9, 0.5, 0.5 + 1e-9]).min() == 0.0


@pytest.mark.parametrize(
    "weights",
    [
        [0.5, 0.5, 0.5],
        [0.2, 0.2, 0.2],
        [-0.1, 0.6, 0.5],
        [1.0, 0.0],
        [[0.3, 0.3, 0.3, 0.1]],
        [np.nan, 0.5, 0.5],
        1.0,
    ],
)
def test_weights_off_the_simplex_raise(weights):
    with pytest.raises(ValueError):
        s.check_weights(weights)


def test_q_star_rejects_off_simplex_weights(utilities):
    with pytest.raises(ValueError, match="sum to 1"):
        s.q_star([0.5, 0.5, 0.5], utilities)
    with pytest.raises(ValueError, match="non-negative"):
        s.q_star([1.2, -0.2, 0.0], utilities)


def test_q_star_is_the_convex_combination(utilities):
    q_goal_mean = utilities.q_goal.mean(axis=0)
    np.testing.assert_allclose(s.q_star([1, 0, 0], utilities), utilities.q_action)
    np.testing.assert_allclose(s.q_star([0, 1, 0], utilities), utilities.q_effect)
    np.testing.assert_allclose(s.q_star([0, 0, 1], utilities), q_goal_mean, rtol=1e-6)
    np.testing.assert_allclose(s.q_star([0, 0, 1], utilities, draw=3), utilities.q_goal[3])
    expected = 0.2 * utilities.q_action + 0.3 * utilities.q_effect + 0.5 * q_goal_mean
    np.testing.assert_allclose(s.q_star([0.2, 0.3, 0.5], utilities), expected, rtol=1e-6)


# -- the three utilities ------------------------------------------------------------------


def test_action_utility_is_minus_the_cost(mdp):
    np.testing.assert_allclose(s.action_utility(mdp, [1.0, 3.0]), [[-1, -3]] * 3)
    per_state = np.arange(6.0).reshape(3, 2)
    np.testing.assert_allclose(s.action_utility(mdp, per_state), -per_state)


@pytest.mark.parametrize("costs", [[-1.0, 2.0], [1.0, 2.0, 3.0], np.ones((2, 3)), [np.inf, 1.0]])
def test_action_utility_rejects_bad_costs(mdp, costs):
    with pytest.raises(ValueError):
        s.action_utility(mdp, costs)


def test_effect_utility_target_states_is_value_iteration(mdp):
    q_effect = s.effect_utility(mdp, target_states=["c"], value=2.0)
    expected = value_iteration(mdp, jnp.array([0.0, 0.0, 2.0])).q_values
    np.testing.assert_allclose(q_effect, expected)
    # the effect is valued where it holds and propagated to the other states
    assert np.all(np.asarray(q_effect) > 0)


def test_effect_utility_of_a_transition(mdp):
    # the observed change b -> c, by any action: reward P_a(b, c) at (b, a)
    q_any = s.effect_utility(mdp, transition=("b", None, "c"))
    reward = np.zeros((3, 2))
    reward[1] = TRANSITIONS[:, 1, 2]
    np.testing.assert_allclose(q_any, value_iteration(mdp, jnp.asarray(reward)).q_values)
    # only by action y
    q_y = s.effect_utility(mdp, transition=("b", "y", "c"))
    reward = np.zeros((3, 2))
    reward[1, 1] = TRANSITIONS[1, 1, 2]
    np.testing.assert_allclose(q_y, value_iteration(mdp, jnp.asarray(reward)).q_values)


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"target_states": ["c"], "transition": ("a", None, "b")},
        {"target_states": []},
        {"target_states": ["nowhere"]},
        {"transition": ("a", "b")},
        {"target_states": ["c"], "value": 0.0},
        {"target_states": ["c"], "value": -1.0},
    ],
)
def test_effect_utility_rejects_bad_effects(mdp, kwargs):
    with pytest.raises(ValueError):
        s.effect_utility(mdp, **kwargs)


def test_goal_utility_plans_every_draw_in_the_given_world(mdp, rng):
    rewards = rng.uniform(-1, 1, (5, 3))
    q_goal = s.goal_utility(mdp, rewards)
    assert q_goal.shape == (5, 3, 2)
    expected = jax.vmap(lambda r: value_iteration(mdp, r).q_values)(jnp.asarray(rewards))
    np.testing.assert_allclose(q_goal, expected)
    one = value_iteration(mdp, rewards[2]).q_values
    np.testing.assert_allclose(q_goal[2], one)
    # state-action rewards too
    assert s.goal_utility(mdp, rng.uniform(-1, 1, (4, 3, 2))).shape == (4, 3, 2)


@pytest.mark.parametrize("shape", [(3,), (5, 4), (0, 3), (5, 3, 3)])
def test_goal_utility_rejects_bad_shapes(mdp, shape):
    with pytest.raises(ValueError):
        s.goal_utility(mdp, np.zeros(shape))


def test_teacher_and_learner_worlds_must_share_spaces(mdp):
    other = MDP(TRANSITIONS, 0.9, state_labels=("a", "b", "z"))
    s.check_same_spaces(mdp, MDP(TRANSITIONS[::-1], 0.5))
    with pytest.raises(ValueError, match="state_labels"):
        s.check_same_spaces(mdp, other)
    with pytest.raises(ValueError, match="same states"):
        s.check_same_spaces(mdp, MDP(np.ones((2, 2, 2)) / 2, 0.9))


# -- scale ---------------------------------------------------------------------------------


def test_minmax_maps_each_table_onto_the_unit_interval(rng):
    tables = rng.normal(size=(4, 3, 2)) * 10
    normalised = np.asarray(s.normalise_utility(tables))
    assert np.allclose(normalised.min(axis=(1, 2)), 0) and np.allclose(normalised.max((1, 2)), 1)
    # a constant table carries no preference: it becomes 0
    assert np.all(np.asarray(s.normalise_utility(np.full((3, 2), 7.0))) == 0)
    np.testing.assert_array_equal(s.normalise_utility(tables, "none"), tables)
    with pytest.raises(ValueError):
        s.normalise_utility(tables, "zscore")


def test_normalised_goal_utility_is_invariant_to_affine_maps_of_the_reward(mdp, rng):
    """BIRL identifies the reward only up to positive affine maps; Q_G~ ignores them."""
    rewards = rng.uniform(-1, 1, (6, 3))
    base = s.normalise_utility(s.goal_utility(mdp, rewards))
    moved = s.normalise_utility(s.goal_utility(mdp, 3.0 * rewards + 5.0))
    np.testing.assert_allclose(base, moved, atol=1e-6)


# -- the learner's policy --------------------------------------------------------------------


def test_greedy_policy_splits_ties_evenly():
    q_values = jnp.array([[1.0, 1.0, 0.0], [0.0, 2.0, 1.0]])
    np.testing.assert_allclose(s.learner_policy(q_values), [[0.5, 0.5, 0], [0, 1, 0]])


def test_boltzmann_policy(rng):
    q_values = rng.normal(size=(3, 2))
    policy = s.learner_policy(q_values, rule="boltzmann", choice_temperature=0.5)
    np.testing.assert_allclose(policy, jax.nn.softmax(q_values / 0.5, axis=-1))
    with pytest.raises(ValueError):
        s.learner_policy(q_values, rule="boltzmann", choice_temperature=0.0)
    with pytest.raises(ValueError):
        s.learner_policy(q_values, rule="epsilon")


@pytest.mark.slow  # a statistical run: frequencies of many simulated draws
def test_simulated_choices_follow_the_policy(utilities):
    weights = np.array([[0.0, 0.0, 1.0], [0.3, 0.3, 0.4], [1.0, 0.0, 0.0]])
    choices = s.simulate_choices(
        0, weights, utilities, 0, num_runs=4000, rule="boltzmann", choice_temperature=0.2
    )
    assert choices.shape == (3, 4000)
    # one draw per run: p(action) = mean over the draws of the per-draw policy
    for w, row in zip(weights, choices):
        q = s.mix(jnp.asarray(w), utilities.q_action, utilities.q_effect, utilities.q_goal)
        expected = np.asarray(jax.nn.softmax(q[:, 0] / 0.2, axis=-1)).mean(axis=0)
        observed = np.bincount(row, minlength=2) / row.size
        np.testing.assert_allclose(observed, expected, atol=4 * np.sqrt(0.25 / row.size))
    # pure Q_A (costs 1 < 2): the greedy learner always takes the cheaper action
    greedy = s.simulate_choices(1, [1.0, 0.0, 0.0], utilities, 0, num_runs=100)
    assert greedy.shape == (100,) and np.all(greedy == 0)


def test_simulated_choices_are_reproducible(utilities):
    weights = [[0.0, 0.5, 0.5], [0.5, 0.0, 0.5]]
    first = s.simulate_choices(7, weights, utilities, 1, num_runs=300, draws_per_run=3)
    again = s.simulate_choices(7, weights, utilities, 1, num_runs=300, draws_per_run=3)
    other = s.simulate_choices(8, weights, utilities, 1, num_runs=300, draws_per_run=3)
    np.testing.assert_array_equal(first, again)
    assert np.any(first != other)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"weights": [0.5, 0.6, 0.0]},
        {"state": 3},
        {"num_runs": 0},
        {"draws_per_run": 0},
        {"seed": -1},
        {"rule": "boltzmann", "choice_temperature": -1.0},
    ],
)
def test_simulate_choices_validates_before_running(utilities, kwargs):
    args = {"seed": 0, "weights": [0.0, 0.5, 0.5], "state": 0, "num_runs": 10, **kwargs}
    seed, weights, state = args.pop("seed"), args.pop("weights"), args.pop("state")
    with pytest.raises(ValueError):
        s.simulate_choices(seed, weights, utilities, state, **args)
