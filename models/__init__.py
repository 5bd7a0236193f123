"""World models, rewards, priors and the Bayesian IRL likelihood."""

from models.birl import BIRLProblem, birl_model
from models.demonstration import Demonstration
from models.mdp import MDP
from models.planning import Solution, policy_iteration, value_iteration
from models.priors import goal_prior, laplace, normal, uniform_box
from models.rewards import LinearReward, PartialStateReward, StateActionReward, StateReward

__all__ = [
    "BIRLProblem",
    "Demonstration",
    "LinearReward",
    "MDP",
    "PartialStateReward",
    "Solution",
    "StateActionReward",
    "StateReward",
    "birl_model",
    "goal_prior",
    "laplace",
    "normal",
    "policy_iteration",
    "uniform_box",
    "value_iteration",
]
