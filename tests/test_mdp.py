"""MDP and Demonstration construction and the ValueErrors for malformed input."""

import jax
import numpy as np
import pytest
from conftest import THREE_STATE_TRANSITIONS, random_mdp_arrays

from models import MDP, BIRLProblem, Demonstration, uniform_box
from models.mdp import MIN_SPARSE_STATES, prefers_sparse
from models.planning import value_iteration
from models.worlds.gridworld import gridworld


def test_dense_and_sparse_forms_agree(rng):
    probs = random_mdp_arrays(rng, 5, 3, sparsity=0.5)
    dense = MDP(probs, 0.9)
    succ = np.tile(np.arange(5), (3, 5, 1))
    sparse = MDP(successors=succ, successor_probs=probs, discount=0.9)
    values = rng.normal(size=5)
    np.testing.assert_allclose(dense.expected_next(values), sparse.expected_next(values))
    np.testing.assert_allclose(sparse.dense_transitions(), probs)
    policy = rng.dirichlet(np.ones(3), size=5)
    np.testing.assert_allclose(dense.policy_transitions(policy), sparse.policy_transitions(policy))
    expected = np.einsum("axy,y->xa", probs, values)
    np.testing.assert_allclose(dense.expected_next(values), expected)


def _dense_from_successors(successors, probs, num_states):
    """The dense tensor by an explicit loop (independent of MDP's scatter)."""
    dense = np.zeros((successors.shape[0], num_states, num_states))
    for (a, x, k), p in np.ndenumerate(probs):
        dense[a, x, successors[a, x, k]] += p
    return dense


@pytest.mark.parametrize("seed", range(6))
def test_shared_successor_form_matches_the_given_one(seed):
    """Re-indexing to per-state shared successors keeps every distribution and backup.

    Random successor lists with repeats and zero probabilities; the shared form is
    taken when it is narrow enough and must then list the same states for every action.
    """
    rng = np.random.default_rng(seed)
    num_actions, num_states, width = 3, 7, 3
    successors = rng.integers(0, num_states, (num_actions, num_states, width))
    if seed % 2:  # every action reaches the same neighbourhood, as in a gridworld
        successors = np.stack([rng.permuted(successors[0], axis=1) for _ in range(num_actions)])
    probs = rng.random((num_actions, num_states, width))
    probs[rng.random(probs.shape) < 0.3] = 0.0
    probs[..., 0] += 0.1
    probs /= probs.sum(-1, keepdims=True)
    mdp = MDP(successors=successors, successor_probs=probs, discount=0.9)
    dense = _dense_from_successors(successors, probs, num_states)
    np.testing.assert_allclose(mdp.dense_transitions(), dense, atol=1e-6)
    values = rng.normal(size=num_states)
    np.testing.assert_allclose(
        mdp.expected_next(values), np.einsum("axy,y->xa", dense, values), rtol=1e-5, atol=1e-6
    )
    if seed % 2:
        assert mdp.shared_successors and mdp.num_successors <= width
    # every state's predecessors (through any action), padded with the state itself
    lists = np.asarray(mdp.predecessors)
    for state in range(num_states):
        reaching = set(np.nonzero(dense[:, :, state].max(0) > 0)[0].tolist())
        padding = {state} if len(reaching) < lists.shape[1] else set()
        assert set(lists[state].tolist()) == reaching | padding
    assert lists.shape[1] == max(1, max(np.count_nonzero(dense.max(0), axis=0)))
    if mdp.shared_successors:
        assert np.all(np.asarray(mdp.indices) == np.asarray(mdp.indices[:1]))


