"""The confidence intervals of the experiments' tables and figures (from ``scipy.stats``).

* :func:`wilson_interval` -- a binomial proportion (the light box's ``p_head``, the
  observed head use of the weight fit);
* :func:`t_interval` -- a mean over trials (Fig. 5's policy error).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["wilson_interval", "t_interval"]


def wilson_interval(successes, trials, level: float = 0.95):
    """Wilson score interval of a binomial proportion.

    Args:
        successes, trials: arrays of counts (``0 <= successes <= trials``, ``trials >= 1``).
        level: coverage of the interval.

    Returns:
        ``(low, high)`` arrays of the shape of ``successes / trials``.
    """
    successes = np.asarray(successes, dtype=float)
    trials = np.asarray(trials, dtype=float)
    if np.any(trials < 1) or np.any(successes < 0) or np.any(successes > trials):
        raise ValueError("need 0 <= successes <= trials and trials >= 1")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    # the closed form, vectorised (scipy's binomtest(k, n).proportion_ci(method="wilson")
    # is the same interval, one count at a time)
    z = stats.norm.ppf(0.5 * (1.0 + level))
    p = successes / trials
    denom = 1.0 + z**2 / trials
    centre = (p + z**2 / (2 * trials)) / denom
    half = z * np.sqrt(p * (1 - p) / trials + z**2 / (4 * trials**2)) / denom
    # at p = 0 or 1 round-off can put a bound a hair on the wrong side of p
    return np.clip(centre - half, 0.0, p), np.clip(centre + half, p, 1.0)


def t_interval(values, level: float = 0.95, axis: int = -1):
    """Mean and Student-t interval ``mean +- t_{(1 + level) / 2, N - 1} s / sqrt(N)``.

    Args:
        values: samples along ``axis`` (``N >= 2`` of them).
        level: coverage of the interval.
        axis: the axis of the samples.

    Returns:
        ``(mean, low, high)`` arrays, ``values`` without ``axis``.
    """
    values = np.asarray(values, dtype=float)
    num = values.shape[axis]
    if num < 2:
        raise ValueError(f"need at least 2 values for an interval, got {num}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    mean = values.mean(axis=axis)
    half = stats.t.ppf(0.5 * (1.0 + level), num - 1) * values.std(axis=axis, ddof=1) / np.sqrt(num)
    return mean, mean - half, mean + half
