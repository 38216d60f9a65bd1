"""Docs as code: the main entry points carry numpydoc sections and an Examples block that runs, and the
API reference (docs/, Sphinx with autodoc and numpydoc) builds with warnings as errors."""

from __future__ import annotations

import doctest
import importlib
import os
import subprocess
import sys

import pytest
from conftest import ROOT
from numpydoc.docscrape import get_doc_object

#: The main public entry points: (module, name) and the numpydoc sections each must fill.
ENTRY_POINTS = {
    ("tapeid.data", "load_dataset"): ("Parameters", "Returns", "Raises", "Examples"),
    ("tapeid.ident", "estimate_frf"): ("Parameters", "Returns", "Raises", "Examples"),
    ("tapeid.ident", "identify"): ("Parameters", "Returns", "Raises", "Examples"),
    ("tapeid.tune", "tune"): ("Parameters", "Returns", "Raises", "Examples"),
    ("tapeid.diagnose", "diagnose"): ("Parameters", "Returns", "Raises", "Examples"),
    ("tapeid.model", "Simulator"): ("Parameters", "Raises", "Examples"),
    ("tapeid.model", "PlantModel"): ("Parameters", "Raises", "Examples"),
}
#: Names the reference must document at the package level (each package's ``__all__``).
REFERENCED = ("tapeid.data.load_dataset", "tapeid.ident.estimate_frf", "tapeid.ident.FrequencyResponse",
              "tapeid.diagnose.diagnose", "tapeid.model.Simulator", "tapeid.model.PlantParameters",
              "tapeid.control.load_design")


def _entry(module: str, name: str):
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("key", list(ENTRY_POINTS), ids=[n for _, n in ENTRY_POINTS])
def test_entry_point_has_its_numpydoc_sections(key):
    doc = get_doc_object(_entry(*key))
    for section in ENTRY_POINTS[key]:
        assert doc[section], f"{key[1]}: no {section} section"


@pytest.mark.parametrize("key", list(ENTRY_POINTS), ids=[n for _, n in ENTRY_POINTS])
def test_entry_point_examples_run(key, monkeypatch):
    """The Examples block of each entry point, as doctest runs it, from the repository's root (the
    examples read the shipped datasets and designs by their relative paths)."""
    monkeypatch.chdir(ROOT)
    obj = _entry(*key)
    tests = [t for t in doctest.DocTestFinder(recurse=False).find(obj, key[1], globs={}) if t.examples]
    assert len(tests) == 1, f"{key[1]}: expected one docstring with examples"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(tests[0])
    result = runner.summarize(verbose=False)
    assert result.failed == 0
    assert result.attempted >= 3


def test_api_reference_builds_with_warnings_as_errors(tmp_path):
    out = tmp_path / "html"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", "-d",
                           str(tmp_path / "doctrees"), str(ROOT / "docs"), str(out)],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    api = (out / "api.html").read_text(encoding="utf-8")
    missing = [name for name in REFERENCED if f'id="{name}"' not in api]
    assert not missing, f"not in the API reference: {missing}"
