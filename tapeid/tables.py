"""Checking a parsed TOML table key by key (controller designs, tuning specs).

Every message names the file (``source``), the place in it (``where``, e.g. ``"[tension_loop]"``)
and what was expected, as `ParameterError`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from tapeid.errors import ParameterError


class TableReader:
    """The checks of one file's tables; ``source`` is the file's name in every message."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, message: str) -> ParameterError:
        return ParameterError(f"{self.source}: {where}: {message}")

    def table(self, data: Any, where: str) -> Mapping[str, Any]:
        if not isinstance(data, Mapping):
            raise self.fail(where, f"expected a table, got {type(data).__name__}")
        return data

    def keys(self, data: Mapping[str, Any], where: str, *, required: tuple[str, ...] = (),
             optional: tuple[str, ...] = ()) -> None:
        """Refuse a key that is neither ``required`` nor ``optional``, and a missing required one."""
        unknown = sorted(set(data) - set(required) - set(optional))
        if unknown:
            raise self.fail(where, f"unknown key(s) {unknown}; valid keys are {list(required + optional)}")
        missing = [k for k in required if k not in data]
        if missing:
            raise self.fail(where, f"missing key(s) {missing}; required keys are {list(required)}"
                                   + (f", optional {list(optional)}" if optional else ""))

    def number(self, data: Mapping[str, Any], key: str, where: str, lower: float = -math.inf,
               upper: float = math.inf, *, open_lower: bool = False, default: float | None = None,
               integer: bool = False) -> float:
        """``data[key]`` as a finite number in [lower, upper] (``(lower, upper]`` with ``open_lower``;
        an int with ``integer``), or ``default`` when the key is absent and a default is given."""
        if key not in data:
            if default is None:
                raise self.fail(where, f"missing key '{key}'")
            return default
        v = data[key]
        ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
        if isinstance(v, bool) or not ok_type or not math.isfinite(v):
            raise self.fail(f"{where}.{key}", f"{v!r} is not {'an integer' if integer else 'a finite number'}")
        if not ((v > lower if open_lower else v >= lower) and v <= upper):
            raise self.fail(f"{where}.{key}", f"{v!r} is outside {'(' if open_lower else '['}{lower:g}, {upper:g}]")
        return int(v) if integer else float(v)
