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
# # 6. Participants: a hierarchical fit of a human imitation experiment
#
# Najar, Bonnet, Bahrami & Palminteri (2020, Experiment 1): 24 adults choose between
# two symbols in 12 blocks, with feedback; in two blocks of every session they first
# watch a demonstrator choose (skilled: the better symbol 80% of the time; unskilled:
# 20%). We load the table, fit the paper's combiner with a Bayesian goal
# (`goal_inference`: `Q* = λ_A Q_A + λ_G Q_G`, `Q_G` the posterior-mean reward of the
# demonstrator given the choices watched so far) hierarchically over the participants,
# check convergence and the predictive learning curves, and compare it with value
# shaping by PSIS-LOO, one participant's block left out. Set `SOCIALLEARNING_QUICK=1`
# for a fast, rough run (6 participants, short chains).

# %%
import os

from inference import use_cpu_cores

use_cpu_cores(2)  # before JAX starts: two chains in parallel

import matplotlib.pyplot as plt
import numpy as np

from experiments import human_imitation as hi
from experiments import plots
from inference.workflows.comparison import block_loo, comparison_rows, convergence
from inference.workflows.participants import fit_participants
from models.participants import demonstrated_conditions

QUICK = os.environ.get("SOCIALLEARNING_QUICK") == "1"
SIZES = dict(num_warmup=100, num_samples=100) if QUICK else {}  # {}: the defaults

# %% [markdown]
# ## The table
#
# One row per trial. `HumanImitationConfig` holds the column mapping of this dataset
# (`models.trials.NAJAR2020_COLUMNS`) and the columns of each option's win probability;
# `load` returns the padded `[participants, blocks, trials]` arrays and the design the
# simulations replay. Another table of the same kind needs `data=PATH` and its own
# `columns` (the fields of `models.trials.Columns`).

# %%
config = hi.HumanImitationConfig(max_participants=6 if QUICK else None)
trials, design = hi.load(config)
print("participants, blocks, trials:", trials.shape)
print("conditions:", trials.conditions)
demonstrated = demonstrated_conditions(trials)  # the conditions with a demonstrator

# %% [markdown]
# ## The hierarchical fit
#
# Every participant's learning rate, choice sensitivity and goal weight `λ_G` come
# from population distributions, with one population location of `λ_G` per
# demonstrated condition; `λ_A = 1 − λ_G`. The goal values are exact (quadrature of
# the two-option reward posterior, demonstrator's rationality `η = 1`).

# %%
# 240 own choices per participant inform the learning rate and the choice sensitivity
# well, so the default (centred="auto") draws them centred, and NUTS takes half the
# steps; with few choices per participant it would draw them non-centred
fit = fit_participants(trials, "goal_inference", seed=0, **SIZES)
print("drawn centred:", fit.centred)
print(fit.summary()[["mean", "sd", "ess_bulk", "r_hat"]])
print(convergence(fit.idata, fit.population))

# %%
posterior = fit.idata["posterior"]
traced = np.concatenate(
    [np.asarray(posterior["mu_lambda_G"]), np.asarray(posterior["sd_lambda_G"])[..., None]], -1
)  # [chains, draws, 3]
labels = [f"mu_lambda_G[{trials.conditions[c]}]" for c in demonstrated] + ["sd_lambda_G"]
plots.trace_rank_figure(traced, labels, title="goal weight: trace and rank plots")
plt.show()

# %% [markdown]
# `population_lambda_G` is `sigmoid(mu_lambda_G)`, the typical participant's goal
# weight in each demonstrated condition: how much the demonstrator's inferred goal
# moves choices, skilled against unskilled.

# %%
draws = hi.posterior_draws(fit.idata)
weight = draws["population_lambda_G"]  # [draws, demonstrated conditions]
names = [trials.conditions[c] for c in demonstrated]
fig, ax = plt.subplots(figsize=(5, 3))
for j, name in enumerate(names):
    ax.hist(weight[:, j], bins=40, alpha=0.6, density=True, label=name)
ax.set_xlabel("population goal weight λ_G (fraction)")
ax.set_ylabel("posterior density")
ax.legend()
plt.show()
difference = weight[:, 0] - weight[:, 1]
print(
    "skilled - unskilled: mean %.3f, 95%% interval %s"
    % (difference.mean(), np.round(np.percentile(difference, [2.5, 97.5]), 3))
)

# %% [markdown]
# ## Posterior predictive learning curves
#
# Each posterior draw's participants are run through the experiment's design (the same
# blocks, demonstrator choices and win probabilities); the curve is the fraction of
# own choices of the better symbol at each own trial of a block.

# %%
value_shaping = fit_participants(trials, "value_shaping", seed=1, **SIZES)
fits = {"goal_inference": fit, "value_shaping": value_shaping}
replicated = {}
for k, (name, one) in enumerate(fits.items()):
    mine = hi.posterior_draws(one.idata)
    pick = np.linspace(0, len(mine["mu_alpha"]) - 1, 50).astype(int)
    subset = {site: value[pick] for site, value in mine.items()}
    replicated[name] = np.asarray(hi.simulate_from(subset, name, trials, design, k, 1.0).actions)
curves = hi.curve_rows(trials, design, replicated)
hi.curves_figure(curves)
plt.show()

# %% [markdown]
# ## Comparing the models
#
# PSIS-LOO leaves one participant's block out (learning restarts in every block);
# the table gives elpd differences, their standard errors, stacking weights, Pareto k
# and whether each fit converged, over all blocks and per condition.

# %%
loos = {name: block_loo(one.idata, trials.block_valid) for name, one in fits.items()}
flags = {name: convergence(one.idata, one.population) for name, one in fits.items()}
units = loos["goal_inference"].units
groups = [
    trials.conditions[c] for c in np.asarray(trials.block_conditions)[units[:, 0], units[:, 1]]
]
for row in comparison_rows(loos, groups, flags=flags):
    print(
        f"{row['group']:>14} {row['model']:>15}  elpd diff {row['elpd_diff_nats']:7.1f}"
        f" ± {row['dse_nats']:4.1f}  weight {row['stacking_weight_fraction']:.2f}"
        f"  max k {row['max_pareto_k']:.2f}  converged {row['converged']}"
    )

# %% [markdown]
# The whole replication, with all four learners, recovery studies and a report beside
# the published model frequencies: `python -m experiments human-imitation`.
