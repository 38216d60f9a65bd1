"""Sensor artefacts of a logged run: mains hum lines, a tension offset and a slow tension drift.

Mains hum (`hum_lines`): a line at 50 or 60 Hz or an integer multiple in the tension ``T``, the
plant inputs ``u1``, ``u2`` (pick-up in the amplifiers, or the controller feeding a humming
sensor back) or a logged speed ``V``. Each signal of a run is detrended, Hann-windowed and
transformed; at every mains harmonic below `TOP_FRACTION` of the Nyquist frequency the largest of
the three DFT bins nearest to it is compared with the noise floor of its neighbourhood: a
quadratic fitted to the log periodogram over `FLOOR_BINS` bins either side (the line's own
`GUARD_BINS` left out), so that the slope and the curvature of a resonance nearby are the floor's
and not the line's. The test is made on each run alone and on the mean of the normalised
periodograms of the runs of one length (M runs: M times the degrees of freedom, so that a line too
weak to show in one run shows in the dataset). The injected noise is broadband, so a line stands
out; it is called hum when

* its power over the floor has a chance below `P_LINE` under noise alone (the mean of M
  periodogram bins over their mean is Gamma(M, 1/M); three bins are tried);
* it is narrow: the bins 3 to 6 away hold less than 1/`NARROW_RATIO` of its excess over the
  floor (a Hann-windowed sinusoid falls by 31 dB there; a resonance of the plant or of the load
  cell, at these run lengths, does not);
* its interpolated frequency lies within `MAINS_TOLERANCE` (relative, plus a quarter of a bin)
  of the harmonic;
* it is not a reel's: a run in which a reel-rotation line (orders 1 to `ROTATION_ORDERS` of
  either reel, omega/(2 pi), eqs. (1)-(2): the eccentricity lines, which move with the reel's
  radius) stays within two bins of the harmonic for half of the run or more is left out of the
  test at that harmonic.

Its amplitude is the excess power of the five bins around it (the Hann main lobe) over the floor,
in the signal's unit (N, V, m/s): a sinusoid A cos(2 pi f t) holds n (A/2)^2 sum(w^2) there.

Offset and drift (`tension_trend`): the mean tension minus the ``[operating_point]`` tension, and
the slope of a straight line through the tension [N/s], each with its standard error from
`BATCHES` batch means (the tension under injection is coloured noise: the batch means are nearly
independent where the samples are not). Neither harms the frequency response: a constant offset
lives in the DFT line 0, which no estimate uses, and a ramp over a run is a smooth leakage term
that the LPM's transient polynomial removes (`tapeid.ident._lpm`); they are reported so that a
user knows the sensor reads off its set point or wanders.
"""

from __future__ import annotations

__all__ = ["MAINS_HZ", "HumLine", "TensionTrend", "hum_lines", "tension_trend"]

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import special  # digamma and the Gamma tail (scipy.stats costs half a second to import)

#: The mains frequencies [Hz] whose lines and harmonics are looked for.
MAINS_HZ = (50.0, 60.0)
#: Harmonics up to this fraction of the Nyquist frequency (next to it the floor has too few bins).
TOP_FRACTION = 0.9
#: Chance under noise alone below which a bin is a line (some 30 tests a run at 500 Hz: 2 mains,
#: 4 harmonics, 4 signals; a false line in about one dataset of 1e4 with 20 runs).
P_LINE = 1e-7
#: A line's excess over the floor is this many times the mean excess of the bins 3 to 6 away (narrow).
NARROW_RATIO = 8.0
#: Variance factor of a log level fitted to Hann-windowed bins (neighbours correlated by 1/4 in power).
HANN_CORRELATION = 2.0
#: Bins either side fitted for the floor, and the line's own bins left out of it.
FLOOR_BINS = 20
GUARD_BINS = 4
#: Relative tolerance of a hum line's frequency to its mains harmonic (the grid's own +-0.2 %, and more).
MAINS_TOLERANCE = 0.005
#: Reel-rotation orders (eccentricity lines) a hum candidate is checked against.
ROTATION_ORDERS = 3
#: Batches of a run for the standard errors of its mean tension and its slope.
BATCHES = 8
#: The signals looked at, with their units.
UNITS = {"T": "N", "u1": "V", "u2": "V", "V": "m/s"}


