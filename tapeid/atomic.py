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
import math
import os
import re
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from tapeid.errors import OutputError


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


class NonFiniteJSONError(OutputError, ValueError):
    """A document for a JSON writer holds NaN or an infinity: a value that cannot be computed must
    be ``null`` with a reason (its producer's bug); the message names the field."""


def non_finite_fields(doc: Any, where: str = "") -> list[str]:
    """The fields of ``doc`` (dotted paths, list items as ``[i]``) that hold NaN or an infinity."""
    if isinstance(doc, float | int) and not isinstance(doc, bool):
        # numpy scalars included: np.float64 is a float, np.float32 is not but converts
        return [] if math.isfinite(float(doc)) else [f"{where or '(the document)'} = {float(doc)!r}"]
    if hasattr(doc, "dtype") and getattr(doc, "shape", None) == ():  # a numpy scalar of another type
        return non_finite_fields(doc.item(), where)
    if isinstance(doc, Mapping):
        return [f for k, v in doc.items() for f in non_finite_fields(v, f"{where}.{k}" if where else str(k))]
    if isinstance(doc, list | tuple):
        return [f for i, v in enumerate(doc) for f in non_finite_fields(v, f"{where}[{i}]")]
    return []


def check_finite(doc: Any, what: str = "the JSON document") -> None:
    """Raise `NonFiniteJSONError` naming every field of ``doc`` that holds NaN or an infinity."""
    bad = non_finite_fields(doc)
    if bad:
        shown = ", ".join(bad[:5]) + (f" and {len(bad) - 5} more" if len(bad) > 5 else "")
        raise NonFiniteJSONError(f"{what}: not written: {shown} (JSON has no NaN or infinity; a value that "
                                 f"cannot be computed is null with a reason: this is a bug of tapeid, please report "
                                 f"it with the command)")


def dumps_json(doc: Any, indent: int = 2, what: str = "the JSON document") -> str:
    """Strict JSON, indented, keys in insertion order; NaN and infinities refused
    (`NonFiniteJSONError`, naming the fields)."""
    check_finite(doc, what)
    return json.dumps(doc, indent=indent, allow_nan=False) + "\n"


def write_json(path: str | os.PathLike, doc: Any) -> Path:
    """Write ``doc`` as strict JSON to ``path`` atomically (NaN and infinities refused, the file left as it was)."""
    return write_text(path, dumps_json(doc, what=str(path)))
