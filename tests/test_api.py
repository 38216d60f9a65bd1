"""Each package's public face: every name of its ``__all__`` and of the README's API section imports."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("model", "data", "control", "lab", "ident", "tune", "diagnose", "generator2", "report")


def _readme_api() -> str:
    return (ROOT / "README.md").read_text(encoding="utf-8").split("## The Python API", 1)[1].split("\n## ", 1)[0]


def readme_names() -> list[tuple[str, str]]:
    """``(package, name)`` of the API section: its table and every ``from tapeid.X import ...`` of its code."""
    text = _readme_api()
    out = []
    for package, cell in re.findall(r"^\| `tapeid\.(\w+)` \| (.*) \|$", text, flags=re.M):
        out += [(package, name) for name in re.findall(r"`(\w+)`", cell)]
    for block in re.findall(r"```python\n(.*?)```", text, flags=re.S):
        for node in ast.walk(ast.parse(block)):
            if isinstance(node, ast.ImportFrom):
                package = node.module.removeprefix("tapeid.")
                out += [(package, a.name) for a in node.names]
    return out


def all_names() -> list[tuple[str, str]]:
    return [(p, n) for p in PACKAGES for n in importlib.import_module(f"tapeid.{p}").__all__]


def test_the_readme_names_every_package_and_only_packages():
    names = readme_names()
    assert {p for p, _ in names} == set(PACKAGES)
    assert ("ident", "identify") in names and ("tune", "tune") in names and ("model", "DEFAULT_OPERATING_POINT") in names


@pytest.mark.parametrize("package", PACKAGES)
def test_every_public_name_imports_from_its_package(package):
    module = importlib.import_module(f"tapeid.{package}")
    names = sorted({n for p, n in all_names() + readme_names() if p == package})
    assert len(names) >= 5
    missing = [n for n in names if n not in module.__all__]
    assert not missing, f"tapeid.{package}.__all__ lacks {missing}"
    for name in names:
        namespace: dict = {}
        exec(f"from tapeid.{package} import {name}", namespace)  # the import statement, as a user writes it
        assert not isinstance(namespace[name], type(module)), f"tapeid.{package}.{name} is a module, not a public name"


def test_the_package_exports_the_job_not_its_module():
    from tapeid.ident import identify

    assert callable(identify)
    assert importlib.import_module("tapeid.ident._identify").identify is identify
