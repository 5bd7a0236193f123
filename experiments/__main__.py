"""Run the experiments: ``python -m experiments NAME [NAME ...] [options]``.

Names: ``light-box`` (Fig. 2), ``fit-weights`` (lambda fitted to infant data),
``table1`` (Table 1), ``recognition-errors`` (Fig. 5), ``benchmark`` (sampler
speed), ``calibration`` (simulation-based calibration of every sampler),
``sensitivity`` (priors and ``eta`` compared: power-scaling, PSIS-LOO, predictive
checks), ``active-learning`` (a learner that asks the demonstrator), ``jacobian`` (the
stated value-space posterior next to ValueWalk's, which drops the Jacobian), or ``all``.
Options:

``--out DIR``   where everything goes (default ``results``): one folder per experiment
                and ``DIR/report.md``, an index of every figure and table.
``--seed S``    master seed (default 0); every random result derives from it.
``--quick``     small settings for a first look (:data:`SIZES`); a few minutes for ``all``
                on 2 CPU cores.
``--resume``    skip the pieces already finished with the same seed and sizes.
``--quiet``     no progress bar and no per-piece lines.
``--compilation-cache DIR``  keep the compiled fits in DIR, so that the next command
                loads them instead of compiling (the benchmark's rows then count what
                they loaded; :mod:`inference.compilation_cache`).

Pieces and resuming
-------------------
Each experiment is a few *pieces* (the light box's posteriors, then its figure;
one piece per benchmark size, then the benchmark table; ...). Every file a piece
writes is written atomically (a temporary file beside it, then a rename), and
after the piece the manifest ``DIR/.done.json`` records it as finished, with its
seed, its sizes and its outputs (also written atomically). An interrupted run
therefore leaves only whole files, and ``--resume`` continues with the first
piece not recorded as finished (with the same seed and sizes) or whose outputs
are gone. A piece that runs again drops the record of every piece that depends on
it, so nothing stale is kept. Temporary files of a killed run are removed at the
next start. Do not run two commands into the same ``DIR`` at once.

A piece may need another experiment's piece: ``fit-weights`` uses the light box's
BIRL posteriors, so ``python -m experiments fit-weights`` reuses
``light-box/posterior_*.nc`` when they are finished with the same seed and sizes,
and computes them otherwise (without ``--resume`` only the named experiments'
own pieces are recomputed). Either way the fit reads them from those files and gets
them as an argument (:func:`experiments.fit_weights.run`); nothing is shared in memory.

Each experiment module has ``run(config) -> result`` and ``write(result, out_dir)``;
the pieces below call them with the sizes of :data:`SIZES`.

Outputs (``DIR/<experiment>/``): figures as PNG, tables as CSV (and markdown),
posteriors as netCDF (ArviZ ``DataTree``; read with ``arviz.from_netcdf``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

__all__ = ["EXPERIMENTS", "SIZES", "MANIFEST", "Piece", "pieces", "load_manifest", "main"]

EXPERIMENTS = (
    "light-box",
    "fit-weights",
    "table1",
    "recognition-errors",
    "benchmark",
    "calibration",
    "active-learning",
    "sensitivity",
    "jacobian",
)
MANIFEST = ".done.json"

SIZES = {
    "full": {
        "light-box": {"num_warmup": 500, "num_samples": 1000, "num_chains": 2, "runs": 2000},
        "fit-weights": {"num_warmup": 1000, "num_samples": 2000, "num_learners": 1000},
        "table1": {},
        "recognition-errors": {"trials": 100},
        "benchmark": {
            "sizes": [3, 6, 12, 32],
            "methods": ["nuts", "mh", "policywalk"],
            "warmup": 500,
            "samples": 1000,
        },
        "calibration": {
            "num_simulations": 200,
            "num_ranks": 99,
            "num_warmup": 300,
            "num_samples": 500,
        },
        "active-learning": {"runs": 50, "budget": 20, "num_draws": 64},
        "sensitivity": {"num_warmup": 500, "num_samples": 1000, "num_chains": 2},
        "jacobian": {"size": 6, "num_warmup": 300, "num_samples": 1000},
    },
    "quick": {
        "light-box": {"num_warmup": 300, "num_samples": 500, "num_chains": 2, "runs": 200},
        "fit-weights": {"num_warmup": 300, "num_samples": 500, "num_learners": 300},
        "table1": {},
        "recognition-errors": {"trials": 10},
        "benchmark": {
            "sizes": [3, 6],
            "methods": ["nuts", "mh", "policywalk"],
            "warmup": 200,
            "samples": 300,
        },
        "calibration": {
            "num_simulations": 40,
            "num_ranks": 19,
            "num_warmup": 100,
            "num_samples": 100,
        },
        "active-learning": {"runs": 4, "budget": 10, "num_draws": 16},
        "sensitivity": {"num_warmup": 150, "num_samples": 250, "num_chains": 2},
        "jacobian": {"size": 3, "num_warmup": 200, "num_samples": 500},
    },
}
"""Sizes per experiment. Quick keeps every ``lambda`` (11 per panel) and every error
rate (11), with fewer runs, trials and draws; the full sizes are the paper's."""


