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
# # 2. MCMC diagnostics: NUTS, Metropolis–Hastings, PolicyWalk and RefractiveNUTS side by side
#
# The same posterior — the reward of a 3 × 3 gridworld after 30 demonstrated pairs —
# sampled four ways:
#
# * **NUTS**: gradient-based (the gradient of value iteration comes from the implicit
#   function theorem at the Bellman fixed point);
# * **RefractiveNUTS**: NUTS on the optimal values `V` instead of the rewards (no value
#   iteration inside the likelihood), exact: the change of variables' determinant
#   jumps where the greedy policy changes and the box prior has walls, and each
#   leapfrog drift meets these planes exactly, crossing (refraction) or bouncing
#   (reflection);
# * **MH**: adaptive random-walk Metropolis–Hastings;
# * **PolicyWalk** (Ramachandran & Amir 2007): a random walk on a lattice of rewards,
#   the sampler the paper's BIRL builds on.
#
# For each we read the convergence diagnostics that ArviZ computes — rank-normalised
# R-hat, bulk and tail effective sample size (ESS), divergences — and look at trace and
# rank plots. Rules of thumb (Vehtari et al. 2021): R-hat ≤ 1.01, ESS ≥ 100 per chain,
# no divergences.

# %%
import os
import time

from inference import use_cpu_cores

use_cpu_cores(2)

import arviz as az
import jax
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from experiments import plots
from inference import MH, NUTS, PolicyWalk, RefractiveNUTS, Rewards, Values, fit
from models.planning import value_iteration
from models.priors import uniform_box
from models.worlds.gridworld import goal_reward, gridworld, sample_demonstration

QUICK = os.environ.get("SOCIALLEARNING_QUICK") == "1"
NUM_WARMUP, NUM_SAMPLES = (200, 500) if QUICK else (1000, 2000)

# %% [markdown]
# ## The problem

# %%
N, ETA = 3, 5.0
mdp = gridworld(N, discount=0.9, sparse=True)
true_reward = goal_reward(N * N, N - 1)  # +1 in the top-right cell
true_q = value_iteration(mdp, true_reward).q_values
demo = sample_demonstration(
    jax.random.key(0), mdp, true_q, ETA, start=(N - 1) * N, num_pairs=30, episode_length=2 * N
)
labels = list(mdp.state_labels)
print(f"{len(demo)} pairs; states (row, col): {labels}")

# %% [markdown]
# ## Four samplers, one posterior
#
# Each runs two chains of the same length after the same warm-up, from the same seed.

# %%
posteriors, seconds = {}, {}
samplers = {
    "nuts": (NUTS(), Rewards()),
    "mh": (MH(), Rewards()),
    "policywalk": (PolicyWalk(), Rewards()),
    "refractive": (RefractiveNUTS(), Values()),
}
for method, (kernel, space) in samplers.items():
    start = time.perf_counter()
    posteriors[method] = fit(
        mdp,
        demo,
        uniform_box(-1.0, 1.0),
        eta=ETA,
        kernel=kernel,
        parameterisation=space,
        num_warmup=NUM_WARMUP,
        num_samples=NUM_SAMPLES,
        num_chains=2,
        seed=1,
    )
    posteriors[method].reward_samples()  # materialise before the clock stops
    seconds[method] = time.perf_counter() - start

rows = []
for method, post in posteriors.items():
    d = post.diagnostics(warn=False)
    rows.append(
        {
            "method": method,
            "seconds": round(seconds[method], 1),
            "max R-hat": round(d.max_rhat, 3),
            "min bulk ESS": round(d.min_ess_bulk),
            "min tail ESS": round(d.min_ess_tail),
            "bulk ESS / s": round(d.min_ess_bulk / seconds[method], 1),
            "divergences": d.num_divergences,
            "acceptance": round(d.accept_rate, 3),
            "problems": "; ".join(d.problems) or "none",
        }
    )
pd.DataFrame(rows).set_index("method")

# %% [markdown]
# RefractiveNUTS also counts, per trajectory, the policy boundaries it crossed and
# those it bounced off (too little momentum across the plane to pay the determinant's
# jump), the box walls it bounced off, and drifts cut short by its cap on events
# (inexact; these should be 0).

