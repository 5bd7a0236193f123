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
# # 4. The social-learning combiner on the light box
#
# An adult turns a light on by pressing it with the **head**. Infants shown this
# mostly copy the head (imitation) — unless the adult's hands were occupied, in which
# case more of them use their **hand** (emulation: same effect, own means). The paper
# models the learner's choice with Eq. 1,
#
# `Q* = λ_A Q_A + λ_E Q_E + λ_G Q_G`,   λ on the simplex,
#
# mixing three utilities over the learner's states and actions:
#
# * `Q_A`, its own preferences (the hand is cheaper than the head);
# * `Q_E`, the value of reproducing the observed **effect** (the light on, by any means);
# * `Q_G`, the demonstrator's inferred **goal**: rewards drawn from the BIRL posterior
#   (inferred in the *teacher's* world, where the hand may not work) planned in the
#   learner's world.
#
# Here we fit the two posteriors, look at what they say, and watch the learner's
# behaviour move as λ changes.

# %%
import os

from inference import use_cpu_cores

use_cpu_cores(2)

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from experiments import light_box as experiment
from experiments import plots
from experiments.intervals import wilson_interval
from models import social
from models.worlds import light_box

QUICK = os.environ.get("SOCIALLEARNING_QUICK") == "1"
CONFIG = (
    experiment.LightBoxConfig(num_warmup=200, num_samples=300, runs=200)
    if QUICK
    else experiment.LightBoxConfig()
)
RUNS = CONFIG.runs
SEED = CONFIG.seed

# %% [markdown]
# ## What the demonstration says about the goal
#
# The world has three states — `off`, `on_by_head`, `on_by_hand` — and two actions.
# The demonstration is `(off, head)` shown three times. BIRL (uniform prior on [−1, 1]
# per state, η = 5, NUTS) infers the teacher's reward once per condition.

# %%
# the seed of the fits derives from the master seed, as in `python -m experiments`
posteriors = experiment.fit_goal_posteriors(CONFIG, experiment.fit_seed(SEED))
rewards = experiment.reward_samples_of(posteriors)  # {teacher: [draws, 3]}
head_state = light_box.STATE_LABELS.index("on_by_head")
hand_state = light_box.STATE_LABELS.index("on_by_hand")
for teacher, posterior in posteriors.items():
    d = posterior.diagnostics(warn=False)
    print(
        f"{teacher:12s}: max R-hat {d.max_rhat:.3f}, min bulk ESS {d.min_ess_bulk:.0f}, "
        f"{d.num_divergences} divergences, {d.num_chains}x{d.num_draws} draws"
    )

fig, ax = plt.subplots(figsize=(6.5, 3.6))
bins = np.linspace(-2, 2, 41)
for teacher in ("unrestricted", "restricted"):
    gap = rewards[teacher][:, head_state] - rewards[teacher][:, hand_state]
    ax.hist(
        gap,
        bins=bins,
        alpha=0.6,
        density=True,
        color=plots.TEACHER_COLOURS[teacher],
        label=f"{plots.TEACHER_NAMES[teacher]}: P(> 0) = {np.mean(gap > 0):.2f}",
    )
ax.axvline(0, color="grey", lw=0.8)
ax.set_xlabel("r(on_by_head) − r(on_by_hand) (posterior draws)")
ax.set_ylabel("density")
ax.set_title("Does the teacher's goal include using the head?")
ax.legend(fontsize=8)
fig.tight_layout()

# %% [markdown]
# With the hands free, choosing the head over the (working) hand is evidence that the
# head is part of the goal. With the hands occupied the hand was never an option, so
# the demonstration says nothing about it: `r(on_by_hand)` keeps its prior spread.
#
# ## The three utilities in the learner's world
#
# All three are normalised to [0, 1] over the table before mixing (the min-max map of
# `models.social`), so λ is a pure trade-off. In `off`:

# %%
table = {}
for teacher in ("unrestricted", "restricted"):
    u = experiment.learner_utilities(CONFIG, rewards[teacher])
    off = light_box.STATE_LABELS.index("off")
    table[teacher] = {
        "Q_A (own costs)": np.asarray(u.q_action[off]),
        "Q_E (effect)": np.asarray(u.q_effect[off]),
        "Q_G (goal, mean over draws)": np.asarray(u.q_goal[:, off].mean(axis=0)),
    }
pd.DataFrame(
    {
        (teacher, source): dict(zip(light_box.ACTION_LABELS, values.round(3)))
        for teacher, sources in table.items()
        for source, values in sources.items()
    }
).T