@dataclass(frozen=True)
class Run:
    """What every piece of one command shares."""

    out: Path
    seed: int
    sizes: dict
    quiet: bool = True


@dataclass(frozen=True)
class Piece:
    """One resumable unit of work.

    Attributes:
        name: ``"<experiment>/<part>"``.
        outputs: the files it writes, relative to ``--out``.
        compute: ``compute(run) -> dict`` writes the outputs (each atomically) and
            returns a small JSON-able summary for the manifest.
        settings: what its result depends on besides the code (recorded; ``--resume``
            reuses a finished piece only when they match).
        after: names of the pieces whose outputs it reads.
    """

    name: str
    outputs: tuple[str, ...]
    compute: Callable[[Run], dict] = field(repr=False)
    settings: dict = field(default_factory=dict)
    after: tuple[str, ...] = ()

    @property
    def experiment(self) -> str:
        return self.name.split("/")[0]


# -- the experiments' pieces ----------------------------------------------------------------------


def _light_box_config(run: Run):
    from experiments.light_box import LightBoxConfig

    s = run.sizes["light-box"]
    return LightBoxConfig(
        num_warmup=s["num_warmup"],
        num_samples=s["num_samples"],
        num_chains=s["num_chains"],
        runs=s["runs"],
        seed=run.seed,
    )


def _posterior_path(teacher: str) -> str:
    return f"light-box/posterior_{teacher}.nc"


def _light_box_posteriors(run: Run) -> dict:
    from experiments import light_box
    from experiments.files import read_csv

    config = _light_box_config(run)
    posteriors = light_box.fit_goal_posteriors(config, light_box.fit_seed(config.seed))
    light_box.write_posteriors(posteriors, run.out / "light-box")
    rows = read_csv(run.out / "light-box/posterior_diagnostics.csv")
    return {"max_rhat": max(r["max_rhat"] for r in rows)}


def _light_box_figure(run: Run) -> dict:
    from experiments import light_box

    # the posteriors piece is finished (it comes first): its files are the input
    draws = light_box.read_reward_samples(run.out / "light-box")
    result = light_box.run(_light_box_config(run), reward_samples=draws)
    light_box.write(result, run.out / "light-box")
    return {
        f"switch_{panel}_{teacher}": light_box.switch_lambda(result.rows, panel, teacher)
        for panel in light_box.PANELS
        for teacher in light_box.TEACHERS
    }


def _fit_weights(run: Run) -> dict:
    from experiments import fit_weights, light_box

    s = run.sizes["fit-weights"]
    config = fit_weights.FitWeightsConfig(
        num_warmup=s["num_warmup"],
        num_samples=s["num_samples"],
        num_learners=s["num_learners"],
        seed=run.seed,
        learner=_light_box_config(run),
    )
    # the light box's posteriors piece is finished (it comes first): its files are the input
    draws = light_box.read_reward_samples(run.out / "light-box")
    result = fit_weights.run(config, reward_samples=draws)
    fit_weights.write(result, run.out / "fit-weights")
    return {"lambda_mean": [float(v) for v in result.samples["lambda"].mean(axis=0)]}


def _table1(run: Run) -> dict:
    from experiments import recycling

    recycling.write(recycling.run(recycling.Table1Config(seed=run.seed)), run.out / "table1")
    return {}


