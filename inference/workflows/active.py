"""A learner that asks: active querying of the demonstrator.

The loop (Lopes, Melo & Montesano, ECML PKDD 2009):

1. start from a small demonstration ``H``;
2. fit the reward posterior ``p(r | H)``;
3. score every queryable state by a criterion of the posterior draws
   (:mod:`inference.workflows.query_criteria`);
4. ask the demonstrator at the best state (ties broken uniformly at random); the
   simulated demonstrator answers with its Boltzmann policy
   ``softmax(eta Q_true(x, .))``;
5. add the pair to ``H`` (one pair per query) and repeat from 2.

Two implementations of step 2:

* :func:`query_loop` -- one run with MCMC: every fit is :func:`inference.fit` with
  NUTS, each refit starting its chain at the previous posterior's mean reward with a
  short warm-up (``refit_warmup``). ``fit`` pads the demonstration to its bucket
  length, so a loop of ``budget`` queries compiles the sampler once per bucket (and
  once more for the first, longer, cold fit).
* :func:`query_runs` -- many runs and criteria at once with a Laplace approximation
  (:class:`LaplaceDraws`), as one ``jit(vmap(vmap(scan)))`` program: no Python loop
  over runs, criteria or queries. The posterior is approximated, in the prior's
  unconstrained space ``z`` (``theta = T(z)``, e.g. a scaled logistic onto the box of a
  uniform prior, whose density -- with its Jacobian -- is then proper and smooth), by
  the Gaussian ``N(z*, H^{-1})`` at the mode ``z*`` of ``U(z) = -log p(T(z), H) -
  log |T'(z)|`` with ``H`` its Hessian (:func:`inference.tuning.laplace.laplace_approximation`,
  eigenvalues made positive). The mode is found by Adam, each refit starting from the
  previous mode. Draws ``z_d ~ N(z*, H^{-1})`` give rewards ``T(z_d)``. One round of
  40 Adam steps from the previous mode is enough for a refit: on the 8 x 8 gridworld
  of :mod:`experiments.active_learning` (20 demonstrations of 9 pairs,
  :func:`experiments.active_learning.laplace_refit_study`) it reaches a potential
  0.22 nats *below* a cold search of 320 steps, and its greedy-policy predictive is
  0.080 (mean total variation over states) from the cold one's with the same
  Gaussian noise, against 0.126 between two cold fits with different noise; 2 or 4
  rounds change that to 0.077. This is a
  cheap, smooth approximation, not the posterior: it misses skew and multiple modes
  (on a prior box it is a Gaussian bump mapped through a logistic), which is enough
  to rank states by how uncertain the learner is there but not to report posterior
  probabilities. Fixed ``eta`` only.

The learner's policy after each fit is the action most probably optimal per state,
``argmax_a P(a optimal at x | H)`` (:func:`learned_policy`), and it is judged by
:func:`policy_loss` and :func:`expected_value_difference` against the true reward.

Queryable states: every state that is not absorbing (every action stays there with
probability one: the game is over), or a given list of candidates, none absorbing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from numpyro.distributions.transforms import biject_to

from inference.runtime.distributed import run_batched
from inference.tuning.adam import adam, cosine_rates
from inference.tuning.laplace import MAX_DIMENSION, laplace_approximation, laplace_starts
from inference.workflows.predictive import greedy_policy_predictive
from inference.workflows.query_criteria import (
    CRITERIA,
    VAR_LEVEL,
    greedy_action_entropy,
    information_gain,
    policy_values,
    random_scores,
    value_at_risk,
)
from models.birl import BIRLProblem
from models.checks import check_count, check_seed
from models.demonstration import Demonstration
from models.mdp import MDP
from models.planning import policy_evaluation

__all__ = [
    "absorbing_states",
    "queryable_states",
    "criterion_index",
    "score_states",
    "choose_state",
    "demonstrator_answer",
    "learned_policy",
    "policy_loss",
    "expected_value_difference",
    "LaplaceDraws",
    "laplace_reward_draws",
    "QueryLoop",
    "query_loop",
    "QueryRuns",
    "query_runs",
]

#: a state is absorbing when every action stays with at least this probability
ABSORBING_TOLERANCE = 1e-9


# -- which states, which criterion --------------------------------------------------------------


def absorbing_states(mdp: MDP) -> np.ndarray:
    """``[S]`` mask of the states that every action keeps with probability one."""
    probs = np.asarray(mdp.probs)
    if mdp.is_sparse:
        here = np.asarray(mdp.indices) == np.arange(mdp.num_states)[None, :, None]
        stay = np.sum(np.where(here, probs, 0.0), axis=-1)  # [A, S]
    else:
        stay = np.einsum("axx->ax", probs)
    return np.all(stay >= 1.0 - ABSORBING_TOLERANCE, axis=0)


def queryable_states(mdp: MDP, candidates: Sequence | None = None) -> np.ndarray:
    """``[S]`` mask of the states the learner may ask about.

    Args:
        mdp: the world.
        candidates: state indices or labels; default every state that is not absorbing.

    Raises:
        ValueError: an invalid label or index, an absorbing candidate, or no state left.
    """
    absorbing = absorbing_states(mdp)
    if candidates is None:
        mask = ~absorbing
    else:
        if isinstance(candidates, (str, bytes)) or np.ndim(candidates) != 1:
            raise ValueError(f"candidates must be a sequence of states, got {candidates!r}")
        indices = [
            mdp.state_index(c.item() if isinstance(c, np.generic) else c) for c in candidates
        ]
        for given, index in zip(candidates, indices):
            if absorbing[index]:
                raise ValueError(
                    f"state {given!r} is absorbing (every action stays there): the "
                    "demonstrator cannot be asked what to do in it"
                )
        mask = np.zeros(mdp.num_states, bool)
        mask[indices] = True
    if not mask.any():
        raise ValueError("no state can be queried: every state is absorbing")
    return mask


def criterion_index(criterion: str) -> int:
    """The position of ``criterion`` in :data:`~inference.workflows.query_criteria.CRITERIA`."""
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; choose from {', '.join(CRITERIA)}")
    return CRITERIA.index(criterion)


def score_states(criterion, key, mdp: MDP, q_values, rewards, policy, eta, alpha=VAR_LEVEL):
    """``[S]`` scores of criterion number ``criterion`` (may be traced: ``lax.switch``).

    Args:
        criterion: index into :data:`~inference.workflows.query_criteria.CRITERIA`.
        key: PRNG key (the random criterion's).
        mdp: the learner's world model.
        q_values: ``[draws, S, A]`` action values of the posterior draws.
        rewards: ``[draws, S]`` (or ``[draws, S, A]``) their rewards.
        policy: ``[S]`` the learner's current policy (the value at risk's ``pi``).
        eta: the demonstrator's confidence (information gain).
        alpha: the value at risk's level.
    """
    branches = (
        lambda: random_scores(key, mdp.num_states).astype(q_values.dtype),
        lambda: greedy_action_entropy(q_values),
        lambda: value_at_risk(q_values, policy_values(mdp, rewards, policy), alpha),
        lambda: information_gain(q_values, eta),
    )
    return lax.switch(criterion, branches)


def choose_state(key, scores, mask, rtol: float = 1e-6):
    """The queryable state of highest score, uniform among those within ``rtol`` of it.

    Ties are common (a state never seen and its neighbours often score the same): a
    fixed tie-break, e.g. the first index, would bias the queries to one corner.
    """
    scores = jnp.where(mask, scores, -jnp.inf)
    best = jnp.max(scores)
    near = mask & (scores >= best - rtol * jnp.maximum(1.0, jnp.abs(best)))
    return jax.random.categorical(key, jnp.where(near, 0.0, -jnp.inf)).astype(jnp.int32)


def demonstrator_answer(key, q_values, eta, state):
    """The simulated demonstrator's action at ``state``: ``a ~ softmax(eta Q(state, .))``."""
    return jax.random.categorical(key, eta * q_values[state]).astype(jnp.int32)


