"""A run's clock as a logger wrote it (``shared/spec/dataset-format.md``, "Clocks").

The samples of a run are taken at ``sample_rate_hz``; ``t`` is how the logger stamped them. A PC
stamping each sample with its own clock scatters the stamps around the grid (jitter), a busy
logger drops samples (a step of two or more periods) or writes one twice (a repeated stamp).
`read_clock` accepts all three: it drops the repeated and out-of-order stamps, puts the samples on
the nominal grid ``a + n / sample_rate_hz`` and splits the run at its gaps into segments, and it
says what it did in `Finding` records. It refuses a clock whose mean rate is not
``sample_rate_hz`` (more than `CLOCK_RATE_LENIENT` relative) and stamps too far from any uniform
grid to be jitter (more than `CLOCK_JITTER_LIMIT` of a sample). ``strict=True`` is the reader
before these clocks were accepted (`check_clock`): any of them is refused.

A clock that passes the strict check is read as it is, stamps unchanged and no finding: every
dataset the strict reader accepts reads the same in both modes.
"""

from __future__ import annotations

__all__ = ["Finding"]

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from tapeid.errors import DatasetError

# Strict-clock tolerances. Each step of t may differ from the median step by CLOCK_STEP_RTOL of a
# step: a clock written with 6 significant digits (a spreadsheet, MATLAB's default) is off by up
# to half a unit of its last digit, 0.5 % of a 2 ms step at t ~ 2 s, and 1 % of a step (20 us at
# 500 Hz) shifts the phase at 100 Hz by 0.7 deg. A dropped or repeated sample (a 100 % step
# error) is always caught. The mean rate over the run must agree with sample_rate_hz to
# CLOCK_RATE_RTOL.
CLOCK_STEP_RTOL = 1e-2
CLOCK_RATE_RTOL = 1e-4
#: The lenient reader's rate tolerance: the spec's 0.1 % (about one sample over a 2 s run at 500 Hz).
CLOCK_RATE_LENIENT = 1e-3
#: A stamp may sit this fraction of a sample from the run's uniform grid and still be jitter: twice
#: the spec's 10 %, and below 0.25, where two neighbouring stamps could make a step of 1.5
#: periods that is neither one period nor a gap.
CLOCK_JITTER_LIMIT = 0.2
#: Jitter below this fraction of a sample (a clock printed with 6 digits) is not reported.
JITTER_REPORTED = 5e-3
#: Findings of one kind listed one by one per run; the rest are counted in one more finding.
MAX_LISTED = 10
#: The kinds of `Finding`.
FINDING_KINDS = ("clock_jitter", "clock_rate", "gap", "dropped_stamp", "segment_unused")


@dataclass(frozen=True)
class Finding:
    """One data-quality finding of the reader: what it saw in a run's clock and what it did.

    Attributes
    ----------
    run : int
        The run, 0-based index of its ``[[run]]`` table in ``dataset.toml``.
    file : str
        The run's file name (relative to the dataset folder).
    kind : str
        ``"clock_jitter"`` (stamps scatter around the grid; the samples were put on it),
        ``"clock_rate"`` (the stamps' mean rate is off ``sample_rate_hz`` by more than the strict
        reader's 1e-4 but within 0.1 %; the samples were put on the nominal grid),
        ``"gap"`` (samples missing: the run was split there), ``"dropped_stamp"`` (a repeated or
        out-of-order stamp: its sample was left out) or ``"segment_unused"`` (a segment too
        short for its use, or not a whole number of multisine periods, was left out).
    time_s : float or None
        Where: the stamp of the last sample before the gap or the dropped stamp(s), the start of
        the unused segment, s; None for ``clock_jitter`` and ``clock_rate`` (the whole run).
    count : int
        Samples concerned: missing in the gap, stamps dropped, samples left out; 0 for
        ``clock_jitter`` and ``clock_rate``.
    message : str
        One line for a person, naming the file and what was done.
    values : Mapping[str, float]
        Figures of the finding (read-only): ``clock_jitter``: ``rms`` and ``max`` (fraction of a
        sample period) and ``rate_hz`` (the clock's mean rate); ``clock_rate``: ``rate_hz``;
        ``gap``: ``step_s`` (the step over the gap); others: empty.
    """

    run: int
    file: str
    kind: str
    time_s: float | None
    count: int
    message: str
    values: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", MappingProxyType(dict(self.values)))

    def to_json(self) -> dict[str, Any]:
        """The finding as JSON-ready plain types."""
        return {"run": self.run, "file": self.file, "kind": self.kind, "time_s": self.time_s,
                "count": self.count, "message": self.message, "values": dict(self.values)}