def _recognition_errors(run: Run) -> dict:
    from experiments import recognition_errors as fig5

    config = fig5.RecognitionErrorsConfig(
        trials=run.sizes["recognition-errors"]["trials"], seed=run.seed
    )
    result = fig5.run(config)
    fig5.write(result, run.out / "recognition-errors")
    return {
        f"error_at_{r['error_rate_fraction']:g}": round(r["mean_policy_error_percent"], 3)
        for r in result.rows
    }


def _benchmark_size(size: int) -> Callable[[Run], dict]:
    def compute(run: Run) -> dict:
        from experiments import benchmark
        from experiments.files import write_csv

        options = {k: v for k, v in run.sizes["benchmark"].items() if k not in ("sizes", "fits")}
        methods = options.pop("methods", None)
        stage = run.out / "benchmark" / f".stage-{size}"
        shutil.rmtree(stage, ignore_errors=True)
        (run.out / "benchmark/sizes").mkdir(parents=True, exist_ok=True)
        rows = benchmark.run(
            [size],
            None if methods is None else list(methods),
            stage,
            seed=run.seed,
            quiet=True,  # its own table and lines; the command says when a piece is done
            **options,
        )
        # each kernel's posterior against a reference on the same target (needs the
        # draws' moments, which the rows' CSV does not keep: written per size here)
        write_csv(stage / "agreement.csv", benchmark.agreement(rows), benchmark.AGREEMENT_COLUMNS)
        os.replace(stage / "agreement.csv", run.out / f"benchmark/sizes/{size}-agreement.csv")
        # the staged CSV is complete now; one rename puts it in place
        os.replace(stage / "benchmark.csv", run.out / f"benchmark/sizes/{size}.csv")
        shutil.rmtree(stage, ignore_errors=True)
        return {"states": rows[0]["states"]}

    return compute


def _benchmark_table(run: Run) -> dict:
    from experiments import benchmark, plots
    from experiments.files import atomic_write_text, markdown_table, read_csv, write_csv

    rows, agreeing = [], []
    for size in run.sizes["benchmark"]["sizes"]:
        rows += read_csv(run.out / f"benchmark/sizes/{size}.csv")
        agreeing += read_csv(run.out / f"benchmark/sizes/{size}-agreement.csv")
    write_csv(run.out / "benchmark/benchmark.csv", rows, benchmark.COLUMNS)
    atomic_write_text(
        run.out / "benchmark/benchmark.md", markdown_table(rows, benchmark.TABLE_COLUMNS) + "\n"
    )
    write_csv(run.out / "benchmark/agreement.csv", agreeing, benchmark.AGREEMENT_COLUMNS)
    atomic_write_text(
        run.out / "benchmark/agreement.md",
        (markdown_table(agreeing, benchmark.AGREEMENT_COLUMNS) if agreeing else "") + "\n",
    )
    plots.save_figure(plots.benchmark_figure(rows), run.out / "benchmark/benchmark.png")
    return {"rows": len(rows)}


def _fit_loop(run: Run) -> dict:
    from experiments import fit_loop

    fits = run.sizes["benchmark"].get("fits", 1000)
    rows = fit_loop.run(fit_loop.FitLoopConfig(num_fits=fits, seed=run.seed))
    fit_loop.write(rows, run.out / "benchmark")
    return {row["kernel"]: row["later_fit_median_s"] for row in rows}


def _calibration(run: Run) -> dict:
    from experiments import calibration

    sizes = dict(run.sizes["calibration"])
    if "samplers" in sizes:
        sizes["samplers"] = tuple(sizes["samplers"])
    config = calibration.CalibrationConfig(**sizes, seed=run.seed)
    result = calibration.run(config)
    calibration.write(result, run.out / "calibration")
    # the smallest p-value over components, per sampler
    return {name: round(float(min(sbc.p_values)), 4) for name, sbc in result.calibrations.items()}


ACTIVE_LEARNING_OUTPUTS = tuple(
    f"active-learning/{name}"
    for name in (
        "active_learning.csv",
        "active_learning_paired.csv",
        "active_learning_paired.md",
        "active_learning.png",
    )
)


def _active_learning(run: Run) -> dict:
    from experiments import active_learning

    s = run.sizes["active-learning"]
    config = active_learning.ActiveLearningConfig(
        runs=s["runs"], budget=s["budget"], num_draws=s["num_draws"], seed=run.seed
    )
    result = active_learning.run(config)
    active_learning.write(result, run.out / "active-learning")
    return {
        f"{row['world']}_{row['criterion']}_minus_random": round(
            row["policy_loss_difference_fraction"], 4
        )
        for row in result.paired
    }


