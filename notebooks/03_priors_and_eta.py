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
# * the **prior** `p(r)`: the paper's uniform box, a sparse Laplace, or a prior on
#   the simplex (non-negative rewards summing to 1, a Dirichlet);
# * the **confidence η** of the Boltzmann likelihood: how close to optimal the learner
#   believes the demonstrator is — fixed, or latent with a hyperprior.
#
# We fit each, compare them by PSIS-LOO (the expected log predictive density of a
# held-out demonstrated pair, `arviz.compare`) and look at their posterior predictive
# policies.

# %%
import os
import warnings

from inference import use_cpu_cores

use_cpu_cores(2)

import arviz as az
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import numpyro.distributions as dist
import pandas as pd

from experiments import plots
from inference import fit
from models.likelihood import boltzmann_log_policy
from models.planning import value_iteration
from models.priors import goal_prior, laplace, uniform_box
from models.worlds.gridworld import goal_reward, gridworld, sample_demonstration

QUICK = os.environ.get("SOCIALLEARNING_QUICK") == "1"
NUM_WARMUP, NUM_SAMPLES = (150, 250) if QUICK else (500, 1000)

# %% [markdown]
# ## The demonstration
#
# A 4 × 4 gridworld, the goal in the top-right cell, 40 pairs from a demonstrator with
# η = 5 starting in the bottom-left cell.

# %%
N, TRUE_ETA = 4, 5.0
mdp = gridworld(N, discount=0.9, sparse=True)
S = N * N
true_reward = goal_reward(S, N - 1)
true_q = np.asarray(value_iteration(mdp, true_reward).q_values)
demo = sample_demonstration(
    jax.random.key(3), mdp, true_q, TRUE_ETA, start=(N - 1) * N, num_pairs=40, episode_length=2 * N
)
optimal = true_q >= true_q.max(axis=1, keepdims=True) - 1e-9  # [S, A]

# %% [markdown]
# ## The models
#
# Three priors at the true η = 5 (`models.priors.normal` is another option); the
# uniform prior with η = 1 (a sloppy demonstrator) and η = 20 (a near-perfect one);
# and η latent with a `Gamma(2, 0.4)` hyperprior (mean 5, sd 3.5).
#
# The simplex prior is `goal_prior(S, concentration=1)`, a flat Dirichlet. With a
# concentration well below 1 it becomes a "one goal somewhere" prior, but then the
# posterior has one sharp mode per candidate goal cell and NUTS stays in the mode it
# starts near (MH with long chains fares better); a flat Dirichlet keeps this notebook
# honest.

# %%
models = {
    "uniform, η=5": {"prior": uniform_box(-1.0, 1.0), "eta": 5.0},
    "laplace(0, 0.5), η=5": {"prior": laplace(0.0, 0.5), "eta": 5.0},
    "simplex, η=5": {"prior": goal_prior(S, scale=1.0, concentration=1.0), "eta": 5.0},
    "uniform, η=1": {"prior": uniform_box(-1.0, 1.0), "eta": 1.0},
    "uniform, η=20": {"prior": uniform_box(-1.0, 1.0), "eta": 20.0},
    "uniform, η latent": {"prior": uniform_box(-1.0, 1.0), "eta_prior": dist.Gamma(2.0, 0.4)},
}
posteriors = {
    name: fit(
        mdp,
        demo,
        options["prior"],
        eta=options.get("eta"),
        eta_prior=options.get("eta_prior"),
            num_warmup=NUM_WARMUP,
        num_samples=NUM_SAMPLES,
        num_chains=2,
        seed=0,
    )
    for name, options in models.items()
}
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
# unconstrained cells over [−1, 1]; the Laplace prior shrinks them towards 0; the
# simplex prior has one unit of reward to share out, and gives most of it to the goal.

