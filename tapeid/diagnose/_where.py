"""Where the nominal model misses: frequency bands per channel, tension lines, steady inputs, time windows.

* Per channel (u1->V, u2->V, u1->T, u2->T) and DFT line: the residual G_data - G_model against
  its variance from the FRF covariance; |r|^2/var is exponential(1) for a right model, so lines
  above `LINE_THRESHOLD` (p = 1e-4) are off. Runs of such lines (gaps of up to `MERGE` lines
  bridged, at least `MIN_LINES` long) form a band, reported in magnitude [dB] and phase [deg] (the
  largest gap in the band, phase unwrapped along it) when that exceeds 3 of its own standard errors
  and `MIN_DB` / `MIN_DEG`. Up to 100 Hz. A channel is searched only when the residual tests
  (`tapeid.diagnose._residual`: the replayed residual against the injected signal) say the model
  misses it.
  A direct estimate (no injection logged) is biased under feedback by up to the closed-loop bias
  bound sqrt((1 - coherence)/coherence) of its output, relative (`tapeid.ident.DirectBound`, here
  per line): a line is off only when its miss exceeds that bound by `LINE_THRESHOLD` of its noise
  (|G_data - G_model| - b |G_model| against the variance), since a miss within the bound is not
  evidence of a missing effect; the bands the noise alone would have flagged are returned as
  notes (`bias_notes`: run with d logged to resolve them).
* Tension lines once per revolution of a reel (frequency V/(2 pi r) of the runs): combined power
  against the noise floor (chi-square with 2*LINE_BINS*runs dof, p < 1e-6): quantity ``ripple``.
* Steady inputs against the model's trim: quantity ``offset`` on the ``steady-input`` channel.
* Start-up and steady runs: the measured inputs replayed through the model in 0.1 s segments,
  each from the measured state; the windows where the tension error's 50 ms moving RMS exceeds
  3 times the sensor noise (from first differences) and 5 % of the mean tension.
"""

from __future__ import annotations

__all__ = ["Gap", "where"]

import math
from dataclasses import dataclass

import numpy as np
from scipy import special  # chi-square tails (scipy.stats costs half a second to import)

from tapeid.diagnose._compare import ModelSpec, response, start_state, steady_block, steady_prediction
from tapeid.diagnose._evidence import LINE_BINS, Evidence
from tapeid.diagnose._residual import ResidualTests
from tapeid.errors import ParameterError, SolverError
from tapeid.units import wrap_phase

LINE_THRESHOLD = -math.log(1e-4)
MERGE = 2
MIN_LINES = 5
WHERE_BAND = (1.0, 100.0)
#: Gaps smaller than these are of no engineering consequence and are not reported.
MIN_DB = 1.5
MIN_DEG = 10.0
TIME_WINDOW_S = 0.05
#: Length of each replayed segment [s].
SEGMENT_S = 0.1


@dataclass(frozen=True)
class Gap:
    """One place the model misses (a ``where`` entry of the report)."""

    channel: str
    band_hz: tuple[float, float]
    quantity: str
    size: float
    unit: str
    window_s: tuple[float, float] | None = None
    run: str | None = None
    #: what the gap's shape and channels suggest (`tapeid.diagnose._verdict.hint`)
    hint: str | None = None
    #: the model the gap is measured from: ``nominal`` or ``final`` (the remaining gap)
    model: str | None = None

    def to_json(self) -> dict:
        out = {"channel": self.channel, "band_hz": [float(self.band_hz[0]), float(self.band_hz[1])],
               "quantity": self.quantity, "size": float(self.size), "unit": self.unit}
        if self.quantity == "phase" and self.unit == "deg":
            # the one phase convention of every output: wrapped to (-180, 180] deg, the phase
            # accumulated over the band kept beside it (the report's summary reads both)
            out["size"] = wrap_phase(float(self.size))
            if out["size"] != float(self.size):
                out["size_unwrapped"] = float(self.size)
        if self.window_s is not None:
            out["window_s"] = [float(self.window_s[0]), float(self.window_s[1])]
        if self.run is not None:
            out["run"] = self.run
        if self.hint is not None:
            out["hint"] = self.hint
        if self.model is not None:
            out["model"] = self.model
        return out


def _bands(flag: np.ndarray) -> list[tuple[int, int]]:
    idx = np.flatnonzero(flag)
    if not len(idx):
        return []
    out, start, prev = [], idx[0], idx[0]
    for i in idx[1:]:
        if i - prev > MERGE + 1:
            out.append((start, prev))
            start = i
        prev = i
    out.append((start, prev))
    return [(a, b) for a, b in out if b - a + 1 >= MIN_LINES]


