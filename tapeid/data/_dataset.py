"""Reading and writing tapeid datasets (``shared/spec/dataset-format.md``, version 1).

A dataset is a folder holding ``dataset.toml`` and one CSV file per run. :func:`load_dataset`
validates it and returns an immutable :class:`Dataset`; :func:`dataset_in_memory` builds one from
arrays without a folder (what the virtual lab returns); :func:`write_dataset` writes one
atomically (the edge's `tapeid.artefacts.write_dataset_folder` writes a `Dataset` with it).
Every problem raises :class:`tapeid.errors.DatasetError` whose message names the file, the row
and the column, what was found and what was expected.

Row numbers in messages are 1-based *data* rows (the header is row 0), and the physical line of
the file is given next to them (``line = row + 1``).
"""

from __future__ import annotations

__all__ = [
    "Dataset",
    "FORMAT",
    "KINDS",
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "Run",
    "dataset_in_memory",
    "load_dataset",
    "write_dataset",
]

import csv
import difflib
import io
import math
import os
import shutil
import tempfile
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from tapeid.atomic import folder_mode
from tapeid.errors import DatasetError, OutputExistsError, ParameterError
from tapeid.files import read_toml
from tapeid.model import PlantParameters
from tapeid.outputs import check_dataset_folder, record

FORMAT = "tapeid-dataset/1"
#: The keys and tables of dataset.toml (``shared/spec/dataset-format.md``); any other is refused.
TOP_LEVEL_KEYS = ("format", "name", "sample_rate_hz", "notes", "plant", "operating_point", "truth", "multisine",
                  "run")
#: Keys of the optional ``[multisine]`` table (periodic excitation of ``tapeid excite``): the period
#: [samples], periods per block, number of Hadamard blocks, the excited DFT lines of a period; the
#: others are descriptive. Each multisine run carries ``multisine_block = b`` (0-based) and
#: optionally ``multisine_realisation = m`` (its set of random phases, default 0) in its ``[[run]]``
#: table, and its length must be a whole number of periods.
MULTISINE_REQUIRED = ("period_samples", "periods", "blocks", "lines")
KINDS = ("noise_injection", "startup", "steady", "fault", "other")
REQUIRED_COLUMNS = ("t", "u1", "u2", "omega1", "omega2", "T")
OPTIONAL_COLUMNS = ("d1", "d2", "theta1", "theta2", "V", "r1", "r2", "v_ref", "T_ref")
KNOWN_COLUMNS = REQUIRED_COLUMNS + OPTIONAL_COLUMNS
# Runs of this kind are combined frequency by frequency in the FRF estimation, so they must all
# have the same number of samples.
EQUAL_LENGTH_KINDS = ("noise_injection",)
# Clock tolerances. Each step of t may differ from the median step by CLOCK_STEP_RTOL of a step:
# a clock written with 6 significant digits (a spreadsheet, MATLAB's default) is off by up to
# half a unit of its last digit, 0.5 % of a 2 ms step at t ~ 2 s, and 1 % of a step (20 us at
# 500 Hz) shifts the phase at 100 Hz by 0.7 deg. A dropped or repeated sample (a 100 % step
# error) is always caught. The mean rate over the run must agree with sample_rate_hz to
# CLOCK_RATE_RTOL.
CLOCK_STEP_RTOL = 1e-2
CLOCK_RATE_RTOL = 1e-4


