"""The benchmark writes the columns it promises (tiny settings; no timing is asserted)."""

import csv

import numpy as np
import pytest

from experiments.benchmark import (
    COLUMNS,
    KERNELS,
    PLANNING_COLUMNS,
    TASK_DEFAULTS,
    agreement,
    kernel_mass_matrix,
    kernel_objects,
    planning_speed,
    run,
    valuewalk_reward,
    valuewalk_task,
)
from experiments.plane_time import PLANE_TIME_COLUMNS
from inference import NUTS, PolicyWalk, Rewards


@pytest.mark.slow
def test_valuewalk_task_matches_its_specification():
    reward = valuewalk_reward(6)
    grid = reward[:36].reshape(6, 6)
    assert grid[0, 5] == 10.0 and reward[36] == 0.0
    np.testing.assert_array_equal(grid[:3, 3], -30.0)
    assert grid[3, 3] == -1.0 and (grid == -1.0).sum() == 36 - 4
    mdp, demo, options = valuewalk_task(6, seed=0)
    assert mdp.num_states == 37 and len(demo) == 50
    assert int(demo.states[0]) == 0 and 36 not in np.asarray(demo.states)
    assert options["reward_model"].param_shape == (36,)


@pytest.mark.slow
def test_benchmark_writes_csv(tmp_path):
    rows = run(
        [2],
        ["nuts", "nuts-values-nojac", "nuts-values-nojac:diagonal", "exact-values"],
        tmp_path,
        task="valuewalk",
        warmup=20,
        samples=20,
    )
    assert len(rows) == 4
    assert [r["mass_matrix"] for r in rows] == [
        "diagonal",
        "laplace",
        "diagonal",
        "dense-shrunk",  # fit's default below MIN_LAPLACE_METRIC_VALUES free values
    ]
    with open(tmp_path / "benchmark.csv") as handle:
        written = list(csv.DictReader(handle))
    assert list(written[0]) == COLUMNS
    # each kernel's own step-size target, as it ran
    assert [float(r["target_accept_prob"]) for r in written] == [
        KERNELS[r["kernel"]][0].target_accept_prob for r in written
    ]
    assert {r["kernel"] for r in written} == {"nuts", "nuts-values-nojac", "exact-values"}
    # the leapfrog step's timing: the refractive row only
    assert all(r[c] == "" for r in written[:3] for c in PLANE_TIME_COLUMNS)
    assert float(written[3]["leaf_time_us"]) > 0
    assert float(written[3]["plane_time_fraction"]) < 1
    with pytest.raises(ValueError, match="unknown metric"):
        run([2], ["nuts:full"], tmp_path, task="valuewalk")
    assert all(float(r["peak_memory_mb"]) > 0 and float(r["wall_s"]) > 0 for r in written)
    # each row's process compiles its fit: part of the wall time, and the rest per ESS
    for r in written:
        wall, compiling = float(r["wall_s"]), float(r["compile_s"])
        assert 0 < compiling < wall
        assert float(r["s_per_ess_without_compile"]) == pytest.approx(
            (wall - compiling) / float(r["min_ess"])
        )
    assert (tmp_path / "benchmark.md").read_text().startswith("| task | states | kernel")