def learned_policy(q_values):
    """``[S]`` the action most probably optimal per state, from ``[draws, S, A]`` draws."""
    return jnp.argmax(greedy_policy_predictive(q_values), axis=-1).astype(jnp.int32)


def policy_loss(policy, optimal, evaluated):
    """Fraction of the ``evaluated`` states whose action is not optimal.

    Args:
        policy: ``[S]`` actions.
        optimal: ``[S, A]`` mask of the optimal actions for the true reward.
        evaluated: ``[S]`` mask of the states that count.
    """
    wrong = ~jnp.take_along_axis(optimal, policy[:, None], axis=-1)[:, 0]
    return jnp.sum(wrong & evaluated) / jnp.sum(evaluated)


def expected_value_difference(mdp: MDP, reward, optimal_values, policy, evaluated):
    """Mean over the ``evaluated`` start states of ``V*(x) - V^pi(x)`` under the true reward.

    Args:
        mdp: the world.
        reward: ``[S]`` (or ``[S, A]``) true reward.
        optimal_values: ``[S]`` its optimal values ``V*``.
        policy: ``[S]`` the learner's actions.
        evaluated: ``[S]`` mask of the start states (uniform over them).
    """
    one_hot = jax.nn.one_hot(policy, mdp.num_actions, dtype=optimal_values.dtype)
    loss = optimal_values - policy_evaluation(mdp, reward, one_hot)
    return jnp.sum(jnp.where(evaluated, loss, 0.0)) / jnp.sum(evaluated)