@dataclass(frozen=True, eq=False)
class Run:
    """One logged run (one CSV file) of a dataset.

    Attributes
    ----------
    file : Path
        Absolute path of the CSV file.
    kind : str
        ``noise_injection``, ``startup``, ``steady``, ``fault`` or ``other``.
    r1, r2 : float
        Reel radii at the run's first sample, m.
    t : ndarray, shape (n,)
        Sample times, s (read-only).
    signals : Mapping[str, ndarray]
        Read-only mapping column name -> 1-D float array (read-only) for every column of the CSV
        except ``t``: ``u1``, ``u2`` (V), ``omega1``, ``omega2`` (rad/s), ``T`` (N) and every
        optional or extra column.
    """

    file: Path
    kind: str
    r1: float
    r2: float
    t: np.ndarray
    signals: Mapping[str, np.ndarray]
    #: The Hadamard block of a multisine run (``multisine_block`` of its ``[[run]]``), else None.
    multisine_block: int | None = None
    #: The realisation (set of random phases) of a multisine run (``multisine_realisation``), else None.
    multisine_realisation: int | None = None
    #: The run's ``[[run]]`` table as read (or to be written), every key in its order.
    table: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def n_samples(self) -> int:
        """Number of samples of the run."""
        return int(self.t.size)

    @property
    def u(self) -> np.ndarray:
        """Plant inputs ``[u1, u2]``, V, shape (n, 2)."""
        return np.column_stack((self.signals["u1"], self.signals["u2"]))

    @property
    def has_excitation(self) -> bool:
        """True when the injected excitation columns ``d1`` and ``d2`` are present."""
        return "d1" in self.signals and "d2" in self.signals

    @property
    def d(self) -> np.ndarray:
        """Injected excitation ``[d1, d2]``, V, shape (n, 2).

        Raises
        ------
        DatasetError
            If the run has no ``d1``/``d2`` columns.
        """
        if not self.has_excitation:
            missing = [c for c in ("d1", "d2") if c not in self.signals]
            raise DatasetError(
                f"{self.file}: run has no excitation column(s) {', '.join(missing)}; "
                f"columns present: {', '.join(['t', *self.signals])}"
            )
        return np.column_stack((self.signals["d1"], self.signals["d2"]))

    def radii(self, thickness: float) -> tuple[np.ndarray, np.ndarray]:
        """Reel radii over the run, m.

        Integrated from the run's start radii with the paper's eqs. (1)-(2), from the reel angles
        when ``theta1``/``theta2`` are logged and else from the angular velocities (trapezoidal
        rule). The optional ``r1``/``r2`` columns are not used: they are the controller's
        estimates (eq. (34), from the ratio of the measured velocities), and on a noise-injection
        run they carry the injected excitation itself, which would leak into V = (r1 omega1 +
        r2 omega2)/2 and bias the u->V responses.

        Parameters
        ----------
        thickness : float
            Tape thickness epsilon, m (> 0).

        Returns
        -------
        r1, r2 : ndarray, shape (n,)
            Supply-reel and take-up-reel radius, m.
        """
        if not (isinstance(thickness, (int, float, np.floating)) and math.isfinite(thickness)
                and thickness > 0):
            raise ParameterError(f"thickness must be a positive number of metres, got {thickness!r}")
        s = self.signals
        k = thickness / (2.0 * np.pi)
        if "theta1" in s and "theta2" in s:
            # eq. (1)-(2) integrated exactly: r1 = r1_0 - eps*(theta1 - theta1_0)/(2 pi), and
            # r2 = r2_0 + eps*(theta2 - theta2_0)/(2 pi).
            th1, th2 = s["theta1"], s["theta2"]
            return self.r1 - k * (th1 - th1[0]), self.r2 + k * (th2 - th2[0])
        # eq. (1): dr1/dt = -eps*omega1/(2 pi); eq. (2): dr2/dt = +eps*omega2/(2 pi).
        dt = np.diff(self.t)
        int1 = np.concatenate(([0.0], np.cumsum(0.5 * dt * (s["omega1"][1:] + s["omega1"][:-1]))))
        int2 = np.concatenate(([0.0], np.cumsum(0.5 * dt * (s["omega2"][1:] + s["omega2"][:-1]))))
        return self.r1 - k * int1, self.r2 + k * int2

    def tape_speed(self, thickness: float) -> np.ndarray:
        """Tape speed V = (r1*omega1 + r2*omega2)/2, m/s (eq. (10)), shape (n,).

        Parameters
        ----------
        thickness : float
            Tape thickness, m, used to integrate the radii when no ``r1``/``r2`` columns exist
            (see :meth:`radii`).
        """
        r1, r2 = self.radii(thickness)
        # eq. (10): V = (r1 omega1 + r2 omega2) / 2
        return 0.5 * (r1 * self.signals["omega1"] + r2 * self.signals["omega2"])


