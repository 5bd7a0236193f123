# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 5. A learner that asks
#
# The paper's learner only watches. Here it may ask: after a short demonstration it
# fits the reward posterior, scores every state by how much an answer there would
# help, asks the demonstrator what to do in the best one, adds the answer to the
# demonstration and fits again (Lopes, Melo & Montesano, 2009). The demonstrator is
# simulated: it answers with its Boltzmann policy under the true reward.
#
# Criteria (`inference.workflows.query_criteria`): `random`; `active-sampling`, the entropy of
# the posterior distribution of the greedy action; `value-at-risk`, the 95% quantile
# over posterior draws of the value the learner's policy loses from the state (Brown,
# Cui & Niekum, 2018); `information-gain`, the mutual information between the reward
# and the demonstrator's answer. Set `SOCIALLEARNING_QUICK=1` for a fast, rough run.

# %%
import os

from inference import use_cpu_cores

use_cpu_cores(2)  # before JAX starts

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from experiments import plots
from inference import trace_counts
from inference.workflows.active import LaplaceDraws, query_loop, query_runs
from inference.workflows.query_criteria import CRITERIA
from models import Demonstration
from models.birl import BIRLProblem
from models.planning import value_iteration
from models.priors import uniform_box
from models.worlds.gridworld import gridworld

QUICK = os.environ.get("SOCIALLEARNING_QUICK") == "1"
BUDGET = 8 if QUICK else 15
NUM_WARMUP, REFIT_WARMUP, NUM_SAMPLES = (150, 40, 150) if QUICK else (500, 100, 500)
RUNS = 6 if QUICK else 30

# %% [markdown]
# ## The world, the demonstrator and the first demonstration
#
# A 5 × 5 gridworld: +1 at the goal (0, 4), −1 at a trap (1, 3), 0 elsewhere; moves
# succeed with probability 0.9. The demonstrator's confidence is η = 10 and the
# learner knows it. The first demonstration is three pairs near the start corner.

# %%
N = 5
mdp = gridworld(N, discount=0.9)
true_reward = np.zeros(N * N)
true_reward[N - 1], true_reward[1 * N + 3] = 1.0, -1.0
true_q = np.asarray(value_iteration(mdp, jnp.asarray(true_reward)).q_values)
true_policy = true_q.argmax(axis=1)
ETA = 10.0
problem = BIRLProblem(mdp, uniform_box(-1.0, 1.0), eta=ETA)
first = Demonstration(mdp, [20, 21, 16], ["right", "up", "up"])

# %% [markdown]
# ## One run, with NUTS
#
# `query_loop` refits the posterior with NUTS after every answer. Each refit starts
# its chain at the previous posterior's mean reward, so a short warm-up suffices, and
# `fit` pads the demonstration to a bucket length (8, 16, ...), so the growing
# demonstration compiles the sampler once per bucket.

# %%
before = trace_counts().get("sample", 0)
loop = query_loop(
    problem,
    first,
    true_q,
    criterion="active-sampling",
    budget=BUDGET,
    num_warmup=NUM_WARMUP,
    refit_warmup=REFIT_WARMUP,
    num_samples=NUM_SAMPLES,
    seed=0,
)
labels = [mdp.state_labels[s] for s in loop.states]
print("asked, in order:", ", ".join(labels))
print("answers:", ", ".join(mdp.action_labels[a] for a in loop.actions))
print(f"sampler programs compiled for {BUDGET + 1} fits: {trace_counts()['sample'] - before}")

# %% [markdown]
# Where did it ask, and what did it learn? Left: the learner's policy after the last
# answer (arrows) over the posterior probability that its action is optimal. Middle:
# the criterion's scores that chose the last query (the entropy of the greedy action,
# in nats). Right: how often each cell was asked, with the true policy.

# %%
predictive = loop.posterior.greedy_policy_predictive()
learned = predictive.argmax(axis=1)
counts = np.bincount(loop.states, minlength=N * N)
last_scores = np.where(np.isfinite(loop.scores[-1]), loop.scores[-1], np.nan)
fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
plots.grid_heatmap(
    axes[0], predictive.max(axis=1), N, cmap="Blues", vmin=0, vmax=1,
    label="P(action optimal)", title="learned policy after the last answer",
)  # fmt: skip
plots.policy_arrows(axes[0], learned, N, color="tab:orange")
plots.grid_heatmap(
    axes[1], last_scores, N, cmap="magma", label="greedy-action entropy (nats)",
    title="scores before the last query",
)  # fmt: skip
plots.grid_heatmap(
    axes[2], counts, N, cmap="Greys", label="queries", title="where the learner asked",
    fmt="{:.0f}",
)  # fmt: skip
plots.policy_arrows(axes[2], true_policy, N, color="tab:orange")
first_states = np.asarray(first.states)
axes[2].scatter(first_states % N, first_states // N + 0.3, marker="s", color="tab:green", s=30)
fig.suptitle("Active sampling on a 5 × 5 gridworld (green squares: first demonstration)")
fig.tight_layout()

optimal = true_q >= true_q.max(axis=1, keepdims=True) - 1e-6
print(
    f"policy loss before asking: {np.mean(~optimal[np.arange(N * N), loop.policies[0]]):.2f}, "
    f"after {BUDGET} answers: {np.mean(~optimal[np.arange(N * N), loop.policies[-1]]):.2f}"
)

# %% [markdown]
# ## Every criterion, many runs at once
#
# `query_runs` runs paired runs of every criterion as one compiled program (a
# Laplace approximation of the posterior, refitted from the previous mode): the
# same first demonstration and the same random numbers for every criterion. Each
# panel counts where a criterion asked, over all runs.

# %%
runs = query_runs(
    problem,
    [first] * RUNS,
    true_q,
    budget=BUDGET,
    approximation=LaplaceDraws(num_draws=32),
    seed=1,
)
fig, axes = plt.subplots(1, len(CRITERIA), figsize=(4.4 * len(CRITERIA), 4.0))
for ax, name, states in zip(axes, runs.criteria, runs.states):
    asked = np.bincount(states.ravel(), minlength=N * N)
    plots.grid_heatmap(ax, asked, N, cmap="Greys", label="queries", title=name, fmt="{:.0f}")
    plots.policy_arrows(ax, true_policy, N, color="tab:orange")
fig.suptitle(f"Where each criterion asked ({RUNS} runs of {BUDGET} queries; true policy)")
fig.tight_layout()

loss = np.mean(~optimal[np.arange(N * N), runs.policies], axis=-1)  # [C, R, B + 1]
for name, curve in zip(runs.criteria, loss.mean(axis=1)):
    print(f"{name:>17}: policy loss {curve[0]:.2f} -> {curve[-1]:.2f}")

# %% [markdown]
# Random queries spread over the grid; the uncertainty-driven criteria cluster
# where the posterior disagrees about the best action. Whether that helps the
# policy is an empirical question: `python -m experiments active-learning` measures
# it over paired runs on an 8 × 8 gridworld and the recycling game.
