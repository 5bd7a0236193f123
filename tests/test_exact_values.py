"""Refractive NUTS in value space samples the stated posterior exactly.

The integrator is checked against its defining properties (a reversible,
volume-preserving map whose determinant jumps match a fresh factorisation, energy
exactly conserved at each refraction); the sampler against exact grid posteriors on
3 states (Normal and uniform-box priors) and against NUTS on rewards on ValueWalk's
task.
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import (
    THREE_STATE_TRANSITIONS,
    assert_draws_agree,
    mean_and_mcse,
    random_mdp_arrays,
    sd_and_mcse,
)
from numpyro.infer.hmc_util import IntegratorState

from inference import NUTS, Dense, Laplace, RefractiveNUTS, Rewards, Values, fit
from inference.kernels.refractive.refraction import (
    PiecewiseTarget,
    crossing_times,
    refract,
    refractive_leapfrog,
)
from models import MDP, BIRLProblem, Demonstration, PartialStateReward, StateActionReward
from models.planning import value_iteration
from models.priors import uniform_box

# a component outside Z MCSE of its exact value has probability 6.3e-5 (two-sided), so an
# assertion over at most six components (three means and three sds) fails wrongly at most
# 3.8e-4 of the time, whatever their correlation (the union bound)
Z = 4.0


def test_refract_pays_the_jump_from_the_normal_kinetic_energy(rng):
    momentum = jnp.asarray(rng.normal(size=4))
    normal = jnp.asarray(rng.normal(size=4))
    inverse_mass = jnp.asarray(rng.uniform(0.5, 2.0, 4))

    def kinetic(p):
        return 0.5 * jnp.sum(inverse_mass * p**2)

    def normal_speed(p):
        return jnp.dot(normal, inverse_mass * p)

    small = 0.25 * normal_speed(momentum) ** 2 / jnp.dot(normal, inverse_mass * normal)
    crossed, through = refract(momentum, normal, inverse_mass, small)
    assert through
    np.testing.assert_allclose(kinetic(crossed), kinetic(momentum) - small, rtol=1e-12)
    assert normal_speed(crossed) * normal_speed(momentum) > 0  # still moving across
    reflected, through = refract(momentum, normal, inverse_mass, 10 * small)
    assert not through
    np.testing.assert_allclose(kinetic(reflected), kinetic(momentum), rtol=1e-12)
    np.testing.assert_allclose(normal_speed(reflected), -normal_speed(momentum), rtol=1e-12)
    # the component M-orthogonal to the normal is unchanged either way
    for out in (crossed, reflected):
        change = out - momentum
        np.testing.assert_allclose(change / normal, (change / normal)[0], rtol=1e-9)
    wall, through = refract(momentum, normal, inverse_mass, jnp.inf)
    assert not through
    np.testing.assert_allclose(wall, reflected, rtol=1e-12)
    times = crossing_times(
        jnp.array([-1.0, -1.0, 1e-12, -1.0]), jnp.array([2.0, -1.0, 1.0, 0.0]), True
    )
    np.testing.assert_array_equal(times, [0.5, np.inf, 0.0, np.inf])


def leapfrog_steps(target, update, inverse_mass, point, step_size, count):
    """``([values, momentum] [2F], particle)`` after ``count`` leapfrog steps from ``point``.

    ``point [2F]``: values then momentum; the particle starts in the greedy region there.
    """
    size = point.shape[0] // 2
    particle = target.particle(point[:size])
    state = IntegratorState(particle, point[size:], *target.potential_and_grad(particle))
    state = jax.lax.fori_loop(0, count, lambda _, s: update(step_size, inverse_mass, s), state)
    return jnp.concatenate([state.z.values, state.r]), state.z


@pytest.mark.slow  # about 10 s each: the Jacobian of a while loop inside a vmap compiles slowly
@pytest.mark.parametrize("box", [False, True])
@pytest.mark.parametrize("storage", ["dense", "sparse"])  # a plane's normal: dense or terms
# the inverse updated at every event (small problems), or the updates deferred and
# folded in every 2 (larger ones), with the kinetic search on successor lists
@pytest.mark.parametrize("deferred", [False, True])
def test_refractive_leapfrog_is_reversible_volume_preserving_and_tracks_the_determinant(
    box, storage, deferred, monkeypatch
):
    import inference.kernels.refractive.refraction

    if deferred:
        monkeypatch.setattr(inference.kernels.refractive.refraction, "MASKED_UPDATE_MAX_VALUES", 0)
        monkeypatch.setattr(inference.kernels.refractive.refraction, "DEFERRED_UPDATES", 2)
        monkeypatch.setattr(inference.kernels.refractive.refraction, "KINETIC_MIN_RATIO", 0)
    rng = np.random.default_rng(3)
    # with zeros, so that the successor lists differ by action
    mdp = MDP(random_mdp_arrays(rng, 4, 3, sparsity=0.4), 0.9, storage=storage)
    assert mdp.is_sparse == (storage == "sparse")
    demo = Demonstration(mdp, rng.integers(0, 4, 10), rng.integers(0, 3, 10)).padded(16)
    prior = uniform_box(-1.0, 1.0) if box else dist.Normal(0.0, 1.0)
    target = PiecewiseTarget(BIRLProblem(mdp, prior, eta=1.0), demo)
    update = refractive_leapfrog(target, 1000)
    inverse_mass = jnp.asarray(rng.uniform(0.3, 3.0, 4))
    start = value_iteration(mdp, jnp.asarray(rng.uniform(-0.5, 0.5, 4))).values

    def steps(point, step_size):
        return leapfrog_steps(target, update, inverse_mass, point, step_size, 3)

    @jax.jit
    @jax.vmap
    def check(point):
        end, particle = steps(point, 0.3)
        volume = jnp.linalg.det(jax.jacfwd(lambda x: steps(x, 0.3)[0])(point))
        back, _ = steps(end, -0.3)  # backwards in time from the end
        fresh = target.particle(particle.values, particle.policy)
        return particle, fresh, volume, back

    points = jnp.concatenate(
        [jnp.tile(start, (4, 1)), 3.0 * jnp.asarray(rng.normal(size=(4, 4)))], 1
    )
    particle, fresh, volume, back = check(points)
    events = particle.counts[:, :3].sum()
    np.testing.assert_array_equal(particle.counts[:, 3], 0)
    np.testing.assert_allclose(volume, 1.0, atol=1e-9)
    np.testing.assert_allclose(particle.log_det, fresh.log_det, atol=1e-10)
    np.testing.assert_allclose(particle.inverse, fresh.inverse, atol=1e-10)
    greedy = jax.vmap(target.greedy_policy)(particle.values)
    np.testing.assert_array_equal(particle.policy, greedy)
    np.testing.assert_allclose(back, points, atol=1e-10)
    if box:
        reward = jax.vmap(target.reward)(particle.values, particle.policy)
        assert np.all(np.abs(reward) <= 1.0 + 1e-9)
    assert events > 4  # boundaries (and walls) were met


@pytest.mark.slow
@pytest.mark.parametrize("box", [False, True])
def test_the_kinetic_search_and_deferred_updates_meet_the_full_sweeps_events(box, monkeypatch):
    """With a diagonal metric on successor lists a drift recomputes only the planes an
    event changes, and above MASKED_UPDATE_MAX_VALUES it defers the inverse's updates:
    the same events, the same end and the same inverse as sweeping every plane and
    updating at once."""
    import inference.kernels.refractive.refraction
    from inference.kernels.refractive.refraction import refractive_drift, uses_kinetic_search

    # random successor lists: a gridworld's planes coincide (V_1 = V_2 is a plane of
    # both states), and which of two planes met at once is found first is then rounding's
    rng = np.random.default_rng(5)
    num_states, num_actions = 20, 3
    successors = rng.integers(0, num_states, (num_actions, num_states, 3))
    probs = rng.dirichlet(np.ones(3), (num_actions, num_states))
    mdp = MDP(successors=successors, successor_probs=probs, discount=0.9)
    demo = Demonstration(mdp, rng.integers(0, 20, 20), rng.integers(0, 3, 20)).padded(32)
    problem = BIRLProblem(mdp, uniform_box(-1.0, 1.0) if box else dist.Normal(0.0, 1.0), eta=1.0)
    inverse_mass = jnp.asarray(rng.uniform(0.3, 3.0, num_states))
    start = value_iteration(mdp, jnp.asarray(rng.uniform(-0.5, 0.5, num_states))).values
    momenta = jnp.asarray(rng.normal(size=(6, num_states))) * (1.0 if box else 3.0)

    def drift(target):
        def one(momentum):
            return refractive_drift(
                target, target.particle(start), momentum, inverse_mass, 1.0, 1000
            )

        return jax.jit(jax.vmap(one))(momenta)

    full = PiecewiseTarget(problem, demo)
    assert not uses_kinetic_search(full, inverse_mass)  # 20 states: too few to pay
    expected = drift(full)
    monkeypatch.setattr(inference.kernels.refractive.refraction, "KINETIC_MIN_RATIO", 0)
    monkeypatch.setattr(inference.kernels.refractive.refraction, "MASKED_UPDATE_MAX_VALUES", 0)
    monkeypatch.setattr(inference.kernels.refractive.refraction, "DEFERRED_UPDATES", 3)
    kinetic = PiecewiseTarget(problem, demo)
    assert uses_kinetic_search(kinetic, inverse_mass)
    (particle, momentum), (want, want_momentum) = drift(kinetic), expected
    np.testing.assert_array_equal(particle.counts, want.counts)
    np.testing.assert_array_equal(particle.policy, want.policy)
    np.testing.assert_allclose(particle.values, want.values, atol=1e-9)
    np.testing.assert_allclose(momentum, want_momentum, atol=1e-9)
    np.testing.assert_allclose(particle.log_det, want.log_det, atol=1e-9)
    np.testing.assert_allclose(particle.inverse, want.inverse, atol=1e-9)
    events = particle.counts[:, :3].sum(1)
    assert events.min() > 3  # several folds of 3 updates each
    assert (particle.counts[:, 2].sum() > 0) == box  # walls met only with a box


def test_a_coincident_plane_is_found_where_another_states_normal_is_parallel(rng):
    """On a gridworld the plane ``V_y = V_z`` of one state is also another's: the
    partner found is a plane of another state whose normal (its row difference of the
    dense transitions) is a positive multiple of this one's; a random MDP has none."""
    from models.worlds.gridworld import gridworld

    mdp = gridworld(3, sparse=True, discount=0.9)
    dense = np.asarray(gridworld(3, discount=0.9).probs)  # [A, S, S]
    demo = Demonstration(mdp, [0, 4], [1, 2]).padded(4)
    target = PiecewiseTarget(BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0), demo)
    # "stay" everywhere but state 1, which moves left (to 0): state 0's move right (to
    # 1) against staying is the plane V_0 = V_1, and so is state 1's staying (or its
    # move up, into the wall) against moving left, crossed the same way (V_1 > V_0)
    policy = jnp.zeros(9, jnp.int32).at[1].set(4)
    partner = int(target.coincident_plane(policy, 0, 2))
    state, action = divmod(partner, 5)
    assert state == 1
    here = dense[2, 0] - dense[0, 0]
    there = dense[action, state] - dense[policy[state], state]
    scale = there @ here / (here @ here)
    assert scale > 0
    np.testing.assert_allclose(there, scale * here, atol=1e-12)
    # crossed in opposite directions (state 1 staying as well): not the same boundary
    assert int(target.coincident_plane(policy.at[1].set(0), 0, 2)) == -1
    # every pair found, under random policies: the normals are positive multiples
    policies = jnp.asarray(rng.integers(0, 5, size=(16, 9)), jnp.int32)
    planes = jnp.arange(45)
    found = np.asarray(
        jax.vmap(lambda p: jax.vmap(lambda i: target.coincident_plane(p, i // 5, i % 5))(planes))(
            policies
        )
    )
    assert (found >= 0).sum() > 16
    for p, i in zip(*np.nonzero(found >= 0)):
        x, a = divmod(i, 5)
        y, c = divmod(int(found[p, i]), 5)
        here = dense[a, x] - dense[policies[p, x], x]
        there = dense[c, y] - dense[policies[p, y], y]
        assert y != x and there @ here > 0
        np.testing.assert_allclose(there * (here @ here), here * (there @ here), atol=1e-12)
    other = MDP(random_mdp_arrays(rng, 9, 5, sparsity=0.5), 0.9, storage="sparse")
    assert other.plane_sharing == 1
    target = PiecewiseTarget(BIRLProblem(other, dist.Normal(0.0, 1.0), eta=1.0), demo)
    assert int(target.coincident_plane(policy, 0, 2)) == -1


@pytest.mark.slow  # about 20 s: each case compiles the drift, forwards and backwards
@pytest.mark.parametrize("box", [False, True])
@pytest.mark.parametrize("kinetic", [False, True])
def test_the_leapfrog_is_reversible_where_a_gridworlds_planes_coincide(box, kinetic, monkeypatch):
    """Two states' planes met at the same instant are one boundary: forwards then
    backwards the leapfrog returns to its start, with the determinant and inverse of a
    fresh factorisation. Met one at a time, in an order that does not reverse, more
    than a quarter of these runs did not return (errors up to 9 in the values)."""
    import inference.kernels.refractive.refraction
    from models.worlds.gridworld import gridworld

    if kinetic:
        monkeypatch.setattr(inference.kernels.refractive.refraction, "MASKED_UPDATE_MAX_VALUES", 0)
        monkeypatch.setattr(inference.kernels.refractive.refraction, "DEFERRED_UPDATES", 2)
        monkeypatch.setattr(inference.kernels.refractive.refraction, "KINETIC_MIN_RATIO", 0)
    rng = np.random.default_rng(1)
    mdp = gridworld(4, sparse=True, discount=0.9)
    size = mdp.num_states
    demo = Demonstration(mdp, rng.integers(0, size, 20), rng.integers(0, 5, 20)).padded(32)
    prior = uniform_box(-1.0, 1.0) if box else dist.Normal(0.0, 1.0)
    target = PiecewiseTarget(BIRLProblem(mdp, prior, eta=1.0), demo)
    assert (target.predecessors is not None) == kinetic
    update = refractive_leapfrog(target, 1000)
    inverse_mass = jnp.asarray(rng.uniform(0.3, 3.0, size))
    start = value_iteration(mdp, jnp.asarray(rng.uniform(-0.5, 0.5, size))).values

    def steps(point, step_size):
        return leapfrog_steps(target, update, inverse_mass, point, step_size, 5)

    @jax.jit
    @jax.vmap
    def check(point):
        end, particle = steps(point, 0.3)
        back, _ = steps(end, -0.3)
        return particle, target.particle(particle.values, particle.policy), back

    count = 32
    near = jnp.tile(start, (count, 1)) + 0.05 * jnp.asarray(rng.normal(size=(count, size)))
    points = jnp.concatenate([near, 2.0 * jnp.asarray(rng.normal(size=(count, size)))], 1)
    particle, fresh, back = check(points)
    np.testing.assert_array_equal(particle.counts[:, 3], 0)
    np.testing.assert_allclose(back, points, atol=1e-10)
    np.testing.assert_allclose(particle.log_det, fresh.log_det, atol=1e-10)
    np.testing.assert_allclose(particle.inverse, fresh.inverse, atol=1e-10)
    np.testing.assert_array_equal(particle.policy, jax.vmap(target.greedy_policy)(particle.values))
    assert particle.counts[:, :2].sum(1).min() > 5  # boundaries met on every run


def _problem():
    mdp = MDP(THREE_STATE_TRANSITIONS, 0.9)
    return mdp, Demonstration(mdp, [0, 1, 1, 2], [1, 1, 1, 0])


def test_refractive_nuts_rejects_what_it_cannot_sample():
    mdp, demo = _problem()
    kernel = RefractiveNUTS()
    normal = dist.Normal(0.0, 1.0)
    with pytest.raises(ValueError, match="hard .max. Bellman backup"):
        fit(
            mdp,
            demo,
            normal,
            planning={"backup_kind": "soft"},
            kernel=kernel,
            parameterisation=Values(),
        )
    with pytest.raises(ValueError, match="state reward"):
        fit(
            mdp,
            demo,
            normal,
            reward_model=StateActionReward(3, 2),
            kernel=kernel,
            parameterisation=Values(),
        )
    with pytest.raises(
        ValueError, match="RefractiveNUTS samples the reward only: give a fixed eta"
    ):
        fit(
            mdp,
            demo,
            normal,
            eta_prior=dist.Gamma(2.0, 1.0),
            kernel=kernel,
            parameterisation=Values(),
        )
    with pytest.raises(ValueError, match="unbounded support .* or a box"):
        fit(mdp, demo, dist.Exponential(1.0), kernel=kernel, parameterisation=Values())
    with pytest.raises(ValueError, match="RefractiveNUTS samples Values, not Rewards"):
        fit(mdp, demo, normal, kernel=kernel)
    with pytest.raises(ValueError, match="absorbing"):
        fit(
            mdp,
            demo,
            normal,
            reward_model=PartialStateReward(3, {0: 0.0}),
            kernel=kernel,
            parameterisation=Values(),
        )
    with pytest.raises(ValueError, match="max_events"):
        RefractiveNUTS(max_events=0)


def _grid_moments(problem, demo, low, high, points=60):
    """Reward-space posterior mean and sd by a midpoint grid over ``[low, high]^3``."""
    axis = low + (np.arange(points) + 0.5) * (high - low) / points
    mesh = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    log_joint = jax.jit(jax.vmap(lambda r: problem.log_joint({"reward": r}, demo)))
    logp = np.concatenate([np.asarray(log_joint(jnp.asarray(c))) for c in np.array_split(mesh, 8)])
    weights = np.exp(logp - logp.max())
    weights /= weights.sum()
    mean = weights @ mesh
    return mean, np.sqrt(weights @ mesh**2 - mean**2)


def _assert_matches_grid(post, mean, sd):
    assert post.diagnostics().max_rhat < 1.01
    assert np.all(post.stats["capped_drifts"] == 0)
    assert np.mean(post.stats["refractions"]) > 0.1  # boundaries were crossed
    estimate, mcse = mean_and_mcse(post.samples["reward"])
    # 2e-3: the grid's quadrature error
    assert np.all(np.abs(estimate - mean) <= Z * mcse + 2e-3), (estimate, mean, mcse)
    spread, spread_mcse = sd_and_mcse(post.samples["reward"])
    assert np.all(np.abs(spread - sd) <= Z * spread_mcse + 2e-3), (spread, sd, spread_mcse)


@pytest.mark.slow
@pytest.mark.parametrize(
    "prior",
    [
        "normal",
        "box",
        "normal-adapted-laplace",
        "normal-averaged-laplace",
        "normal-dense-shrunk",
        "box-dense-shrunk",
    ],
)
def test_refractive_nuts_matches_the_exact_posterior(prior):
    """3 states: the stated posterior's grid moments, Normal(0, 1) or a uniform box;
    the Normal also with the shrinkage metric (adapted during the warm-up only) and
    with the Laplace metric of the mean Hessian around the mode; both also with the
    dense metric shrunk toward each warm-up window's diagonal (fit's default for a box,
    and for a Normal prior on a small problem)."""
    mdp, demo = _problem()
    metrics = {
        "normal-adapted-laplace": Laplace(adapt=True),
        "normal-averaged-laplace": Laplace(average=16),
        "normal-dense-shrunk": Dense(shrinkage=True),
        "box-dense-shrunk": Dense(shrinkage=True),
    }
    metric = {"metric": metrics[prior]} if prior in metrics else {}
    if prior.startswith("normal"):
        problem, bounds = BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0), (-5.0, 5.0)
    else:
        problem, bounds = BIRLProblem(mdp, uniform_box(-1.0, 1.0), eta=3.0), (-1.0, 1.0)
    mean, sd = _grid_moments(problem, demo, *bounds)
    post = fit(
        problem,
        demo,
        kernel=RefractiveNUTS(),
        parameterisation=Values(),
        num_warmup=500,
        num_samples=4000,
        seed=0,
        **metric,
    )
    _assert_matches_grid(post, mean, sd)
    recorded = post.idata["sample_stats"]
    np.testing.assert_array_equal(recorded["refractions"], post.stats["refractions"])
    if prior.startswith("box"):
        assert np.all(np.abs(post.samples["reward"]) < 1.0)
        assert np.mean(post.stats["wall_reflections"]) > 0.1


@pytest.mark.slow
def test_value_space_nuts_is_exact_for_the_soft_backup():
    """Soft backup: the Jacobian is smooth, so plain value-space NUTS is exact (grid)."""
    mdp, demo = _problem()
    planning = {"backup_kind": "soft", "soft_temperature": 0.5}
    problem = BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0, planning=planning)
    mean, sd = _grid_moments(problem, demo, -5.0, 5.0)
    post = fit(problem, demo, parameterisation=Values(), num_warmup=500, num_samples=4000, seed=1)
    assert post.diagnostics().max_rhat < 1.01
    estimate, mcse = mean_and_mcse(post.samples["reward"])
    assert np.all(np.abs(estimate - mean) <= Z * mcse + 2e-3), (estimate, mean, mcse)
    spread, spread_mcse = sd_and_mcse(post.samples["reward"])
    assert np.all(np.abs(spread - sd) <= Z * spread_mcse + 2e-3), (spread, sd, spread_mcse)