@dataclass(frozen=True, eq=False)
class Dataset:
    """A validated tapeid dataset.

    Attributes
    ----------
    path : Path
        The dataset folder.
    name : str
        Dataset name.
    sample_rate_hz : float
        Sample rate of every run, Hz.
    notes : str
        Free text ("" when absent).
    plant_table : dict
        The raw ``[plant]`` table as written (numbers, SI units; may be empty).
    operating_point : dict
        The raw ``[operating_point]`` table (``speed`` m/s, ``tension`` N), possibly empty.
    plant : PlantParameters
        The ``[plant]`` table validated, missing keys at their Table II values
        (``PlantParameters.from_table``).
    truth : dict or None
        The ``[truth]`` table of a synthetic dataset. It records how the data were made: a
        diagnosis must never read it (nothing in ``tapeid.ident`` does); it is kept only so that
        tests and benchmarks can score a diagnosis.
    runs : tuple of Run
        The runs, in the order of the ``[[run]]`` tables.
    """

    path: Path
    name: str
    sample_rate_hz: float
    notes: str
    plant_table: dict
    operating_point: dict
    truth: dict | None
    runs: tuple[Run, ...]
    plant: PlantParameters
    #: The ``[multisine]`` table (``MULTISINE_REQUIRED`` keys checked), or None.
    multisine: dict | None = None

    def runs_of_kind(self, kind: str) -> tuple[Run, ...]:
        """Runs whose ``kind`` is `kind` (one of ``KINDS``), in dataset order."""
        if kind not in KINDS:
            raise ParameterError(f"unknown run kind {kind!r}; expected one of {', '.join(KINDS)}")
        return tuple(r for r in self.runs if r.kind == kind)


# ----------------------------------------------------------------------------------- reading


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _numeric_table(doc: dict, key: str, toml_path: Path) -> dict:
    table = doc.get(key, {})
    if not isinstance(table, dict):
        raise DatasetError(f"{toml_path}: [{key}] must be a table, got {type(table).__name__}")
    for k, v in table.items():
        if not _is_number(v) or not math.isfinite(v):
            raise DatasetError(
                f"{toml_path}: [{key}] key {k!r} must be a finite number (SI units), got {v!r}"
            )
    return dict(table)


def _suggest(name: str, header: Sequence[str]) -> str:
    candidates = [h for h in header if h not in KNOWN_COLUMNS]
    for h in candidates:
        if h.strip() == name or h.strip().lower() == name.lower() and name not in ("t", "T"):
            return f" (did you mean {h!r}?)"
    close = difflib.get_close_matches(name, candidates, n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _locate_bad_cell(text: str, header: list[str], csv_path: Path) -> DatasetError:
    """Find the first malformed row/cell of a CSV that np.loadtxt refused (slow path)."""
    reader = csv.reader(io.StringIO(text))
    next(reader)
    for row_no, row in enumerate(reader, start=1):
        if not row or all(c.strip() == "" for c in row):
            return DatasetError(f"{csv_path}: data row {row_no} (line {row_no + 1}) is empty")
        if len(row) != len(header):
            return DatasetError(
                f"{csv_path}: data row {row_no} (line {row_no + 1}) has {len(row)} cells, "
                f"expected {len(header)} (one per header column)"
            )
        for col, cell in zip(header, row):
            try:
                float(cell)
            except ValueError:
                return DatasetError(
                    f"{csv_path}: data row {row_no} (line {row_no + 1}), column {col!r}: "
                    f"{cell!r} is not a number (expected a decimal number with '.' as the "
                    f"decimal point)"
                )
    return DatasetError(f"{csv_path}: could not parse the file as comma-separated numbers")


def _read_csv(csv_path: Path) -> tuple[list[str], np.ndarray]:
    try:
        text = csv_path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise DatasetError(f"{csv_path}: run file listed in dataset.toml does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{csv_path}: cannot read run file ({exc})") from None
    first, _, _ = text.partition("\n")
    header = [h.strip() for h in next(csv.reader([first]), [])]
    if not header or header == [""]:
        raise DatasetError(f"{csv_path}: empty file, expected a header row with column names")
    dupes = [h for h, c in Counter(header).items() if c > 1]
    if dupes:
        raise DatasetError(f"{csv_path}: header row repeats column(s) {', '.join(map(repr, dupes))}")
    for name in REQUIRED_COLUMNS:
        if name not in header:
            raise DatasetError(
                f"{csv_path}: required column {name!r} is missing from the header "
                f"{', '.join(header)}{_suggest(name, header)}; required columns are "
                f"{', '.join(REQUIRED_COLUMNS)}"
            )
    if not any(line.strip() for line in text.splitlines()[1:]):
        raise DatasetError(f"{csv_path}: no data rows after the header")
    try:
        data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2, dtype=float,
                          encoding=None)
    except ValueError:
        raise _locate_bad_cell(text, header, csv_path) from None
    if data.shape[0] == 0:
        raise DatasetError(f"{csv_path}: no data rows after the header")
    if data.shape[1] != len(header):
        raise _locate_bad_cell(text, header, csv_path)
    bad = ~np.isfinite(data)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DatasetError(
            f"{csv_path}: data row {row + 1} (line {row + 2}), column {header[col]!r}: sample is "
            f"{float(data[row, col])}, expected a finite number"
        )
    return header, data


