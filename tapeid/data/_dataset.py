"""Reading tapeid datasets (``shared/spec/dataset-format.md``, version 1).

A dataset is a folder holding ``dataset.toml`` and one CSV file per run, or one CSV holding every
run with a run-number column (``file`` and ``run_column`` at the top level); a ``[columns]`` table
maps the format's names to the file's, with a scale to SI units (`tapeid.data._columns`).
:func:`load_dataset` validates it and returns an immutable :class:`Dataset`. A run's clock is read
as the logger wrote it (`tapeid.data._clock`): jitter on the nominal grid, a gap splits the run
into segments (each a `Run`), repeated stamps dropped, all of it in `Dataset.findings`;
``strict_clock=True`` refuses such clocks instead. Writing is `tapeid.data._write`.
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
    "load_dataset",
]

import csv
import difflib
import io
import math
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from tapeid.data._clock import Finding, read_clock
from tapeid.data._columns import Layout, column_map
from tapeid.errors import DatasetError, ParameterError
from tapeid.files import read_toml
from tapeid.model import PlantParameters

FORMAT = "tapeid-dataset/1"
#: The keys and tables of dataset.toml (``shared/spec/dataset-format.md``); any other is refused.
TOP_LEVEL_KEYS = ("format", "name", "sample_rate_hz", "notes", "plant", "operating_point", "truth", "multisine",
                  "columns", "file", "run_column", "run")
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
# The clock's rules and tolerances live in tapeid.data._clock ("Clocks" of the spec).
#: A segment of a run split at a gap is used when it holds at least this many samples (half a
#: second at 500 Hz: the diagnosis's shortest run) -- noise-injection segments must moreover hold
#: `min_noise_segment` of the common length of their kind, multisine segments whole periods.
MIN_SEGMENT_SAMPLES = 256


@dataclass(frozen=True, eq=False)
class Run:
    """One logged run (one CSV file, or its rows of a one-file dataset) of a dataset, or one segment of it.

    A run whose clock has a gap is split there into segments ("Clocks" of the format), each a
    `Run` of its own in `Dataset.runs`: ``source_run`` says which ``[[run]]`` it came from,
    ``segment`` which piece (None when the run is whole), ``label`` names it for a person.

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
        optional or extra column, in SI units (a ``[columns]`` scale applied).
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
    #: The run's ``[[run]]`` table, 0-based (the runs in their order when the dataset was made in memory).
    source_run: int = 0
    #: The piece of a run split at its gaps, 0-based in time order; None when the run is whole.
    segment: int | None = None
    #: What names the run besides its file: ``"run 3"`` in a one-file dataset, ``"segment 2 of 2"``.
    part: str = ""

    @property
    def label(self) -> str:
        """The run for a person: its file name, with ``part`` in brackets when there is one."""
        return f"{self.file.name} ({self.part})" if self.part else self.file.name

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
        The runs, in the order of the ``[[run]]`` tables; a run split at gaps of its clock gives
        one `Run` for each segment used (`Run.source_run`, `Run.segment`).
    findings : tuple of Finding
        What the reader saw in the clocks and did about it (``tapeid.data.Finding``: ``run``,
        ``file``, ``kind`` -- ``clock_jitter``, ``gap``, ``dropped_stamp``, ``segment_unused`` --,
        ``time_s``, ``count``, ``message``, ``values``), in run order; empty for a clean dataset
        and under ``strict_clock`` (which refuses instead).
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
    findings: tuple[Finding, ...] = ()

    def findings_of_kind(self, kind: str) -> tuple[Finding, ...]:
        """The findings of one kind (``clock_jitter``, ``gap``, ``dropped_stamp``, ``segment_unused``)."""
        return tuple(f for f in self.findings if f.kind == kind)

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