def frequency_gaps(spec: ModelSpec, ev: Evidence, tests: ResidualTests | None = None,
                   band: tuple[float, float] = WHERE_BAND) -> list[Gap]:
    """Bands per channel where the response departs from ``spec`` beyond its uncertainty.

    With ``tests`` (the residual tests of ``spec``), a channel whose residual is independent of
    its injection at the tests' level is not flagged: the FRF lines alone are many, and a few
    outliers of a right model on noisy data must not make a gap.
    """
    return _frequency_search(spec, ev, tests, band)[0]


def bias_notes(spec: ModelSpec, ev: Evidence, tests: ResidualTests | None = None,
               band: tuple[float, float] = WHERE_BAND) -> list[str]:
    """The bands where ``spec`` misses a direct estimate by more than its noise but within the
    estimator's closed-loop bias bound (module doc), in words; empty for an instrumented estimate."""
    return _frequency_search(spec, ev, tests, band)[1]


def _bias_bound(frf) -> np.ndarray | None:
    """Per line and output the relative closed-loop bias bound of a direct estimate (the rule of
    `tapeid.ident.DirectBound`, line by line), None for an estimate that is not biased so."""
    if frf.estimator != "direct":
        return None
    coh = np.clip(np.asarray(frf.coherence, float), 1e-6, 1.0)
    return np.sqrt((1.0 - coh) / coh)


def _band_gaps(channel: str, f, d, m, var, a: int, b: int) -> list[Gap]:
    """The magnitude and phase gaps of lines ``a..b`` of one channel (data ``d``, model ``m``)."""
    sl = slice(a, b + 1)
    ratio = d[sl] / m[sl]
    rel_se = np.sqrt(var[sl]) / np.abs(m[sl])
    mag = 20 * np.log10(np.abs(ratio))
    ph = np.degrees(np.unwrap(np.angle(ratio)))
    ph -= 360.0 * np.round(np.median(ph) / 360.0)
    band = (float(f[a]), float(f[b]))
    jm, jp = int(np.argmax(np.abs(mag))), int(np.argmax(np.abs(ph)))
    out = []
    if abs(mag[jm]) > max(3 * 8.686 * rel_se[jm], MIN_DB):
        out.append(Gap(channel, band, "magnitude", float(mag[jm]), "dB"))
    if abs(ph[jp]) > max(3 * np.degrees(rel_se[jp]), MIN_DEG):
        out.append(Gap(channel, band, "phase", float(ph[jp]), "deg"))
    return out


def _frequency_search(spec: ModelSpec, ev: Evidence, tests: ResidualTests | None,
                      band: tuple[float, float]) -> tuple[list[Gap], list[str]]:
    if ev.frf is None:
        return [], []
    frf = ev.frf
    keep = (frf.freqs_hz >= band[0]) & (frf.freqs_hz <= band[1])
    f = frf.freqs_hz[keep]
    Gd = frf.response[keep]
    Gm = response(spec, ev.operating_point, f, 1.0 / ev.fs)
    bound = _bias_bound(frf)
    gaps, notes = [], []
    for i, u in enumerate(frf.inputs):
        for o, y in enumerate(frf.outputs):
            test = tests.channel(f"{u}->{y}") if tests is not None else None
            if test is not None and not test.flagged:
                continue
            var = np.real(frf.covariance[keep][:, i * frf.n_outputs + o, i * frf.n_outputs + o])
            d, m = Gd[:, o, i], Gm[:, o, i]
            miss = np.abs(d - m)
            off = miss**2 / np.maximum(var, 1e-300) > LINE_THRESHOLD
            if bound is not None:
                # the miss the closed-loop bias can make is no evidence: only what exceeds it counts
                bb = bound[keep][:, o]
                beyond = np.maximum(miss - bb * np.abs(m), 0.0) ** 2 / np.maximum(var, 1e-300) > LINE_THRESHOLD
                kept = _bands(beyond)
                for a, z in _bands(off):
                    if any(a <= z2 and a2 <= z for a2, z2 in kept) or not _band_gaps("", f, d, m, var, a, z):
                        continue
                    rel = float(np.max(miss[a:z + 1] / np.abs(m[a:z + 1])))
                    lone = int(np.count_nonzero(beyond[a:z + 1]))
                    notes.append(f"{u}->{y} {f[a]:.3g}-{f[z]:.3g} Hz: the model misses the direct estimate by up to "
                                 f"{100 * rel:.0f} %, within the direct estimator's closed-loop bias bound of up to "
                                 f"{100 * float(np.max(bb[a:z + 1])):.0f} % (and its noise)"
                                 + (f" but for {lone} isolated line(s), fewer than the {MIN_LINES} of a band"
                                    if lone else "")
                                 + ": not evidence of a missing effect; run with d logged to resolve it")
                off = beyond
            for a, b in _bands(off):
                gaps += _band_gaps(f"{u}->{y}", f, d, m, var, a, b)
    return gaps, notes