@dataclass(frozen=True)
class HumLine:
    """One mains-hum line found in one signal, of one run (``run`` its label) or of the ``n_runs``
    runs of one length together (``run`` None).

    ``signal`` (``T``, ``u1``, ``u2``, ``V``) and its ``unit``, ``mains_hz`` (50 or 60) and
    ``harmonic`` (1 the fundamental), ``freq_hz`` the interpolated frequency, ``amplitude`` the
    sinusoid's amplitude [signal unit] (RMS over the runs), ``ratio`` the peak bin's power over the
    floor, ``p_value`` its chance under noise alone, ``resolution_hz`` the runs' DFT spacing.
    """

    run: str | None
    signal: str
    unit: str
    mains_hz: float
    harmonic: int
    freq_hz: float
    amplitude: float
    ratio: float
    p_value: float
    n_runs: int
    resolution_hz: float

    @property
    def nominal_hz(self) -> float:
        """The harmonic's frequency, harmonic times the mains frequency [Hz]."""
        return self.harmonic * self.mains_hz

    def describe(self) -> str:
        """``50 Hz (x1) 3.02 mN``: the line in the signal's unit, milli- below 1."""
        a, unit = (self.amplitude * 1e3, "m" + self.unit) if self.amplitude < 1 else (self.amplitude, self.unit)
        return f"{self.nominal_hz:g} Hz {a:.3g} {unit}"

    def to_json(self) -> dict:
        return {"run": self.run, "signal": self.signal, "unit": self.unit, "mains_hz": self.mains_hz,
                "harmonic": self.harmonic, "freq_hz": self.freq_hz, "amplitude": self.amplitude,
                "ratio": self.ratio, "p_value": self.p_value, "n_runs": self.n_runs}


def _rotation_lines(omegas: Sequence[np.ndarray]) -> np.ndarray:
    """The reel-rotation lines of a run, orders 1..`ROTATION_ORDERS` of each reel [Hz], one row
    each, over the run (the speeds smoothed over 32 samples: encoder noise)."""
    kernel = np.ones(32) / 32
    rows = [order * np.abs(np.convolve(w, kernel, mode="valid")) / (2 * math.pi)
            for w in omegas if len(w) >= 64 for order in range(1, ROTATION_ORDERS + 1)]
    return np.array(rows) if rows else np.zeros((0, 1))


def _rotation_share(lines: np.ndarray, f_hz: float, half_hz: float) -> float:
    """The largest share of the run during which one of its rotation ``lines`` lies within
    ``half_hz`` of ``f_hz``."""
    return float(np.max(np.mean(np.abs(lines - f_hz) <= half_hz, axis=1))) if len(lines) else 0.0


def _periodogram(x: np.ndarray) -> np.ndarray:
    k = np.arange(len(x))
    y = x - np.polyval(np.polyfit(k, x, 1), k)  # the offset and a drift do not leak into the floor
    return np.abs(np.fft.rfft(np.hanning(len(x)) * y)) ** 2


_OFFSETS = np.array([i for i in range(-FLOOR_BINS, FLOOR_BINS + 1) if abs(i) > GUARD_BINS])
_VANDER = np.vander(_OFFSETS.astype(float), 3)
#: least-squares quadratic through the neighbours' log power, and its variance factor at the centre
_FIT = np.linalg.pinv(_VANDER)
_LEVERAGE = float(np.linalg.inv(_VANDER.T @ _VANDER)[2, 2])
_NODES, _WEIGHTS = np.polynomial.hermite.hermgauss(24)


