"""Trial-by-trial learners against a NumPy loop written here without the library, and the
bandit goal posterior against quadrature by SciPy and against fit's NUTS."""

import jax
import numpy as np
import pytest
from scipy import integrate, special

from models.learners import LEARNERS, LearnerParams, goal_values, trial_log_likelihoods

S, A, T = 3, 2, 60


def _block(rng):
    states = rng.integers(0, S, T)
    actions = rng.integers(0, A, T)
    watched = rng.random(T) < 0.4
    own = ~watched
    own[-3:] = False  # padding at the end: neither own nor watched
    watched[-3:] = False
    seen = own & (rng.random(T) < 0.9)
    outcomes = np.where(seen, rng.integers(0, 2, T).astype(float), 0.0)
    return states, actions, own, watched, outcomes, seen


def _posterior_mean_difference(n0, n1, eta):
    """E[r_1 - r_0 | counts] under r ~ N(0, I), by SciPy's adaptive quadrature."""

    def weight(d):
        return np.exp(n1 * -np.logaddexp(0, -eta * d) + n0 * -np.logaddexp(0, eta * d) - d**2 / 4)

    tight = {"limit": 400, "epsabs": 1e-14, "epsrel": 1e-13}
    z = integrate.quad(weight, -30, 30, **tight)[0]
    return integrate.quad(lambda d: d * weight(d), -30, 30, **tight)[0] / z


def _numpy_log_likelihoods(learner, p, block, q0=0.5):
    states, actions, own, watched, outcomes, seen = block
    q = np.full((S, A), q0)
    counts = np.zeros((S, A))
    pending = [None] * S
    out = np.zeros(T)
    for t in range(T):
        s, a = states[t], actions[t]
        if own[t]:
            if learner == "decision_biasing" and pending[s] is not None:
                probs = pending[s]
            elif learner == "goal_inference":
                d = _posterior_mean_difference(counts[s, 0], counts[s, 1], p["eta"])
                utility = p["weights"][0] * q[s] + p["weights"][1] * np.array([-d, d]) / 2
                probs = special.softmax(p["beta"] * utility)
            else:
                probs = special.softmax(p["beta"] * q[s])
            out[t] = np.log(probs[a])
            pending[s] = None
            if seen[t]:
                q[s, a] += p["alpha"] * (outcomes[t] - q[s, a])
        if watched[t]:
            if learner == "decision_biasing":
                pi = special.softmax(p["beta"] * q[s])
                target = np.eye(A)[a]
                pending[s] = pi + p["alpha_i"] * (target - pi)
            if learner == "value_shaping":
                q[s, a] += p["alpha_i"] * (1.0 - q[s, a])
            counts[s, a] += 1
    return out


@pytest.mark.parametrize("learner", LEARNERS)
def test_each_learner_matches_a_numpy_loop(learner):
    rng = np.random.default_rng(LEARNERS.index(learner))
    block = _block(rng)
    p = {"alpha": 0.3, "beta": 4.0, "alpha_i": 0.4, "weights": np.array([0.35, 0.65]), "eta": 2.0}
    params = LearnerParams(
        alpha=jax.numpy.asarray(p["alpha"]),
        beta=jax.numpy.asarray(p["beta"]),
        alpha_i=jax.numpy.asarray(p["alpha_i"]),
        weights=jax.numpy.asarray(p["weights"]),
        eta=jax.numpy.asarray(p["eta"]),
    )
    ours = trial_log_likelihoods(learner, params, block, num_states=S, num_actions=A)
    np.testing.assert_allclose(
        np.asarray(ours), _numpy_log_likelihoods(learner, p, block), atol=1e-6, rtol=0
    )
    assert np.all(np.asarray(ours)[~block[2]] == 0.0)


@pytest.mark.parametrize("n0, n1, eta", [(0, 0, 1.0), (3, 1, 1.0), (1, 16, 5.0), (20, 0, 0.3)])
def test_goal_values_against_adaptive_quadrature(n0, n1, eta):
    d = _posterior_mean_difference(n0, n1, eta)
    np.testing.assert_allclose(np.asarray(goal_values([n0, n1], eta)), [-d / 2, d / 2], atol=1e-8)


def test_an_unknown_learner_is_refused():
    block = _block(np.random.default_rng(0))
    params = LearnerParams(alpha=0.1, beta=1.0)
    with pytest.raises(ValueError, match="learner must be one of"):
        trial_log_likelihoods("imitation", params, block, num_states=S, num_actions=A)


@pytest.mark.slow
@pytest.mark.parametrize("n0, n1, eta", [(1, 4, 1.0), (4, 16, 2.0)])
def test_goal_values_are_fits_posterior_mean_on_a_one_state_task(n0, n1, eta):
    """The bandit's goal posterior by fit's NUTS on the same watched choices (a one-state,
    two-action MDP with a state-action reward): each mean within 4 MCSE (two components,
    a false-failure rate under 1.3e-4 by the union bound)."""
    import numpyro.distributions as dist
    from conftest import mean_and_mcse

    from inference import NUTS, fit
    from models import MDP, Demonstration, StateActionReward

    mdp = MDP(np.ones((2, 1, 1)), discount=0.9)
    demo = Demonstration(mdp, [0] * (n0 + n1), [0] * n0 + [1] * n1)
    post = fit(
        mdp,
        demo,
        dist.Normal(0.0, 1.0),
        eta=eta,
        reward_model=StateActionReward(1, 2),
        kernel=NUTS(),
        num_warmup=500,
        num_samples=3000,
        num_chains=2,
        seed=0,
    )
    estimate, mcse = mean_and_mcse(post.samples["reward"][:, :, 0, :])
    exact = np.asarray(goal_values([n0, n1], eta))
    assert np.all(np.abs(estimate - exact) <= 4.0 * mcse), (estimate, exact, mcse)


@pytest.mark.parametrize("learner", LEARNERS)
def test_a_simulated_block_scores_as_the_likelihood_scores_it(learner):
    """The simulator's log-probability of each choice it made equals the likelihood's on
    the simulated block: the two implementations of each learner agree."""
    from models.simulation import simulate_block

    rng = np.random.default_rng(10 + LEARNERS.index(learner))
    states = rng.integers(0, S, T)
    watched = rng.random(T) < 0.4
    own = ~watched
    params = LearnerParams(
        alpha=jax.numpy.asarray(0.3),
        beta=jax.numpy.asarray(4.0),
        alpha_i=jax.numpy.asarray(0.4),
        weights=jax.numpy.asarray([0.35, 0.65]),
        eta=jax.numpy.asarray(2.0),
    )
    wins = np.array([[0.3, 0.7], [0.7, 0.3], [0.5, 0.8]])
    sim = simulate_block(
        learner, params, jax.random.key(0), states, own, watched, rng.integers(0, A, T), wins
    )
    block = (states, np.asarray(sim.actions), own, watched, np.asarray(sim.outcomes), own)
    ours = trial_log_likelihoods(learner, params, block, num_states=S, num_actions=A)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(sim.log_probs), atol=1e-6, rtol=0)
    assert np.asarray(sim.log_probs)[own].sum() < 0  # choices were made and scored
