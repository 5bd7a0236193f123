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
# # 3. Priors and the confidence η
#
# One demonstration, several models of it. BIRL's posterior
# `p(r | H) ∝ p(r) Π_i softmax(η Q_r(x_i, ·))[a_i]` has two modelling choices:
#
# * the **prior** `p(r)`: the paper's uniform box, a Normal, a sparse Laplace, or the
#   goal prior on the simplex (non-negative rewards summing to 1, a Dirichlet);
# * the **confidence η** of the Boltzmann likelihood: how close to optimal the learner
#   believes the demonstrator is — fixed, or latent with a hyperprior.
#
# We fit each, compare them by PSIS-LOO (the expected log predictive density of a
# held-out demonstrated pair), ask how much each posterior depends on its prior
# (power-scaling sensitivity), and check the model against the demonstration it was
# fitted to (replicated demonstrations, LOO-PIT). The functions are those of
# `python -m experiments sensitivity` (`experiments/sensitivity.py`).

# %%
import os

from inference import use_cpu_cores

use_cpu_cores(2)

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from experiments import plots, sensitivity
from models.planning import value_iteration
from models.worlds.gridworld import goal_reward

QUICK = os.environ.get("SOCIALLEARNING_QUICK") == "1"
config = sensitivity.SensitivityConfig(
    worlds=("gridworld",), num_warmup=150 if QUICK else 500, num_samples=250 if QUICK else 1000
)

# %% [markdown]
# ## The demonstration
#
# A 4 × 4 gridworld, the goal in the top-right cell, 40 pairs from a demonstrator with
# η = 5 starting in the bottom-left cell.

# %%
mdp, demo, kernel = sensitivity.world_problem("gridworld", config, seed=3)
N = config.grid_size
S = N * N
true_q = np.asarray(value_iteration(mdp, goal_reward(S, N - 1)).q_values)
optimal = true_q >= true_q.max(axis=1, keepdims=True) - 1e-9  # [S, A]

# %% [markdown]
# ## The models
#
# Four priors at the true η = 5: the uniform box on [−1, 1], `Normal(0, 0.5)`,
# `Laplace(0, 0.5)` and the goal prior `goal_prior(S, concentration=0.5)`; and the
# uniform prior with η = 1 (a sloppy demonstrator), η = 20 (a near-perfect one) and η
# latent with a `Gamma(2, 0.4)` hyperprior (mean 5, sd 3.5). With a concentration well
# below 0.5 the goal prior becomes a "one goal somewhere" prior, but then the posterior
# has one sharp mode per candidate goal cell and NUTS stays in the mode it starts near:
# check R-hat below.

# %%
specs = sensitivity.model_specs(config, S)
posteriors = sensitivity.fit_models(
    mdp,
    demo,
    specs,
    kernel=kernel,
    seeds=range(len(specs)),
    num_warmup=config.num_warmup,
    num_samples=config.num_samples,
    num_chains=config.num_chains,
)
pd.DataFrame(
    {
        name: {
            "max R-hat": round(d.max_rhat, 3),
            "min bulk ESS": round(d.min_ess_bulk),
            "divergences": d.num_divergences,
        }
        for name, d in ((n, p.diagnostics(warn=False)) for n, p in posteriors.items())
    }
).T

# %% [markdown]
# ## The posterior mean reward under each prior
#
# The prior shapes what the demonstration leaves open: the uniform box spreads the
# unconstrained cells over [−1, 1]; the Normal and Laplace priors shrink them towards 0;
# the goal prior has one unit of reward to share out, and gives most of it to the goal.

# %%
shown = ["uniform", "normal", "laplace", "goal"]
fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.8))
for ax, name in zip(axes, shown):
    plots.grid_heatmap(
        ax, posteriors[name].mean_reward(), N, label="posterior mean reward", title=name
    )
fig.tight_layout()

# %% [markdown]
# ## Latent η
#
# With η latent the demonstration also informs how rational the demonstrator was.

# %%

eta_draws = posteriors["uniform eta latent"].eta_samples()
eta_prior = specs["uniform eta latent"]["eta_prior"]
fig, ax = plt.subplots(figsize=(5.5, 3.4))
ax.hist(eta_draws, bins=40, density=True, color="#9ecae1", edgecolor="#08519c", label="posterior")
grid = np.linspace(0.01, max(25.0, eta_draws.max()), 300)
ax.plot(grid, np.exp(eta_prior.log_prob(grid)), color="black", label="Gamma(2, 0.4) prior")
ax.axvline(config.demonstrator_eta, color="tab:red", ls="--", label="demonstrator's η")
ax.set_xlabel("η (confidence of the Boltzmann likelihood)")
ax.set_ylabel("density")
ax.set_title("Posterior of η")
ax.legend(fontsize=8)
low, high = np.quantile(eta_draws, [0.05, 0.95])
print(f"posterior mean η = {eta_draws.mean():.2f}, 90% interval [{low:.2f}, {high:.2f}]")

