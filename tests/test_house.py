"""The house rules on files and on faces, read from the syntax trees of tapeid's modules.

Files: the computing packages return objects, only the edge writes. Every module of tapeid/model,
control, lab, ident, tune, diagnose and generator2 is read (its syntax tree, so that a docstring or a comment
that names a writer is not taken for one) for what writes a file: ``open`` with a writing mode,
``write_text``/``write_bytes``, ``savefig``, ``np.save``/``savez``/``savetxt``, ``to_csv``,
``mkdir``, the writers of `tapeid.atomic` and `tapeid.artefacts`, ``write_dataset``,
``json.dump``/``tomli_w.dump``, temporary folders, renames and removals. The edge (tapeid/commands,
tapeid/report, tapeid/artefacts.py, tapeid/outputs.py, tapeid/atomic.py) is not read.

Faces: each package's ``__init__`` is its one public face and its modules are private
(``_name.py``); a module of tapeid imports another package only through its face
(``from tapeid.model import PlantParameters``), never its private modules (``tapeid.model._physics``)
nor its private names (``from tapeid.lab import _trimmed``). Its own package's private modules
it imports by their path. An import inside a function says why on its line (a heavy library on
first use). Each finding is reported as ``path:line: text``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMPUTING = ("model", "control", "lab", "ident", "tune", "diagnose", "generator2")

#: Methods whose call writes (or removes) a file whatever they are called on.
WRITING_METHODS = frozenset({
    "write_text", "write_bytes", "savefig", "savetxt", "savez", "savez_compressed", "to_csv", "to_excel",
    "to_parquet", "mkdir", "makedirs", "touch", "unlink", "rmdir", "rmtree", "symlink_to", "atomic_open",
    "write_json", "write_dataset", "write_dataset_folder", "write_figure", "write_design", "savemat", "tofile",
    "mkdtemp", "mkstemp", "NamedTemporaryFile", "TemporaryDirectory", "copyfile", "copytree",
})
#: ``module.function`` calls that write, where the bare name is common (``str.replace``, ``dict.save``).
WRITING_FUNCTIONS = frozenset({
    ("np", "save"), ("numpy", "save"), ("os", "replace"), ("os", "rename"), ("os", "remove"), ("shutil", "move"),
    ("shutil", "copy"), ("shutil", "copy2"), ("json", "dump"), ("tomli_w", "dump"), ("pickle", "dump"),
})
#: Modules whose import brings the edge's writers into a computing module.
WRITING_MODULES = frozenset({"tapeid.atomic", "tapeid.artefacts", "tapeid.outputs"})
#: Lines allowed to write, with the reason. The key is (path, the line's text without indentation).
ALLOWED = {
    ("tapeid/model/_codegen.py", "with tempfile.TemporaryDirectory() as tmp:"):
        "the compile cache: CasADi generates the C source into a temporary folder, removed at once",
    ("tapeid/model/_codegen.py", "target.parent.mkdir(parents=True, exist_ok=True)"):
        "the compile cache's folder ($TAPEID_CACHE), not an output",
    ("tapeid/model/_codegen.py", "os.replace(partial, target)  # atomic: a concurrent process never loads half a file"):
        "the compiled function put into the cache, not an output",
    ("tapeid/model/_codegen.py", 'with open(target.with_suffix(".lock"), "a") as handle:'):
        "the compile cache's lock (an empty file the compiles of one library queue on), not an output",
}


def _mode_writes(node: ast.Call) -> bool:
    """``open(path, MODE)`` / ``path.open(MODE)`` / ``io.open``: a mode with w, a, x or +."""
    is_method = isinstance(node.func, ast.Attribute)
    args = list(node.args[0:1] if is_method else node.args[1:2])
    args += [k.value for k in node.keywords if k.arg == "mode"]
    for a in args:
        if isinstance(a, ast.Constant) and isinstance(a.value, str):
            return any(c in a.value for c in "wax+")
        return True  # a mode computed at run time: assume it may write
    return False


def _writes(node: ast.AST) -> bool:
    if isinstance(node, ast.Import):
        return any(a.name in WRITING_MODULES for a in node.names)
    if isinstance(node, ast.ImportFrom):
        names = {f"{node.module}.{a.name}" for a in node.names} | {node.module or ""}
        return bool(names & WRITING_MODULES)
    if not isinstance(node, ast.Call):
        return False
    f = node.func
    if isinstance(f, ast.Name):
        return f.id in WRITING_METHODS or (f.id == "open" and _mode_writes(node))
    if isinstance(f, ast.Attribute):
        if f.attr in WRITING_METHODS:
            return True
        if f.attr == "open":
            if isinstance(f.value, ast.Name) and f.value.id == "os":  # os.open(path, flags): writes with these
                return any(isinstance(n, ast.Attribute) and n.attr in ("O_WRONLY", "O_RDWR", "O_CREAT", "O_APPEND")
                           for a in node.args[1:] for n in ast.walk(a))
            return _mode_writes(node)
        return isinstance(f.value, ast.Name) and (f.value.id, f.attr) in WRITING_FUNCTIONS
    return False


def file_writes(source: str, path: str = "<string>") -> list[str]:
    """``path:line: text`` of every statement of ``source`` that writes a file (not in `ALLOWED`)."""
    lines = source.splitlines()
    found = []
    for node in ast.walk(ast.parse(source, path)):
        if _writes(node):
            text = lines[node.lineno - 1].strip()
            if (path, text) not in ALLOWED:
                found.append(f"{path}:{node.lineno}: {text}")
    return sorted(set(found), key=lambda s: int(s.split(":")[1]))


def _computing_modules() -> list[Path]:
    return sorted(p for pkg in COMPUTING for p in (ROOT / "tapeid" / pkg).rglob("*.py"))


def test_no_computing_module_writes_a_file():
    assert len(_computing_modules()) > 40  # the packages are there and read
    found = [hit for p in _computing_modules()
             for hit in file_writes(p.read_text(encoding="utf-8"), p.relative_to(ROOT).as_posix())]
    assert not found, "a computing module writes a file (return the object; tapeid/artefacts.py writes):\n" + \
        "\n".join(found)


def test_every_allowed_line_is_still_there():
    """An allowance outlives its line only by mistake: each must name a line of its file."""
    for (path, text), why in ALLOWED.items():
        assert why and text in [ln.strip() for ln in (ROOT / path).read_text(encoding="utf-8").splitlines()], path


WRITERS = '''\
def f(path, fig, frame, arr, design):
    with open(path, "w") as fh:
        fh.write("x")
    with path.open(mode="ab") as fh:
        pass
    path.write_text("x")
    path.parent.mkdir(parents=True)
    fig.savefig(path)
    np.savez(path, a=arr)
    np.save(path, arr)
    frame.to_csv(path)
    atomic_open(path, "wb")
    os.replace(path, path)
    json.dump({}, path)
    from tapeid.atomic import write_text
    import tapeid.artefacts
'''
READERS = '''\
"""A docstring that names open(path, "w"), savefig and write_text is no writer."""
def g(path, s, design):
    # a comment: path.write_text("x")
    with open(path) as fh:
        fh.read()
    with open(path, "rb") as fh:
        fh.read()
    with path.open() as fh:
        pass
    t = s.replace("a", "b")
    d = dataclasses.replace(design, name="x")
    text = json.dumps({})
    from tapeid.errors import ParameterError
'''


def test_the_check_finds_each_writer_and_no_reader():
    found = file_writes(WRITERS, "w.py")
    expected = [2, 4, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16]
    assert [int(h.split(":")[1]) for h in found] == expected, found
    assert found[0] == 'w.py:2: with open(path, "w") as fh:'
    assert file_writes(READERS, "r.py") == []
    # a writer added back into a computing module's source is named with its file and line
    src = (ROOT / "tapeid" / "diagnose" / "_plots.py").read_text(encoding="utf-8")
    n = len(src.splitlines())
    hits = file_writes(src + "\n\ndef save(fig, path):\n    fig.savefig(path)\n", "tapeid/diagnose/_plots.py")
    assert hits == [f"tapeid/diagnose/_plots.py:{n + 4}: fig.savefig(path)"]
    # an allowance holds for its own line only
    codegen = "tapeid/model/_codegen.py"
    assert file_writes("target.parent.mkdir(parents=True, exist_ok=True)\n", codegen) == []
    assert file_writes("target.mkdir()\n", codegen) == [f"{codegen}:1: target.mkdir()"]


# ----------------------------------------------------------------------------------- faces

#: The packages of tapeid, each with its face (``__init__``) and private modules.
PACKAGES = ("model", "control", "lab", "ident", "tune", "diagnose", "generator2", "data", "report", "commands")


def _imported(node: ast.AST, here: list[str]) -> list[tuple[str, str | None]]:
    """``(module, name)`` of what an import statement takes (``name`` None for ``import module``);
    a relative import is resolved against ``here``, the module's package path."""
    if isinstance(node, ast.Import):
        return [(a.name, None) for a in node.names]
    if isinstance(node, ast.ImportFrom):
        base = here[:len(here) - node.level + 1] if node.level else []
        module = ".".join(base + ([node.module] if node.module else []))
        return [(module, a.name) for a in node.names]
    return []


