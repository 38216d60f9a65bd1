"""Where tapeid may write: output checks before any computing, ownership, and a lock per output.

The writers of `tapeid.atomic` put bytes on disk; this module decides whether a path may be
written at all, so that every command refuses a bad output in one line (`OutputError`, exit
status 2) *before* its work, and never replaces a file it did not write:

* An output **folder** that tapeid writes holds ``.tapeid-manifest.json``: the relative path and
  SHA-256 of every file tapeid put there. A file in the way of an output is replaced only when
  the manifest lists it with the hash it has now (tapeid wrote it and nobody edited it since), and
  only with ``--overwrite`` where the command asks for it; anything else is refused with its name,
  whatever the options say.
* A file goes into such a folder through `publish`: written under a temporary name
  (``.NAME.tapeid-XXXXXXXX.tmp``), its hash added to the manifest's ``pending`` table, renamed
  into place, then moved to ``files``. A run killed at any instant (SIGKILL, the OOM killer, a lost
  Dask worker) leaves each file either listed or under a temporary name; the next run into the
  folder removes those and settles ``pending`` under its lock (`settle`), so it is never refused
  by a file tapeid wrote itself. Paths are named relative to the folder, so ``-o fit/``,
  ``-o ./fit``, an absolute path and a symbolic link to the folder record the same files.
* An output **file** outside such a folder (``tapeid tune -o tuned.toml``) carries its own marker:
  a first line ``# written by tapeid ... sha256=<hash of the rest>``; the same rule applies.
* ``lock(path)`` holds an exclusive ``flock`` on a lock file for the run; a second run into the
  same output is refused with a clear message instead of mixing its files with the first's.

Files are created with the modes of the user's umask (folders 0777 & ~umask, files 0666 & ~umask).
"""

from __future__ import annotations

import contextlib
import errno
import glob
import hashlib
import json
import os
import re
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from tapeid.atomic import dumps_json, file_mode, is_temporary, stage_bytes, write_text
from tapeid.errors import OutputError

MANIFEST = ".tapeid-manifest.json"
MANIFEST_SCHEMA = "tapeid-manifest/1"
LOCK = ".tapeid-lock"
#: First-line marker of a single output file tapeid owns (a TOML/Python comment).
MARKER_PREFIX = "# written by tapeid"
_REPLACE_HINT = "pass --overwrite to replace tapeid's earlier output"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ----------------------------------------------------------------------------------- manifest
#
# The manifest is ``{"schema", "files": {rel: sha256}}``, plus ``"pending": {rel: sha256}`` while a
# `Publication` renames its files into place. A file is tapeid's own when its hash is the one
# ``files`` or ``pending`` lists: a process killed at any instant of a publication leaves every
# file it renamed listed (``pending`` is written before the first rename) and every file it did
# not rename under a temporary name (`tapeid.atomic.is_temporary`) that `settle` removes.


def _read_doc(folder: Path) -> dict | None:
    """The manifest's ``files`` and ``pending`` tables (each ``{rel: sha256}``); None without a manifest."""
    try:
        doc = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {"files": {}, "pending": {}}
    out = {}
    for key in ("files", "pending"):
        table = doc.get(key) if isinstance(doc, dict) else None
        out[key] = {str(k): str(v) for k, v in table.items()} if isinstance(table, dict) else {}
    return out


def read_manifest(folder: str | os.PathLike) -> dict[str, str] | None:
    """``{relative path: sha256}`` of the files tapeid wrote into ``folder``; None without a manifest."""
    doc = _read_doc(Path(folder))
    return None if doc is None else doc["files"]


def _owned_hashes(folder: Path) -> dict[str, set[str]] | None:
    """Every hash a file of ``folder`` may have and be tapeid's (``files`` and ``pending``); None without a manifest."""
    doc = _read_doc(folder)
    if doc is None:
        return None
    out: dict[str, set[str]] = {}
    for table in (doc["files"], doc["pending"]):
        for rel, h in table.items():
            out.setdefault(rel, set()).add(h)
    return out


def _write_manifest(folder: Path, files: Mapping[str, str], pending: Mapping[str, str] | None = None) -> None:
    doc: dict = {"schema": MANIFEST_SCHEMA, "files": dict(sorted(files.items()))}
    if pending:
        doc["pending"] = dict(sorted(pending.items()))
    write_text(folder / MANIFEST, json.dumps(doc, indent=1) + "\n")