# %% [markdown]
# The reward and η are only jointly identified (scaling `r` up and η down leaves the
# likelihood nearly unchanged); the bounded prior on `r` is what pins η down here.
#
# ## Model comparison by PSIS-LOO
#
# Every model saw the same 40 pairs, so ArviZ can compare their expected log predictive
# density (elpd) by Pareto-smoothed importance-sampling leave-one-out. Higher is better;
# `elpd_diff_nats` and `dse_nats` are the difference from the best and its standard
# error. PSIS also reports its own reliability: the Pareto k of each pair (above the
# threshold the estimate for that pair is unreliable, and the model's elpd with it).

# %%
columns = ["model", "rank", "elpd_loo_nats", "se_nats", "elpd_diff_nats", "dse_nats",
           "weight_fraction", "max_pareto_k", "bad_pareto_k_fraction"]  # fmt: skip
tables = {
    comparison: pd.DataFrame(
        sensitivity.loo_rows(
            {n: p for n, p in posteriors.items() if comparison in specs[n]["comparisons"]},
            comparison,
        )
    )[columns].round(2)
    for comparison in ("prior", "eta")
}
tables["prior"]

# %%
tables["eta"]

# %%
order = pd.concat(tables.values()).drop_duplicates("model").sort_values("elpd_loo_nats")
fig, ax = plt.subplots(figsize=(6.5, 3.6))
ax.errorbar(
    order["elpd_loo_nats"], np.arange(len(order)), xerr=order["se_nats"], fmt="o", capsize=3
)
ax.set_yticks(np.arange(len(order)), order["model"])
ax.set_xlabel("elpd (PSIS-LOO, nats), ± one standard error")
ax.set_title("Which model predicts a held-out pair best?")
ax.grid(axis="x", alpha=0.3)
fig.tight_layout()

# %% [markdown]
# η = 1 predicts the demonstrator's choices as nearly random and loses clearly. Forty
# pairs cannot tell a demonstrator of η = 5 from one of η = 20, and latent η lands with
# them: their differences are within a standard error or two. The priors differ mainly
# in cells the demonstration never visits, which a held-out pair says little about; a
# prior that shrinks those cells towards 0 (Normal, Laplace) predicts a held-out pair a
# little better than the box. Where many pairs have a high Pareto k (often η = 20: a
# confident model leans on single pairs), that model's elpd is itself uncertain.
#
# ## How much does the posterior depend on the prior?
#
# Power-scaling (`arviz_stats.psense`): raise the prior (or the likelihood) to a power α
# near 1, reweight the draws by importance sampling, and measure how far each reward
# component's posterior moves (a cumulative Jensen–Shannon distance per unit log α).
# Above 0.05 with the likelihood below it: the prior decides that component. The uniform
# box is flat, so power-scaling cannot see it (its bounds are what matters).

# %%
rows = [r for n, p in posteriors.items() for r in sensitivity.sensitivity_rows(p, n)]
pd.DataFrame(sensitivity.psense_overview(rows)).drop(columns="world").round(3)

# %%
sensitivity.psense_figure(posteriors["normal"], "Normal prior: power-scaled posteriors")
# %% [markdown]
# ## Does the model reproduce its data?
#
# Replicated demonstrations at the demonstrated states, one per posterior draw
# (`posterior.with_posterior_predictive(seed)`), against the demonstration: how often each
# action is shown, and the LOO-PIT of each demonstrated action (randomised, as actions are
# discrete): inside the band, the model's leave-one-out predictions are calibrated.

# %%
checked = {
    name: posteriors[name].with_posterior_predictive(seed=0)
    for name in ("uniform", "uniform eta=1")
}
sensitivity.ppc_figure(checked["uniform"], "uniform prior, η = 5: replicated actions")
# %%
sensitivity.loo_pit_figure(checked["uniform"], "uniform prior, η = 5: LOO-PIT")
# %%
sensitivity.loo_pit_figure(checked["uniform eta=1"], "uniform prior, η = 1: LOO-PIT")
# %% [markdown]
# ## Posterior predictive policies
#
# What would each model predict the demonstrator does in every cell? The Boltzmann policy
# `softmax(η Q_r)` averaged over posterior draws of `r` (and of η, if latent),
# `posterior.boltzmann_policy_predictive()`: arrows show the most probable action, their
# length and the colour its probability.

# %%
shown = ["uniform", "laplace", "uniform eta=1", "uniform eta latent"]
fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.8))
summary = {}
for ax, name in zip(axes, shown):
    policy = posteriors[name].boltzmann_policy_predictive()
    best = policy.argmax(axis=1)
    plots.grid_heatmap(
        ax, policy.max(axis=1), N, cmap="Blues", vmin=0, vmax=1, label="P(action)", title=name
    )
    plots.policy_arrows(ax, best, N, strength=policy.max(axis=1), color="tab:orange")
    summary[name] = {
        "P(an optimal action), mean over cells": float((policy * optimal).sum(1).mean())
    }
fig.tight_layout()
pd.DataFrame(summary).T.round(3)

# %% [markdown]
# All models point the same way along the demonstrated route; they differ in how sure
# they are. A low η spreads the predicted choices almost evenly over the five actions —
# it explains the demonstration as noise.
