"""Fits in a loop: the compile-once benchmark (``python -m experiments benchmark --task fit-loop``).

The loop a user writes over participants, priors or seeds: the same 3-state MDP,
a new 6-pair demonstration each time (actions drawn from the Boltzmann policy of a
fixed reward), and ``fit(..., num_warmup=500, num_samples=2000, num_chains=1,
seed=i)`` with each kernel. Measured per kernel: the first fit's time (tracing and
compiling included), the median time of the following fits, how many programs were
traced, and the resident memory and memory-map count of the process after 1, 10,
100 and 1,000 fits.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments.settings import SamplerSettings

__all__ = ["FitLoopConfig", "KERNELS", "run", "write", "resident_mb", "memory_maps"]

#: the kernels looped over (their ``fit`` options in :func:`_kernels`); ``nuts-values``
#: samples the stated posterior in value space, ``nuts-values-valuewalk`` ValueWalk's
KERNELS = ("nuts", "mh", "policywalk", "map", "nuts-values", "nuts-values-valuewalk")
CHECKPOINTS = (1, 10, 100, 1000)


@dataclass(frozen=True)
class FitLoopConfig(SamplerSettings):
    """The loop's settings.

    Attributes:
        num_warmup, num_samples, num_chains: the MCMC sizes of every fit.
        num_fits: fits per kernel.
        num_pairs: pairs of each demonstration.
        kernels: names from :data:`KERNELS`.
        seed: the demonstrations' seed (fit ``i`` has seed ``i``).
    """

    num_samples: int = 2000
    num_chains: int = 1
    num_fits: int = 1000
    num_pairs: int = 6
    kernels: tuple[str, ...] = KERNELS


def resident_mb() -> float:
    """The process's resident set size in MB (``VmRSS``)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def memory_maps() -> int:
    """How many memory mappings the process holds (the kernel caps it near 65,530)."""
    with open(f"/proc/{os.getpid()}/maps") as f:
        return sum(1 for _ in f)


def _world():
    import numpyro.distributions as dist

    from models import MDP

    transitions = np.array(
        [
            [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
            [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
        ]
    )
    return MDP(transitions, discount=0.9), dist.Normal(0.0, 1.0)


def _kernels(name: str, prior) -> dict:
    from inference import MAP, MH, NUTS, PolicyWalk, Values
    from models.priors import uniform_box

    return {
        "nuts": {"kernel": NUTS(), "prior": prior},
        "mh": {"kernel": MH(), "prior": prior},
        "policywalk": {"kernel": PolicyWalk(), "prior": uniform_box()},
        "map": {"kernel": MAP(), "prior": prior},
        "nuts-values": {"kernel": NUTS(), "prior": prior, "parameterisation": Values()},
        "nuts-values-valuewalk": {
            "kernel": NUTS(),
            "prior": prior,
            "parameterisation": Values(posterior="valuewalk"),
        },
    }[name]


def run(config: FitLoopConfig) -> list[dict]:
    """One row per kernel: times, traces, memory at the checkpoints."""
    from inference import fit, trace_counts
    from models import Demonstration
    from models.likelihood import boltzmann_log_policy
    from models.planning import value_iteration

    mdp, prior = _world()
    q_values = value_iteration(mdp, np.array([0.5, -0.5, 1.0])).q_values
    policy = np.exp(np.asarray(boltzmann_log_policy(q_values, 1.0)))
    rng = np.random.default_rng(config.seed)
    rows = []
    for name in config.kernels:
        options = _kernels(name, prior)
        sizes = {}
        if name != "map":
            sizes = {k: getattr(config, k) for k in ("num_warmup", "num_samples", "num_chains")}
        traces_before = sum(trace_counts().values())
        row = {"kernel": name, "fits": config.num_fits}
        times = []
        for i in range(config.num_fits):
            states = rng.integers(0, 3, config.num_pairs)
            actions = [rng.choice(2, p=policy[s]) for s in states]
            demo = Demonstration(mdp, states, actions)
            start = time.perf_counter()
            posterior = fit(mdp, demo, seed=i, **options, **sizes)
            np.asarray(posterior.map_reward())  # materialised before the clock stops
            times.append(time.perf_counter() - start)
            if i + 1 in CHECKPOINTS:
                row[f"resident_mb_after_{i + 1}"] = round(resident_mb(), 1)
                row[f"memory_maps_after_{i + 1}"] = memory_maps()
        row["first_fit_s"] = round(times[0], 3)
        row["later_fit_median_s"] = (
            round(float(np.median(times[1:])), 4) if len(times) > 1 else None
        )
        row["speedup"] = round(times[0] / row["later_fit_median_s"], 1) if len(times) > 1 else None
        row["programs_traced"] = sum(trace_counts().values()) - traces_before
        rows.append(row)
    return rows


def write(rows: list[dict], out: Path) -> list[Path]:
    """``fit_loop.csv`` and ``fit_loop.md`` in ``out`` (atomically); returns their paths."""
    from experiments.files import atomic_write_text, markdown_table, write_csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    columns = list(dict.fromkeys(key for row in rows for key in row))
    return [
        write_csv(out / "fit_loop.csv", rows, columns),
        atomic_write_text(out / "fit_loop.md", markdown_table(rows, columns) + "\n"),
    ]