def private_imports(source: str, path: str) -> list[str]:
    """``path:line: text`` of every import in ``source`` (the module at ``path``, relative to the
    repository) of another package's private module or private name."""
    parts = Path(path).with_suffix("").parts  # ("tapeid", "ident", "_engine") or ("tapeid", "cli")
    own = parts[1] if len(parts) > 2 else None
    lines = source.splitlines()
    found = []
    for node in ast.walk(ast.parse(source, path)):
        for module, name in _imported(node, list(parts[:-1])):
            dotted = module.split(".") + ([name] if name else [])
            if dotted[0] != "tapeid" or len(dotted) < 3 or dotted[1] not in PACKAGES or dotted[1] == own:
                continue
            if any(p.startswith("_") for p in dotted[2:]):
                found.append(f"{path}:{node.lineno}: {lines[node.lineno - 1].strip()}")
    return sorted(set(found), key=lambda s: int(s.split(":")[1]))


def _tapeid_modules() -> list[Path]:
    return sorted((ROOT / "tapeid").rglob("*.py"))


def test_no_module_imports_another_package_past_its_face():
    assert len(_tapeid_modules()) > 80
    found = [hit for p in _tapeid_modules()
             for hit in private_imports(p.read_text(encoding="utf-8"), p.relative_to(ROOT).as_posix())]
    assert not found, "an import past another package's face (import the name from tapeid.PACKAGE):\n" + \
        "\n".join(found)


