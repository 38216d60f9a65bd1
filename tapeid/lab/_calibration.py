"""The calibrated run-time plant of the paper's Fig. 4, and the tension-sensor gain it implies.

The paper measured, at 5 m/s and 0.28 N with r1 = 13 mm, r2 = 19 mm, a tension resonance at
22 Hz with 128 deg of phase lag at it (Fig. 4), where its model predicts about 47 Hz and 65 deg.
It blames air entrainment for the shift and "a combination of propagation delays and unmodeled
dynamics" for the lag (section III-A). The virtual lab reproduces that plant with four effects of
the library (``shared/spec/diagnosis.md``), chosen as follows (the scan is in the issue notes):

* ``air_entrainment`` K_eff = 600 N/m: with the lags below, the measured |u2->T| peaks at
  22.5 Hz (on the 500/1024 Hz grid). The film time constant is 0.5 s: the film builds over the
  start-up as the paper saw ("the transient behavior of the air bearing") and is frozen at the
  tension resonance, so that the small-signal spring at the operating point is K_eff itself.
* ``transport_delay`` 2 ms (sampling and computation of a 500 Hz controller), ``sensor_lag``
  6 ms (the strain-gauge amplifier, 27 Hz bandwidth) and ``amplifier_lag`` 3 ms (the current
  amplifiers, 53 Hz): with the zero-order hold they give 126 deg (u1->T) and 124 deg (u2->T)
  of lag at the peak. A pure delay large enough for 128 deg does not roll off, and C_ten's
  high-frequency gain (about 200 times its crossover gain) then crosses over again with no phase
  left: the sampled loop is unstable. The lags roll off, and keep the paper's controller stable
  on the stiff plant at rest too (no air, K = 2000 N/m), which it passes through at each start.

With these, C_ten of eq. (20), discretised at 500 Hz, crosses over at 113 rad/s with the velocity
loop closed for a tension-sensor gain of 0.823 V/N; the phase margin there is 36 deg (the paper:
about 45 deg), gain margin 7 dB, peak sensitivity 5.6 dB, and the start-up meets Table I.
"""

from __future__ import annotations

__all__ = [
    "PAPER_ARC_EFFECTS",
    "PAPER_FIG4_EFFECTS",
    "PAPER_FIG4_OPERATING_POINT",
    "calibrated_sensor_gain",
]

from tapeid.control import PAPER_TENSION_CROSSOVER_RAD_S, ControllerDesign, SensorGainChoice, tension_sensor_gain_for_crossover
from tapeid.model import DEFAULT_OPERATING_POINT, OperatingPoint, PlantModel, PlantParameters, TransportModel, decoupling_matrix

#: The effects of the Fig. 4 plant, as ``--effect`` options of ``tapeid lab run``.
PAPER_FIG4_EFFECTS: tuple[str, ...] = (
    "air_entrainment:K_eff=600,tau_air=0.5",
    "transport_delay:tau=0.002",
    "sensor_lag:tau=0.006",
    "amplifier_lag:tau=0.003",
)
#: The reel eccentricity whose once-per-revolution tension ripple the ARC experiments cancel (section IV;
#: 20 um on both reels): the lab's ``--experiment arc`` adds it to the Fig. 4 plant by default.
ARC_ECCENTRICITY = "reel_eccentricity:e1=2e-5,e2=2e-5,phase1=0.3,phase2=1.1"
#: The default plant of ``tapeid lab run --experiment arc``: the Fig. 4 plant with `ARC_ECCENTRICITY`.
PAPER_ARC_EFFECTS: tuple[str, ...] = (*PAPER_FIG4_EFFECTS, ARC_ECCENTRICITY)
#: The operating point of Fig. 4: r1 = 13 mm, r2 = 19 mm, 5 m/s, 0.28 N.
PAPER_FIG4_OPERATING_POINT = DEFAULT_OPERATING_POINT


def calibrated_sensor_gain(design: ControllerDesign, plant: PlantParameters | None = None,
                           effects: tuple[str, ...] = PAPER_FIG4_EFFECTS,
                           op: OperatingPoint = PAPER_FIG4_OPERATING_POINT) -> SensorGainChoice:
    """The tension-sensor gain [V/N] that puts the discrete C_ten's crossover at 113 rad/s.

    The loop is the paper's sequential one (velocity loop closed), on the linearised calibrated
    plant with its zero-order hold at the design's sample rate.
    """
    plant = PlantParameters() if plant is None else plant
    lin = PlantModel.from_options(effects, op, plant=plant).linear()
    De = decoupling_matrix(TransportModel(), plant, op.r1, op.r2)  # eq. (19): the controller's nominal J(r)
    return tension_sensor_gain_for_crossover(lin, De, design, PAPER_TENSION_CROSSOVER_RAD_S, discrete=True)
