"""Is the data's gap explained? The final model against the data's own uncertainty, and what a
remaining gap's shape suggests.

``explained`` (diagnosis.md) is true when the final model (nominal plus the chain) agrees with the
data within their own uncertainty:

* every block of evidence (`tapeid.diagnose.assess`: u->T and u->V response, tension lines,
  steady inputs) has chi2/dof within its acceptance level `block_limit`: the fitting engine's
  adequacy gate (``tapeid.ident._selection``: `COVARIANCE_FACTOR` (1 + `ADEQUACY_SIGMAS` sqrt(2/dof)))
  and, for the blocks of few degrees of freedom (the steady inputs), the chi-square quantile at
  `BLOCK_P`;
* the independence tests of the final model (each channel's residual against its injection) pass
  at `RESIDUAL_P` (`RESIDUAL_P_V` on V; stricter than the tests' own 1 %: an independent simulator's radius drift and
  discretisation leave a right model's speed residual weakly correlated with the injection,
  p ~ 1e-3 to 1e-5). The whiteness of the tension residual is reported, not gated on: the
  sensor noise of an independent simulator is not white (p ~ 1e-66 with the right model);
* no band of the measured response up to `TOP_FRACTION` of the Nyquist frequency (beyond the
  2-100 Hz fitting band: a mode at 120 Hz) departs from the final model (`tapeid.diagnose._where.frequency_gaps`,
  on the channels the residual tests flag).

The remaining gap (`remaining_gaps`) is then placed and described (`hint`): on the T channels and
not on V (the tension measurement path: sensor, its mounting, its electronics), on both (the
plant or the drive: a mechanical mode, motors, amplifiers), a peak or a dip (a resonance), a phase
slope with the magnitude unchanged (a delay), a line once or twice per revolution of a reel (the
reel), an offset of the steady inputs (friction, or a level that changes with speed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import special  # chi-square tails (scipy.stats costs half a second to import)

from tapeid.diagnose._compare import Assessment, ModelSpec, response
from tapeid.diagnose._evidence import Evidence
from tapeid.diagnose._residual import ResidualTests
from tapeid.diagnose._where import MIN_DB, Gap, frequency_gaps, line_gaps, steady_gaps
from tapeid.ident import ADEQUACY_SIGMAS, COVARIANCE_FACTOR

#: Chi-square tail probability of a block of few degrees of freedom called a miss.
BLOCK_P = 1e-6
#: Residual test p-value below which the final model is said to miss the data: on the T channels,
#: and (stricter) on the V channels, where a right model on an independent simulator's data at
#: 3 m/s gave p = 2e-6 (the encoder speed's radius drift).
RESIDUAL_P = 1e-6
RESIDUAL_P_V = 1e-12
#: A phase gap is a "slope" (a delay) when a line through the origin fits it to this fraction.
SLOPE_FIT = 0.35
#: The remaining gap is searched up to this fraction of the Nyquist frequency (the response next
#: to Nyquist is as much the sampling's as the plant's).
TOP_FRACTION = 0.8


def top_hz(ev: Evidence) -> float:
    """The top of the band searched for gaps [Hz]."""
    top = float(ev.frf.freqs_hz.max()) if ev.frf is not None else 0.0
    return min(top, TOP_FRACTION * ev.fs / 2)


def block_limit(dof: int) -> float:
    """The acceptance level of chi2/dof for a block of ``dof`` degrees of freedom (module doc)."""
    dof = max(int(dof), 1)
    return COVARIANCE_FACTOR * max(1.0 + ADEQUACY_SIGMAS * math.sqrt(2.0 / dof),
                                   float(special.chdtri(dof, BLOCK_P)) / dof)


@dataclass(frozen=True)
class Verdict:
    """Whether the model explains the data, with the evidence: per block chi2/dof and its level,
    the residual tests that fail, and the reasons in words."""

    explained: bool
    blocks: Mapping[str, tuple[float, float]]  # block -> (chi2/dof, limit)
    failed_tests: tuple[str, ...]
    reasons: tuple[str, ...]

    @property
    def acceptable(self) -> bool:
        """The misfit measure alone is within its level (every block)."""
        return all(r <= lim for r, lim in self.blocks.values())

    def to_json(self) -> dict:
        return {"explained": bool(self.explained),
                "blocks": {b: {"chi2_per_dof": float(r), "limit": float(lim)} for b, (r, lim) in self.blocks.items()},
                "failed_residual_tests": list(self.failed_tests), "reasons": list(self.reasons)}


def judge(a: Assessment, tests: ResidualTests | None, gaps: Sequence[Gap] = ()) -> Verdict:
    """The verdict on a model from its assessment, its residual tests and its remaining frequency gaps."""
    blocks, reasons = {}, []
    for b, c2 in a.chi2.items():
        dof = a.dof[b]
        if dof <= 0:
            continue
        r, lim = c2 / dof, block_limit(dof)
        blocks[b] = (r, lim)
        if r > lim:
            reasons.append(f"{b}: chi2/dof = {r:.3g} above its acceptance level {lim:.3g}")
    failed = []
    if tests is not None:
        for c in tests.channels:
            if c.independence.p_value < (RESIDUAL_P_V if c.channel.endswith("->V") else RESIDUAL_P):
                failed.append(f"{c.channel} independence")
                reasons.append(f"{c.channel}: residual follows the injection (p = {c.independence.p_value:.2g})")
    freq = [g for g in gaps if g.channel in ("u1->V", "u2->V", "u1->T", "u2->T")]
    if freq:
        reasons.append("the response departs from the model in " + ", ".join(
            sorted({f"{g.channel} {g.band_hz[0]:.3g}-{g.band_hz[1]:.3g} Hz" for g in freq})))
    ok = not reasons
    return Verdict(ok, blocks, tuple(failed), tuple(reasons))


def _path(channels: set[str]) -> str:
    t = any(c.endswith("->T") for c in channels)
    v = any(c.endswith("->V") for c in channels)
    if t and not v:
        return "on the T channels only, not on V: the tension measurement path (sensor, its mounting, its electronics)"
    if t and v:
        return "on both V and T: the plant or the drive (a mechanical mode, the motors or their amplifiers)"
    return "on the V channels only, not on T: the speed measurement (encoders) or the speed path"


def _shape(spec: ModelSpec, ev: Evidence, g: Gap) -> str:
    """A peak/dip, a phase slope (a delay) or a level, from the complex ratio data/model in the band."""
    frf = ev.frf
    f = frf.freqs_hz
    sel = (f >= g.band_hz[0]) & (f <= g.band_hz[1])
    if np.count_nonzero(sel) < 3:
        return ""
    u, y = g.channel.split("->")
    i, o = frf.inputs.index(u), frf.outputs.index(y)
    m = response(spec, ev.operating_point, f[sel], 1.0 / ev.fs)[:, o, i]
    ratio = frf.response[sel, o, i] / m
    mag = 20 * np.log10(np.abs(ratio))
    if len(mag) >= 3:  # a peak or dip must hold over neighbouring lines, not one line near a model zero
        mag = np.median(np.stack([mag, np.r_[mag[0], mag[:-1]], np.r_[mag[1:], mag[-1]]]), axis=0)
    ph = np.degrees(np.unwrap(np.angle(ratio)))
    ph -= 360.0 * np.round(np.median(ph) / 360.0)
    fs = f[sel]
    jmax, jmin = int(np.argmax(mag)), int(np.argmin(mag))
    # a peak first: above a resonance the data roll off (a dip) as well, the peak places the mode
    if mag[jmax] >= 2 * MIN_DB:
        return f"a peak near {fs[jmax]:.0f} Hz (+{mag[jmax]:.1f} dB): a resonance the model lacks"
    if mag[jmin] <= -2 * MIN_DB:
        return f"a dip near {fs[jmin]:.0f} Hz ({mag[jmin]:.1f} dB): an anti-resonance or a mode the model lacks"
    slope = float(np.sum(ph * fs) / np.sum(fs * fs))
    fit = ph - slope * fs
    if abs(ph).max() > 10 and np.sqrt(np.mean(fit**2)) < SLOPE_FIT * np.sqrt(np.mean(ph**2)):
        tau = -slope / 360.0
        return (f"a phase slope with the magnitude unchanged: a {'delay' if tau > 0 else 'lead'} of about "
                f"{abs(tau) * 1e3:.2g} ms")
    return f"a {'magnitude' if abs(mag).max() >= MIN_DB else 'phase'} difference across the band"


def hinted(spec: ModelSpec, ev: Evidence, gaps: Sequence[Gap], model: str) -> list[Gap]:
    """``gaps`` with their ``hint`` (path from the channels that miss, shape from the band) and ``model``."""
    freq_channels = {g.channel for g in gaps if "->" in g.channel}
    out = []
    for g in gaps:
        if "->" in g.channel:
            shape = _shape(spec, ev, g)
            hint = (shape + "; " if shape else "") + _path(freq_channels)
        elif g.quantity.startswith("ripple"):
            order = "twice" if "twice" in g.quantity else "once"
            reel = g.quantity.split("reel ")[1].split()[0] if "reel " in g.quantity else "?"
            hint = (f"a line {order} per revolution of reel {reel} (at its rotation frequency, drifting with "
                    "its radius): the reel (an eccentric pack or hub)")
        elif g.quantity == "offset":
            hint = ("an offset of the steady inputs: friction, or a level that changes with speed "
                    "(runs at several speeds tell them apart)")
        elif g.channel == "time":
            hint = "a time-domain gap in this window (a transient the model does not follow)"
        else:
            hint = ""
        out.append(replace(g, hint=hint or None, model=model))
    return out


def remaining_gaps(spec: ModelSpec, ev: Evidence, tests: ResidualTests | None) -> list[Gap]:
    """The gaps of the final model ``spec``: response bands over the whole measured range (on the
    channels its residual tests flag), once- and twice-per-revolution lines it leaves, steady offsets."""
    top = top_hz(ev)
    gaps = frequency_gaps(spec, ev, tests, band=(1.0, top)) if top > 0 else []
    # the once-per-revolution lines a model with an eccentricity predicts are its own; no library
    # effect makes a twice-per-revolution line
    lines = line_gaps(ev, once=bool(ev.lines) and not spec.line_amplitudes)
    return gaps + lines + steady_gaps(spec, ev)


__all__ = ["Verdict"]
