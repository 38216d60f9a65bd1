"""Compile a CasADi `Function` to C once and load it back, with an on-disk cache.

The generated code is hashed, so a changed model compiles anew and an unchanged one loads in
milliseconds; `compiled_library` compiles any C text (CasADi's generated functions with a driver
of the caller's) and may key the cache by what the text depends on, so that a cached library is
loaded without building its text. The cache lives in ``$TAPEID_CACHE`` or ``~/.cache/tapeid``. Without a C compiler
the function is returned as it is (CasADi's virtual machine), with a warning: slower, same result.
"""

from __future__ import annotations

__all__ = ["compiled", "compiled_library", "generated_source", "openmp_flags"]

import contextlib
import functools
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None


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


#: Statements of a generated function per compiled part (`split_functions`).
PART_LINES = 300
#: A split function keeps at most this many values on its stack (64 kB), more on the heap (a
#: thread's stack may be small).
STACK_SCALARS = 8192
_SX_FUNCTION = re.compile(r"^static int (casadi_f\d+)\(const casadi_real\*\* arg, casadi_real\*\* res, "
                          r"casadi_int\* iw, casadi_real\* w, int mem\) \{$")
_SX_STATEMENT = re.compile(r"^  (a\d+=.*;|if \(res\[\d+\]!=0\) res\[\d+\]\[\d+\]=a\d+;)$")
_SX_SCALAR = re.compile(r"\ba(\d+)\b")


def split_functions(text: str, part_lines: int = PART_LINES) -> str:
    """CasADi's C text with each long straight-line function (an SX function: scalar statements on
    its locals ``a0, a1, ...``) cut into parts of ``part_lines`` statements that share those
    values in one array.

    Why: gcc's register allocation grows much faster than the length of a function; one sample of
    the logs fit with its sensitivities is ~55,000 statements in one function, 22 s at -O1, and
    7 s as parts of 300 (each compiled on its own: ``noinline``), with the same operations in the
    same order, so the same numbers to the bit, and the run time within a few per cent. A function
    of any other form (an MX function, a call, a loop) is left as it is.
    """
    lines = text.split("\n")
    out, i, changed = [], 0, False
    while i < len(lines):
        m = _SX_FUNCTION.match(lines[i])
        j = i + 1
        n_scalars = 0
        while m and j < len(lines) and lines[j].startswith("  casadi_real a"):
            n_scalars += lines[j].count(",") + 1
            j += 1
        k = j
        while m and k < len(lines) and _SX_STATEMENT.match(lines[k]):
            k += 1
        if (not m or n_scalars == 0 or k - j <= part_lines or k + 1 >= len(lines)
                or lines[k] != "  return 0;" or lines[k + 1] != "}"):
            out.append(lines[i])
            i += 1
            continue
        name, body = m.group(1), [_SX_SCALAR.sub(_indexed, ln) for ln in lines[j:k]]
        parts = [body[q:q + part_lines] for q in range(0, len(body), part_lines)]
        for q, part in enumerate(parts):
            out.append(f"static TAPEID_NOINLINE void {name}_part{q}(const casadi_real** arg, casadi_real** res, "
                       "casadi_real* TAPEID_RESTRICT a) {")
            out += part
            out.append("}")
        out.append(lines[i])
        if n_scalars <= STACK_SCALARS:
            out.append(f"  casadi_real a[{n_scalars}];")
        else:
            out += [f"  casadi_real* a = (casadi_real*) malloc({n_scalars} * sizeof(casadi_real));", "  if (!a) return 1;"]
        out += [f"  {name}_part{q}(arg, res, a);" for q in range(len(parts))]
        out += ["  free(a);"] if n_scalars > STACK_SCALARS else []
        out += ["  return 0;", "}"]
        i, changed = k + 2, True
    if not changed:
        return text
    return SPLIT_PRELUDE + "\n".join(out)


def _indexed(m: re.Match) -> str:
    return f"a[{int(m.group(1))}]"  # a0010 is a[10], not the octal a[0010]


SPLIT_PRELUDE = """#include <stdlib.h>
#if defined(__GNUC__) || defined(__clang__)
#define TAPEID_NOINLINE __attribute__((noinline))
#define TAPEID_RESTRICT __restrict__
#else
#define TAPEID_NOINLINE
#define TAPEID_RESTRICT
#endif
"""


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
    target.parent.mkdir(parents=True, exist_ok=True)
    with _compile_lock(target):
        if target.exists():  # another process compiled it while this one waited
            return target
        return _compile(cc, name, text if text is not None else source(), flags, target)


@contextlib.contextmanager
def _compile_lock(target: Path):
    """Held while ``target`` is compiled: processes that need the same library at the same time (the
    test suite's workers, a batch's) wait for one compile instead of each running its own. Without
    ``fcntl`` (Windows) there is no lock: the compiles then race, and the last rename wins."""
    if fcntl is None:
        yield
        return
    with open(target.with_suffix(".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _compile(cc: str, name: str, text: str, flags: tuple[str, ...], target: Path) -> Path | None:
    text = split_functions(text)
    partial = target.with_suffix(f".{os.getpid()}.tmp")
    # the source on the compiler's standard input: no source file is written
    cmd = [cc, *flags, "-shared", "-fPIC", "-o", str(partial), "-x", "c", "-", "-lm"]
    result = subprocess.run(cmd, input=text, capture_output=True, text=True)
    if result.returncode != 0:
        warnings.warn(f"compiling {name} failed ({' '.join(cmd)}): {result.stderr.strip()[:500]}; "
                      "falling back to CasADi's virtual machine", RuntimeWarning, stacklevel=3)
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
