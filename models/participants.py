"""A hierarchical model of many participants' trial-by-trial choices (NumPyro).

Every participant-level parameter is drawn from a population distribution on an
unconstrained scale, a population location ``mu`` and scale ``sd``:

    alpha_p   = sigmoid(mu_alpha + sd_alpha z_alpha_p)          learning rate
    beta_p    = exp(mu_beta + sd_beta z_beta_p)                 choice sensitivity
    alpha_i   = sigmoid(mu_alpha_i[c] + sd_alpha_i z_alpha_i_p)  imitation rate in
                                                                 condition c (decision
                                                                 biasing, value shaping)
    lambda_G  = sigmoid(mu_lambda_G[c] + sd_lambda_G z_p)        goal weight in condition
                                                                 c (goal inference;
                                                                 lambda_A = 1 - lambda_G)
    eta_p     = exp(mu_eta + sd_eta z_eta_p)                     where eta is latent

with ``z ~ N(0, 1)``. The model's default draws every one non-centred (``mu + sd z``), which keeps
NUTS out of the funnel between ``sd`` and the participants' values when the data say
little about each participant: on a small simulated design (8 participants, 4 blocks
of 20 trials) the centred form diverged in 98.5% of 200 fits. Where every participant
makes many own choices the data pin each ``mu + sd z_p`` instead, a ridge along which
NUTS needs long trajectories; there ``centred=CENTRED`` draws the learning rate and
the choice sensitivity centred (``theta_p ~ N(mu, sd)``): on the 24 participants of
Najar et al. (2020), 240 own choices each, it halved the leapfrog steps per draw and
doubled their ESS. :func:`inference.workflows.participants.fit_participants` picks
between the two by default (``centred="auto"``, :func:`resolve_centred`: centred from
:data:`AUTO_CENTRED_MIN_OWN_CHOICES` own choices per participant). The imitation
parameters and ``eta``, which watched trials inform weakly, are always non-centred;
:func:`participant_values` reads either form.

Conditions enter as population-level locations: ``mu_alpha_i[c]`` (or
``mu_lambda_G[c]``) for each condition ``c`` in which a demonstrator was watched, so a
difference between conditions (skilled against unskilled, say) is a difference of these
with its posterior. In a condition without a demonstrator the imitation parameter does
nothing (``alpha_i = 0``, ``lambda_G = 0``): it would only be confounded with ``beta``.
Participants keep one offset across conditions, so a within-participant design shares
each participant's tendency to imitate.

The likelihood of each block is :func:`models.learners.block_log_likelihood`, vmapped
over blocks and participants; the per-block log-likelihoods are kept (site
``block_log_lik``, ``[P, B]``) for leave-one-block-out cross-validation.

One case of the family does not learn: ``given_utilities`` (:func:`given_utilities_model`),
where each participant's own choices come from the paper's combiner over utilities
given as data, ``softmax(Q*/choice_temperature)`` with ``Q* = lambda_A Q_A + lambda_E
Q_E + lambda_G Q_G`` and ``lambda`` on the 3-simplex, one population-level ``lambda`` and
temperature for all. It is the count model of the infants' choices
(:mod:`models.weights`): one choice per child, nothing learnt from outcomes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from models.learners import (
    LEARNERS,
    LearnerParams,
    block_log_likelihood,
    decision_bias,
    goal_values,
    shaping_counts,
    watched_counts,
)
from models.trials import Trials
from models.weights import check_choice_options, log_choice_probabilities

__all__ = [
    "GIVEN_UTILITIES",
    "MODELS",
    "given_utilities_inputs",
    "given_utilities_model",
    "CENTRED",
    "check_centred",
    "resolve_centred",
    "AUTO_CENTRED_MIN_OWN_CHOICES",
    "participant_values",
    "participants_data",
    "model_inputs",
    "num_local_states",
    "demonstrated_conditions",
    "participants_model",
    "population_sites",
]

_BLOCK_FIELDS = ("states", "actions", "own", "watched", "outcomes", "seen")

#: the case of the family that does not learn: choices from given utilities
GIVEN_UTILITIES = "given_utilities"
#: every model :func:`participants_model` draws: the learners, then the given utilities
MODELS = (*LEARNERS, GIVEN_UTILITIES)

#: the participant-level parameters to centre where every participant makes many own
#: choices (the module docstring); the default centres none
CENTRED = ("alpha", "beta")
#: those that may be centred: each has one value per participant
_CENTRABLE = ("alpha", "beta")
#: ``centred="auto"`` centres :data:`CENTRED` when every participant makes at least this
#: many own choices. The two designs measured bracket it: 240 own choices each (Najar et
#: al. 2020), where centring halved the steps per draw, and at most 80 (the SBC's
#: design), where the centred form diverged in 98.5% of fits.
AUTO_CENTRED_MIN_OWN_CHOICES = 150


def check_centred(centred) -> tuple[str, ...]:
    """``centred`` as a sorted tuple, or ``ValueError`` naming what cannot be centred."""
    if isinstance(centred, str):
        centred = (centred,)
    centred = tuple(sorted(set(centred)))
    bad = [name for name in centred if name not in _CENTRABLE]
    if bad:
        raise ValueError(f"centred may name {_CENTRABLE}, got {bad}")
    return centred


def resolve_centred(centred, trials: Trials) -> tuple[str, ...]:
    """``centred`` checked, with ``"auto"`` read from the data: :data:`CENTRED` when
    every participant makes at least :data:`AUTO_CENTRED_MIN_OWN_CHOICES` own choices,
    else none."""
    if isinstance(centred, str) and centred == "auto":
        fewest = int(trials.own_choice_counts().min())
        return CENTRED if fewest >= AUTO_CENTRED_MIN_OWN_CHOICES else ()
    return check_centred(centred)


def participant_values(draws: dict, name: str) -> np.ndarray:
    """``[N, P]`` each participant's unconstrained ``name`` (before its sigmoid or exp).

    Reads ``theta_<name>`` where the parameter is centred, else ``mu_<name> + sd_<name>
    z_<name>``; for an imitation parameter (one location per demonstrated condition)
    ``[N, P, conditions]``. ``draws``: ``{site: [N, ...]}``.
    """
    if f"theta_{name}" in draws:
        return np.asarray(draws[f"theta_{name}"])
    mu, sd, z = (np.asarray(draws[f"{k}_{name}"]) for k in ("mu", "sd", "z"))
    if mu.ndim == 2:  # [N, conditions]: the participant's offset is shared by all
        return mu[:, None, :] + sd[:, None, None] * z[:, :, None]
    return mu[:, None] + sd[:, None] * z


def participants_data(
    trials: Trials, *, eta: float | None = 1.0, learner: str | None = None
) -> dict:
    """The arrays the model conditions on, as a dict of NumPy arrays (a pytree).

    Each block's states are renumbered ``0..k-1`` in order of appearance (learning
    starts afresh in every block, so only the states a block shows matter), which
    keeps the value tables as small as the largest block's set of states. Where
    ``eta`` is fixed the goal values of every trial are data, computed here once.

    Where ``learner`` is given and a watched trial cannot change what it remembers
    (``private``; ``goal_inference`` with ``eta`` fixed, whose goal values are then
    data; ``decision_biasing``, whose pending bias is then data too,
    :func:`models.learners.decision_bias`; ``value_shaping``, whose pseudo-rewards are
    gathered onto the next own trial, :func:`models.learners.shaping_counts`), each
    block keeps its own trials only, in
    order, and the trial axis
    is cut to the most own trials of any block: the likelihood is the same, and the
    scan over trials, the fit's whole cost, is as long as the own choices.

    Returns:
        ``{field: [P, B, T]}`` for the trial fields, ``q_goal`` ``[P, B, T, A]`` (zeros
        where ``eta`` is latent), ``block_conditions`` and ``block_valid`` ``[P, B]``.
    """
    data = {name: np.asarray(getattr(trials, name)) for name in _BLOCK_FIELDS}
    data["outcomes"] = data["outcomes"].astype(float)
    data["states"] = _local_states(data["states"], data["own"] | data["watched"])
    num_local = int(data["states"].max()) + 1
    data["block_conditions"] = np.asarray(trials.block_conditions)
    data["block_valid"] = np.asarray(trials.block_valid)
    shape = data["states"].shape + (trials.num_actions,)
    data["q_goal"] = np.zeros(shape)
    if eta is not None and trials.num_actions == 2:
        counts = jax.vmap(
            jax.vmap(watched_counts, in_axes=(0, 0, 0, None, None)), in_axes=(0, 0, 0, None, None)
        )(data["states"], data["actions"], data["watched"], num_local, trials.num_actions)
        data["q_goal"] = np.asarray(goal_values(counts, float(eta)))
    if learner == "decision_biasing":
        data["biased"], data["bias_action"] = decision_bias(
            data["states"], data["actions"], data["own"], data["watched"]
        )
    if learner == "value_shaping":
        data["shaping"] = shaping_counts(
            data["states"],
            data["actions"],
            data["own"],
            data["watched"],
            num_local_states(data),
            trials.num_actions,
        )
    if learner in ("private", "decision_biasing", "value_shaping") or (
        learner == "goal_inference" and eta is not None
    ):
        data = _own_trials_only(data)
    return data


def _own_trials_only(data: dict) -> dict:
    """``data`` with each block's own trials first (in order) and the rest cut off.

    A stable sort on "not own" keeps the own trials' order; the trials after them
    are marked neither own nor watched, so they are padding, and the trial axis is
    cut to the longest block's count of own trials.
    """
    own = data["own"]
    order = np.argsort(~own, axis=-1, kind="stable")  # [P, B, T]
    length = max(1, int(own.sum(-1).max()))
    out = dict(data)
    if "shaping" in data:  # already indexed by own trial: only cut
        out["shaping"] = data["shaping"][:, :, :length]
    for name in (*_BLOCK_FIELDS, "q_goal", "biased", "bias_action"):
        if name not in data:
            continue
        values = data[name]
        index = order if values.ndim == 3 else order[..., None]
        out[name] = np.take_along_axis(values, index, axis=2)[:, :, :length]
    kept = out["own"]
    out["watched"] = np.zeros_like(kept)
    out["seen"] = out["seen"] & kept
    out["states"] = np.where(kept, out["states"], 0)
    return out


def _local_states(states: np.ndarray, real: np.ndarray) -> np.ndarray:
    """``[P, B, T]`` each block's states renumbered in order of appearance."""
    local = np.zeros_like(states)
    for index in np.ndindex(states.shape[:2]):
        shown = states[index][real[index]]
        order = {s: i for i, s in enumerate(dict.fromkeys(shown.tolist()))}
        local[index] = [order.get(s, 0) for s in states[index].tolist()]
    return local


