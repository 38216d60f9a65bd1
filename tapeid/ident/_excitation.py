"""Multisine injection for a real rig, designed on the model (issue 17, item 1).

`design_multisine` returns a `MultisineDesign`: random-phase multisines on the two inputs d1, d2,
one period of ``period`` samples at the controller's rate, on a frequency grid of DFT lines
``k fs / period`` inside a band (default: from the model's tension resonance f_r, ``f_r/20`` to
``4 f_r``, at least two lines up and at most 0.8 Nyquist).

- **Grid.** ``"random-odd"`` (default, Pintelon & Schoukens): the odd lines of the band, one of
  every three consecutive odd lines left out at random; the left-out odd lines and all even
  lines are the *detection lines* where the output shows the nonlinear distortion. ``"odd"``:
  all odd lines; ``"all"``: every line; ``"log"``: odd lines nearest to a logarithmic grid of
  ``lines_per_decade`` (fewer lines, more power on each: the lowest variance per line for a fit).
- **Orthogonal between inputs (Hadamard).** The runs alternate two blocks:
  block 0 plays ``(s1, s2)``, block 1 ``(s1, -s2)``. At every excited line the two blocks give
  the 2x2 input matrix ``[[S1, S1], [S2, -S2]]``, orthogonal up to the amplitudes, so that one
  experiment gives the whole 2x2 response at full resolution.
- **Crest factor.** The phases start random (seeded) and are improved by iterative clipping
  (Van der Ouderaa et al. 1988): clip the time signal, keep the amplitudes, take the phases;
  first of each input, then of the tension predicted for both blocks (its peak is what the
  band limits).
- **Amplitude.** The line amplitudes of input i follow ``1/|d_i -> T|`` on the model (``shape``
  ``"tension"``; ``"flat"``: equal), each input gets the same RMS [V]. Unless given, the common RMS is chosen so that
  the closed-loop tension predicted on the model, ``T = [(I + G K)^-1 G]_T d`` (G the sampled
  plant response `PlantModel.response`, K the design's loops with the decoupling of eq. (19) at
  the operating point and the lowered Appendix B gains), peaks at ``margin x band x T0`` over
  both blocks. A given amplitude that the model says slackens the tape is refused.

Bad settings raise `tapeid.errors.ParameterError` naming the setting.
"""

from __future__ import annotations

__all__ = ["MultisineDesign", "design_multisine", "load_excitation"]

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tapeid.errors import DatasetError, ParameterError
from tapeid.files import read_excite_folder
from tapeid.model import PlantParameters, TransportModel, measurement_effects

GRIDS = ("random-odd", "odd", "all", "log")
SHAPES = ("tension", "flat")
#: What the tension band bounds: the peak deviation (the tension stays inside the band) or the
#: standard deviation (the lab's `noise_injection` convention for the paper's "20 % variation").
BAND_MEASURES = ("peak", "std")
#: Largest ratio of line amplitudes of the ``tension`` shape.
AMPLITUDE_RANGE = 10.0
#: Effects of the measurement path only (the tension that slackens is before them): the
#: registry's at import (`tapeid.model.measurement_effects`).
MEASUREMENT_EFFECTS = measurement_effects()
#: Hadamard signs of the two inputs in the two blocks (rows: block, columns: input).
HADAMARD = np.array([[1.0, 1.0], [1.0, -1.0]])


