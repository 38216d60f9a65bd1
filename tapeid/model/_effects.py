"""The library of unmodelled effects of ``shared/spec/diagnosis.md``, as `Effect` subclasses.

Each effect extends the one `TransportModel` (``tapeid.model._physics``) through its hooks; none
copies the physics. The names and reported parameters are a contract with the diagnosis report:

{library_table}

Each effect's `EffectParameter` rows are the one definition of what the effect is to every
consumer: its neutral value, library range and fit bounds, scale, resolution, unit, the evidence
that can see it, whether its cost is multimodal, and the diagnosis's hint. The engine's slots,
the selection's candidates, the logs fit's tables, the diagnosis's tables, the lab's options and
the blind check's draws are derived from `EFFECTS` by the functions at the end of this module
(`parameters_seen_by`, `response_slots`, `parameter_aliases`, ...), when they are needed: an
effect added to the registry reaches them all.

Use: ``TransportModel(make_effects(["sensor_lag"]))`` and values by ``"effect.param"`` name in
`TransportModel.parameter_vector`; `build_effects` does both from CLI options
``NAME:param=value,...`` (`parse_effect_option`). Lags shorter than the RK4 step need more
substeps in the `Simulator`: see `min_substeps`.
"""

from __future__ import annotations

__all__ = [
    "EFFECTS",
    "LAG_NEUTRAL",
    "EffectRow",
    "LibraryEffect",
    "ReelEccentricity",
    "SensorGain",
    "air_compliance_steady",
    "air_reference_K_eff",
    "air_spring_constant",
    "blind_ranges",
    "build_effects",
    "delay_effect",
    "delay_effects",
    "delay_parameter",
    "describe_effects",
    "display_name",
    "effects_seen_by",
    "make_effects",
    "measurement_effects",
    "min_substeps",
    "parameter_aliases",
    "parameter_of",
    "parameters_seen_by",
    "parse_effect_option",
    "reported_parameters",
    "response_slots",
    "slot_parameter",
    "spring_effect",
]

import math
import numbers
from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import ClassVar, NamedTuple

import casadi as ca
import numpy as np

from tapeid.errors import ParameterError
from tapeid.model._parameters import OperatingPoint, PlantParameters
from tapeid.model._physics import (
    FREQUENCY_RESPONSE,
    LINES,
    STEADY_INPUTS,
    TIME_DOMAIN,
    BuildContext,
    Effect,
    EffectParameter,
    TransportModel,
)

#: Operating point at which ``air_entrainment.K_eff`` is defined: the paper's 5 m/s, 0.28 N (Table I).
AIR_REFERENCE_SPEED = 5.0
AIR_REFERENCE_TENSION = 0.28
#: Tension floor [N] of the film law: as T -> 0 the film would grow without bound; below 0.02 N
#: (7 % of the operating tension) the pack is loose and the law no longer applies.
AIR_TENSION_FLOOR = 0.02
#: Speed [m/s] below which |V|^(2/3) is rounded off, so that the law is smooth (finite Jacobian) at rest.
AIR_SPEED_SMOOTHING = 0.01
#: A lag held at this time constant [s] is absent in every figure that matters (0.05 deg of
#: phase at 150 Hz, 0.007 deg at 20 Hz, where an FRF's own scatter is ~0.5 deg): the neutral value
#: of the lags, below their library range, so that a fit's model keeps the lag's states and no
#: structure needs a build of its own.
LAG_NEUTRAL = 1e-6
#: Fit bounds of the delays [s]: beyond 20 ms a delay is no longer a small correction of this plant
#: at 500 Hz (the loops would not have been stable), though the library simulates up to 50 ms; a
#: delay's cost is screened on a grid over these bounds.
DELAY_FIT_UPPER = 0.02


def _film_speed_factor(V):
    """Smoothed ``(|V|/5)^(2/3)``: exactly 0 at rest and exactly 1 at the reference speed."""
    vs2 = AIR_SPEED_SMOOTHING**2
    base = vs2 ** (1.0 / 3.0)
    return ((V**2 + vs2) ** (1.0 / 3.0) - base) / ((AIR_REFERENCE_SPEED**2 + vs2) ** (1.0 / 3.0) - base)


def air_compliance_steady(V, T, c_ref):
    """Steady air-film compliance c_ss(V, T) [m/N], for floats or CasADi symbols.

    Foil-bearing film thickness h ~ (V/T)^(2/3) (the air layer a tape winding at speed V under
    tension T drags onto its pack), and the compliance the film adds to the span grows with h:
    ``c_ss = c_ref (|V|/5)^(2/3) (0.28/max(T, T_floor))^(2/3)``.
    """
    return c_ref * _film_speed_factor(V) * (AIR_REFERENCE_TENSION / ca.fmax(T, AIR_TENSION_FLOOR)) ** (2.0 / 3.0)


def air_spring_constant(K: float, K_eff: float, speed: float, tension: float) -> float:
    """Spring constant [N/m] with the steady air film at speed [m/s] and tension [N].

    ``1/(1/K + c_ss(V, T))`` with ``c_ref = max(1/K_eff - 1/K, 0)`` (`AirEntrainment`): K_eff at
    5 m/s and 0.28 N, lower at higher speed, higher at higher tension, K at rest.
    """
    c_ref = max(1.0 / K_eff - 1.0 / K, 0.0)
    return 1.0 / (1.0 / K + float(air_compliance_steady(speed, tension, c_ref)))


