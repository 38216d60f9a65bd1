"""Every notebook in notebooks/ executes top to bottom (the paper's figures, reproduced)."""


import pytest
from conftest import ROOT

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.notebook
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    # The kernel inherits our environment: MPLBACKEND=Agg (set by CI for the tests) would stop
    # ipykernel from selecting its inline backend, and the figures would never reach the notebook.
    import nbformat  # here, not at the top: the collection does not pay for it
    from nbclient import NotebookClient  # here, not at the top: the collection does not pay for it

    monkeypatch.delenv("MPLBACKEND", raising=False)
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    figures = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert figures, "a figure notebook that draws no figure"
    nbformat.write(nb, tmp_path / path.name)  # the executed copy, for inspection
