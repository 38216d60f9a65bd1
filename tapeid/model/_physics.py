"""The one symbolic model of the two-reel transport (paper section II-B, eqs. (1)-(11)).

Everything in tapeid (simulation, linearisation, fitting, tuning, diagnosis) is built from the
CasADi `Function` objects of one `TransportModel`. The physics is written here and nowhere else.

State (nominal): tape stretch ``S`` [m], reel radii ``r1``, ``r2`` [m], reel angular velocities
``omega1``, ``omega2`` [rad/s], reel angles ``theta1``, ``theta2`` [rad]. Inputs: amplifier
commands ``u1``, ``u2`` [V]. Outputs: tape speed ``V`` [m/s] (eq. 10) and measured tension
``T`` [N] (eq. 9, with the hard nonlinearity ``T = max(0, K S + D dS/dt)``: the tape carries no
compression and goes slack).

The paper writes the state with T instead of S; we integrate S because T is not a state on the
slack branch of eq. (9), and recover the paper's coordinates exactly in `tapeid.model._linearize`.

Unmodelled effects (``shared/spec/diagnosis.md``) are `Effect` objects handed to the
constructor: each may add states and parameters, rewrite one stage of the physics (the motor
torque, the friction, the contact radius, the spring constant, the tension measurement), give
the derivatives of its states (which may read the true tension) or add an input delay. They
extend this one model; they never copy it.
"""

from __future__ import annotations

__all__ = [
    "EVIDENCE",
    "FREQUENCY_RESPONSE",
    "INPUT_NAMES",
    "LINES",
    "NOMINAL_PARAMETERS",
    "OUTPUT_NAMES",
    "STATE_NAMES",
    "STEADY_INPUTS",
    "TIME_DOMAIN",
    "BuildContext",
    "Effect",
    "EffectParameter",
    "TransportModel",
]

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import casadi as ca
import numpy as np

from tapeid.errors import ParameterError
from tapeid.model._parameters import PlantParameters

STATE_NAMES: tuple[str, ...] = ("S", "r1", "r2", "omega1", "omega2", "theta1", "theta2")
INPUT_NAMES: tuple[str, ...] = ("u1", "u2")
OUTPUT_NAMES: tuple[str, ...] = ("V", "T")
OUTPUT_UNITS: tuple[str, ...] = ("m/s", "N")
#: Parameters of the nominal model, in the order of the CasADi parameter vector.
NOMINAL_PARAMETERS: tuple[str, ...] = ("K", "D", "J_m", "Kt", "beta", "thickness", "density", "width", "r_inner")


#: The kinds of evidence a dataset offers (the dataset assessment's uses of a run): the measured
#: frequency response of noise-injection or multisine runs, the time-domain replay of logged
#: runs, the mean inputs of constant-speed runs, the once-per-revolution tension lines.
FREQUENCY_RESPONSE = "frequency_response"
TIME_DOMAIN = "time_domain"
STEADY_INPUTS = "steady_inputs"
LINES = "lines"
EVIDENCE: tuple[str, ...] = (FREQUENCY_RESPONSE, TIME_DOMAIN, STEADY_INPUTS, LINES)