def air_reference_K_eff(K: float, K_op: float, speed: float, tension: float) -> float:
    """The inverse of `air_spring_constant`: the ``K_eff`` (defined at 5 m/s, 0.28 N) whose steady
    film gives the spring constant ``K_op`` [N/m] at ``speed`` [m/s] and ``tension`` [N].

    A spring constant at or above K means no air (``K_eff = K``); at rest no K_op < K can be
    reached and the reference value is returned as the largest film the law allows (1 N/m).
    """
    factor = float(air_compliance_steady(speed, tension, 1.0))  # c_ss per unit c_ref
    c = 1.0 / K_op - 1.0 / K
    if c <= 0.0:
        return float(K)
    if factor <= 0.0:
        return 1.0
    return 1.0 / (1.0 / K + c / factor)


def _check(effect: str, q: EffectParameter, value: object) -> float:
    """``value`` as a float, or `ParameterError` naming the effect, parameter, value and range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
            or not (q.lower <= value <= q.upper):
        raise ParameterError(f"effect '{effect}': parameter '{q.name}' = {value!r} is outside its range "
                             f"[{q.lower:g}, {q.upper:g}] {q.unit} ({q.description})")
    return float(value)


class LibraryEffect(Effect):
    """An effect of the library: adds what the diagnosis report and the simulator need to know."""

    #: Names of the parameters the report gives (``shared/spec/diagnosis.md``).
    reported: ClassVar[tuple[str, ...]] = ()
    #: The blind check's draws of the reported parameters (uniform in each interval; chosen to be
    #: clearly present but physically modest). Empty: the blind check does not draw this effect.
    blind_ranges: ClassVar[Mapping[str, tuple[float, float]]] = MappingProxyType({})

    @classmethod
    def parameter(cls, name: str) -> EffectParameter:
        """The `EffectParameter` called ``name``."""
        for q in cls.parameters:
            if q.name == name:
                return q
        raise ParameterError(f"effect '{cls.name}' has no parameter {name!r}; it has "
                             f"{', '.join(q.name for q in cls.parameters)}")

    @classmethod
    def seen_by(cls, evidence: str) -> bool:
        """Some parameter of this effect is seen by ``evidence``."""
        return any(q.seen_by(evidence) for q in cls.parameters)

    @classmethod
    def measurement_only(cls) -> bool:
        """The effect acts on the measured tension only (the true tension, which may slacken, is before it)."""
        hooks = ("motor_torque", "friction_torque", "contact_radius", "spring_constant", "state_derivatives")
        own = [h for h in hooks if getattr(cls, h) is not getattr(Effect, h)]
        touches = cls.measured_tension is not Effect.measured_tension or cls.output_delay
        return bool(touches) and not own and not cls.input_delay

    @classmethod
    def small_signal(cls, values: Mapping[str, float], plant: PlantParameters,
                     op: OperatingPoint) -> tuple[PlantParameters, dict[str, float]]:
        """``(plant, values)`` of the small-signal response at ``op``: by default the effect as it is
        (an effect whose parameters the response sees as nominal ones rewrites the plant instead)."""
        return plant, {k: float(v) for k, v in values.items() if k.partition(".")[0] == cls.name}

    @classmethod
    def from_response(cls, slots: Mapping[str, float], plant: PlantParameters,
                      op: OperatingPoint) -> dict[str, float]:
        """This effect's ``"effect.param"`` values from the fitted slots of the response (each kept
        within the library's range: a lag left at its neutral 1 us is as absent as the shortest the
        library models)."""
        out = {}
        for q in cls.parameters:
            key = f"{cls.name}.{q.name}"
            if q.seen_by(FREQUENCY_RESPONSE) and q.seen_as is None and key in slots:
                out[key] = min(max(float(slots[key]), q.lower), q.upper)
        return out

    @classmethod
    def reported_at(cls, values: Mapping[str, float], plant: PlantParameters,
                    op: OperatingPoint | None) -> dict[str, float]:
        """The reported parameters from ``"effect.param"`` values, as at the operating point ``op``."""
        return cls().report(values)

    @classmethod
    def lab_parameters(cls, reported: Mapping[str, float], plant: PlantParameters, speed: float,
                       tension: float) -> dict[str, float]:
        """The parameters of a ``--effect`` option from reported values at (speed, tension), with the
        parameters the report leaves out at their `EffectParameter.held` values."""
        out = {q.name: q.held for q in cls.parameters if q.held is not None and q.name not in cls.reported}
        out.update(reported)
        return out

    @classmethod
    def blind_draw(cls, rng: np.random.Generator) -> dict[str, float]:
        """Reported parameters drawn uniformly in `blind_ranges`."""
        return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in cls.blind_ranges.items()}

    def local(self, values: Mapping[str, float]) -> dict[str, float]:
        """This effect's parameter values from ``values`` keyed ``"effect.param"`` or ``"param"``."""
        out = {}
        for q in self.parameters:
            v = values.get(f"{self.name}.{q.name}", values.get(q.name, q.default))
            out[q.name] = _check(self.name, q, v)
        return out

    def report(self, values: Mapping[str, float]) -> dict[str, float]:
        """The reported parameters from this effect's parameter values."""
        loc = self.local(values)
        return {k: loc[k] for k in self.reported}

    def time_constants(self, values: Mapping[str, float]) -> tuple[float, ...]:
        """Time constants [s] this effect adds (for the integration step), given parameter values."""
        return ()

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class AirEntrainment(LibraryEffect):
    """Air entrained into the take-up pack: a speed- and tension-dependent series compliance.

    ``K(c) = 1/(1/K + c)`` replaces K in eq. (9); the film compliance c is a state,
    ``dc/dt = (c_ss(V, T) - c)/tau_air`` (`air_compliance_steady`), so the air builds up over
    the start-up as the paper observed, with ``c_ref = max(1/K_eff - 1/K, 0)`` so that the steady
    spring constant at 5 m/s, 0.28 N is K_eff. K_eff >= K means no air. In the linearisation the
    film adds a slow real pole and a coupling to the tension: with a film slow against the
    resonance (tau_air >= 0.5 s) the tension resonance at (V, T) lies within 0.5 % of that of
    the nominal model with K = 1/(1/K + c_ss(V, T)) (K_eff at 5 m/s, 0.28 N); the default
    0.05 s film follows the tension oscillation a little and lifts the resonance by 2-3 % (tested).
    Speed V of eq. (10): in steady transport it is the surface speed of the take-up pack, in
    either direction.
    """

    name = "air_entrainment"
    description = "air film on the take-up reel softens the tape spring; softer at high speed and low tension"
    parameters = (
        # default (22/47)^2 * 2000 N/m: the paper's run-time resonance shift, 47 Hz -> 22 Hz (Fig. 4)
        EffectParameter("K_eff", "N/m", 0.219 * 2000.0, 1.0, 1e6,
                        "spring constant with the steady film of 5 m/s and 0.28 N",
                        evidence=(FREQUENCY_RESPONSE, TIME_DOMAIN), seen_as="K", multimodal=True,
                        aliases=("K_eff",), absent="no air film (the plain spring K)",
                        hint="at one speed a softer spring: air entrainment cannot be told from a wrong K; "
                             "K_eff is the spring constant the data show"),
        # held at 0.5 s where it is not fitted: the film builds over a start-up and is frozen at the
        # tension resonance (the calibrated Fig. 4 plant's, `tapeid.lab._calibration`)
        EffectParameter("tau_air", "s", 0.05, 1e-3, 2.0, "time constant of the air-film build-up",
                        evidence=(TIME_DOMAIN,), probe=0.5, held=0.5, absent="the film's build-up"),
    )
    states = ("compliance",)
    reported = ("K_eff",)
    blind_ranges = MappingProxyType({"K_eff": (450.0, 1300.0)})

    @classmethod
    def small_signal(cls, values, plant, op):
        # the small-signal response sees the film as its steady spring constant at op (the film's own
        # slow dynamics, tau_air >= 0.5 s, move the resonance by less than 0.5 %)
        return plant.with_values(K=air_spring_constant(plant.K, values[f"{cls.name}.K_eff"], op.speed,
                                                       op.tension)), {}

    @classmethod
    def from_response(cls, slots, plant, op):
        K_eff = air_reference_K_eff(plant.K, float(slots["K"]), op.speed, op.tension)
        q = cls.parameter("K_eff")
        return {f"{cls.name}.K_eff": min(max(K_eff, q.lower), q.upper)}

    @classmethod
    def reported_at(cls, values, plant, op):
        out = cls().report(values)
        if op is not None:  # the spring constant at the dataset's operating point
            out["K_eff"] = air_spring_constant(plant.K, values[f"{cls.name}.K_eff"], op.speed, op.tension)
        return out

    @classmethod
    def lab_parameters(cls, reported, plant, speed, tension):
        out = super().lab_parameters(reported, plant, speed, tension)
        out["K_eff"] = air_reference_K_eff(plant.K, reported["K_eff"], speed, tension)
        return out

    def _c_ref(self, K_eff, K):
        return ca.fmax(1.0 / K_eff - 1.0 / K, 0.0)

    def spring_constant(self, ctx: BuildContext) -> None:
        c = ctx.state[f"{self.name}.compliance"]
        ctx.spring_constant = 1.0 / (1.0 / ctx.spring_constant + c)  # springs in series

    def state_derivatives(self, ctx: BuildContext) -> None:
        s = ctx.state
        V = (s["r1"] * s["omega1"] + s["r2"] * s["omega2"]) / 2  # eq. (10)
        c_ss = air_compliance_steady(V, ctx.tension, self._c_ref(ctx.param(self, "K_eff"), ctx.p["K"]))
        ctx.extra_rhs[f"{self.name}.compliance"] = (c_ss - s[f"{self.name}.compliance"]) / ctx.param(self, "tau_air")

    def initial_states(self, values, params):
        # At rest c_ss = 0 exactly; at speed this is c_ss at the nominal-K tension (use `trim`
        # for a consistent running state).
        c_ref = self._c_ref(params[f"{self.name}.K_eff"], params["K"])
        return {"compliance": float(air_compliance_steady(values["V"], values["T"], c_ref))}

    def time_constants(self, values):
        return (self.local(values)["tau_air"],)