def _read_csv(csv_path: Path, layout: Layout) -> tuple[list[str], np.ndarray, list[tuple[int, str, float]]]:
    """The header, the numbers and the columns (`Layout.resolve`) of a run file."""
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
    resolved = layout.resolve(header, csv_path, KNOWN_COLUMNS, REQUIRED_COLUMNS)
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
    # A non-finite sample of a signal (a NaN or inf the logger wrote) is the run's problem, not the
    # dataset's: the run is kept and the assessment excludes it, with a note in every output (issue
    # 22). The clock and the run numbers are read before any assessment: those must be finite.
    structural = [j for j, c, _ in resolved if c == "t"]
    if layout.run_column is not None and layout.run_column in header:
        structural.append(header.index(layout.run_column))
    bad = ~np.isfinite(data[:, structural])
    if bad.any():
        row, k = np.argwhere(bad)[0]
        col = structural[k]
        raise DatasetError(
            f"{csv_path}: data row {row + 1} (line {row + 2}), column {header[col]!r}: sample is "
            f"{float(data[row, col])}, expected a finite number"
        )
    return header, data, resolved


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def _unused(run: Run, n: int, why: str, t0: float | None = None) -> Finding:
    """A `Finding` ``segment_unused``: ``n`` samples of ``run`` (from ``t0``, default its first) left out."""
    t0 = float(run.t[0]) if t0 is None else t0
    return Finding(run.source_run, run.file.name, "segment_unused", t0, n,
                   f"{run.file}: {run.part or 'the run'} (from t = {t0:.6g} s): {n} samples left out, {why}")


def run_pieces(i: int, meta: dict, csv_path: Path, resolved: list[tuple[int, str, float]], data: np.ndarray,
               rows: np.ndarray | None, fs: float, plant: PlantParameters, strict: bool,
               period: int | None, sample_label=None, where: str | None = None) -> tuple[list[Run], list[Finding]]:
    """The run of ``[[run]]`` number ``i`` (0-based) from the rows ``rows`` of ``data`` (all when None): one
    `Run`, or one for each segment between the gaps of its clock long enough to be used.

    ``resolved``: (column of ``data``, tapeid name, scale) of each signal (`Layout.resolve`); ``period``:
    the multisine period of a multisine run (its segments are cut to whole periods); ``sample_label(k)``
    names the ``k``-th sample in messages (default: the CSV's data row and line), ``where`` the run (default:
    the file, and the run of a one-file dataset)."""
    shared = rows is not None
    rows = np.arange(data.shape[0]) if rows is None else rows
    name = str(meta.get("file", csv_path.name))
    (tj, t_scale), = [(j, s) for j, c, s in resolved if c == "t"]
    where = where or (f"{csv_path}, run {i}" if shared else str(csv_path))
    label = sample_label or (lambda k: f"data row {rows[k] + 1} (line {rows[k] + 2})")
    clock = read_clock(data[rows, tj] * t_scale, fs, where, run=i, file=csv_path.name, strict=strict,
                       sample_label=label)
    picked = rows[clock.keep]
    signals = {c: _frozen(data[picked, j] * s) for j, c, s in resolved if c != "t"}
    block, real = meta.get("multisine_block"), meta.get("multisine_realisation")
    own_file = "file" in meta and not shared     # else the run's file when written as a dataset of CSV files
    base = Path(name) if own_file else Path(f"{Path(name).stem}-run{i:02d}.csv")
    table = dict(meta) if own_file else {**meta, "file": base.as_posix()}
    common = {"kind": meta["kind"], "multisine_block": None if block is None else int(block),
              "multisine_realisation": None if real is None else int(real), "source_run": i}
    whole = Run(file=csv_path, r1=float(meta["r1"]), r2=float(meta["r2"]), t=_frozen(clock.t),
                signals=MappingProxyType(signals), table=MappingProxyType(table),
                part=f"run {i}" if shared else "", **common)
    if len(clock.segments) == 1:
        return [whole], list(clock.findings)
    r1, r2 = whole.radii(plant.thickness)   # across the gaps: the reels turned while the logger missed samples
    pieces, findings, m = [], list(clock.findings), len(clock.segments)
    for k, seg in enumerate(clock.segments):
        start, stop = seg.start, seg.stop
        if period:  # whole periods of the excitation, on the run's grid
            g0, g1 = int(clock.grid[start]), int(clock.grid[stop - 1]) + 1
            start, stop = start + (-g0 % period), stop - (g1 % period)
        part = (f"run {i}, " if shared else "") + f"segment {k + 1} of {m}"
        sl = slice(start, max(start, stop))
        at = min(sl.start, r1.size - 1)
        piece = Run(file=csv_path, r1=float(r1[at]), r2=float(r2[at]), t=whole.t[sl],
                    signals=MappingProxyType({c: v[sl] for c, v in signals.items()}),
                    table=MappingProxyType({**table, "file": f"{base.stem}-{k + 1}{base.suffix}",
                                            "r1": float(r1[at]), "r2": float(r2[at])}),
                    segment=k, part=part, **common)
        t0 = float(whole.t[seg.start])
        n_seg = seg.stop - seg.start
        if period and piece.n_samples < period:
            findings.append(_unused(piece, n_seg, f"it holds no whole period of the multisine ({period} samples)", t0))
        elif meta["kind"] not in EQUAL_LENGTH_KINDS and piece.n_samples < MIN_SEGMENT_SAMPLES:
            findings.append(_unused(piece, n_seg, f"shorter than the {MIN_SEGMENT_SAMPLES} samples a segment needs", t0))
        else:
            if period and piece.n_samples < n_seg:
                findings.append(_unused(piece, n_seg - piece.n_samples, "the parts of periods at its ends", t0))
            pieces.append(piece)
    return pieces, findings