def relative_name(folder: str | os.PathLike, path: str | os.PathLike) -> str:
    """``path`` as the manifest names it: relative to ``folder``, POSIX separators.

    ``path`` is relative to ``folder`` or absolute (then it must lie inside ``folder``, compared
    after resolving symbolic links, so ``fit/``, ``./fit`` and a link to it name the same files).
    """
    p = Path(path)
    if not p.is_absolute():
        rel = Path(os.path.normpath(p))
    else:
        base = Path(folder).resolve()
        try:
            rel = p.resolve().relative_to(base)
        except ValueError:
            try:  # a path that is not resolved yet (a file not written) under a resolved folder
                rel = Path(os.path.normpath(p)).relative_to(Path(os.path.abspath(folder)))
            except ValueError:
                raise ValueError(f"{path} is not inside the output folder {folder}") from None
    if rel.parts[:1] == ("..",) or rel.is_absolute():
        raise ValueError(f"{path} is not inside the output folder {folder}")
    return rel.as_posix()


def record(folder: str | os.PathLike, files: Iterable[str | os.PathLike] | None = None) -> None:
    """Add ``files`` (paths relative to ``folder``, or absolute paths inside it) with their hashes to the manifest.

    ``files=None``: every file under ``folder`` except the hidden ones (a folder tapeid has just
    written from scratch, e.g. a dataset before it is renamed into place). A file written into a
    folder tapeid owns goes through `publish` instead, which records it before it is in place.
    """
    folder = Path(folder)
    doc = _read_doc(folder) or {"files": {}, "pending": {}}
    known = doc["files"]
    if files is None:
        rels = [str(p.relative_to(folder).as_posix()) for p in folder.rglob("*") if p.is_file()
                and not any(part.startswith(".") for part in p.relative_to(folder).parts)]
    else:
        rels = [relative_name(folder, f) for f in files]
    for rel in rels:
        p = folder / rel
        if p.is_file():
            known[rel] = sha256_file(p)
        else:
            known.pop(rel, None)
    _write_manifest(folder, known, doc["pending"])


def is_owned(folder: Path, rel: str, manifest: Mapping[str, Any] | None = None) -> bool:
    """True when ``folder/rel`` is a file tapeid wrote there and nobody changed since.

    ``manifest``: `read_manifest`'s ``{rel: sha256}`` or ``{rel: {sha256, ...}}`` (read here when None).
    """
    manifest = _owned_hashes(folder) if manifest is None else manifest
    if not manifest or rel not in manifest:
        return False
    p = folder / rel
    if not p.is_file():
        return False
    known = manifest[rel]
    return sha256_file(p) in ({known} if isinstance(known, str) else known)


class Publication:
    """Files to put into an output folder as one step, each recorded in the manifest before it is in place.

    `write_bytes` (and `write_text`, `write_json`) writes a temporary file next to its
    destination at once; `commit` adds every hash to the manifest's ``pending`` table, renames
    the files into place in the order they were written (so the last one written, e.g.
    ``report.json``, is the last to appear), then moves them to ``files``. Use `publish`.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self._staged: dict[str, tuple[Path, str]] = {}

    def write_bytes(self, name: str | os.PathLike, data: bytes) -> Path:
        """Stage ``data`` as ``folder/name`` (``name`` relative to the folder, or absolute inside it); returns the destination."""
        rel = relative_name(self.folder, name)
        earlier = self._staged.pop(rel, None)
        if earlier is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(earlier[0])
        tmp = stage_bytes(self.folder / rel, data)
        self._staged[rel] = (tmp, hashlib.sha256(data).hexdigest())
        return self.folder / rel

    def write_text(self, name: str | os.PathLike, text: str) -> Path:
        return self.write_bytes(name, text.encode("utf-8"))

    def write_json(self, name: str | os.PathLike, doc: Any) -> Path:
        """Strict JSON (`tapeid.atomic.dumps_json`)."""
        return self.write_text(name, dumps_json(doc))

    def commit(self) -> None:
        if not self._staged:
            return
        doc = _read_doc(self.folder) or {"files": {}, "pending": {}}
        files, pending = doc["files"], doc["pending"]
        pending.update({rel: h for rel, (_, h) in self._staged.items()})
        _write_manifest(self.folder, files, pending)  # before any rename: a kill from here on leaves owned files
        for rel, (tmp, _) in self._staged.items():
            os.replace(tmp, self.folder / rel)
        for rel, (_, h) in self._staged.items():
            files[rel] = h
            pending.pop(rel, None)
        _write_manifest(self.folder, files, pending)
        self._staged = {}

    def abort(self) -> None:
        for tmp, _ in self._staged.values():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        self._staged = {}


@contextlib.contextmanager
def publish(folder: str | os.PathLike) -> Iterator[Publication]:
    """A `Publication` into ``folder``, committed when the block ends cleanly, its temporary files
    removed when it raises (a kill leaves them to `settle`)."""
    pub = Publication(folder)
    try:
        yield pub
    except BaseException:
        pub.abort()
        raise
    pub.commit()


def settle(folder: str | os.PathLike, prefixes: Iterable[str] = ()) -> None:
    """Tidy what a killed tapeid run left in ``folder`` (hold its `lock`): remove tapeid's temporary
    files there, under the sub-folders ``prefixes`` and in the sub-folders a publication was writing
    into, and resolve the manifest's ``pending`` table (a file with the hash it lists is recorded;
    the other entries are dropped)."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    doc = _read_doc(folder)
    found = [p for p in folder.iterdir() if p.is_file()]
    for pre in prefixes:
        found += [p for p in (folder / pre).rglob("*") if p.is_file()] if (folder / pre).is_dir() else []
    for sub in sorted({str(Path(rel).parent) for rel in (doc or {}).get("pending", {})} - {"."}):
        found += [p for p in (folder / sub).iterdir() if p.is_file()] if (folder / sub).is_dir() else []
    for p in found:
        if is_temporary(p.name):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(p)
    if doc is not None and doc["pending"]:
        files = doc["files"]
        for rel, h in doc["pending"].items():
            p = folder / rel
            if p.is_file() and sha256_file(p) == h:
                files[rel] = h
        _write_manifest(folder, files)


