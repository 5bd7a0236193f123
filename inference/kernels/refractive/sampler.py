"""NUTS in value space with refraction: the stated posterior, exactly, at value-space speed.

:class:`RefractiveNUTSKernel` is multinomial NUTS (the trajectory of
:func:`inference.kernels.refractive.tree.build_trajectory`, NumPyro's dual-averaging step size and
windowed mass-matrix adaptation) with the leapfrog step replaced by
:func:`inference.kernels.refractive.refraction.refractive_leapfrog`:
the potential includes ``-log det(I - gamma P_pi)``, which jumps at the greedy-policy
boundaries, and a box prior's walls, both met exactly along each drift. The tree
builder needs only a reversible, volume-preserving integrator and the energy at each
leaf, which refraction conserves.

The particle (values, region, ``A^-1``, ``log det``) is the trajectory's position; the
momentum is over the free values. Only the trajectory's two ends hold a whole
particle (the proposal keeps its values and region), so the ``[F, F]`` inverse is not
copied at every leaf. Its inverse and determinant are computed afresh at the start
of every transition, so rounding in the rank-one updates does not accumulate.

With ``shrinkage_adaptation`` the dense metric given (the Laplace one) is replaced,
once, by the covariance of the warm-up's middle draws shrunk toward it
(:mod:`inference.tuning.shrinkage`): the Laplace metric describes the smooth part of the
posterior only, and the determinant's jumps reshape it. With ``diagonal_shrinkage``
the metric starts at the identity and, at the end of each of NumPyro's slow warm-up
windows, becomes the covariance of that window's draws shrunk toward its diagonal
(``Dense(shrinkage=True)``): for a box prior, whose walls the Laplace Gaussian does
not see.
"""

from __future__ import annotations

from collections import namedtuple

import jax
import jax.numpy as jnp
from jax import random
from numpyro.distributions import constraints
from numpyro.infer import init_to_uniform
from numpyro.infer.hmc import momentum_generator
from numpyro.infer.hmc_util import IntegratorState, dual_averaging, warmup_adapter
from numpyro.infer.mcmc import MCMCKernel
from numpyro.infer.util import initialize_model

from inference.kernels.metropolis import running_mean
from inference.kernels.refractive.refraction import PiecewiseTarget, refractive_leapfrog
from inference.kernels.refractive.tree import build_trajectory
from inference.parameterisation import Values
from inference.runtime.sampling import Draws, map_chains, run_chain, scored
from inference.tuning.metric import zeros_like_sites
from inference.tuning.shrinkage import (
    adaptation_windows,
    dense_factors,
    shrinkage_window,
    shrunk_covariance,
    shrunk_to_diagonal,
)
from models.planning import value_iteration
from models.priors import box_bounds
from models.value_space import check_state_reward

__all__ = [
    "RefractiveNUTSKernel",
    "RefractiveState",
    "check_refractive",
    "refractive_chains",
    "refractive_starts",
]


def check_refractive(problem) -> None:
    """Raise ``ValueError`` unless refraction in value space samples ``problem`` exactly.

    It needs ``V -> r`` to be a bijection (a state reward; fixed rewards on absorbing
    states), the hard backup (the regions are those of a greedy policy), no policy
    boundary shared by more than two states (two are met as one), and a prior whose
    support is the real line or a box (its walls are planes in a region).
    """
    check_state_reward(problem)
    kind, _ = problem.backup
    if kind != "hard":
        raise ValueError(
            f"RefractiveNUTS needs the hard (max) Bellman backup, got backup_kind={kind!r}; "
            "with the soft backup the Jacobian is smooth: use NUTS with Values()"
        )
    sharing = int(problem.mdp.plane_sharing)
    if sharing > 2:
        raise ValueError(
            f"RefractiveNUTS meets a policy boundary shared by at most 2 states as one; in "
            f"this MDP {sharing} states share one (MDP.plane_partners), where the drift "
            "would not be reversible: use NUTS with Rewards()"
        )
    support = problem.prior.support
    unbounded = support is constraints.real_vector or (
        getattr(support, "base_constraint", None) is constraints.real
    )
    if not unbounded and box_bounds(support) is None:
        raise ValueError(
            "RefractiveNUTS needs a prior with unbounded support (Normal, Laplace...) or a "
            f"box (uniform_box); got support {support}"
        )


