"""Active querying: the criteria against hand-computed values, the loops, bad input."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest

from inference import trace_counts
from inference.tuning.adam import cosine_rates
from inference.workflows.active import (
    LaplaceDraws,
    absorbing_states,
    choose_state,
    laplace_reward_draws,
    learned_policy,
    query_loop,
    query_runs,
    queryable_states,
)
from inference.workflows.predictive import q_value_draws
from inference.workflows.query_criteria import (
    entropy,
    greedy_action_entropy,
    information_gain,
    policy_values,
    random_scores,
    value_at_risk,
)
from models import MDP, Demonstration
from models.birl import BIRLProblem
from models.demonstration import bucket_length
from models.planning import value_iteration
from models.priors import uniform_box
from models.worlds.gridworld import gridworld
from models.worlds.recycling import recycling_world

# Two states; action 0 stays, action 1 switches; discount 1/2.
STAY_SWITCH = np.array([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [1.0, 0.0]]])
GAMMA = 0.5
# A three-draw posterior over the state reward: r1 = (1, 0) twice, r2 = (0, 1) once.
DRAWS = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
# By hand: for r1, V* = (1 / (1 - g), g / (1 - g)) = (2, 1), so
# Q(0, .) = (1 + g 2, 1 + g 1) = (2, 1.5) and Q(1, .) = (g 1, g 2) = (0.5, 1); r2 mirrors it.
Q_R1 = [[2.0, 1.5], [0.5, 1.0]]
Q_R2 = [[0.5, 1.0], [2.0, 1.5]]


def _binary_entropy(p):
    return -p * math.log(p) - (1 - p) * math.log(1 - p)


def _sigmoid(x):
    return 1 / (1 + math.exp(-x))


@pytest.fixture(scope="module")
def two_state():
    mdp = MDP(STAY_SWITCH, discount=GAMMA)
    problem = BIRLProblem(mdp, eta=2.0)
    q_values = q_value_draws(problem, jnp.asarray(DRAWS), mdp)
    return mdp, q_values


def test_two_state_action_values_are_the_hand_computed_ones(two_state):
    _, q_values = two_state
    np.testing.assert_allclose(q_values, [Q_R1, Q_R2, Q_R1], atol=1e-4)


def test_active_sampling_is_the_entropy_of_the_greedy_action(two_state):
    _, q_values = two_state
    # state 0: stay under r1 (2 of 3 draws), switch under r2; state 1 the other way round
    expected = _binary_entropy(1 / 3)
    np.testing.assert_allclose(greedy_action_entropy(q_values), [expected, expected], rtol=1e-6)
    # a tie splits: every action optimal in every state is log 2 nats
    tied = jnp.zeros((3, 2, 2))
    np.testing.assert_allclose(greedy_action_entropy(tied), [math.log(2)] * 2, rtol=1e-6)
    np.testing.assert_allclose(entropy(jnp.array([1.0, 0.0, 0.0])), 0.0)


def test_value_at_risk_of_the_learned_policy(two_state):
    mdp, q_values = two_state
    policy = learned_policy(q_values)
    np.testing.assert_array_equal(policy, [0, 1])  # r1's optimal policy: stay, switch
    values = policy_values(mdp, jnp.asarray(DRAWS), policy)
    # under r1 the policy is optimal: V = (2, 1); under r2 state 0 stays on reward 0
    # forever (V = 0) and state 1 collects 1 then stays at 0 (V = 1), while V*_r2 = (1, 2)
    np.testing.assert_allclose(values, [[2, 1], [0, 1], [2, 1]], atol=1e-6)
    # losses per state over the draws: (0, 1, 0); sorted (0, 0, 1), the 0.95-quantile
    # interpolates at position 0.95 * 2 = 1.9: 0 + 0.9 * (1 - 0)
    np.testing.assert_allclose(value_at_risk(q_values, values, 0.95), [0.9, 0.9], atol=1e-4)
    np.testing.assert_allclose(value_at_risk(q_values, values, 0.5), [0.0, 0.0], atol=1e-4)


def test_information_gain_of_the_boltzmann_answer(two_state):
    _, q_values = two_state
    # eta = 2: P(stay at 0) = sigmoid(2 (2 - 1.5)) = sigmoid(1) under r1, sigmoid(-1) under r2
    mean = (2 * _sigmoid(1) + _sigmoid(-1)) / 3
    expected = _binary_entropy(mean) - _binary_entropy(_sigmoid(1))
    np.testing.assert_allclose(information_gain(q_values, 2.0), [expected, expected], rtol=1e-5)
    # draws that agree carry no information
    same = jnp.broadcast_to(jnp.asarray(Q_R1), (3, 2, 2))
    np.testing.assert_allclose(information_gain(same, 2.0), [0.0, 0.0], atol=1e-6)


def test_random_scores_and_ties_are_seeded_and_stay_in_the_mask():
    key = jax.random.key(3)
    np.testing.assert_array_equal(random_scores(key, 5), random_scores(key, 5))
    scores = jnp.array([1.0, 3.0, 3.0, 9.0, 3.0])
    mask = jnp.array([True, True, True, False, True])
    picks = jax.vmap(lambda k: choose_state(k, scores, mask))(jax.random.split(key, 300))
    counts = np.bincount(np.asarray(picks), minlength=5)
    assert counts[0] == counts[3] == 0  # not the best, and not queryable
    assert counts[1] > 50 and counts[2] > 50 and counts[4] > 50  # ties split uniformly


def test_absorbing_states_cannot_be_queried():
    world = recycling_world()
    absorbing = absorbing_states(world)
    assert [world.state_labels[i] for i in np.flatnonzero(absorbing)] == ["(∅, ∅)", "invalid"]
    assert queryable_states(world).sum() == 15
    with pytest.raises(ValueError, match="absorbing"):
        queryable_states(world, ["(Box, ∅)", "invalid"])
    with pytest.raises(ValueError, match="unknown state label"):
        queryable_states(world, ["(Box, Sock)"])
    with pytest.raises(ValueError, match="out of range"):
        queryable_states(world, [17])
    # a sparse world's extra absorbing state
    grid = gridworld(3, absorbing_goal=2, sparse=True)
    np.testing.assert_array_equal(np.flatnonzero(absorbing_states(grid)), [9])


def _grid_problem():
    mdp = gridworld(3)
    reward = np.zeros(9)
    reward[2] = 1.0
    true_q = np.asarray(value_iteration(mdp, jnp.asarray(reward)).q_values)
    return BIRLProblem(mdp, uniform_box(-1.0, 1.0), eta=5.0), true_q


def test_bad_input_is_refused_before_tracing():
    problem, true_q = _grid_problem()
    demo = Demonstration(problem.mdp, [0, 1], [2, 2])
    before = trace_counts()
    with pytest.raises(ValueError, match="unknown criterion 'entropy'"):
        query_runs(problem, [demo], true_q, criteria=["entropy"], budget=3)
    with pytest.raises(ValueError, match="unknown criterion"):
        query_loop(problem, demo, true_q, criterion="uncertainty", budget=3)
    for budget in (0, -1, 2.5):
        with pytest.raises(ValueError, match="budget must be an integer >= 1"):
            query_runs(problem, [demo], true_q, budget=budget)
        with pytest.raises(ValueError, match="budget must be an integer >= 1"):
            query_loop(problem, demo, true_q, criterion="random", budget=budget)
    with pytest.raises(ValueError, match="unknown state label"):
        query_runs(problem, [demo], true_q, budget=2, candidates=["(0,0)", "(9,9)"])
    absorbing = gridworld(3, absorbing_goal=2)
    problem_absorbing = BIRLProblem(absorbing, uniform_box(-1.0, 1.0), eta=5.0)
    demo_absorbing = Demonstration(absorbing, [0, 1], [2, 2])
    q_absorbing = np.zeros((10, 5))
    with pytest.raises(ValueError, match="absorbing"):
        query_loop(
            problem_absorbing, demo_absorbing, q_absorbing, criterion="random", budget=2,
            candidates=[0, 9],
        )  # fmt: skip
    with pytest.raises(ValueError, match=r"demonstrator_q must be \[S, A\]"):
        query_runs(problem, [demo], true_q[:3], budget=2)
    with pytest.raises(ValueError, match="fixed eta"):
        latent = BIRLProblem(problem.mdp, eta_prior=dist.Gamma(2.0, 1.0))
        query_runs(latent, [demo], true_q, budget=2)
    assert trace_counts() == before


@pytest.mark.slow
def test_query_runs_add_one_pair_per_query_and_repeat_with_the_seed():
    problem, true_q = _grid_problem()
    first = [Demonstration(problem.mdp, [0, 1], [2, 2]), Demonstration(problem.mdp, [6, 7], [3, 2])]
    budget, candidates = 4, [0, 1, 3, 4, 5, 7]
    options = {"budget": budget, "candidates": candidates, "seed": 5}
    approximation = LaplaceDraws(num_draws=8, steps=10, first_rounds=3)
    runs = query_runs(problem, first, true_q, approximation=approximation, **options)
    num_criteria = len(runs.criteria)
    assert runs.states.shape == runs.actions.shape == (num_criteria, 2, budget)
    assert runs.policies.shape == (num_criteria, 2, budget + 1, 9)
    demos = runs.demonstrations
    assert demos.states.shape == (num_criteria, 2, 2 + budget)
    np.testing.assert_array_equal(demos.weights, 1.0)  # every answer counts, once
    for c in range(num_criteria):  # the same first pairs under every criterion
        np.testing.assert_array_equal(demos.states[c, :, :2], [[0, 1], [6, 7]])
    np.testing.assert_array_equal(demos.states[..., 2:], runs.states)
    np.testing.assert_array_equal(demos.actions[..., 2:], runs.actions)
    assert np.isin(runs.states, candidates).all()
    assert np.all(np.isneginf(runs.scores[..., [2, 6, 8]]))  # not candidates
    again = query_runs(problem, first, true_q, approximation=approximation, **options)
    np.testing.assert_array_equal(again.states, runs.states)
    np.testing.assert_array_equal(again.actions, runs.actions)
    other = query_runs(problem, first, true_q, approximation=approximation, **options | {"seed": 6})
    assert not np.array_equal(other.states, runs.states)


@pytest.mark.slow
def test_laplace_draws_are_exact_for_a_gaussian_posterior():
    """With no data (weights zero) and a Normal prior the posterior is the prior."""
    mdp = MDP(STAY_SWITCH, discount=GAMMA)
    problem = BIRLProblem(mdp, dist.Normal(0.5, 2.0), eta=2.0)
    demo = Demonstration(mdp, [0, 1], [0, 1], weights=[0.0, 0.0])
    rates = cosine_rates(0.3, 40)
    mode, theta = jax.jit(laplace_reward_draws, static_argnums=6)(
        problem, demo, jax.random.key(0), jnp.zeros(2), rates, 5, 4000
    )
    # Adam's steps are about the step size whatever the gradient: its last ones, at 1%
    # of 0.3, leave the mode within about 0.01
    np.testing.assert_allclose(mode, [0.5, 0.5], atol=0.02)
    # 4000 draws: the mean's standard error is 2 / sqrt(4000) = 0.03, the sd's about 0.02
    np.testing.assert_allclose(np.mean(theta, axis=0), [0.5, 0.5], atol=0.12)
    np.testing.assert_allclose(np.std(theta, axis=0), [2.0, 2.0], atol=0.1)


@pytest.mark.slow
def test_query_loop_refits_compile_once_per_bucket_and_repeat_with_the_seed():
    problem, true_q = _grid_problem()
    first = Demonstration(problem.mdp, [0, 1, 3, 4, 6, 7], [2, 2, 3, 2, 3, 2])
    options = {"criterion": "active-sampling", "budget": 3, "num_warmup": 40}
    options |= {"refit_warmup": 15, "num_samples": 40, "seed": 2}
    before = trace_counts().get("sample", 0)
    loop = query_loop(problem, first, true_q, **options)
    # 6 pairs, then 7, 8, 9: the first fit (its own plan) and the refits of the
    # buckets 8 (7 and 8 pairs) and 16 (9 pairs)
    buckets = {bucket_length(n) for n in range(7, 10)}
    assert buckets == {8, 16}
    assert trace_counts()["sample"] - before <= 1 + len(buckets)
    assert len(loop.demonstration) == 6 + 3 and loop.states.shape == (3,)
    np.testing.assert_array_equal(loop.demonstration.states[6:], loop.states)
    np.testing.assert_array_equal(loop.demonstration.actions[6:], loop.actions)
    assert loop.policies.shape == (4, 9) and loop.scores.shape == (3, 9)
    middle = trace_counts()["sample"]
    again = query_loop(problem, first, true_q, **options)
    assert trace_counts()["sample"] == middle  # nothing compiled again
    np.testing.assert_array_equal(again.states, loop.states)
    np.testing.assert_array_equal(again.actions, loop.actions)