# ----------------------------------------------------------------------------------- checks


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def _check_not_in_inputs(flag: str, path: Path, inputs: Iterable[str | os.PathLike]) -> None:
    for src in inputs:
        src = Path(src)
        ds = src.parent if src.name == "dataset.toml" else src
        if (ds / "dataset.toml").is_file() and _inside(path, ds):
            raise OutputError(f"{flag} {path}: inside the dataset {ds} that this command reads; "
                              f"give an output outside it")


def _writable_folder(flag: str, folder: Path) -> None:
    """Refuse a folder that cannot be created or written, without creating anything."""
    probe = folder
    while not probe.exists():
        if probe.is_symlink():
            raise OutputError(f"{flag} {folder}: {probe} is a broken symbolic link")
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise OutputError(f"{flag} {folder}: {probe} is a file, not a folder; give a folder (created if missing)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {folder}: cannot write in {probe} (permission denied or a read-only "
                          f"file system); give a writable folder")
    try:  # /proc, /sys and friends claim to be writable: try a real file
        with open(os.path.join(probe, f".tapeid-probe-{os.getpid()}"), "wb"):
            pass
        os.unlink(os.path.join(probe, f".tapeid-probe-{os.getpid()}"))
    except OSError as exc:
        raise OutputError(f"{flag} {folder}: cannot create a file in {probe} ({exc.strerror or exc}); "
                          f"give a writable folder") from None


_DATASET_TEMP = re.compile(r"^\..+\.(tmp|old)-[a-z0-9_]{8}$")  # tapeid.data.write_dataset's folders beside a dataset


def _owned_inside(folder: Path, rel: str) -> bool:
    """True when ``folder/rel`` belongs to a folder tapeid wrote whole inside ``folder`` (a dataset
    with its own manifest, e.g. a case of ``blindcheck -o``), or to one of the temporary folders
    it writes a dataset in before the rename (left by a killed run)."""
    parts = Path(rel).parts
    for k in range(len(parts) - 1, 0, -1):
        inner = folder.joinpath(*parts[:k])
        if _DATASET_TEMP.match(parts[k - 1]):
            return True
        if (inner / MANIFEST).is_file():
            rest = "/".join(parts[k:])
            return rest == MANIFEST or is_owned(inner, rest)
    return False