def model_inputs(
    trials: Trials, learner: str, *, eta: float | None = 1.0, centred: tuple[str, ...] = ()
) -> tuple[dict, dict]:
    """``(data, options)``: :func:`participants_data` of ``trials`` and the keywords of
    :func:`participants_model` for ``learner`` on them (the model's structure)."""
    data = participants_data(trials, eta=eta, learner=learner)
    options = dict(
        learner=learner,
        num_states=num_local_states(data),
        num_actions=trials.num_actions,
        num_conditions=len(trials.conditions),
        demonstrated=demonstrated_conditions(trials),
        eta=eta,
        centred=centred,
    )
    return data, options


def num_local_states(data: dict) -> int:
    """The value table's number of states: the most any block shows."""
    return int(np.max(data["states"])) + 1


def demonstrated_conditions(trials: Trials) -> tuple[int, ...]:
    """The indices of the conditions in which some demonstrator's choice was watched."""
    watched = np.asarray(trials.watched).any(-1)  # [P, B]
    return tuple(sorted({int(c) for c in np.asarray(trials.block_conditions)[watched]}))


def _population(name: str, shape=(), *, loc: float = 0.0, scale: float = 1.5):
    return numpyro.sample(f"mu_{name}", dist.Normal(loc, scale).expand(shape).to_event(len(shape)))


