"""Adam with a projection, and its cosine step sizes."""

import jax.numpy as jnp
import numpy as np

from inference.tuning.adam import adam, cosine_rates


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


def _textbook_adam(grad, z, rates, project, b1=0.9, b2=0.999, eps=1e-8):
    """Kingma & Ba's Algorithm 1 in NumPy, with ``project`` after each step."""
    m = np.zeros_like(z)
    v = np.zeros_like(z)
    for t, rate in enumerate(rates, start=1):
        g = grad(z)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g**2
        z = project(z - rate * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps))
    return z


def test_adam_follows_the_textbook_update_with_projection():
    """Every step of the optax-based Adam equals the written-out one (float64)."""
    target = np.array([0.3, 2.0, -4.0])
    rates = np.asarray(cosine_rates(0.1, 300))

    def loss(z):
        return jnp.sum((z["x"] - target) ** 2 + jnp.cos(3 * z["x"]))

    def grad(x):
        return 2 * (x - target) - 3 * np.sin(3 * x)

    z, _ = adam(
        loss, {"x": jnp.zeros(3)}, jnp.asarray(rates), lambda z: {"x": jnp.clip(z["x"], -1, 1)}
    )
    expected = _textbook_adam(grad, np.zeros(3), rates, lambda x: np.clip(x, -1, 1))
    np.testing.assert_allclose(z["x"], expected, rtol=1e-10, atol=1e-12)


def test_adam_zeroes_only_the_non_finite_entries():
    """An infinite entry is dropped and counted; the finite ones still move."""

    def loss(z):
        return jnp.sqrt(jnp.abs(z["x"][0])) - jnp.sum(z["x"][1:])  # a constant gradient

    z, nonfinite = adam(loss, {"x": jnp.zeros(3)}, jnp.full(4, 0.1), lambda z: z)
    assert int(nonfinite) == 4
    assert float(z["x"][0]) == 0.0
    np.testing.assert_allclose(z["x"][1:], 0.4, rtol=1e-6)  # a constant gradient: steps of 0.1