def test_every_module_of_a_package_is_private():
    public = [p.relative_to(ROOT).as_posix() for pkg in PACKAGES for p in (ROOT / "tapeid" / pkg).glob("*.py")
              if p.name != "__init__.py" and not p.name.startswith("_")]
    assert not public, f"a package's modules are private (_name.py); its __init__ is the face: {public}"


PAST_THE_FACE = '''\
from tapeid.model._physics import TransportModel
from tapeid.lab import _trimmed
import tapeid.lab._faults
from tapeid.control import ControllerDesign, _Ctx
def f():
    from tapeid.diagnose._where import where
    from ..model._sampled import zoh_sample
'''
THROUGH_THE_FACE = '''\
"""A docstring that names tapeid.model._physics is no import."""
from tapeid.model import TransportModel
from tapeid.ident._engine import engine_problem
from tapeid.ident import _fit_logs
from tapeid.errors import ParameterError
import tapeid.control
from ._selection import Selector
'''


def test_the_face_check_finds_each_import_past_a_face_and_no_other():
    found = private_imports(PAST_THE_FACE, "tapeid/ident/_x.py")
    assert [int(h.split(":")[1]) for h in found] == [1, 2, 3, 4, 6, 7], found
    assert found[0] == "tapeid/ident/_x.py:1: from tapeid.model._physics import TransportModel"
    assert private_imports(THROUGH_THE_FACE, "tapeid/ident/_x.py") == []
    # a top-level module (tapeid/cli.py) has no package of its own: every private module is another's
    assert private_imports("from tapeid.commands._lab import register\n", "tapeid/cli.py") == \
        ["tapeid/cli.py:1: from tapeid.commands._lab import register"]
    # a bad line added to a real module is named with its file and line
    src = (ROOT / "tapeid" / "report" / "_pipeline.py").read_text(encoding="utf-8")
    n = len(src.splitlines())
    hits = private_imports(src + "\nfrom tapeid.ident._identify import identify\n", "tapeid/report/_pipeline.py")
    assert hits == [f"tapeid/report/_pipeline.py:{n + 2}: from tapeid.ident._identify import identify"]


def unexplained_local_imports(source: str, path: str) -> list[str]:
    """Imports inside a function with no comment on their line: a module imports at its top, and
    one that waits for its first use (a heavy library, asked for by a figure) says why."""
    lines = source.splitlines()
    local = {node.lineno for fn in ast.walk(ast.parse(source)) if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
             for node in ast.walk(fn) if isinstance(node, (ast.Import, ast.ImportFrom))}  # nested functions: once
    return [f"{path}:{n}: {lines[n - 1].strip()}" for n in sorted(local) if "#" not in lines[n - 1]]