def check_clock(t: np.ndarray, fs: float, where: str, sample_label=None) -> None:
    """Refuse a clock that is not strictly increasing, not uniform, or not at `fs` (Hz).

    The one rule of the dataset format for every reader (CSV runs and MATLAB logs alike).
    ``where`` names the file (and variable) in the message; ``sample_label(i)`` names sample ``i``
    (0-based), by default as the CSV's data row and line.
    """
    label = sample_label or (lambda i: f"data row {i + 1} (line {i + 2})")
    if t.size < 2:
        raise DatasetError(f"{where}: {t.size} sample(s), expected at least 2")
    dt = np.diff(t)
    nonpos = np.flatnonzero(dt <= 0)
    if nonpos.size:
        i = nonpos[0] + 1  # 0-based index of the offending sample
        raise DatasetError(
            f"{where}: {label(i)}, column 't': t = {float(t[i])!r} s does not "
            f"increase (the previous sample has t = {float(t[i - 1])!r} s); t must be strictly increasing"
        )
    step = float(np.median(dt))
    off = np.flatnonzero(np.abs(dt - step) > CLOCK_STEP_RTOL * step)
    if off.size:
        i = off[0] + 1
        raise DatasetError(
            f"{where}: {label(i)}, column 't': step {float(dt[i - 1])!r} s from "
            f"the previous sample differs from the run's median step {step!r} s by more than "
            f"{100 * CLOCK_STEP_RTOL:g} %; the clock must be uniform (a dropped, repeated or "
            f"late sample?)"
        )
    measured = (t.size - 1) / (t[-1] - t[0])
    if abs(measured - fs) > CLOCK_RATE_RTOL * fs:
        raise DatasetError(
            f"{where}: column 't' runs at {measured:.9g} Hz (samples 1 to {t.size}) but "
            f"dataset.toml says sample_rate_hz = {fs!r}; they must agree to "
            f"{CLOCK_RATE_RTOL:g} relative"
        )


def _make_run(csv_path: Path, meta: dict, fs: float) -> Run:
    header, data = _read_csv(csv_path)
    t = np.ascontiguousarray(data[:, header.index("t")])
    check_clock(t, fs, str(csv_path))
    t.setflags(write=False)
    signals = {}
    for j, name in enumerate(header):
        if name == "t":
            continue
        col = np.ascontiguousarray(data[:, j])
        col.setflags(write=False)
        signals[name] = col
    block, real = meta.get("multisine_block"), meta.get("multisine_realisation")
    return Run(file=csv_path, kind=meta["kind"], r1=float(meta["r1"]), r2=float(meta["r2"]), t=t,
               signals=MappingProxyType(signals), multisine_block=None if block is None else int(block),
               multisine_realisation=None if real is None else int(real), table=MappingProxyType(dict(meta)))