@dataclass(frozen=True, eq=False)
class MultisineDesign:
    """A designed two-input multisine (all arrays read-only).

    Attributes
    ----------
    fs : float
        Sample rate [Hz].
    period : int
        Samples per period.
    periods : int
        Periods per run.
    runs : int
        Runs of the experiment; run r plays Hadamard block ``r % 2`` (each logged as one run,
        a run restarted at the operating point: the reels hold only a few seconds of tape).
    lines : ndarray (nl,) int
        Excited DFT lines (both inputs), ``f = lines fs / period``.
    spectra : ndarray (M, nl, 2) complex
        DFT coefficients (numpy ``rfft`` of one period) of s1, s2 at ``lines``.
    signals : ndarray (M, period, 2)
        One period of s1, s2 [V].
    signs : ndarray (2, 2)
        Hadamard signs: block b plays ``signs[b, i] s_i``.
    rms_v : float
        RMS of each input [V].
    crest_factors : (float, float)
        Peak / RMS of s1, s2.
    band_hz : (float, float)
        The band excited.
    tension_n, tension_band : float
        Operating tension [N] and the allowed relative variation (0.2: +-20 %).
    predicted_tension_range : (float, float)
        Min and max of the tension predicted on the model over both blocks [N].
    resonance_hz : float
        The model's tension resonance (peak of the predicted ``|d -> T|``).
    """

    fs: float
    period: int
    periods: int
    lines: np.ndarray
    spectra: np.ndarray
    signals: np.ndarray
    signs: np.ndarray
    rms_v: float
    crest_factors: tuple[float, float]
    band_hz: tuple[float, float]
    tension_n: float
    tension_band: float
    predicted_tension_range: tuple[float, float]
    resonance_hz: float
    grid: str = "random-odd"
    seed: int = 0
    runs: int = 2
    #: The loop-gain factors (velocity, tension) the amplitude was designed for; the lab plays it with them.
    gain_scale: tuple[float, float] = (0.5, 0.5)

    def __post_init__(self):
        for name in ("lines", "spectra", "signals", "signs"):
            a = np.array(getattr(self, name))
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def freqs_hz(self) -> np.ndarray:
        return self.lines * self.fs / self.period

    @property
    def n_blocks(self) -> int:
        return 2

    @property
    def duration_s(self) -> float:
        """Logged time of the whole experiment [s] (all runs)."""
        return self.runs * self.periods * self.period / self.fs

    @property
    def realisations(self) -> int:
        """Sets of random phases (one per pair of runs)."""
        return int(self.signals.shape[0])

    def block(self, b: int, periods: int | None = None, lead: int = 0, realisation: int = 0) -> np.ndarray:
        """The injection of block ``b`` of ``realisation`` [V], shape (lead + periods * period, 2): ``lead``
        samples of the periodic signal before the first whole period (a warm-up), then ``periods``
        (default: the design's)."""
        periods = self.periods if periods is None else periods
        one = self.signals[realisation] * self.signs[b]
        k = (np.arange(lead + periods * self.period) - lead) % self.period
        return one[k]

    def run_signal(self, r: int, lead: int = 0) -> np.ndarray:
        """The injection of run ``r``: block ``r % 2`` of realisation ``r // 2``."""
        return self.block(r % 2, lead=lead, realisation=r // 2)

    def record(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t, d)`` of every run in turn: (runs * periods * period,) [s] and (..., 2) [V]."""
        d = np.vstack([self.run_signal(r) for r in range(self.runs)])
        return np.arange(len(d)) / self.fs, d

    def table(self) -> dict:
        """The ``[multisine]`` table of the dataset this design is logged into."""
        return {"period_samples": int(self.period), "periods": int(self.periods), "blocks": self.n_blocks,
                "runs": int(self.runs), "realisations": self.realisations,
                "lines": [int(k) for k in self.lines], "signs": self.signs.tolist(), "grid": self.grid,
                "rms_v": float(self.rms_v), "band_hz": [float(f) for f in self.band_hz], "seed": int(self.seed),
                "tension_n": float(self.tension_n), "tension_band": float(self.tension_band),
                "predicted_tension_n": [float(t) for t in self.predicted_tension_range],
                "resonance_hz": float(self.resonance_hz), "gain_scale": [float(g) for g in self.gain_scale]}

    def summary(self) -> str:
        lo, hi = self.predicted_tension_range
        return (f"multisine: {len(self.lines)} {self.grid} lines per input, {self.band_hz[0]:.3g}-{self.band_hz[1]:.3g} Hz "
                f"(resolution {self.fs / self.period:.4g} Hz), period {self.period} samples, {self.runs} runs of "
                f"{self.periods} period(s) alternating 2 Hadamard blocks = {self.duration_s:.4g} s logged\n"
                f"  RMS {self.rms_v:.4g} V per input, crest factors {self.crest_factors[0]:.3f}, "
                f"{self.crest_factors[1]:.3f}\n"
                f"  tension on the model: [{lo:.4f}, {hi:.4f}] N around {self.tension_n:g} N "
                f"(band +-{100 * self.tension_band:g} %: [{self.tension_n * (1 - self.tension_band):.4f}, "
                f"{self.tension_n * (1 + self.tension_band):.4f}] N); model resonance {self.resonance_hz:.2f} Hz")


def _lines(grid: str, k_lo: int, k_hi: int, rng: np.random.Generator,
           per_decade: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    ks = np.arange(k_lo, k_hi + 1)
    if grid == "log":  # odd lines nearest to a logarithmic grid, each once
        n = max(2, int(round(per_decade * math.log10(max(k_hi, k_lo + 1) / max(k_lo, 1)))) + 1)
        target = np.geomspace(max(k_lo, 1), k_hi, n)
        odd = np.unique(np.clip(2 * np.floor(target / 2) + 1, k_lo if k_lo % 2 else k_lo + 1,
                                k_hi if k_hi % 2 else k_hi - 1).astype(int))
        return odd, np.setdiff1d(ks, odd)
    if grid == "all":
        return ks, np.array([], dtype=int)
    odd = ks[ks % 2 == 1]
    if grid == "odd":
        return odd, np.array([], dtype=int)
    keep = np.ones(len(odd), bool)
    for g in range(0, len(odd) - 2, 3):
        keep[g + rng.integers(3)] = False
    return odd[keep], odd[~keep]


def _crest(x: np.ndarray) -> float:
    return float(np.max(np.abs(x)) / np.sqrt(np.mean(x ** 2)))


def _minimise_crest(lines: np.ndarray, period: int, rng: np.random.Generator, iterations: int,
                    amp: np.ndarray, n: int) -> np.ndarray:
    """``n`` spectra of amplitudes ``amp`` (nl,) at ``lines`` with random phases improved by iterative
    clipping, shape (n, nl)."""
    X = np.zeros((n, period // 2 + 1), complex)
    X[:, lines] = amp * np.exp(2j * np.pi * rng.random((n, len(lines))))
    best = X[:, lines].copy()
    best_cf = np.full(n, np.inf)
    for _ in range(iterations + 1):
        x = np.fft.irfft(X, period, axis=1)
        peak = np.max(np.abs(x), axis=1)
        cf = peak / np.sqrt(np.mean(x ** 2, axis=1))
        better = cf < best_cf
        best[better], best_cf[better] = X[better][:, lines], cf[better]
        x = np.clip(x, -0.9 * peak[:, None], 0.9 * peak[:, None])
        X[:, lines] = amp * np.exp(1j * np.angle(np.fft.rfft(x, axis=1)[:, lines]))
    return best


def _tension(X: np.ndarray, Hl: np.ndarray, lines: np.ndarray, period: int) -> np.ndarray:
    """Predicted tension of both blocks, shape (M, 2, period), for input spectra X (M, nl, 2)."""
    Tb = np.zeros((X.shape[0], 2, period // 2 + 1), complex)
    for b in range(2):
        Tb[:, b, lines] = np.sum(Hl * X * HADAMARD[b], axis=2)
    return np.fft.irfft(Tb, period, axis=2)


def _minimise_tension_peak(X: np.ndarray, Hl: np.ndarray, lines: np.ndarray, period: int,
                           iterations: int) -> np.ndarray:
    """Phases of d1, d2 (amplitudes kept) of each realisation (X: (M, nl, 2)) that lower the peak of
    the predicted tension of both blocks: clip both blocks' tension, and read the two inputs' parts
    back as the half sum and difference."""
    amp = np.abs(X)
    best = X.copy()
    best_peak = np.full(X.shape[0], np.inf)
    for _ in range(iterations + 1):
        ts = _tension(X, Hl, lines, period)
        peak = np.max(np.abs(ts), axis=(1, 2))
        better = peak < best_peak
        best[better], best_peak[better] = X[better], peak[better]
        c = np.fft.rfft(np.clip(ts, -0.9 * peak[:, None, None], 0.9 * peak[:, None, None]), axis=2)[:, :, lines]
        parts = np.stack([(c[:, 0] + c[:, 1]) / 2, (c[:, 0] - c[:, 1]) / 2], axis=2)  # H_i D_i
        X = amp * np.exp(1j * np.angle(parts / Hl))
    return best


def closed_loop_tension_response(plant_model, design, op, freqs_hz: np.ndarray,
                                 gain_scale: Sequence[float] = (0.5, 0.5)) -> np.ndarray:
    """``d -> T`` (the true tension) of the closed loop on the model, shape (nf, 2) [N/V], the loops at
    their steady-phase gains times ``gain_scale``.

    ``u = d - K y`` with ``K = De diag(g_v C_vel, g_s g_t C_ten)`` on the measured outputs y = G u, so
    ``u = (I + K G)^-1 d`` and ``T = G_true,T u``, with ``G_true`` the model without the effects that sit
    in the measurement path only (`MEASUREMENT_EFFECTS`: a sensor lag or delay filters the T the
    controller sees, not the tension that may slacken).
    """
    from tapeid.control import discretize  # on first use: identify never needs tapeid.control (~35 ms to import)
    w = 2 * np.pi * np.asarray(freqs_hz, float)
    G = plant_model.response(freqs_hz, op, sampled=True)              # (nf, 2, 2)
    disc = discretize(design)
    s = design.schedule
    cv = disc.velocity.frequency_response(w) * s.velocity_steady_gain * gain_scale[0]
    ct = disc.tension.frequency_response(w) * s.tension_steady_gain * gain_scale[1] * design.tension_sensor_gain
    nominal = TransportModel()
    p = nominal.parameter_vector(PlantParameters())
    J1, J2 = (float(nominal.reel_inertia(r, p)) for r in (op.r1, op.r2))
    a = op.r2 * J1 / (op.r1 * J2)
    De = np.array([[a, -a], [1.0, 1.0]])
    K = De[None] * np.stack([cv, ct], axis=1)[:, None, :]              # De @ diag(cv, ct)
    Si = np.linalg.inv(np.eye(2)[None] + K @ G)
    true_effects = tuple(e for e in plant_model.effects if e not in measurement_effects())
    if true_effects != tuple(plant_model.effects):
        values = {k: v for k, v in plant_model.values.items() if k.split(".")[0] in true_effects}
        G_true = replace(plant_model, effects=true_effects, values=values).response(freqs_hz, op, sampled=True)
    else:
        G_true = G
    return (G_true @ Si)[:, 1, :]


def design_multisine(plant_model, design, op, *, period: int = 1024, periods: int = 2, runs: int = 10,
                     band_hz: tuple[float, float] | None = None, grid: str = "random-odd",
                     tension_band: float = 0.2, margin: float = 0.85, rms_v: float | None = None,
                     gain_scale: Sequence[float] = (0.5, 0.5), seed: int = 0,
                     iterations: int = 100, shape: str = "tension", lines_per_decade: float = 10.0,
                     band_measure: str = "peak", n_lines: int | None = None) -> MultisineDesign:
    """Design the two-input multisine (see the module docstring).

    Parameters
    ----------
    plant_model : tapeid.model.PlantModel
        The model (or a fit) the amplitude is chosen on; its ``hold`` should be the sample period.
    design : ControllerDesign
        The loops closed during the experiment (sample rate, compensators, decoupling).
    op : OperatingPoint
        Radii, speed and tension of the experiment.
    period : int
        Samples per period (frequency resolution ``fs / period``).
    periods : int
        Periods per run.
    runs : int
        Runs (restarts at the operating point), even: run r plays Hadamard block ``r % 2`` of
        realisation ``r // 2`` (its own random phases; the scatter over realisations gives the
        noise plus the stochastic distortion, the scatter between periods the noise alone).
    band_hz : (float, float), optional
        Band excited; default from the model's tension resonance.
    grid : {"random-odd", "odd", "all", "log"}
    n_lines : int, optional
        Excite this many lines of the grid, spread evenly over it (default: all of the band).
    tension_band : float
        Allowed relative tension variation (0.2: the paper's 20 %).
    margin : float
        The peak predicted tension deviation is ``margin * tension_band * T0`` (``band_measure="peak"``).
    band_measure : {"peak", "std"}
        The band bounds the peak deviation (default: the tension stays inside it) or its standard
        deviation (as the lab's noise injection reads the paper's 20 %; peaks go beyond the band).
    rms_v : float, optional
        RMS per input [V] instead of the model's choice (refused when the model predicts slack).
    gain_scale : (float, float)
        The loop-gain factors during the experiment (Appendix B: 0.5, 0.5).
    shape : {"tension", "flat"}
        Line amplitudes: ``1/|d_i -> T|`` on the model (the tension spectrum flat, so the band's
        power goes where the tension allows it; at most `AMPLITUDE_RANGE` between lines), or equal.
    """
    fs = float(design.sample_rate_hz)
    if isinstance(period, bool) or not isinstance(period, (int, np.integer)) or not 16 <= period <= 1 << 20:
        raise ParameterError(f"period = {period!r} samples; expected an integer in [16, {1 << 20}]")
    if isinstance(periods, bool) or not isinstance(periods, (int, np.integer)) or not 1 <= periods <= 10000:
        raise ParameterError(f"periods = {periods!r}; expected an integer in [1, 10000] per run")
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or not 2 <= runs <= 10000:
        raise ParameterError(f"runs = {runs!r}; expected an integer in [2, 10000] (two Hadamard blocks)")
    if runs % 2:
        raise ParameterError(f"runs = {runs}; expected an even number (each realisation is a run of each of the "
                             f"two Hadamard blocks)")
    if periods < 2:
        raise ParameterError(f"periods = {periods}: a run of 1 period leaves no scatter between periods for the "
                             f"noise estimate; expected at least 2 periods per run")
    if len(gain_scale) != 2 or not all(isinstance(g, (int, float)) and not isinstance(g, bool) and math.isfinite(g)
                                       and 0 < g <= 100 for g in gain_scale):
        raise ParameterError(f"gain_scale = {tuple(gain_scale)!r}; expected two loop-gain factors in (0, 100]")
    if band_measure not in BAND_MEASURES:
        raise ParameterError(f"band_measure = {band_measure!r}; expected one of {', '.join(BAND_MEASURES)}")
    if shape not in SHAPES:
        raise ParameterError(f"shape = {shape!r}; expected one of {', '.join(SHAPES)}")
    if grid not in GRIDS:
        raise ParameterError(f"grid = {grid!r}; expected one of {', '.join(GRIDS)}")
    if not (isinstance(tension_band, (int, float)) and 0 < tension_band < 1):
        raise ParameterError(f"tension_band = {tension_band!r}; expected a fraction in (0, 1) (0.2: +-20 %)")
    if not (isinstance(margin, (int, float)) and 0 < margin <= 1):
        raise ParameterError(f"margin = {margin!r}; expected a fraction in (0, 1]")
    period, periods = int(period), int(periods)
    df, nyq = fs / period, fs / 2
    # the model's resonance: peak of |d -> T| on a fine grid
    fgrid = np.linspace(df, 0.8 * nyq, 800)
    H = closed_loop_tension_response(plant_model, design, op, fgrid, gain_scale)
    f_res = float(fgrid[np.argmax(np.abs(H[:, 1]))])
    if band_hz is None:
        band_hz = (max(2 * df, f_res / 20), min(4 * f_res, 0.8 * nyq))
    lo, hi = (float(b) for b in band_hz)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ParameterError(f"band = {band_hz!r} Hz; expected two increasing finite frequencies")
    if hi >= nyq:
        raise ParameterError(f"band upper edge {hi:g} Hz is at or above Nyquist ({nyq:g} Hz at {fs:g} Hz); "
                             f"expected a band below {nyq:g} Hz")
    if lo < df:
        raise ParameterError(f"band lower edge {lo:g} Hz is below the frequency resolution {df:.4g} Hz "
                             f"({fs:g} Hz / {period} samples); raise it or lengthen the period")
    k_lo, k_hi = int(math.ceil(lo / df - 1e-9)), int(math.floor(hi / df + 1e-9))
    rng = np.random.default_rng(seed)
    lines, _ = _lines(grid, k_lo, k_hi, rng, lines_per_decade)
    if len(lines) < 1:
        raise ParameterError(f"band {lo:g}-{hi:g} Hz holds no {grid} line at {df:.4g} Hz resolution; widen it")
    if n_lines is not None:
        if isinstance(n_lines, bool) or not isinstance(n_lines, (int, np.integer)) or n_lines < 1:
            raise ParameterError(f"lines = {n_lines!r}; expected a positive number of lines")
        if n_lines > period // 2 - 1:
            raise ParameterError(f"{n_lines} lines do not fit in a period of {period} samples (at most "
                                 f"{period // 2 - 1} lines below Nyquist)")
        if n_lines > len(lines):
            raise ParameterError(f"{n_lines} lines asked for, but the band {lo:g}-{hi:g} Hz holds {len(lines)} "
                                 f"{grid} lines at {df:.4g} Hz resolution; widen the band, lengthen the period "
                                 f"or take another grid")
        lines = lines[np.unique(np.round(np.linspace(0, len(lines) - 1, n_lines)).astype(int))]
    Hl = closed_loop_tension_response(plant_model, design, op, lines * df, gain_scale)
    if shape == "tension":  # amplitude 1/|d_i -> T|: the predicted tension spectrum flat over the band
        amp = 1.0 / np.maximum(np.abs(Hl), 1e-12)
        amp = np.minimum(amp, AMPLITUDE_RANGE * amp.min(axis=0))
    else:
        amp = np.ones((len(lines), 2))
    n_real = runs // 2  # one set of random phases per pair of runs (a realisation)
    X = np.stack([_minimise_crest(lines, period, rng, iterations, amp[:, i], n_real) for i in range(2)], axis=2)
    X = _minimise_tension_peak(X, Hl, lines, period, iterations)
    full = np.zeros((n_real, period // 2 + 1, 2), complex)
    full[:, lines] = X
    units = np.fft.irfft(full, period, axis=1)                  # (M, period, 2)
    unit_rms = np.sqrt(np.mean(units ** 2, axis=1))[:, None]     # the same for every realisation (Parseval)
    units, X = units / unit_rms, X / unit_rms
    ts = _tension(X, Hl, lines, period)
    peak = float(np.max(np.abs(ts)))
    std = float(np.sqrt(np.mean(ts ** 2)))
    T0 = float(op.tension)
    if rms_v is None:
        rms = margin * tension_band * T0 / peak if band_measure == "peak" else tension_band * T0 / std
        if rms * peak >= T0:
            raise ParameterError(f"a tension std of {100 * tension_band:g} % needs {rms:.4g} V RMS, and the model "
                                 f"predicts the tension falls to {T0 - rms * peak:.4f} N there: the tape slackens; "
                                 f"lower --tension-band")
    else:
        if isinstance(rms_v, bool) or not isinstance(rms_v, (int, float)) or not math.isfinite(rms_v) or rms_v <= 0:
            raise ParameterError(f"amplitude = {rms_v!r} V RMS; expected a positive number")
        rms = float(rms_v)
        if rms * peak >= T0:
            raise ParameterError(f"amplitude {rms:g} V RMS: the model predicts the tension falls to "
                                 f"{T0 - rms * peak:.4f} N, the tape slackens (0 N); at most "
                                 f"{T0 / peak:.4g} V RMS, {tension_band * T0 / peak:.4g} V RMS for the "
                                 f"+-{100 * tension_band:g} % band")
    signals = units * rms
    return MultisineDesign(fs, period, periods, lines, X * rms, signals, HADAMARD, rms,
                           (max(_crest(x[:, 0]) for x in signals), max(_crest(x[:, 1]) for x in signals)),
                           (lo, hi), T0, float(tension_band),
                           (T0 - rms * peak, T0 + rms * peak), f_res, grid, int(seed), int(runs),
                           (float(gain_scale[0]), float(gain_scale[1])))


def load_excitation(folder) -> MultisineDesign:
    """Read the excitation ``tapeid excite`` wrote into ``folder`` (``excitation.csv`` and the
    ``[multisine]`` table of its ``dataset.toml`` stub). Raises `DatasetError` naming the file."""
    folder = Path(folder)
    stub, csv = folder / "dataset.toml", folder / "excitation.csv"
    doc, data = read_excite_folder(folder, "excitation.csv", ("t", "d1", "d2"), "tapeid excite", DatasetError)
    tab = doc.get("multisine")
    keys = ("period_samples", "periods", "runs", "lines", "signs", "grid", "rms_v", "band_hz", "seed", "tension_n",
            "tension_band", "predicted_tension_n", "resonance_hz")
    if not isinstance(tab, dict) or any(k not in tab for k in keys):
        raise DatasetError(f"{stub}: no complete [multisine] table (expected {', '.join(keys)})")
    period, periods = int(tab["period_samples"]), int(tab["periods"])
    fs = float(doc.get("sample_rate_hz", 0.0))
    signs = np.asarray(tab["signs"], float)
    runs = int(tab["runs"])
    n_run = periods * period
    if data.shape != (runs * n_run, 3):
        raise DatasetError(f"{csv}: {data.shape[0]} rows of {data.shape[1]} columns; expected {runs * n_run} rows "
                           f"({runs} runs x {periods} periods x {period} samples) of t,d1,d2")
    signals = np.stack([data[2 * m * n_run:2 * m * n_run + period, 1:] / signs[0] for m in range(runs // 2)])
    lines = np.asarray(tab["lines"], int)
    ms = MultisineDesign(fs, period, periods, lines, np.fft.rfft(signals, axis=1)[:, lines], signals, signs,
                         float(tab["rms_v"]), (max(_crest(x[:, 0]) for x in signals), max(_crest(x[:, 1]) for x in signals)),
                         tuple(float(f) for f in tab["band_hz"]), float(tab["tension_n"]),
                         float(tab["tension_band"]), tuple(float(t) for t in tab["predicted_tension_n"]),
                         float(tab["resonance_hz"]), str(tab["grid"]), int(tab["seed"]), runs,
                         tuple(float(g) for g in tab.get("gain_scale", (0.5, 0.5))))
    _, expect = ms.record()
    if not np.allclose(expect, data[:, 1:], rtol=0, atol=1e-9 + 1e-6 * float(np.max(np.abs(signals)))):
        raise DatasetError(f"{csv}: d1, d2 are not the periodic Hadamard blocks of [multisine] in {stub}")
    return ms
