"""Batches over processes: two local processes give the same MAPs, and calibration ranks, as one."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from distributed_worker import DEVICES_PER_PROCESS, calibration_case, case

from inference import fit_batch
from inference.runtime import distributed

ROOT = Path(__file__).resolve().parent.parent
WORKER = Path(__file__).resolve().parent / "distributed_worker.py"
VARIABLES = (
    distributed.PROCESS_COUNT_VARIABLES
    + distributed.PROCESS_ID_VARIABLES
    + (distributed.COORDINATOR_VARIABLE, "SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_LOCALID")
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(num_processes: int, started: int, tmp_path: Path, *args: str):
    """Start ``started`` of ``num_processes`` workers on a localhost coordinator."""
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k not in VARIABLES and k != "XLA_FLAGS"}
    env |= {
        "JAX_PLATFORMS": "cpu",
        "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
        # bind the coordinator to the loopback interface only (no IPv6 needed)
        "JAX_COORDINATOR_BIND_ADDRESS": f"127.0.0.1:{port}",
        "SOCIALLEARNING_NUM_PROCESSES": str(num_processes),
        "PYTHONPATH": os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]),
    }
    workers, logs = [], []
    for i in range(started):
        logs.append(tmp_path / f"worker{i}.log")
        with open(logs[-1], "w") as log:
            workers.append(
                subprocess.Popen(
                    [sys.executable, str(WORKER), str(tmp_path / f"worker{i}.npz"), *args],
                    env=env | {"SOCIALLEARNING_PROCESS_ID": str(i)},
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                )
            )
    return workers, logs


def _wait(workers, logs, deadline_s: float):
    """``(return codes, logs)``; no codes past the deadline, and every worker killed."""
    end = time.monotonic() + deadline_s
    try:
        codes = [w.wait(timeout=max(end - time.monotonic(), 0.1)) for w in workers]
    except subprocess.TimeoutExpired:
        codes = None
    finally:
        for w in workers:
            if w.poll() is None:
                # SIGKILL: JAX's preemption notifier catches SIGTERM
                os.killpg(w.pid, signal.SIGKILL)
                w.wait()
    return codes, [log.read_text() for log in logs]


@pytest.mark.slow
def test_two_processes_give_the_maps_of_one(tmp_path):
    workers = _start(2, 2, tmp_path)
    problem, demos, kernel = case()
    # one process: the pytest process, with 2 devices (conftest), not initialised
    alone = fit_batch(problem, demos, kernel=kernel, seed=0)
    alone_calibration = calibration_case()
    codes, logs = _wait(*workers, deadline_s=180)
    assert codes == [0, 0], "workers failed or timed out:\n" + "\n".join(logs)
    for i in range(2):
        out = np.load(tmp_path / f"worker{i}.npz")
        assert (int(out["process_id"]), int(out["num_processes"])) == (i, 2)
        assert int(out["device_count"]) == 2 * DEVICES_PER_PROCESS
        assert "processes [1] differ from process 0" in str(out["mismatch"])
        # 6 demonstrations padded to 8 over 4 devices, against 3 per device here: the
        # same per-item arithmetic, so the numbers agree to rounding (measured: exactly)
        np.testing.assert_allclose(out["rewards"], alone.rewards, rtol=0, atol=1e-9)
        np.testing.assert_allclose(out["log_joints"], alone.log_joints, rtol=1e-12)
        np.testing.assert_array_equal(out["policies"], alone.policies)
        # a calibration's fits, 6 over 4 devices: the same ranks as here
        np.testing.assert_array_equal(out["calibration_ranks"], alone_calibration.ranks)
    # the fits differ from each other, so a mix-up of the order would show
    assert len({tuple(r) for r in alone.policies}) == len(demos)


@pytest.mark.slow
def test_a_missing_process_stops_the_run(tmp_path):
    # process 0 of 2 waits for a partner that never starts: JAX aborts it after its
    # timeout, and a process that hangs is killed at the deadline
    codes, logs = _wait(*_start(2, 1, tmp_path, "2"), deadline_s=120)
    assert codes is not None and codes[0] != 0 and "DEADLINE_EXCEEDED" in logs[0], logs[0]
    start = time.monotonic()
    codes, _ = _wait(*_start(2, 1, tmp_path, "60"), deadline_s=2)
    assert codes is None and time.monotonic() - start < 10


def test_initialize_checks_its_arguments(monkeypatch):
    for name in VARIABLES:
        monkeypatch.delenv(name, raising=False)
    address = "127.0.0.1:12345"
    with pytest.raises(ValueError, match="process_id must be below num_processes = 2, got 2"):
        distributed.initialize(address, 2, 2)
    with pytest.raises(ValueError, match="process_id must be an integer >= 0"):
        distributed.initialize(address, 2, -1)
    with pytest.raises(ValueError, match="num_processes must be an integer >= 1"):
        distributed.initialize(address, 0, 0)
    with pytest.raises(ValueError, match="coordinator_address must be 'host:port'"):
        distributed.initialize("localhost", 2, 0)
    with pytest.raises(ValueError, match="needs coordinator_address"):
        distributed.initialize(None, 2, 0)
    with pytest.raises(ValueError, match="process_id is missing"):
        distributed.initialize(address, 2)
    with pytest.raises(ValueError, match="num_processes is missing"):
        distributed.initialize(address, process_id=0)
    with pytest.raises(ValueError, match="timeout_s"):
        distributed.initialize(address, 2, 0, timeout_s=0)
    # from the environment, the message names the variable
    monkeypatch.setenv("SLURM_NTASKS", "2")
    monkeypatch.setenv("SLURM_PROCID", "3")
    with pytest.raises(ValueError, match=r"process_id \(from SLURM_PROCID\) must be below"):
        distributed.initialize(address)
    monkeypatch.setenv("SOCIALLEARNING_NUM_PROCESSES", "two")
    with pytest.raises(ValueError, match=r"num_processes \(from SOCIALLEARNING_NUM_PROCESSES\)"):
        distributed.initialize(address)
    for name in VARIABLES:
        monkeypatch.delenv(name, raising=False)
    # one process: nothing to join
    assert distributed.initialize() == distributed.Processes(0, 1)
    assert distributed.initialize(num_processes=1) == (0, 1)
    assert not jax.distributed.is_initialized()


def test_blocks_are_contiguous_and_padded():
    # 6 items over 2 processes of 2 devices: padded to 8, 4 per process
    assert distributed.padded_size(6, 4) == 8 and distributed.padded_size(8, 4) == 8
    assert [distributed.process_block(6, [2, 2], p) for p in (0, 1)] == [range(4), range(4, 8)]
    assert [distributed.process_block(5, [1, 3], p) for p in (0, 1)] == [range(2), range(2, 8)]
    with pytest.raises(ValueError, match="process_id must be below 2"):
        distributed.process_block(6, [2, 2], 2)
    with pytest.raises(ValueError, match="batch must be an integer >= 1"):
        distributed.padded_size(0, 2)


_CALLS = []


def _affine(scale, offset, x, keys):
    _CALLS.append(x.shape)  # runs once per trace
    noise = jax.vmap(lambda k: jax.random.uniform(k))(keys)
    return {"y": scale * x + offset[None], "noise": noise}


def test_run_batched_keeps_the_order_and_compiles_once():
    assert jax.local_device_count() == 2  # conftest
    x = np.arange(10.0).reshape(5, 2)
    keys = jax.random.split(jax.random.key(0), 5)
    offset = jnp.array([1.0, -1.0])
    out = distributed.run_batched(_affine, (x, keys), (offset,), (2.0,))
    np.testing.assert_array_equal(out["y"], 2.0 * x + np.array([1.0, -1.0]))
    np.testing.assert_array_equal(out["noise"], jax.vmap(jax.random.uniform)(keys))
    assert _CALLS == [(3, 2)]  # 5 padded to 6, 3 per device
    again = distributed.run_batched(_affine, (x + 1, keys), (offset,), (2.0,))
    np.testing.assert_array_equal(again["y"], 2.0 * (x + 1) + np.array([1.0, -1.0]))
    assert _CALLS == [(3, 2)]
    one = distributed.run_batched(_affine, (x, keys), (offset,), (2.0,), devices=jax.devices()[:1])
    np.testing.assert_array_equal(one["y"], out["y"])


def test_run_batched_checks_its_batch():
    x, keys = np.zeros((4, 2)), jax.random.split(jax.random.key(0), 3)
    with pytest.raises(ValueError, match="same leading"):
        distributed.run_batched(_affine, (x, keys), (np.zeros(2),), (1.0,))
    with pytest.raises(ValueError, match="the batch is empty"):
        distributed.run_batched(_affine, (x[:0], keys[:0]), (np.zeros(2),), (1.0,))
    with pytest.raises(ValueError, match="devices is empty"):
        distributed.run_batched(_affine, (x, keys[:1]), (np.zeros(2),), (1.0,), devices=[])
    with pytest.raises(ValueError, match="devices has repeats"):
        devices = jax.devices()[:1] * 2
        distributed.run_batched(_affine, (x, x), (np.zeros(2),), (1.0,), devices=devices)
    with pytest.raises(ValueError, match="tuples"):
        distributed.run_batched(_affine, x, (np.zeros(2),), (1.0,))
