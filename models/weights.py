"""The social-learning weights ``lambda`` and the choice temperature, inferred from behaviour.

Beyond the paper. Observed: in each condition ``c`` (e.g. hands free / hands occupied)
``k_c`` of ``n_c`` learners used the head. Generative model::

    lambda             ~ Dirichlet(concentration * (1, 1, 1))  # (lambda_A, lambda_E, lambda_G)
    choice_temperature ~ LogNormal(log(choice_temperature_median), choice_temperature_log_sd)
    p_c                = mean_m softmax_a( Q*_{c,m}(x0, a) / choice_temperature )[head]
    k_c                ~ Binomial(n_c, p_c)

with ``Q*_{c,m} = lambda_A Q_A + lambda_E Q_E + lambda_G Q_G^{(c,m)}`` (Eq. 1) at the
choice state ``x0``. ``m`` indexes ``M`` simulated learners ("runs") per condition,
fixed beforehand: each has its own normalised goal utility (the average of a few
BIRL posterior draws, as in :func:`models.social.simulate_choices`), so ``p_c`` is the
population's probability of using the head and a smooth (differentiable) function of
``lambda`` and the choice temperature, which is what NUTS needs.

``choice_temperature`` is the learner's Boltzmann temperature over its actions
(``choice_temperature`` of :func:`models.social.learner_policy`), fitted to the
counts; it has nothing to do with the soft Bellman backup of the planner.

Only two proportions are observed in the light-box data, and ``lambda`` (two free
coordinates) and the choice temperature are three unknowns, so the posterior is a
ridge rather than a point: the summary and the predictive check are the honest
outputs. Fixing it (``choice_temperature=...``) removes one degree of freedom.
:func:`inference.workflows.weights.fit_weight_model` samples this model by NUTS.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from models.checks import check_count, check_seed
from models.social import Utilities, mix

__all__ = [
    "WeightData",
    "choice_utilities",
    "predicted_p_head",
    "weights_model",
    "check_counts",
    "check_weight_data",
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
    num_learners = check_count("num_learners", num_learners)
    check_count("draws_per_run", draws_per_run)
    seed = check_seed(seed)
    q_goal = np.asarray(utilities.q_goal)
    if q_goal.ndim != 3 or not 0 <= state < q_goal.shape[1]:
        raise ValueError(
            f"need q_goal [D, S, A] and a state in [0, S), got {q_goal.shape}, {state}"
        )
    draws = np.asarray(
        jax.random.randint(jax.random.key(seed), (num_learners, draws_per_run), 0, q_goal.shape[0])
    )
    goal = q_goal[draws, state].mean(axis=1)  # [M, A]
    action = np.broadcast_to(np.asarray(utilities.q_action)[state], goal.shape)
    effect = np.broadcast_to(np.asarray(utilities.q_effect)[state], goal.shape)
    return np.stack([action, effect, goal], axis=1)


def predicted_p_head(weights, choice_temperature, utilities, action: int = 0):
    """``[C]`` probability of ``action`` per condition (differentiable).

    Args:
        weights: ``[3]`` ``(lambda_A, lambda_E, lambda_G)`` on the simplex (not checked:
            may be traced).
        choice_temperature: the learner's positive Boltzmann temperature over actions.
        utilities: ``[C, M, 3, A]`` (see :class:`WeightData`).
        action: index of the action whose probability is returned.

    Returns:
        ``[C]`` the mean over the ``M`` learners of
        ``softmax(Q* / choice_temperature)[action]``.
    """
    utilities = jnp.asarray(utilities)
    combined = mix(
        weights, utilities[..., 0, None, :], utilities[..., 1, None, :], utilities[..., 2, None, :]
    )[..., 0, :]  # [C, M, A]
    probs = jax.nn.softmax(combined / choice_temperature, axis=-1)[..., action]
    return jnp.mean(probs, axis=-1)


def weights_model(
    utilities,
    trials,
    head=None,
    *,
    action: int = 0,
    concentration: float = 1.0,
    choice_temperature: float | None = None,
    choice_temperature_median: float = 0.1,
    choice_temperature_log_sd: float = 1.0,
):
    """NumPyro model of the weights and the choice temperature given head counts.

    Sites: ``lambda`` ``[3]`` (Dirichlet), ``choice_temperature`` (LogNormal, or fixed
    when ``choice_temperature`` is given), deterministic ``p_head`` ``[C]``, and the
    observed ``head`` ``[C]`` (Binomial) in the plate ``condition``.

    Args:
        utilities: ``[C, M, 3, A]`` learner utilities per condition.
        trials: ``[C]`` learners per condition.
        head: ``[C]`` observed head counts (``None`` to sample from the prior predictive).
        action: index of the head action.
        concentration: Dirichlet concentration of the prior on ``lambda``.
        choice_temperature: fix the choice temperature instead of inferring it.
        choice_temperature_median, choice_temperature_log_sd: its LogNormal prior.
    """
    lam = numpyro.sample("lambda", dist.Dirichlet(jnp.full(3, concentration)))
    if choice_temperature is None:
        choice_temperature = numpyro.sample(
            "choice_temperature",
            dist.LogNormal(jnp.log(choice_temperature_median), choice_temperature_log_sd),
        )
    p_head = predicted_p_head(lam, choice_temperature, utilities, action)
    p_head = numpyro.deterministic("p_head", jnp.clip(p_head, 1e-9, 1.0 - 1e-9))
    trials = jnp.asarray(trials)
    with numpyro.plate("condition", trials.shape[0]):
        numpyro.sample("head", dist.Binomial(total_count=trials, probs=p_head), obs=head)


def check_weight_data(data: WeightData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(utilities [C, M, 3, A], head [C], trials [C])`` of ``data``, checked."""
    head, trials = check_counts(data.head, data.trials)
    utilities = np.asarray(data.utilities, dtype=float)
    if utilities.ndim != 4 or utilities.shape[0] != head.shape[0] or utilities.shape[2] != 3:
        raise ValueError(
            f"utilities must be [C, M, 3, A] with C={head.shape[0]} conditions, got "
            f"{utilities.shape}"
        )
    return utilities, head, trials
