"""Can the data support a conclusion, and which effects can they test?

Which runs are used is the dataset's assessment's (`tapeid.ident.assess_dataset`, the same for
every command): a run too short, saturated, slack or unexcited is excluded there, with a note
(`DataAdequacy.warnings`), and the rest is diagnosed. What is left here is whether the used runs
can support a conclusion (`DataAdequacy.problems`: a response with no coherence, no testable
effect). Each library effect needs particular evidence:

* the small-signal effects (delay, lags, torque mismatch, air entrainment) need the measured
  frequency response: at least two noise-injection runs with the injected noise logged;
* air entrainment at one speed is a softer spring: it cannot be told from a wrong K (the data
  would need runs at several speeds or tensions); it is reported as K_eff with that caveat;
* Coulomb friction shows in the steady inputs (C/Kt on both); it needs a steady or start-up run
  (noise injection alone is not enough), and at one speed it cannot be told from a wrong viscous
  friction beta;
* reel eccentricity shows as tension lines once per revolution of a reel: it needs runs at speed
  over at least `MIN_REVOLUTIONS` revolutions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from tapeid.diagnose._evidence import BAND_HZ, FLOOR_BINS, MIN_SPEED, Evidence
from tapeid.ident import DataAssessment
from tapeid.model import EFFECTS

MIN_REVOLUTIONS = 4 * FLOOR_BINS

#: Median multiple coherence of T (in the fitted band) below which the noise runs are called unexcited.
MIN_COHERENCE = 0.3
FRF_EFFECTS = ("air_entrainment", "transport_delay", "measurement_delay", "sensor_lag", "amplifier_lag",
               "torque_mismatch")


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
            problems.append(f"unexcited: the median coherence of T with the inputs is {coh:.2f} in "
                            f"{BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz (at least {MIN_COHERENCE} is needed)")
        for e in FRF_EFFECTS:
            testable[e] = f"frequency response from {len(noise)} noise-injection runs"
        testable["air_entrainment"] += (" (at one speed a softer spring: air entrainment cannot be told from a "
                                        "wrong K; K_eff is the spring constant the data show)")
    else:
        why = (f"needs a frequency response from at least 2 noise-injection runs with d1, d2 logged "
               f"(the dataset has {len(noise)})")
        for e in FRF_EFFECTS:
            untestable[e] = why
    moving = [r for r in dataset.runs if r.kind in ("steady", "startup")]
    if moving and ev.steady_inputs:
        testable["coulomb_friction"] = (f"steady inputs of {len(ev.steady_inputs)} constant-speed record(s) "
                                        "(at one speed C cannot be told from a wrong viscous friction beta)")
    else:
        untestable["coulomb_friction"] = ("needs a steady or start-up run: noise-injection runs at one speed "
                                          "cannot reveal Coulomb friction")
    if ev.lines:
        testable["reel_eccentricity"] = (f"once-per-revolution tension lines of {len({ln.run for ln in ev.lines})} "
                                         "run(s) at speed")
    else:
        untestable["reel_eccentricity"] = (f"needs runs at speed (> {MIN_SPEED} m/s) over at least "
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