def _sensitivity_world(world: str) -> Callable[[Run], dict]:
    def compute(run: Run) -> dict:
        from experiments import sensitivity

        config = sensitivity.SensitivityConfig(
            worlds=(world,), seed=run.seed, **run.sizes["sensitivity"]
        )
        result = sensitivity.run(config)
        sensitivity.write(result, run.out / "sensitivity")
        best = {r["comparison"]: r["model"] for r in result.loo[world] if r["rank"] == 0}
        return {f"best_{comparison}": model for comparison, model in best.items()}

    return compute


def _jacobian(run: Run) -> dict:
    from experiments import jacobian

    config = jacobian.JacobianConfig(**run.sizes["jacobian"], seed=run.seed)
    result = jacobian.run(config)
    jacobian.write(result, run.out / "jacobian")
    return {"wasserstein": round(result.summary["wasserstein"], 4)}


JACOBIAN_OUTPUTS = tuple(
    f"jacobian/{name}" for name in ("cells.csv", "summary.csv", "jacobian.png")
)


def benchmark_settings(defaults: dict, args) -> dict:
    """The benchmark's settings: :data:`SIZES`' with the command's benchmark options.

    A task other than the default ``goal`` keeps only the sizes of :data:`SIZES`; its
    kernels and run lengths are the task's (``experiments.benchmark.TASK_DEFAULTS``).
    """
    from experiments.benchmark import OPTIONS

    given = {key: getattr(args, name) for name, key in OPTIONS.items()}
    given = {key: value for key, value in given.items() if value is not None}
    if given.get("task", "goal") != "goal":
        defaults = {"sizes": defaults["sizes"]}
    return {**defaults, **given}


def _calibration_samplers(settings: dict) -> tuple[str, ...]:
    from experiments.calibration import SAMPLERS

    return tuple(settings.get("samplers", SAMPLERS))


def pieces(sizes: dict) -> list[Piece]:
    """Every piece of every experiment, in an order that respects ``after``."""
    lb, fw = sizes["light-box"], sizes["fit-weights"]
    lb_fit = {k: lb[k] for k in ("num_warmup", "num_samples", "num_chains")}
    out = [
        Piece(
            "light-box/posteriors",
            tuple(_posterior_path(t) for t in ("restricted", "unrestricted"))
            + ("light-box/posterior_diagnostics.csv",),
            _light_box_posteriors,
            lb_fit,
        ),
        Piece(
            "light-box/figure",
            ("light-box/light_box.csv", "light-box/light_box.png"),
            _light_box_figure,
            lb,
            after=("light-box/posteriors",),
        ),
        Piece(
            "fit-weights/fit",
            tuple(
                f"fit-weights/{name}"
                for name in (
                    "fit_weights_summary.csv",
                    "fit_weights.csv",
                    "fit_weights.png",
                    "fit_weights_posterior.nc",
                )
            ),
            _fit_weights,
            {**fw, "light_box": lb_fit},
            after=("light-box/posteriors",),
        ),
        Piece("table1/table", ("table1/table1.csv", "table1/table1.md"), _table1, sizes["table1"]),
        Piece(
            "recognition-errors/figure",
            (
                "recognition-errors/recognition_errors.csv",
                "recognition-errors/recognition_errors.png",
            ),
            _recognition_errors,
            sizes["recognition-errors"],
        ),
    ]
    cal = sizes["calibration"]
    out.append(
        Piece(
            "calibration/sbc",
            ("calibration/calibration.csv", "calibration/calibration.md", "calibration/ranks.csv")
            + tuple(f"calibration/ecdf_{name}.png" for name in _calibration_samplers(cal)),
            _calibration,
            cal,
        )
    )
    al = sizes["active-learning"]
    out.append(Piece("active-learning/runs", ACTIVE_LEARNING_OUTPUTS, _active_learning, al))
    from experiments.sensitivity import outputs as sensitivity_outputs

    for world in ("gridworld", "light-box"):
        out.append(
            Piece(
                f"sensitivity/{world}",
                tuple(f"sensitivity/{name}" for name in sensitivity_outputs(world)),
                _sensitivity_world(world),
                sizes["sensitivity"],
            )
        )
    out.append(Piece("jacobian/posteriors", JACOBIAN_OUTPUTS, _jacobian, sizes["jacobian"]))
    bm = sizes["benchmark"]
    if bm.get("task") == "fit-loop":
        settings = {"fits": bm.get("fits", 1000)}
        outputs = ("benchmark/fit_loop.csv", "benchmark/fit_loop.md")
        return out + [Piece("benchmark/fit-loop", outputs, _fit_loop, settings)]
    bm_run = {k: v for k, v in bm.items() if k not in ("sizes", "fits")}
    size_names = []
    for size in bm["sizes"]:
        size_names.append(f"benchmark/size-{size}")
        out.append(
            Piece(
                size_names[-1],
                (f"benchmark/sizes/{size}.csv", f"benchmark/sizes/{size}-agreement.csv"),
                _benchmark_size(size),
                bm_run,
            )
        )
    out.append(
        Piece(
            "benchmark/table",
            (
                "benchmark/benchmark.csv",
                "benchmark/benchmark.md",
                "benchmark/benchmark.png",
                "benchmark/agreement.csv",
                "benchmark/agreement.md",
            ),
            _benchmark_table,
            {**bm_run, "sizes": list(bm["sizes"])},
            after=tuple(size_names),
        )
    )
    return out


