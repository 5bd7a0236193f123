"""A second fit of the same structure runs the compiled program again: no new trace."""

import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import THREE_STATE_TRANSITIONS

from inference import (
    MAP,
    MH,
    NUTS,
    Laplace,
    PolicyWalk,
    RefractiveNUTS,
    Values,
    compile_seconds,
    fit,
    fit_batch,
    trace_counts,
)
from models import MDP, Demonstration
from models.demonstration import bucket_length
from models.priors import uniform_box

TRANSITIONS = THREE_STATE_TRANSITIONS

SIZES = {"num_warmup": 30, "num_samples": 20, "num_chains": 1}

KERNELS = {
    "nuts": ({"kernel": NUTS()}, SIZES),
    "mh": ({"kernel": MH()}, SIZES),
    "policywalk": ({"kernel": PolicyWalk()}, SIZES),
    "map": ({"kernel": MAP(num_steps=50)}, {}),
    "nuts-values": ({"kernel": NUTS(), "parameterisation": Values()}, SIZES),
    "nuts-values-laplace": (
        {"kernel": NUTS(), "parameterisation": Values(posterior="valuewalk"), "metric": Laplace()},
        SIZES,
    ),
    # fit's default for a Normal prior on a state reward
    "refractive-laplace-adapted": (
        {"kernel": RefractiveNUTS(), "parameterisation": Values(), "metric": Laplace(adapt=True)},
        SIZES,
    ),
}


def _demo(mdp, rng, num_pairs):
    return Demonstration(mdp, rng.integers(0, 3, num_pairs), rng.integers(0, 2, num_pairs))


@pytest.mark.parametrize(
    "name",
    [
        # the Laplace metric's search makes the largest programs: full suite only
        pytest.param(name, marks=pytest.mark.slow) if "laplace" in name else name
        for name in sorted(KERNELS)
    ],
)
def test_second_fit_does_not_trace(name):
    options, sizes = KERNELS[name]
    rng = np.random.default_rng(0)
    unbounded = "parameterisation" in options
    first_mdp = MDP(TRANSITIONS, discount=0.9)
    prior = dist.Normal(0.0, 1.0) if unbounded else uniform_box(-1.0, 1.0)
    fit(first_mdp, _demo(first_mdp, rng, 6), prior, seed=0, **options, **sizes)
    before = trace_counts()
    # other values of everything that is data: the transition probabilities, the
    # prior's parameters, eta, the pairs (and their number, within one bucket)
    other = TRANSITIONS * 0.5 + 0.5 * TRANSITIONS[:, :, ::-1]
    other_mdp = MDP(other, discount=0.8)
    prior = dist.Normal(0.5, 2.0) if unbounded else uniform_box(-2, 3)
    posterior = fit(other_mdp, _demo(other_mdp, rng, 7), prior, eta=2.5, seed=1, **options, **sizes)
    np.asarray(posterior.map_reward())
    assert trace_counts() == before


def test_fit_batch_does_not_trace_again():
    mdp = MDP(TRANSITIONS, discount=0.9)
    rng = np.random.default_rng(1)
    demos = [_demo(mdp, rng, n) for n in (3, 6, 8)]
    fit_batch(mdp, demos, kernel=MAP(num_steps=30), seed=0)
    before = trace_counts()
    fit_batch(mdp, [_demo(mdp, rng, n) for n in (8, 2, 5)], kernel=MAP(num_steps=30), seed=1)
    assert trace_counts() == before


def test_compile_seconds_count_a_new_program_once():
    import jax
    import jax.numpy as jnp

    @jax.jit
    def program(x):  # defined here: no other test has compiled it
        return jnp.cumsum(jnp.sin(x) * 3.0)

    before = compile_seconds()
    np.asarray(program(np.ones(7)))  # NumPy inputs: no program to make them
    between = compile_seconds()
    assert all(between[stage] > before[stage] for stage in ("trace", "lower", "compile"))
    # the stages follow one another here, so the time in any of them is their sum
    gained = {stage: between[stage] - before[stage] for stage in between}
    assert gained["total"] == pytest.approx(
        gained["trace"] + gained["lower"] + gained["compile"], rel=1e-6
    )
    np.asarray(program(np.zeros(7)))  # the same structure: nothing made again
    assert compile_seconds() == between


def test_compile_spans_count_each_moment_once():
    from inference.runtime.programs import _Spans

    spans = _Spans()
    spans.add(2.0, 3.0)
    spans.add(1.0, 4.0)  # reported after the span it contains, as an outer trace is
    spans.add(5.0, 6.0)
    spans.add(5.5, 5.75)
    spans.add(0.0, 0.5)
    assert spans.seconds() == pytest.approx(0.5 + 3.0 + 1.0)
    spans.add(3.5, 5.25)  # joins [1, 4] and [5, 6]
    assert (spans.starts, spans.ends) == ([0.0, 1.0], [0.5, 6.0])
    assert spans.seconds() == pytest.approx(5.5)


def test_lengths_share_a_bucket():
    assert [bucket_length(n) for n in (1, 7, 8, 9, 16, 17, 1000)] == [8, 8, 8, 16, 16, 32, 1024]


def test_same_seed_same_draws_and_padding_changes_nothing():
    mdp = MDP(TRANSITIONS, discount=0.9)
    demo = Demonstration(mdp, [0, 1, 1, 2, 0], [1, 1, 1, 0, 0])
    a = fit(mdp, demo, seed=3, **SIZES)
    b = fit(mdp, demo, seed=3, **SIZES)
    np.testing.assert_array_equal(a.samples["reward"], b.samples["reward"])
    # the padded pairs have weight zero: the log joint is that of the five pairs
    params = {"reward": np.array([0.3, -0.2, 0.7])}
    padded = demo.padded(bucket_length(len(demo)))
    assert len(padded) == 8
    np.testing.assert_allclose(
        float(a.problem.log_joint(params, padded)), float(a.problem.log_joint(params, demo))
    )
    assert a.pointwise_log_likelihood.shape == (1, 20, 5)
