"""Compile a CasADi `Function` to C once and load it back, with an on-disk cache.

The generated code is hashed, so a changed model compiles anew and an unchanged one loads in
milliseconds. The cache lives in ``$TAPEID_CACHE`` or ``~/.cache/tapeid``. Without a C compiler
the function is returned as it is (CasADi's virtual machine), with a warning: slower, same result.
"""

from __future__ import annotations

__all__ = ["compiled"]

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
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
    cc = _compiler()
    if cc is None:
        warnings.warn("no C compiler found (cc, gcc, clang): simulating in CasADi's virtual machine, "
                      "which is correct but about 10x slower", RuntimeWarning, stacklevel=2)
        return function
    name = function.name()
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            c_file = function.generate(f"{name}.c", {"with_header": False})
            source = Path(tmp, c_file).read_bytes()
        finally:
            os.chdir(cwd)
        digest = hashlib.sha256(source + " ".join(flags).encode() + ca.__version__.encode()).hexdigest()[:20]
        target = cache_dir() / f"{name}-{digest}.so"
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            partial = target.with_suffix(f".{os.getpid()}.tmp")
            cmd = [cc, *flags, "-shared", "-fPIC", "-o", str(partial), str(Path(tmp, c_file)), "-lm"]
            result = subprocess.run(cmd, capture_output=True, text=True)
            if result.returncode != 0:
                warnings.warn(f"compiling {name} failed ({' '.join(cmd)}): {result.stderr.strip()[:500]}; "
                              "falling back to CasADi's virtual machine", RuntimeWarning, stacklevel=2)
                return function
            os.replace(partial, target)  # atomic: a concurrent process never loads half a file
    return ca.external(name, str(target))
