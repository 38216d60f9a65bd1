"""Can the data support a conclusion, and which effects can they test?

Which runs are used is the dataset's assessment's (`tapeid.ident.assess_dataset`, the same for
every command): a run too short, saturated, slack or unexcited is excluded there, with a note
(`DataAdequacy.warnings`), and the rest is diagnosed. What is left here is whether the used runs
can support a conclusion (`DataAdequacy.problems`: a response with no coherence, no testable
effect). Each library effect needs particular evidence:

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

from tapeid.diagnose._evidence import BAND_HZ, FLOOR_BINS, MIN_SPEED, Evidence
from tapeid.ident import DataAssessment
from tapeid.model import EFFECTS, FREQUENCY_RESPONSE, LINES, STEADY_INPUTS, effects_seen_by

MIN_REVOLUTIONS = 4 * FLOOR_BINS

#: Median multiple coherence of T (in the fitted band) below which the diagnosis warns that the
#: tension is noisy. It is a warning, not a refusal: the assessment decides which runs are excited (by
#: their injected d), and the response's covariance already widens every test on noisy data, so a
#: noisy dataset that `identify` fits is diagnosed too (one analysis for every command).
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


def assess_data(dataset, ev: Evidence, assessment: DataAssessment | None = None) -> DataAdequacy:
    """Problems, testable and untestable effects of ``dataset`` (the assessment's used runs) given
    its evidence ``ev``; the assessment's notes (the runs excluded and why) lead the warnings."""
    problems: list[str] = []
    warnings = list(assessment.notes if assessment is not None else ()) + list(ev.warnings)
    testable: dict[str, str] = {}
    untestable: dict[str, str] = {}
    noise = dataset.runs_of_kind("noise_injection")
    if ev.frf_band is not None:
        coh = float(np.median(ev.frf_band.coherence[:, 1]))
        if coh < MIN_COHERENCE:
            warnings.append(f"noisy tension: the median coherence of T with the inputs is {coh:.2f} in "
                            f"{BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz (below {MIN_COHERENCE}); the response's bounds are wide")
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
                        ev.frf is None and bool(noise))
