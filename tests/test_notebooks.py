"""Execute every notebook in `notebooks/` end to end, at reduced size.

Each `notebooks/*.ipynb` is run top to bottom in a fresh IPython kernel (nbclient) with
`JAXROD_NOTEBOOK_FAST=1`, which the notebooks read to shrink their parameter grids, and with the
working directory `notebooks/` (figures go to the git-ignored `notebooks/figures/`), and with
`JAXROD_CACHE_DIR` set to the test session's compilation cache (`conftest.py`), which each
notebook's first cell enables: the kernels reuse the programs the tests (and earlier kernels)
compiled. A cell that
raises fails the test with the cell's traceback. New notebooks are picked up automatically.

The kernel is always this interpreter (`sys.executable`): the test writes a throwaway kernelspec
into a temporary directory and puts it first on `JUPYTER_PATH`, so neither a user-level `python3`
kernelspec pointing elsewhere nor an `ipykernel install` is involved. The kernel inherits this
process's environment, including the fast-compile `XLA_FLAGS` set in `conftest.py`.
"""

import json
import os
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
KERNEL_NAME = "jaxrod-notebook-test"
CELL_TIMEOUT = 600  # seconds per cell (first calls of the jitted solvers compile for a while)


@pytest.fixture
def kernel_name(tmp_path, monkeypatch):
    """A kernelspec, found first on `JUPYTER_PATH`, that starts an IPython kernel with
    `sys.executable`."""
    spec_dir = tmp_path / "kernels" / KERNEL_NAME
    spec_dir.mkdir(parents=True)
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "jaxrod notebook test",
        "language": "python",
    }
    (spec_dir / "kernel.json").write_text(json.dumps(spec))
    paths = [str(tmp_path)] + [p for p in os.environ.get("JUPYTER_PATH", "").split(os.pathsep) if p]
    monkeypatch.setenv("JUPYTER_PATH", os.pathsep.join(paths))
    monkeypatch.setenv("JAXROD_NOTEBOOK_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("JAXROD_CACHE_DIR", os.environ.get("JAXROD_CACHE_DIR", "off"))
    return KERNEL_NAME


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path, kernel_name):
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        kernel_name=kernel_name,
        timeout=CELL_TIMEOUT,
        startup_timeout=120,
        resources={"metadata": {"path": str(NOTEBOOK_DIR)}},
    )
    client.execute()
    errors = [
        output
        for cell in nb.cells
        if cell.cell_type == "code"
        for output in cell.get("outputs", [])
        if output.get("output_type") == "error"
    ]
    assert not errors, errors


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_enables_the_cache(path):
    """Every notebook turns the persistent compilation cache on in its first code cell, before
    anything compiles: a second run (and the test suite's kernels) reuses compiled programs."""
    nb = nbformat.read(path, as_version=4)
    first = next(cell for cell in nb.cells if cell.cell_type == "code")
    assert "jaxrod.internal.enable_compilation_cache()" in first.source, path.name
