"""Every notebook in notebooks/ executes top to bottom (the paper's figures, reproduced), and the
figures README.md quotes from it are today's (each notebook emits them as data: tools/readme_figures.py)."""


import pytest
from conftest import ROOT, tool

figures = tool("readme_figures")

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
    drawn = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert drawn, "a figure notebook that draws no figure"
    nbformat.write(nb, tmp_path / path.name)  # the executed copy, for inspection
    source = f"notebooks/{path.name}"
    if any(f.source == source for f in figures.EMITTED):
        values = figures.notebook_values(nb)
        print(f"\n{source}: README figures {values}")
        stale = figures.stale(source, values)
        assert not stale, "stale figures in README.md:\n" + "\n".join(stale)


def test_every_notebook_the_readme_quotes_exists_and_emits_data():
    """The notebook sources of tools/readme_figures.py are the notebooks here, each displaying its
    figures under the MIME type the test collects (the README's pattern of each is found once)."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    sources = {f.source for f in figures.EMITTED if f.source.startswith("notebooks/")}
    assert sources and sources <= {f"notebooks/{p.name}" for p in NOTEBOOKS}
    for src in sources:
        assert figures.NOTEBOOK_MIME in (ROOT / src).read_text(encoding="utf-8"), src
    for f in figures.EMITTED:
        figures.quoted(readme, f)