# %%
shown = ["uniform, η=5", "laplace(0, 0.5), η=5", "simplex, η=5"]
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
eta_draws = posteriors["uniform, η latent"].param_samples()["eta"]
fig, ax = plt.subplots(figsize=(5.5, 3.4))
ax.hist(eta_draws, bins=40, density=True, color="#9ecae1", edgecolor="#08519c", label="posterior")
grid = np.linspace(0.01, max(25.0, eta_draws.max()), 300)
ax.plot(
    grid, np.exp(dist.Gamma(2.0, 0.4).log_prob(grid)), color="black", label="Gamma(2, 0.4) prior"
)
ax.axvline(TRUE_ETA, color="tab:red", ls="--", label="demonstrator's η")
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
# `post.idata` holds the pointwise log likelihood of every demonstrated pair, so ArviZ
# can estimate each model's expected log predictive density (elpd) by Pareto-smoothed
# importance-sampling leave-one-out. Higher is better; `elpd_diff` and `dse` are the
# difference from the best and its standard error.

# %%
with warnings.catch_warnings():
    # ArviZ warns about every model with a high Pareto k; we tabulate k below instead
    warnings.filterwarnings("ignore", message="Estimated shape parameter of Pareto")
    comparison = az.compare(
        {name: post.idata for name, post in posteriors.items()}, round_to="none"
    )
comparison[["rank", "elpd", "se", "elpd_diff", "dse", "p", "weight"]].astype(float).round(2)

# %%
order = comparison.sort_values("elpd")
fig, ax = plt.subplots(figsize=(6.5, 3.6))
ax.errorbar(order["elpd"], np.arange(len(order)), xerr=order["se"], fmt="o", capsize=3)
ax.set_yticks(np.arange(len(order)), order.index)
ax.set_xlabel("elpd (PSIS-LOO), ± one standard error")
ax.set_title("Which model predicts a held-out pair best?")
ax.grid(axis="x", alpha=0.3)
fig.tight_layout()

# %% [markdown]
# η matters more than the prior: η = 1 predicts the demonstrator's choices as nearly
# random and loses clearly, and η = 20 is overconfident; latent η lands close to the
# best fixed value. The priors differ mainly in cells the demonstration never visits,
# which a held-out pair says little about, so their differences are within a standard
# error or two. PSIS also reports its own reliability — the Pareto k of each pair
# (k > 0.7: the estimate for that pair is unreliable, and the model's elpd with it;
# longer chains, i.e. without `SOCIALLEARNING_QUICK`, help):

# %%
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message="Estimated shape parameter of Pareto")
    pareto_k = {
        name: np.asarray(az.loo(post.idata, pointwise=True).pareto_k)
        for name, post in posteriors.items()
    }
pd.DataFrame(
    {
        name: {"max Pareto k": k.max(), "pairs with k > 0.7": int((k > 0.7).sum())}
        for name, k in pareto_k.items()
    }
).T.round(2)

# %% [markdown]
# ## Posterior predictive policies
#
# What would each model predict the demonstrator does in every cell? Average the
# Boltzmann policy `softmax(η Q_r)` over posterior draws of `r` (and of η, if latent):
# arrows show the most probable action, their length and the colour its probability.


# %%
def predictive_policy(post, max_draws: int = 200) -> np.ndarray:
    """``[S, A]`` posterior predictive policy: the Boltzmann policy averaged over draws."""
    params = post.param_samples()
    step = max(1, len(post.reward_samples()) // max_draws)
    rewards = jnp.asarray(post.reward_samples()[::step])
    etas = jnp.asarray(
        params["eta"][::step] if "eta" in params else np.full(len(rewards), post.problem.eta)
    )

    def one(reward, eta):
        return jnp.exp(boltzmann_log_policy(value_iteration(mdp, reward).q_values, eta))

    return np.asarray(jax.vmap(one)(rewards, etas).mean(axis=0))


shown = ["uniform, η=5", "laplace(0, 0.5), η=5", "uniform, η=1", "uniform, η latent"]
fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.8))
summary = {}
for ax, name in zip(axes, shown):
    policy = predictive_policy(posteriors[name])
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
