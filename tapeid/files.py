"""Read the small text files tapeid takes as input (TOML designs, specs and datasets; JSON fits).

One place turns a missing file, bad bytes or a syntax error into the error class the caller
names, with the file and what it was expected to be, so that every reader refuses bad input
the same way (the writers are in `tapeid.atomic`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib


def _read_text(path: Path, what: str, error: type[Exception], name: str, invalid: str) -> str:
    """The file's text; ``invalid`` starts the message for bytes that are not UTF-8 text."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{name}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{name}: is a folder, expected a {what}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{name}: {invalid} {what} ({exc})") from None


def read_toml(path: str | os.PathLike, what: str, error: type[Exception], label: str | None = None) -> dict:
    """The table in TOML file ``path``; ``error`` naming the file and ``what`` it should be.

    ``label`` is how the file is named in the message (default: its path).
    """
    path = Path(path)
    name = label or str(path)
    text = _read_text(path, what, error, name, "not a valid TOML")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{name}: not a valid TOML {what} ({exc})") from None


def read_json_object(path: str | os.PathLike, what: str, error: type[Exception],
                     label: str | None = None) -> dict[str, Any]:
    """The JSON object in file ``path``; ``error`` naming the file and ``what`` it should be."""
    path = Path(path)
    name = label or str(path)
    text = _read_text(path, what, error, name, "not a JSON")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{name}: not a JSON {what} ({exc})") from None
    if not isinstance(doc, dict):
        raise error(f"{name}: expected a JSON object ({what}), got a {type(doc).__name__}")
    return doc
