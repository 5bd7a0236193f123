"""Simulation-based calibration: ranks, the tests of uniformity, and SBC of the samplers.

The machinery is checked where the posterior is known exactly: a conjugate normal
model, and the BIRL posterior on PolicyWalk's lattice enumerated point by point.
There calibrated draws must pass and wrong ones (a shifted posterior, the posterior
of other data) must fail, so the check can fail. The samplers themselves are
checked in the slow tier with a fixed seed.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro.distributions import constraints

from inference import MAP, MH, PolicyWalk, trace_counts
from inference.workflows.calibration import (
    calibrate,
    draw_truths,
    lattice_prior,
    sbc_ranks,
    simulate_demonstrations,
    uniformity_p_values,
)
from models import MDP, BIRLProblem
from tests.conftest import THREE_STATE_TRANSITIONS

STATES = np.tile(np.arange(3), 4)


def _problem(prior=None, **kw):
    return BIRLProblem(MDP(THREE_STATE_TRANSITIONS, discount=0.9), prior, **kw)


def _pit(ranks, num_ranks, seed=1):
    u = np.random.default_rng(seed).uniform(size=ranks.shape)
    return (ranks + u) / (num_ranks + 1)


# -- ranks and p-values ----------------------------------------------------------------------------


def test_ranks_match_a_hand_count():
    truths = np.array([[0.5, -1.0], [2.0, 0.0]])
    draws = np.array(
        [
            [[0.1, -2.0], [0.7, 0.0], [0.4, -1.5], [0.9, 3.0]],  # 2 below 0.5; 2 below -1
            [[2.5, -0.1], [1.0, 0.2], [3.0, 0.3], [1.9, 0.4]],  # 2 below 2.0; 1 below 0
        ]
    )
    assert sbc_ranks(truths, draws).tolist() == [[2, 2], [2, 1]]
    # ties (within atol) are split at random: 1 below and 2 tied gives a rank in 1..3
    tied = np.array([[[0.0], [1.0], [1.0 + 1e-9], [2.0]]])
    ranks = [int(sbc_ranks([[1.0]], tied, jax.random.key(s), atol=1e-6)[0, 0]) for s in range(60)]
    assert set(ranks) == {1, 2, 3}
    with pytest.raises(ValueError, match="give a key"):
        sbc_ranks([[1.0]], tied, atol=1e-6)


def _conjugate_sbc(shift: float, num_simulations=400, num_ranks=49, seed=0):
    """Normal mean, prior N(0, 1), 5 observations N(theta, 1): exact posterior draws."""
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=(num_simulations, 2))
    data = theta[:, None] + rng.normal(size=(num_simulations, 5, 2))
    precision = 1 + 5
    mean, sd = data.sum(1) / precision, precision**-0.5
    draws = mean[:, None] + sd * rng.normal(size=(num_simulations, num_ranks, 2)) + shift * sd
    ranks = sbc_ranks(theta, draws)
    return uniformity_p_values(_pit(ranks, num_ranks))


def test_exact_posterior_draws_pass_and_shifted_ones_fail():
    # family level 1%, Bonferroni over the 2 components
    pot_c, chi_square = _conjugate_sbc(shift=0.0)
    assert min(pot_c.min(), chi_square.min()) > 0.01 / 2
    pot_c, chi_square = _conjugate_sbc(shift=0.5)  # half a posterior sd off
    assert max(pot_c.max(), chi_square.max()) < 1e-4


@jax.jit
def _lattice_log_posterior(problem, points, demos):
    """``[N, P]`` log posterior (up to a constant; the prior is flat) at every point."""
    q = jax.vmap(lambda r: problem.solve(r).q_values)(points)  # [P, S, A]
    logits = jax.nn.log_softmax(problem.eta * q, axis=-1)
    return jax.vmap(lambda d: jnp.sum(logits[:, d.states, d.actions], axis=-1))(demos)


def _lattice_sbc(problem, step, num_simulations, num_ranks, other_data: bool, seed=0):
    """SBC of exact draws from the lattice posterior, enumerated over every lattice point."""
    prior = lattice_prior(problem, step)
    key_truth, key_demo, key_draw, key_ties = jax.random.split(jax.random.key(seed), 4)
    truths = draw_truths(problem, key_truth, num_simulations, prior)
    demos = simulate_demonstrations(problem, truths, STATES, key_demo)
    if other_data:  # the posterior of the opposite actions
        demos = demos.with_actions(1 - demos.actions)
    axis = -1 + step * (np.arange(prior.num_points[0]) + 0.5)
    points = jnp.asarray(np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3))
    logp = _lattice_log_posterior(problem, points, demos)  # [N, P]
    index = jax.random.categorical(key_draw, logp[:, None], shape=(num_simulations, num_ranks))
    draws = np.asarray(points)[np.asarray(index)]  # [N, L, 3]
    ranks = sbc_ranks(np.asarray(truths["reward"]), draws, key_ties, atol=step / 4)
    return uniformity_p_values(_pit(ranks, num_ranks))


@pytest.mark.slow  # 512 lattice posteriors enumerated: seconds
def test_exact_lattice_posterior_of_simulated_demonstrations_is_calibrated():
    problem = _problem(dist.Uniform(-1.0, 1.0), eta=2.0)
    pot_c, chi_square = _lattice_sbc(problem, 0.25, 300, 39, other_data=False)
    assert min(pot_c.min(), chi_square.min()) > 0.01 / 3
    pot_c, _ = _lattice_sbc(problem, 0.25, 300, 39, other_data=True)
    assert pot_c.min() < 1e-4


def test_lattice_prior_is_uniform_on_the_cell_centres():
    prior = lattice_prior(_problem(dist.Uniform(-1.0, 1.0)), 0.25)
    draws = np.asarray(prior.sample(jax.random.key(0), (4000,)))
    centres = -1 + 0.25 * (np.arange(8) + 0.5)
    assert np.allclose(np.unique(draws), centres)
    counts = np.stack([(draws == c).sum(0) for c in centres])
    assert counts.min() > 4000 / 8 - 4 * np.sqrt(4000 / 8)  # each about 1/8, within 4 sd
    with pytest.raises(ValueError, match="uniform box prior"):
        lattice_prior(_problem(dist.Normal(0.0, 1.0)), 0.25)


@pytest.mark.slow  # a statistical run: frequencies of many simulated draws
def test_simulated_actions_follow_the_boltzmann_policy():
    problem = _problem(dist.Uniform(-1.0, 1.0), eta=1.5)
    truths = {"reward": jnp.tile(jnp.array([0.9, -0.5, 0.2]), (300, 1))}
    demos = simulate_demonstrations(problem, truths, STATES, jax.random.key(3))
    policy = np.asarray(jax.nn.softmax(1.5 * problem.solve(truths["reward"][0]).q_values, -1))
    actions = np.asarray(demos.actions)
    for state in range(3):  # 1200 actions per state
        shown = actions[:, STATES == state].mean()
        sd = np.sqrt(policy[state, 1] * (1 - policy[state, 1]) / actions[:, STATES == state].size)
        assert abs(shown - policy[state, 1]) < 4 * sd


# -- bad input -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "options, message",
    [
        ({"num_simulations": 0}, "num_simulations"),
        ({"num_simulations": -5}, "num_simulations"),
        ({"num_ranks": 0}, "num_ranks"),
        ({"num_ranks": 200, "num_samples": 100}, "num_ranks = 200"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"seed": True}, "seed"),
        ({"prior": dist.ImproperUniform(constraints.real, (), (3,))}, "cannot be sampled"),
        ({"prior": "normal"}, "numpyro Distribution"),
        ({"prior": dist.Normal(jnp.zeros(4), 1.0)}, "shape"),
        ({"prior": dist.Normal(5.0, 1.0)}, None),  # fine: a prior other than the fitted one
        ({"kernel": MAP()}, "MCMC kernel"),
    ],
)
def test_bad_input_is_refused_before_tracing(options, message):
    problem = _problem(dist.Uniform(-1.0, 1.0) if "prior" in options else dist.Normal(0.0, 1.0))
    before = trace_counts()
    if message is None:
        # a prior outside the box of the fitted one: refused once its draws are seen
        with pytest.raises(ValueError, match="outside the support"):
            calibrate(problem, STATES, **options)
    else:
        with pytest.raises(ValueError, match=message):
            calibrate(problem, STATES, **options)
    assert trace_counts() == before


class _Unsampleable(dist.Distribution):
    """A density on the positive reals with no sampler."""

    support = constraints.positive

    def log_prob(self, value):
        return -value


def test_bad_states_and_eta_prior_are_refused():
    problem = _problem(dist.Normal(0.0, 1.0))
    for states in ([], [0, 3], [[0, 1]], [0.5, 1.0]):
        with pytest.raises(ValueError, match="states"):
            calibrate(problem, states)
    latent = _problem(dist.Normal(0.0, 1.0), eta_prior=_Unsampleable())
    with pytest.raises(ValueError, match="eta_prior _Unsampleable cannot be sampled"):
        calibrate(latent, STATES)
    with pytest.raises(ValueError, match="quantities"):
        calibrate(problem, STATES, quantities={"spread": 1.0})
    with pytest.raises(ValueError, match="BIRLProblem"):
        calibrate(MDP(THREE_STATE_TRANSITIONS, discount=0.9), STATES)


# -- the samplers ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_nuts_is_calibrated_and_the_same_seed_gives_the_same_ranks():
    problem = _problem(dist.Normal(0.0, 1.0), eta=1.0)
    options = dict(num_simulations=200, num_ranks=49, num_warmup=200, num_samples=300)
    first = calibrate(problem, STATES, seed=3, **options)
    # family level 1%, Bonferroni over the 3 components
    assert first.p_values.min() > 0.01 / 3, first.p_values
    assert first.chi_square_p_values.min() > 0.01 / 3, first.chi_square_p_values
    assert first.ranks.shape == (200, 3) and first.ranks.min() >= 0 and first.ranks.max() <= 49
    assert np.median(first.min_ess) > 49  # the 49 kept draws are about independent
    traces = trace_counts()
    again = calibrate(problem, STATES, seed=3, **options)
    np.testing.assert_array_equal(again.ranks, first.ranks)
    other = calibrate(problem, STATES, seed=4, **options)
    assert not np.array_equal(other.ranks, first.ranks)
    # the later runs compiled nothing: same structure, same programs
    assert trace_counts() == traces


@pytest.mark.slow
def test_policywalk_against_its_lattice_prior_and_latent_eta_components():
    problem = _problem(dist.Uniform(-1.0, 1.0), eta=2.0)
    sbc = calibrate(
        problem,
        STATES,
        kernel=PolicyWalk(step_size=0.25),
        num_simulations=150,
        num_ranks=39,
        num_warmup=500,
        num_samples=2000,
        seed=1,
    )
    assert sbc.p_values.min() > 0.01 / 3, sbc.p_values
    # the truths are lattice points, and so are the draws: ties are broken
    assert np.allclose((sbc.truths + 1) / 0.25 % 1, 0.5)
    latent = _problem(dist.Normal(0.0, 1.0), eta_prior=dist.Gamma(4.0, 4.0))
    small = calibrate(
        latent, STATES, kernel=MH(), num_simulations=4, num_ranks=9, num_warmup=50, num_samples=50
    )
    assert small.components == ("reward[0]", "reward[1]", "reward[2]", "eta")
    assert small.ranks.shape == (4, 4) and np.all(small.truths[:, 3] > 0)
