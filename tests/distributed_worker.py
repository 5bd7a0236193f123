"""One process of a multi-process ``fit_batch`` run (started by tests/test_distributed.py).

``python tests/distributed_worker.py OUT.npz [TIMEOUT_S]`` with ``JAX_COORDINATOR_ADDRESS``,
``SOCIALLEARNING_NUM_PROCESSES`` and ``SOCIALLEARNING_PROCESS_ID`` set: joins the
other processes, fits :func:`case`'s batch and :func:`calibration_case`'s, and saves
the gathered results (and the error of a first fit given a different seed on each
process).
"""

import os
import sys

import numpy as np

#: CPU devices per process
DEVICES_PER_PROCESS = 2


def case():
    """``(problem, demonstrations, kernel)``: 6 demonstrations of a 3 x 3 gridworld."""
    import numpyro.distributions as dist

    from inference import MAP
    from models import BIRLProblem, Demonstration
    from models.worlds.gridworld import gridworld

    mdp = gridworld(3, discount=0.9)
    problem = BIRLProblem(mdp, dist.Uniform(-1.0, 1.0), eta=3.0)
    rng = np.random.default_rng(0)
    lengths = (12, 12, 7, 12, 9, 12)  # two lengths: the shorter ones are padded
    demos = [Demonstration(mdp, rng.integers(0, 9, n), rng.integers(0, 5, n)) for n in lengths]
    return problem, demos, MAP(num_restarts=2, num_steps=200)


def calibration_case():
    """A small simulation-based calibration, its fits spread over the processes."""
    import numpyro.distributions as dist

    from inference import MH, calibrate
    from models import MDP, BIRLProblem

    transitions = np.array(
        [
            [[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
            [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]],
        ]
    )
    problem = BIRLProblem(MDP(transitions, 0.9), dist.Normal(0.0, 1.0), eta=1.0)
    return calibrate(
        problem, [0, 1, 2, 0], kernel=MH(), num_simulations=6, num_ranks=9,
        num_warmup=50, num_samples=60, batch_size=6, seed=1,
    )  # fmt: skip


def main(out: str, timeout_s: int = 60) -> None:
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    from inference import use_cpu_cores
    from inference.runtime import distributed

    use_cpu_cores(DEVICES_PER_PROCESS)
    processes = distributed.initialize(timeout_s=timeout_s)
    import jax

    jax.config.update("jax_enable_x64", True)  # as tests/conftest.py
    from inference import fit_batch

    problem, demos, kernel = case()
    try:  # each process its own seed: its own keys, so not one batch
        fit_batch(problem, demos, kernel=kernel, seed=processes.process_id)
        mismatch = ""
    except ValueError as error:
        mismatch = str(error)
    batch = fit_batch(problem, demos, kernel=kernel, seed=0)
    calibration = calibration_case()
    np.savez(
        out,
        process_id=processes.process_id,
        num_processes=processes.num_processes,
        device_count=jax.device_count(),
        mismatch=mismatch,
        rewards=batch.rewards,
        policies=batch.policies,
        log_joints=batch.log_joints,
        calibration_ranks=calibration.ranks,
    )


if __name__ == "__main__":
    main(sys.argv[1], *map(int, sys.argv[2:]))
