"""Can the data support a conclusion, and which effects can they test?

A dataset too short, unexcited, saturated or slack is reported as such (`DataAdequacy.problems`) and
not diagnosed. Each library effect needs particular evidence:

* the small-signal effects (delays, lags, torque mismatch, sensor gain, air entrainment) need the
  measured frequency response: at least two noise-injection runs with the injected noise logged;
* air entrainment at one speed is a softer spring: it cannot be told from a wrong K (the data
  would need runs at several speeds or tensions); it is reported as K_eff with that caveat;
* Coulomb friction shows in the steady inputs (C/Kt on both); it needs a steady or start-up run
  (noise injection alone is not enough), and at one speed it cannot be told from a wrong viscous
  friction beta;
* reel eccentricity shows as tension lines once per revolution of a reel: it needs runs at speed
  over at least `MIN_REVOLUTIONS` revolutions.
"""

from __future__ import annotations

__all__ = ["DataAdequacy", "assess_data"]

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from tapeid.diagnose._evidence import FLOOR_BINS, MIN_SPEED, Evidence
from tapeid.model import EFFECTS, FREQUENCY_RESPONSE, LINES, STEADY_INPUTS, effects_seen_by

MIN_SAMPLES = 256
MIN_REVOLUTIONS = 4 * FLOOR_BINS
#: Fraction of samples of a run at one extreme value that is called saturation.
SATURATION_FRACTION = 0.01
#: A run is slack when the tension falls below this fraction of the operating tension for more than
#: `SLACK_FRACTION` of its samples.
SLACK_LEVEL = 0.05
SLACK_FRACTION = 0.005
#: Median multiple coherence of T (2-100 Hz) below which the noise runs are called unexcited.
MIN_COHERENCE = 0.3
#: The evidence the diagnosis tests the effects with, in the order it looks: an effect is tested by
#: the first kind that sees one of its parameters (the registry's `EffectParameter.evidence`).
DIAGNOSIS_EVIDENCE = (FREQUENCY_RESPONSE, STEADY_INPUTS, LINES)


def effects_tested_by(evidence: str) -> tuple[str, ...]:
    """The effects the diagnosis tests with ``evidence`` (the first of `DIAGNOSIS_EVIDENCE` that
    sees them), in registry order."""
    earlier = DIAGNOSIS_EVIDENCE[:DIAGNOSIS_EVIDENCE.index(evidence)]
    return tuple(e for e in effects_seen_by(evidence) if not any(EFFECTS[e].seen_by(k) for k in earlier))


def hint_of(effect: str) -> str:
    """The effect's hints (`EffectParameter.hint`) of the parameters the diagnosis tests it by."""
    cls = EFFECTS[effect]
    return "; ".join(q.hint for q in cls.parameters if q.hint and any(q.seen_by(k) for k in DIAGNOSIS_EVIDENCE))


def _with_hint(text: str, effect: str) -> str:
    hint = hint_of(effect)
    return f"{text} ({hint})" if hint else text


#: The registry's response effects at import (`effects_tested_by` reads it when called).
FRF_EFFECTS = effects_tested_by(FREQUENCY_RESPONSE)


@dataclass(frozen=True)
class DataAdequacy:
    """``problems``: why no conclusion can be drawn (empty when the data are adequate);
    ``testable``/``untestable``: effect -> what the data offer / lack; ``warnings``: caveats."""

    problems: tuple[str, ...]
    testable: Mapping[str, str]
    untestable: Mapping[str, str]
    warnings: tuple[str, ...]
    run_problems: bool = False

    @property
    def ok(self) -> bool:
        return not self.problems


def _saturated(x: np.ndarray) -> bool:
    for extreme in (x.max(), x.min()):
        if np.count_nonzero(np.abs(x - extreme) <= 1e-9 * max(abs(extreme), 1.0)) > SATURATION_FRACTION * len(x):
            return np.ptp(x) > 0
    return False


def run_problems(dataset, tension: float) -> list[str]:
    """Per-run problems: too short, unexcited inputs, saturated commands, slack tape."""
    out = []
    for run in dataset.runs:
        name = run.file.name
        if run.n_samples < MIN_SAMPLES:
            out.append(f"{name}: too short ({run.n_samples} samples; at least {MIN_SAMPLES} are needed)")
        u = run.u
        for j in range(2):
            if _saturated(u[:, j]):
                out.append(f"{name}: u{j + 1} is saturated (stuck at its extreme {u[:, j].max():.4g} V "
                           f"or {u[:, j].min():.4g} V for more than {SATURATION_FRACTION:.0%} of the samples)")
        if run.kind == "noise_injection":
            if not run.has_excitation:
                out.append(f"{name}: noise-injection run without the injected noise d1, d2")
            elif np.any(np.ptp(run.d, axis=0) == 0):
                out.append(f"{name}: unexcited (the injected noise d1 or d2 is constant)")
        T = run.signals["T"]
        slack = np.count_nonzero(T < SLACK_LEVEL * tension)
        if slack > SLACK_FRACTION * len(T):
            out.append(f"{name}: the tape is slack (T < {SLACK_LEVEL * tension:.3g} N) in {slack} of "
                       f"{len(T)} samples")
    return out


def assess_data(dataset, ev: Evidence) -> DataAdequacy:
    """Problems, testable and untestable effects of ``dataset`` given its evidence ``ev``."""
    problems = run_problems(dataset, ev.operating_point.tension)
    bad_runs = bool(problems)
    warnings = list(ev.warnings)
    testable: dict[str, str] = {}
    untestable: dict[str, str] = {}
    noise = dataset.runs_of_kind("noise_injection")
    if ev.frf_band is not None:
        coh = float(np.median(ev.frf_band.coherence[:, 1]))
        if coh < MIN_COHERENCE:
            problems.append(f"unexcited: the median coherence of T with the injected noise is {coh:.2f} in "
                            f"2-100 Hz (at least {MIN_COHERENCE} is needed)")
        for e in effects_tested_by(FREQUENCY_RESPONSE):
            testable[e] = _with_hint(f"frequency response from {len(noise)} noise-injection runs", e)
    else:
        why = (f"needs a frequency response from at least 2 noise-injection runs with d1, d2 logged "
               f"(the dataset has {len(noise)})")
        for e in effects_tested_by(FREQUENCY_RESPONSE):
            untestable[e] = why
    moving = [r for r in dataset.runs if r.kind in ("steady", "startup")]
    for e in effects_tested_by(STEADY_INPUTS):
        if moving and ev.steady_inputs:
            testable[e] = _with_hint(f"steady inputs of {len(ev.steady_inputs)} constant-speed record(s)", e)
        else:
            untestable[e] = "needs a steady or start-up run: noise-injection runs at one speed cannot reveal it"
    for e in effects_tested_by(LINES):
        if ev.lines:
            testable[e] = _with_hint(f"once-per-revolution tension lines of {len({ln.run for ln in ev.lines})} "
                                     "run(s) at speed", e)
        else:
            untestable[e] = (f"needs runs at speed (> {MIN_SPEED} m/s) over at least "
                             f"{MIN_REVOLUTIONS} revolutions of a reel")
    if not testable:
        problems.append("no effect of the library can be tested with these runs")
    if len(noise) and ev.frf is None:
        problems.append("the noise-injection runs give no frequency response (see warnings)")
    order = list(EFFECTS)
    testable = {k: testable[k] for k in order if k in testable}
    untestable = {k: untestable[k] for k in order if k in untestable}
    return DataAdequacy(tuple(problems), MappingProxyType(testable), MappingProxyType(untestable), tuple(warnings),
                    bad_runs or ev.frf is None and bool(noise))