def _participants(name: str, num: int, sd_scale: float = 1.0):
    """``[P]`` non-centred offsets ``sd z_p`` (added to the location by the caller)."""
    sd = numpyro.sample(f"sd_{name}", dist.HalfNormal(sd_scale))
    with numpyro.plate("participants", num):
        z = numpyro.sample(f"z_{name}", dist.Normal(0.0, 1.0))
    return sd * z


def _participant_parameter(name: str, num: int, centred: tuple, **population):
    """``[P]`` unconstrained values: ``theta_p ~ N(mu, sd)`` or ``mu + sd z_p``."""
    mu = _population(name, **population)
    if name not in centred:
        return mu + _participants(name, num)
    sd = numpyro.sample(f"sd_{name}", dist.HalfNormal(1.0))
    with numpyro.plate("participants", num):
        return numpyro.sample(f"theta_{name}", dist.Normal(mu, sd))


def participants_model(data: dict, *, learner: str, **structure):
    """The hierarchical model of every participant's own choices: :func:`learning_model`
    for a learner of :data:`models.learners.LEARNERS`, :func:`given_utilities_model`
    for :data:`GIVEN_UTILITIES`.

    Args:
        data: :func:`participants_data` (or :func:`given_utilities_inputs`) of the trials.
        learner: one of :data:`MODELS`.
        structure: the model's structural keywords (:func:`model_inputs`).
    """
    if learner == GIVEN_UTILITIES:
        return given_utilities_model(data, **structure)
    return learning_model(data, learner=learner, **structure)