def _head(run: Run, n: int) -> Run:
    """The first ``n`` samples of ``run``."""
    return replace(run, t=run.t[:n], signals=MappingProxyType({c: v[:n] for c, v in run.signals.items()}))


def usable_runs(runs: list[Run], findings: list[Finding], where) -> list[Run]:
    """The runs each reader keeps: every `EQUAL_LENGTH_KINDS` kind through `equal_lengths` (its
    findings appended to ``findings``); a `DatasetError` at ``where`` when none is left."""
    for kind in EQUAL_LENGTH_KINDS:
        runs, seen = equal_lengths(runs, kind)
        findings += seen
    if not runs:
        raise DatasetError(f"{where}: no run is left to use: " + "; ".join(f.message for f in findings))
    return runs


def equal_lengths(runs: list[Run], kind: str) -> tuple[list[Run], list[Finding]]:
    """Runs of ``kind`` (one of `EQUAL_LENGTH_KINDS`) as the frequency response combines them: whole runs of
    one length (another length refused); segments of noise-injection runs kept down to `min_noise_segment`
    of that length (the estimator takes each on its own DFT lines), longer ones cut to it; multisine
    segments (whole periods, averaged period by period) cut to it or left out."""
    same = [r for r in runs if r.kind == kind]
    whole = [r for r in same if r.segment is None]
    pieces = [r for r in same if r.segment is not None]
    if len(whole) >= 2:
        lengths = Counter(r.n_samples for r in whole)
        common = max(lengths, key=lambda n: (lengths[n], n))
        odd = [r for r in whole if r.n_samples != common]
        if odd:
            listing = ", ".join(f"{r.label} has {r.n_samples}" for r in odd)
            raise DatasetError(
                f"{odd[0].file}: {kind} runs must all have the same length because they are "
                f"combined frequency by frequency; {listing} samples while the other "
                f"{lengths[common]} {kind} run(s) have {common}"
            )
    if not pieces:
        return runs, []
    sizes = [r.n_samples for r in pieces]
    if whole:
        n = whole[0].n_samples
    elif any(r.multisine_block is not None for r in pieces):  # every run split: the length that keeps the most
        n = max(sizes, key=lambda m: (m * sum(s >= m for s in sizes), m))
    else:  # every run split: the longest segment's lines (the finest grid) are the estimate's
        n = max(sizes)
    shortest = min_noise_segment(n)
    out, findings = [], []
    for r in runs:
        if r.kind != kind or r.segment is None:
            out.append(r)
            continue
        multisine = r.multisine_block is not None
        least = n if multisine else shortest
        if r.n_samples < least:
            why = (f"shorter than the {n} samples of the other {kind} runs, with which it would be combined "
                   f"frequency by frequency" if multisine else
                   f"shorter than the {shortest} samples (half of the other {kind} runs' {n}) the frequency "
                   f"response's local polynomial method needs of a segment")
            findings.append(_unused(r, r.n_samples, why))
        else:
            if r.n_samples > n:
                findings.append(_unused(r, r.n_samples - n, f"its samples after the first {n}, the length of the "
                                        f"other {kind} runs"))
            out.append(_head(r, n) if r.n_samples > n else r)
    return out, findings


