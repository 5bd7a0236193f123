"""The first-fit measurement: fresh processes, the cache off, filled, then loaded."""

import pytest

from experiments import first_fit


def test_refuses_an_unknown_case():
    with pytest.raises(ValueError, match="cases must be among"):
        first_fit.run(["readme", "gridworld"], progress=None)


@pytest.mark.slow
def test_a_later_process_loads_the_readme_fit_and_draws_the_same(tmp_path):
    rows = first_fit.run(["readme"], progress=None)
    by_mode = {row["cache"]: row for row in rows}
    assert set(by_mode) == set(first_fit.MODES)
    assert by_mode["off"]["programs_from_cache"] == 0
    assert by_mode["later"]["programs_from_cache"] >= 1
    # a loaded program runs the same computation: the same draws to the last bit
    assert len({row["draws_sum"] for row in rows}) == 1
    paths = first_fit.write(rows, tmp_path)
    assert [p.name for p in paths] == ["first_fit.csv", "first_fit.md"]
    assert "fit_s" in paths[0].read_text().splitlines()[0]


def test_a_fit_s_inputs_reach_the_device_without_compiling_a_program():
    # each small program jnp runs on host data (a dtype conversion, zeros, a
    # concatenation, a PRNG seed) is compiled on its first use in a process: 5-25 ms each,
    # a tenth of the README example's fit in a fresh process with a filled cache
    import jax
    import numpy as np
    import numpyro.distributions as dist

    from models import MDP, Demonstration
    from models.checks import device_array, prng_key
    from models.priors import prior_for_shape

    compiled = []
    listening = [True]

    def on_duration(event, duration, **kwargs):
        if listening[0] and event == "/jax/core/compile/backend_compile_duration":
            compiled.append(duration)

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    try:
        rng = np.random.default_rng(0)
        probs = rng.dirichlet(np.ones(7), size=(3, 7))  # float64 [A, S, S], shapes new here
        mdp = MDP(probs, discount=0.93)
        demo = Demonstration(mdp, states=[0, 1, 2, 6, 5], actions=[2, 1, 0, 0, 1])
        padded = demo.padded(11)
        prior_for_shape(dist.Uniform(-3, 3), (7,))
        keys = [prng_key(seed) for seed in (0, 1, 123456789, 2**31 - 1)]
        device_array(np.arange(5.0), np.float32)
    finally:
        listening[0] = False
    assert compiled == []
    assert padded.states.shape == (11,) and float(padded.weights[5:].sum()) == 0.0
    for seed, key in zip((0, 1, 123456789, 2**31 - 1), keys):
        np.testing.assert_array_equal(
            jax.random.key_data(key), jax.random.key_data(jax.random.key(seed))
        )