def given_utilities_model(
    data: dict,
    *,
    num_conditions: int,
    concentration: float = 1.0,
    fixed_temperature: bool = False,
    choice_temperature_median: float = 0.1,
    choice_temperature_log_sd: float = 1.0,
):
    """Own choices from given utilities: the combiner with population-level weights.

    Sites: ``lambda`` ``[3]`` (Dirichlet), ``choice_temperature`` (LogNormal, unless
    fixed: then ``data["choice_temperature"]``), deterministic ``p_choice`` ``[C, A]``
    (:func:`models.weights.log_choice_probabilities`) and ``block_log_lik`` ``[P, B]``.

    Args:
        data: :func:`given_utilities_inputs`: ``utilities`` ``[C, M, 3, A]``, ``actions``
            and ``own`` ``[P, B, T]``, ``block_conditions`` and ``block_valid`` ``[P, B]``.
        num_conditions: ``C``.
        concentration: the Dirichlet prior's concentration.
        fixed_temperature: the temperature is data, not a latent.
        choice_temperature_median, choice_temperature_log_sd: its LogNormal prior.
    """
    utilities = data["utilities"]
    lam = numpyro.sample("lambda", dist.Dirichlet(jnp.full(utilities.shape[2], concentration)))
    if fixed_temperature:
        temperature = data["choice_temperature"]
    else:
        temperature = numpyro.sample(
            "choice_temperature",
            dist.LogNormal(jnp.log(choice_temperature_median), choice_temperature_log_sd),
        )
    log_p = log_choice_probabilities(lam, temperature, utilities)  # [C, A]
    numpyro.deterministic("p_choice", jnp.exp(log_p))
    per_trial = log_p[data["block_conditions"][..., None], data["actions"]]  # [P, B, T]
    log_lik = jnp.where(data["own"], per_trial, 0.0).sum(-1)
    log_lik = jnp.where(data["block_valid"], log_lik, 0.0)
    numpyro.deterministic("block_log_lik", log_lik)
    numpyro.factor("choices", log_lik.sum())


def given_utilities_inputs(
    trials: Trials, utilities, choice_options: dict | None = None
) -> tuple[dict, dict]:
    """``(data, options)`` of :func:`given_utilities_model` for ``trials``.

    Args:
        trials: own choices only, all in one state (the state the utilities are of).
        utilities: ``[C, M, 3, A]`` normalised ``(Q_A, Q_E, Q_G)`` at that state for
            ``M`` simulated learners in each of the trials' ``C`` conditions.
        choice_options: :data:`models.weights.CHOICE_OPTIONS` to set.

    Raises:
        ValueError: utilities of the wrong shape or not finite; watched trials (the
            utilities already hold what was learnt from the demonstrator); own choices
            in more than one state; a bad option.
        TypeError: an option the model does not have.
    """
    structure, fixed = check_choice_options(choice_options)
    utilities = np.asarray(utilities, dtype=float)
    expected = (len(trials.conditions), 3, trials.num_actions)
    if utilities.ndim != 4 or (utilities.shape[0], *utilities.shape[2:]) != expected:
        raise ValueError(
            f"utilities must be [C, M, 3, A] = [{expected[0]}, M, 3, {expected[2]}] for the "
            f"trials' conditions {trials.conditions} and actions, got {utilities.shape}"
        )
    if utilities.shape[1] < 1 or not np.all(np.isfinite(utilities)):
        raise ValueError("utilities must hold finite values for at least one learner")
    own, watched = np.asarray(trials.own), np.asarray(trials.watched)
    if watched.any():
        raise ValueError(
            f"{GIVEN_UTILITIES} fits own choices given utilities, but the trials hold "
            f"{int(watched.sum())} watched trials: what was learnt from the demonstrator "
            "is in the utilities"
        )
    states = np.unique(np.asarray(trials.states)[own])
    if states.size != 1:
        raise ValueError(
            f"utilities are of one choice state, but the own choices are in states "
            f"{states.tolist()}"
        )
    data = {
        "utilities": utilities,
        "actions": np.asarray(trials.actions),
        "own": own,
        "block_conditions": np.asarray(trials.block_conditions),
        "block_valid": np.asarray(trials.block_valid),
    }
    if fixed is not None:
        data["choice_temperature"] = np.asarray(fixed)
    return data, dict(learner=GIVEN_UTILITIES, num_conditions=len(trials.conditions), **structure)


