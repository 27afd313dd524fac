"""Execute every notebook in `notebooks/` end to end, at reduced size.

Each `notebooks/*.ipynb` is run top to bottom, cell by cell, in a fresh IPython namespace
(`InteractiveShell.run_cell`, the interpreter a Jupyter kernel wraps) inside the test worker,
with `JAXROD_NOTEBOOK_FAST=1` (the notebooks read it to shrink their parameter grids), the
working directory `notebooks/` (figures go to the git-ignored `notebooks/figures/`) and
matplotlib's Agg backend. A cell that raises fails the test with the cell's number and its
traceback. New notebooks are picked up automatically.

In the worker, a notebook finds the programs the tests before it traced and compiled in
memory, not only in the persistent compilation cache: `conftest.NOTEBOOK_GROUPS` runs each
notebook after the test files whose computations it repeats (same structures, same sizes). It
also runs under the tests' float64 and strict dtype promotion, so an implicit promotion in a
notebook fails here as it would in the library.

One notebook (`KERNEL_NOTEBOOK`) runs instead the way a user runs it, in a separate IPython
kernel through nbclient (`test_notebook_runs_in_a_kernel`; running it in the worker as well
would repeat the same cells): the kernel is always this interpreter (`sys.executable`; the test
writes a throwaway kernelspec into a temporary directory and puts it first on `JUPYTER_PATH`, so
neither a user-level `python3` kernelspec nor an `ipykernel install` is involved), and it
inherits this process's environment (the fast-compile `XLA_FLAGS` and the test session's
compilation cache, `conftest.py`) plus `JAX_NUMPY_DTYPE_PROMOTION=strict`, so that it too runs
under strict promotion. It runs on the worker of the tests whose programs it repeats
(`conftest.NOTEBOOK_GROUPS`), after them.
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
KERNEL_NOTEBOOK = "05_inverse.ipynb"  # the quickest: the kernel path itself
KERNEL_NAME = "jaxrod-notebook-test"
CELL_TIMEOUT = 600  # seconds per cell (first calls of the jitted solvers compile for a while)


def code_cells(path):
    return [cell.source for cell in nbformat.read(path, as_version=4).cells
            if cell.cell_type == "code"]


@pytest.fixture
def notebook_env(monkeypatch):
    monkeypatch.setenv("JAXROD_NOTEBOOK_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("JAXROD_CACHE_DIR", os.environ.get("JAXROD_CACHE_DIR", "off"))
    monkeypatch.chdir(NOTEBOOK_DIR)


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in NOTEBOOKS if p.name != KERNEL_NOTEBOOK],
                         ids=lambda p: p.name)
def test_notebook_runs(path, notebook_env):
    import matplotlib
    import matplotlib.pyplot as plt
    from IPython.core.interactiveshell import InteractiveShell

    matplotlib.use("Agg")
    shell = InteractiveShell.instance()
    shell.reset(new_session=True)  # a fresh namespace: nothing left by another notebook
    try:
        for number, source in enumerate(code_cells(path), 1):
            result = shell.run_cell(source, store_history=False, silent=False)
            if not result.success:
                error = result.error_before_exec or result.error_in_exec
                raise AssertionError(f"{path.name}, code cell {number} raised "
                                     f"{type(error).__name__}: {error}\n--- cell ---\n{source}"
                                     ) from error
    finally:
        shell.reset(new_session=True)
        plt.close("all")


@pytest.fixture
def kernel_name(tmp_path, monkeypatch, notebook_env):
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
    monkeypatch.setenv("JAX_NUMPY_DTYPE_PROMOTION", "strict")  # as the tests run
    return KERNEL_NAME


@pytest.mark.slow
@pytest.mark.parametrize("path", [NOTEBOOK_DIR / KERNEL_NOTEBOOK], ids=lambda p: p.name)
def test_notebook_runs_in_a_kernel(path, kernel_name):
    nb = nbformat.read(path, as_version=4)
    # the kernel really ran under strict promotion (the variable reached it)
    nb.cells.append(nbformat.v4.new_code_cell(
        "import jax\nassert jax.config.jax_numpy_dtype_promotion == 'strict'"))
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
    assert any(cell.get("outputs") for cell in nb.cells if cell.cell_type == "code")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_enables_the_cache(path):
    """Every notebook imports jaxrod (which turns on float64) and turns on the persistent
    compilation cache in its first code cell, before anything compiles: a second run reuses
    compiled programs. (In the worker, `test_notebook_runs` would not notice float64 missing:
    the tests turned it on.)"""
    first = code_cells(path)[0]
    assert "jaxrod.internal.enable_compilation_cache()" in first, path.name
    assert "import jaxrod" in first, path.name
