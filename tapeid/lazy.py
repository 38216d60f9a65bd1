"""A package's public names from its private modules' ``__all__``, some loaded on first use (PEP 562).

Each public name is listed once, in the ``__all__`` of the private module that defines it. A package's
face takes the names of its modules with ``from tapeid.pkg._module import *`` and derives its own
``__all__``; the modules with a heavy import (scipy.signal, matplotlib, the lab's CasADi closed loop)
it names in a table of module names for `first_use`, which reads their ``__all__`` from their source
without running them and imports a module when one of its names is first asked for, so that
``from tapeid.control import load_design`` does not pay for the controller runtime.
"""

from __future__ import annotations

import ast
from collections.abc import Callable, Mapping, Sequence
from importlib import import_module
from importlib.util import find_spec
from types import MappingProxyType

#: How a module's list of public names begins (tests/test_house.py holds every module to it).
ALL_STATEMENT = "\n__all__ = ["


def module_all(package: str, module: str) -> tuple[str, ...]:
    """The ``__all__`` of ``package.module``, read from its source without importing it: the literal
    list of strings of its top-level ``__all__ = [...]`` statement."""
    spec = find_spec(f"{package}.{module}")
    source = spec.loader.get_source(spec.name) if spec is not None and spec.loader is not None else None
    start = -1 if source is None else source.find(ALL_STATEMENT)
    if start < 0:
        raise ImportError(f"{package}.{module} has no top-level '__all__ = [...]' of its public names")
    start += len(ALL_STATEMENT) - 1
    # a public name holds no bracket, so the list ends at the first "]"
    names = ast.literal_eval(source[start:source.index("]", start) + 1])
    return tuple(names)


def first_use(package: str, modules: Sequence[str]) -> tuple[Callable[[str], object], Mapping[str, str]]:
    """The module ``__getattr__`` of ``package`` and the names it serves (name -> module): every name
    of the ``__all__`` of each of ``modules`` (private modules of ``package``), taken from
    ``package.module`` when it is first asked for."""
    table = MappingProxyType({name: module for module in modules for name in module_all(package, module)})

    def __getattr__(name: str) -> object:
        if name in table:
            return getattr(import_module(f"{package}.{table[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__, table
