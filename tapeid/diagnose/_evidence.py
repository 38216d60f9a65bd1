"""What a dataset says, prepared once for the diagnosis: never the ``[truth]`` table.

Three kinds of evidence, each with its own uncertainty:

* the measured frequency response u -> [V, T] (``tapeid.ident.estimate_frf``, instrumented
  estimator, LPM), as measured. The data see a zero-order-hold plant sampled at T = 1/fs, and a
  speed from encoder angles differenced over one sample (the mean over the previous sample):
  every model response compared with them is the sampled-data response of the frequency-domain
  fit (`tapeid.diagnose._compare.response`), the hold and the speed average on the model side,
  inside the alias sum. (Dividing the data by the average's factor at the base frequency only
  is wrong by the alias terms: 8 % on u->V at 100 Hz, far beyond the response's uncertainty on
  data with little speed noise.)
* tension lines once per revolution of each reel: the tension residual (`residual_lines`: the
  measured tension minus the model's replay of the measured inputs) resampled uniformly in
  that reel's angle (integrated from its measured speed, so the line stays at order 1 while
  V/(2 pi r) drifts with the radius), and the power in the order-1 bins compared with the local
  noise floor of the order spectrum (`OrderLine`).
* the steady input: mean u over runs at constant speed with its standard error from batch means
  (`SteadyInput`), which a friction torque offsets by C/Kt on both inputs.
"""

from __future__ import annotations

__all__ = ["Evidence", "gather"]

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np

from tapeid.errors import DatasetError
from tapeid.ident import DEFAULT_BAND_HZ, MIN_SAMPLES, FrequencyResponse, assess_dataset, estimate_frf, fitted_lines
from tapeid.ident import MIN_SPEED as ASSESSED_MIN_SPEED
from tapeid.model import OperatingPoint

#: Band [Hz] in which the diagnosis compares models with the measured response: the one band rule
#: of the analysis, identify's fitted band (`tapeid.ident.DEFAULT_BAND_HZ`, or the band the caller
#: fitted), so that the diagnosis reuses the identification's response, engine and fit.
BAND_HZ = tuple(DEFAULT_BAND_HZ)
#: Every STRIDE-th DFT line of the band, as identify fits them (every line: the LPM's correlation
#: of neighbouring lines is in the jackknife's scatter and the adequacy gate's covariance factor).
STRIDE = 1
#: Half-width (bins) of the neighbourhood whose median gives the noise floor of an order line.
FLOOR_BINS = 12
#: Number of order-1 bins summed (the line and one either side).
LINE_BINS = 3
ORDER_NAMES = {1: "once-per-revolution", 2: "twice-per-revolution"}
#: Minimum speed [m/s] of a run used for lines and steady inputs, and the shortest run (the assessment's).
MIN_SPEED = ASSESSED_MIN_SPEED


@dataclass(frozen=True)
class OrderLine:
    """The once-per-revolution tension line of one reel in one run.

    ``power``: summed power of the order-1 bins [N^2 per bin, DFT scaling], ``floor``: noise floor
    per bin (median of the neighbourhood / ln 2), ``ratio = power/(LINE_BINS*floor)`` (about 1
    without a line), ``amplitude`` [N] the line's peak amplitude above the floor, ``freq_hz`` the
    mean rotation frequency V/(2 pi r) of that reel in the run, ``n_points`` the resampled length.
    """

    run: int
    reel: int
    freq_hz: float
    power: float
    floor: float
    ratio: float
    amplitude: float
    n_points: int
    #: 1: once per revolution (an eccentric pack or hub); 2: twice (an oval hub, a pack pressed flat)
    order: int = 1


@dataclass(frozen=True)
class SteadyInput:
    """Mean inputs [V] of a constant-speed record with standard errors, and where it ran."""

    label: str
    u_mean: tuple[float, float]
    u_se: tuple[float, float]
    operating_point: OperatingPoint


@dataclass(frozen=True, eq=False)
class Evidence:
    """Everything the diagnosis compares models with (see module doc). Built by `gather`."""

    dataset: str
    fs: float
    plant: object
    operating_point: OperatingPoint
    frf: FrequencyResponse | None
    frf_band: FrequencyResponse | None
    lines: tuple[OrderLine, ...]
    steady_inputs: tuple[SteadyInput, ...]
    warnings: tuple[str, ...]
    #: The twice-per-revolution lines (no library effect makes one: they are reported, not fitted).
    twice_lines: tuple[OrderLine, ...] = ()
    #: Bands [Hz] left out of ``frf`` and ``frf_band``: the assessment's mains-hum lines
    #: (`tapeid.ident.DataAssessment.excluded_hz`), as identify leaves them out of its fit.
    excluded_hz: tuple[tuple[float, float], ...] = ()


