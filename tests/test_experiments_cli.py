"""``python -m experiments``: names, outputs, report.md, interrupting and resuming."""

import json
import os
import subprocess
import sys
from pathlib import Path

import arviz as az
import pytest

import experiments.__main__ as cli
from experiments import recognition_errors
from experiments.files import atomic_write_netcdf
from experiments.registry import REGISTRY
from experiments.settings import SamplerSettings

ROOT = Path(__file__).resolve().parents[1]

# Tiny sizes: every piece runs, in seconds
TINY = {
    "light-box": {"num_warmup": 60, "num_samples": 60, "num_chains": 2, "runs": 20},
    "fit-weights": {"num_warmup": 60, "num_samples": 60, "num_learners": 20},
    "table1": {},
    "recognition-errors": {"trials": 2},
    "benchmark": {"sizes": [2], "methods": ["nuts"], "warmup": 20, "samples": 20},
    "calibration": {
        "num_simulations": 8,
        "num_ranks": 9,
        "num_warmup": 20,
        "num_samples": 20,
        "samplers": ["mh"],
    },
    "active-learning": {"runs": 2, "budget": 1, "num_draws": 4},
    "sensitivity": {"num_warmup": 40, "num_samples": 60, "num_chains": 2},
    "jacobian": {"size": 2, "num_warmup": 20, "num_samples": 40},
    "participants-sbc": {
        "num_simulations": 3,
        "num_warmup": 20,
        "num_samples": 20,
        "num_participants": 3,
        "num_blocks": 2,
        "num_trials": 6,
    },
    "human-imitation": {
        "num_warmup": 20,
        "num_samples": 20,
        "num_replications": 5,
        "recovery_datasets": 1,
        "model_recovery_datasets": 0,
        "recovery_warmup": 20,
        "recovery_samples": 20,
        "max_participants": 3,
        "learners": ["private", "goal_inference"],
    },
}


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(cli.SIZES, "quick", TINY)


def _run(out, *args):
    return cli.main([*args, "--out", str(out), "--quick", "--quiet"])


def _leftovers(out: Path) -> list[str]:
    """Temporary files or staging folders a run should never leave behind."""
    return [str(p) for p in out.rglob("*") if p.name.endswith(".tmp") or ".stage" in p.name]


def _mtimes(out: Path, outputs) -> dict:
    return {name: (out / name).stat().st_mtime_ns for name in outputs}


# -- the command line --------------------------------------------------------------------------