class TransportDelay(LibraryEffect):
    """A pure delay tau of both plant inputs: ``G(s) exp(-s tau)`` (exact on the held input)."""

    name = "transport_delay"
    description = "pure delay of both inputs (propagation along the tape path, computation, sampling)"
    parameters = (EffectParameter("tau", "s", 0.005, 0.0, 0.05, "input delay", neutral=0.0, fit_upper=DELAY_FIT_UPPER,
                                  scale=2e-3, resolution=1e-4, evidence=(FREQUENCY_RESPONSE, TIME_DOMAIN),
                                  multimodal=True, probe=1e-3, identifiable=5e-4, aliases=("tau", "delay"),
                                  display=True, absent="no input delay",
                                  hint="delays V and T alike: the V channel tells it from a measurement delay"),)
    input_delay = "tau"
    reported = ("tau",)
    blind_ranges = MappingProxyType({"tau": (0.003, 0.010)})


class MeasurementDelay(LibraryEffect):
    """A pure delay tau of the measured tension only: ``T_meas(t) = T(t - tau)``; V is not delayed.

    Propagation of the tension along the tape path to the sensor, the sensor electronics and the
    logging. The V channel is the witness that tells it from `TransportDelay`, which delays both
    outputs (the structure-selection notes' table of look-alike effects).
    """

    name = "measurement_delay"
    description = "pure delay of the measured tension only (sensor path, electronics, logging); V not delayed"
    parameters = (EffectParameter("tau", "s", 0.002, 0.0, 0.05, "tension-measurement delay", neutral=0.0,
                                  fit_upper=DELAY_FIT_UPPER, scale=2e-3, resolution=1e-4,
                                  evidence=(FREQUENCY_RESPONSE, TIME_DOMAIN), multimodal=True, probe=1e-3,
                                  identifiable=5e-4, absent="no measurement delay",
                                  hint="delays T only: V, not delayed, tells it from an input delay"),)
    output_delay = "tau"
    reported = ("tau",)
    blind_ranges = MappingProxyType({"tau": (0.002, 0.008)})


