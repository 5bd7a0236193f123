"""Reward parameterisations: how the latent parameters become ``r``.

Each maps a parameter vector ``theta`` to a reward that :func:`value_iteration`
accepts (``[S]`` or ``[S, A]``):

* :class:`StateReward` -- ``r(x) = theta[x]``, the paper's choice;
* :class:`StateActionReward` -- ``r(x, a) = theta[x, a]``;
* :class:`PartialStateReward` -- ``r(x) = theta`` on the free states, known values
  on the others (e.g. an absorbing state whose reward is fixed at 0);
* :class:`LinearReward` -- ``r = Phi theta`` for features ``Phi`` of shape
  ``[S, F]`` (state features) or ``[S, A, F]`` (state-action features).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

__all__ = ["RewardModel", "StateReward", "StateActionReward", "LinearReward", "PartialStateReward"]


class RewardModel:
    """Interface: ``param_shape`` and ``__call__(theta) -> reward``."""

    param_shape: tuple[int, ...]
    #: whether ``theta`` is itself the reward (no deterministic site needed)
    is_identity: bool = True

    def __call__(self, theta):
        return theta


@dataclass(frozen=True)
class StateReward(RewardModel):
    """``r(x) = theta[x]``; ``theta`` has shape ``[S]``."""

    num_states: int

    @property
    def param_shape(self):
        return (self.num_states,)


@dataclass(frozen=True)
class StateActionReward(RewardModel):
    """``r(x, a) = theta[x, a]``; ``theta`` has shape ``[S, A]``."""

    num_states: int
    num_actions: int

    @property
    def param_shape(self):
        return (self.num_states, self.num_actions)


@dataclass(frozen=True, eq=False)
class LinearReward(RewardModel):
    """``r = Phi theta``.

    Args:
        features: ``[S, F]`` or ``[S, A, F]`` feature array ``Phi``.
    """

    features: np.ndarray = field(repr=False)
    is_identity = False

    def __post_init__(self):
        features = np.asarray(self.features, dtype=float)
        if features.ndim not in (2, 3):
            raise ValueError(f"features must be [S, F] or [S, A, F], got shape {features.shape}")
        if not np.all(np.isfinite(features)):
            raise ValueError("features contain NaN or infinite values")
        object.__setattr__(self, "features", features)

    @property
    def param_shape(self):
        return (self.features.shape[-1],)

    def __call__(self, theta):
        return jnp.asarray(self.features) @ theta


@dataclass(frozen=True, eq=False)
class PartialStateReward(RewardModel):
    """State reward with some states' rewards known: ``r[free] = theta``, ``r[x] = fixed[x]``.

    Args:
        num_states: ``S``.
        fixed: ``{state: reward}`` for the states that are not inferred.
    """

    num_states: int
    fixed: dict
    is_identity = False

    def __post_init__(self):
        fixed = {int(k): float(v) for k, v in dict(self.fixed).items()}
        if not fixed:
            raise ValueError("PartialStateReward needs at least one fixed state (else StateReward)")
        for state, value in fixed.items():
            if not 0 <= state < self.num_states:
                raise ValueError(f"fixed state {state} is out of range [0, {self.num_states})")
            if not np.isfinite(value):
                raise ValueError(f"fixed reward of state {state} is not finite ({value})")
        if len(fixed) == self.num_states:
            raise ValueError("every state is fixed: nothing is left to infer")
        object.__setattr__(self, "fixed", fixed)

    @property
    def fixed_states(self) -> np.ndarray:
        return np.array(sorted(self.fixed), dtype=np.int32)

    @property
    def free_states(self) -> np.ndarray:
        return np.setdiff1d(np.arange(self.num_states), self.fixed_states).astype(np.int32)

    @property
    def param_shape(self):
        return (self.num_states - len(self.fixed),)

    def __call__(self, theta):
        base = np.zeros(self.num_states)
        base[self.fixed_states] = [self.fixed[s] for s in self.fixed_states]
        return jnp.asarray(base, theta.dtype).at[self.free_states].set(theta)