def _check_run_meta(i: int, meta: Any, toml_path: Path, plant: PlantParameters) -> None:
    where = f"{toml_path}: [[run]] number {i + 1}"
    if not isinstance(meta, dict):
        raise DatasetError(f"{where} must be a table, got {meta!r}")
    if "file" in meta:
        where += f" (file {meta['file']!r})"
    for key in ("file", "kind", "r1", "r2"):
        if key not in meta:
            raise DatasetError(f"{where} is missing the required key {key!r}")
    if not isinstance(meta["file"], str) or not meta["file"].strip():
        raise DatasetError(f"{where}: 'file' must be a non-empty string, got {meta['file']!r}")
    if meta["kind"] not in KINDS:
        raise DatasetError(
            f"{where}: unknown kind {meta['kind']!r}; expected one of {' | '.join(KINDS)}"
        )
    for key in ("r1", "r2"):
        v = meta[key]
        if not _is_number(v) or not math.isfinite(v) or v <= 0:
            raise DatasetError(
                f"{where}: {key} = {v!r}, expected a positive reel radius in metres"
            )
        if not plant.r_inner <= v <= plant.r_outer:
            raise DatasetError(
                f"{where}: {key} = {v!r} m is outside the reel: expected a radius in [r_inner, "
                f"r_outer] = [{plant.r_inner:g}, {plant.r_outer:g}] m of the [plant] table "
                f"(Table II where a key is absent)"
            )