def operating_point(dataset) -> OperatingPoint:
    """The operating point of the dataset's assessment (`tapeid.ident.assess_dataset`): one for
    every command. A missing or contradicted ``[operating_point]`` is a `DatasetError`."""
    a = assess_dataset(dataset)
    a.check()
    return a.operating_point


def _integrate(t, w):
    return np.concatenate(([0.0], np.cumsum(0.5 * np.diff(t) * (w[1:] + w[:-1]))))


def order_line(t, T, omega, run: int, reel: int, order: int = 1) -> OrderLine | None:
    """The line of ``T`` at ``order`` times the rotation of a reel turning at ``omega`` [rad/s], in
    the reel's angle (None if too few turns)."""
    theta = _integrate(t, omega)
    n_rev = int(np.floor(theta[-1] / (2 * np.pi)))
    if n_rev < 4 * FLOOR_BINS or np.any(np.diff(theta) <= 0):
        return None
    n_line = order * n_rev  # the bin of the line: ``order`` periods per revolution
    n = int(2 ** math.ceil(math.log2(max(len(t), 64))))
    grid = np.linspace(0.0, n_rev * 2 * np.pi, n, endpoint=False)
    y = np.interp(grid, theta, T)
    k = np.arange(n)
    y = y - np.polyval(np.polyfit(k, y, 1), k)
    X = np.fft.rfft(y)
    P = np.abs(X) ** 2
    if n_line + FLOOR_BINS + 1 > len(P):
        return None
    lo, hi = max(n_line - FLOOR_BINS, 1), n_line + FLOOR_BINS + 1
    neigh = [j for j in range(lo, hi) if abs(j - n_line) > LINE_BINS // 2 + 1]
    floor = float(np.median(P[neigh]) / math.log(2))
    core = P[n_line - LINE_BINS // 2:n_line + LINE_BINS // 2 + 1]
    power = float(np.sum(core))
    excess = max(power - LINE_BINS * floor, 0.0)
    amplitude = 2.0 * math.sqrt(excess) / n
    freq = float(order * np.mean(omega) / (2 * np.pi))
    return OrderLine(run, reel, freq, power, max(floor, 1e-300), power / max(LINE_BINS * floor, 1e-300),
                     amplitude, n, order)


def _batch_se(x: np.ndarray, batches: int = 8) -> float:
    m = len(x) // batches
    means = x[:m * batches].reshape(batches, m).mean(axis=1)
    return float(np.std(means, ddof=1) / math.sqrt(batches))


def _clamp(r: float, plant) -> float:
    return min(max(float(r), plant.r_inner), plant.r_outer)


def _settled_part(run, index: int, eps: float, plant) -> SteadyInput | None:
    """The second half of a start-up run when the speed has settled there (within 2 %)."""
    V = run.tape_speed(eps)
    half = run.n_samples // 2
    v = V[half:]
    if half < 128 or abs(np.mean(v)) < MIN_SPEED or np.std(v) > 0.02 * abs(np.mean(v)):
        return None
    r1, r2 = (np.asarray(a)[half:] for a in run.radii(eps))
    op = OperatingPoint(_clamp(np.mean(r1), plant), _clamp(np.mean(r2), plant), float(np.mean(v)),
                        float(np.mean(run.signals["T"][half:])))
    u = run.u[half:]
    return SteadyInput(f"run {index} ({run.file.name}), settled half", tuple(map(float, u.mean(axis=0))),
                       tuple(_batch_se(u[:, j]) for j in range(2)), op)


def residual_lines(ev: Evidence, dataset, predict) -> Evidence:
    """The evidence with its order lines taken from the tension residual T - T_model(u).

    ``predict(run) -> T_model`` replays a run's measured inputs through a model. Under feedback
    the measured inputs carry the controller's reaction to a ripple; the residual removes it,
    so that the line left is the open-loop response to the eccentricity.
    """
    lines = []
    for ln_run in sorted({ln.run for ln in ev.lines}):
        run = dataset.runs[ln_run]
        resid = np.asarray(run.signals["T"]) - predict(run)
        # only the reels whose line the evidence kept (one crossing a hum band was left out)
        for reel in sorted({ln.reel for ln in ev.lines if ln.run == ln_run}):
            line = order_line(run.t, resid, run.signals[f"omega{reel}"], ln_run, reel)
            if line is not None:
                lines.append(line)
    return dataclasses.replace(ev, lines=tuple(lines))


def band_of(frf: FrequencyResponse, band_hz: tuple[float, float] = BAND_HZ,
            excluded_hz: tuple[tuple[float, float], ...] = ()) -> FrequencyResponse:
    """The lines of ``frf`` the diagnosis compares models with: identify's (`tapeid.ident.fitted_lines`:
    ``band_hz`` without the ``excluded_hz`` hum lines), every `STRIDE`-th line."""
    frf = fitted_lines(frf, band_hz, excluded_hz)
    f = frf.freqs_hz
    idx = np.arange(len(f))[::STRIDE]
    return dataclasses.replace(frf, freqs_hz=f[idx], response=frf.response[idx], covariance=frf.covariance[idx],
                               coherence=frf.coherence[idx], condition_number=frf.condition_number[idx])


def gather(dataset, frf: FrequencyResponse | None = None, op: OperatingPoint | None = None,
           band_hz: tuple[float, float] = BAND_HZ, estimator: str = "instrumented",
           excluded_hz: tuple[tuple[float, float], ...] = ()) -> Evidence:
    """The evidence of ``dataset`` (a `tapeid.data.Dataset`, its excluded runs left out); ``frf``
    to reuse an estimate, ``op`` the assessment's operating point, ``band_hz`` the fitted band,
    ``excluded_hz`` the assessment's hum bands (left out of the response: no line there is evidence).

    Reads the runs, ``[plant]`` and ``[operating_point]`` only.
    """
    notes: list[str] = []
    op = op or operating_point(dataset)
    fs = float(dataset.sample_rate_hz)
    eps = dataset.plant.thickness
    noise = dataset.runs_of_kind("noise_injection")
    measured = band = None
    if len(noise) >= 2:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                measured = frf if frf is not None else estimate_frf(dataset, estimator)
            notes += [str(w.message) for w in caught]
            measured = measured.without(excluded_hz)
            band = band_of(measured, band_hz)
            if len(band.freqs_hz) < 8:
                notes.append(f"only {len(band.freqs_hz)} frequencies of the response lie in {band_hz} Hz")
                band = None
        except DatasetError as exc:
            notes.append(f"no frequency response: {exc}")
    lines: list[OrderLine] = []
    twice: list[OrderLine] = []
    steady: list[SteadyInput] = []
    noise_means, noise_ops = [], []
    for i, run in enumerate(dataset.runs):
        if run.kind == "startup":
            item = _settled_part(run, i, eps, dataset.plant)
            if item is not None:
                steady.append(item)
            continue
        if run.kind not in ("noise_injection", "steady"):
            continue
        V = run.tape_speed(eps)
        if abs(np.mean(V)) < MIN_SPEED or run.n_samples < MIN_SAMPLES:
            continue
        for reel in (1, 2):
            omega = np.abs(run.signals[f"omega{reel}"])
            for order, found in ((1, lines), (2, twice)):
                # A reel's line sweeps with its radius; where it crosses a mains-hum band the power
                # there is the hum's, so that line is no evidence of eccentricity (as the response's
                # hum lines are none of the plant's).
                swept = (order * float(np.min(omega)) / (2 * np.pi), order * float(np.max(omega)) / (2 * np.pi))
                hum = [b for b in excluded_hz if b[0] <= swept[1] and swept[0] <= b[1]]
                if hum:
                    notes.append(f"run {i} ({run.file.name}): reel {reel}'s {ORDER_NAMES[order]} line "
                                 f"({swept[0]:.1f}-{swept[1]:.1f} Hz) crosses the mains-hum band "
                                 f"{hum[0][0]:.1f}-{hum[0][1]:.1f} Hz and is left out")
                    continue
                line = order_line(run.t, run.signals["T"], run.signals[f"omega{reel}"], i, reel, order)
                if line is not None:
                    found.append(line)
        r1, r2 = (_clamp(np.mean(a), dataset.plant) for a in run.radii(eps))
        run_op = OperatingPoint(r1, r2, float(np.mean(V)), float(np.mean(run.signals["T"])))
        u = run.u
        if run.kind == "steady":
            steady.append(SteadyInput(f"run {i} ({run.file.name})", tuple(map(float, u.mean(axis=0))),
                                      tuple(_batch_se(u[:, j]) for j in range(2)), run_op))
        else:
            noise_means.append(u.mean(axis=0))
            noise_ops.append(run_op)
    if len(noise_means) >= 2:
        m = np.array(noise_means)
        ops = noise_ops
        mean_op = OperatingPoint(float(np.mean([o.r1 for o in ops])), float(np.mean([o.r2 for o in ops])),
                                 float(np.mean([o.speed for o in ops])), float(np.mean([o.tension for o in ops])))
        steady.append(SteadyInput(f"{len(m)} noise-injection runs", tuple(map(float, m.mean(axis=0))),
                                  tuple(map(float, m.std(axis=0, ddof=1) / math.sqrt(len(m)))), mean_op))
    return Evidence(dataset.name, fs, dataset.plant, op, measured, band, tuple(lines), tuple(steady), tuple(notes),
                    tuple(twice), tuple(excluded_hz))