# -- checks shared by both loops -------------------------------------------------------------------


def _check_problem(problem: BIRLProblem) -> None:
    if not isinstance(problem, BIRLProblem):
        raise ValueError(f"problem must be a BIRLProblem, got {type(problem).__name__}")
    if problem.latent_eta:
        raise ValueError("active querying needs a fixed eta (the demonstrator's confidence)")


def _check_demonstrator(problem: BIRLProblem, demonstrator_q, demonstrator_eta) -> tuple:
    q_values = np.asarray(demonstrator_q, dtype=float)
    shape = (problem.mdp.num_states, problem.mdp.num_actions)
    if q_values.shape != shape:
        raise ValueError(f"demonstrator_q must be [S, A] = {list(shape)}, got {q_values.shape}")
    if not np.all(np.isfinite(q_values)):
        raise ValueError("demonstrator_q has non-finite entries")
    eta = float(problem.eta) if demonstrator_eta is None else demonstrator_eta
    eta_value = np.asarray(eta, dtype=float)
    if eta_value.shape != () or not np.isfinite(eta_value) or eta_value <= 0:
        raise ValueError(f"demonstrator_eta must be a positive number, got {demonstrator_eta!r}")
    return jnp.asarray(q_values, jnp.result_type(float)), float(eta_value)


def _check_alpha(alpha) -> float:
    value = np.asarray(alpha, dtype=float)
    if value.shape != () or not 0.0 <= value <= 1.0:
        raise ValueError(f"alpha must be a level in [0, 1], got {alpha!r}")
    return float(value)


# -- one run with MCMC -----------------------------------------------------------------------------


class QueryLoop(NamedTuple):
    """What :func:`query_loop` returns (``B = budget``)."""

    demonstration: Demonstration
    """The first demonstration followed by the ``B`` answers."""
    states: np.ndarray
    """``[B]`` the state asked at each query."""
    actions: np.ndarray
    """``[B]`` the demonstrator's answers."""
    scores: np.ndarray
    """``[B, S]`` the criterion's scores that chose each query (``-inf`` where not queryable)."""
    policies: np.ndarray
    """``[B + 1, S]`` the learner's policy after 0, 1, ..., B answers."""
    posterior: object
    """The last :class:`~inference.results.posterior.Posterior` (after all ``B`` answers)."""