def test_shared_successor_gradient_matches_the_dense_one(rng):
    """d/dV and d/dP of the shared form's backup equal the dense einsum's."""
    grid = gridworld(4, slip=0.2, sparse=True, absorbing_goal=3)
    assert grid.shared_successors
    dense = MDP(np.asarray(grid.dense_transitions()), 0.9, storage="dense")
    weights = rng.normal(size=(grid.num_states, grid.num_actions))
    values = rng.normal(size=grid.num_states).astype(np.float32)

    def objective(mdp, v):
        return jax.numpy.sum(weights * jax.numpy.tanh(mdp.expected_next(v)))

    np.testing.assert_allclose(
        jax.grad(objective, argnums=1)(grid, values),
        jax.grad(objective, argnums=1)(dense, values),
        rtol=1e-5,
        atol=1e-6,
    )


def test_wide_successor_lists_keep_their_form():
    """When actions lead to disjoint states the shared form would be A times wider."""
    num_states = 6
    successors = np.stack(
        [(np.arange(num_states)[:, None] + 2 * a + np.arange(2)) % num_states for a in range(3)]
    )
    probs = np.full(successors.shape, 0.5)
    mdp = MDP(successors=successors, successor_probs=probs, discount=0.9)
    assert not mdp.shared_successors and mdp.num_successors == 2


def test_stay_probabilities_match_the_dense_diagonal():
    """Sparse successor lists (K < S) and the dense tensor give the same P_a(x, x)."""
    sparse = gridworld(3, slip=0.2, sparse=True, absorbing_goal=2)
    dense = MDP(np.asarray(sparse.dense_transitions()), 0.9, storage="dense")
    diagonal = np.einsum("axx->ax", np.asarray(dense.probs))
    for state in range(sparse.num_states):
        np.testing.assert_allclose(sparse.stay_probabilities(state), diagonal[:, state], atol=1e-7)
        np.testing.assert_allclose(dense.stay_probabilities(state), diagonal[:, state])
    np.testing.assert_allclose(sparse.stay_probabilities(9), 1.0)  # the absorbing state


def _disjoint_lists(rng, num_actions, num_states, width):
    """``[A, S, S]`` dense tensor whose actions lead to disjoint ``width`` successors each,
    so no shared form exists and the sparse form gathers ``A S width`` values."""
    successors = (
        np.arange(num_states)[None, :, None]
        + width * np.arange(num_actions)[:, None, None]
        + np.arange(width)
    ) % num_states
    probs = rng.dirichlet(np.ones(width), size=(num_actions, num_states))
    return _dense_from_successors(successors, probs, num_states)


def _storage_cases():
    """``(name, dense [A, S, S], storage the auto rule must pick)``."""
    rng = np.random.default_rng(3)
    grid = np.array(gridworld(7, slip=0.2, sparse=True).dense_transitions(), np.float64)
    grid /= grid.sum(-1, keepdims=True)
    big = gridworld(12, slip=0.1, sparse=True, absorbing_goal=5)
    big = np.array(big.dense_transitions(), np.float64)
    big /= big.sum(-1, keepdims=True)
    return [
        ("gridworld 7x7", grid, "sparse"),
        ("gridworld 12x12 + absorbing", big, "sparse"),
        ("per-action lists K = S / 8", _disjoint_lists(rng, 3, 64, 8), "sparse"),
        ("dense random", random_mdp_arrays(rng, 50, 3), "dense"),
        ("half zeros", random_mdp_arrays(rng, 60, 2, sparsity=0.5), "dense"),
    ]


STORAGE_CASES = _storage_cases()


