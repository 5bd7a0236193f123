"""Inferring the social-learning weights ``lambda`` and the choice temperature from behaviour.

Beyond the paper. Observed: in each condition ``c`` (e.g. hands free / hands occupied)
``k_c`` of ``n_c`` learners used the head. Generative model::

    lambda      ~ Dirichlet(concentration * (1, 1, 1))        # (lambda_A, lambda_E, lambda_G)
    temperature ~ LogNormal(log(temperature_median), temperature_log_sd)
    p_c         = mean_m softmax_a( Q*_{c,m}(x0, a) / temperature )[head]
    k_c         ~ Binomial(n_c, p_c)

with ``Q*_{c,m} = lambda_A Q_A + lambda_E Q_E + lambda_G Q_G^{(c,m)}`` (Eq. 1) at the
choice state ``x0``. ``m`` indexes ``M`` simulated learners ("runs") per condition,
fixed beforehand: each has its own normalised goal utility (the average of a few
BIRL posterior draws, as in :func:`models.social.simulate_choices`), so ``p_c`` is the
population's probability of using the head and a smooth (differentiable) function of
``lambda`` and the temperature, which is what NUTS needs.

Only two proportions are observed in the light-box data, and ``lambda`` (two free
coordinates) and the temperature are three unknowns, so the posterior is a ridge
rather than a point: the summary and the predictive check are the honest outputs.
Fixing the temperature (``temperature=...``) removes one degree of freedom.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from models.social import Utilities, mix

__all__ = [
    "WeightData",
    "choice_utilities",
    "predicted_p_head",
    "weights_model",
    "check_counts",
]

SOURCES = ("action", "effect", "goal")


@dataclass(frozen=True, eq=False)
class WeightData:
    """What the weights model conditions on.

    Attributes:
        conditions: ``C`` condition names.
        utilities: ``[C, M, 3, A]`` normalised ``(Q_A, Q_E, Q_G)`` at the choice state for
            ``M`` simulated learners per condition.
        head: ``[C]`` number of learners that used the head.
        trials: ``[C]`` number of learners.
        action: index of the counted action (the head).
    """

    conditions: tuple[str, ...]
    utilities: np.ndarray
    head: np.ndarray
    trials: np.ndarray
    action: int = 0


def check_counts(head, trials) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``[C]`` counts: integers with ``0 <= head <= trials`` and ``trials >= 1``."""
    head = np.asarray(head)
    trials = np.asarray(trials)
    if head.ndim != 1 or head.shape != trials.shape or head.size == 0:
        raise ValueError(
            f"head and trials must be 1-d arrays of the same length >= 1, got shapes "
            f"{head.shape} and {trials.shape}"
        )
    for name, value in (("head", head), ("trials", trials)):
        if not np.all(np.isfinite(value.astype(float))) or np.any(value != np.round(value)):
            raise ValueError(f"{name} must hold whole numbers, got {value}")
    head = head.astype(np.int64)
    trials = trials.astype(np.int64)
    if np.any(trials < 1):
        raise ValueError(f"every condition needs trials >= 1, got {trials}")
    if np.any(head < 0) or np.any(head > trials):
        raise ValueError(f"need 0 <= head <= trials in every condition, got {head} of {trials}")
    return head, trials