@partial(jax.jit, static_argnums=0)
def _score_and_ask(criterion: int, key, mdp, q_values, rewards, mask, true_q, eta, alpha):
    key_score, key_choose, key_answer = jax.random.split(key, 3)
    policy = learned_policy(q_values)
    scores = score_states(criterion, key_score, mdp, q_values, rewards, policy, eta, alpha)
    state = choose_state(key_choose, scores, mask)
    action = demonstrator_answer(key_answer, true_q, eta, state)
    return jnp.where(mask, scores, -jnp.inf), state, action, policy


def query_loop(
    problem: BIRLProblem,
    demonstration: Demonstration,
    demonstrator_q,
    *,
    criterion: str,
    budget: int,
    demonstrator_eta: float | None = None,
    candidates: Sequence | None = None,
    num_warmup: int = 300,
    refit_warmup: int = 50,
    num_samples: int = 200,
    num_chains: int = 1,
    alpha: float = VAR_LEVEL,
    seed: int = 0,
) -> QueryLoop:
    """Ask the demonstrator ``budget`` times, refitting a NUTS posterior after each answer.

    Args:
        problem: the learner's posterior (fixed ``eta``).
        demonstration: the first pairs.
        demonstrator_q: ``[S, A]`` the demonstrator's action values (its true reward's).
        criterion: one of :data:`~inference.workflows.query_criteria.CRITERIA`.
        budget: number of queries, at least 1.
        demonstrator_eta: the demonstrator's confidence (default: the problem's ``eta``).
        candidates: states that may be asked (default: every non-absorbing state).
        num_warmup: warm-up of the first fit, from NumPyro's random start.
        refit_warmup: warm-up of each refit, started at the previous posterior mean
            reward. 50 is enough: on a 5 x 5 gridworld (6 pairs, then 7;
            :func:`experiments.active_learning.refit_warmup_study`, 2 demonstrations)
            the greedy-policy predictive of 300 draws after 50 warm-up steps is 0.025
            and 0.027 (mean total variation over states) from a reference of two
            chains of 500 + 1000, where a cold fit with 500 warm-up steps is 0.030
            and 0.043; 10 steps give 0.037 and 0.035, but 25 give 0.085 and 0.071
            (NumPyro's mass-matrix windows, too short to estimate it, start at 20).
        num_samples, num_chains: draws per chain and chains of every fit.
        alpha: the value at risk's level.
        seed: every random choice (fits, ties, random scores, answers) derives from it.
    """
    from inference.fit import fit
    from inference.kernels import NUTS

    index = criterion_index(criterion)
    budget = check_count("budget", budget)
    _check_problem(problem)
    demonstration = problem.check_demonstration(demonstration)
    if demonstration.batch_shape:
        raise ValueError("query_loop runs one demonstration; query_runs runs a batch")
    true_q, eta = _check_demonstrator(problem, demonstrator_q, demonstrator_eta)
    mask = jnp.asarray(queryable_states(problem.mdp, candidates))
    alpha = _check_alpha(alpha)
    key_fits, key_steps = jax.random.split(jax.random.key(check_seed(seed)))
    fit_seeds = np.asarray(jax.random.randint(key_fits, (budget + 1,), 0, 2**31 - 1))
    options = {"kernel": NUTS(), "num_samples": num_samples, "num_chains": num_chains}
    states = list(np.asarray(demonstration.states))
    actions = list(np.asarray(demonstration.actions))
    start, chosen, answers, scores, policies = None, [], [], [], []
    for step in range(budget + 1):
        warmup = num_warmup if start is None else refit_warmup
        demo = Demonstration(problem.mdp, states, actions)
        posterior = fit(
            problem, demo, num_warmup=warmup, init_theta=start, seed=int(fit_seeds[step]), **options
        )
        theta = posterior.param_samples()[problem.param_site]
        start = theta.mean(axis=0)
        q_values = jnp.asarray(posterior.q_value_samples())
        rewards = jnp.asarray(posterior.reward_samples())
        score, state, action, policy = _score_and_ask(
            index, jax.random.fold_in(key_steps, step), problem.mdp, q_values, rewards, mask,
            true_q, eta, alpha,
        )  # fmt: skip
        policies.append(np.asarray(policy))
        if step == budget:
            break
        chosen.append(int(state))
        answers.append(int(action))
        scores.append(np.asarray(score))
        states.append(int(state))
        actions.append(int(action))
    return QueryLoop(
        Demonstration(problem.mdp, states, actions),
        np.asarray(chosen, np.int32),
        np.asarray(answers, np.int32),
        np.stack(scores),
        np.stack(policies),
        posterior,
    )