# %%
stats = posteriors["refractive"].idata["sample_stats"]
pd.Series(
    {
        name: float(np.asarray(stats[name]).mean())
        for name in ("refractions", "reflections", "wall_reflections", "capped_drifts")
    },
    name="mean per trajectory",
).round(2)

# %% [markdown]
# Seconds include compilation. With equal numbers of draws the random walks are
# cheaper per draw but their draws are strongly autocorrelated: the ESS — how many
# independent draws the chain is worth — is what to compare.
#
# ## The ArviZ summary
#
# Per reward component: mean, sd, an 89% equal-tailed interval (ArviZ's default),
# ESS, R-hat and the Monte-Carlo standard errors of the mean and sd. Here NUTS's:

# %%
az.summary(posteriors["nuts"].idata, var_names=["reward"])

# %% [markdown]
# ## ESS of every component
#
# The worst component decides how long a chain must be.

# %%
fig, ax = plt.subplots(figsize=(8, 3.4))
width = 0.2
for k, (method, post) in enumerate(posteriors.items()):
    ess = np.asarray(az.ess(post.idata["posterior"].to_dataset()["reward"], method="bulk"))
    ax.bar(np.arange(N * N) + (k - 1.5) * width, ess, width, label=method)
ax.axhline(200, color="grey", ls="--", lw=0.8, label="100 per chain")
ax.set_yscale("log")
ax.set_xticks(np.arange(N * N), labels)
ax.set_xlabel("cell (row, col)")
ax.set_ylabel("bulk ESS (2 chains)")
ax.set_title(f"Bulk ESS per reward component ({NUM_SAMPLES} draws per chain)")
ax.legend(fontsize=8)
fig.tight_layout()

# %% [markdown]
# ## Trace and rank plots
#
# Three components: the goal (0, 2), the start (2, 0) and the centre (1, 1). A trace
# should look like a "hairy caterpillar" with the chains overlapping; in a rank plot
# each chain's ranks, among all draws pooled, should be uniform (flat around the
# dashed line). A random walk's trace moves slowly and its chains' rank histograms
# disagree.

# %%
picked = [labels.index(x) for x in ("(0,2)", "(2,0)", "(1,1)")]
for method, post in posteriors.items():
    draws = post.samples["reward"][:, :, picked]  # [chains, draws, 3]
    fig = plots.trace_rank_figure(
        draws, [f"r{labels[i]}" for i in picked], title=f"{method}: trace and rank plots"
    )

# %% [markdown]
# ## Divergences
#
# NUTS flags a *divergent* transition when the numerical error of its trajectory
# explodes, typically in regions of high curvature it cannot explore. Here the hard
# max of the Bellman backup makes the log density only piecewise smooth; divergences
# (if any) sit near the kinks where two actions tie. MH and PolicyWalk have no such
# diagnostic — a reason to prefer NUTS when it works.

# %%
diverging = np.asarray(posteriors["nuts"].idata["sample_stats"]["diverging"])
print(f"NUTS divergent transitions: {int(diverging.sum())} of {diverging.size}")
if diverging.any():
    r = posteriors["nuts"].samples["reward"]
    goal, start = picked[0], picked[1]
    fig, ax = plt.subplots(figsize=(4.5, 4))
    ax.scatter(r[..., start].ravel(), r[..., goal].ravel(), s=2, alpha=0.3, label="draws")
    ax.scatter(r[..., start][diverging], r[..., goal][diverging], s=12, c="red", label="divergent")
    ax.set_xlabel(f"r{labels[start]}")
    ax.set_ylabel(f"r{labels[goal]}")
    ax.legend()

# %% [markdown]
# ## Do they agree?
#
# All four target the same posterior, so their posterior means agree up to Monte-Carlo
# error: about sd / √ESS, small for NUTS and large for a random walk whose ESS is a
# handful (run without `SOCIALLEARNING_QUICK` for longer chains).

# %%
means = pd.DataFrame(
    {method: post.mean_reward() for method, post in posteriors.items()}, index=labels
).round(2)
means["truth"] = true_reward
means