@pytest.mark.slow
@pytest.mark.parametrize("side, default", [(3, False), (6, True)])
def test_refractive_nuts_agrees_with_nuts_on_rewards_on_the_valuewalk_task(side, default):
    """10 and 37 states (the cells and the absorbing state): means and sds agree by the
    whitened chi-square tests (false-failure rate 1e-3 for both together); at 37 by fit's
    default route (there the dense metric shrunk over the warm-up's windows)."""
    from experiments.benchmark import valuewalk_task

    mdp, demo, options = valuewalk_task(side, seed=0)
    sizes = {"num_warmup": 300, "num_samples": 1500, "seed": 0}
    route = {"kernel": RefractiveNUTS(), "parameterisation": Values(), "metric": Laplace()}
    exact = fit(mdp, demo, **({} if default else route), **options, **sizes)
    assert (exact.kernel, exact.parameterisation) == (RefractiveNUTS(), Values())
    assert exact.metric == (Dense(shrinkage=True) if default else Laplace())
    # The rewards are correlated (at 10 states all nine share a direction in which the
    # references' means moved together), so they are compared jointly, whitened. The
    # reference runs 4 chains: with 2 its R-hat was 1.012 at 37 states on one machine.
    longer = {"num_samples": 4000} if side == 3 else {}
    longer |= {"num_chains": 4}
    reference = fit(
        mdp, demo, kernel=NUTS(), parameterisation=Rewards(), **options, **(sizes | longer)
    )
    assert exact.diagnostics().max_rhat < 1.01
    assert reference.diagnostics().max_rhat < 1.01
    assert_draws_agree(exact.samples["theta"], reference.samples["theta"])


