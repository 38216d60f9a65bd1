"""Datasets logged in MATLAB: a ``dataset.toml`` whose runs live in one ``.mat`` file.

The TOML is the tapeid dataset format (``shared/spec/dataset-format.md``) with a ``[mat]`` table
that says where the signals are, instead of one CSV per run::

    format = "tapeid-dataset/1"
    name = "bench-2024-03-01"
    sample_rate_hz = 500.0

    [mat]
    file = "log.mat"              # relative to the folder; MATLAB v4-v7.2 (scipy.io.loadmat)
    # tapeid column = MATLAB variable; "s.field" reaches into a struct
    columns = { t = "time", u1 = "cmd1", u2 = "cmd2", omega1 = "w1", omega2 = "w2", T = "tension",
                d1 = "noise1", d2 = "noise2" }

    [[run]]                       # one per run, in order; "file" is not needed
    kind = "noise_injection"
    r1 = 0.013
    r2 = 0.019
    # column = 0                  # optional: the run's column in the matrices (default: its order)

Each mapped variable is either a vector (one run: the dataset must have one ``[[run]]``) or a
matrix with one row per sample and one column per run. ``t`` may be a single vector shared by all
runs. Required columns are those of the CSV format (``t``, ``u1``, ``u2``, ``omega1``,
``omega2``, ``T``); the optional ones (``d1``, ``d2``, ``r1``...) and extra names are kept.
Every problem raises `DatasetError` naming the file, the key or variable, the run and the sample.
"""

from __future__ import annotations

__all__ = ["has_mat_table", "load_mat_dataset"]

import math
import os
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from tapeid.data._columns import column_map
from tapeid.data._dataset import (
    FORMAT,
    KINDS,
    KNOWN_COLUMNS,
    REQUIRED_COLUMNS,
    Dataset,
    check_top_level,
    run_pieces,
    usable_runs,
)
from tapeid.errors import DatasetError, ParameterError
from tapeid.files import read_toml
from tapeid.model import PlantParameters


def has_mat_table(path: str | os.PathLike) -> bool:
    """True when ``path`` (a folder or its dataset.toml) is a dataset with a ``[mat]`` table."""
    toml_path = Path(path)
    if toml_path.is_dir():
        toml_path = toml_path / "dataset.toml"
    try:
        return "mat" in tomllib.loads(toml_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _lookup(data: dict, name: str, mat_path: Path, column: str) -> np.ndarray:
    node: Any = data
    for i, part in enumerate(name.split(".")):
        if not isinstance(node, dict) or part not in node:
            where = ".".join(name.split(".")[:i]) or "the file"
            have = sorted(k for k in node if not k.startswith("__")) if isinstance(node, dict) else []
            raise DatasetError(f"{mat_path}: variable {name!r} (mapped to column {column!r}) not found in "
                               f"{where}; variables present: {', '.join(have) or 'none'}")
        node = node[part]
    try:
        arr = np.asarray(node, dtype=float)
    except (TypeError, ValueError):
        raise DatasetError(f"{mat_path}: variable {name!r} (column {column!r}) is not numeric "
                           f"(got {type(node).__name__})") from None
    if arr.ndim == 0 or arr.ndim > 2:
        raise DatasetError(f"{mat_path}: variable {name!r} (column {column!r}) has shape {arr.shape}; expected a "
                           f"vector or a samples x runs matrix")
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)  # MATLAB row or column vector
    return arr