def select(all_pieces: list[Piece], names: list[str]) -> list[Piece]:
    """The pieces of the named experiments and, before them, the pieces they need."""
    by_name = {p.name: p for p in all_pieces}
    wanted: set[str] = set()

    def need(name: str) -> None:
        if name not in wanted:
            wanted.add(name)
            for dependency in by_name[name].after:
                need(dependency)

    for piece in all_pieces:
        if piece.experiment in names:
            need(piece.name)
    return [p for p in all_pieces if p.name in wanted]


def _dependents(all_pieces: list[Piece], name: str) -> set[str]:
    found, frontier = set(), {name}
    while frontier:
        frontier = {p.name for p in all_pieces if set(p.after) & frontier} - found
        found |= frontier
    return found


# -- the manifest ---------------------------------------------------------------------------------


def load_manifest(out: Path) -> dict:
    """``{piece name: record}`` from ``out/.done.json`` (empty when there is none)."""
    path = Path(out) / MANIFEST
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError:
        return {}  # cannot happen with atomic writes; start afresh rather than fail
    return data.get("pieces", {})


def _save_manifest(out: Path, manifest: dict) -> None:
    from experiments.files import atomic_write_text

    text = json.dumps({"version": 1, "pieces": manifest}, indent=2, sort_keys=True)
    atomic_write_text(out / MANIFEST, text + "\n")


def _jsonable(value):
    return json.loads(json.dumps(value))


def _is_done(piece: Piece, record: dict | None, seed: int, out: Path) -> bool:
    return (
        record is not None
        and record.get("seed") == seed
        and record.get("settings") == _jsonable(piece.settings)
        and all((out / name).is_file() for name in piece.outputs)
    )


def _remove_stale_temporaries(out: Path) -> None:
    """Delete what a killed run left half-done: ``.NAME.*.tmp`` files and benchmark stages."""
    if not out.exists():
        return
    # only where this command writes: DIR itself and its experiment folders
    stale = list(out.glob(".*.tmp"))
    for name in EXPERIMENTS:
        stale += (out / name).rglob(".*.tmp")
    for path in stale:
        if path.is_file():
            path.unlink()
    for path in out.glob("benchmark/.stage-*"):
        shutil.rmtree(path, ignore_errors=True)


# -- the command ----------------------------------------------------------------------------------


def _parse(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m experiments",
        description="Run the paper's experiments and write figures, tables, posteriors and "
        "a report.md index.",
    )
    parser.add_argument(
        "names", nargs="+", metavar="NAME", help=f"one or more of {', '.join(EXPERIMENTS)}, or all"
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("results"),
        metavar="DIR",
        help="output folder (default results); DIR/report.md indexes what is in it",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="master seed (default 0)")
    parser.add_argument(
        "--quick", action="store_true", help="small settings for a first look (a few minutes)"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="skip the pieces already finished with the same seed and sizes (DIR/.done.json)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or messages")
    parser.add_argument(
        "--compilation-cache",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep compiled fits in DIR; a later command loads them instead of compiling",
    )
    from experiments.benchmark import add_arguments

    add_arguments(parser.add_argument_group("benchmark options (with NAME benchmark only)"))
    return parser.parse_args(argv)