def test_an_import_inside_a_function_says_why():
    """Outside the commands (whose modules import nothing numerical, so that ``tapeid --help`` is quick)."""
    found = []
    for p in _tapeid_modules():
        rel = p.relative_to(ROOT).as_posix()
        if rel.startswith("tapeid/commands/") or rel == "tapeid/cli.py":
            continue
        found += unexplained_local_imports(p.read_text(), rel)
    assert not found, "\n".join(found)
    bad = ("def f():\n    from tapeid import plotting\n    import numpy  # the reason\n"
           "    def g():\n        import scipy\n")
    assert unexplained_local_imports(bad, "x.py") == ["x.py:2: from tapeid import plotting", "x.py:5: import scipy"]


def source_tree_reaches(source: str, path: str) -> list[str]:
    """``path:line: text`` of each place where a module finds files by its own location (``__file__``)
    or changes the import path (``sys.path``): after ``pip install .`` there is no source tree around
    the package (no tests/, benchmarks/, design/), so the library's data are package data
    (`importlib.resources`) and its modules are packages' modules."""
    lines = source.splitlines()
    found = set()
    for node in ast.walk(ast.parse(source, path)):
        if (isinstance(node, ast.Name) and node.id == "__file__") or (
                isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name)
                and node.value.id == "sys"):
            found.add(node.lineno)
    return [f"{path}:{n}: {lines[n - 1].strip()}" for n in sorted(found)]


def test_the_library_stands_alone():
    found = [hit for p in _tapeid_modules()
             for hit in source_tree_reaches(p.read_text(encoding="utf-8"), p.relative_to(ROOT).as_posix())]
    assert not found, "a module reaches into the source tree (ship package data, import packages):\n" + "\n".join(found)
    bad = ('"""Names __file__ and sys.path in a docstring only."""\nimport sys\nfrom pathlib import Path\n'
           'ROOT = Path(__file__).parents[2]\nsys.path.insert(0, str(ROOT / "tests"))\nprint(sys.argv)\n')
    assert source_tree_reaches(bad, "x.py") == ["x.py:4: ROOT = Path(__file__).parents[2]",
                                                 'x.py:5: sys.path.insert(0, str(ROOT / "tests"))']
    # the design the blind check runs by default ships with the package, the same file as design/paper.toml
    from tapeid.control import find_design

    shipped = find_design()
    # inside the installed package (site-packages in CI, the source tree in an editable install)
    assert shipped.parts[-4:] == ("tapeid", "control", "designs", "paper.toml")
    assert (ROOT / "tapeid" / "control" / "designs" / "paper.toml").read_bytes() == shipped.read_bytes()
    assert shipped.read_bytes() == (ROOT / "design" / "paper.toml").read_bytes()



#: The package faces held to one list per public name (the commands' face renames each module's ``register``).
FACES = tuple(p for p in PACKAGES if p != "commands")


def _defined(tree: ast.Module) -> set[str]:
    """Names a module binds at its top level by ``def``, ``class`` or assignment (not by import)."""
    out = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        out |= {t.id for t in targets if isinstance(t, ast.Name)}
    return out


def face_lists(source: str, path: str) -> tuple[list[str], list[str], list[str]]:
    """What a package face (``__init__``) holds besides its docstring: ``(findings, eager, lazy)``, the
    eager modules star-imported (``from tapeid.pkg._m import *``), the lazy ones named in its
    ``first_use`` table, and ``path:line: text`` of every other statement (a hand-kept list of names)."""
    lines = source.splitlines()
    package = Path(path).parent.name
    found, eager, lazy = [], [], []
    for k, node in enumerate(ast.parse(source).body):
        if k == 0 and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue  # the docstring
        if isinstance(node, ast.ImportFrom) and [a.name for a in node.names] == ["*"]:
            module = "." * node.level + (node.module or "")
            own = module.removeprefix(f"tapeid.{package}.") if not node.level else module.lstrip(".")
            if own.startswith("_") and "." not in own and own != module:
                eager.append(own)
                continue
        if isinstance(node, ast.ImportFrom) and node.module == "tapeid.lazy" and \
                [(a.name, a.asname) for a in node.names] == [("first_use", "_first_use")]:
            continue
        if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in getattr(node.targets[0], "elts", [])] == \
                ["__getattr__", "_ON_FIRST_USE"] and isinstance(node.value, ast.Call) and \
                getattr(node.value.func, "id", None) == "_first_use":
            modules = node.value.args[1] if len(node.value.args) == 2 else None
            if isinstance(modules, ast.Tuple) and all(isinstance(e, ast.Constant) for e in modules.elts):
                lazy += [e.value for e in modules.elts]
                continue
        if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == ["__all__"] and \
                not isinstance(node.value, (ast.List, ast.Tuple, ast.Set)) and "dir()" in ast.unparse(node.value):
            continue  # derived from what the star imports (and the lazy table) bound
        found.append(f"{path}:{node.lineno}: {lines[node.lineno - 1].strip()}")
    return found, eager, lazy