class SensorLag(LibraryEffect):
    """Strain-gauge amplifier bandwidth: ``dT_m/dt = (T - T_m)/tau`` and the output is T_m.

    The speed output and the plant are untouched. T_m starts at the true tension.
    """

    name = "sensor_lag"
    description = "first-order low-pass on the measured tension only (strain-gauge amplifier)"
    # fitted below 50 ms (a longer lag is no small correction of this plant at 500 Hz), from its
    # neutral 1 us (below the range: absent) and from 3 ms
    parameters = (EffectParameter("tau", "s", 0.005, 1e-4, 0.2, "tension-sensor time constant", neutral=LAG_NEUTRAL,
                                  fit_lower=LAG_NEUTRAL, fit_upper=0.05, scale=2e-3, resolution=1e-4,
                                  evidence=(FREQUENCY_RESPONSE, TIME_DOMAIN), starts=(3e-3,), probe=2e-3,
                                  absent="no sensor lag", hint="filters T only, not V"),)
    states = ("T_measured",)
    reported = ("tau",)
    blind_ranges = MappingProxyType({"tau": (0.003, 0.010)})

    def measured_tension(self, ctx: BuildContext) -> None:
        Tm = ctx.state[f"{self.name}.T_measured"]
        # Filter whatever the measurement was so far, so that it composes with other sensor effects.
        ctx.extra_rhs[f"{self.name}.T_measured"] = (ctx.measured_tension - Tm) / ctx.param(self, "tau")
        ctx.measured_tension = Tm

    def initial_states(self, values, params):
        return {"T_measured": float(values["T"])}

    def time_constants(self, values):
        return (self.local(values)["tau"],)


class AmplifierLag(LibraryEffect):
    """Current-amplifier bandwidth: ``d(tau_i)/dt = (command_i - tau_i)/tau`` for each motor.

    The command is the torque the stages before produced (``Kt u_i``, rescaled by
    `TorqueMismatch`, which therefore comes first in the canonical order). The torques start at
    0, as at switch-on; `trim` gives the steady ones.
    """

    name = "amplifier_lag"
    description = "first-order lag between each command and its motor torque (current amplifier)"
    parameters = (EffectParameter("tau", "s", 0.001, 1e-5, 0.05, "amplifier time constant", neutral=LAG_NEUTRAL,
                                  fit_lower=LAG_NEUTRAL, scale=2e-3, resolution=1e-4,
                                  evidence=(FREQUENCY_RESPONSE, TIME_DOMAIN), starts=(3e-3,), probe=2e-3,
                                  absent="no amplifier lag", hint="filters both inputs: V and T alike"),)
    states = ("torque1", "torque2")
    reported = ("tau",)
    blind_ranges = MappingProxyType({"tau": (0.002, 0.006)})
    order = 20

    def motor_torque(self, ctx: BuildContext) -> None:
        tau = ctx.param(self, "tau")
        lagged = []
        for i, command in enumerate(ctx.motor_torque, start=1):
            torque = ctx.state[f"{self.name}.torque{i}"]
            ctx.extra_rhs[f"{self.name}.torque{i}"] = (command - torque) / tau
            lagged.append(torque)
        ctx.motor_torque = lagged

    def time_constants(self, values):
        return (self.local(values)["tau"],)