@dataclass(frozen=True, eq=False)
class Clock:
    """What `read_clock` made of a run's stamps.

    ``keep``: indices of the samples kept (into the file's rows, increasing); ``grid``: their
    index on the nominal grid (0 for the first; steps of 2 or more are gaps); ``t``: their times
    on the nominal grid, s (the stamps themselves when the clock passed the strict check);
    ``segments``: slices of ``keep``/``t`` between the gaps; ``findings``: what was seen.
    """

    keep: np.ndarray
    grid: np.ndarray
    t: np.ndarray
    segments: tuple[slice, ...]
    findings: tuple[Finding, ...]


def _row_label(i: int) -> str:
    return f"data row {i + 1} (line {i + 2})"


def check_clock(t: np.ndarray, fs: float, where: str, sample_label: Callable[[int], str] | None = None) -> None:
    """Refuse a clock that is not strictly increasing, not uniform, or not at `fs` (Hz): the strict reader.

    ``where`` names the file (and variable) in the message; ``sample_label(i)`` names sample ``i``
    (0-based), by default as the CSV's data row and line.
    """
    label = sample_label or _row_label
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


def _increasing(t: np.ndarray) -> np.ndarray:
    """Indices of the longest strictly increasing subsequence of ``t`` (O(n log n)): the fewest
    stamps dropped for the rest to be in order, whether a stamp repeats, lags or runs ahead."""
    tails: list[float] = []     # the smallest last stamp of an increasing run of each length
    tail_idx: list[int] = []
    prev = np.full(t.size, -1)
    for i, x in enumerate(t.tolist()):
        lo, hi = 0, len(tails)
        while lo < hi:          # first length whose tail is >= x
            mid = (lo + hi) // 2
            if tails[mid] < x:
                lo = mid + 1
            else:
                hi = mid
        if lo == len(tails):
            tails.append(x)
            tail_idx.append(i)
        else:
            tails[lo], tail_idx[lo] = x, i
        prev[i] = tail_idx[lo - 1] if lo else -1
    out = []
    i = tail_idx[-1]
    while i >= 0:
        out.append(i)
        i = prev[i]
    return np.array(out[::-1], dtype=int)