BAD_FACE = '''\
"""Face."""
from tapeid.x._a import *
from tapeid.x._b import name
from tapeid.lazy import first_use as _first_use
__getattr__, _ON_FIRST_USE = _first_use(__name__, ("_c",))
__all__ = ["name"]
__all__ = sorted([s for s in dir() if not s.startswith("_")] + list(_ON_FIRST_USE))
'''


def test_a_public_name_is_listed_once():
    """scipy's way: the ``__all__`` of the private module that defines a name is the one list of it; the face
    star-imports its modules (the heavy ones it names in a table of module names, `tapeid.lazy.first_use`,
    which reads their ``__all__`` without importing them) and derives its ``__all__``."""
    import importlib

    from tapeid.lazy import ALL_STATEMENT, module_all

    found = []
    for package in FACES:
        folder = ROOT / "tapeid" / package
        hits, eager, lazy = face_lists((folder / "__init__.py").read_text(), f"tapeid/{package}/__init__.py")
        found += hits
        owner: dict[str, str] = {}
        for p in sorted(folder.glob("_*.py")):
            if p.name == "__init__.py":
                continue
            source = p.read_text(encoding="utf-8")
            tree = ast.parse(source)
            lists = [n for n in tree.body if isinstance(n, (ast.Assign, ast.AugAssign)) and
                     "__all__" in [getattr(t, "id", None) for t in getattr(n, "targets", [getattr(n, "target", None)])]]
            rel = p.relative_to(ROOT).as_posix()
            if p.stem not in eager + lazy:
                found += [f"{rel}:{n.lineno}: an __all__ its face does not take" for n in lists]
                continue
            if len(lists) != 1 or ALL_STATEMENT not in "\n" + source:
                found.append(f"{rel}: needs one top-level '__all__ = [...]' (has {len(lists)})")
                continue
            names = module_all(f"tapeid.{package}", p.stem)
            found += [f"{rel}: __all__ names {n!r}, which it does not define" for n in names if n not in _defined(tree)]
            found += [f"{rel}: {n!r} is also in {owner[n]}'s __all__" for n in names if n in owner]
            owner.update(dict.fromkeys(names, p.stem))
        face = importlib.import_module(f"tapeid.{package}")
        if sorted(face.__all__) != sorted(owner):
            found.append(f"tapeid/{package}: __all__ is not its modules' lists")
    assert not found, "one list per public name: the defining module's __all__\n" + "\n".join(found)
    bad = BAD_FACE
    assert face_lists(bad, "tapeid/x/__init__.py") == (
        ["tapeid/x/__init__.py:3: from tapeid.x._b import name", 'tapeid/x/__init__.py:6: __all__ = ["name"]'],
        ["_a"], ["_c"])


#: Libraries that take most of a second each to import: the test modules and the faces they import
#: leave them to the tests that use them, so that collecting the tests stays quick.
HEAVY = ("scipy.signal", "scipy.optimize", "scipy.stats", "cvxpy", "matplotlib", "control", "hypothesis", "nbformat",
         "nbclient", "websocket")


def test_collecting_the_tests_imports_no_heavy_library():
    """Every test module imported as pytest collects it (in a fresh interpreter): none of `HEAVY` is loaded."""
    import os
    import subprocess
    import sys

    code = ("import importlib, pathlib, sys; sys.path.insert(0, 'tests'); "
            "[importlib.import_module(p.stem) for p in sorted(pathlib.Path('tests').glob('test_*.py'))]; "
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}).stdout
    assert out.strip() == "[]", f"collecting the tests imports {out.strip()}: import it in the tests that use it"