def test_metric_per_kernel_and_size():
    """The task default switches value space to diagonal above its Laplace limit (and
    where the kernel takes no Laplace metric); an explicit metric a kernel cannot use
    is an error, never a quiet swap."""
    default = TASK_DEFAULTS["valuewalk"]["mass_matrix"]
    assert kernel_mass_matrix("nuts-values-nojac", default, 144) == "laplace"
    assert kernel_mass_matrix("nuts-values-nojac", default, 1024) == "diagonal"
    assert kernel_mass_matrix("nuts", default, 144) == "diagonal"
    assert kernel_mass_matrix("nuts-values-nojac", "laplace", 1024) == "laplace"
    assert kernel_mass_matrix("mh-values", default, 10) == "diagonal"
    assert kernel_mass_matrix("map-values", default, 10) == "none"
    with pytest.raises(ValueError, match="dense Hessian"):
        kernel_mass_matrix("nuts-values-nojac", "laplace", 10_000)
    with pytest.raises(ValueError, match="mh-values does not take the laplace metric"):
        kernel_mass_matrix("mh-values", "laplace", 10)
    # the exact kernel's own default, which NUTS cannot run
    assert kernel_mass_matrix("exact-values", default, 144) == "laplace-adapted"
    # from fit's size for it, the averaged metric of fit's default route; diagonal where
    # no dense Hessian is formed; below fit's size for a Laplace metric, its dense one
    # shrunk over the warm-up windows
    from inference.fit import MIN_AVERAGED_METRIC_VALUES, MIN_LAPLACE_METRIC_VALUES
    from inference.tuning.laplace import MAX_DIMENSION

    small = kernel_mass_matrix("exact-values", default, MIN_LAPLACE_METRIC_VALUES - 1)
    assert small == "dense-shrunk"
    assert kernel_mass_matrix("exact-values", default, MIN_LAPLACE_METRIC_VALUES) == (
        "laplace-adapted"
    )
    assert kernel_mass_matrix("nuts-values", default, 10) == "laplace"

    below = kernel_mass_matrix("exact-values", default, MIN_AVERAGED_METRIC_VALUES - 1)
    assert below == "laplace-adapted"
    at = kernel_mass_matrix("exact-values", default, MIN_AVERAGED_METRIC_VALUES)
    assert at == "laplace-averaged"
    assert kernel_mass_matrix("exact-values", default, MAX_DIMENSION + 1) == "diagonal"
    assert kernel_mass_matrix("nuts-values", default, 144) == "laplace"
    # under the goal task's box, fit's default route's metric for the exact kernel only
    boxed = TASK_DEFAULTS["goal"]["mass_matrix"]
    assert kernel_mass_matrix("exact-values", boxed, 144) == "dense-shrunk"
    assert kernel_mass_matrix("exact-values", boxed, MAX_DIMENSION) == "dense-shrunk"
    assert kernel_mass_matrix("exact-values", boxed, MAX_DIMENSION + 1) == "diagonal"
    assert kernel_mass_matrix("nuts-values", boxed, 144) == "diagonal"
    with pytest.raises(ValueError, match="nuts-values does not take the dense-shrunk"):
        kernel_mass_matrix("nuts-values", "dense-shrunk", 10)
    with pytest.raises(ValueError, match="nuts-values does not take the laplace-adapted"):
        kernel_mass_matrix("nuts-values", "laplace-adapted", 10)


def test_target_accept_prob_replaces_the_kernels_own(tmp_path):
    """``target_accept_prob`` reaches the kernel object; a kernel without a step-size
    target, or a value outside (0, 1), is refused before any row runs."""
    default = KERNELS["exact-values"][0].target_accept_prob
    assert kernel_objects("exact-values", 1.0)[0].target_accept_prob == default
    assert kernel_objects("exact-values", 1.0, 0.7)[0].target_accept_prob == 0.7
    assert kernel_objects("mh", 1.0, 0.3)[0].target_accept_prob == 0.3
    assert KERNELS["exact-values"][0].target_accept_prob == default  # not changed in place
    with pytest.raises(ValueError, match="policywalk has none"):
        kernel_objects("policywalk", 0.1, 0.7)
    with pytest.raises(ValueError, match="map-values has none"):
        run([2], ["nuts", "map-values"], tmp_path, task="valuewalk", target_accept_prob=0.7)
    with pytest.raises(ValueError, match=r"target_accept_prob must be in \(0, 1\)"):
        run([2], ["nuts"], tmp_path, task="valuewalk", target_accept_prob=1.0)
    assert not (tmp_path / "benchmark.csv").exists()