def _floor(P: np.ndarray, m: int, j0: int):
    """The floor of the mean ``P`` of ``m`` periodograms near bin ``j0`` (module doc): (bin -> mean
    power, the standard deviation of the fitted log level at ``j0``)."""
    coef = _FIT @ np.log(np.maximum(P[j0 + _OFFSETS], 1e-300))
    # E[log] of a Gamma(m, 1/m) variable is digamma(m) - log(m): the fitted log level is that much low
    bias = float(special.digamma(m)) - math.log(m)
    # the fit's spread at the centre: var(log) = trigamma(m) per bin, Hann's neighbouring bins correlated
    sd = math.sqrt(HANN_CORRELATION * float(special.polygamma(1, m)) * _LEVERAGE)
    return (lambda i: math.exp(coef[0] * (i - j0) ** 2 + coef[1] * (i - j0) + coef[2] - bias)), sd


def _p_value(ratio: float, m: int, sd: float) -> float:
    """The chance that the largest of three bins of a mean of ``m`` periodograms lies ``ratio`` times
    above a floor whose log has the standard deviation ``sd`` (Gamma(m, 1/m) over a log-normal error)."""
    if 3.0 * float(special.gammaincc(m, m * ratio)) >= P_LINE:
        return 1.0  # not a line even with an exact floor (the floor's error only widens the tail)
    tail = special.gammaincc(m, m * ratio * np.exp(math.sqrt(2.0) * sd * _NODES))
    return min(1.0, 3.0 * float(np.sum(_WEIGHTS * tail) / math.sqrt(math.pi)))


def _test(P: np.ndarray, m: int, j0: int, f: float, df: float):
    """(peak bin, frequency, ratio, p) of a line near bin ``j0`` of ``P`` (the mean of ``m``
    periodograms), or None when there is none (module doc)."""
    floor_at, sd = _floor(P, m, j0)
    j = j0 - 1 + int(np.argmax(P[j0 - 1:j0 + 2]))
    ratio = float(P[j] / floor_at(j))
    p = _p_value(ratio, m, sd)
    if p >= P_LINE:
        return None
    side = [i for i in range(j - 6, j + 7) if abs(i - j) >= 3]
    side_excess = float(np.mean([P[i] / floor_at(i) for i in side])) - 1.0
    if side_excess * NARROW_RATIO > ratio - 1.0:
        return None
    a, b, c = (math.log(max(P[i], 1e-300)) for i in (j - 1, j, j + 1))
    curv = a - 2 * b + c
    delta = 0.5 * (a - c) / curv if curv < 0 else 0.0  # Gaussian interpolation of the Hann peak
    f_line = (j + max(-0.5, min(0.5, delta))) * df
    if abs(f_line - f) > MAINS_TOLERANCE * f + 0.25 * df:
        return None
    return j, f_line, ratio, p


def _amplitude(P: np.ndarray, m: int, j0: int, j: int, n: int) -> float:
    """The amplitude of the sinusoid whose Hann main lobe (bins j-2..j+2) stands above the floor of ``P``."""
    floor_at, _ = _floor(P, m, j0)
    excess = float(sum(P[i] - floor_at(i) for i in range(j - 2, j + 3)))
    return 2.0 * math.sqrt(max(excess, 0.0) / (n * 0.375 * (n - 1)))  # sum of Hann's w^2: 3 (n - 1)/8