def learning_model(
    data: dict,
    *,
    learner: str,
    num_states: int,
    num_actions: int,
    num_conditions: int,
    demonstrated: tuple[int, ...],
    eta: float | None = 1.0,
    q0: float = 0.5,
    centred: tuple[str, ...] = (),
):
    """The hierarchical model (module docstring) of the learners' own choices.

    Args:
        data: :func:`participants_data` of the trials.
        learner: one of :data:`models.learners.LEARNERS`.
        num_states: :func:`num_local_states` of ``data``; num_actions: the task's.
        num_conditions: the number of conditions (``len(trials.conditions)``).
        demonstrated: :func:`demonstrated_conditions` of the trials.
        eta: the demonstrator's rationality assumed by goal inference (the one
            ``data`` was made with), or ``None`` for a latent one per participant
            (hierarchical too).
        q0: the values every block starts from.
        centred: the parameters drawn centred (default none; :data:`CENTRED` where every
            participant makes many own choices).
    """
    num_participants = data["states"].shape[0]
    alpha = jax.nn.sigmoid(_participant_parameter("alpha", num_participants, centred))
    beta = jnp.exp(_participant_parameter("beta", num_participants, centred, loc=1.5, scale=1.0))
    zeros = jnp.zeros((num_participants, num_conditions))
    imitation = zeros  # [P, C] alpha_i or lambda_G
    eta_p = jnp.full(num_participants, 1.0 if eta is None else float(eta))
    if learner != "private" and demonstrated:
        name = "lambda_G" if learner == "goal_inference" else "alpha_i"
        mu = _population(name, (len(demonstrated),))
        offsets = _participants(name, num_participants)
        rate = jax.nn.sigmoid(mu[None, :] + offsets[:, None])  # [P, len(demonstrated)]
        imitation = zeros.at[:, jnp.asarray(demonstrated)].set(rate)
        numpyro.deterministic(f"population_{name}", jax.nn.sigmoid(mu))
    if learner == "goal_inference" and eta is None:
        eta_p = jnp.exp(_population("eta", scale=1.0) + _participants("eta", num_participants, 0.5))
    block_imitation = jnp.take_along_axis(imitation, data["block_conditions"], axis=1)  # [P, B]

    fixed_goal = eta is not None

    known_bias = "biased" in data  # decision biasing's, read from the data
    known_shaping = "shaping" in data  # value shaping's

    def one_block(a, b, rate, e, block, q_goal, bias, shaping):
        weights = jnp.stack([1.0 - rate, rate])
        params = LearnerParams(alpha=a, beta=b, alpha_i=rate, weights=weights, eta=e)
        return block_log_likelihood(
            learner,
            params,
            block,
            num_states=num_states,
            num_actions=num_actions,
            q0=q0,
            q_goal=q_goal if fixed_goal else None,
            bias=bias if known_bias else None,
            shaping=shaping if known_shaping else None,
        )

    blocks = tuple(data[name] for name in _BLOCK_FIELDS)
    bias = (data["biased"], data["bias_action"]) if known_bias else data["q_goal"][..., 0]
    shaping = data["shaping"] if known_shaping else data["q_goal"][..., 0]
    over_blocks = jax.vmap(one_block, in_axes=(None, None, 0, None, 0, 0, 0, 0))
    over_participants = jax.vmap(over_blocks, in_axes=(0, 0, 0, 0, 0, 0, 0, 0))
    log_lik = over_participants(
        alpha, beta, block_imitation, eta_p, blocks, data["q_goal"], bias, shaping
    )
    log_lik = jnp.where(data["block_valid"], log_lik, 0.0)
    numpyro.deterministic("block_log_lik", log_lik)
    numpyro.factor("choices", log_lik.sum())


def population_sites(
    learner: str, eta: float | None = 1.0, *, fixed_temperature: bool = False
) -> tuple[str, ...]:
    """The population-level sites of a model (what convergence is judged on)."""
    if learner not in MODELS:
        raise ValueError(f"learner must be one of {MODELS}, got {learner!r}")
    if learner == GIVEN_UTILITIES:
        return ("lambda",) if fixed_temperature else ("lambda", "choice_temperature")
    sites = ["mu_alpha", "sd_alpha", "mu_beta", "sd_beta"]
    if learner != "private":
        name = "lambda_G" if learner == "goal_inference" else "alpha_i"
        sites += [f"mu_{name}", f"sd_{name}"]
    if learner == "goal_inference" and eta is None:
        sites += ["mu_eta", "sd_eta"]
    return tuple(sites)
