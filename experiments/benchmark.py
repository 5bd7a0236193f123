"""Speed of posterior sampling and planning on N x N gridworlds (a benchmark, not a test).

Task: the gridworld of :mod:`models.gridworld` (five actions, a move succeeds with
probability 0.9, otherwise one of the five action targets uniformly), stored as
sparse successor lists, discount 0.9, the goal in the top-right cell with reward
+1 and 0 elsewhere. 50 demonstration pairs: episodes of length 2N from the
top-left cell under the Boltzmann policy ``softmax(eta * Q)`` of the true reward.
Posterior: uniform box prior on ``[-1, 1]`` for every cell, the same ``eta``.

For each size and sampler it reports the wall time (compilation included,
results materialised), the minimum bulk ESS over the reward components, seconds
per effective sample, and the maximum rank-normalised R-hat over the chains; and
for each size the time of one forward value iteration and one gradient, and the
bytes per second of one Bellman sweep next to a NumPy matrix-vector product.

    python -m experiments.benchmark --sizes 3 6 12 32 --methods nuts mh policywalk --out DIR
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

COLUMNS = [
    "states",
    "method",
    "warmup",
    "samples",
    "chains",
    "wall_s",
    "min_ess",
    "s_per_ess",
    "max_rhat",
    "forward_s",
    "gradient_s",
    "gradient_over_forward",
    "sweep_gb_s",
    "numpy_matvec_gb_s",
]
TABLE_COLUMNS = [
    "states",
    "method",
    "wall_s",
    "min_ess",
    "s_per_ess",
    "max_rhat",
    "forward_s",
    "gradient_s",
    "sweep_gb_s",
    "numpy_matvec_gb_s",
]


def _best_time(fn, repeats: int = 5) -> float:
    """Minimum wall time of ``fn()`` (which must block on its result) over repeats."""
    fn()  # compile
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def task(size: int, eta: float, seed: int):
    """``(mdp, demonstration)`` of the benchmark gridworld of side ``size``."""
    import jax

    from models.gridworld import goal_reward, gridworld, sample_demonstration
    from models.planning import value_iteration

    mdp = gridworld(size, sparse=True, discount=0.9)
    goal = size - 1  # top-right cell
    q = value_iteration(mdp, goal_reward(mdp.num_states, goal)).q_values
    demo = sample_demonstration(
        jax.random.key(seed), mdp, q, eta, start=0, num_pairs=50, episode_length=2 * size
    )
    return mdp, demo


def planning_speed(mdp) -> dict:
    """Forward solve, gradient, and bandwidth of one Bellman sweep vs NumPy."""
    import jax
    import jax.numpy as jnp

    from models.planning import bellman_q, value_iteration

    reward = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, mdp.num_states), jnp.float32)
    forward = jax.jit(lambda r: value_iteration(mdp, r).values)
    gradient = jax.jit(jax.grad(lambda r: jnp.sum(value_iteration(mdp, r).values)))
    forward_s = _best_time(lambda: forward(reward).block_until_ready())
    gradient_s = _best_time(lambda: gradient(reward).block_until_ready())

    sweeps = 200
    reward_sa = jnp.broadcast_to(reward[:, None], (mdp.num_states, mdp.num_actions))

    @jax.jit
    def many_sweeps(values):
        return jax.lax.fori_loop(
            0, sweeps, lambda _, v: jnp.max(bellman_q(mdp, reward_sa, v), -1), values
        )

    values = jnp.zeros(mdp.num_states, jnp.float32)
    sweep_s = _best_time(lambda: many_sweeps(values).block_until_ready()) / sweeps
    itemsize = 4
    # probabilities, successor indices and gathered values, plus the [S, A] output
    sweep_bytes = 3 * mdp.probs.size * itemsize + mdp.num_states * mdp.num_actions * itemsize
    matrix = np.random.default_rng(0).random(
        (mdp.num_actions * mdp.num_states, mdp.num_states), dtype=np.float32
    )
    vector = np.ones(mdp.num_states, np.float32)
    matvec_s = _best_time(lambda: matrix @ vector, repeats=20)
    return {
        "forward_s": forward_s,
        "gradient_s": gradient_s,
        "gradient_over_forward": gradient_s / forward_s,
        "sweep_gb_s": sweep_bytes / sweep_s / 1e9,
        "numpy_matvec_gb_s": matrix.nbytes / matvec_s / 1e9,
    }


def sample_speed(mdp, demo, method, *, eta, warmup, samples, chains, seed) -> dict:
    import warnings

    from inference import fit
    from models.priors import uniform_box

    start = time.perf_counter()
    post = fit(
        mdp,
        demo,
        uniform_box(-1.0, 1.0),
        eta=eta,
        method=method,
        num_warmup=warmup,
        num_samples=samples,
        num_chains=chains,
        seed=seed,
    )
    np.asarray(post.samples["reward"])  # materialised before the clock stops
    wall = time.perf_counter() - start
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        diagnostics = post.diagnostics(warn=False)
    return {
        "wall_s": wall,
        "min_ess": diagnostics.min_ess_bulk,
        "s_per_ess": wall / diagnostics.min_ess_bulk,
        "max_rhat": diagnostics.max_rhat,
    }


def run(
    sizes,
    methods,
    out,
    *,
    eta=5.0,
    warmup=500,
    samples=1000,
    chains=2,
    seed=0,
    max_policywalk_states=144,
) -> list[dict]:
    from experiments.io import atomic_write_text, markdown_table, write_csv

    out = Path(out)
    rows = []
    for size in sizes:
        mdp, demo = task(size, eta, seed)
        planning = planning_speed(mdp)
        for method in methods:
            row = {
                "states": mdp.num_states,
                "method": method,
                "warmup": warmup,
                "samples": samples,
                "chains": chains,
                **planning,
            }
            if method == "policywalk" and mdp.num_states > max_policywalk_states:
                row.update(wall_s="skipped", min_ess="", s_per_ess="", max_rhat="")
            else:
                row.update(
                    sample_speed(
                        mdp,
                        demo,
                        method,
                        eta=eta,
                        warmup=warmup,
                        samples=samples,
                        chains=chains,
                        seed=seed,
                    )
                )
            rows.append(row)
            # every finished row is on disk before the next one starts
            write_csv(out / "benchmark.csv", rows, COLUMNS)
            print(f"done: {mdp.num_states} states, {method}: {row['wall_s']}", flush=True)
    table = markdown_table(rows, TABLE_COLUMNS)
    atomic_write_text(out / "benchmark.md", table + "\n")
    print(table)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[3, 6, 12])
    parser.add_argument(
        "--methods",
        nargs="+",
        default=["nuts", "mh", "policywalk"],
        choices=["nuts", "mh", "policywalk"],
    )
    parser.add_argument("--out", type=Path, default=Path("results/benchmark"))
    parser.add_argument("--eta", type=float, default=5.0)
    parser.add_argument("--warmup", type=int, default=500)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--chains", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-policywalk-states", type=int, default=144)
    args = parser.parse_args(argv)

    from inference import use_cpu_cores

    use_cpu_cores(args.chains)
    run(
        args.sizes,
        args.methods,
        args.out,
        eta=args.eta,
        warmup=args.warmup,
        samples=args.samples,
        chains=args.chains,
        seed=args.seed,
        max_policywalk_states=args.max_policywalk_states,
    )


if __name__ == "__main__":
    main()