def _check(args) -> list[str]:
    names = []
    for name in args.names:
        if name == "all":
            names.extend(EXPERIMENTS)
        elif name in EXPERIMENTS:
            names.append(name)
        else:
            raise ValueError(
                f"unknown experiment {name!r}; choose from {', '.join(EXPERIMENTS)} or all"
            )
    from models.checks import check_seed

    check_seed(args.seed, "--seed")
    from experiments.benchmark import OPTIONS

    given = [name for name in OPTIONS if getattr(args, name) is not None]
    if given and "benchmark" not in names:
        flags = ", ".join("--" + name.replace("_", "-") for name in given)
        raise ValueError(f"{flags} applies to the benchmark only; name it: benchmark")
    if getattr(args, "fits") is not None and args.task != "fit-loop":
        raise ValueError("--fits applies to --task fit-loop only")
    if args.task == "fit-loop":
        gridworld = [name for name in given if name not in ("task", "fits")]
        if gridworld:
            flags = ", ".join("--" + name.replace("_", "-") for name in gridworld)
            raise ValueError(f"{flags} applies to the gridworld tasks, not --task fit-loop")
    return list(dict.fromkeys(names))


def _raise_on_sigterm(signum, frame):
    raise SystemExit(128 + signum)  # unwinds, so the temporary file being written is removed


def _catch_sigterm():
    """Make SIGTERM unwind like Ctrl-C; returns the previous handler (``None``: not set)."""
    if threading.current_thread() is not threading.main_thread():
        return None  # signal handlers can only be set from the main thread
    return signal.signal(signal.SIGTERM, _raise_on_sigterm)


def main(argv=None) -> dict:
    """Run the command; returns the manifest (``{piece: record}``).

    Raises:
        ValueError: an unknown experiment name or a negative seed.
    """
    args = _parse(argv)
    names = _check(args)
    from inference import use_cpu_cores

    use_cpu_cores(min(2, os.cpu_count() or 1))  # before JAX starts (no effect after)
    if args.compilation_cache is not None:
        from inference.compilation_cache import use_compilation_cache

        use_compilation_cache(args.compilation_cache)
    from tqdm.auto import tqdm

    from experiments.report import write_report

    sizes = dict(SIZES["quick" if args.quick else "full"])
    sizes["benchmark"] = benchmark_settings(sizes["benchmark"], args)
    run = Run(args.out, args.seed, sizes, args.quiet)
    args.out.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(args.out)
    all_pieces = pieces(sizes)
    todo = select(all_pieces, names)
    manifest = load_manifest(args.out)
    previous = _catch_sigterm()
    say = (lambda text: None) if args.quiet else tqdm.write
    start = time.perf_counter()
    try:
        bar = tqdm(todo, desc="experiments", unit="piece", disable=args.quiet, leave=True)
        for piece in bar:
            bar.set_postfix_str(piece.name)
            # a piece only pulled in for another experiment is reused whenever it is done
            reuse = args.resume or piece.experiment not in names
            if reuse and _is_done(piece, manifest.get(piece.name), args.seed, args.out):
                say(f"{piece.name}: already done, reused")
                continue
            for name in {piece.name} | _dependents(all_pieces, piece.name):
                manifest.pop(name, None)
            _save_manifest(args.out, manifest)
            piece_start = time.perf_counter()
            summary = piece.compute(run)
            seconds = time.perf_counter() - piece_start
            manifest[piece.name] = {
                "seed": args.seed,
                "quick": args.quick,
                "settings": _jsonable(piece.settings),
                "outputs": list(piece.outputs),
                "seconds": round(seconds, 2),
                "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "summary": _jsonable(summary),
            }
            _save_manifest(args.out, manifest)
            say(f"{piece.name}: done in {seconds:.1f} s")
    finally:
        write_report(args.out, manifest)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    say(f"all done in {time.perf_counter() - start:.1f} s; see {args.out / 'report.md'}")
    return manifest


if __name__ == "__main__":
    import matplotlib

    matplotlib.use("Agg")
    try:
        main(sys.argv[1:])
    except ValueError as error:
        print(f"python -m experiments: error: {error}", file=sys.stderr)
        sys.exit(2)
