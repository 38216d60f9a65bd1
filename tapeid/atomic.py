"""Write files so that a reader never sees a half-written one: a temporary sibling, then rename.

``os.replace`` is atomic on POSIX and Windows within one file system; the temporary file lives in
the destination folder so that it always is on the same one. Its name, ``.NAME.tapeid-XXXXXXXX.tmp``
(`is_temporary`), says that tapeid made it: a process killed between creating it and renaming it
(SIGKILL, the OOM killer, a lost Dask worker) leaves it behind, and the next run into that folder
removes it (`tapeid.outputs.settle`) instead of taking it for a user's file.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: Mode of the files written at import (mkstemp makes 0600; a report is as readable as any other
#: file). The writers read the umask at each call (`file_mode`), so a later umask is honoured.
FILE_MODE = 0o666 & ~_umask()


def file_mode() -> int:
    """0666 minus the current umask: the mode ``open()`` would give a new file."""
    return 0o666 & ~_umask()


def folder_mode() -> int:
    """0777 minus the current umask: the mode ``mkdir`` would give a new folder."""
    return 0o777 & ~_umask()


#: Infix of tapeid's temporary files: ``.NAME`` + TEMP_INFIX + 8 random characters + ``.tmp``.
TEMP_INFIX = ".tapeid-"
_TEMPORARY = re.compile(r"^\..+\.tapeid-[a-z0-9_]{8}\.tmp$")


def is_temporary(name: str) -> bool:
    """True when the file name ``name`` is one of tapeid's temporary files (`atomic_open`, `stage_bytes`)."""
    return bool(_TEMPORARY.match(name))


def stage_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to a new temporary file next to ``path`` (flushed, with the umask's mode); returns it.

    The caller renames it into place (``os.replace``) or removes it; `tapeid.outputs.Publication`
    records its hash in the folder's manifest before the rename.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}{TEMP_INFIX}", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, file_mode())
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return Path(tmp)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file next to ``path``; on a clean exit it is flushed and renamed to ``path``.

    On an exception (including KeyboardInterrupt) the temporary file is removed and ``path`` is
    left as it was.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open mode must be 'w' or 'wb', got {mode!r}")
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}{TEMP_INFIX}", suffix=".tmp", dir=dest.parent)
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8", "newline": "\n"} if mode == "w" else {})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def dumps_json(doc: Any) -> str:
    """Strict JSON (NaN and infinities refused: ``ValueError``), indented, keys in insertion order."""
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def write_json(path: str | os.PathLike, doc: Any) -> Path:
    """Write ``doc`` as strict JSON to ``path`` atomically."""
    return write_text(path, dumps_json(doc))
