"""The library of unmodelled effects of ``shared/spec/diagnosis.md``, as `Effect` subclasses.

Each effect extends the one `TransportModel` (``tapeid.model._physics``) through its hooks; none
copies the physics. The names and reported parameters are a contract with the diagnosis report:

=====================  ===========================================  ========================
name                   law                                          reported parameters
=====================  ===========================================  ========================
``air_entrainment``    air-film compliance in series with K         ``K_eff`` [N/m]
``transport_delay``    both inputs delayed by tau                   ``tau`` [s]
``measurement_delay``  the measured tension delayed by tau          ``tau`` [s]
``sensor_lag``         first-order low-pass on the measured T       ``tau`` [s]
``amplifier_lag``      first-order lag from command to torque       ``tau`` [s]
``coulomb_friction``   C tanh(omega/omega_s) opposing each reel     ``C`` [N m]
``reel_eccentricity``  contact radius r + e cos(theta + phase)      ``reel`` (1, 2), ``e`` [m]
``torque_mismatch``    Kt2 = ratio Kt1                              ``ratio`` [-]
=====================  ===========================================  ========================

Use: ``TransportModel(make_effects(["sensor_lag"]))`` and values by ``"effect.param"`` name in
`TransportModel.parameter_vector`; `build_effects` does both from CLI options
``NAME:param=value,...`` (`parse_effect_option`). Lags shorter than the RK4 step need more
substeps in the `Simulator`: see `min_substeps`.
"""

from __future__ import annotations

__all__ = [
    "EFFECTS",
    "EffectRow",
    "LibraryEffect",
    "ReelEccentricity",
    "air_compliance_steady",
    "air_reference_K_eff",
    "air_spring_constant",
    "build_effects",
    "describe_effects",
    "make_effects",
    "min_substeps",
    "parse_effect_option",
    "reported_parameters",
]

import math
import numbers
from collections.abc import Iterable, Mapping
from types import MappingProxyType
from typing import ClassVar, NamedTuple

import casadi as ca
import numpy as np

from tapeid.errors import ParameterError
from tapeid.model._physics import BuildContext, Effect, EffectParameter, TransportModel

#: Operating point at which ``air_entrainment.K_eff`` is defined: the paper's 5 m/s, 0.28 N (Table I).
AIR_REFERENCE_SPEED = 5.0
AIR_REFERENCE_TENSION = 0.28
#: Tension floor [N] of the film law: as T -> 0 the film would grow without bound; below 0.02 N
#: (7 % of the operating tension) the pack is loose and the law no longer applies.
AIR_TENSION_FLOOR = 0.02
#: Speed [m/s] below which |V|^(2/3) is rounded off, so that the law is smooth (finite Jacobian) at rest.
AIR_SPEED_SMOOTHING = 0.01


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
                        "spring constant with the steady film of 5 m/s and 0.28 N"),
        EffectParameter("tau_air", "s", 0.05, 1e-3, 2.0, "time constant of the air-film build-up"),
    )
    states = ("compliance",)
    reported = ("K_eff",)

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
    parameters = (EffectParameter("tau", "s", 0.005, 0.0, 0.05, "input delay"),)
    input_delay = "tau"
    reported = ("tau",)


class MeasurementDelay(LibraryEffect):
    """A pure delay tau of the measured tension only: ``T_meas(t) = T(t - tau)``; V is not delayed.

    Propagation of the tension along the tape path to the sensor, the sensor electronics and the
    logging. The V channel is the witness that tells it from `TransportDelay`, which delays both
    outputs (the structure-selection notes' table of look-alike effects).
    """

    name = "measurement_delay"
    description = "pure delay of the measured tension only (sensor path, electronics, logging); V not delayed"
    parameters = (EffectParameter("tau", "s", 0.002, 0.0, 0.05, "tension-measurement delay"),)
    output_delay = "tau"
    reported = ("tau",)


class SensorLag(LibraryEffect):
    """Strain-gauge amplifier bandwidth: ``dT_m/dt = (T - T_m)/tau`` and the output is T_m.

    The speed output and the plant are untouched. T_m starts at the true tension.
    """

    name = "sensor_lag"
    description = "first-order low-pass on the measured tension only (strain-gauge amplifier)"
    parameters = (EffectParameter("tau", "s", 0.005, 1e-4, 0.2, "tension-sensor time constant"),)
    states = ("T_measured",)
    reported = ("tau",)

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
    parameters = (EffectParameter("tau", "s", 0.001, 1e-5, 0.05, "amplifier time constant"),)
    states = ("torque1", "torque2")
    reported = ("tau",)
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
    parameters = (EffectParameter("C", "N m", 1.5e-3, 0.0, 0.05, "Coulomb friction torque per reel"),)
    reported = ("C",)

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
        EffectParameter("e1", "m", 5e-6, 0.0, 1e-3, "radius-modulation amplitude of reel 1"),
        EffectParameter("e2", "m", 0.0, 0.0, 1e-3, "radius-modulation amplitude of reel 2"),
        EffectParameter("phase1", "rad", 0.0, -2 * math.pi, 2 * math.pi, "angle of reel 1's high point"),
        EffectParameter("phase2", "rad", 0.0, -2 * math.pi, 2 * math.pi, "angle of reel 2's high point"),
    )
    reported = ("reel", "e")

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
    parameters = (EffectParameter("ratio", "-", 1.1, 0.5, 2.0, "Kt2/Kt1"),)
    reported = ("ratio",)
    order = 10  # acts on the command before an amplifier lag filters it

    def motor_torque(self, ctx: BuildContext) -> None:
        tau1, tau2 = ctx.motor_torque
        ctx.motor_torque = [tau1, ctx.param(self, "ratio") * tau2]


#: The library by name (read-only).
EFFECTS: Mapping[str, type[LibraryEffect]] = MappingProxyType({
    cls.name: cls for cls in (AirEntrainment, TransportDelay, MeasurementDelay, SensorLag, AmplifierLag, CoulombFriction,
                              ReelEccentricity, TorqueMismatch)
})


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
