"""The social-learning weights ``lambda`` and the choice temperature, inferred from counts.

Beyond the paper. Observed: in each condition ``c`` (e.g. hands free / hands occupied)
``k_c`` of ``n_c`` learners used the head. Generative model::

    lambda             ~ Dirichlet(concentration * (1, 1, 1))  # (lambda_A, lambda_E, lambda_G)
    choice_temperature ~ LogNormal(log(choice_temperature_median), choice_temperature_log_sd)
    p_c                = mean_m softmax_a( Q*_{c,m}(x0, a) / choice_temperature )
    each learner of c  chooses a ~ Categorical(p_c)   (so k_c ~ Binomial(n_c, p_c[head]))

with ``Q*_{c,m} = lambda_A Q_A + lambda_E Q_E + lambda_G Q_G^{(c,m)}`` (Eq. 1) at the
choice state ``x0``. ``m`` indexes ``M`` simulated learners ("runs") per condition,
fixed beforehand: each has its own normalised goal utility (the average of a few
BIRL posterior draws, as in :func:`models.social.simulate_choices`), so ``p_c`` is the
population's choice probabilities and a smooth (differentiable) function of
``lambda`` and the choice temperature, which is what NUTS needs.

This is the ``given_utilities`` case of the participants' model
(:func:`models.participants.given_utilities_model`): each learner is a participant
with one block of one own choice, no learning, and utilities given as data. The counts
become such trials by :func:`weight_trials`, and
:func:`inference.workflows.weights.fit_weight_model` fits them through
:func:`inference.workflows.participants.fit_participants`. Every parameter is
population-level: one choice per learner cannot tell one learner's ``lambda`` from
another's, and the ``M`` simulated learners already carry the population's spread of
goal estimates.

``choice_temperature`` is the learner's Boltzmann temperature over its actions
(``choice_temperature`` of :func:`models.social.learner_policy`), fitted to the
counts; it has nothing to do with the soft Bellman backup of the planner.

Only two proportions are observed in the light-box data, and ``lambda`` (two free
coordinates) and the choice temperature are three unknowns, so the posterior is a
ridge rather than a point: the summary and the predictive check are the honest
outputs. Fixing it (``choice_temperature=...``) removes one degree of freedom.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from models.checks import check_count, check_seed
from models.social import Utilities, mix

__all__ = [
    "WeightData",
    "choice_utilities",
    "log_choice_probabilities",
    "predicted_p_head",
    "CHOICE_OPTIONS",
    "check_choice_options",
    "weight_trials",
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


def log_choice_probabilities(weights, choice_temperature, utilities):
    """``[C, A]`` log probability of each action per condition (differentiable).

    Args:
        weights: ``[3]`` ``(lambda_A, lambda_E, lambda_G)`` on the simplex (not checked:
            may be traced).
        choice_temperature: the learner's positive Boltzmann temperature over actions.
        utilities: ``[C, M, 3, A]`` (see :class:`WeightData`).

    Returns:
        ``[C, A]`` the log of the mean over the ``M`` learners of
        ``softmax(Q* / choice_temperature)``, computed as a log-sum-exp of the learners'
        log-softmax so that a nearly greedy learner's small probabilities keep their
        digits.
    """
    utilities = jnp.asarray(utilities)
    combined = mix(
        weights, utilities[..., 0, None, :], utilities[..., 1, None, :], utilities[..., 2, None, :]
    )[..., 0, :]  # [C, M, A]
    log_probs = jax.nn.log_softmax(combined / choice_temperature, axis=-1)
    return jax.nn.logsumexp(log_probs, axis=1) - jnp.log(utilities.shape[1])


def predicted_p_head(weights, choice_temperature, utilities, action: int = 0):
    """``[C]`` probability of ``action`` per condition: ``exp`` of
    :func:`log_choice_probabilities` at ``action``."""
    return jnp.exp(log_choice_probabilities(weights, choice_temperature, utilities)[:, action])


#: the options of the count model a fit may set, with their defaults: the Dirichlet
#: concentration of the prior on ``lambda``, a fixed choice temperature (``None``:
#: inferred), and the LogNormal prior of an inferred one
CHOICE_OPTIONS = {
    "concentration": 1.0,
    "choice_temperature": None,
    "choice_temperature_median": 0.1,
    "choice_temperature_log_sd": 1.0,
}


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be positive, got {value}")
    return float(value)


def check_choice_options(options: dict | None) -> tuple[dict, float | None]:
    """``(structure, fixed_temperature)``: the count model's static options, checked.

    ``structure`` holds ``concentration``, ``fixed_temperature`` (bool) and, where the
    temperature is inferred, its prior's median and log-sd; a fixed temperature's value
    is returned apart because it is data (another value runs the same program).

    Raises:
        TypeError: an option the model does not have.
        ValueError: an option that is not a positive number.
    """
    options = dict(options or {})
    unknown = sorted(set(options) - set(CHOICE_OPTIONS))
    if unknown:
        raise TypeError(f"the count model has no options {unknown} (it has {list(CHOICE_OPTIONS)})")
    given = CHOICE_OPTIONS | options
    fixed = given["choice_temperature"]
    if fixed is not None:
        fixed = _positive("a fixed choice_temperature", fixed)
    structure = {
        "concentration": _positive("concentration", given["concentration"]),
        "fixed_temperature": fixed is not None,
    }
    if fixed is None:  # the prior's settings matter only when the temperature is inferred
        for name in ("choice_temperature_median", "choice_temperature_log_sd"):
            structure[name] = _positive(name, given[name])
    return structure, fixed


def weight_trials(data: WeightData):
    """The counts of ``data`` as :class:`~models.trials.Trials`: one participant per
    learner, one block of one own choice in its condition, the counted action for
    ``head[c]`` of the ``trials[c]`` learners of condition ``c`` and the other action for
    the rest (so the task must have two actions: counts of one action of more do not
    say what the others chose)."""
    from models.trials import Columns, trials_from_table

    utilities, head, trials = check_weight_data(data)
    action = data.action
    num_actions = utilities.shape[-1]
    if isinstance(action, bool) or not isinstance(action, (int, np.integer)):
        raise ValueError(f"action must be an integer index, got {action!r}")
    if not 0 <= action < num_actions:
        raise ValueError(f"action must be in [0, {num_actions}), got {action}")
    if num_actions != 2:
        raise ValueError(
            f"counts of one action give every learner's choice only with two actions, got "
            f"{num_actions}: give the learners' actions as trials to "
            "inference.workflows.participants.fit_participants"
        )
    condition = np.repeat(np.arange(len(data.conditions)), trials)
    counted = np.concatenate([np.arange(n) < k for k, n in zip(head, trials)])
    table = {
        "participant": np.arange(condition.size),
        "block": np.zeros(condition.size, int),
        "trial": np.zeros(condition.size, int),
        "state": np.zeros(condition.size, int),
        "actor": np.full(condition.size, "self"),
        "action": np.where(counted, action, 1 - action),
        "condition": np.asarray(data.conditions, dtype=object)[condition],
    }
    columns = Columns(outcome=None, condition="condition")
    trials_ = trials_from_table(table, num_states=1, num_actions=2, columns=columns)
    if trials_.conditions != tuple(data.conditions):  # two conditions of one name merge
        raise ValueError(f"condition names must be distinct, got {tuple(data.conditions)}")
    return trials_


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