@pytest.mark.slow
def test_benchmark_starts_chains_at_the_map(tmp_path):
    """``start="map"``: recorded per row; Laplace rows keep their own start."""
    rows = run(
        [2],
        ["map-values", "nuts-values-nojac:diagonal", "nuts-values-nojac"],
        tmp_path,
        task="valuewalk",
        warmup=20,
        samples=20,
        start="map",
    )
    assert [r["start"] for r in rows] == ["none", "map", "laplace"]
    assert rows[0]["min_ess"] == "" and float(rows[0]["wall_s"]) > 0
    with pytest.raises(ValueError, match="start must be one of"):
        run([2], ["nuts"], tmp_path, task="valuewalk", start="mode")


def test_agreement_compares_kernels_with_the_same_target():
    def row(kernel, mean, rhat=1.0, ess=100.0):
        moments = {"mean": np.asarray(mean), "sd": np.ones(2), "mcse": np.full(2, 0.1)}
        return {
            "task": "valuewalk",
            "states": 5,
            "kernel": kernel,
            "mass_matrix": "diagonal",
            "max_rhat": rhat,
            "min_ess": ess,
            "moments": moments,
        }

    rows = [
        row("nuts", [0.0, 0.0], ess=500.0),
        row("nuts-values", [0.0, 0.5], rhat=1.5),  # 0.5 / hypot(0.1, 0.1) = 3.54
        row("nuts-values-nojac", [3.0, 3.0]),  # alone with its target: nothing to compare
        {"task": "valuewalk", "states": 5, "kernel": "policywalk"},  # skipped row
    ]
    (result,) = agreement(rows)
    assert result["kernel"] == "nuts-values:diagonal"
    assert result["reference"] == "nuts:diagonal"
    assert result["posterior"] == "exact"
    np.testing.assert_allclose(result["max_z_mean"], 0.5 / np.hypot(0.1, 0.1))
    assert result["max_sd_ratio_error"] == 0.0


def test_no_jacobian_kernel_on_rewards():
    """``nuts-nojac``: reward-space NUTS on the no-Jacobian posterior, compared with
    the value-space chains of that posterior."""
    kernel, parameterisation = kernel_objects("nuts-nojac", 0.1)
    assert (kernel, parameterisation) == (NUTS(), Rewards(posterior="valuewalk"))
    assert kernel_objects("policywalk", 0.5)[0] == PolicyWalk(step_size=0.5)
    assert set(KERNELS) >= {"nuts", "mh", "policywalk", "map", "nuts-values-nojac"}
    default = TASK_DEFAULTS["valuewalk"]["mass_matrix"]
    assert kernel_mass_matrix("nuts-nojac", default, 144) == "diagonal"
    rows = [
        {
            "task": "valuewalk",
            "states": 5,
            "kernel": kernel,
            "mass_matrix": "diagonal",
            "max_rhat": 1.0,
            "min_ess": ess,
            "moments": {"mean": np.zeros(2), "sd": np.ones(2), "mcse": np.full(2, 0.1)},
        }
        for kernel, ess in (("nuts-nojac", 100.0), ("nuts-values-nojac", 500.0))
    ]
    (result,) = agreement(rows)
    assert (result["kernel"], result["posterior"]) == ("nuts-nojac:diagonal", "no-jacobian")


def test_planning_row_counts_warm_start_sweeps():
    """From the values of a nearby reward value iteration needs fewer sweeps than
    from zero (the same count if ``values_init`` were ignored)."""
    from models.worlds.gridworld import gridworld

    row = planning_speed(gridworld(3, sparse=True, discount=0.9))
    assert set(PLANNING_COLUMNS) <= set(row)
    assert 0 < row["sweeps_warm"] < row["sweeps_from_zero"]


def test_a_row_process_reports_its_own_peak_memory_not_its_parents():
    """A spawned process's ru_maxrss starts at its parent's size on Linux: not the row's."""
    import multiprocessing

    from experiments import benchmark
    from experiments.fit_loop import resident_mb

    parent = np.ones(50_000_000)  # 400 MB more resident in this process than in the child
    context = multiprocessing.get_context("spawn")
    with context.Pool(1) as pool:
        child = pool.apply(benchmark._peak_memory_mb)
    assert parent.sum() > 0 and 0 < child < resident_mb() - 300