@dataclass(frozen=True)
class EffectParameter:
    """One parameter of an effect: what every consumer needs to know about it, in one place.

    The first six fields are the physics (name, unit, default, the physical range the library
    accepts, description). The others say how the fits and the diagnosis treat it; the engine's
    slots, the selection's candidates, the logs fit's tables, the diagnosis's tables, the lab's
    options and the blind check are derived from them (`tapeid.model._effects`).

    Attributes
    ----------
    neutral : float or None
        The value at which the effect is absent (a delay 0, a ratio 1; a lag a time constant too
        short to matter, which may lie below the library's range). None: no such value (a phase).
    fit_lower, fit_upper : float or None
        Bounds of a fit, when narrower (or, for a lag's neutral, wider) than the library's range;
        None: the range. `fit_bounds` gives the pair.
    scale : float or None
        Typical magnitude, for the scaled decision variables (None: the default's magnitude).
    resolution : float
        The smallest distance from ``neutral`` a fit reports as the effect being there.
    evidence : tuple of str
        The kinds of evidence (`EVIDENCE`) that can see this parameter.
    multimodal : bool
        Its cost has several local minima (a delay's phase wraps every 1/f): a fit screens starts.
    starts : tuple of float
        Extra starts of a new fit of it besides ``neutral`` (a lag's typical value).
    seen_as : str or None
        The nominal parameter the small-signal response sees it as (air entrainment's K_eff is the
        spring constant K at the operating point); None: it is a slot of its own.
    probe : float or None
        The value at which the time-domain fit probes its sensitivity (a lag's is 0 at 0).
    identifiable : float or None
        The Cramer-Rao bound below which the time-domain fit calls it identifiable, absolute in
        its unit (None: 10 % of its value).
    held : float or None
        The value the fits hold it at when they do not fit it (None: the default).
    aliases : tuple of str
        Short names accepted for ``"effect.param"`` (``"tau"`` for the input delay); the first is
        the name a fit reports it by when ``display`` is set.
    display : bool
        A fit reports it by its first alias rather than ``"effect.param"``.
    absent : str
        The effect at its neutral value, in words ("no input delay").
    hint : str
        What the diagnosis says about what the data can and cannot tell of it.
    """

    name: str
    unit: str
    default: float
    lower: float
    upper: float
    description: str
    neutral: float | None = None
    fit_lower: float | None = None
    fit_upper: float | None = None
    scale: float | None = None
    resolution: float = 0.0
    evidence: tuple[str, ...] = ()
    multimodal: bool = False
    starts: tuple[float, ...] = ()
    seen_as: str | None = None
    probe: float | None = None
    identifiable: float | None = None
    held: float | None = None
    aliases: tuple[str, ...] = ()
    display: bool = False
    absent: str = ""
    hint: str = ""

    def __post_init__(self):
        unknown = [e for e in self.evidence if e not in EVIDENCE]
        if unknown:
            raise ParameterError(f"effect parameter '{self.name}': unknown evidence {unknown}; valid are "
                                 f"{', '.join(EVIDENCE)}")
        lo, hi = self.fit_bounds
        if not (lo < hi):
            raise ParameterError(f"effect parameter '{self.name}': fit bounds ({lo!r}, {hi!r}); expected lower < upper")

    @property
    def fit_bounds(self) -> tuple[float, float]:
        """``(lower, upper)`` of a fit (`fit_lower`/`fit_upper`, else the library's range)."""
        return (self.lower if self.fit_lower is None else self.fit_lower,
                self.upper if self.fit_upper is None else self.fit_upper)

    @property
    def typical(self) -> float:
        """`scale`, else the default's magnitude (1 for a default of 0)."""
        if self.scale is not None:
            return float(self.scale)
        return abs(self.default) if self.default != 0 else 1.0

    @property
    def reference(self) -> float:
        """A value at which the effect is present but small: ``neutral`` when the library's range
        holds it, else the typical magnitude (a lag's neutral lies below its range)."""
        if self.neutral is not None and self.lower <= self.neutral <= self.upper:
            return float(self.neutral)
        return self.typical

    def seen_by(self, evidence: str) -> bool:
        return evidence in self.evidence


@dataclass
class BuildContext:
    """Symbolic stages of the physics, handed to each effect in turn while the model is built.

    Effects read the symbols (``state``, ``u``, ``p``) and replace the stage expressions. This is
    mutable only during `TransportModel.__init__`; the finished model is immutable.
    """

    state: dict[str, ca.SX]
    u: ca.SX
    p: dict[str, ca.SX]
    motor_torque: list[ca.SX]
    friction_torque: list[ca.SX]
    contact_radius: list[ca.SX]
    spring_constant: ca.SX
    tension: ca.SX | None = None
    measured_tension: ca.SX | None = None
    #: the sensor's reading of the true tension in steady state: a lag passes it unchanged and a
    #: delay does not delay a constant, so only a static error of the sensor (``sensor_gain``)
    #: rewrites it, together with ``measured_tension``
    steady_reading: ca.SX | None = None
    extra_rhs: dict[str, ca.SX] = field(default_factory=dict)

    def param(self, effect: Effect, name: str) -> ca.SX:
        """The symbol of parameter ``name`` of ``effect``."""
        return self.p[f"{effect.name}.{name}"]


