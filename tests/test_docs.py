"""The documentation: README.md and docs/ are checked and their Python examples run.

Every ```python block of README.md and docs/**/*.md runs: the blocks of one file in
order, in one namespace, in a fresh Python process (``JAX_PLATFORMS=cpu``,
``MPLBACKEND=Agg``, a temporary working directory). Blocks that are not meant to run
(shell commands, output) use another fence language. Fast checks: the README's length,
its set-up commands, every relative link, and that docs/benchmarks.md is the rendering
of its CSV.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"

#: the README's set-up commands, exactly (CI runs them)
SETUP_COMMANDS = [
    "python3 -m venv .venv && .venv/bin/pip install -q -c constraints.txt -e '.[dev]'"
    " && .venv/bin/python -m experiments all --quick --out results",
    ".venv/bin/python -m pytest -q -n 2",
]
MAX_README_LINES = 250

#: files whose examples run in under about 10 s on 2 CPU cores; the others are slow
FAST_FILES: set[str] = set()

#: the CSV that docs/benchmarks.md is rendered from
BENCHMARK_CSV = DOCS / "data" / "benchmark-quick.csv"

FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)
LINK = re.compile(r"(?<!!)\[[^\]\n]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)|!\[[^\]\n]*\]\(([^)\s]+)\)")

RUNNER = r"""
import json, sys, warnings
blocks = json.load(open(sys.argv[1]))
namespace = {"__name__": "__main__"}
for path, line, source in blocks:
    code = compile("\n" * (line - 1) + source, path, "exec")
    exec(code, namespace)
"""


def markdown_files() -> list[Path]:
    return [README, *sorted(DOCS.rglob("*.md"))]


def blocks(path: Path, language: str | None = None) -> list[tuple[str, int, str]]:
    """``(language, first line of the code, code)`` of every fenced block of ``path``."""
    text = path.read_text()
    found = []
    for match in FENCE.finditer(text):
        lang = match.group(1).strip()
        if language is None or lang == language:
            line = text.count("\n", 0, match.start(2)) + 1
            found.append((lang, line, match.group(2)))
    return found


def _name(path: Path) -> str:
    return str(path.relative_to(ROOT))


def _example_files():
    for path in markdown_files():
        if blocks(path, "python"):
            marks = [] if _name(path) in FAST_FILES else [pytest.mark.slow]
            yield pytest.param(path, id=_name(path), marks=marks)


@pytest.mark.parametrize("path", list(_example_files()))
def test_python_examples_run(path, tmp_path):
    code = [(_name(path), line, source) for _, line, source in blocks(path, "python")]
    (tmp_path / "blocks.json").write_text(json.dumps(code))
    (tmp_path / "run_blocks.py").write_text(RUNNER)
    env = dict(os.environ, JAX_PLATFORMS="cpu", MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env.pop("XLA_FLAGS", None)  # the examples set their own devices
    done = subprocess.run(
        [sys.executable, "run_blocks.py", "blocks.json"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    output = f"--- stdout\n{done.stdout[-4000:]}\n--- stderr\n{done.stderr[-8000:]}"
    assert done.returncode == 0, f"{_name(path)}'s examples failed\n{output}"
    assert "ConvergenceWarning" not in done.stderr, f"an example warns\n{output}"


# -- fast checks ----------------------------------------------------------------------------


def test_readme_is_short():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md has {len(lines)} lines"


def test_readme_first_bash_block_is_the_setup_commands():
    first = blocks(README, "bash")[0][2]
    assert first.splitlines() == SETUP_COMMANDS


def _links(path: Path) -> list[str]:
    text = path.read_text()
    # links inside code blocks are code, not links
    text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    text = re.sub(r"`[^`\n]*`", "", text)
    return [a or b for a, b in LINK.findall(text)]


@pytest.mark.parametrize(
    "path",
    [*markdown_files(), ROOT / "notebooks" / "README.md"],
    ids=lambda p: _name(p),
)
def test_relative_links_point_at_files(path):
    missing = []
    for target in _links(path):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):
            continue  # a web address
        file, _, anchor = target.partition("#")
        linked = (path.parent / file) if file else path
        if not linked.exists():
            missing.append(target)
        elif anchor and linked.suffix == ".md" and anchor not in _anchors(linked):
            missing.append(target)
    assert not missing, f"{_name(path)} links to missing files or headings: {missing}"


def _anchors(path: Path) -> set[str]:
    """The anchors GitHub gives the headings of ``path``."""
    text = FENCE.sub("", path.read_text())
    anchors = set()
    for heading in re.findall(r"^#+ (.+)$", text, re.MULTILINE):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        anchor, n = slug, 0
        while anchor in anchors:
            n += 1
            anchor = f"{slug}-{n}"
        anchors.add(anchor)
    return anchors


def test_docs_are_linked_from_the_index():
    index = DOCS / "index.md"
    linked = {(index.parent / t.split("#", 1)[0]).resolve() for t in _links(index)}
    pages = {p.resolve() for p in DOCS.rglob("*.md")} - {index.resolve()}
    assert not sorted(str(p) for p in pages - linked)


def test_benchmark_page_is_the_rendering_of_its_csv():
    from experiments.docs import benchmarks_page
    from experiments.files import read_csv

    page = benchmarks_page(
        read_csv(BENCHMARK_CSV),
        csv_name=_name(BENCHMARK_CSV),
        out_name="docs/benchmarks.md",
        produced_by=_produced_by(),
    )
    assert (DOCS / "benchmarks.md").read_text() == page, (
        "docs/benchmarks.md is generated: run "
        f"python -m experiments.docs benchmarks {_name(BENCHMARK_CSV)} --out docs/benchmarks.md"
    )


def _produced_by() -> str:
    header = (DOCS / "benchmarks.md").read_text().split("\n\n", 2)[1]
    match = re.search(r"from the `benchmark.csv` that `([^`]+)` wrote", header)
    assert match, "docs/benchmarks.md's header names the command that wrote the CSV"
    return match.group(1)


def test_every_benchmark_column_has_a_unit():
    from experiments.benchmark import COLUMNS
    from experiments.docs import BENCHMARK_COLUMNS

    assert [c for c in COLUMNS if c not in BENCHMARK_COLUMNS] == []


def test_benchmark_page_command(tmp_path):
    from experiments.docs import main
    from experiments.files import write_csv

    rows = [
        {"task": "goal", "states": 9, "kernel": "nuts", "wall_s": 5.5, "min_ess": 200.0},
        {"task": "goal", "states": 9, "kernel": "mh", "wall_s": 3.25, "min_ess": ""},
    ]
    write_csv(
        tmp_path / "benchmark.csv",
        rows,
        ["task", "states", "kernel", "wall_s", "min_ess", "compile_s"],
    )
    out = tmp_path / "page.md"
    assert main(["benchmarks", str(tmp_path / "benchmark.csv"), "--out", str(out)]) == 0
    page = out.read_text()
    assert page.startswith("# Benchmark rows\n\nGenerated by `python -m experiments.docs")
    assert "- `wall_s` (s): wall time" in page
    assert "| task | states | kernel | wall_s | min_ess |" in page
    assert "| goal | 9 | mh | 3.25 |  |" in page
    assert "left out: `compile_s`" in page
