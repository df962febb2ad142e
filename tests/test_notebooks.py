"""The notebooks run top to bottom on small settings (CLOC_JAX_QUICK=1), so they cannot rot, and
they are stored without outputs."""

import os
import pathlib

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((pathlib.Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="module")
def jax_cache(tmp_path_factory):
    """One persistent XLA compilation cache for the three kernels: a program that two notebooks
    compile (the paper's loops, the simulator) is compiled once (compilation dominates here)."""
    return str(tmp_path_factory.mktemp("jax_cache"))


def test_the_four_notebooks_exist():
    assert [p.name for p in NOTEBOOKS] == ["01_hosidf_tour.ipynb", "02_paper_example.ipynb",
                                           "03_gradient_tuning.ipynb", "04_your_own_plant.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: a cell has stored output"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, monkeypatch, tmp_path, jax_cache):
    monkeypatch.setenv("CLOC_JAX_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", jax_cache)
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError with the failing cell's traceback
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.get("output_type") == "error"]
    assert not errors
    assert os.environ["CLOC_JAX_QUICK"] == "1"