def line_gaps(ev: Evidence, p_value: float = 1e-6, once: bool = True) -> list[Gap]:
    """Tension lines once (``once``) and twice per revolution of each reel stronger than the noise floor."""
    gaps = []
    for order, found in ((1, ev.lines if once else ()), (2, ev.twice_lines)):
        for reel in (1, 2):
            lines = [ln for ln in found if ln.reel == reel]
            if not lines:
                continue
            chi2 = sum(2.0 * ln.power / ln.floor for ln in lines)
            if special.chdtrc(2 * LINE_BINS * len(lines), chi2) < p_value:
                fr = [ln.freq_hz for ln in lines]
                gaps.append(Gap("T", (float(min(fr)), float(max(fr))),
                                f"ripple (reel {reel} {'once' if order == 1 else 'twice'} per revolution)",
                                float(np.mean([ln.amplitude for ln in lines])), "N"))
    return gaps


def steady_gaps(spec: ModelSpec, ev: Evidence, threshold: float = 4.0) -> list[Gap]:
    """Steady inputs off the model's trim by more than ``threshold`` standard errors."""
    if not ev.steady_inputs:
        return []
    _, _, z = steady_block(spec, ev)
    gaps = []
    for item, zi in zip(ev.steady_inputs, z):
        if np.max(np.abs(zi)) > threshold:
            u0 = steady_prediction(spec, item.operating_point)
            off = np.asarray(item.u_mean) - u0
            j = int(np.argmax(np.abs(zi)))
            gaps.append(Gap(f"steady-input u{j + 1}", (0.0, 0.0), "offset", float(off[j]), "V", run=item.label))
    return gaps


def time_gaps(spec: ModelSpec, dataset, fs: float) -> list[Gap]:
    """Windows of start-up/steady runs where the replayed model's tension leaves the data.

    The measured inputs are replayed in segments of `SEGMENT_S`, each started from the measured
    state (radii, reel speeds, the stretch of the measured tension: `start_state`), so that a local
    model error is not confused with the drift an open-loop replay of a closed-loop record accumulates.
    """
    runs = [r for r in dataset.runs if r.kind in ("startup", "steady")]
    if not runs:
        return []
    model, sim, vals, p = spec.replayer(fs)
    gaps = []
    seg = max(int(round(SEGMENT_S * fs)), 5)
    width = max(int(round(TIME_WINDOW_S * fs)), 3)
    kernel = np.ones(width) / width
    eps = spec.plant.thickness
    for run in runs:
        T = np.asarray(run.signals["T"])
        n = (run.n_samples // seg) * seg
        if n < seg:
            continue
        r1, r2 = run.radii(eps)
        starts = range(0, n, seg)
        try:
            x0s = np.array([start_state(
                model, spec.plant, float(np.clip(r1[k], spec.plant.r_inner, spec.plant.r_outer)),
                float(np.clip(r2[k], spec.plant.r_inner, spec.plant.r_outer)), run.signals["omega1"][k],
                run.signals["omega2"][k], max(float(T[k]), 0.0), vals, p) for k in starts])
            us = np.stack([run.u[k:k + seg] for k in starts])
            y = np.concatenate([r.y[:, 1] for r in sim.simulate_runs(x0s, us, p)])
        except (SolverError, ParameterError):
            continue
        err = y - T[:n]
        noise = float(np.std(np.diff(T)) / math.sqrt(2))
        rms = np.sqrt(np.convolve(err**2, kernel, mode="same"))
        level = max(3 * noise, 0.05 * max(float(np.mean(np.abs(T))), 1e-6))
        bad = rms > level
        for a, b in _bands(bad):
            gaps.append(Gap("time", (0.0, fs / 2), "tension", float(np.max(np.abs(err[a:b + 1]))), "N",
                            window_s=(float(run.t[a]), float(run.t[b])), run=run.file.name))
    return gaps


def where(spec: ModelSpec, ev: Evidence, dataset, tests: ResidualTests | None = None,
          band: tuple[float, float] = WHERE_BAND) -> list[Gap]:
    """Every gap of ``spec`` (normally M0) with the data; ``tests``: its residual tests (`frequency_gaps`)."""
    return (frequency_gaps(spec, ev, tests, band) + line_gaps(ev) + steady_gaps(spec, ev)
            + time_gaps(spec, dataset, ev.fs))
