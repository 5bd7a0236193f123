"""Coincident policy boundaries, found once when the MDP is built, against the dense rows."""

import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import random_mdp_arrays

from inference import NUTS, Rewards, default_route
from inference.kernels.refractive.sampler import check_refractive
from models import MDP, BIRLProblem
from models.worlds.gridworld import gridworld


def brute_force_partners(dense: np.ndarray):
    """``{(x, a, b): {d: [c...]}}`` of another state ``y``'s planes ``(y, c, d)`` whose
    normal ``(P_c - P_d)(y)`` is a positive multiple of ``(P_a - P_b)(x)``, and the
    partner states, by comparing every pair of normals of the dense rows."""
    num_actions, num_states, _ = dense.shape
    normals = {}
    for x in range(num_states):
        for a in range(num_actions):
            for b in range(num_actions):
                normal = dense[a, x] - dense[b, x]
                if np.abs(normal).max() > 1e-12:
                    normals[x, a, b] = normal
    found, states = {}, {}
    for (x, a, b), here in normals.items():
        for (y, c, d), there in normals.items():
            parallel = np.allclose(there * (here @ here), here * (there @ here), atol=1e-12)
            if y != x and parallel and there @ here > 0:
                found.setdefault((x, a, b), {}).setdefault(d, []).append(c)
                states.setdefault((x, a, b), set()).add(y)
    return found, states


@pytest.mark.parametrize("absorbing_goal", [None, 8])
def test_the_partners_are_every_positively_parallel_normal_of_the_dense_rows(absorbing_goal):
    mdp = gridworld(3, sparse=True, absorbing_goal=absorbing_goal)
    dense = np.asarray(
        gridworld(3, absorbing_goal=absorbing_goal).probs, dtype=np.float64
    )  # [A, S, S]
    found, states = brute_force_partners(dense)
    assert found  # the gridworld's planes V_y = V_z are two states' each
    assert mdp.plane_sharing == max(len(s) for s in states.values()) + 1 == 2
    table_states, table_actions = map(np.asarray, mdp.plane_partners)
    num_actions = dense.shape[0]
    for x, a, b in np.ndindex(table_states.shape):
        if (x, a, b) not in found:
            assert table_states[x, a, b] == -1
            assert (table_actions[x, a, b] == -1).all()
            continue
        assert {int(table_states[x, a, b])} == states[x, a, b]
        for d in range(num_actions):  # of equal rows (one region), the first action
            want = min(found[x, a, b][d]) if d in found[x, a, b] else -1
            assert table_actions[x, a, b, d] == want


@pytest.mark.parametrize("storage", ["dense", "sparse"])
def test_distinct_rows_are_the_pairs_of_actions_whose_rows_differ(storage):
    """A move into a wall has the row of staying put: those actions share a region."""
    dense = np.asarray(gridworld(3, absorbing_goal=8).probs, dtype=np.float64)  # [A, S, S]
    mdp = MDP(dense, 0.9, storage=storage)
    differ = np.abs(dense[:, None] - dense[None, :]).max(-1) > 1e-12  # [a, b, S]
    want = np.moveaxis(differ, -1, 0)  # [S, a, b]
    assert (~want & ~np.eye(dense.shape[0], dtype=bool)).any()  # equal rows of two actions
    np.testing.assert_array_equal(np.asarray(mdp.distinct_rows) > 0.5, want)
    rounded = dense.astype(np.float32).astype(np.float64)
    rounded /= rounded.sum(-1, keepdims=True)
    np.testing.assert_array_equal(
        MDP(rounded, 0.9, storage=storage).distinct_rows, mdp.distinct_rows
    )


def test_float32_rounded_rows_give_the_same_partners():
    """Transitions rounded to float32 (as loaded from such a file) differ by about
    1e-8 from the exact ones: the same planes still coincide."""
    exact = np.asarray(gridworld(4).probs, dtype=np.float64)
    rounded = exact.astype(np.float32).astype(np.float64)
    rounded /= rounded.sum(-1, keepdims=True)
    left, right = MDP(exact, 0.9), MDP(rounded.astype(np.float32), 0.9)
    for one, two in zip(left.plane_partners, right.plane_partners):
        np.testing.assert_array_equal(one, two)


def test_a_random_mdp_has_no_coincident_planes(rng):
    for storage in ("dense", "sparse"):
        mdp = MDP(random_mdp_arrays(rng, 20, 4, sparsity=0.5), 0.9, storage=storage)
        assert mdp.plane_sharing == 1
        for table in mdp.plane_partners:
            assert (np.asarray(table) == -1).all()


def test_a_plane_of_three_states_is_refused_by_the_exact_kernel():
    """States 0, 1 and 2 each choose between moving to 3 and to 4: their planes are
    all ``V_3 = V_4``, which the exact kernel cannot meet as one boundary."""
    num_states = 5
    to_three, to_four = np.zeros((num_states, num_states)), np.zeros((num_states, num_states))
    to_three[:3, 3] = to_four[:3, 4] = 1.0
    to_three[3:, 3:] = to_four[3:, 3:] = np.eye(2)  # 3 and 4 stay
    mdp = MDP(np.stack([to_three, to_four]), 0.9)
    assert mdp.plane_sharing == 3
    problem = BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0)
    with pytest.raises(ValueError, match="3 states share"):
        check_refractive(problem)
    assert default_route(problem) == (NUTS(), Rewards())
