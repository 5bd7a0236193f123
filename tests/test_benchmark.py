"""The benchmark writes the columns it promises (tiny settings; no timing is asserted)."""

import csv

import numpy as np
import numpyro.distributions as dist
import pytest

from experiments.benchmark import (
    COLUMNS,
    KERNELS,
    METRICS,
    PLANNING_COLUMNS,
    TASK_DEFAULTS,
    WARM_START_COLUMNS,
    WARM_START_KERNELS,
    agreement,
    features_task,
    kernel_mass_matrix,
    kernel_method,
    kernel_objects,
    parse_kernel,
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


def test_features_task_matches_its_specification():
    mdp, demo, options = features_task(4, seed=0)
    features = options["reward_model"].features
    assert mdp.num_states == 16 and float(mdp.discount) == pytest.approx(0.95)
    assert features.shape == (16, 6) and set(np.unique(features)) <= {0.0, 1.0}
    np.testing.assert_array_equal(features[:, -1], np.arange(16) == 3)  # the goal, top right
    assert len(demo) == 200 and options["eta"] == 5.0
    again = features_task(4, seed=0)[1]
    np.testing.assert_array_equal(demo.actions, again.actions)  # seeded


def test_the_features_benchmark_ends_with_fits_default_route():
    """Its last row runs what fit runs for the task by default: kernel, metric, planning."""
    from inference.fit import default_choice, default_planning, make_problem

    mdp, _, options = features_task(17, seed=0)  # above the dense adjoint's 256 states
    problem = make_problem(mdp, **options)
    route = default_choice(problem, TASK_DEFAULTS["features"]["warmup"])
    kernel, metric = parse_kernel(TASK_DEFAULTS["features"]["methods"][-1])
    assert KERNELS[kernel] == route[:2]
    mass_matrix = kernel_mass_matrix(kernel, metric, problem, TASK_DEFAULTS["features"]["warmup"])
    assert METRICS[mass_matrix] == route.metric
    planning = dict(default_planning(problem, route)._planning)
    assert {k: planning[k] for k in WARM_START_KERNELS[kernel]} == WARM_START_KERNELS[kernel]


@pytest.mark.slow  # five fresh processes, one per row
def test_features_benchmark_puts_cold_and_warm_rows_side_by_side(tmp_path):
    rows = run([3], None, tmp_path, task="features", warmup=20, samples=20, quiet=True)
    methods = TASK_DEFAULTS["features"]["methods"]
    assert [r["kernel"] for r in rows] == [parse_kernel(spec)[0] for spec in methods]
    assert [r["warm_start"] for r in rows] == ["zeros", "reference"] + ["tangent"] * 3
    assert [r["adjoint"] for r in rows] == ["auto", "auto", "auto", "bicgstab", "bicgstab"]
    # the last row is fit's default route: its metric too
    assert [r["mass_matrix"] for r in rows] == ["diagonal"] * 4 + ["dense"]
    assert all(r["method"] == "nuts" for r in rows)
    for row in rows:
        assert all(row[c] != "" for c in WARM_START_COLUMNS)
        assert row["sweeps_per_gradient"] > 0 and row["draw_gradient_s"] > 0
    assert rows[2]["sweeps_per_gradient"] < rows[0]["sweeps_per_gradient"]
    with open(tmp_path / "benchmark.csv") as handle:
        assert list(next(csv.DictReader(handle))) == COLUMNS


@pytest.mark.slow
def test_benchmark_writes_csv(tmp_path):
    rows = run(
        [2],
        ["nuts", "nuts-values-valuewalk", "nuts-values-valuewalk:diagonal", "refractive-nuts"],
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
    assert {r["kernel"] for r in written} == {"nuts", "nuts-values-valuewalk", "refractive-nuts"}
    assert [r["method"] for r in written] == ["nuts", "nuts", "nuts", "refractive-nuts"]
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


def _problem(free_values: int, prior):
    """A gridworld problem with ``free_values`` values to sample (the first states fixed)."""
    import math

    from models.birl import BIRLProblem
    from models.rewards import PartialStateReward
    from models.worlds.gridworld import gridworld

    side = math.isqrt(free_values - 1) + 1
    states = side * side
    fixed = {state: 0.0 for state in range(states - free_values)}
    model = PartialStateReward(states, fixed) if fixed else None
    mdp = gridworld(side, sparse=True, discount=0.9)
    return BIRLProblem(mdp, prior, eta=1.0, reward_model=model)


def test_metric_per_kernel_and_size():
    """The task default switches value space to diagonal above its Laplace limit (and
    where the kernel takes no Laplace metric); the exact kernel's default is fit's
    default route's metric (inference.fit.default_metric) for the problem and the
    warm-up, diagonal above the Laplace size limit; an explicit metric a kernel cannot
    use is an error, never a quiet swap, and one too large for the problem is fit's."""
    from experiments.benchmark import metric_name, parse_kernel
    from inference import Laplace, Values
    from inference.fit import (
        MIN_AVERAGED_METRIC_VALUES,
        MIN_LAPLACE_METRIC_VALUES,
        default_metric,
        plan_chains,
    )
    from inference.tuning.laplace import MAX_DIMENSION
    from models.priors import uniform_box

    normal, box = dist.Normal(0.0, 10.0), uniform_box(-1.0, 1.0)
    default = TASK_DEFAULTS["valuewalk"]["mass_matrix"]
    warmup = TASK_DEFAULTS["valuewalk"]["warmup"]

    def metric(kernel, mass_matrix, free_values, prior=normal, num_warmup=warmup):
        return kernel_mass_matrix(kernel, mass_matrix, _problem(free_values, prior), num_warmup)

    assert metric("nuts-values-valuewalk", default, 144) == "laplace"
    assert metric("nuts-values-valuewalk", default, 1024) == "diagonal"
    assert metric("nuts", default, 144) == "diagonal"
    assert metric("nuts-values-valuewalk", "laplace", 1024) == "laplace"
    assert metric("mh-values", default, 10) == "diagonal"
    assert metric("map-values", default, 10) == "none"
    assert metric("nuts-values", default, 10) == "laplace"
    assert metric("nuts-values", default, 144) == "laplace"
    with pytest.raises(ValueError, match="mh-values does not take the laplace metric"):
        metric("mh-values", "laplace", 10)
    with pytest.raises(ValueError, match="nuts-values does not take the dense-shrunk"):
        metric("nuts-values", "dense-shrunk", 10)
    with pytest.raises(ValueError, match="nuts-values does not take the laplace-adapted"):
        metric("nuts-values", "laplace-adapted", 10)
    with pytest.raises(ValueError, match="nuts-values does not take the laplace-adapted"):
        parse_kernel("nuts-values:laplace-adapted")
    with pytest.raises(ValueError, match="policywalk takes no metric"):
        parse_kernel("policywalk:diagonal")
    assert parse_kernel("refractive-nuts:laplace-averaged") == (
        "refractive-nuts",
        "laplace-averaged",
    )
    # an explicit Laplace metric too large for the problem: fit refuses it
    with pytest.raises(ValueError, match="dense 4097 x 4097 Hessian"):
        plan_chains(_problem(MAX_DIMENSION + 1, normal), NUTS(), Values(), metric=Laplace())

    # the exact kernel, under the Normal prior and the box, with the task's warm-up and
    # one too short for an adaptation window: fit's metric, as fit names it
    sizes = (
        10,
        MIN_LAPLACE_METRIC_VALUES - 1,
        MIN_LAPLACE_METRIC_VALUES,
        MIN_AVERAGED_METRIC_VALUES - 1,
        MIN_AVERAGED_METRIC_VALUES,
        MAX_DIMENSION,
    )
    for prior, mass_matrix in ((normal, default), (box, TASK_DEFAULTS["goal"]["mass_matrix"])):
        for num_warmup in (warmup, 10):
            for free_values in sizes:
                problem = _problem(free_values, prior)
                fits = metric_name(default_metric(problem, num_warmup))
                mine = kernel_mass_matrix("refractive-nuts", mass_matrix, problem, num_warmup)
                assert mine == fits, (prior, num_warmup, free_values)
            # no dense Hessian or adapted dense metric beyond the Laplace size limit
            above = metric("refractive-nuts", mass_matrix, MAX_DIMENSION + 1, prior, num_warmup)
            assert above == "diagonal"
    # what fit decides, by size, with the task's warm-up
    assert metric("refractive-nuts", default, MIN_LAPLACE_METRIC_VALUES - 1) == "dense-shrunk"
    assert metric("refractive-nuts", default, MIN_LAPLACE_METRIC_VALUES) == "laplace-adapted"
    assert metric("refractive-nuts", default, MIN_AVERAGED_METRIC_VALUES - 1) == "laplace-adapted"
    assert metric("refractive-nuts", default, MIN_AVERAGED_METRIC_VALUES) == "laplace-averaged"
    assert metric("refractive-nuts", default, MIN_LAPLACE_METRIC_VALUES - 1, num_warmup=10) == (
        "laplace"
    )
    boxed = TASK_DEFAULTS["goal"]["mass_matrix"]
    assert metric("refractive-nuts", boxed, 144, box) == "dense-shrunk"
    assert metric("refractive-nuts", boxed, 144, box, num_warmup=10) == "diagonal"
    assert metric("nuts-values", boxed, 144, box) == "diagonal"


def test_target_accept_prob_replaces_the_kernels_own(tmp_path):
    """``target_accept_prob`` reaches the kernel object; a kernel without a step-size
    target, or a value outside (0, 1), is refused before any row runs."""
    default = KERNELS["refractive-nuts"][0].target_accept_prob
    assert kernel_objects("refractive-nuts", 1.0)[0].target_accept_prob == default
    assert kernel_objects("refractive-nuts", 1.0, 0.7)[0].target_accept_prob == 0.7
    assert kernel_objects("mh", 1.0, 0.3)[0].target_accept_prob == 0.3
    assert KERNELS["refractive-nuts"][0].target_accept_prob == default  # not changed in place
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
        ["map-values", "nuts-values-valuewalk:diagonal", "nuts-values-valuewalk"],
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
        row("nuts-values-valuewalk", [3.0, 3.0]),  # alone with its target: nothing to compare
        {"task": "valuewalk", "states": 5, "kernel": "policywalk"},  # skipped row
    ]
    (result,) = agreement(rows)
    assert result["kernel"] == "nuts-values:diagonal"
    assert result["reference"] == "nuts:diagonal"
    assert result["posterior"] == "stated"
    np.testing.assert_allclose(result["max_z_mean"], 0.5 / np.hypot(0.1, 0.1))
    assert result["max_sd_ratio_error"] == 0.0


def test_valuewalk_kernel_on_rewards():
    """``nuts-valuewalk``: reward-space NUTS on ValueWalk's posterior, compared with
    the value-space chains of that posterior."""
    kernel, parameterisation = kernel_objects("nuts-valuewalk", 0.1)
    assert (kernel, parameterisation) == (NUTS(), Rewards(posterior="valuewalk"))
    assert kernel_objects("policywalk", 0.5)[0] == PolicyWalk(step_size=0.5)
    # the method column: the sampler, whatever the space and the posterior
    methods = {name: kernel_method(name) for name in ("nuts-valuewalk", "mh-values-valuewalk")}
    assert methods == {"nuts-valuewalk": "nuts", "mh-values-valuewalk": "mh"}
    assert kernel_method("refractive-nuts") == "refractive-nuts"
    assert set(KERNELS) >= {"nuts", "mh", "policywalk", "map", "nuts-values-valuewalk"}
    default = TASK_DEFAULTS["valuewalk"]["mass_matrix"]
    problem = _problem(144, dist.Normal(0.0, 10.0))
    assert kernel_mass_matrix("nuts-valuewalk", default, problem, 100) == "diagonal"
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
        for kernel, ess in (("nuts-valuewalk", 100.0), ("nuts-values-valuewalk", 500.0))
    ]
    (result,) = agreement(rows)
    assert (result["kernel"], result["posterior"]) == ("nuts-valuewalk:diagonal", "valuewalk")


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