@pytest.mark.slow  # 17 s, nearly all compiling
def test_the_refractive_laplace_metric_is_that_of_the_posterior_without_the_determinant():
    """Its Hessian is the stated posterior's smooth part either way, but a search with
    the determinant's jumps stops where they wall it in (at 145 states a metric whose
    fit to the stated draws is three times worse), so the mode is searched without
    them: the fit's Laplace potential is the no-Jacobian posterior's at the mode."""
    from numpyro.infer.util import potential_energy

    from experiments.benchmark import valuewalk_task

    mdp, demo, options = valuewalk_task(3, seed=0)
    sizes = {"num_warmup": 10, "num_samples": 10, "num_chains": 1, "seed": 0}
    route = {"kernel": RefractiveNUTS(), "parameterisation": Values(), "metric": Laplace()}
    post = fit(mdp, demo, **route, **options, **sizes)
    mode = {"values": jnp.asarray(post.laplace.mode)}

    def energy(posterior):
        model = Values(posterior=posterior).model()
        return float(potential_energy(model, (post.problem, demo), {}, mode))

    np.testing.assert_allclose(float(post.laplace.potential), energy("valuewalk"), rtol=1e-6)
    assert abs(energy("stated") - energy("valuewalk")) > 1e-2  # the determinant is not 1


