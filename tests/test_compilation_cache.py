"""The persistent compilation cache: a new process loads a fit's program, same draws.

Calling ``use_compilation_cache`` changes JAX's configuration for the whole process, so
every call that succeeds runs in a subprocess here; the test process only sees the
refusals, which raise before anything is changed.
"""

import json
import math
import os
import stat
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import numpyro.distributions as dist
import pytest

from inference.runtime.compilation_cache import use_compilation_cache
from models.sorted_leaves import SortedLeaves

ROOT = Path(__file__).resolve().parents[1]
CACHE_VARIABLE = "SOCIALLEARNING_COMPILATION_CACHE"

FIT = """
import json, logging, sys
hits = []  # the programs loaded from the persistent cache, by name (JAX logs each one)
class Hits(logging.Handler):
    def emit(self, record):
        if record.getMessage().startswith("Persistent compilation cache hit"):
            hits.append(record.args[0])
compiler_log = logging.getLogger("jax._src.compiler")
compiler_log.setLevel(logging.DEBUG)
compiler_log.addHandler(Hits())
from inference import use_cpu_cores
use_cpu_cores(2)
from inference.runtime.compilation_cache import programs_from_cache, use_compilation_cache
use_compilation_cache(sys.argv[1])
import numpy as np, numpyro.distributions as dist
from models import MDP, Demonstration
from inference import fit
transitions = np.array(
    [[[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.9]],
     [[0.1, 0.9, 0.0], [0.0, 0.1, 0.9], [0.9, 0.0, 0.1]]]
)
mdp = MDP(transitions, discount=0.9)
demo = Demonstration(mdp, states=[0, 1], actions=[1, 1])
post = fit(mdp, demo, prior=dist.Normal(0.5, 2.0), eta=2.0, num_warmup=50, num_samples=50,
           num_chains=2, seed=3)
from inference import trace_counts
print(json.dumps({**programs_from_cache(), "hits": hits, "draws": post.reward_samples().tolist(),
                  "traces": trace_counts()}))
"""

LEAVES = """
import json
import numpyro.distributions as dist
from models import MDP, BIRLProblem
from conftest import THREE_STATE_TRANSITIONS
import jax
problem = BIRLProblem(MDP(THREE_STATE_TRANSITIONS, discount=0.9), dist.Normal(1.0, 2.0),
                      eta_prior=dist.Gamma(3.0, 4.0))
raw = dist.Normal.gather_pytree_data_fields()
print(json.dumps({"raw": list(raw),
                  "leaves": [float(x) for x in jax.tree.leaves(problem) if x.ndim == 0]}))
"""