# -- many runs with a Laplace approximation ----------------------------------------------------


@dataclass(frozen=True)
class LaplaceDraws:
    """The Laplace approximation of :func:`query_runs` (see the module docstring).

    Every fit searches the mode by Adam, in rounds of ``steps`` steps whose step
    size decays on a cosine from its first value (:func:`inference.tuning.adam.cosine_rates`).

    Attributes:
        num_draws: Gaussian draws per fit.
        steps: Adam steps per round.
        first_rounds, first_learning_rate: rounds and first step size of the first fit,
            from ``z = 0`` (the centre of a prior box).
        refit_learning_rate: the first step size of every refit (one round, from the
            previous mode). Adam's first steps move every coordinate by about the step
            size, so a refit near the mode takes small steps.
    """

    num_draws: int = 64
    steps: int = 40
    first_rounds: int = 8
    first_learning_rate: float = 0.3
    refit_learning_rate: float = 0.05

    def __post_init__(self):
        check_count("num_draws", self.num_draws, minimum=2)
        check_count("steps", self.steps)
        check_count("first_rounds", self.first_rounds)
        for name in ("first_learning_rate", "refit_learning_rate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")


def _potential(problem: BIRLProblem, demonstration: Demonstration, z):
    """``U(z) = -log p(T(z), H) - log |T'(z)|`` in the prior's unconstrained space."""
    transform = biject_to(problem.prior.support)
    theta = transform(z)
    log_joint = problem.log_joint({problem.param_site: theta}, demonstration)
    return -(log_joint + jnp.sum(transform.log_abs_det_jacobian(z, theta)))


def laplace_reward_draws(
    problem: BIRLProblem, demonstration: Demonstration, key, z_start, rates, rounds,
    num_draws: int,
):  # fmt: skip
    """``(mode z* [D], theta draws [num_draws, ...])`` of the Laplace approximation (pure).

    The mode is searched by ``rounds`` (may be traced) runs of Adam over the step
    sizes ``rates [T]`` from ``z_start [D]``, each from the last one's end: the first
    fit's long search and a refit's short one share one compiled body.
    """
    shape = problem.reward_model.param_shape

    def potential(z):
        return _potential(problem, demonstration, z.reshape(shape))

    def search(_, z):
        return adam(potential, z, rates, lambda z: z)[0]

    mode = lax.fori_loop(0, rounds, search, z_start)
    approximation = laplace_approximation(
        lambda params: potential(params["z"]), {"z": mode}, adam_steps=0, max_iterations=0
    )
    z = laplace_starts(approximation, key, num_draws).reshape((num_draws, *shape))
    theta = jax.vmap(biject_to(problem.prior.support))(z)
    return approximation.mode, theta


class QueryRuns(NamedTuple):
    """What :func:`query_runs` returns: ``C`` criteria, ``R`` runs, ``B`` queries."""

    criteria: tuple[str, ...]
    """The criteria, in the order of the first axis."""
    states: np.ndarray
    """``[C, R, B]`` the state asked at each query."""
    actions: np.ndarray
    """``[C, R, B]`` the demonstrator's answers."""
    scores: np.ndarray
    """``[C, R, B, S]`` the scores that chose each query (``-inf`` where not queryable)."""
    policies: np.ndarray
    """``[C, R, B + 1, S]`` the learner's policy after 0, 1, ..., B answers."""
    demonstrations: Demonstration
    """``[C, R, n + B]`` the first pairs followed by the answers."""