class CoulombFriction(LibraryEffect):
    """Coulomb friction ``C sign(omega_i)`` at each reel (paper Appendix A, eq. (29)).

    Smoothed as ``C tanh(omega_i/omega_s)``: sign() would make the fixed-step integration chatter
    about omega = 0 and has no Jacobian there. Near rest this is a viscous term C/omega_s, with
    time constant ``J omega_s / C``: the default omega_s = 2 rad/s keeps that above the 0.5 ms RK4
    step for every C in range (C = 0.05 N m, J = J_m gives 0.4 ms, inside RK4's stability limit
    2.8 h), and is well below the paper's 7.12 rad/s stiction threshold, eq. (30). At the 260-390
    rad/s of 5 m/s, tanh = 1 to machine precision: the steady input rises by exactly C/Kt.

    Parameters
    ----------
    omega_s : float
        Smoothing speed [rad/s], > 0.
    """

    name = "coulomb_friction"
    description = "Coulomb friction torque C*sign(omega) opposing each reel (smoothed by tanh)"
    parameters = (EffectParameter("C", "N m", 1.5e-3, 0.0, 0.05, "Coulomb friction torque per reel", neutral=0.0,
                                  scale=1e-3, evidence=(STEADY_INPUTS,), absent="no Coulomb friction",
                                  hint="at one speed C cannot be told from a wrong viscous friction beta"),)
    reported = ("C",)
    blind_ranges = MappingProxyType({"C": (1.0e-3, 4.0e-3)})

    def __init__(self, omega_s: float = 2.0):
        if isinstance(omega_s, bool) or not isinstance(omega_s, (int, float)) or not (0 < omega_s <= 1e3):
            raise ParameterError(f"effect '{self.name}': omega_s = {omega_s!r} rad/s; expected a smoothing "
                                 "speed in (0, 1000] rad/s")
        self.omega_s = float(omega_s)

    def friction_torque(self, ctx: BuildContext) -> None:
        C = ctx.param(self, "C")
        w = (ctx.state["omega1"], ctx.state["omega2"])
        ctx.friction_torque = [f + C * ca.tanh(wi / self.omega_s) for f, wi in zip(ctx.friction_torque, w)]  # eq. (29)

    def time_constants(self, values):
        C = self.local(values)["C"]
        J_m = values.get("J_m")
        return (J_m * self.omega_s / C,) if C > 0 and J_m else ()

    def __repr__(self) -> str:
        return f"CoulombFriction(omega_s={self.omega_s!r})"


class ReelEccentricity(LibraryEffect):
    """Out-of-round reel packs: ``r_contact_i = r_i + e_i cos(theta_i + phase_i)``.

    The contact radius is the lever of the tension torque in eqs. (6)-(7) and the pay-out rate in
    eq. (8); the speed output (10) keeps the mean radius. The stretch rate then carries
    ``e_i omega_i sin(.)``: a tension ripple of about K e_i at that reel's rotation frequency
    ``omega_i/(2 pi) = V/(2 pi r_i)``. Both reels may be eccentric; the report names the dominant
    one (`report`, `dominant_reel`).
    """

    name = "reel_eccentricity"
    description = "out-of-round reel pack: tension ripple once per revolution of a reel"
    parameters = (
        EffectParameter("e1", "m", 5e-6, 0.0, 1e-3, "radius-modulation amplitude of reel 1", neutral=0.0, scale=5e-6,
                        evidence=(LINES,), absent="a round reel 1"),
        EffectParameter("e2", "m", 0.0, 0.0, 1e-3, "radius-modulation amplitude of reel 2", neutral=0.0, scale=5e-6,
                        evidence=(LINES,), absent="a round reel 2"),
        # the phases are not fitted: the lines' amplitudes scale e, their phases are not modelled
        EffectParameter("phase1", "rad", 0.0, -2 * math.pi, 2 * math.pi, "angle of reel 1's high point"),
        EffectParameter("phase2", "rad", 0.0, -2 * math.pi, 2 * math.pi, "angle of reel 2's high point"),
    )
    reported = ("reel", "e")
    blind_ranges = MappingProxyType({"e": (2e-6, 5e-6)})

    @classmethod
    def blind_draw(cls, rng):
        # the amplitude, then the reel (1 or 2, equally likely)
        params = super().blind_draw(rng)
        return {"reel": int(rng.integers(1, 3)), "e": params["e"]}

    def contact_radius(self, ctx: BuildContext) -> None:
        ctx.contact_radius = [
            rc + ctx.param(self, f"e{i}") * ca.cos(ctx.state[f"theta{i}"] + ctx.param(self, f"phase{i}"))
            for i, rc in enumerate(ctx.contact_radius, start=1)
        ]

    def report(self, values):
        reel, e = dominant_reel(self.local(values))
        return {"reel": reel, "e": e}

    @classmethod
    def from_report(cls, reel: object, e: object) -> dict[str, float]:
        """Parameter values for eccentricity ``e`` [m] on reel ``reel`` (1 or 2) only."""
        if reel not in (1, 2, 1.0, 2.0) or isinstance(reel, bool):
            raise ParameterError(f"effect '{cls.name}': parameter 'reel' = {reel!r}; valid reels are 1 and 2")
        q = cls.parameters[0]
        e = _check(cls.name, EffectParameter("e", q.unit, q.default, q.lower, q.upper, "radius-modulation amplitude"), e)
        return {"e1": e if int(reel) == 1 else 0.0, "e2": e if int(reel) == 2 else 0.0}


def dominant_reel(values: Mapping[str, float]) -> tuple[int, float]:
    """``(reel, e)`` of the larger eccentricity (reel 1 on a tie), from ``e1``/``e2`` values.

    Keys may be ``"e1"`` or ``"reel_eccentricity.e1"``.
    """
    e = [float(values.get(k, values.get(f"{ReelEccentricity.name}.{k}", 0.0))) for k in ("e1", "e2")]
    return (1, e[0]) if e[0] >= e[1] else (2, e[1])