def choice_utilities(
    utilities: Utilities, state: int, *, num_learners: int, draws_per_run: int, seed: int
) -> np.ndarray:
    """``[M, 3, A]`` utilities at ``state`` for ``M`` simulated learners of one condition.

    Each learner averages ``draws_per_run`` posterior draws of ``Q_G`` picked uniformly at
    random with replacement (its own estimate of the posterior expected goal utility),
    exactly as one run of :func:`models.social.simulate_choices`.

    Args:
        utilities: normalised :class:`~models.social.Utilities` (``q_goal`` ``[D, S, A]``).
        state: the choice state.
        num_learners: ``M``.
        draws_per_run: draws per learner.
        seed: PRNG seed of the draw indices.
    """
    for name, value in (("num_learners", num_learners), ("draws_per_run", draws_per_run)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    q_goal = np.asarray(utilities.q_goal)
    if q_goal.ndim != 3 or not 0 <= state < q_goal.shape[1]:
        raise ValueError(
            f"need q_goal [D, S, A] and a state in [0, S), got {q_goal.shape}, {state}"
        )
    draws = np.asarray(
        jax.random.randint(
            jax.random.key(int(seed)), (num_learners, draws_per_run), 0, q_goal.shape[0]
        )
    )
    goal = q_goal[draws, state].mean(axis=1)  # [M, A]
    action = np.broadcast_to(np.asarray(utilities.q_action)[state], goal.shape)
    effect = np.broadcast_to(np.asarray(utilities.q_effect)[state], goal.shape)
    return np.stack([action, effect, goal], axis=1)


def predicted_p_head(weights, temperature, utilities, action: int = 0):
    """``[C]`` probability of ``action`` per condition (differentiable).

    Args:
        weights: ``[3]`` ``(lambda_A, lambda_E, lambda_G)`` on the simplex (not checked:
            may be traced).
        temperature: positive Boltzmann temperature.
        utilities: ``[C, M, 3, A]`` (see :class:`WeightData`).
        action: index of the action whose probability is returned.

    Returns:
        ``[C]`` the mean over the ``M`` learners of ``softmax(Q* / temperature)[action]``.
    """
    utilities = jnp.asarray(utilities)
    combined = mix(
        weights, utilities[..., 0, None, :], utilities[..., 1, None, :], utilities[..., 2, None, :]
    )[..., 0, :]  # [C, M, A]
    probs = jax.nn.softmax(combined / temperature, axis=-1)[..., action]
    return jnp.mean(probs, axis=-1)


def weights_model(
    utilities,
    trials,
    head=None,
    *,
    action: int = 0,
    concentration: float = 1.0,
    temperature: float | None = None,
    temperature_median: float = 0.1,
    temperature_log_sd: float = 1.0,
):
    """NumPyro model of the weights and the temperature given head counts.

    Sites: ``lambda`` ``[3]`` (Dirichlet), ``temperature`` (LogNormal, or fixed when
    ``temperature`` is given), deterministic ``p_head`` ``[C]``, and the observed
    ``head`` ``[C]`` (Binomial) in the plate ``condition``.

    Args:
        utilities: ``[C, M, 3, A]`` learner utilities per condition.
        trials: ``[C]`` learners per condition.
        head: ``[C]`` observed head counts (``None`` to sample from the prior predictive).
        action: index of the head action.
        concentration: Dirichlet concentration of the prior on ``lambda``.
        temperature: fix the temperature instead of inferring it.
        temperature_median, temperature_log_sd: LogNormal prior of the temperature.
    """
    lam = numpyro.sample("lambda", dist.Dirichlet(jnp.full(3, concentration)))
    if temperature is None:
        temperature = numpyro.sample(
            "temperature", dist.LogNormal(jnp.log(temperature_median), temperature_log_sd)
        )
    p_head = predicted_p_head(lam, temperature, utilities, action)
    p_head = numpyro.deterministic("p_head", jnp.clip(p_head, 1e-9, 1.0 - 1e-9))
    trials = jnp.asarray(trials)
    with numpyro.plate("condition", trials.shape[0]):
        numpyro.sample("head", dist.Binomial(total_count=trials, probs=p_head), obs=head)


def fit_weight_model(
    data: WeightData,
    *,
    seed: int = 0,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 2,
    target_accept_prob: float = 0.95,
    **model_kwargs,
):
    """Run NUTS on :func:`weights_model` for ``data``.

    Args:
        data: the counts and the learners' utilities.
        seed: PRNG seed.
        num_warmup, num_samples, num_chains: MCMC sizes (per chain).
        target_accept_prob: NUTS step-size adaptation target (high: the posterior is a
            curved ridge).
        model_kwargs: further options of :func:`weights_model` (prior, fixed temperature).

    Returns:
        the run ``numpyro.infer.MCMC`` object.
    """
    from numpyro.infer import MCMC, NUTS

    head, trials = check_counts(data.head, data.trials)
    utilities = np.asarray(data.utilities, dtype=float)
    if utilities.ndim != 4 or utilities.shape[0] != head.shape[0] or utilities.shape[2] != 3:
        raise ValueError(
            f"utilities must be [C, M, 3, A] with C={head.shape[0]} conditions, got "
            f"{utilities.shape}"
        )
    for name, value in (("num_samples", num_samples), ("num_chains", num_chains)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    fixed = model_kwargs.get("temperature")
    if fixed is not None and not (np.isfinite(fixed) and fixed > 0):
        raise ValueError(f"a fixed temperature must be positive, got {fixed}")
    chain_method = "parallel" if jax.local_device_count() >= num_chains else "sequential"
    mcmc = MCMC(
        NUTS(weights_model, target_accept_prob=target_accept_prob),
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method=chain_method,
        progress_bar=False,
    )
    mcmc.run(
        jax.random.key(int(seed)),
        jnp.asarray(utilities),
        jnp.asarray(trials),
        jnp.asarray(head),
        action=data.action,
        **model_kwargs,
    )
    return mcmc