def check_top_level(doc: Mapping[str, Any], toml_path: Path, extra: Sequence[str] = ()) -> None:
    """Refuse a key or table of dataset.toml that the format does not know (a misspelt ``[plantx]``
    would otherwise be ignored), naming the valid ones; ``extra``: those of a particular reader."""
    valid = (*TOP_LEVEL_KEYS, *extra)
    unknown = [k for k in doc if k not in valid]
    if unknown:
        k = unknown[0]
        kind = "table" if isinstance(doc[k], (dict, list)) else "key"
        close = difflib.get_close_matches(k, valid, n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise DatasetError(f"{toml_path}: unknown {kind} {k!r}{hint}; valid keys and tables are {', '.join(valid)}"
                           + ("; a [mat] table is read by tapeid.data.load_mat_dataset" if k == "mat" else ""))


def load_dataset(path: str | os.PathLike) -> Dataset:
    """Read and validate a dataset folder.

    Parameters
    ----------
    path : str or PathLike
        The dataset folder (the one holding ``dataset.toml``), or the ``dataset.toml`` file.

    Returns
    -------
    Dataset
        The validated dataset (frozen; its arrays read-only).

    Raises
    ------
    DatasetError
        If anything departs from ``shared/spec/dataset-format.md``; the message names the file,
        row and column concerned and what was expected.

    Examples
    --------
    >>> from tapeid.data import load_dataset
    >>> ds = load_dataset("datasets/nominal-noise")
    >>> ds.name, ds.sample_rate_hz, ds.operating_point
    ('nominal-noise', 500.0, {'speed': 5.0, 'tension': 0.28})
    >>> runs = ds.runs_of_kind("noise_injection")
    >>> len(runs), runs[0].n_samples, runs[0].has_excitation
    (20, 1024, True)
    """
    folder = Path(path)
    if folder.name == "dataset.toml" and folder.is_file():
        folder = folder.parent
    toml_path = folder / "dataset.toml"
    if not toml_path.is_file():
        what = "folder does not exist" if not folder.exists() else "no dataset.toml in the folder"
        raise DatasetError(f"{toml_path}: missing ({what}); a dataset is a folder holding "
                           f"dataset.toml and one CSV per run")
    doc = read_toml(toml_path, "dataset description", DatasetError)

    check_top_level(doc, toml_path)
    if "format" not in doc:
        raise DatasetError(f"{toml_path}: missing the required key 'format'; expected "
                           f"format = {FORMAT!r} as the first line")
    fmt = doc["format"]
    if fmt != FORMAT:
        raise DatasetError(f"{toml_path}: format = {fmt!r}, expected exactly {FORMAT!r}")
    name = doc.get("name")
    if not isinstance(name, str) or not name.strip():
        raise DatasetError(f"{toml_path}: missing or empty 'name' (expected a string)")
    fs = doc.get("sample_rate_hz")
    if fs is None:
        raise DatasetError(f"{toml_path}: missing 'sample_rate_hz' (expected a positive number, Hz)")
    if not _is_number(fs) or not math.isfinite(fs) or fs <= 0:
        raise DatasetError(f"{toml_path}: sample_rate_hz = {fs!r}, expected a positive number (Hz)")
    notes = doc.get("notes", "")
    if not isinstance(notes, str):
        raise DatasetError(f"{toml_path}: notes must be a string, got {notes!r}")
    plant = _numeric_table(doc, "plant", toml_path)
    try:
        plant_parameters = PlantParameters.from_table(plant, source=f"{toml_path}: [plant]")
    except ParameterError as exc:
        raise DatasetError(str(exc)) from None
    op = _numeric_table(doc, "operating_point", toml_path)
    truth = doc.get("truth")
    if truth is not None and not isinstance(truth, dict):
        raise DatasetError(f"{toml_path}: [truth] must be a table, got {truth!r}")

    metas = doc.get("run")
    if not metas:
        raise DatasetError(f"{toml_path}: no [[run]] table; expected one per CSV file")
    if not isinstance(metas, list):
        raise DatasetError(f"{toml_path}: 'run' must be an array of tables ([[run]])")
    for i, meta in enumerate(metas):
        _check_run_meta(i, meta, toml_path, plant_parameters)
    runs = tuple(_make_run(folder / meta["file"], meta, float(fs)) for meta in metas)

    for kind in EQUAL_LENGTH_KINDS:
        same = [r for r in runs if r.kind == kind]
        if len(same) < 2:
            continue
        lengths = Counter(r.n_samples for r in same)
        common = max(lengths, key=lambda n: (lengths[n], n))
        odd = [r for r in same if r.n_samples != common]
        if odd:
            listing = ", ".join(f"{r.file.name} has {r.n_samples}" for r in odd)
            raise DatasetError(
                f"{odd[0].file}: {kind} runs must all have the same length because they are "
                f"combined frequency by frequency; {listing} samples while the other "
                f"{lengths[common]} {kind} run(s) have {common}"
            )
    multisine = _check_multisine(doc.get("multisine"), metas, runs, toml_path)
    return Dataset(path=folder, name=name, sample_rate_hz=float(fs), notes=notes,
                   plant_table=plant, operating_point=op, truth=truth, runs=runs,
                   plant=plant_parameters, multisine=multisine)


def _check_multisine(table: Any, metas: list, runs: Sequence[Run], toml_path: Path) -> dict | None:
    """Validate the ``[multisine]`` table and the ``multisine_block`` of the runs (a period must divide each run)."""
    marked = [(m, r) for m, r in zip(metas, runs) if "multisine_block" in m]
    if table is None:
        if marked:
            raise DatasetError(f"{toml_path}: run {marked[0][0]['file']!r} has multisine_block but the dataset has "
                               f"no [multisine] table (period_samples, periods, blocks, lines)")
        return None
    if not isinstance(table, dict):
        raise DatasetError(f"{toml_path}: [multisine] must be a table, got {table!r}")
    for key in MULTISINE_REQUIRED:
        if key not in table:
            raise DatasetError(f"{toml_path}: [multisine] is missing {key!r}; expected {', '.join(MULTISINE_REQUIRED)}")
    for key in ("period_samples", "periods", "blocks"):
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise DatasetError(f"{toml_path}: [multisine] {key} = {v!r}; expected a positive integer")
    period = table["period_samples"]
    lines = table["lines"]
    if (not isinstance(lines, list) or not lines
            or not all(isinstance(k, int) and not isinstance(k, bool) and 1 <= k < period / 2 for k in lines)):
        raise DatasetError(f"{toml_path}: [multisine] lines must be a non-empty list of DFT lines in "
                           f"1..{(period - 1) // 2} (period {period} samples)")
    if not marked:
        raise DatasetError(f"{toml_path}: [multisine] table but no [[run]] has multisine_block")
    for meta, run in marked:
        b = meta["multisine_block"]
        if isinstance(b, bool) or not isinstance(b, int) or not 0 <= b < table["blocks"]:
            raise DatasetError(f"{toml_path}: run {meta['file']!r}: multisine_block = {b!r}; expected an integer "
                               f"in [0, {table['blocks'] - 1}]")
        m = meta.get("multisine_realisation", 0)
        if isinstance(m, bool) or not isinstance(m, int) or m < 0:
            raise DatasetError(f"{toml_path}: run {meta['file']!r}: multisine_realisation = {m!r}; expected an "
                               f"integer >= 0")
        if run.n_samples % period:
            raise DatasetError(f"{run.file}: {run.n_samples} samples is not a whole number of multisine periods "
                               f"of {period} samples ([multisine] period_samples); log whole periods")
    return dict(table)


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
                       multisine_realisation=None if real is None else int(real), table=MappingProxyType(table)))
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