def refractive_starts(problem, target: PiecewiseTarget, keys):
    """``[chains, F]`` starting values, one per key, inside the prior's support.

    Unbounded prior: ``V`` uniform on ``(-2, 2)``, as NumPyro's ``init_to_uniform``
    starts value-space NUTS. Box prior: the optimal values of a reward drawn
    uniformly from the box's middle half (a point of the box in value space).
    """
    size = len(target.free)
    if target.box is None:
        return jax.vmap(lambda k: random.uniform(k, (size,), minval=-2.0, maxval=2.0))(keys)
    low, high = target.box

    def one(key):
        middle = (0.75 * low + 0.25 * high, 0.25 * low + 0.75 * high)
        theta = random.uniform(key, (size,), minval=middle[0], maxval=middle[1])
        return box_start(problem, target, theta)

    return jax.vmap(one)(keys)


def box_start(problem, target: PiecewiseTarget, theta):
    """``[F]`` the free optimal values of reward parameters ``theta`` moved inside the box."""
    if target.box is not None:
        low, high = target.box
        margin = 1e-3 * (high - low)
        theta = jnp.clip(theta, low + margin, high - margin)
    values = value_iteration(problem.mdp, problem.reward(theta), **problem.planning).values
    return values[jnp.asarray(target.free)]


def refractive_chains(plan, args, key, keys, init_theta) -> Draws:
    """The :class:`~inference.runtime.sampling.Draws` of :class:`RefractiveNUTSKernel` chains.

    The kernel samples the free values of a
    :class:`~inference.kernels.refractive.refraction.PiecewiseTarget`;
    NumPyro's model adds the deterministic sites, and the no-Jacobian model (the same
    model for ValueWalk's posterior) gives the Laplace metric's potential.

    Args:
        plan: the run's static part (:class:`~inference.runtime.sampling.Plan`).
        args: ``(problem, demonstration)``.
        key: PRNG key of the initialisation and the metric.
        keys: ``[chains]`` PRNG keys of the chains.
        init_theta: the reward parameters every chain starts at (with ``plan.start``).
    """
    problem = args[0]
    model = plan.parameterisation.model()
    target = PiecewiseTarget(*args, jacobian=plan.parameterisation.posterior == "stated")
    info, potential_fn, postprocess, _ = initialize_model(
        key, model, model_args=args, init_strategy=init_to_uniform
    )
    if plan.start:
        start = box_start(problem, target, init_theta)
        starts = jnp.broadcast_to(start, (plan.num_chains,) + start.shape)
    else:
        starts = refractive_starts(problem, target, keys)
    options, laplace = {}, None
    if plan.metric.sets_starts:
        # The Laplace metric of the posterior without the determinant. Its Hessian is the
        # same (the determinant is piecewise constant), but searched with the jumps, BFGS
        # stops where they wall it in: at 145 states of ValueWalk's task the stated
        # posterior, whitened by that metric, has a condition number (of the square
        # root) of 37.5, against 11.9 for the metric found without them.
        smooth = potential_fn
        if plan.parameterisation.posterior == "stated":
            smooth = initialize_model(
                key,
                Values(posterior="valuewalk").model(),
                model_args=args,
                init_strategy=init_to_uniform,
            )[1]
        options, laplace_starts, laplace = plan.metric.prepare(
            smooth, zeros_like_sites(info.z), key, plan.num_chains
        )
        if target.box is None:  # a box's Laplace draws may fall outside it
            starts = laplace_starts["values"]
    kernel = plan.kernel.mcmc_kernel(target=target, metric=plan.metric, **options)

    def chain(key, start):
        return run_chain(
            kernel, plan, key, start, (), lambda values: postprocess({"values": values})
        )

    samples, stats, pointwise = map_chains(scored(chain, model, args), plan, keys, starts)
    return Draws(samples, stats, pointwise, laplace)


RefractiveState = namedtuple(
    "RefractiveState",
    [
        "i",
        "values",
        "policy",
        "potential_energy",
        "grad",
        "accept_prob",
        "mean_accept_prob",
        "diverging",
        "num_steps",
        "refractions",
        "reflections",
        "wall_reflections",
        "capped_drifts",
        "step_size",
        "adapt_state",
        "window_draws",
        "rng_key",
    ],
)
RefractiveState.__doc__ = """State of :class:`RefractiveNUTSKernel`.

 - **i** - iteration, warm-up included.
 - **values** - ``[F]`` the free states' values (the draw).
 - **policy** - ``[S]`` the region of ``values`` (its greedy policy, as the
   trajectory carried it: at a boundary ``argmax`` could pick either side).
 - **potential_energy** - ``-log p(V | H)``, the determinant included.
 - **grad** - ``[F]`` its gradient inside the particle's region.
 - **accept_prob**, **mean_accept_prob**, **diverging**, **num_steps** - as NumPyro's NUTS.
 - **refractions**, **reflections** - policy boundaries crossed / reflected from over
   the whole trajectory (both ends of the tree).
 - **wall_reflections** - reflections at the box prior's walls over the trajectory.
 - **capped_drifts** - drifts cut short by ``max_events`` (each a divergence: its leaf
   has no weight and the trajectory ends there).
 - **step_size** - the step size of this transition.
 - **adapt_state** - NumPyro ``HMCAdaptState``.
 - **window_draws** - ``[K, F]`` the current shrinkage window's draws (``K`` its
   longest window; 0 without ``shrinkage_adaptation`` or ``diagonal_shrinkage``).
 - **rng_key** - PRNG key.
"""