@pytest.mark.parametrize("name, probs, expected", STORAGE_CASES, ids=[c[0] for c in STORAGE_CASES])
@pytest.mark.slow
def test_auto_storage_keeps_values_q_values_and_gradients(name, probs, expected):
    """The stored form is an implementation detail: value iteration cannot tell them apart."""
    dense = MDP(probs, 0.9, storage="dense")
    other = MDP(probs, 0.9, storage="sparse" if expected == "dense" else "auto")
    assert MDP(probs, 0.9).storage == expected
    assert dense.storage == "dense" and other.storage == "sparse"
    np.testing.assert_allclose(other.dense_transitions(), probs, atol=1e-15)
    reward = np.random.default_rng(1).normal(size=probs.shape[1])
    for kind in ("hard", "soft"):
        solutions = [value_iteration(m, reward, backup_kind=kind) for m in (dense, other)]
        np.testing.assert_allclose(solutions[1].values, solutions[0].values, rtol=1e-9)
        np.testing.assert_allclose(solutions[1].q_values, solutions[0].q_values, rtol=1e-9)
    weights = np.random.default_rng(2).normal(size=probs.shape[1])

    def objective(reward, mdp):
        return jax.numpy.sum(weights * value_iteration(mdp, reward, backup_kind="soft").values)

    (dr_dense, dm_dense), (dr_other, dm_other) = [
        jax.grad(objective, (0, 1), allow_int=True)(reward, m) for m in (dense, other)
    ]
    np.testing.assert_allclose(dr_other, dr_dense, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(dm_other.discount, dm_dense.discount, rtol=1e-8)
    # d/dP in the stored layout: the dense gradient at the entries the lists keep (the
    # zero-probability padding slots repeat a listed state, and carry its gradient)
    kept = np.where(np.asarray(other.probs) > 0, np.asarray(dm_other.probs), 0.0)
    dp_other = _dense_from_successors(np.asarray(other.indices), kept, probs.shape[1])
    dp_dense = np.where(probs > 0, np.asarray(dm_dense.probs), 0.0)
    np.testing.assert_allclose(dp_other, dp_dense, rtol=1e-8, atol=1e-10)


def test_auto_storage_follows_the_measured_threshold(rng):
    """Sparse from 48 states once a sweep gathers at most an eighth of the dense entries."""
    assert prefers_sparse(3, 64, 3 * 64 * 8) and not prefers_sparse(3, 64, 3 * 64 * 9)
    assert not prefers_sparse(5, MIN_SPARSE_STATES - 1, MIN_SPARSE_STATES - 1)
    assert MDP(_disjoint_lists(rng, 3, 64, 8), 0.9).storage == "sparse"
    assert MDP(_disjoint_lists(rng, 3, 64, 9), 0.9).storage == "dense"
    # the shared form gathers S K values, not A S K: K = 20 of S = 64 is still cheap
    shared = np.zeros((3, 64, 64))
    for a in range(3):
        shared[a] = _disjoint_lists(rng, 1, 64, 20)[0]
    mdp = MDP(shared, 0.9)
    assert mdp.storage == "sparse" and mdp.shared_successors and mdp.num_successors == 20
    assert MDP(np.asarray(gridworld(6).dense_transitions()), 0.9).storage == "dense"  # 36 states
    assert gridworld(7).storage == "sparse"


def test_storage_forces_the_form(rng):
    probs = random_mdp_arrays(rng, 5, 3, sparsity=0.5)
    sparse = MDP(probs, 0.9, storage="sparse")
    assert sparse.is_sparse and sparse.num_successors <= 5
    np.testing.assert_allclose(sparse.dense_transitions(), probs, atol=1e-7)
    large = np.asarray(gridworld(12, sparse=True).dense_transitions())
    assert not MDP(large, 0.9, storage="dense").is_sparse
    lists = gridworld(3, sparse=True)
    succ, succ_probs = np.asarray(lists.indices), np.asarray(lists.probs)
    as_dense = MDP(successors=succ, successor_probs=succ_probs, discount=0.9, storage="dense")
    assert as_dense.storage == "dense" and as_dense.probs.shape == (5, 9, 9)
    np.testing.assert_allclose(as_dense.probs, lists.dense_transitions(), atol=1e-7)
    assert MDP(successors=succ, successor_probs=succ_probs, discount=0.9).is_sparse


def test_bad_storage_and_validation_before_conversion():
    with pytest.raises(ValueError, match="storage must be 'auto', 'dense' or 'sparse'"):
        MDP(np.ones((1, 2, 2)) / 2, 0.9, storage="csr")
    # a mostly-zero tensor that auto would store sparse is checked in its dense form
    probs = np.array(gridworld(12, sparse=True).dense_transitions(), np.float64)
    probs[3, 70] *= 0.5
    with pytest.raises(ValueError, match=r"transitions is not stochastic: .*action 3, state 70"):
        MDP(probs, 0.9)
    probs[3, 70, 0] = -0.1
    with pytest.raises(ValueError, match=r"transitions\[3, 70, 0\] is negative"):
        MDP(probs, 0.9, storage="sparse")


def test_mdp_is_a_pytree(rng):
    mdp = MDP(random_mdp_arrays(rng, 4, 2), 0.5, state_labels="abcd")
    leaves, treedef = jax.tree.flatten(mdp)
    rebuilt = jax.tree.unflatten(treedef, leaves)
    assert rebuilt.state_labels == ("a", "b", "c", "d")
    doubled = jax.jit(lambda m: m.discount * 2)(mdp)
    assert float(doubled) == 1.0


@pytest.mark.parametrize(
    "probs, match",
    [
        (np.ones((2, 3)), "rank 3"),
        (np.ones((2, 3, 4)) / 4, "equal last two axes"),
        (np.full((1, 2, 2), 0.4), r"action 0, state 0 sums to 0.8"),
        (np.array([[[1.2, -0.2], [0.5, 0.5]]]), r"transitions\[0, 0, 1\] is negative"),
        (np.array([[[np.nan, 1.0], [0.5, 0.5]]]), "not finite"),
    ],
)
def test_bad_transitions(probs, match):
    with pytest.raises(ValueError, match=match):
        MDP(probs, 0.9)


def test_row_named_in_error():
    probs = np.tile(np.eye(3), (2, 1, 1))
    probs[1, 2] = [0.5, 0.5, 0.5]
    with pytest.raises(ValueError, match="action 1, state 2 sums to 1.5"):
        MDP(probs, 0.9)


@pytest.mark.parametrize("discount", [1.0, 1.5, -0.1, np.nan])
def test_bad_discount(discount):
    with pytest.raises(ValueError, match="0 <= gamma < 1"):
        MDP(np.ones((1, 2, 2)) / 2, discount)


def test_bad_labels():
    probs = np.ones((2, 2, 2)) / 2
    with pytest.raises(ValueError, match="state_labels has 3 entries"):
        MDP(probs, 0.9, state_labels=["a", "b", "c"])
    with pytest.raises(ValueError, match="unique; 'u' appears"):
        MDP(probs, 0.9, action_labels=["u", "u"])


def test_bad_sparse_form():
    succ = np.zeros((1, 2, 2), int)
    with pytest.raises(ValueError, match=r"successors\[0, 1, 1\] = 5 is not a state"):
        bad = succ.copy()
        bad[0, 1, 1] = 5
        MDP(successors=bad, successor_probs=np.full((1, 2, 2), 0.5), discount=0.9)
    with pytest.raises(ValueError, match="both be"):
        MDP(successors=succ, successor_probs=np.ones((1, 2, 3)) / 3, discount=0.9)
    with pytest.raises(ValueError, match="either a dense"):
        MDP(np.ones((1, 2, 2)) / 2, successors=succ, successor_probs=np.ones((1, 2, 2)) / 2)
    with pytest.raises(ValueError, match="integer state indices"):
        MDP(successors=succ.astype(float), successor_probs=np.ones((1, 2, 2)) / 2)


def test_demonstration_labels_and_indices():
    mdp = gridworld(2)
    demo = Demonstration(mdp, ["(0,0)", 1], ["right", 0])
    np.testing.assert_array_equal(demo.states, [0, 1])
    np.testing.assert_array_equal(demo.actions, [2, 0])
    pairs = Demonstration.from_pairs(mdp, [(0, "down"), ("(1,1)", "stay")])
    np.testing.assert_array_equal(pairs.states, [0, 3])
    np.testing.assert_array_equal(pairs.counts().sum(), 2)


@pytest.mark.parametrize(
    "states, actions, match",
    [
        ([], [], "empty"),
        ([0, 4], [0, 0], r"state index 4 is out of range \[0, 4\)"),
        ([0], [7], r"action index 7 is out of range \[0, 5\)"),
        ([-1], [0], "out of range"),
        (["nowhere"], [0], "unknown state label 'nowhere'"),
        ([0], ["jump"], "unknown action label 'jump'"),
        ([0, 1], [0], "pair up"),
        (np.array([0.5]), [0], "integer"),
    ],
)
def test_bad_demonstration(states, actions, match):
    with pytest.raises(ValueError, match=match):
        Demonstration(gridworld(2), states, actions)


def test_problem_validation():
    mdp = gridworld(2)
    with pytest.raises(ValueError, match="eta must be a positive finite"):
        BIRLProblem(mdp, uniform_box(), eta=0.0)
    with pytest.raises(ValueError, match="eta must be a positive finite"):
        BIRLProblem(mdp, uniform_box(), eta=float("nan"))
    with pytest.raises(ValueError, match="does not broadcast"):
        import numpyro.distributions as dist

        BIRLProblem(mdp, dist.Normal(np.zeros(3), 1.0))
    other = Demonstration(gridworld(3), [0], [0])
    with pytest.raises(ValueError, match="built for 9 states"):
        BIRLProblem(mdp, uniform_box()).check_demonstration(other)


def test_problem_backup_reads_planning():
    """The backup every model uses: value iteration's defaults unless planning says otherwise."""
    mdp = gridworld(2)
    assert BIRLProblem(mdp, uniform_box()).backup == ("hard", 1.0)
    soft = BIRLProblem(
        mdp, uniform_box(), planning={"backup_kind": "soft", "soft_temperature": 0.5}
    )
    assert soft.backup == ("soft", 0.5)


def _bandit(num_states=1):
    """Every action leads to the same place: only a state-action reward can tell them apart."""
    return MDP(np.ones((2, num_states, num_states)) / num_states, discount=0.9)


@pytest.mark.parametrize("num_states", [1, 3])
def test_a_state_reward_that_cannot_tell_the_actions_apart_is_refused(num_states):
    import numpyro.distributions as dist

    from inference import fit
    from models import BIRLProblem, Demonstration, StateActionReward

    mdp = _bandit(num_states)
    assert mdp.actions_differ() is False
    demo = Demonstration(mdp, [0, 0, 0], [1, 1, 0])
    with pytest.raises(ValueError, match="cannot tell this MDP's actions apart.*StateActionReward"):
        fit(mdp, demo, dist.Normal(0.0, 1.0), num_warmup=10, num_samples=10)
    with pytest.raises(ValueError, match="cannot tell this MDP's actions apart"):
        BIRLProblem(mdp, dist.Normal(0.0, 1.0))
    BIRLProblem(mdp, dist.Normal(0.0, 1.0), reward_model=StateActionReward(num_states, 2))


def test_actions_differ_on_successor_lists_whatever_their_order():
    probs = np.array([[[0.3, 0.7], [1.0, 0.0]], [[0.7, 0.3], [1.0, 0.0]]])  # [A, S, K]
    listed = {"successor_probs": probs, "discount": 0.9, "storage": "sparse"}
    same = MDP(successors=np.array([[[0, 1], [1, 0]], [[1, 0], [1, 1]]]), **listed)
    other = MDP(successors=np.array([[[0, 1], [1, 0]], [[0, 1], [1, 0]]]), **listed)
    assert same.actions_differ() is False
    assert other.actions_differ() is True
    assert MDP(THREE_STATE_TRANSITIONS, discount=0.9).actions_differ() is True