def test_unknown_experiment_names_the_valid_ones(tmp_path):
    with pytest.raises(ValueError, match="light-box, fit-weights, table1, recognition-errors"):
        cli.main(["light_box", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="seed"):
        cli.main(["table1", "--seed", "-1", "--out", str(tmp_path)])
    assert not tmp_path.joinpath(".done.json").exists()


def test_benchmark_options_that_do_not_apply_raise(tmp_path):
    """A gridworld option with the fit loop, or a benchmark option without the benchmark."""
    with pytest.raises(ValueError, match="--target-accept-prob applies to the gridworld tasks"):
        cli.main(["benchmark", "--task", "fit-loop", "--target-accept-prob", "0.7"])
    with pytest.raises(ValueError, match="--warmup applies to the gridworld tasks"):
        cli.main(["benchmark", "--task", "fit-loop", "--warmup", "10", "--fits", "2"])
    with pytest.raises(ValueError, match="--target-accept-prob applies to the benchmark only"):
        cli.main(["table1", "--target-accept-prob", "0.7", "--out", str(tmp_path)])
    assert not tmp_path.joinpath(".done.json").exists()


@pytest.mark.slow
def test_module_command_reports_a_bad_name_without_a_traceback(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "experiments", "figure2", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
    )
    assert done.returncode == 2
    assert "unknown experiment 'figure2'" in done.stderr and "benchmark" in done.stderr
    assert "Traceback" not in done.stderr


def test_pieces_and_what_they_need():
    pieces = cli.pieces(cli.SIZES["quick"])
    names = [p.name for p in pieces]
    assert {p.experiment for p in pieces} == set(cli.EXPERIMENTS)
    for piece in pieces:  # dependencies come first
        assert all(names.index(d) < names.index(piece.name) for d in piece.after)
    selected = [p.name for p in cli.select(pieces, ["fit-weights"])]
    assert selected == ["light-box/posteriors", "fit-weights/fit"]
    assert cli._dependents(pieces, "light-box/posteriors") == {
        "light-box/figure",
        "fit-weights/fit",
    }
    quick, full = cli.SIZES["quick"], cli.SIZES["full"]
    assert quick["light-box"]["runs"] < full["light-box"]["runs"] == 2000
    assert quick["recognition-errors"]["trials"] < full["recognition-errors"]["trials"] == 100
    assert quick["benchmark"]["sizes"] == [3, 6]
    assert quick["active-learning"]["runs"] < full["active-learning"]["runs"] == 50
    assert quick["sensitivity"]["num_samples"] < full["sensitivity"]["num_samples"]
    assert [p.name for p in cli.select(pieces, ["sensitivity"])] == [
        "sensitivity/gridworld",
        "sensitivity/light-box",
    ]


def test_the_registry_is_the_one_list_of_experiments(capsys):
    """Names, sizes, pieces, report sections and help come from the entries alone."""
    assert cli.EXPERIMENTS == tuple(e.name for e in REGISTRY)
    assert set(cli.SIZES["full"]) == set(cli.SIZES["quick"]) == set(cli.EXPERIMENTS)
    for entry in REGISTRY:
        assert cli.SIZES["quick"][entry.name] == entry.quick
        assert {p.experiment for p in entry.pieces(cli.SIZES["quick"])} == {entry.name}
        lines = entry.section(Path("nowhere"), {})
        assert f"python -m experiments {entry.name} " in "\n".join(lines)
        # every config that fits by MCMC names its sizes as the others do
        fields = getattr(entry.config, "__dataclass_fields__", {})
        if "num_warmup" in fields:
            assert issubclass(entry.config, SamplerSettings), entry.name
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    help_text = capsys.readouterr().out
    assert all(f"  {e.name} " in help_text and e.summary in help_text for e in REGISTRY)


def test_readme_first_command_is_the_quick_experiments_and_ci_runs_both():
    readme = (ROOT / "README.md").read_text()
    block = readme.split("```bash\n", 1)[1].split("```", 1)[0].strip().splitlines()
    assert len(block) == 2
    assert block[0].startswith("python3 -m venv .venv && .venv/bin/pip install")
    assert block[0].endswith(".venv/bin/python -m experiments all --quick --out results")
    ci = (ROOT / ".ci/run").read_text().splitlines()
    assert block[0] in ci and block[1] in ci
    assert ".venv/bin/ruff check ." in ci


# -- running, interrupting, resuming --------------------------------------------------------


@pytest.mark.slow
def test_interrupted_run_keeps_finished_pieces_and_resume_finishes(tmp_path, tiny, monkeypatch):
    out = tmp_path / "results"
    real = recognition_errors.run

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # Ctrl-C in the middle of the second piece

    monkeypatch.setattr(recognition_errors, "run", interrupted)
    (out / "table1").mkdir(parents=True)
    (out / "table1" / ".table1.csv.abc123.tmp").write_text("half a file from a killed run")
    with pytest.raises(KeyboardInterrupt):
        _run(out, "table1", "recognition-errors")
    manifest = cli.load_manifest(out)
    assert list(manifest) == ["table1/table"]
    assert manifest["table1/table"]["seed"] == 0
    assert not (out / "recognition-errors").exists() or not any(
        (out / "recognition-errors").iterdir()
    )
    assert _leftovers(out) == []  # the stale temporary file is gone too
    report = (out / "report.md").read_text()
    assert "| (∅, Ball) | TcR | TcR | — | TcR |" in report
    assert "Not run yet: `python -m experiments recognition-errors" in report

    monkeypatch.setattr(recognition_errors, "run", real)
    before = _mtimes(out, manifest["table1/table"]["outputs"])
    manifest = _run(out, "table1", "recognition-errors", "--resume")
    assert _mtimes(out, manifest["table1/table"]["outputs"]) == before  # not recomputed
    assert set(manifest) == {"table1/table", "recognition-errors/figure"}
    assert (out / "recognition-errors/recognition_errors.png").read_bytes()[:4] == b"\x89PNG"

    # another seed is another result: --resume recomputes it
    manifest = cli.main(
        ["table1", "--out", str(out), "--quick", "--quiet", "--resume", "--seed", "3"]
    )
    assert manifest["table1/table"]["seed"] == 3
    assert _mtimes(out, manifest["table1/table"]["outputs"]) != before


@pytest.mark.slow
def test_all_resumes_after_one_experiment_and_writes_everything(tmp_path, tiny):
    out = tmp_path / "results"
    first = _run(out, "table1")
    table1 = first["table1/table"]
    before = _mtimes(out, table1["outputs"])

    manifest = _run(out, "all", "--resume")
    assert manifest["table1/table"] == table1  # finished before: skipped
    assert _mtimes(out, table1["outputs"]) == before
    expected = {p.name for p in cli.pieces(TINY)}
    assert set(manifest) == expected
    for record in manifest.values():
        for name in record["outputs"]:
            path = out / name
            assert path.is_file() and path.stat().st_size > 0, name
            if name.endswith(".png"):
                assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _leftovers(out) == []
    on_disk = json.loads((out / cli.MANIFEST).read_text())["pieces"]
    assert on_disk == manifest

    # the posteriors are ArviZ DataTrees with the groups LOO needs
    tree = az.from_netcdf(out / "light-box/posterior_restricted.nc")
    assert {"posterior", "log_likelihood", "sample_stats"} <= set(tree.children)
    assert tree["posterior"]["reward"].shape == (2, 60, 3)
    weights = az.from_netcdf(out / "fit-weights/fit_weights_posterior.nc")
    assert weights["posterior"]["lambda"].shape == (2, 60, 3)

    # the benchmark's agreement table comes through the pieces too (one kernel here:
    # no pairs, only the header)
    agreement = (out / "benchmark/agreement.csv").read_text()
    assert agreement.startswith("task,states,posterior,kernel,reference,max_z_mean")

    report = (out / "report.md").read_text()
    for image in (
        "light-box/light_box.png",
        "fit-weights/fit_weights.png",
        "recognition-errors/recognition_errors.png",
        "benchmark/benchmark.png",
        "calibration/ecdf_mh.png",
        "active-learning/active_learning.png",
        "sensitivity/gridworld_ppc.png",
        "sensitivity/gridworld_loo_pit.png",
        "sensitivity/light-box_psense.png",
        "jacobian/jacobian.png",
        "participants-sbc/ecdf_goal_inference.png",
        "human-imitation/learning_curves.png",
        "human-imitation/recovery.png",
    ):
        assert f"]({image})" in report
    assert report.count("**Paper:**") == 10 and "Not run yet" not in report
    assert "**Published** (Najar et al. 2020" in report
    assert "**Here** (8 simulations per sampler" in report
    assert "| light-box | uniform | 3 | 0 |" in report  # a flat prior: no prior sensitivity
    assert "15 of 15 states for Demo 1" in report

    # everything finished: a second resume recomputes nothing
    again = _run(out, "all", "--resume")
    assert again == manifest

    # without --resume the named experiment is recomputed, but the light box's
    # posteriors it reads are reused (and so the light-box figure stays valid)
    weights_outputs = manifest["fit-weights/fit"]["outputs"]
    before = _mtimes(out, weights_outputs)
    again = _run(out, "fit-weights")
    assert again["light-box/posteriors"] == manifest["light-box/posteriors"]
    assert again["light-box/figure"] == manifest["light-box/figure"]
    assert all(a != b for a, b in zip(_mtimes(out, weights_outputs).values(), before.values()))


def test_a_failed_netcdf_write_leaves_nothing(tmp_path):
    class Broken:
        def to_netcdf(self, path):
            Path(path).write_bytes(b"half")
            raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write_netcdf(tmp_path / "posterior.nc", Broken())
    assert list(tmp_path.iterdir()) == []
