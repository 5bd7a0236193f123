"""``fit(init_theta=...)``: chains start where they are told, in either parameterisation."""

import numpy as np
import numpyro.distributions as dist
import pytest

from inference import fit
from models import MDP, Demonstration

TRANSITIONS = np.array(
    [
        [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
        [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
    ]
)
# a frozen kernel (one tiny fixed step, no warm-up) draws its start back, up to 1e-5
FROZEN = {"num_warmup": 0, "num_samples": 1, "num_chains": 1}
FROZEN_KERNEL = {"step_size": 1e-6, "adapt_step_size": False, "max_tree_depth": 1}


@pytest.fixture(scope="module")
def task():
    mdp = MDP(TRANSITIONS, 0.9)
    return mdp, Demonstration(mdp, states=[0, 1, 2], actions=[1, 1, 0])


@pytest.mark.parametrize("parameterisation", ["reward", "values"])
def test_chains_start_at_init_theta(task, parameterisation):
    """In value space the start is the optimal values of ``init_theta``; its reward comes back."""
    mdp, demo = task
    theta = np.array([0.7, -1.2, 0.3])
    post = fit(
        mdp,
        demo,
        dist.Normal(0.0, 1.0),
        parameterisation=parameterisation,
        init_theta=theta,
        kernel_kwargs=FROZEN_KERNEL,
        **FROZEN,
    )
    np.testing.assert_allclose(post.samples["reward"][0, 0], theta, atol=1e-3)


def test_a_map_on_the_box_boundary_is_moved_inside(task):
    mdp, demo = task
    post = fit(
        mdp,
        demo,
        dist.Uniform(-1.0, 1.0),
        init_theta=np.array([1.0, -1.0, 0.0]),
        kernel_kwargs=FROZEN_KERNEL,
        **FROZEN,
    )
    draw = post.samples["reward"][0, 0]
    assert np.all(np.abs(draw) < 1.0)
    np.testing.assert_allclose(draw, [1.0, -1.0, 0.0], atol=1e-3)


@pytest.mark.parametrize(
    "theta, options, match",
    [
        (np.zeros(2), {}, "shape"),
        (np.array([0.0, np.nan, 0.0]), {}, "non-finite"),
        (np.array([0.0, 3.0, 0.0]), {"prior": dist.Uniform(-1.0, 1.0)}, "support"),
        (np.zeros(3), {"mass_matrix": "laplace"}, "Laplace"),
        (np.zeros(3), {"method": "policywalk"}, "nuts and mh"),
    ],
)
def test_bad_init_theta(task, theta, options, match):
    mdp, demo = task
    options = {"prior": dist.Normal(0.0, 1.0), **options}
    with pytest.raises(ValueError, match=match):
        fit(mdp, demo, init_theta=theta, **FROZEN, **options)
