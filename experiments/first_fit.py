"""The first fit in a new process: what it costs, with and without the compilation cache.

``python -m experiments.first_fit [--cases readme valuewalk-145 features-900] [--out DIR]``

Each case is one fit, run in fresh Python processes (what a restarted notebook, the
next script of a study or a new worker meets):

* ``off``: the persistent compilation cache turned off
  (``SOCIALLEARNING_COMPILATION_CACHE=off``), so the process compiles everything;
* ``first``: the default cache, in a new empty directory: the process traces and
  compiles, and writes the compiled programs and the fit's traced one
  (:mod:`inference.runtime.program_store`);
* ``later``: the same directory again: the process loads them, so it neither traces
  nor compiles the fit's program.

Per row: the fit call's wall time ``fit_s`` (its draws converted to NumPy, so the time
is the materialised result's), the process's import time, the seconds JAX spent making
programs during the fit (:func:`inference.compile_seconds`: ``total_s``, of which
``trace_s`` tracing, ``lower_s`` lowering to MLIR and ``compile_s`` XLA's compiling; a
program loaded from the cache records no compiling) and how many programs the process
loaded from the cache. The cases:

* ``readme``: the README's example fit (3 states, a uniform prior, 500 warm-up steps
  and 2,000 draws, 2 chains);
* ``valuewalk-145``: fit's defaults on the benchmark's ValueWalk gridworld of side 12
  (145 states; ``experiments.benchmark.valuewalk_task``);
* ``features-900``: fit's defaults with a ``LinearReward`` on the benchmark's 30 x 30
  feature gridworld (``experiments.benchmark.features_task``), 300 warm-up steps and
  500 draws.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["CASES", "MODES", "run", "write", "main"]

ROOT = Path(__file__).resolve().parents[1]

#: the rows of a case, in the order they run
MODES = ("off", "first", "later")

_PRELUDE = """
import json, sys, time
start = time.perf_counter()
from inference import use_cpu_cores
use_cpu_cores(2)
import numpy as np
import inference
from inference import fit
from inference.runtime.compilation_cache import programs_from_cache
imported = time.perf_counter() - start
"""

_CASE_SETUP = {
    "readme": """
import numpyro.distributions as dist
from models import MDP, Demonstration
transitions = np.array([
    [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
    [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
])
mdp = MDP(transitions, discount=0.9)
demo = Demonstration(mdp, states=[0, 1], actions=[1, 1])
options = dict(prior=dist.Uniform(-1.0, 1.0), eta=2.0, num_warmup=500, num_samples=2000,
               num_chains=2, seed=0)
""",
    "valuewalk-145": """
from experiments.benchmark import valuewalk_task
mdp, demo, options = valuewalk_task(12, 0)
options = dict(options, seed=0)
""",
    "features-900": """
from experiments.benchmark import features_task
mdp, demo, options = features_task(30, 0)
options = dict(options, num_warmup=300, num_samples=500, seed=0)
""",
}

_MEASURE = """
before = inference.compile_seconds()
start = time.perf_counter()
post = fit(mdp, demo, **options)
draws = np.asarray(post.reward_samples())
seconds = time.perf_counter() - start
print(json.dumps({
    "import_s": imported,
    "fit_s": seconds,
    **{f"{stage}_s": value - before[stage]
       for stage, value in inference.compile_seconds().items()},
    "programs_from_cache": programs_from_cache()["programs"],
    "draws_sum": float(draws.sum()),
}))
"""

#: the cases, by name: the code that makes ``mdp``, ``demo`` and ``options``
CASES = tuple(_CASE_SETUP)


def _process(case: str, cache: str) -> dict:
    """One fresh process's measurements of ``case`` with the cache variable ``cache``."""
    env = {**os.environ, "SOCIALLEARNING_COMPILATION_CACHE": cache}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    code = _PRELUDE + _CASE_SETUP[case] + _MEASURE
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise RuntimeError(f"the {case!r} process failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(cases=CASES, progress=print) -> list[dict]:
    """``[row]``: each case's ``off``, ``first`` and ``later`` process (module docstring)."""
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        raise ValueError(f"cases must be among {CASES}, got {unknown}")
    rows = []
    for case in cases:
        with tempfile.TemporaryDirectory() as scratch:
            directory = str(Path(scratch) / "cache")
            for mode in MODES:
                measured = _process(case, "off" if mode == "off" else directory)
                row = {"case": case, "cache": mode} | {
                    k: round(v, 3) if isinstance(v, float) else v for k, v in measured.items()
                }
                rows.append(row)
                if progress is not None:
                    progress(
                        f"{case:>14} {mode:>5}: fit {row['fit_s']:.2f} s "
                        f"(making programs {row['total_s']:.2f} s: tracing {row['trace_s']:.2f}, "
                        f"lowering {row['lower_s']:.2f}, compiling {row['compile_s']:.2f}), "
                        f"import {row['import_s']:.2f} s, "
                        f"{row['programs_from_cache']} programs from the cache"
                    )
    return rows


COLUMNS = (
    "case",
    "cache",
    "fit_s",
    "total_s",
    "trace_s",
    "lower_s",
    "compile_s",
    "import_s",
    "programs_from_cache",
    "draws_sum",
)


def write(rows: list[dict], out) -> list[Path]:
    """``first_fit.csv`` and ``first_fit.md`` in ``out`` (atomically)."""
    from experiments.files import atomic_write_text, markdown_table, write_csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return [
        write_csv(out / "first_fit.csv", rows, COLUMNS),
        atomic_write_text(out / "first_fit.md", markdown_table(rows, COLUMNS) + "\n"),
    ]


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.first_fit", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    parser.add_argument("--out", default=None, help="write first_fit.csv and .md here")
    args = parser.parse_args(argv)
    rows = run(args.cases)
    if args.out is not None:
        for path in write(rows, args.out):
            print(f"wrote {path}")
    return rows


if __name__ == "__main__":
    main()
