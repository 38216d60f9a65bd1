"""A logger's own column names and units: the ``[columns]`` table of ``dataset.toml``.

``shared/spec/dataset-format.md``, "Your own column names, units and files": the table maps the
format's names to the file's, optionally with a scale that turns the file's unit into the
format's SI unit::

    [columns]
    T      = { name = "tension_mN", scale = 0.001 }   # file column tension_mN, in mN
    omega1 = "w1"                                     # same unit, another name

Unmapped names are looked up as themselves; a file's other columns are kept as extra signals
under their own names. `column_map` validates the table, `Layout.resolve` applies it to a file's
header row.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from tapeid.errors import DatasetError


@dataclass(frozen=True)
class Layout:
    """The columns of the run files: ``mapping`` tapeid name -> (file column, scale); ``run_column``:
    the file column that numbers the runs of a one-file dataset (None for one file a run)."""

    mapping: Mapping[str, tuple[str, float]] = field(default_factory=lambda: MappingProxyType({}))
    run_column: str | None = None

    def resolve(self, header: Sequence[str], csv_path: Path, known: Sequence[str],
                required: Sequence[str]) -> list[tuple[int, str, float]]:
        """``(index in header, tapeid name, scale)`` of every column of ``header`` but the run column.

        Raises `DatasetError` naming the file when a mapped column is missing, a mapped name's own
        column is in the file too (which one would be meant?), or a required column is absent.
        """
        by_file = {col: (name, scale) for name, (col, scale) in self.mapping.items()}
        out = []
        for j, h in enumerate(header):
            if h == self.run_column:
                continue
            if h in by_file:
                name, scale = by_file[h]
                out.append((j, name, scale))
            elif h in self.mapping:
                raise DatasetError(
                    f"{csv_path}: column {h!r} is in the file but [columns] maps {h} to the file's column "
                    f"{self.mapping[h][0]!r}: which one is meant? Rename one of them or drop the mapping")
            else:
                out.append((j, h, 1.0))
        for name, (col, _) in self.mapping.items():
            if col not in header:
                close = difflib.get_close_matches(col, header, n=1, cutoff=0.5)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise DatasetError(f"{csv_path}: column {col!r} that [columns] maps to {name} is missing from the "
                                   f"header {', '.join(header)}{hint}")
        if self.run_column is not None and self.run_column not in header:
            close = difflib.get_close_matches(self.run_column, header, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise DatasetError(f"{csv_path}: the run column {self.run_column!r} (run_column of dataset.toml) is "
                               f"missing from the header {', '.join(header)}{hint}")
        have = {name for _, name, _ in out}
        for name in required:
            if name not in have:
                mapped = {c for c, _ in self.mapping.values()}
                candidates = [h for h in header if h not in known and h not in mapped]
                raise DatasetError(
                    f"{csv_path}: required column {name!r} is missing from the header "
                    f"{', '.join(header)}{_suggest(name, candidates)}; required columns are "
                    f"{', '.join(required)} (a column of another name or unit is mapped by a [columns] table "
                    f"in dataset.toml, e.g. {name} = \"my_name\")")
        return out


def _suggest(name: str, candidates: Sequence[str]) -> str:
    for h in candidates:
        if h.strip() == name or h.strip().lower() == name.lower() and name not in ("t", "T"):
            return f" (did you mean {h!r}?)"
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def column_map(table: Mapping[str, Any], toml_path: Path, known: Sequence[str], where: str = "[columns]",
               extra: bool = False) -> dict[str, tuple[str, float]]:
    """The ``[columns]`` table (``where`` names it in messages) validated: tapeid name -> (file
    column, scale); ``extra``: names outside ``known`` are mapped too (a MATLAB file's extra signals)."""
    if not isinstance(table, Mapping):
        raise DatasetError(f"{toml_path}: {where} must be a table tapeid name -> file column, got {table!r}")
    out: dict[str, tuple[str, float]] = {}
    for name, spec in table.items():
        if name not in known and not extra:
            close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise DatasetError(f"{toml_path}: {where} maps {name!r}, which is not a column of the format{hint}; "
                               f"the format's columns are {', '.join(known)} (other columns of a file are kept "
                               f"under their own names and need no mapping)")
        scale: Any = 1.0
        if isinstance(spec, Mapping):
            unknown = sorted(set(spec) - {"name", "scale"})
            if unknown:
                raise DatasetError(f"{toml_path}: {where} {name} has unknown key(s) {', '.join(map(repr, unknown))}; "
                                   f"expected {name} = {{ name = \"file_column\", scale = 0.001 }}")
            if "name" not in spec:
                raise DatasetError(f"{toml_path}: {where} {name} lacks 'name' (the file's column); expected "
                                   f"{name} = {{ name = \"file_column\", scale = 0.001 }}")
            col, scale = spec["name"], spec.get("scale", 1.0)
        else:
            col = spec
        if not isinstance(col, str) or not col.strip():
            raise DatasetError(f"{toml_path}: {where} {name} = {spec!r}; expected the file's column name (a "
                               f"non-empty string) or {{ name = \"file_column\", scale = 0.001 }}")
        if (isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale)
                or scale == 0):
            raise DatasetError(f"{toml_path}: {where} {name}: scale = {scale!r}; expected a finite non-zero number "
                               f"(the factor from the file's unit to the format's SI unit, e.g. 0.001 for mN)")
        out[name] = (col.strip(), float(scale))
    cols = [c for c, _ in out.values()]
    twice = sorted({c for c in cols if cols.count(c) > 1})
    if twice:
        names = [n for n, (c, _) in out.items() if c == twice[0]]
        raise DatasetError(f"{toml_path}: {where} maps {' and '.join(names)} to the same file column {twice[0]!r}; "
                           f"expected one file column for each")
    return out