class TorqueMismatch(LibraryEffect):
    """Unmatched motors or drivers: motor 2's torque is ``ratio`` times that of eq. (7), Kt2 = ratio Kt1."""

    name = "torque_mismatch"
    description = "unequal torque constants: Kt2 = ratio * Kt1"
    parameters = (EffectParameter("ratio", "-", 1.1, 0.5, 2.0, "Kt2/Kt1", neutral=1.0, scale=1.0, resolution=0.01,
                                  evidence=(FREQUENCY_RESPONSE, TIME_DOMAIN), identifiable=0.02, probe=1.0,
                                  aliases=("Kt_ratio", "ratio"), absent="equal torque constants",
                                  hint="scales the u2 column: V and T alike"),)
    reported = ("ratio",)
    order = 10  # acts on the command before an amplifier lag filters it
    blind_ranges = MappingProxyType({"ratio": (0.80, 0.92)})

    @classmethod
    def blind_draw(cls, rng):
        # a ratio below 1, or its mirror above 1 with equal probability
        params = super().blind_draw(rng)
        if rng.uniform() < 0.5:
            params["ratio"] = 2.0 - params["ratio"]
        return params

    def motor_torque(self, ctx: BuildContext) -> None:
        tau1, tau2 = ctx.motor_torque
        ctx.motor_torque = [tau1, ctx.param(self, "ratio") * tau2]


class SensorGain(LibraryEffect):
    """A tension sensor (load cell) calibrated wrong: the measured tension is ``gain * T + offset``.

    The plant is untouched; the reading is what the data log and what the controller sees, so the
    loop holds the *reading* at its reference: the operating point's tension is the measured one
    (`tapeid.model.trim` trims the measured tension), and the true tension is
    ``(T_ref - offset)/gain``. The gain acts before a sensor lag and a measurement delay (it is the
    load cell's, the amplifier and the logging come after it).

    What the evidence sees of it: in the frequency response a pure gain on the T rows, u1->T and
    u2->T scaled alike, V untouched. That is partly confounded with the plant's own gains: a torque
    ratio scales the u2 column (u2->T and u2->V), a torque constant Kt or the inertia scale both
    rows, and K, D shape T's resonance. Only a gain on T alone leaves V exactly as it was, so the V
    channel is the witness that tells a miscalibrated sensor from a torque mismatch (a 6 % gain
    error fitted without this effect comes out as a torque ratio of about 1.05 that misses V).
    The offset is not seen by the frequency response at all (it shifts the true operating tension,
    on which the small-signal response hardly depends); no evidence here fits it, it is for
    simulating a sensor's zero error.

    Not the controller design's ``tension_sensor_gain`` [V/N] (``tapeid lab run --sensor-gain``):
    that is the controller's own scale of the reading, known to it; this is the error of the
    reading itself, unknown to the controller.
    """

    name = "sensor_gain"
    description = "tension sensor calibrated wrong: measured T = gain * T + offset (the controller sees the same)"
    parameters = (
        EffectParameter("gain", "-", 1.05, 0.5, 2.0, "tension-sensor gain error (1: calibrated)", neutral=1.0,
                        scale=1.0, resolution=0.01, evidence=(FREQUENCY_RESPONSE,), aliases=("sensor_gain",),
                        absent="a calibrated tension sensor (gain 1)",
                        hint="scales u1->T and u2->T alike and leaves V untouched: the V channel tells it from a "
                             "torque mismatch, which scales u2->V too"),
        EffectParameter("offset", "N", 0.0, -0.2, 0.2, "tension-sensor zero error", neutral=0.0, scale=0.01,
                        absent="no zero error"),
    )
    reported = ("gain", "offset")
    order = 90  # the load cell's own error: before a sensor lag filters the reading
    # a 3 to 8 % calibration error (issue 22), read high or (mirrored, `blind_draw`) low; the
    # offset is not drawn (no zero error: the frequency response cannot see one)
    blind_ranges = MappingProxyType({"gain": (1.03, 1.08)})

    @classmethod
    def blind_draw(cls, rng):
        # a gain above 1, or its mirror below 1 with equal probability
        params = super().blind_draw(rng)
        if rng.uniform() < 0.5:
            params["gain"] = 2.0 - params["gain"]
        return params

    def measured_tension(self, ctx: BuildContext) -> None:
        gain, offset = ctx.param(self, "gain"), ctx.param(self, "offset")
        ctx.measured_tension = gain * ctx.measured_tension + offset
        ctx.steady_reading = gain * ctx.steady_reading + offset  # a static error: the steady reading too


#: The library by name, in the order of the spec's table and of the blind check's draws. The
#: registry: a `MappingProxyType` over this module's one dict, so that every holder of `EFFECTS`
#: sees an effect registered (a test registers a toy effect for its duration).
_REGISTRY: dict[str, type[LibraryEffect]] = {
    cls.name: cls for cls in (TransportDelay, MeasurementDelay, SensorLag, AmplifierLag, AirEntrainment,
                              CoulombFriction, ReelEccentricity, TorqueMismatch, SensorGain)
}
EFFECTS: Mapping[str, type[LibraryEffect]] = MappingProxyType(_REGISTRY)


# ---------------------------------------------------------------------------------------------------
# The tables derived from the registry. Every consumer (the engine's slots, the selection's
# candidates, the logs fit, the diagnosis, the lab's options, the blind check) asks these at the
# time it needs them, so that an effect added to the registry reaches all of them.