def _append(demo: Demonstration, at, state, action, asked) -> Demonstration:
    """``demo`` with the pair ``(state, action)`` of weight one at position ``at`` if ``asked``.

    The demonstration has room for every answer from the start (pairs of weight
    zero), so its shape, and the compiled program, stay the same as it grows.
    """
    at = jnp.minimum(at, demo.states.shape[-1] - 1)
    return Demonstration.tree_unflatten(
        (demo.num_states, demo.num_actions),
        (
            demo.states.at[at].set(jnp.where(asked, state, demo.states[at])),
            demo.actions.at[at].set(jnp.where(asked, action, demo.actions[at])),
            demo.weights.at[at].set(jnp.where(asked, 1.0, demo.weights[at])),
        ),
    )


def _one_run(config: tuple, criterion, problem, demonstration, key, mask, true_q, eta, alpha):
    """One run of ``budget`` queries (a ``scan``); ``config = (approximation, n, budget)``."""
    approximation, first_length, budget = config
    shape = problem.reward_model.param_shape
    mdp = problem.mdp

    def fit_and_ask(z_start, demo, step_key, step_index):
        key_draws, key_ask = jax.random.split(step_key)
        first = step_index == 0
        rate = jnp.where(
            first, approximation.first_learning_rate, approximation.refit_learning_rate
        )
        rates = cosine_rates(1.0, approximation.steps) * rate
        rounds = jnp.where(first, approximation.first_rounds, 1)
        mode, theta = laplace_reward_draws(
            problem, demo, key_draws, z_start, rates, rounds, approximation.num_draws
        )
        rewards = jax.vmap(problem.reward)(theta)
        q_values = jax.vmap(lambda t: problem.solve(t).q_values)(theta)
        key_score, key_choose, key_answer = jax.random.split(key_ask, 3)
        policy = learned_policy(q_values)
        scores = score_states(criterion, key_score, mdp, q_values, rewards, policy, eta, alpha)
        state = choose_state(key_choose, scores, mask)
        action = demonstrator_answer(key_answer, true_q, eta, state)
        return mode, (jnp.where(mask, scores, -jnp.inf), state, action, policy)

    def step(carry, k):
        z, demo = carry
        z, (scores, state, action, policy) = fit_and_ask(z, demo, jax.random.fold_in(key, k), k)
        # the last fit only scores the learner: its query is not asked
        demo = _append(demo, first_length + k, state, action, k < budget)
        return (z, demo), (scores, state, action, policy)

    z0 = jnp.zeros(int(np.prod(shape)), jnp.result_type(float))
    (_, demonstration), (scores, states, actions, policies) = lax.scan(
        step, (z0, demonstration), jnp.arange(budget + 1)
    )
    return states[:budget], actions[:budget], scores[:budget], policies, demonstration


@partial(jax.jit, static_argnums=0)
def _query_runs(config, criteria, problem, demonstrations, keys, mask, true_q, eta, alpha):
    run = partial(_one_run, config)
    over_runs = jax.vmap(run, in_axes=(None, None, 0, 0, None, None, None, None))
    return jax.vmap(over_runs, in_axes=(0, None, None, None, None, None, None, None))(
        criteria, problem, demonstrations, keys, mask, true_q, eta, alpha
    )


def _query_block(config, criteria, problem, mask, true_q, eta, alpha, demonstrations, keys):
    """:func:`_query_runs` with the runs' axis first, one device's block (``run_batched``)."""
    outputs = _query_runs.__wrapped__(
        config, criteria, problem, demonstrations, keys, mask, true_q, eta, alpha
    )
    return jax.tree.map(lambda x: jnp.moveaxis(x, 1, 0), outputs)