def min_noise_segment(n_common: int) -> int:
    """The fewest samples of a noise-injection segment the frequency response uses beside runs of
    ``n_common`` samples: half of them.

    The LPM (tapeid.ident, defaults R = 3, order 2) estimates each line of the ``n_common`` grid
    from every run's own DFT lines in the band of the whole runs' window of 2R+1 = 7 lines, and
    at least order + 2 = 4 of them, the fewest that leave one equation besides the run's transient
    polynomial (order + 1 coefficients). A segment of half the length has 4 lines in 8 lines of the
    common grid, one more than the whole runs' window, so the plant polynomial common to the runs
    spans almost the same band; a shorter one would stretch it (a quarter: 16 lines), over which
    the lightly damped tension resonance is no longer quadratic. ``benchmarks/bench_segments.py``
    (20 simulated runs, 6 split at a gap, a 46 Hz resonance of pole radius 0.99): the mean squared
    error in standard errors within 5 Hz of the resonance is 2.9 with segments down to half a run,
    3.6 down to a quarter, 5.2 down to an eighth, against 3.3 for the gap-free runs (the LPM's own
    bias at so sharp a resonance); over 2-250 Hz 1.09, 1.12 and 1.19 against 1.11.
    """
    return max(1, n_common // 2)


def _check_run_meta(i: int, meta: Any, toml_path: Path, plant: PlantParameters, one_file: str | None) -> None:
    where = f"{toml_path}: [[run]] number {i + 1}"
    if not isinstance(meta, dict):
        raise DatasetError(f"{where} must be a table, got {meta!r}")
    if "file" in meta:
        where += f" (file {meta['file']!r})"
    for key in ("kind", "r1", "r2") if one_file else ("file", "kind", "r1", "r2"):
        if key not in meta:
            raise DatasetError(f"{where} is missing the required key {key!r}")
    if "file" in meta and (not isinstance(meta["file"], str) or not meta["file"].strip()):
        raise DatasetError(f"{where}: 'file' must be a non-empty string, got {meta['file']!r}")
    if one_file and meta.get("file", one_file) != one_file:
        raise DatasetError(f"{where}: file = {meta['file']!r}, but every run is in {one_file!r} (the top-level "
                           f"'file'); expected no 'file' in [[run]] tables")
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


def _layout(doc: Mapping[str, Any], toml_path: Path, n_runs: int) -> tuple[Layout, str | None]:
    """The ``[columns]`` table, ``run_column`` and the top-level ``file`` of a one-file dataset, checked."""
    mapping = column_map(doc["columns"], toml_path, KNOWN_COLUMNS) if "columns" in doc else {}
    one_file, run_column = doc.get("file"), doc.get("run_column")
    if one_file is not None and (not isinstance(one_file, str) or not one_file.strip()):
        raise DatasetError(f"{toml_path}: file = {one_file!r}; expected the name of the one CSV file holding every run")
    if run_column is not None:
        if not isinstance(run_column, str) or not run_column.strip():
            raise DatasetError(f"{toml_path}: run_column = {run_column!r}; expected the name of the column that "
                               f"numbers the runs")
        if one_file is None:
            raise DatasetError(f"{toml_path}: run_column = {run_column!r} but no top-level 'file'; expected "
                               f"file = \"log.csv\", the one file holding every run")
        if run_column in KNOWN_COLUMNS or run_column in {c for c, _ in mapping.values()}:
            raise DatasetError(f"{toml_path}: run_column = {run_column!r} is a signal column; expected the column "
                               f"that numbers the runs 0, 1, 2 ...")
    elif one_file is not None and n_runs > 1:
        raise DatasetError(f"{toml_path}: file = {one_file!r} holds the {n_runs} runs but there is no run_column; "
                           f"expected run_column = \"run\", the column numbering the runs 0..{n_runs - 1}")
    return Layout(MappingProxyType(mapping), run_column), one_file


def _run_rows(numbers: np.ndarray, n_runs: int, csv_path: Path, column: str) -> list[np.ndarray]:
    """The rows of each run of a one-file dataset from its run-number column."""
    bad = np.flatnonzero((numbers != np.rint(numbers)) | (numbers < 0) | (numbers >= n_runs))
    if bad.size:
        r = int(bad[0])
        raise DatasetError(f"{csv_path}: data row {r + 1} (line {r + 2}), column {column!r}: {float(numbers[r])!r} is not a "
                           f"run number; expected an integer 0..{n_runs - 1} (the order of the {n_runs} [[run]] "
                           f"tables)")
    rows = [np.flatnonzero(numbers == i) for i in range(n_runs)]
    empty = [i for i, r in enumerate(rows) if not r.size]
    if empty:
        raise DatasetError(f"{csv_path}: no row has {column} = {empty[0]}, but dataset.toml has a [[run]] number "
                           f"{empty[0] + 1}; expected rows for runs 0..{n_runs - 1}")
    return rows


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


def load_dataset(path: str | os.PathLike, *, strict_clock: bool = False) -> Dataset:
    """Read and validate a dataset folder.

    Parameters
    ----------
    path : str or PathLike
        The dataset folder (the one holding ``dataset.toml``), or the ``dataset.toml`` file.
    strict_clock : bool, default False
        Refuse a clock with jitter beyond 1 % of a step, a gap, a repeated or out-of-order stamp
        or a rate off ``sample_rate_hz`` by more than 1e-4 (the reader before the spec's "Clocks").
        By default such a clock is read as it is (`tapeid.data._clock`) and `Dataset.findings` says
        what was seen and done; only a rate off by more than 0.1 % or stamps more than 0.2 of a
        sample off any uniform grid are refused.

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
    layout, one_file = _layout(doc, toml_path, len(metas))
    for i, meta in enumerate(metas):
        _check_run_meta(i, meta, toml_path, plant_parameters, one_file)
    ms = doc.get("multisine")
    period = ms.get("period_samples") if isinstance(ms, dict) else None
    period = period if isinstance(period, int) and not isinstance(period, bool) and period > 0 else None
    pieces: list[Run] = []
    findings: list[Finding] = []
    if one_file is not None:
        csv_path = folder / one_file
        header, data, resolved = _read_csv(csv_path, layout)
        if layout.run_column is None:
            every = [None]
        else:
            every = _run_rows(data[:, header.index(layout.run_column)], len(metas), csv_path, layout.run_column)
        for i, (meta, rows) in enumerate(zip(metas, every)):
            got, seen = run_pieces(i, meta, csv_path, resolved, data, rows, float(fs), plant_parameters,
                                    strict_clock, period if "multisine_block" in meta else None)
            pieces += got
            findings += seen
    else:
        for i, meta in enumerate(metas):
            csv_path = folder / meta["file"]
            header, data, resolved = _read_csv(csv_path, layout)
            got, seen = run_pieces(i, meta, csv_path, resolved, data, None, float(fs), plant_parameters,
                                    strict_clock, period if "multisine_block" in meta else None)
            pieces += got
            findings += seen
    pieces = usable_runs(pieces, findings, toml_path)
    findings.sort(key=lambda f: (f.run, -1 if f.time_s is None else f.time_s))
    runs = tuple(pieces)
    multisine = _check_multisine(doc.get("multisine"), metas, runs, toml_path)
    return Dataset(path=folder, name=name, sample_rate_hz=float(fs), notes=notes,
                   plant_table=plant, operating_point=op, truth=truth, runs=runs,
                   plant=plant_parameters, multisine=multisine, findings=tuple(findings))


def _check_multisine(table: Any, metas: list, runs: Sequence[Run], toml_path: Path) -> dict | None:
    """Validate the ``[multisine]`` table and the ``multisine_block`` of the runs (a period must divide each run)."""
    marked = [(metas[r.source_run], r) for r in runs if "multisine_block" in metas[r.source_run]]
    if table is None:
        if any("multisine_block" in m for m in metas):
            first = next(m for m in metas if "multisine_block" in m)
            raise DatasetError(f"{toml_path}: run {first.get('file', '')!r} has multisine_block but the dataset has "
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
    if not any("multisine_block" in m for m in metas):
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