def _groups(idx: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive integers in ``idx`` as (first, count)."""
    if not idx.size:
        return []
    breaks = np.flatnonzero(np.diff(idx) != 1) + 1
    return [(int(g[0]), int(g.size)) for g in np.split(idx, breaks)]


def _listed(findings: list[Finding], run: int, file: str, kind: str, what: str) -> list[Finding]:
    """At most `MAX_LISTED` findings of a kind, the rest counted in one more."""
    if len(findings) <= MAX_LISTED:
        return findings
    rest = findings[MAX_LISTED:]
    n = sum(f.count for f in rest)
    return findings[:MAX_LISTED] + [Finding(run, file, kind, rest[0].time_s, n,
                                            f"{file}: {len(rest)} more {what} from t = {rest[0].time_s:.6g} s "
                                            f"({n} samples)")]


def read_clock(t: np.ndarray, fs: float, where: str, *, run: int, file: str, strict: bool = False,
               sample_label: Callable[[int], str] | None = None) -> Clock:
    """Read a run's clock ``t`` (s) logged at ``fs`` (Hz): see the module docstring.

    ``where`` names the file in messages, ``run`` and ``file`` go into the findings,
    ``sample_label(i)`` names sample ``i`` (0-based; default: the CSV's data row and line).

    Raises
    ------
    DatasetError
        ``strict`` and the clock is not uniform at ``fs`` (`check_clock`); else fewer than 2
        samples, a mean rate off ``fs`` by more than `CLOCK_RATE_LENIENT` (with the measured
        rate), or a stamp more than `CLOCK_JITTER_LIMIT` of a sample off the run's uniform grid.
    """
    label = sample_label or _row_label
    t = np.asarray(t, dtype=float)
    everything = np.arange(t.size)
    if strict:
        check_clock(t, fs, where, label)
        return Clock(everything, everything, t, (slice(0, t.size),), ())
    try:
        check_clock(t, fs, where, label)
        return Clock(everything, everything, t, (slice(0, t.size),), ())
    except DatasetError:
        if t.size < 2:
            raise
    findings: list[Finding] = []
    # 1. repeated and out-of-order stamps: the fewest dropped for the rest to increase ...
    keep = everything
    if not np.all(np.diff(t) > 0):
        keep = everything[np.concatenate(([True], np.diff(t) != 0))]   # a stamp written again: the first stays
        keep = keep[_increasing(t[keep])]
    if keep.size < 2:
        raise DatasetError(f"{where}: column 't': {keep.size} sample(s) left in order, expected at least 2")
    # ... and a stamp within half a period of the one before is the same sample written twice
    p = float(np.median(np.diff(t[keep])))
    close = np.flatnonzero(np.diff(t[keep]) < 0.5 * p)
    if close.size:
        kept, last = [int(keep[0])], float(t[keep[0]])
        for i in keep[1:].tolist():
            if t[i] - last >= 0.5 * p:
                kept.append(i)
                last = float(t[i])
        keep = np.array(kept, dtype=int)
    dropped = np.setdiff1d(everything, keep)
    listed = []
    for first, count in _groups(dropped):
        before = t[keep[np.searchsorted(keep, first) - 1]] if first > keep[0] else t[first]
        listed.append(Finding(run, file, "dropped_stamp", float(before), count,
                              f"{where}: {label(first)}: {count} repeated or out-of-order stamp(s) after "
                              f"t = {float(before):.6g} s dropped with their samples"))
    findings += _listed(listed, run, file, "dropped_stamp", "runs of repeated or out-of-order stamps")
    if keep.size < 2:
        raise DatasetError(f"{where}: column 't': {keep.size} sample(s) left in order, expected at least 2")
    # 2. the grid: each step is a whole number of periods (the median step), 2 or more a gap
    tk = t[keep]
    dt = np.diff(tk)
    p = float(np.median(dt))
    steps = np.maximum(np.rint(dt / p), 1).astype(int)
    grid = np.concatenate(([0], np.cumsum(steps)))
    # 3. the mean rate: the least-squares line t = a + b n over the kept samples
    b, a = np.polyfit(grid.astype(float), tk, 1)
    rate = 1.0 / b
    if abs(rate - fs) > CLOCK_RATE_LENIENT * fs:
        raise DatasetError(
            f"{where}: column 't' runs at {rate:.9g} Hz (the mean rate of {keep.size} samples over "
            f"{tk[-1] - tk[0]:.6g} s) but dataset.toml says sample_rate_hz = {fs!r}; they must agree to "
            f"{100 * CLOCK_RATE_LENIENT:g} % (a clock that drifts, or another rate)")
    # 4. jitter: each stamp's distance from that line, in samples
    e = (tk - (a + b * grid)) / b
    worst = int(np.argmax(np.abs(e)))
    if abs(e[worst]) > CLOCK_JITTER_LIMIT:
        i = int(keep[worst])
        raise DatasetError(
            f"{where}: {label(i)}, column 't': t = {float(t[i])!r} s is {abs(e[worst]):.3g} of a sample "
            f"{'late' if e[worst] > 0 else 'early'} on the run's uniform {rate:.6g} Hz grid; jitter up to "
            f"{CLOCK_JITTER_LIMIT:g} of a sample is accepted, beyond it the clock is not uniform (a late sample, "
            f"or a clock whose error accumulates)")
    rms, peak = float(np.sqrt(np.mean(e ** 2))), float(abs(e[worst]))
    if peak > JITTER_REPORTED:
        findings.insert(0, Finding(run, file, "clock_jitter", None, 0,
                                   f"{where}: the stamps scatter around the {fs:g} Hz grid by {100 * rms:.2g} % of a "
                                   f"sample rms, {100 * peak:.2g} % at most; the samples are used on the grid",
                                   {"rms": rms, "max": peak, "rate_hz": float(rate)}))
    if abs(rate - fs) > CLOCK_RATE_RTOL * fs:
        findings.insert(0, Finding(run, file, "clock_rate", None, 0,
                                   f"{where}: the clock runs at {rate:.9g} Hz, {100 * (rate / fs - 1):+.3g} % off "
                                   f"sample_rate_hz = {fs:g}; the samples are used on the {fs:g} Hz grid",
                                   {"rate_hz": float(rate)}))
    # 5. gaps split the run
    gaps = np.flatnonzero(steps >= 2)
    listed = []
    for g in gaps.tolist():
        missing = int(steps[g] - 1)
        listed.append(Finding(run, file, "gap", float(tk[g]), missing,
                              f"{where}: {missing} sample(s) missing after t = {float(tk[g]):.6g} s (a step of "
                              f"{float(dt[g]):.6g} s, {steps[g]} periods): the run is split there",
                              {"step_s": float(dt[g])}))
    findings += _listed(listed, run, file, "gap", "gaps")
    bounds = [0, *(gaps + 1).tolist(), keep.size]
    segments = tuple(slice(s, e_) for s, e_ in zip(bounds[:-1], bounds[1:]))
    return Clock(keep, grid, a + grid / fs, segments, tuple(findings))