@pytest.mark.slow
@pytest.mark.parametrize("box", [False, True])
def test_a_second_refractive_fit_does_not_trace(box):
    """Other values of all the data (transitions, prior, eta, pairs): one program."""
    from inference import trace_counts

    sizes = {"num_warmup": 20, "num_samples": 10, "num_chains": 1}
    kernel = {"kernel": RefractiveNUTS(), "parameterisation": Values()}
    mdp, demo = _problem()
    prior = uniform_box(-1.0, 1.0) if box else dist.Normal(0.0, 1.0)
    fit(mdp, demo, prior, seed=0, **kernel, **sizes)
    before = trace_counts()
    other = MDP(0.5 * THREE_STATE_TRANSITIONS + 0.5 * THREE_STATE_TRANSITIONS[:, :, ::-1], 0.8)
    demo = Demonstration(other, [0, 2, 1, 2, 0], [1, 0, 1, 0, 0])
    prior = uniform_box(-2.0, 3.0) if box else dist.Normal(0.5, 2.0)
    post = fit(other, demo, prior, eta=2.5, seed=1, **kernel, **sizes)
    np.asarray(post.samples["reward"])
    assert trace_counts() == before


@pytest.mark.slow  # a fit: about 10 s, nearly all compiling
def test_a_capped_drift_is_a_divergence_with_no_weight():
    """``max_events=1``: most drifts meet more planes; each capped drift ends its
    trajectory as a divergence, and no draw comes from a cut drift."""
    mdp, demo = _problem()
    problem = BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0)
    post = fit(
        problem,
        demo,
        kernel=RefractiveNUTS(max_events=1),
        parameterisation=Values(),
        num_warmup=30,
        num_samples=60,
        num_chains=1,
        seed=0,
    )
    capped = post.stats["capped_drifts"] > 0
    assert capped.any()
    assert np.all(post.stats["diverging"][capped])
    assert np.all(np.isfinite(post.stats["potential_energy"]))
    # every draw's potential is that of its values, in the region they lie in
    target = PiecewiseTarget(problem, demo.padded(16))
    values = jnp.asarray(post.samples["values"][0][:, np.asarray(target.free)])
    fresh = jax.vmap(lambda v: target.potential_and_grad(target.particle(v))[0])(values)
    np.testing.assert_allclose(post.stats["potential_energy"][0], fresh, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("storage", ["dense", "shared", "per-action"])
def test_the_drifts_sweep_by_state_is_the_mdps(storage):
    """The target's ``[S, A, K]`` sweep equals ``gamma MDP.expected_next`` (every layout)."""
    rng = np.random.default_rng(11)
    if storage == "per-action":  # each action its own successor lists
        successors = rng.integers(0, 6, size=(3, 6, 2))
        mdp = MDP(successors=successors, successor_probs=np.full((3, 6, 2), 0.5), discount=0.9)
        assert mdp.is_sparse and not mdp.shared_successors
    else:
        arrays = random_mdp_arrays(rng, 6, 3, sparsity=0.5)
        mdp = MDP(arrays, 0.9, storage="dense" if storage == "dense" else "sparse")
        assert mdp.is_sparse == (storage == "shared")
    demo = Demonstration(mdp, [0, 1], [1, 2])
    target = PiecewiseTarget(BIRLProblem(mdp, dist.Normal(0.0, 1.0), eta=1.0), demo)
    values = jnp.asarray(rng.normal(size=6))
    np.testing.assert_allclose(
        target.continuation(values), 0.9 * mdp.expected_next(values), rtol=1e-12
    )


@pytest.mark.slow  # two compilations of a 170-state drift
def test_the_refractive_programs_compile_without_ynnpack_fusions():
    """From 170 states XLA:CPU hands the drift's sweep to YNNPACK, slower inside the
    event loop; the refractive programs' options switch that off."""
    from experiments.benchmark import valuewalk_task
    from inference.fit import make_problem
    from inference.kernels.refractive.refraction import refractive_drift
    from inference.runtime.sampling import refractive_compiler_options

    if not refractive_compiler_options():
        pytest.skip("this XLA has no YNNPACK fusions")
    mdp, demo, options = valuewalk_task(13, seed=0)
    target = PiecewiseTarget(make_problem(mdp, **options), demo)
    size = len(target.free)
    values = jnp.zeros(size)
    lowered = jax.jit(
        lambda particle, momentum: refractive_drift(
            target, particle, momentum, jnp.ones(size), 0.04, 1000
        )
    ).lower(target.particle(values), values)
    assert "ynn_fusion" in lowered.compile().as_text()
    assert "ynn_fusion" not in lowered.compile(refractive_compiler_options()).as_text()