def load_mat_dataset(path: str | os.PathLike, *, strict_clock: bool = False) -> Dataset:
    """Read and validate a dataset whose runs are in a ``.mat`` file (see the module docstring).

    Returns the same immutable `Dataset` as `tapeid.data.load_dataset`; each run's ``file`` is
    the ``.mat`` file. Its clocks are read as `tapeid.data.load_dataset` reads them (jitter on the
    nominal grid, a gap splits the run, `Dataset.findings`; ``strict_clock`` refuses them instead).
    A column may carry a scale to SI units: ``T = { name = "tension_mN", scale = 0.001 }``.
    """
    import scipy.io  # only for MATLAB files

    folder = Path(path)
    if folder.name == "dataset.toml":
        folder = folder.parent
    toml_path = folder / "dataset.toml"
    doc = read_toml(toml_path, "dataset description (a dataset is a folder holding dataset.toml)", DatasetError)
    check_top_level(doc, toml_path, extra=("mat",))
    if doc.get("format") != FORMAT:
        raise DatasetError(f"{toml_path}: format = {doc.get('format')!r}, expected exactly {FORMAT!r}")
    name = doc.get("name")
    if not isinstance(name, str) or not name.strip():
        raise DatasetError(f"{toml_path}: missing or empty 'name' (expected a string)")
    fs = doc.get("sample_rate_hz")
    if not _number(fs) or fs <= 0:
        raise DatasetError(f"{toml_path}: sample_rate_hz = {fs!r}, expected a positive number (Hz)")
    mat = doc.get("mat")
    if not isinstance(mat, dict):
        raise DatasetError(f"{toml_path}: [mat] must be a table with 'file' and 'columns'")
    unknown = sorted(set(mat) - {"file", "columns"})
    if unknown:
        raise DatasetError(f"{toml_path}: [mat] has unknown key(s) {', '.join(map(repr, unknown))}; "
                           f"expected 'file' and 'columns'")
    file = mat.get("file")
    if not isinstance(file, str) or not file.strip():
        raise DatasetError(f"{toml_path}: [mat] key 'file' must be the .mat file name, got {file!r}")
    columns = mat.get("columns")
    if not isinstance(columns, dict) or not columns:
        raise DatasetError(f"{toml_path}: [mat] key 'columns' must be a table column -> MATLAB variable, "
                           f"e.g. columns = {{ t = \"time\", u1 = \"cmd1\", ... }}")
    scaled = column_map(columns, toml_path, KNOWN_COLUMNS, "[mat.columns]", extra=True)
    columns = {c: v for c, (v, _) in scaled.items()}
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise DatasetError(f"{toml_path}: [mat.columns] does not map the required column(s) "
                           f"{', '.join(missing)}; required: {', '.join(REQUIRED_COLUMNS)}")
    for key in ("plant", "operating_point"):
        table = doc.get(key, {})
        if not isinstance(table, dict) or not all(_number(v) for v in table.values()):
            raise DatasetError(f"{toml_path}: [{key}] must be a table of finite numbers (SI units)")
    metas = doc.get("run")
    if not isinstance(metas, list) or not metas:
        raise DatasetError(f"{toml_path}: no [[run]] table; expected one per run in {file}")
    mat_path = folder / file
    try:
        data = scipy.io.loadmat(mat_path, simplify_cells=True)
    except FileNotFoundError:
        raise DatasetError(f"{mat_path}: the .mat file named by [mat] file does not exist") from None
    except NotImplementedError:
        raise DatasetError(f"{mat_path}: MATLAB v7.3 (HDF5) files are not supported; save with "
                           f"save(..., '-v7')") from None
    except Exception as exc:  # scipy raises ValueError/TypeError/MatReadError on a corrupt file
        raise DatasetError(f"{mat_path}: cannot read as a MATLAB .mat file ({exc})") from None
    arrays = {c: _lookup(data, v, mat_path, c) * scaled[c][1] for c, v in columns.items()}
    n_runs = len(metas)
    try:
        plant = PlantParameters.from_table(doc.get("plant", {}), source=f"{toml_path}: [plant]")
    except ParameterError as exc:
        raise DatasetError(str(exc)) from None
    runs, findings = [], []
    for i, meta in enumerate(metas):
        where = f"{toml_path}: [[run]] number {i + 1}"
        if not isinstance(meta, dict):
            raise DatasetError(f"{where} must be a table")
        for key in ("kind", "r1", "r2"):
            if key not in meta:
                raise DatasetError(f"{where} is missing the required key {key!r}")
        if meta["kind"] not in KINDS:
            raise DatasetError(f"{where}: unknown kind {meta['kind']!r}; expected one of {' | '.join(KINDS)}")
        for key in ("r1", "r2"):
            if not _number(meta[key]) or meta[key] <= 0:
                raise DatasetError(f"{where}: {key} = {meta[key]!r}, expected a positive reel radius in metres")
        j = meta.get("column", i)
        if isinstance(j, bool) or not isinstance(j, int) or j < 0:
            raise DatasetError(f"{where}: column = {j!r}, expected a non-negative integer")
        cols = {}
        for c, arr in arrays.items():
            if arr.ndim == 1:
                if n_runs > 1 and c != "t":
                    raise DatasetError(f"{mat_path}: variable {columns[c]!r} (column {c!r}) is a single vector "
                                       f"but the dataset has {n_runs} runs; expected a samples x runs matrix")
                cols[c] = arr
            else:
                if j >= arr.shape[1]:
                    raise DatasetError(f"{mat_path}: variable {columns[c]!r} (column {c!r}) has {arr.shape[1]} "
                                       f"columns (runs) but run {i + 1} needs column {j + 1}")
                cols[c] = arr[:, j]
        n = cols["t"].size
        run_where = f"{mat_path}, run {i + 1}"
        for c, v in cols.items():
            if v.size != n:
                raise DatasetError(f"{run_where}: column {c!r} (variable {columns[c]!r}) has {v.size} samples, "
                                   f"'t' has {n}")
            # a non-finite signal sample is the run's problem (the assessment excludes the run); the
            # clock must be finite to be read (as the CSV reader)
            bad = np.flatnonzero(~np.isfinite(v)) if c == "t" else np.array([], int)
            if bad.size:
                raise DatasetError(f"{run_where}, column {c!r} (variable {columns[c]!r}), sample {bad[0] + 1}: "
                                   f"{v[bad[0]]!r}, expected a finite number")
        names = list(cols)
        got, seen = run_pieces(i, meta, mat_path, [(j, c, 1.0) for j, c in enumerate(names)],
                               np.column_stack([cols[c] for c in names]), None, float(fs), plant, strict_clock,
                               None, lambda k: f"sample {k + 1}", run_where)
        runs += got
        findings += seen
    runs = usable_runs(runs, findings, mat_path)
    truth = doc.get("truth")
    # the validated plant is a field of Dataset in the current reader; older ones lack it
    extra = {"plant": plant} if "plant" in {f.name for f in fields(Dataset)} else {}
    return Dataset(path=folder, name=name, sample_rate_hz=float(fs), notes=str(doc.get("notes", "")),
                   plant_table=dict(doc.get("plant", {})), operating_point=dict(doc.get("operating_point", {})),
                   truth=truth if isinstance(truth, dict) else None, runs=tuple(runs), findings=tuple(findings),
                   **extra)