class Effect:
    """Base class of an optional extension of the transport model.

    Subclasses set the class attributes and override the hooks they need. Hooks run in this
    order: `motor_torque`, `friction_torque`, `contact_radius`, `spring_constant`,
    `measured_tension`, `state_derivatives`; each may also register derivatives of its own states
    in ``ctx.extra_rhs``. Within a stage the effects run in their canonical order (``order``,
    then ``name``), so a model does not depend on the order the effects were listed in and two
    effects on one stage compose in a fixed way. An effect with ``input_delay`` set delays both
    plant inputs by the value of that parameter (simulated exactly on the zero-order-hold input,
    and as ``exp(-s tau)`` in the linearisation); one with ``output_delay`` set delays the
    measured tension only (V is not delayed) by the value of that parameter.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    parameters: ClassVar[tuple[EffectParameter, ...]] = ()
    states: ClassVar[tuple[str, ...]] = ()
    input_delay: ClassVar[str | None] = None
    output_delay: ClassVar[str | None] = None
    #: Rank in the canonical order (lower runs first within a stage; ties broken by name).
    order: ClassVar[int] = 100

    def motor_torque(self, ctx: BuildContext) -> None:
        """Rewrite ``ctx.motor_torque`` (default: ``Kt*u_i``)."""

    def friction_torque(self, ctx: BuildContext) -> None:
        """Rewrite ``ctx.friction_torque`` (default: ``beta*omega_i``)."""

    def contact_radius(self, ctx: BuildContext) -> None:
        """Rewrite ``ctx.contact_radius``, the lever arm at which the tape leaves each reel."""

    def spring_constant(self, ctx: BuildContext) -> None:
        """Rewrite ``ctx.spring_constant`` (default: K)."""

    def measured_tension(self, ctx: BuildContext) -> None:
        """Rewrite ``ctx.measured_tension`` (default: the true tension)."""

    def state_derivatives(self, ctx: BuildContext) -> None:
        """Register state derivatives that need the true tension (``ctx.tension`` is set here)."""

    def initial_states(self, values: Mapping[str, float], params: Mapping[str, float]) -> dict[str, float]:
        """Initial values of this effect's states.

        Parameters
        ----------
        values : mapping
            The nominal states by name, the speed ``"V"`` [m/s] of eq. (10) and the true tension
            ``"T"`` [N] of eq. (9) (evaluated with every effect state at zero).
        params : mapping
            The parameter values by name (nominal names and ``"effect.param"``).
        """
        return {s: 0.0 for s in self.states}


class TransportModel:
    """The nonlinear reel/tape dynamics as CasADi functions, built once.

    Parameters
    ----------
    effects : sequence of Effect, optional
        Extensions of the nominal physics. They are put in canonical order (``Effect.order``,
        then name), which also orders their states and parameters; the given order is irrelevant.

    Attributes
    ----------
    state_names, input_names, output_names : tuple of str
    parameter_names : tuple of str
        Order of the parameter vector ``p``: the nominal parameters, then ``effect.param``.
    ode : casadi.Function
        ``(x, u, p) -> xdot``, the state equations (1), (2), (6), (7), (8) and the effects'.
    output : casadi.Function
        ``(x, u, p) -> y = [V, T_measured]``.
    tension : casadi.Function
        ``(x, u, p) -> T``, the true tape tension of eq. (9) (before any sensor effect).
    reading : casadi.Function
        ``(x, u, p) -> T_reading``, the sensor's reading of that tension in steady state (the
        true tension but for a static sensor error): what a loop that holds the reading holds.
    reel_inertia : casadi.Function
        ``(r, p) -> J(r)`` of eq. (3) [kg m^2].
    """

    def __init__(self, effects: Sequence[Effect] = ()):
        effects = sorted(effects, key=lambda e: (e.order, e.name))
        names = [e.name for e in effects]
        if len(set(names)) != len(names):
            raise ParameterError(f"each effect may be added once; got {names}")
        self.effects: tuple[Effect, ...] = tuple(effects)
        self.state_names = STATE_NAMES + tuple(f"{e.name}.{s}" for e in effects for s in e.states)
        self.input_names = INPUT_NAMES
        self.output_names = OUTPUT_NAMES
        self.output_units = OUTPUT_UNITS
        self.parameter_names = NOMINAL_PARAMETERS + tuple(
            f"{e.name}.{q.name}" for e in effects for q in e.parameters
        )
        delays = [e for e in effects if e.input_delay]
        if len(delays) > 1:
            raise ParameterError("only one input-delay effect may be added")
        self.input_delay_parameter = f"{delays[0].name}.{delays[0].input_delay}" if delays else None
        delays = [e for e in effects if e.output_delay]
        if len(delays) > 1:
            raise ParameterError("only one measurement-delay effect may be added")
        self.output_delay_parameter = f"{delays[0].name}.{delays[0].output_delay}" if delays else None

        x = ca.SX.sym("x", len(self.state_names))
        u = ca.SX.sym("u", 2)
        p = ca.SX.sym("p", len(self.parameter_names))
        xs = {n: x[i] for i, n in enumerate(self.state_names)}
        ps = {n: p[i] for i, n in enumerate(self.parameter_names)}
        S, r1, r2, w1, w2 = (xs[n] for n in ("S", "r1", "r2", "omega1", "omega2"))
        K, D, J_m, Kt, beta, eps, rho, width, r_i = (ps[n] for n in NOMINAL_PARAMETERS)

        ctx = BuildContext(
            state=xs, u=u, p=ps,
            motor_torque=[Kt * u[0], Kt * u[1]],
            friction_torque=[beta * w1, beta * w2],
            contact_radius=[r1, r2],
            spring_constant=K,
        )
        for stage in ("motor_torque", "friction_torque", "contact_radius", "spring_constant"):
            for e in effects:
                getattr(e, stage)(ctx)

        K_J = rho * width * math.pi / 2.0  # K_J = t_rho t_w pi / 2, below eq. (3)
        r_sym = ca.SX.sym("r")
        J_of_r = J_m + K_J * (r_sym**4 - r_i**4)  # eq. (3)
        self.reel_inertia = ca.Function("reel_inertia", [r_sym, p], [J_of_r], ["r", "p"], ["J"])
        J1 = J_m + K_J * (r1**4 - r_i**4)
        J2 = J_m + K_J * (r2**4 - r_i**4)

        rc1, rc2 = ctx.contact_radius
        dS = rc2 * w2 - rc1 * w1  # eq. (8) differentiated: wound-on minus paid-out tape
        # eq. (9) with the hard nonlinearity: the tape goes slack instead of pushing.
        T = ca.fmax(0.0, ctx.spring_constant * S + D * dS)
        ctx.tension = T
        ctx.measured_tension = T
        ctx.steady_reading = T
        for e in effects:
            e.measured_tension(ctx)
        for e in effects:
            e.state_derivatives(ctx)

        dr1 = -eps * w1 / (2 * math.pi)  # eq. (1)
        dr2 = eps * w2 / (2 * math.pi)  # eq. (2)
        tau1, tau2 = ctx.motor_torque
        f1, f2 = ctx.friction_torque
        # eqs. (6), (7): the last term is -dJ/dt * omega from the changing pack, eq. (3) differentiated.
        dw1 = (tau1 - f1 + T * rc1 + 4 * eps * K_J * r1**3 * w1**2 / (2 * math.pi)) / J1
        dw2 = (tau2 - f2 - T * rc2 - 4 * eps * K_J * r2**3 * w2**2 / (2 * math.pi)) / J2
        rhs = [dS, dr1, dr2, dw1, dw2, w1, w2]
        for e in effects:
            for s in e.states:
                key = f"{e.name}.{s}"
                if key not in ctx.extra_rhs:
                    raise ParameterError(f"effect '{e.name}' declares state '{s}' but gives no derivative")
                rhs.append(ctx.extra_rhs[key])
        V = (r1 * w1 + r2 * w2) / 2  # eq. (10)

        self.ode = ca.Function("ode", [x, u, p], [ca.vertcat(*rhs)], ["x", "u", "p"], ["xdot"])
        self.output = ca.Function("output", [x, u, p], [ca.vertcat(V, ctx.measured_tension)], ["x", "u", "p"], ["y"])
        self.tension = ca.Function("tension", [x, u, p], [T], ["x", "u", "p"], ["T"])
        self.reading = ca.Function("reading", [x, u, p], [ctx.steady_reading], ["x", "u", "p"], ["T_reading"])

    # ------------------------------------------------------------------ parameter vectors
    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def effect(self, name: str) -> Effect:
        """The effect called ``name`` in this model."""
        for e in self.effects:
            if e.name == name:
                return e
        raise ParameterError(f"this model has no effect '{name}'; it has {[e.name for e in self.effects] or 'none'}")

    def parameter_vector(
        self, plant: PlantParameters, effect_params: Mapping[str, float] | None = None
    ) -> np.ndarray:
        """The numeric ``p`` for this model.

        Parameters
        ----------
        plant : PlantParameters
            Nominal physics.
        effect_params : mapping, optional
            Values by ``"effect.param"`` name; missing ones take the effect's default. Each is
            checked against the effect's physical range.
        """
        effect_params = dict(effect_params or {})
        known = set(self.parameter_names[len(NOMINAL_PARAMETERS):])
        unknown = sorted(set(effect_params) - known)
        if unknown:
            raise ParameterError(
                f"unknown effect parameter(s) {unknown}; this model has {sorted(known) or 'none'}"
            )
        values = [getattr(plant, n) for n in NOMINAL_PARAMETERS]
        for e in self.effects:
            for q in e.parameters:
                key = f"{e.name}.{q.name}"
                v = effect_params.get(key, q.default)
                if (isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v)
                        or not (q.lower <= v <= q.upper)):
                    raise ParameterError(
                        f"effect '{e.name}': parameter '{q.name}' = {v!r} is outside its range "
                        f"[{q.lower:g}, {q.upper:g}] {q.unit} ({q.description})"
                    )
                values.append(float(v))
        return np.asarray(values, dtype=float)

    def input_delay(self, p: np.ndarray) -> float:
        """The input delay [s] in parameter vector ``p`` (0 when the model has none)."""
        if self.input_delay_parameter is None:
            return 0.0
        return float(p[self.parameter_names.index(self.input_delay_parameter)])

    def output_delay(self, p: np.ndarray) -> float:
        """The delay [s] of the measured tension in parameter vector ``p`` (0 when the model has none)."""
        if self.output_delay_parameter is None:
            return 0.0
        return float(p[self.parameter_names.index(self.output_delay_parameter)])

    def initial_state(self, plant: PlantParameters, r1: float, r2: float, omega1: float = 0.0,
                      omega2: float = 0.0, stretch: float = 0.0,
                      effect_params: Mapping[str, float] | None = None) -> np.ndarray:
        """A state vector with the given radii [m], angular velocities [rad/s] and stretch [m].

        The effects' states come from `Effect.initial_states`, given the true tension of this
        state and the parameter values (``effect_params`` as in `parameter_vector`).
        """
        plant.check_radius("r1", r1, "initial state")
        plant.check_radius("r2", r2, "initial state")
        nominal = {"S": stretch, "r1": r1, "r2": r2, "omega1": omega1, "omega2": omega2,
                   "theta1": 0.0, "theta2": 0.0}
        x = [nominal[n] for n in STATE_NAMES]
        p = self.parameter_vector(plant, effect_params)
        x_zero = np.concatenate([x, np.zeros(self.n_states - len(x))])
        values = dict(nominal, V=(r1 * omega1 + r2 * omega2) / 2,  # eq. (10)
                      T=float(self.tension(x_zero, np.zeros(2), p)))
        params = dict(zip(self.parameter_names, p.tolist()))
        for e in self.effects:
            init = e.initial_states(values, params)
            x.extend(init[s] for s in e.states)
        return np.asarray(x, dtype=float)
