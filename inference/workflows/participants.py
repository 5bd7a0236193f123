"""Fitting the hierarchical trial-by-trial model of many participants.

:func:`fit_participants` samples :func:`models.participants.participants_model` by
NUTS (:class:`inference.kernels.NUTS`'s NumPyro kernel, through the same chain runtime
as :func:`inference.fit`: :func:`inference.runtime.sampling.run_chain` and
:func:`~inference.runtime.sampling.map_chains`) and returns an ArviZ ``DataTree`` with
the posterior, the sampler's statistics and the per-block log-likelihood (group
``log_likelihood``, variable ``block``, dims ``participant`` and ``block``): the unit
PSIS-LOO leaves out is one participant's block.

The whole run (initialisation, warm-up, draws, every chain) is one program of
:func:`inference.runtime.models.sample_model` whose static argument is the model's
structure (learner, sizes, conditions, run lengths) and whose data are arguments: a
second fit of the same structure -- another dataset of the same shape, a simulated one
in a recovery study -- runs the compiled program again instead of compiling it.
"""

import arviz as az
import numpy as np

from inference.kernels import NUTS
from inference.runtime.models import nuts_plan, sample_model
from models.checks import check_count, check_seed, prng_key
from models.participants import (
    GIVEN_UTILITIES,
    MODELS,
    given_utilities_inputs,
    model_inputs,
    participants_model,
    population_sites,
    resolve_centred,
)
from models.trials import Trials

__all__ = ["fit_participants", "ParticipantsFit"]


class ParticipantsFit:
    """A fitted hierarchical model.

    Attributes:
        idata: the ArviZ ``DataTree`` (``posterior``, ``sample_stats``,
            ``log_likelihood``).
        learner: the learner fitted.
        trials: the :class:`~models.trials.Trials` it was fitted to.
        population: the population-level site names (what convergence is judged on).
        centred: the participant-level parameters that were drawn centred.
    """

    def __init__(
        self,
        idata,
        learner: str,
        trials: Trials,
        population: tuple[str, ...],
        centred: tuple[str, ...] = (),
    ):
        self.idata, self.learner, self.trials, self.population = idata, learner, trials, population
        self.centred = centred

    def summary(self):
        """ArviZ's summary of the population-level sites."""
        return az.summary(self.idata, var_names=list(self.population))


def fit_participants(
    trials: Trials,
    learner: str,
    *,
    eta: float | None = 1.0,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 2,
    seed: int = 0,
    centred: str | tuple[str, ...] = "auto",
    max_tree_depth: int = 10,
    target_accept_prob: float = 0.8,
    utilities=None,
    choice_options: dict | None = None,
) -> ParticipantsFit:
    """Sample the hierarchical model of ``learner`` given every participant's trials.

    Args:
        trials: :func:`models.trials.trials_from_table` of the experiment.
        learner: one of :data:`models.participants.MODELS`: a learner of
            :data:`models.learners.LEARNERS`, or ``"given_utilities"``
            (:func:`models.participants.given_utilities_model`: own choices from
            utilities given as data, population-level ``lambda`` on the 3-simplex; the
            infants' count model, :func:`inference.workflows.weights.fit_weight_model`).
        eta: the demonstrator's rationality assumed by ``goal_inference`` (fixed), or
            ``None`` to infer it per participant; must be left at its default for
            the other learners, which do not use it.
        num_warmup, num_samples: per chain.
        num_chains: chains, in parallel where there are as many devices
            (:func:`inference.use_cpu_cores`), else one after the other.
        seed: the PRNG seed.
        centred: the participant-level parameters drawn centred: ``()`` (none: robust
            where each participant's data say little),
            :data:`models.participants.CENTRED` (the learning rate and the choice
            sensitivity: half the leapfrog steps where every participant makes many own
            choices, as in Najar et al. 2020), or ``"auto"`` (the default): ``CENTRED``
            when every participant makes at least
            :data:`models.participants.AUTO_CENTRED_MIN_OWN_CHOICES` own choices, else
            none. The fit's ``centred`` attribute says which was used.
        max_tree_depth: NUTS's largest tree, ``2**max_tree_depth`` leapfrog steps (a
            bound on a draw's time where a simulated data set's posterior is awkward,
            as in a recovery study; the default is NumPyro's).
        target_accept_prob: NUTS's step-size adaptation target.
        utilities: ``given_utilities`` only (and required there): ``[C, M, 3, A]``
            utilities at the choice state for ``M`` simulated learners per condition
            (:class:`models.weights.WeightData`).
        choice_options: ``given_utilities`` only: the prior's settings and a fixed
            choice temperature (:data:`models.weights.CHOICE_OPTIONS`).

    Raises:
        ValueError: an unknown learner, ``eta`` given to a learner that does not use it
            or not positive, an option of ``given_utilities`` given to another model (or
            the utilities missing for it), a bad count or seed.
        TypeError: a choice option the model does not have.
    """
    if learner not in MODELS:
        raise ValueError(f"learner must be one of {MODELS}, got {learner!r}")
    if not isinstance(trials, Trials):
        raise ValueError(f"trials must be models.trials.Trials, got {type(trials).__name__}")
    if learner != "goal_inference" and eta != 1.0:
        raise ValueError(f"eta applies to the goal_inference learner only, not {learner!r}")
    given = learner == GIVEN_UTILITIES
    if given and utilities is None:
        raise ValueError(f"{GIVEN_UTILITIES} needs utilities [C, M, 3, A]")
    if not given and (utilities is not None or choice_options is not None):
        raise ValueError(
            f"utilities and choice_options apply to {GIVEN_UTILITIES!r} only, not {learner!r}"
        )
    if given and not (centred == "auto" or centred == ()):
        raise ValueError(
            f"{GIVEN_UTILITIES} has no participant-level parameters to centre, got {centred!r}"
        )
    if eta is not None and (isinstance(eta, bool) or not float(eta) > 0):
        raise ValueError(f"eta must be a positive number or None (latent), got {eta!r}")
    num_warmup = check_count("num_warmup", num_warmup, minimum=0)
    num_samples = check_count("num_samples", num_samples)
    num_chains = check_count("num_chains", num_chains)
    seed = check_seed(seed)
    max_tree_depth = check_count("max_tree_depth", max_tree_depth)
    kernel = NUTS(target_accept_prob=target_accept_prob, max_tree_depth=max_tree_depth)

    if given:
        centred = ()
        data, options = given_utilities_inputs(trials, utilities, choice_options)
        population = population_sites(learner, fixed_temperature=options["fixed_temperature"])
    else:
        centred = resolve_centred(centred, trials)
        data, options = model_inputs(trials, learner, eta=eta, centred=centred)
        population = population_sites(learner, eta)
    plan = nuts_plan(kernel, num_warmup, num_samples, num_chains)
    samples, stats = sample_model(
        "participants",
        participants_model,
        tuple(sorted(options.items())),
        plan,
        prng_key(seed),
        (data,),
        {},
    )
    draws = {k: np.asarray(v) for k, v in samples.items()}
    block = draws.pop("block_log_lik")
    idata = az.from_dict(
        {
            "posterior": draws,
            "sample_stats": {k: np.asarray(v) for k, v in stats.items()},
            "log_likelihood": {"block": block},
        },
        dims={"block": ["participant", "block"]},
    )
    return ParticipantsFit(idata, learner, trials, population, centred)
