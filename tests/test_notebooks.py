"""Every notebook in notebooks/ executes top to bottom (the paper's figures, reproduced), and the
figures README.md quotes from it are today's (each notebook emits them as data: tools/readme_figures.py)."""

import json
import os
from pathlib import Path

import pytest
from conftest import ROOT, in_workers, tool

figures = tool("readme_figures")

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def execute(path: Path) -> tuple[str | None, str | None]:
    """The notebook at ``path`` executed top to bottom in a fresh kernel: ``(its executed text, None)``,
    or ``(None, the error)`` when a cell raised. For a worker process (`conftest.in_workers`): the
    kernel inherits its environment, without MPLBACKEND (MPLBACKEND=Agg, set by CI for the tests,
    would stop ipykernel from selecting its inline backend, and the figures would never reach the
    notebook)."""
    import nbformat  # here, not at the top: the collection does not pay for it
    from nbclient import NotebookClient  # here, not at the top: the collection does not pay for it

    os.environ.pop("MPLBACKEND", None)  # the worker's own environment, the kernel's
    nb = nbformat.read(path, as_version=4)
    try:
        NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    except Exception as exc:  # the test of this notebook fails with it; the other notebooks' tests go on
        return None, f"{type(exc).__name__}: {exc}"
    return nbformat.writes(nb), None


@pytest.fixture(scope="module")
def executed(request) -> dict:
    """``{path: execute(path)}`` for every notebook this run tests (``-k`` runs only those), two at a
    time in two worker processes, each notebook in its own kernel (no notebook writes outside its
    own temporary folders, so two at once share nothing)."""
    wanted = sorted({item.callspec.params["path"] for item in request.session.items
                     if item.module is request.module and getattr(item, "originalname", "") == "test_notebook_executes"})
    return dict(zip(wanted, in_workers(execute, wanted)))


@pytest.mark.notebook
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, executed, tmp_path):
    import nbformat  # here, not at the top: the collection does not pay for it

    text, error = executed[path]
    assert error is None, error
    nb = nbformat.reads(text, as_version=4)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    drawn = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert drawn, "a figure notebook that draws no figure"
    nbformat.write(nb, tmp_path / path.name)  # the executed copy, for inspection
    source = f"notebooks/{path.name}"
    values = figures.notebook_values(nb)
    if any(f.source == source for f in figures.EMITTED):
        print(f"\n{source}: README figures {values}")
        stale = figures.stale(source, values)
        assert not stale, "stale figures in README.md:\n" + "\n".join(stale)
    if any(f.source == source for f in figures.PROSE):  # the figures the notebook's own text quotes
        stale = figures.stale_prose(source, values, figures.prose(nb))
        assert not stale, f"stale figures in the text of {source}:\n" + "\n".join(stale)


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
    for f in figures.PROSE:  # each quoted once in its notebook's text
        figures.quoted(figures.prose(json.loads((ROOT / f.source).read_text(encoding="utf-8"))), f, f.source)
