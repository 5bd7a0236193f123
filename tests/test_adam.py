"""Adam with a projection, and its cosine step sizes."""

import jax.numpy as jnp
import numpy as np

from inference.adam import adam, cosine_rates


def test_cosine_rates_run_from_the_rate_to_its_final_fraction():
    rates = np.asarray(cosine_rates(0.3, 101, final_fraction=0.01))
    np.testing.assert_allclose(
        [rates[0], rates[50], rates[-1]], [0.3, 0.3 * 0.505, 0.003], rtol=1e-5
    )
    assert np.all(np.diff(rates) <= 0)


def test_adam_reaches_the_projected_minimum_of_a_quadratic():
    """min (z - c)^2 over the box [-1, 1]: the minimiser is c clipped to the box."""
    target = jnp.array([0.3, 2.0, -4.0])

    def loss(z):
        return jnp.sum((z["x"] - target) ** 2)

    z, nonfinite = adam(
        loss, {"x": jnp.zeros(3)}, cosine_rates(0.1, 2000), lambda z: {"x": jnp.clip(z["x"], -1, 1)}
    )
    np.testing.assert_allclose(z["x"], [0.3, 1.0, -1.0], atol=1e-3)
    assert int(nonfinite) == 0


def test_adam_counts_and_skips_non_finite_gradients():
    def loss(z):  # the gradient of sqrt at 0 is infinite
        return jnp.sum(jnp.sqrt(jnp.abs(z["x"])))

    z, nonfinite = adam(loss, {"x": jnp.zeros(2)}, jnp.full(5, 0.1), lambda z: z)
    assert int(nonfinite) == 5
    np.testing.assert_array_equal(z["x"], 0.0)