def hum_lines(runs: Sequence, fs: float, excited_hz: Sequence[float] = ()) -> tuple[HumLine, ...]:
    """The mains-hum lines (module doc) of the ``T``, ``u1``, ``u2`` and (when logged) ``V`` columns
    of ``runs`` (`tapeid.data.Run` with finite samples) sampled at ``fs`` [Hz]: those of each run,
    then those of the runs of each length together (two runs or more). A harmonic within two DFT
    lines of one of ``excited_hz`` (the lines of a periodic excitation, a multisine's: as narrow as
    hum, and put there on purpose) is not tested."""
    fs = float(fs)
    excited = np.asarray(excited_hz, float)
    out: list[HumLine] = []
    groups: dict[tuple[int, str], list[tuple[np.ndarray, object]]] = {}
    for run in runs:
        rotation = _rotation_lines([np.asarray(run.signals[c], float) for c in ("omega1", "omega2")
                                    if c in run.signals])
        shares: dict[float, float] = {}  # one share per harmonic, for every signal of the run
        for name in UNITS:
            if name not in run.signals:
                continue
            x = np.asarray(run.signals[name], float)
            if len(x) < 8 * FLOOR_BINS or np.ptp(x) == 0:
                continue
            groups.setdefault((len(x), name), []).append((_periodogram(x), (rotation, shares), run.label))
    together: list[HumLine] = []
    for (n, name), members in groups.items():
        df = fs / n
        for mains in MAINS_HZ:
            for h in range(1, int(TOP_FRACTION * fs / 2 / mains) + 1):
                f = h * mains
                j0 = int(round(f / df))
                if j0 - FLOOR_BINS < 1 or j0 + FLOOR_BINS + 6 >= n // 2:
                    continue
                if excited.size and np.min(np.abs(excited - f)) <= 2 * df:
                    continue
                fit = []
                for P, (rotation, shares), label in members:
                    if f not in shares:
                        shares[f] = _rotation_share(rotation, f, 2 * df)
                    if shares[f] < 0.5:
                        fit.append((P, label))
                for P, label in fit:
                    found = _test(P, 1, j0, f, df)
                    if found is not None:
                        j, f_line, ratio, p = found
                        out.append(HumLine(label, name, UNITS[name], mains, h, f_line, _amplitude(P, 1, j0, j, n),
                                           ratio, p, 1, df))
                if len(fit) >= 2:
                    # each run's periodogram over its own level near the line, so that a loud run does
                    # not outweigh the others (the mean is then Gamma(M, 1/M) under noise alone)
                    band = slice(j0 - FLOOR_BINS, j0 + FLOOR_BINS + 1)
                    mean_P = np.mean([P / np.median(P[band]) for P, _ in fit], axis=0)
                    found = _test(mean_P, len(fit), j0, f, df)
                    if found is not None:
                        j, f_line, ratio, p = found
                        amp = _amplitude(np.mean([P for P, _ in fit], axis=0), len(fit), j0, j, n)
                        together.append(HumLine(None, name, UNITS[name], mains, h, f_line, amp, ratio, p, len(fit),
                                                df))
    return tuple(out) + tuple(together)


@dataclass(frozen=True)
class TensionTrend:
    """The mean tension of a run relative to the set point and its drift (module doc).

    ``offset`` [N] mean T minus the ``[operating_point]`` tension (None without one), ``offset_se``
    the standard error of the mean, ``drift`` [N/s] the slope of a straight line through T and
    ``drift_se`` its standard error, ``duration_s`` the run's length.
    """

    offset: float | None
    offset_se: float
    drift: float
    drift_se: float
    duration_s: float


def tension_trend(T: np.ndarray, fs: float, set_point: float | None) -> TensionTrend | None:
    """The `TensionTrend` of a finite tension record ``T`` [N] at ``fs`` [Hz] (None when shorter
    than `BATCHES` x 16 samples)."""
    T = np.asarray(T, float)
    m = len(T) // BATCHES
    if m < 16:
        return None
    t = np.arange(len(T)) / fs
    means = T[:m * BATCHES].reshape(BATCHES, m).mean(axis=1)
    centres = t[:m * BATCHES].reshape(BATCHES, m).mean(axis=1)
    slope, icpt = np.polyfit(centres, means, 1)
    resid = means - (slope * centres + icpt)
    s2 = float(np.sum(resid ** 2) / (BATCHES - 2))
    drift_se = math.sqrt(s2 / float(np.sum((centres - centres.mean()) ** 2)))
    offset_se = float(np.std(means, ddof=1) / math.sqrt(BATCHES))
    offset = None if set_point is None else float(np.mean(T)) - float(set_point)
    return TensionTrend(offset, offset_se, float(slope), drift_se, len(T) / fs)