def parameter_of(key: str) -> tuple[type[LibraryEffect], EffectParameter]:
    """The effect class and `EffectParameter` of ``"effect.param"``."""
    effect, _, name = key.partition(".")
    return _effect_class(effect), _effect_class(effect).parameter(name)


def effects_seen_by(evidence: str) -> tuple[str, ...]:
    """The effects some parameter of which ``evidence`` sees, in registry order."""
    return tuple(name for name, cls in EFFECTS.items() if cls.seen_by(evidence))


def parameters_seen_by(evidence: str, own_slots: bool = True) -> tuple[str, ...]:
    """``"effect.param"`` of every parameter ``evidence`` sees; ``own_slots``: only those that are
    parameters of their own (not seen as a nominal one: air entrainment's K_eff is the spring K)."""
    return tuple(f"{name}.{q.name}" for name, cls in EFFECTS.items() for q in cls.parameters
                 if q.seen_by(evidence) and not (own_slots and q.seen_as))


def response_slots(effect: str) -> tuple[str, ...]:
    """The slots the frequency response fits for ``effect``: its own ``"effect.param"``, or the
    nominal parameter it is seen as (``"K"`` for air entrainment)."""
    cls = _effect_class(effect)
    return tuple(q.seen_as or f"{cls.name}.{q.name}" for q in cls.parameters if q.seen_by(FREQUENCY_RESPONSE))


def slot_parameter(slot: str) -> EffectParameter | None:
    """The `EffectParameter` behind a response slot (an ``"effect.param"``, or the nominal name a
    parameter is seen as); None for a nominal slot no effect is seen as."""
    if "." in slot:
        return parameter_of(slot)[1]
    return next((q for cls in EFFECTS.values() for q in cls.parameters
                 if q.seen_as == slot and q.seen_by(FREQUENCY_RESPONSE)), None)


def delay_effect(kind: str) -> str:
    """The effect that holds the model's ``"input"`` or ``"output"`` delay."""
    attr = {"input": "input_delay", "output": "output_delay"}[kind]
    names = [name for name, cls in EFFECTS.items() if getattr(cls, attr)]
    if len(names) != 1:
        raise ParameterError(f"the library has {len(names)} {kind}-delay effects ({names}); expected one")
    return names[0]


def delay_parameter(kind: str) -> str:
    """``"effect.param"`` of the ``"input"`` or ``"output"`` delay."""
    name = delay_effect(kind)
    cls = EFFECTS[name]
    return f"{name}.{cls.input_delay if kind == 'input' else cls.output_delay}"


def delay_effects() -> tuple[str, ...]:
    """The effects that are pure delays (input or output)."""
    return tuple(name for name, cls in EFFECTS.items() if cls.input_delay or cls.output_delay)


def spring_effect() -> str:
    """The effect whose parameter the response sees as the spring constant K (the air film)."""
    names = [name for name, cls in EFFECTS.items() if any(q.seen_as == "K" for q in cls.parameters)]
    if len(names) != 1:
        raise ParameterError(f"the library has {len(names)} effects seen as the spring constant ({names}); expected one")
    return names[0]


def measurement_effects() -> tuple[str, ...]:
    """The effects on the measured tension only (`LibraryEffect.measurement_only`)."""
    return tuple(name for name, cls in EFFECTS.items() if cls.measurement_only())


def parameter_aliases() -> dict[str, str]:
    """Short names -> ``"effect.param"``: each parameter's `EffectParameter.aliases`, and the name
    of an effect with one parameter, or with one the frequency response sees, for that parameter."""
    out: dict[str, str] = {}
    for name, cls in EFFECTS.items():
        seen = [q for q in cls.parameters if q.seen_by(FREQUENCY_RESPONSE)]
        if len(cls.parameters) == 1 or len(seen) == 1:
            out.setdefault(name, f"{name}.{(cls.parameters[0] if len(cls.parameters) == 1 else seen[0]).name}")
        for q in cls.parameters:
            for a in q.aliases:
                out[a] = f"{name}.{q.name}"
    return out


def display_name(key: str) -> str:
    """The name a result reports parameter ``key`` by (``"tau"`` for the input delay)."""
    if "." in key and key.partition(".")[0] in EFFECTS:
        q = parameter_of(key)[1]
        if q.display and q.aliases:
            return q.aliases[0]
    return key


def blind_ranges() -> dict[str, dict[str, tuple[float, float]]]:
    """The blind check's draws: ``{effect: {reported param: (low, high)}}`` of the effects that have them."""
    return {name: dict(cls.blind_ranges) for name, cls in EFFECTS.items() if cls.blind_ranges}


def _effect_class(name: object) -> type[LibraryEffect]:
    if not isinstance(name, str) or name not in EFFECTS:
        raise ParameterError(f"unknown effect {name!r}; valid effects are {', '.join(EFFECTS)}")
    return EFFECTS[name]


def make_effects(names: Iterable[str]) -> list[LibraryEffect]:
    """Effect instances (default options) for the given library names, each at most once."""
    names = list(names)
    effects = [_effect_class(n)() for n in names]
    if len(set(names)) != len(names):
        raise ParameterError(f"each effect may be given once; got {names}")
    return effects