def _run(argv, *, hash_seed: int | None = None, environment: dict | None = None) -> str:
    """The standard output of ``python *argv`` from the repository, which must succeed;
    ``environment`` replaces variables (``None`` values remove them)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    for name, value in (environment or {}).items():
        if value is None:
            env.pop(name, None)
        else:
            env[name] = value
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "tests")])
    if hash_seed is not None:
        env["PYTHONHASHSEED"] = str(hash_seed)
    done = subprocess.run(
        [sys.executable, *argv], env=env, cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def _python(code: str, *args, hash_seed: int, environment: dict | None = None) -> dict:
    """The JSON that ``code`` prints last, run under ``PYTHONHASHSEED=hash_seed``."""
    out = _run(["-c", code, *map(str, args)], hash_seed=hash_seed, environment=environment)
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "directory, message",
    [("", "non-empty path"), (3, "non-empty path"), (None, "non-empty path")],
)
def test_refuses_what_is_not_a_path(directory, message):
    with pytest.raises(ValueError, match=message):
        use_compilation_cache(directory)


def test_refuses_a_file(tmp_path):
    path = tmp_path / "file"
    path.write_text("")
    with pytest.raises(ValueError, match="not a directory"):
        use_compilation_cache(path)


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o757])
def test_refuses_a_directory_others_can_write(tmp_path, mode):
    path = tmp_path / "cache"
    path.mkdir()
    path.chmod(mode)
    with pytest.raises(ValueError, match="writable by group or others"):
        use_compilation_cache(path)
    assert not jax.config.jax_compilation_cache_dir  # nothing was changed


def test_refuses_a_planted_entry_others_can_write(tmp_path):
    path = tmp_path / "cache"
    path.mkdir(mode=0o700)
    (path / "program").write_bytes(b"")
    (path / "program").chmod(0o666)
    with pytest.raises(ValueError, match="program' is writable by group or others"):
        use_compilation_cache(path)
    assert not jax.config.jax_compilation_cache_dir


@pytest.mark.skipif(os.getuid() != 0, reason="only root can give a directory to another user")
def test_refuses_a_directory_of_another_user(tmp_path):
    path = tmp_path / "cache"
    path.mkdir(mode=0o700)
    os.chown(path, 65534, 65534)
    with pytest.raises(ValueError, match="owned by uid 65534, not by this user"):
        use_compilation_cache(path)
    assert not jax.config.jax_compilation_cache_dir


def test_refuses_to_create_under_a_directory_others_can_write(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    with pytest.raises(ValueError, match="created under .* without the sticky bit"):
        use_compilation_cache(shared / "a" / "cache")
    assert not (shared / "a").exists()
    assert not jax.config.jax_compilation_cache_dir


def test_creates_owner_only_directories_under_a_sticky_one(tmp_path):
    """Under a sticky world-writable directory (like /tmp), with a permissive umask, every
    directory made is 0o700; run in a subprocess since success configures JAX."""
    sticky = tmp_path / "sticky"
    sticky.mkdir()
    sticky.chmod(0o1777)
    code = (
        "import os, sys; os.umask(0)\n"
        "from inference.runtime.compilation_cache import use_compilation_cache\n"
        "use_compilation_cache(sys.argv[1])\n"
    )
    _run(["-c", code, str(sticky / "a" / "cache")])
    for made in (sticky / "a", sticky / "a" / "cache"):
        assert made.stat().st_mode & 0o777 == 0o700, oct(made.stat().st_mode)


@pytest.mark.parametrize("seconds", [-1.0, math.nan, math.inf, "1"])
def test_refuses_a_minimum_time_that_is_not_seconds(tmp_path, seconds):
    with pytest.raises(ValueError, match="min_compile_time_s"):
        use_compilation_cache(tmp_path, min_compile_time_s=seconds)
    assert not jax.config.jax_compilation_cache_dir  # nothing was changed


@pytest.mark.parametrize(
    "distribution",
    [
        dist.Normal(np.array([0.0, 1.0]), np.array([2.0, 3.0])),
        dist.Uniform(-1.0, 1.0).expand([3]).to_event(1),
        dist.Gamma(2.0, 5.0),
        None,
    ],
)
def test_sorted_leaves_round_trip(distribution):
    leaves, treedef = jax.tree.flatten(SortedLeaves(distribution))
    back = jax.tree.unflatten(treedef, leaves).distribution
    if distribution is None:
        assert back is None and leaves == []
        return
    assert type(back) is type(distribution)
    x = np.full(distribution.shape(), 0.5)
    np.testing.assert_allclose(back.log_prob(x), distribution.log_prob(x))


def test_sorted_leaves_follow_the_field_names():
    leaves = jax.tree.leaves(SortedLeaves(dist.Normal(1.0, 2.0)))
    assert [float(x) for x in leaves] == [1.0, 2.0]  # loc, scale
    leaves = jax.tree.leaves(SortedLeaves(dist.Gamma(3.0, 4.0)))
    assert [float(x) for x in leaves] == [3.0, 4.0]  # concentration, rate


def _reordering_hash_seeds() -> tuple[int, int]:
    """Two values of ``PYTHONHASHSEED`` under which NumPyro flattens ``Normal`` differently."""
    code = (
        "import json, numpyro.distributions as d; "
        "print(json.dumps(d.Normal.gather_pytree_data_fields()))"
    )
    seen = {}
    for hash_seed in range(16):
        order = tuple(_python(code, hash_seed=hash_seed))
        seen.setdefault(order, hash_seed)
        if len(seen) == 2:
            return tuple(seen.values())
    raise AssertionError("NumPyro's field order did not vary over 16 hash seeds")


@pytest.mark.slow
def test_a_problem_flattens_alike_whatever_the_string_hashing():
    seeds = _reordering_hash_seeds()
    first, second = (_python(LEAVES, hash_seed=seed) for seed in seeds)
    assert first["raw"] != second["raw"]
    assert first["leaves"] == second["leaves"]


@pytest.mark.slow
def test_a_second_process_loads_the_fit_instead_of_compiling(tmp_path):
    cache = tmp_path / "cache"
    # hash seeds that reorder NumPyro's Normal: the prior's leaves must not change places,
    # and the program store's key must not change either
    seeds = _reordering_hash_seeds()
    first = _python(FIT, cache, hash_seed=seeds[0])
    # a process may load a small program it wrote itself (one compiled twice, over the
    # minimum time under load), but never the fit's own, which it compiled once
    assert "jit_call" not in first["hits"] and first["traces"]["sample"] == 1
    stored = list((cache / "exported").iterdir())
    assert len(stored) == 1 and stat.S_IMODE(stored[0].stat().st_mode) == 0o600
    second = _python(FIT, cache, hash_seed=seeds[1])
    # the program store gave the traced program: no trace, and the compiled one loaded
    assert second["traces"].get("sample", 0) == 0
    assert "jit_call" in second["hits"]
    assert second["programs"] == len(second["hits"]) and second["compile_time_saved_s"] > 0
    np.testing.assert_array_equal(second["draws"], first["draws"])
    assert len(list((cache / "exported").iterdir())) == 1


@pytest.mark.slow
def test_a_stored_program_others_can_write_or_cut_short_is_not_run(tmp_path):
    cache = tmp_path / "cache"
    first = _python(FIT, cache, hash_seed=0)
    (entry,) = (cache / "exported").iterdir()
    entry.chmod(0o620)  # as if another user could have replaced it
    out = _run(["-W", "always", "-c", FIT, str(cache)], hash_seed=0)
    second = json.loads(out.strip().splitlines()[-1])
    assert second["traces"]["sample"] == 1  # traced again, not loaded
    np.testing.assert_array_equal(second["draws"], first["draws"])
    # a truncated entry (a full disk, a foreign file) is not loaded either
    entry.chmod(0o600)
    entry.write_bytes(entry.read_bytes()[:100])
    third = _python(FIT, cache, hash_seed=0)
    assert third["traces"]["sample"] == 1
    np.testing.assert_array_equal(third["draws"], first["draws"])


@pytest.mark.slow
def test_the_benchmark_command_counts_what_its_rows_loaded(tmp_path):
    """``python -m experiments benchmark --compilation-cache DIR``, twice: the row's own
    (spawned) process uses the cache and says what it loaded."""
    import csv

    command = [
        "-m",
        "experiments",
        "benchmark",
        "--task",
        "valuewalk",
        "--sizes",
        "2",
        "--methods",
        "refractive-nuts",
        "--warmup",
        "20",
        "--samples",
        "20",
        "--compilation-cache",
        str(tmp_path / "cache"),
        "--quiet",
    ]
    rows = []
    for run in ("first", "second"):
        out = tmp_path / run
        _run([*command, "--out", str(out)])
        with open(out / "benchmark" / "benchmark.csv") as handle:
            rows.append(next(csv.DictReader(handle)))
    # the first row may load a small program it wrote itself (one compiled twice, over
    # the minimum time under load); the second loads the fit's program as well
    loaded = [int(row["programs_from_cache"]) for row in rows]
    saved = [float(row["compile_time_saved_s"]) for row in rows]
    assert loaded[1] > loaded[0] and saved[1] > saved[0]
    assert rows[1]["min_ess"] == rows[0]["min_ess"]  # the same draws
    # a program loaded is traced and lowered but not compiled: the fit's compile_s
    # falls (1.5 against 7.7 s in one run). The time saved is not its measure: that
    # counts the row's whole process, the leaf replay after the fit included
    compiled = [float(row["compile_s"]) for row in rows]
    assert compiled[1] < 0.5 * compiled[0]


DEFAULT_FIT = FIT.replace("use_compilation_cache(sys.argv[1])\n", "")
assert DEFAULT_FIT != FIT


@pytest.mark.parametrize("value", ["off", "0", "False", " no ", ""])
def test_the_environment_turns_the_default_cache_off(monkeypatch, value):
    from inference.runtime.compilation_cache import default_cache_directory

    monkeypatch.setenv("SOCIALLEARNING_COMPILATION_CACHE", value)
    assert default_cache_directory() is None


def test_the_default_cache_lives_in_the_users_cache_directory(monkeypatch, tmp_path):
    from inference.runtime.compilation_cache import default_cache_directory

    monkeypatch.delenv("SOCIALLEARNING_COMPILATION_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_directory() == tmp_path / "sociallearning" / "jax"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert default_cache_directory() == Path("~/.cache/sociallearning/jax").expanduser()
    monkeypatch.setenv("SOCIALLEARNING_COMPILATION_CACHE", str(tmp_path / "mine"))
    assert default_cache_directory() == tmp_path / "mine"


@pytest.mark.slow
def test_by_default_a_second_process_loads_the_fit_from_the_users_cache(tmp_path):
    environment = {"SOCIALLEARNING_COMPILATION_CACHE": None, "XDG_CACHE_HOME": str(tmp_path)}
    first = _python(DEFAULT_FIT, hash_seed=0, environment=environment)
    cache = tmp_path / "sociallearning" / "jax"
    assert "jit_call" not in first["hits"] and any(cache.iterdir())
    for directory in (tmp_path / "sociallearning", cache, cache / "exported"):
        assert stat.S_IMODE(directory.stat().st_mode) == 0o700
    second = _python(DEFAULT_FIT, hash_seed=1, environment=environment)
    assert "jit_call" in second["hits"] and second["traces"].get("sample", 0) == 0
    np.testing.assert_array_equal(second["draws"], first["draws"])
    # turned off, a third process compiles and loads nothing
    third = _python(
        DEFAULT_FIT, hash_seed=2, environment={**environment, CACHE_VARIABLE: "off"}
    )
    assert third["hits"] == [] and third["programs"] == 0
    np.testing.assert_array_equal(third["draws"], first["draws"])


def test_a_default_cache_others_can_write_is_not_used(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    code = (
        "import warnings, json\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    import inference, jax\n"
        "print(json.dumps({'dir': jax.config.jax_compilation_cache_dir,"
        " 'warnings': [str(w.message) for w in caught]}))"
    )
    out = _python(code, hash_seed=0, environment={CACHE_VARIABLE: str(shared)})
    assert out["dir"] is None
    assert any("not cached between processes" in w and "writable" in w for w in out["warnings"])
