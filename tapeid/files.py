"""Read the small text files tapeid takes as input (TOML designs, specs and datasets; JSON fits).

One place turns a missing file, bad bytes or a syntax error into the error class the caller
names, with the file and what it was expected to be, so that every reader refuses bad input
the same way (the writers are in `tapeid.atomic`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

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


def read_excite_folder(folder: str | os.PathLike, table: str, columns: Sequence[str], command: str,
                       error: type[Exception]) -> tuple[dict, np.ndarray]:
    """What ``command`` (``tapeid excite``, ``tapeid excite --steps``) wrote into ``folder``: the table
    of its ``dataset.toml`` stub, and its CSV ``table`` as an array of ``len(columns)`` columns.

    The one reader of an excite folder (the lab plays it, the multisine analysis reads its design):
    ``error`` names the file, the field and what was expected for a missing file, a header other
    than ``columns``, a row that is not numbers, no rows, or a cell that is not a finite number.
    What the stub's tables must hold is the caller's to check.
    """
    folder = Path(folder)
    stub, csv = folder / "dataset.toml", folder / table
    for f in (stub, csv):
        if not f.is_file():
            raise error(f"{f}: missing; expected the folder {command} wrote (dataset.toml, {table})")
    doc = read_toml(stub, f"dataset stub of {command}", error)
    want = ",".join(columns)
    lines = _read_text(csv, f"{want} table", error, str(csv), "not a text").splitlines()
    header = [h.strip() for h in lines[0].split(",")] if lines else []
    if header != list(columns):
        raise error(f"{csv}: header {','.join(header)!r}; expected {want}")
    rows = [ln for ln in lines[1:] if ln.strip()]
    if not rows:
        raise error(f"{csv}: no rows below the header; expected the {want} table {command} wrote")
    try:
        data = np.loadtxt(rows, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise error(f"{csv}: not a {want} table of numbers ({exc})") from None
    if data.shape[1] != len(columns):
        raise error(f"{csv}: {data.shape[1]} columns; expected {len(columns)} ({want})")
    bad = np.argwhere(~np.isfinite(data))
    if len(bad):
        r, c = (int(i) for i in bad[0])
        raise error(f"{csv}: row {r + 1}, column {columns[c]} = {float(data[r, c])!r}; expected a finite number")
    return doc, data