def check_folder(flag: str, folder: str | os.PathLike, names: Iterable[str] = (), *, overwrite: bool = False,
                 inputs: Iterable[str | os.PathLike] = (), prefixes: Iterable[str] = (),
                 resumable: bool = False) -> Path:
    """Check output folder ``folder`` (the ``flag`` option's value) before any work.

    ``names`` are the files (relative paths) the command will write there, ``prefixes`` the
    sub-folders whose every file it may write. A file in the way must be tapeid's own
    (`is_owned`), else it is refused whatever ``overwrite`` says; tapeid's own earlier output needs
    ``overwrite`` unless ``resumable`` (a command that updates its own output, e.g. ``report``).
    Raises `OutputError`; returns the folder.
    """
    folder = Path(folder)
    _check_not_in_inputs(flag, folder, inputs)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{flag} {folder}: is an existing file, not a folder; give a folder (created if missing)")
    _writable_folder(flag, folder)
    if not folder.is_dir():
        return folder
    manifest = _owned_hashes(folder)
    wanted = list(names)
    for pre in prefixes:
        sub = folder / pre
        if sub.is_dir():  # tapeid's temporary files there are its own, removed under the lock (settle)
            wanted += [str(p.relative_to(folder).as_posix()) for p in sub.rglob("*")
                       if p.is_file() and not is_temporary(p.name)]
        elif sub.exists():
            raise OutputError(f"{flag} {folder}: {sub} is in the way (a file where tapeid writes a folder); "
                              f"move it away or give another {flag}")
    ours = []
    for rel in wanted:
        p = folder / rel
        if not (p.exists() or p.is_symlink()):
            continue
        if p.is_dir() or not (is_owned(folder, rel, manifest) or _owned_inside(folder, rel)):
            why = "not written by tapeid" if not manifest or rel not in manifest else "changed since tapeid wrote it"
            raise OutputError(f"{flag} {folder}: {p} is in the way ({why}); tapeid replaces only its own "
                              f"files: move it away or give another {flag}")
        ours.append(rel)
    if ours and not (overwrite or resumable):
        raise OutputError(f"{flag} {folder}: holds tapeid's earlier output ({', '.join(ours[:3])}"
                          f"{' ...' if len(ours) > 3 else ''}); {_REPLACE_HINT}")
    return folder