# %% [markdown]
# `Q_A` and `Q_E` favour the hand (cheaper; and more reliable for the learner, whose
# head succeeds only half the time). Only `Q_G` can favour the head, and it does so
# more after the unrestricted teacher.
#
# ## Fig. 2: two sweeps of λ
#
# Each bar is the fraction of independent runs whose first action in `off` is the
# head. One run takes its own three posterior draws, averages their `Q_G`, and acts
# greedily on `Q*`.

# %%
rows = experiment.run(CONFIG, reward_samples=rewards).rows
fig = plots.light_box_figure(rows)
for panel in experiment.PANELS:
    switches = {t: experiment.switch_lambda(rows, panel, t) for t in experiment.TEACHERS}
    print(f"{panel:6s} panel: majority flips at λ = {switches}")

# %% [markdown]
# Left: as the weight on the effect grows, the learner switches to the hand — sooner
# after the restricted teacher, as in the paper. Right: with no explicit effect term,
# the learner weighing its own costs against the demonstrator's goal also emulates
# over a wide range, most clearly after the restricted teacher.
#
# ## The whole simplex
#
# The two panels are two edges of the λ triangle (λ_A = 0 and λ_E = 0). Simulating
# every point of a grid on it shows where imitation lives.

# %%
weights = plots.simplex_grid(0.1 if QUICK else 0.05)
start = light_box.STATE_LABELS.index(light_box.START_STATE)
head = light_box.ACTION_LABELS.index("head")
fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
for k, (ax, teacher) in enumerate(zip(axes, ("unrestricted", "restricted"))):
    choices = social.simulate_choices(
        SEED + k,
        weights,
        experiment.learner_utilities(CONFIG, rewards[teacher]),
        start,
        num_runs=RUNS,
        draws_per_run=CONFIG.draws_per_run,
    )  # [points, runs]
    plots.simplex_heatmap(
        ax,
        weights,
        (choices == head).mean(axis=1),
        label="fraction of runs using the head",
        title=plots.TEACHER_NAMES[teacher],
    )
fig.suptitle("Imitation (red) and emulation (blue) over all λ")
fig.tight_layout()

# %% [markdown]
# Imitation needs most of the weight on the goal; after the restricted teacher that
# region is smaller and paler, because the posterior leaves open that the hand would
# have served the goal as well.
#
# ## How many posterior draws does a learner use?
#
# A run that bases its `Q_G` on a single posterior draw adopts one hypothesis about
# the goal wholesale (probability matching); averaging more draws approaches the
# Bayes decision under the posterior. The restricted teacher's effect sweep, for 1, 3
# and 30 draws per run (95% Wilson intervals):

# %%
lambdas = np.linspace(0.0, 1.0, CONFIG.num_lambdas)
utilities = experiment.learner_utilities(CONFIG, rewards["restricted"])
fig, ax = plt.subplots(figsize=(6.5, 4))
for draws, colour in zip((1, 3, 30), ("tab:green", "tab:red", "tab:purple")):
    choices = social.simulate_choices(
        SEED,
        experiment.panel_weights("effect", lambdas),
        utilities,
        start,
        num_runs=RUNS,
        draws_per_run=draws,
    )
    heads = (choices == head).sum(axis=1)
    low, high = wilson_interval(heads, RUNS)
    plots.interval_curve(
        ax,
        lambdas,
        heads / RUNS,
        low,
        high,
        label=f"{draws} draw{'s' if draws > 1 else ''} per run",
        band_label=None,
        color=colour,
    )
ax.axhline(0.5, color="grey", ls="--", lw=0.8)
ax.set_xlabel(r"$\lambda_E$ (with $\lambda_A = 0$, $\lambda_G = 1 - \lambda_E$)")
ax.set_ylabel("fraction of runs using the head")
ax.set_title("Restricted teacher: effect sweep vs draws per run")
ax.set_ylim(0, 1.02)
ax.legend(fontsize=8)
ax.grid(alpha=0.3)
fig.tight_layout()

# %% [markdown]
# With one draw the curve flattens: each run follows one hypothesis about the goal, so
# the fraction of imitators tracks the posterior probability of "the head is part of
# the goal" over a wide range of λ. With many draws every run makes nearly the same
# expected-utility choice and the curve approaches a step. The paper's learners sit in
# between (`draws_per_run = 3`, see `experiments/light_box.py`).