def parse_effect_option(text: str) -> tuple[str, dict[str, float]]:
    """Parse a CLI option ``NAME`` or ``NAME:param=value[,param=value...]``.

    For ``reel_eccentricity`` the reported form ``reel=2,e=3e-5`` is accepted as well and means
    e2 = 3e-5, e1 = 0. Values are checked against their ranges.

    Returns
    -------
    (name, params) : tuple
        The effect name and its parameter values by local name (``{"tau": 0.005}``).

    Raises
    ------
    ParameterError
        On an unknown effect or parameter (listing the valid ones), a malformed pair or a value
        out of range.
    """
    if not isinstance(text, str):
        raise ParameterError(f"effect option {text!r}: expected a string NAME[:param=value,...]")
    name, _, rest = text.strip().partition(":")
    cls = _effect_class(name.strip())
    specs = {q.name: q for q in cls.parameters}
    valid = list(specs) + (["reel", "e"] if cls is ReelEccentricity else [])
    raw: dict[str, str] = {}
    for pair in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = (s.strip() for s in pair.partition("="))
        if not eq or not key or not value:
            raise ParameterError(f"effect option {text!r}: {pair!r} is not of the form param=value")
        if key not in valid:
            raise ParameterError(f"effect '{cls.name}' has no parameter {key!r}; valid parameters are "
                                 f"{', '.join(valid) or 'none'}")
        if key in raw:
            raise ParameterError(f"effect option {text!r}: parameter {key!r} given twice")
        raw[key] = value
    values: dict[str, object] = {}
    for key, value in raw.items():
        try:
            values[key] = float(value)
        except ValueError:
            raise ParameterError(f"effect '{cls.name}': parameter '{key}' = {value!r} is not a number") from None
    if "reel" in values or "e" in values:
        if not {"reel", "e"} <= set(values) or {"e1", "e2"} & set(values):
            raise ParameterError(f"effect '{cls.name}': give 'reel' and 'e' together, or 'e1'/'e2'; got {text!r}")
        values.update(ReelEccentricity.from_report(values.pop("reel"), values.pop("e")))
    return cls.name, {k: _check(cls.name, specs[k], v) for k, v in values.items()}


def build_effects(options: Iterable[str]) -> tuple[list[LibraryEffect], dict[str, float]]:
    """Effects and their ``"effect.param"`` values from CLI options (`parse_effect_option`).

    The values go to `TransportModel.parameter_vector`; parameters not given take defaults.
    """
    parsed = [parse_effect_option(o) for o in options]
    effects = make_effects([name for name, _ in parsed])
    return effects, {f"{name}.{k}": v for name, params in parsed for k, v in params.items()}


class EffectRow(NamedTuple):
    """One parameter of one effect: a row of ``tapeid lab effects``."""

    name: str
    parameter: str
    unit: str
    default: float
    lower: float
    upper: float
    description: str


def describe_effects() -> list[EffectRow]:
    """Every parameter of every library effect: name, parameter, unit, default, physical range.

    The effects' own descriptions and reported parameters are ``EFFECTS[name].description`` and
    ``EFFECTS[name].reported``.
    """
    return [EffectRow(cls.name, q.name, q.unit, q.default, q.lower, q.upper, q.description)
            for cls in EFFECTS.values() for q in cls.parameters]


def reported_parameters(model: TransportModel, p) -> dict[str, dict[str, float]]:
    """The reported parameters of each library effect of ``model`` from its parameter vector ``p``."""
    values = dict(zip(model.parameter_names, np.asarray(p, dtype=float).tolist()))
    return {e.name: e.report(values) for e in model.effects if isinstance(e, LibraryEffect)}


def min_substeps(model: TransportModel, p, sample_time: float = 0.002, substeps: int = 4) -> int:
    """RK4 substeps per sample that resolve the effects' fastest time constant (step <= tau).

    A lag of 0.1 ms (the short end of ``sensor_lag.tau``) at 2 ms per sample needs 20; with
    fewer the explicit integration becomes inaccurate and, below 2.8 tau per step, unstable.
    Returns at least ``substeps``.
    """
    values = dict(zip(model.parameter_names, np.asarray(p, dtype=float).tolist()))
    taus = [t for e in model.effects if isinstance(e, LibraryEffect) for t in e.time_constants(values)]
    return max(int(substeps), *(math.ceil(sample_time / t - 1e-9) for t in taus if t > 0), 1)


def library_table() -> str:
    """The library as a reStructuredText table (the module's documentation is made from it): each
    effect, what it does, its parameters with unit, library range, fit bounds, neutral value and
    the evidence that sees them."""
    rows = [("name", "parameter", "unit", "range", "fit bounds", "neutral", "seen by")]
    for name, cls in EFFECTS.items():
        for i, q in enumerate(cls.parameters):
            fit = "" if q.fit_bounds == (q.lower, q.upper) else f"[{q.fit_bounds[0]:g}, {q.fit_bounds[1]:g}]"
            rows.append((f"``{name}``" if i == 0 else "", f"``{q.name}``" + (" (reported)" if q.name in cls.reported
                                                                         else ""),
                         q.unit, f"[{q.lower:g}, {q.upper:g}]", fit, "" if q.neutral is None else f"{q.neutral:g}",
                         ", ".join(e.replace("_", " ") for e in q.evidence) or "-"))
    widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
    rule = "  ".join("=" * w for w in widths)
    lines = [rule, "  ".join(v.ljust(w) for v, w in zip(rows[0], widths)).rstrip(), rule]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip() for r in rows[1:]]
    return "\n".join([*lines, rule])


if __doc__:  # the module's documentation shows the registry itself (python -OO strips docstrings)
    __doc__ = __doc__.replace("{library_table}", library_table())
