"""Compile a CasADi `Function` to C once and load it back, with an on-disk cache.

The generated code is hashed, so a changed model compiles anew and an unchanged one loads in
milliseconds; `compiled_library` compiles any C text (CasADi's generated functions with a driver
of the caller's) and may key the cache by what the text depends on, so that a cached library is
loaded without building its text. The cache lives in ``$TAPEID_CACHE`` or ``~/.cache/tapeid``. Without a C compiler
the function is returned as it is (CasADi's virtual machine), with a warning: slower, same result.
"""

from __future__ import annotations

__all__ = ["compiled", "compiled_library", "generated_source", "openmp_flags"]

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca


def cache_dir() -> Path:
    """Folder for compiled functions."""
    root = os.environ.get("TAPEID_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "tapeid")
    return Path(root) / "codegen"


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def compiled(function: ca.Function, flags: tuple[str, ...] = ("-O2",)) -> ca.Function:
    """``function`` as generated, compiled C (cached), or unchanged when no compiler is found."""
    name = function.name()

    def source() -> str:
        # CasADi's file as ``generate`` writes it (its header included): the cache's hashes of the
        # functions compiled before `compiled_library` stay valid
        with tempfile.TemporaryDirectory() as tmp:
            cwd = os.getcwd()
            try:
                os.chdir(tmp)
                c_file = function.generate(f"{name}.c", {"with_header": False})
                return Path(tmp, c_file).read_text()
            finally:
                os.chdir(cwd)

    target = compiled_library(name, source, flags)
    return function if target is None else ca.external(name, str(target))


def generated_source(*functions: ca.Function, name: str | None = None) -> str:
    """The C source CasADi generates for ``functions`` (one file, no header), as text."""
    generator = ca.CodeGenerator(f"{name or functions[0].name()}.c", {"with_header": False})
    for function in functions:
        generator.add(function)
    return generator.dump()


def compiled_library(name: str, source: Callable[[], str], flags: tuple[str, ...] = ("-O2",),
                     key: str | None = None) -> Path | None:
    """The shared library compiled from the C text ``source()``, cached on disk; None without a
    compiler or when the compile fails (with a warning: the caller falls back to CasADi's virtual
    machine).

    The cache is keyed by the source's hash, or by ``key`` when given: everything the source
    depends on, so that a library in the cache is loaded without building its source (building
    the expression graph of a large function takes seconds; the caller's key must change with
    whatever changes the source).
    """
    cc = _compiler()
    if cc is None:
        warnings.warn("no C compiler found (cc, gcc, clang): simulating in CasADi's virtual machine, "
                      "which is correct but about 10x slower", RuntimeWarning, stacklevel=2)
        return None
    salt = (" ".join(flags) + ca.__version__).encode()
    text = None
    if key is None:
        text = source()
        digest = hashlib.sha256(text.encode() + salt).hexdigest()[:20]
    else:
        digest = hashlib.sha256(b"key:" + key.encode() + salt).hexdigest()[:20]
    target = cache_dir() / f"{name}-{digest}.so"
    if target.exists():
        return target
    text = source() if text is None else text
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_suffix(f".{os.getpid()}.tmp")
    # the source on the compiler's standard input: no source file is written
    cmd = [cc, *flags, "-shared", "-fPIC", "-o", str(partial), "-x", "c", "-", "-lm"]
    result = subprocess.run(cmd, input=text, capture_output=True, text=True)
    if result.returncode != 0:
        warnings.warn(f"compiling {name} failed ({' '.join(cmd)}): {result.stderr.strip()[:500]}; "
                      "falling back to CasADi's virtual machine", RuntimeWarning, stacklevel=2)
        return None
    os.replace(partial, target)  # atomic: a concurrent process never loads half a file
    return target


@functools.lru_cache(maxsize=1)
def openmp_flags() -> tuple[str, ...]:
    """``("-fopenmp",)`` when the compiler builds OpenMP code, else ``()`` (its pragmas are then
    ignored and the loops run on one thread)."""
    cc = _compiler()
    ok = cc is not None and subprocess.run(
        [cc, "-fopenmp", "-x", "c", "-", "-o", os.devnull],
        input="#include <omp.h>\nint main(void) { return omp_get_max_threads() < 1; }\n",
        capture_output=True, text=True).returncode == 0
    return ("-fopenmp",) if ok else ()