def check_dataset_folder(flag: str, folder: str | os.PathLike, *, overwrite: bool = False,
                         inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Check the destination of a dataset (replaced as a whole) before any work.

    An existing folder is replaced only with ``overwrite`` and only when every file in it is one
    tapeid wrote there (its manifest lists it with that hash): a file the user put in the dataset
    folder is named and refused, never deleted.
    """
    folder = Path(folder)
    _check_not_in_inputs(flag, folder, inputs)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{flag} {folder}: is an existing file; give a folder for the dataset")
    _writable_folder(flag, folder.parent if not folder.exists() else folder)
    if not folder.exists():
        return folder
    entries = [p for p in folder.rglob("*") if p.name != LOCK and not p.is_dir() and not is_temporary(p.name)]
    if not entries and not any(folder.iterdir()):
        return folder  # an empty folder: nothing to lose
    if not (folder / "dataset.toml").is_file():
        raise OutputError(f"{flag} {folder}: exists and is not a dataset folder; tapeid replaces only "
                          f"datasets it wrote: move it away or give another {flag}")
    if not overwrite:
        raise OutputError(f"{flag} {folder}: the dataset exists; {_REPLACE_HINT}")
    manifest = _owned_hashes(folder)
    if manifest is None:
        raise OutputError(f"{flag} {folder}: a dataset tapeid did not write (no {MANIFEST}); tapeid "
                          f"replaces only its own datasets: move it away or give another {flag}")
    for p in sorted(entries):
        rel = str(p.relative_to(folder).as_posix())
        if rel == MANIFEST:
            continue
        if not is_owned(folder, rel, manifest):
            why = "not written by tapeid" if rel not in manifest else "changed since tapeid wrote it"
            raise OutputError(f"{flag} {folder}: {p} is in the dataset folder ({why}); --overwrite would "
                              f"delete it: move it away first or give another {flag}")
    return folder


# ----------------------------------------------------------------------------------- single files


def _marked(text: str) -> tuple[str, str] | None:
    first, sep, rest = text.partition("\n")
    if not first.startswith(MARKER_PREFIX) or "sha256=" not in first:
        return None
    return first.rsplit("sha256=", 1)[1].strip(), rest


def mark(text: str, what: str) -> str:
    """``text`` with the ownership marker as its first line (a ``#`` comment naming ``what``)."""
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    return f"{MARKER_PREFIX} {what}; replaced only by tapeid --overwrite; sha256={digest}\n{text}"


def check_file(flag: str, path: str | os.PathLike, *, overwrite: bool = False,
               inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Check a single output file (written with `mark`) before any work (`OutputError`)."""
    path = Path(path)
    for src in inputs:
        if path.exists() and Path(src).exists() and path.resolve() == Path(src).resolve():
            raise OutputError(f"{flag} {path}: is an input of this command; give another output file")
    _check_not_in_inputs(flag, path, [s for s in inputs if Path(s).is_dir()])
    if path.is_dir():
        raise OutputError(f"{flag} {path}: is a folder; give a file name")
    _writable_folder(flag, path.parent if str(path.parent) else Path("."))
    if not (path.exists() or path.is_symlink()):
        return path
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        text = ""
    m = _marked(text)
    if m is None or hashlib.sha256(m[1].encode("utf-8")).hexdigest() != m[0]:
        why = "not written by tapeid" if m is None else "changed since tapeid wrote it"
        raise OutputError(f"{flag} {path}: the file exists ({why}); tapeid replaces only its own files: "
                          f"move it away or give another {flag}")
    if not overwrite:
        raise OutputError(f"{flag} {path}: holds tapeid's earlier output; {_REPLACE_HINT}")
    return path


# ----------------------------------------------------------------------------------- lock


@contextlib.contextmanager
def lock(flag: str, target: str | os.PathLike, lock_file: str | os.PathLike | None = None) -> Iterator[Path]:
    """Hold an exclusive lock on output ``target`` for the block; a second holder is refused.

    The lock file is ``target/.tapeid-lock`` (``lock_file`` for a target that is not a folder
    yet, e.g. ``.NAME.tapeid-lock`` beside a dataset). It is removed on release; the inode is
    checked after locking so that a file removed by a previous holder is never shared.
    """
    try:
        import fcntl  # POSIX only
    except ImportError:  # pragma: no cover - not POSIX (Windows): no lock, the checks still apply
        yield Path(target)
        return

    target = Path(target)
    path = Path(lock_file) if lock_file is not None else target / LOCK
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, file_mode())
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                try:
                    holder = path.read_text(encoding="ascii").strip() or "?"
                except OSError:
                    holder = "?"
                raise OutputError(f"{flag} {target}: another tapeid run (pid {holder}) is writing there; "
                                  f"wait for it to finish or give another {flag}") from None
            raise OutputError(f"{flag} {target}: cannot lock {path} ({exc.strerror or exc})") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the previous holder removed the file between our open and our lock: retry
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        yield path
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)


@contextlib.contextmanager
def claim_folder(flag: str, folder: str | os.PathLike, names: Iterable[str] = (), *, overwrite: bool = False,
                 inputs: Iterable[str | os.PathLike] = (), prefixes: Iterable[str] = (),
                 resumable: bool = False) -> Iterator[Path]:
    """`check_folder`, then hold the folder's `lock` for the block (checked again under the lock).

    The folder is created for the lock; when the block fails and the folder was created here and
    is left empty, it is removed again.
    """
    names, inputs, prefixes = list(names), list(inputs), list(prefixes)
    folder = check_folder(flag, folder, names, overwrite=overwrite, inputs=inputs, prefixes=prefixes,
                          resumable=resumable)
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{flag} {folder}: cannot create the folder ({exc.strerror or exc})") from None
    try:
        with lock(flag, folder):
            settle(folder, prefixes)  # what a killed earlier run left: its temporary files, its pending entries
            check_folder(flag, folder, names, overwrite=overwrite, inputs=inputs, prefixes=prefixes,
                         resumable=resumable)
            yield folder
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty
        raise


@contextlib.contextmanager
def claim_dataset(flag: str, folder: str | os.PathLike, *, overwrite: bool = False,
                  inputs: Iterable[str | os.PathLike] = ()) -> Iterator[Path]:
    """`check_dataset_folder`, then hold a lock beside the dataset (``.NAME.tapeid-lock``) for the block."""
    folder = check_dataset_folder(flag, folder, overwrite=overwrite, inputs=inputs)
    parent = folder.parent
    with lock(flag, folder, lock_file=parent / f".{folder.name}.tapeid-lock"):
        check_dataset_folder(flag, folder, overwrite=overwrite, inputs=inputs)
        yield folder


@contextlib.contextmanager
def claim_file(flag: str, path: str | os.PathLike, *, overwrite: bool = False,
               inputs: Iterable[str | os.PathLike] = ()) -> Iterator[Path]:
    """`check_file`, then hold a lock beside the file (``.NAME.tapeid-lock``) for the block."""
    inputs = list(inputs)
    path = check_file(flag, path, overwrite=overwrite, inputs=inputs)
    with lock(flag, path, lock_file=path.parent / f".{path.name}.tapeid-lock"):
        for p in path.parent.glob(f".{glob.escape(path.name)}.tapeid-*.tmp"):  # a killed earlier run's
            if is_temporary(p.name):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(p)
        check_file(flag, path, overwrite=overwrite, inputs=inputs)
        yield path
