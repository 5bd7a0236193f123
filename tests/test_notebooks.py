"""Every notebook runs top to bottom, on small settings, without errors or warnings.

Each ``notebooks/NN_*.py`` (a jupytext percent script) becomes a notebook that a
fresh Python kernel executes (nbclient) with ``SOCIALLEARNING_QUICK=1``, as a user's
Jupyter would run it: the test's own JAX set-up (x64, two devices) does not leak in.
"""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))


def test_the_six_notebooks_are_there():
    assert [p.stem[:2] for p in NOTEBOOKS] == ["01", "02", "03", "04", "05", "06"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
@pytest.mark.slow
def test_notebook_runs_clean(path, monkeypatch):
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("SOCIALLEARNING_QUICK", "1")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    # a Jupyter kernel shows figures inline unless MPLBACKEND names another backend, as
    # headless machines often set (Agg): the notebook's kernel must not inherit ours
    monkeypatch.delenv("MPLBACKEND", raising=False)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    notebook = jupytext.read(path)
    client = nbclient.NotebookClient(
        notebook,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute()  # raises CellExecutionError, with the cell and traceback, on an error
    outputs = [o for cell in notebook.cells for o in cell.get("outputs", [])]
    stderr = "".join(o["text"] for o in outputs if o.get("name") == "stderr")
    assert "Warning" not in stderr, stderr
    figures = sum("image/png" in o.get("data", {}) for o in outputs)
    assert figures >= 2, f"{path.name} showed {figures} figures"