def query_runs(
    problem: BIRLProblem,
    demonstrations,
    demonstrator_q,
    *,
    criteria: Sequence[str] = CRITERIA,
    budget: int,
    demonstrator_eta: float | None = None,
    candidates: Sequence | None = None,
    approximation: LaplaceDraws | None = None,
    alpha: float = VAR_LEVEL,
    seed: int = 0,
    shard: bool = True,
) -> QueryRuns:
    """``R`` independent runs of ``budget`` queries for each criterion, as one program.

    The runs are *paired*: run ``r`` starts from the same demonstration and uses the
    same PRNG key under every criterion (the same Laplace noise at each fit, the
    same random tie-breaks and answer draws at each query), so differences between
    criteria are not differences of luck.

    Args:
        problem: the learner's posterior (fixed ``eta``; the prior's support must have a
            bijection from the reals, as NumPyro's ``biject_to``).
        demonstrations: ``R`` first demonstrations of one length ``n`` (a list, or one
            stacked ``[R, n]`` batch).
        demonstrator_q: ``[S, A]`` the demonstrator's action values.
        criteria: names from :data:`~inference.workflows.query_criteria.CRITERIA`.
        budget: queries per run, at least 1.
        demonstrator_eta: the demonstrator's confidence (default: the problem's ``eta``).
        candidates: states that may be asked (default: every non-absorbing state).
        approximation: the :class:`LaplaceDraws` settings.
        alpha: the value at risk's level.
        seed: the runs' keys derive from it.
        shard: split the runs over the local devices (e.g. the CPU cores of
            :func:`inference.use_cpu_cores`). The results agree in distribution, not
            bit for bit, with an unsplit run: rounding differs, and in states where the
            posterior barely separates two actions a draw's greedy action can flip.
    """
    indices = [criterion_index(c) for c in criteria]
    if not indices:
        raise ValueError("criteria is empty: give at least one of " + ", ".join(CRITERIA))
    budget = check_count("budget", budget)
    _check_problem(problem)
    approximation = LaplaceDraws() if approximation is None else approximation
    if not isinstance(approximation, LaplaceDraws):
        raise ValueError(f"approximation must be LaplaceDraws(...), got {approximation!r}")
    size = int(np.prod(problem.reward_model.param_shape))
    if size > MAX_DIMENSION:
        raise ValueError(f"a Laplace approximation of {size} parameters is too large")
    if isinstance(demonstrations, Demonstration) and len(demonstrations.batch_shape) == 1:
        stacked = problem.check_demonstration(demonstrations)
    else:
        demonstrations = list(demonstrations)
        if not demonstrations:
            raise ValueError("query_runs needs at least one demonstration")
        for demo in demonstrations:
            problem.check_demonstration(demo)
        stacked = Demonstration.stack(demonstrations)
    true_q, eta = _check_demonstrator(problem, demonstrator_q, demonstrator_eta)
    mask = jnp.asarray(queryable_states(problem.mdp, candidates))
    alpha = _check_alpha(alpha)
    num_runs, length = stacked.batch_shape[0], len(stacked)
    # room for the answers: pairs of weight zero until they are asked
    stacked = stacked.padded(length + budget)
    keys = jax.random.split(jax.random.key(check_seed(seed)), num_runs)
    config = (approximation, length, budget)
    eta = jnp.asarray(eta, jnp.result_type(float))
    alpha = jnp.asarray(alpha, jnp.result_type(float))
    indices = jnp.asarray(indices)
    if shard:
        # the runs are independent: each device (of every process joined by
        # inference.runtime.distributed.initialize) takes its share, padded with copies of the
        # last run whose results are dropped
        shared = (indices, problem, mask, true_q, eta, alpha)
        outputs = run_batched(_query_block, (stacked, keys), shared, (config,))
        outputs = jax.tree.map(lambda x: np.moveaxis(x, 0, 1), outputs)
    else:
        outputs = _query_runs(config, indices, problem, stacked, keys, mask, true_q, eta, alpha)
        outputs = jax.tree.map(np.asarray, outputs)
    states, actions, scores, policies, demos = outputs
    return QueryRuns(tuple(criteria), states, actions, scores, policies, demos)
