"""Names of a package that load their module on first use (PEP 562).

A package's ``__init__`` lists every public name in ``__all__``; the names of (private) modules with a heavy
import (scipy.signal, matplotlib, the lab's CasADi closed loop) are bound by `first_use`, so that
``from tapeid.control import load_design`` does not pay for the controller runtime.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from importlib import import_module


def first_use(package: str, modules: Mapping[str, str]) -> Callable[[str], object]:
    """The module ``__getattr__`` of ``package``: ``name`` comes from ``package.modules[name]``,
    imported when ``name`` is first asked for."""

    def __getattr__(name: str) -> object:
        if name in modules:
            return getattr(import_module(f"{package}.{modules[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
