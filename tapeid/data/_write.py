"""Writing tapeid datasets (``shared/spec/dataset-format.md``, version 1): `write_dataset` writes a folder
atomically (validated by `tapeid.data.load_dataset` before it is renamed into place), `dataset_in_memory`
builds the same `Dataset` without a folder (what the virtual lab returns)."""

from __future__ import annotations

__all__ = ["dataset_in_memory", "write_dataset"]

import os
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from tapeid.atomic import folder_mode
from tapeid.data._dataset import FORMAT, KNOWN_COLUMNS, REQUIRED_COLUMNS, Dataset, Run, load_dataset
from tapeid.errors import DatasetError, OutputExistsError, ParameterError
from tapeid.model import PlantParameters
from tapeid.outputs import check_dataset_folder, record

# ----------------------------------------------------------------------------------- writing


def _plain(x: Any) -> Any:
    """Convert numpy scalars/arrays (recursively) to TOML-serialisable Python objects."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, Path):
        return str(x)
    return x


def _column_order(names: Iterable[str]) -> list[str]:
    names = list(names)
    known = [c for c in KNOWN_COLUMNS if c in names]
    return known + [c for c in names if c not in KNOWN_COLUMNS]


def _run_columns(i: int, meta: Mapping[str, Any], columns: Mapping[str, Any]) -> tuple[str, dict[str, np.ndarray]]:
    """The file name and the float columns of run ``i``, refused when a required column is
    missing or the columns are not 1-D of one length."""
    file = meta.get("file")
    if not isinstance(file, str):
        raise DatasetError(f"run {i + 1}: meta must hold 'file' (a string), got {file!r}")
    cols = {k: np.asarray(v, dtype=float) for k, v in columns.items()}
    missing = [c for c in REQUIRED_COLUMNS if c not in cols]
    if missing:
        raise DatasetError(f"run {i + 1} ({file}): missing column(s) {', '.join(missing)}")
    lengths = {k: v.shape for k, v in cols.items()}
    if any(len(s) != 1 for s in lengths.values()) or len(set(lengths.values())) != 1:
        raise DatasetError(f"run {i + 1} ({file}): columns must be 1-D arrays of equal "
                           f"length, got shapes {lengths}")
    return file, cols


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)  # a copy: the caller's array stays writable and unshared
    a.setflags(write=False)
    return a


def dataset_in_memory(name: str, sample_rate_hz: float,
                      runs: Sequence[tuple[Mapping[str, Any], Mapping[str, Any]]],
                      plant: Mapping[str, float] | None = None,
                      operating_point: Mapping[str, float] | None = None,
                      truth: Mapping[str, Any] | None = None, notes: str = "",
                      multisine: Mapping[str, Any] | None = None) -> Dataset:
    """A `Dataset` held in memory: what `write_dataset` would write, without a folder.

    The arguments are those of `write_dataset`; the tables are kept as TOML would hold them
    (numpy scalars made Python numbers), each run's ``meta`` as its `Run.table`. ``path`` is
    ``<in-memory dataset NAME>`` (messages name it), each run's file that name / ``meta["file"]``.
    The signals keep their full precision (a file holds the digits its writer is given).
    """
    folder = Path(f"<in-memory dataset {name}>")
    plant_table = _plain(dict(plant or {}))
    out = []
    for i, (meta, columns) in enumerate(runs):
        file, cols = _run_columns(i, meta, columns)
        table = _plain(dict(meta))
        block, real = table.get("multisine_block"), table.get("multisine_realisation")
        out.append(Run(file=folder / file, kind=table["kind"], r1=float(table["r1"]), r2=float(table["r2"]),
                       t=_read_only(cols.pop("t")), signals=MappingProxyType({k: _read_only(v) for k, v in cols.items()}),
                       multisine_block=None if block is None else int(block),
                       multisine_realisation=None if real is None else int(real), table=MappingProxyType(table),
                       source_run=i))
    return Dataset(path=folder, name=name, sample_rate_hz=float(sample_rate_hz), notes=notes, plant_table=plant_table,
                   operating_point=_plain(dict(operating_point or {})),
                   truth=None if truth is None else _plain(truth), runs=tuple(out),
                   plant=PlantParameters.from_table(plant_table, source=f"{folder}: [plant]"),
                   multisine=None if multisine is None else _plain(multisine))


def write_dataset(path: str | os.PathLike, name: str, sample_rate_hz: float,
                  runs: Sequence[tuple[Mapping[str, Any], Mapping[str, Any]]],
                  plant: Mapping[str, float] | None = None,
                  operating_point: Mapping[str, float] | None = None,
                  truth: Mapping[str, Any] | None = None, notes: str | None = None, *,
                  overwrite: bool = False, digits: int = 12, multisine: Mapping[str, Any] | None = None) -> Path:
    """Write a dataset folder atomically.

    The folder is first written to a temporary sibling directory and validated with
    :func:`load_dataset`; only then is it renamed into place, so a reader never sees a
    half-written or invalid dataset.

    Parameters
    ----------
    path : str or PathLike
        Destination folder.
    name : str
        Dataset name.
    sample_rate_hz : float
        Sample rate of every run, Hz.
    runs : sequence of (meta, columns)
        ``meta`` holds ``file``, ``kind``, ``r1``, ``r2`` (m) (extra keys are written too);
        ``columns`` maps column name -> 1-D array (``t``, ``u1``, ``u2``, ``omega1``, ``omega2``,
        ``T`` required; optional and extra columns allowed).
    plant, operating_point, truth, multisine : mapping, optional
        The ``[plant]``, ``[operating_point]``, ``[truth]`` and ``[multisine]`` tables.
    notes : str, optional
        Free text.
    overwrite : bool, default False
        Replace an existing dataset folder at `path`.
    digits : int, default 12
        Significant digits of the signal columns (>= 9). ``t`` is always written with 17
        significant digits so that it round-trips exactly and passes the clock check.

    Returns
    -------
    Path
        The dataset folder.
    """
    dest = Path(path)
    if not isinstance(digits, int) or not 9 <= digits <= 17:
        raise ParameterError(f"digits must be an integer in 9..17, got {digits!r}")
    empty = dest.is_dir() and not any(dest.iterdir())  # an empty folder holds nothing to lose
    if dest.exists() and not overwrite and not empty:
        raise OutputExistsError(f"{dest} already exists (pass overwrite=True to replace it)")
    if dest.exists():  # replaced only when every file in it is one tapeid wrote (tapeid.outputs)
        check_dataset_folder("dataset", dest, overwrite=True)
    doc: dict[str, Any] = {"format": FORMAT, "name": name, "sample_rate_hz": float(sample_rate_hz)}
    if notes is not None:
        doc["notes"] = notes
    if plant:
        doc["plant"] = _plain(plant)
    if operating_point:
        doc["operating_point"] = _plain(operating_point)
    if truth is not None:
        doc["truth"] = _plain(truth)
    if multisine is not None:
        doc["multisine"] = _plain(multisine)
    doc["run"] = [_plain(meta) for meta, _ in runs]

    import tomli_w  # a dependency of tapeid; imported here so reading does not need it

    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.tmp-", dir=dest.parent))
    try:
        for i, (meta, columns) in enumerate(runs):
            file, cols = _run_columns(i, meta, columns)
            order = _column_order(cols)
            table = np.column_stack([cols[c] for c in order])
            fmt = ["%.17g" if c == "t" else f"%.{digits}g" for c in order]
            target = tmp / file
            target.parent.mkdir(parents=True, exist_ok=True)
            with open(target, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(",".join(order) + "\n")
                np.savetxt(fh, table, fmt=fmt, delimiter=",")
        (tmp / "dataset.toml").write_text(tomli_w.dumps(doc), encoding="utf-8")
        load_dataset(tmp)  # never publish a dataset that the reader would refuse
        record(tmp)  # the manifest: which files tapeid wrote, with their hashes
        os.chmod(tmp, folder_mode())  # mkdtemp makes 0700; a dataset is as readable as any folder
        if dest.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old-", dir=dest.parent))
            os.replace(dest, old / "d")
            os.replace(tmp, dest)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest
