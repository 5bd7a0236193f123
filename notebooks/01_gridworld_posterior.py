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
# # 1. A reward posterior on a gridworld
#
# A demonstrator walks a 5 × 5 gridworld towards a goal in the top-right corner,
# avoiding a trap. We see only its state-action pairs. Bayesian IRL turns them into a
# posterior over the reward of every cell; here we fit it with NUTS and look at
#
# * the posterior **mean** reward per cell, and the greedy policy it implies (arrows);
# * the posterior **uncertainty** (standard deviation) per cell, next to where the
#   demonstrator actually went;
# * how sure the posterior is of each cell's best action.
#
# Cells are numbered `row * N + col`, row 0 at the top; the actions are
# stay, down, right, up, left. Set `SOCIALLEARNING_QUICK=1` for a fast, rough run.

# %%
import os

from inference import use_cpu_cores

use_cpu_cores(2)  # two parallel chains; before JAX starts

import jax
import matplotlib.pyplot as plt
import numpy as np

from experiments import plots
from inference import fit
from models.planning import value_iteration
from models.priors import uniform_box
from models.worlds.gridworld import ACTIONS, gridworld, sample_demonstration

QUICK = os.environ.get("SOCIALLEARNING_QUICK") == "1"
NUM_WARMUP, NUM_SAMPLES = (200, 300) if QUICK else (500, 1000)

# %% [markdown]
# ## The world and the demonstration
#
# The true reward is +1 at the goal (0, 4), −1 at a trap (1, 3) right below it and 0
# elsewhere. A move succeeds with probability 0.9. The demonstrator is
# Boltzmann-rational, `π(a | x) ∝ exp(η Q(x, a))` with η = 5, and starts every
# episode in the bottom-left cell.

# %%
N = 5
mdp = gridworld(N, discount=0.9, sparse=True)
goal, trap, start = N - 1, 1 * N + 3, (N - 1) * N
true_reward = np.zeros(N * N)
true_reward[goal], true_reward[trap] = 1.0, -1.0
true_q = np.asarray(value_iteration(mdp, true_reward).q_values)
true_policy = true_q.argmax(axis=1)

ETA = 5.0
demo = sample_demonstration(
    jax.random.key(1), mdp, true_q, ETA, start=start, num_pairs=60, episode_length=2 * N
)
visits = np.bincount(np.asarray(demo.states), minlength=N * N)
print(f"{len(demo)} state-action pairs; cells never visited: {int(np.sum(visits == 0))} of {N * N}")

# %% [markdown]
# ## The posterior
#
# Uniform prior on [−1, 1] for each cell's reward (the paper's box), the same η as the
# demonstrator, two NUTS chains.

# %%
post = fit(
    mdp,
    demo,
    uniform_box(-1.0, 1.0),
    eta=ETA,
    num_warmup=NUM_WARMUP,
    num_samples=NUM_SAMPLES,
    num_chains=2,
    seed=0,
)
print(post.diagnostics(warn=False))

# %%
rewards = post.reward_samples()  # [draws, S]
mean, sd = rewards.mean(axis=0), rewards.std(axis=0)
mean_policy = np.asarray(value_iteration(mdp, mean).q_values).argmax(axis=1)
fig = plots.reward_policy_figure(
    N,
    mean,
    sd,
    mean_policy,
    true_reward=true_reward,
    true_policy=true_policy,
    suptitle="Posterior mean reward with its greedy policy, posterior sd, and the truth",
)

# %% [markdown]
# The goal stands out in the mean, and the trap comes out negative: the demonstrator
# steers around it. Elsewhere the reward is only identified as far as the
# demonstration constrains it: cells the demonstrator never had a reason to enter keep
# a broad posterior (the sd of Uniform(−1, 1) is 0.58). Where did the demonstrator go?

# %%
fig, ax = plt.subplots(figsize=(4.8, 4.2))
plots.grid_heatmap(
    ax,
    visits,
    N,
    cmap="Greys",
    label="demonstrated pairs",
    title="Where the demonstrator went",
    fmt="{:.0f}",
)
plots.policy_arrows(ax, true_policy, N, color="tab:orange")

# %% [markdown]
# ## How sure is the posterior of each cell's best action?
#
# Each posterior draw of the reward implies its own optimal policy. Planning a few
# hundred draws and counting, per cell, how often the most common action wins gives the
# posterior probability of that action (arrow length and colour below).

# %%
thinned = rewards[:: max(1, len(rewards) // 300)]
draw_policies = np.asarray(
    jax.vmap(lambda r: value_iteration(mdp, r).q_values.argmax(axis=1))(thinned)
)  # [draws, S]
counts = np.stack([np.bincount(p, minlength=len(ACTIONS)) for p in draw_policies.T])  # [S, A]
modal = counts.argmax(axis=1)
confidence = counts.max(axis=1) / len(thinned)

fig, ax = plt.subplots(figsize=(4.8, 4.2))
plots.grid_heatmap(
    ax,
    confidence,
    N,
    cmap="Blues",
    vmin=0,
    vmax=1,
    label="P(modal action is optimal)",
    title="Posterior policy: modal action and its probability",
)
plots.policy_arrows(ax, modal, N, strength=confidence, color="tab:orange")

agree_map = np.mean(true_q[np.arange(N * N), post.policy()] >= true_q.max(axis=1) - 1e-9)
agree_mean = np.mean(true_q[np.arange(N * N), mean_policy] >= true_q.max(axis=1) - 1e-9)
print(
    f"MAP-reward policy optimal in {agree_map:.0%} of cells, mean-reward policy in {agree_mean:.0%}"
)

# %% [markdown]
# Along the demonstrated path the posterior is certain of the action; elsewhere it
# falls back on the prior, and the arrows there say more about the prior than about
# the demonstrator.