class RefractiveNUTSKernel(MCMCKernel):
    """NUTS with a refractive leapfrog step on a
    :class:`~inference.kernels.refractive.refraction.PiecewiseTarget`.

    Args:
        target: the problem's piecewise value-space posterior.
        step_size: initial step size (adapted during warm-up).
        target_accept_prob: step-size adaptation target.
        max_tree_depth: the largest tree is ``2**max_tree_depth`` leapfrog steps.
        max_events: plane events allowed in one drift.
        dense_mass: adapt a dense instead of a diagonal mass matrix.
        inverse_mass_matrix: a fixed initial inverse mass matrix (``[F]`` or ``[F, F]``).
        adapt_mass_matrix: adapt the mass matrix over the warm-up (NumPyro's windows).
        shrinkage_adaptation: replace the given dense ``inverse_mass_matrix`` by the
            covariance of the draws of the warm-up's
            :func:`~inference.tuning.shrinkage.shrinkage_window`, shrunk toward it; the
            step size is adapted afresh afterwards.
        diagonal_shrinkage: a dense metric from the identity (or the dense
            ``inverse_mass_matrix`` given), replaced at the end of each of NumPyro's
            slow warm-up windows (:func:`~inference.tuning.shrinkage.adaptation_windows`) by
            the covariance of the window's draws shrunk toward its diagonal
            (:func:`~inference.tuning.shrinkage.shrunk_to_diagonal`), the step size then
            adapted afresh; a window in which a value never moved leaves the metric.
    """

    sample_field = "values"

    def __init__(
        self,
        target: PiecewiseTarget,
        step_size: float = 1.0,
        target_accept_prob: float = 0.8,
        max_tree_depth: int = 10,
        max_events: int = 1000,
        dense_mass: bool = False,
        inverse_mass_matrix=None,
        adapt_mass_matrix: bool = True,
        shrinkage_adaptation: bool = False,
        diagonal_shrinkage: bool = False,
    ):
        given_dense = dense_mass and inverse_mass_matrix is not None
        if shrinkage_adaptation and (adapt_mass_matrix or not given_dense):
            raise ValueError(
                "shrinkage_adaptation shrinks toward a given dense inverse_mass_matrix, "
                "with adapt_mass_matrix=False"
            )
        if diagonal_shrinkage and (shrinkage_adaptation or not dense_mass):
            raise ValueError(
                "diagonal_shrinkage adapts a dense metric (dense_mass=True) of its own, "
                "without shrinkage_adaptation"
            )
        self.target = target
        self._step_size = step_size
        self._target_accept_prob = target_accept_prob
        self._max_tree_depth = max_tree_depth
        self._dense_mass = dense_mass
        self._inverse_mass_matrix = inverse_mass_matrix
        self._adapt_mass_matrix = adapt_mass_matrix
        self._shrinkage_adaptation = shrinkage_adaptation
        self._diagonal_shrinkage = diagonal_shrinkage
        self._windows = ()
        self._update = refractive_leapfrog(target, max_events)
        self._num_warmup = 0
        self._wa_update = None

    @property
    def model(self):
        return None

    @property
    def default_fields(self):
        return ("values",)

    def init(self, rng_key, num_warmup, init_params, model_args, model_kwargs):
        self._num_warmup = num_warmup
        values = init_params["values"] if isinstance(init_params, dict) else init_params
        inverse_mass = self._inverse_mass_matrix
        adapt_mass = self._adapt_mass_matrix
        if self._shrinkage_adaptation:
            window = shrinkage_window(num_warmup)
            self._windows = (window,) if window[1] > window[0] else ()
        if self._diagonal_shrinkage:
            # NumPyro's windows, its estimate replaced: the mass matrix is ours
            self._windows = adaptation_windows(num_warmup)
            adapt_mass = False
            if inverse_mass is None:
                inverse_mass = jnp.eye(values.shape[0], dtype=values.dtype)
        rng_key, key_wa = random.split(rng_key)
        wa_init, self._wa_update = warmup_adapter(
            num_warmup,
            adapt_step_size=True,
            adapt_mass_matrix=adapt_mass,
            dense_mass=self._dense_mass,
            target_accept_prob=self._target_accept_prob,
        )
        particle = self.target.particle(values)
        potential, grad = self.target.potential_and_grad(particle)
        wa_state = wa_init(
            IntegratorState(values, None, potential, grad),
            key_wa,
            self._step_size,
            inverse_mass_matrix=inverse_mass,
            mass_matrix_size=values.shape[0],
        )
        zero = jnp.zeros((), values.dtype)
        zero_int = jnp.array(0, jnp.result_type(int))
        return RefractiveState(
            zero_int,
            values,
            particle.policy,
            potential,
            grad,
            zero,
            zero,
            jnp.array(False),
            zero_int,
            zero,
            zero,
            zero,
            zero,
            jnp.asarray(self._step_size, values.dtype),
            wa_state,
            jnp.zeros((self._longest_window(),) + values.shape, values.dtype),
            rng_key,
        )

    def sample(self, state, model_args, model_kwargs):
        rng_key, key_momentum, key_tree = random.split(state.rng_key, 3)
        adapt = state.adapt_state
        # a fresh factorisation of the region's Jacobian at every transition
        particle = self.target.particle(state.values, state.policy)
        potential, grad = self.target.potential_and_grad(particle)
        momentum = momentum_generator(state.values, adapt.mass_matrix_sqrt, key_momentum)
        tree = build_trajectory(
            self._update,
            lambda particle: (particle.values, particle.policy),
            particle,
            momentum,
            potential,
            grad,
            adapt.inverse_mass_matrix,
            adapt.step_size,
            key_tree,
            max_tree_depth=self._max_tree_depth,
        )
        accept_prob = tree.sum_accept_probs / tree.num_proposals
        values, policy = tree.proposal
        counts = tree.z_left.counts + tree.z_right.counts
        new = IntegratorState(values, None, tree.proposal_pe, tree.proposal_grad)
        adapt = jax.lax.cond(
            state.i < self._num_warmup,
            lambda s: self._wa_update(state.i, accept_prob, new, s),
            lambda s: s,
            adapt,
        )
        window_draws = state.window_draws
        if window_draws.shape[0]:
            window_draws, adapt = self._shrink(state.i, values, window_draws, adapt)
        mean_accept_prob = running_mean(
            state.mean_accept_prob, accept_prob, state.i, self._num_warmup
        )
        return RefractiveState(
            state.i + 1,
            values,
            policy,
            tree.proposal_pe,
            tree.proposal_grad,
            accept_prob,
            mean_accept_prob,
            tree.diverging,
            tree.num_proposals.astype(state.num_steps.dtype),
            counts[0],
            counts[1],
            counts[2],
            counts[3],
            state.adapt_state.step_size,
            adapt,
            window_draws,
            rng_key,
        )

    def _longest_window(self) -> int:
        return max((end - start for start, end in self._windows), default=0)

    def _shrink(self, i, values, window_draws, adapt):
        """Keep draw ``i`` if in a window; at a window's last, the new metric and step size."""
        starts = jnp.array([start for start, _ in self._windows])
        ends = jnp.array([end for _, end in self._windows])
        inside = (i >= starts) & (i < ends)
        start, end = starts[jnp.argmax(inside)], ends[jnp.argmax(inside)]
        kept = window_draws.at[jnp.clip(i - start, 0, window_draws.shape[0] - 1)].set(values)
        window_draws = jnp.where(jnp.any(inside), kept, window_draws)

        def replace(adapt):
            if self._diagonal_shrinkage:
                estimate = shrunk_to_diagonal(window_draws, (end - start).astype(values.dtype))
            else:
                estimate = shrunk_covariance(window_draws, adapt.inverse_mass_matrix)
            sqrt, sqrt_inv = dense_factors(estimate)
            # a window in which a value never moved (a stuck chain) keeps the metric
            usable = jnp.all(jnp.isfinite(sqrt)) & jnp.all(jnp.isfinite(sqrt_inv))
            inverse_mass = jnp.where(usable, estimate, adapt.inverse_mass_matrix)
            sqrt = jnp.where(usable, sqrt, adapt.mass_matrix_sqrt)
            sqrt_inv = jnp.where(usable, sqrt_inv, adapt.mass_matrix_sqrt_inv)
            # NumPyro's window end: dual averaging restarted at 10x the step size
            ss_state = dual_averaging()[0](jnp.log(10.0) + jnp.log(adapt.step_size))
            return adapt._replace(
                inverse_mass_matrix=inverse_mass,
                mass_matrix_sqrt=sqrt,
                mass_matrix_sqrt_inv=sqrt_inv,
                ss_state=ss_state,
            )

        last = jnp.any(inside) & (i == end - 1)
        return window_draws, jax.lax.cond(last, replace, lambda a: a, adapt)

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_wa_update"] = None
        return state
