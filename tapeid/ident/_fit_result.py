"""Fitted-parameter bookkeeping shared by the frequency- and time-domain fits.

`resolve_parameters` turns names such as ``"K"``, ``"tau"`` or ``"sensor_lag.tau"`` into the
entries of the parameter vector of one `TransportModel(effects)` (adding the effect a name needs),
with units, bounds and scaling. `FitResult` is the immutable outcome of a fit: values, standard
errors, covariance, cost, and all that is needed to rebuild the fitted model (plant table, effects
with their values, operating point); it writes and reads the JSON contract of
``tapeid identify --json`` / ``tapeid tune --plant``.
"""

from __future__ import annotations

__all__ = [
    "FitParameter",
    "FitResult",
    "PARAMETER_ALIASES",
    "TENSION_GAIN",
    "resolve_parameters",
    "response_mode",
    "tension_mode",
]

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import casadi as ca
import numpy as np

from tapeid.errors import ParameterError
from tapeid.frozen import readonly
from tapeid.model import (
    EFFECTS,
    NOMINAL_PARAMETERS,
    PARAMETER_SPECS,
    Effect,
    LinearModel,
    OperatingPoint,
    PlantModel,
    PlantParameters,
    TransportModel,
    make_effects,
    parameter_aliases,
    transfer_matrix,
)
from tapeid.model import display_name as _display_name
from tapeid.units import fixed, frequency, quantity_parts

#: The tension-sensor gain: a calibration scale on the measured T (not physics), dimensionless.
TENSION_GAIN = "T_gain"
#: Short names accepted for effect parameters (``"tau"`` for the input delay's): the registry's
#: (`tapeid.model.parameter_aliases`), and the tension gain of the frequency- and time-domain fits.
PARAMETER_ALIASES: Mapping[str, str] = MappingProxyType({**parameter_aliases(), "tension_gain": TENSION_GAIN})
#: Default bounds of a fitted nominal parameter: this factor either side of its start value.
NOMINAL_RANGE = 10.0


def display_name(key: str) -> str:
    """The name a result reports for parameter ``key`` (``"tau"`` for the input delay)."""
    return _display_name(key)


@dataclass(frozen=True)
class FitParameter:
    """One fitted parameter: its key in the model, unit, bounds [unit] and scale [unit]."""

    name: str
    key: str
    unit: str
    lower: float
    upper: float
    scale: float
    start: float
    is_delay: bool


def _effect_list(effects: Sequence[Effect | str]) -> list[Effect]:
    out = []
    for e in effects:
        if isinstance(e, str):
            out.extend(make_effects([e]))
        elif isinstance(e, Effect):
            out.append(e)
        else:
            raise ParameterError(f"effects: {e!r} is neither an effect name nor an Effect; valid names are "
                                 f"{', '.join(EFFECTS)}")
    return out


def resolve_parameters(parameters: Sequence[str], effects: Sequence[Effect | str], plant: PlantParameters,
                       effect_params: Mapping[str, float] | None = None,
                       bounds: Mapping[str, tuple[float, float]] | None = None,
                       start: Mapping[str, float] | None = None):
    """The model and fitted parameters for ``parameters``.

    Returns ``(model, fitted, p0, gain0)``: the `TransportModel` with ``effects`` plus any effect a
    fitted name needs, the list of `FitParameter`, the full numeric parameter vector at the start
    and the start tension gain.
    """
    if isinstance(parameters, str) or not parameters:
        raise ParameterError(f"parameters = {parameters!r}; expected a non-empty list of names such as "
                             "['K', 'D', 'tau']")
    effect_list = _effect_list(effects)
    keys = []
    for name in parameters:
        if not isinstance(name, str):
            raise ParameterError(f"parameter name {name!r} is not a string")
        key = PARAMETER_ALIASES.get(name, name)
        if key in keys:
            raise ParameterError(f"parameter {name!r} is listed twice")
        if "." in key:
            effect_name, _, local = key.partition(".")
            if effect_name not in EFFECTS and effect_name not in {e.name for e in effect_list}:
                raise ParameterError(f"parameter {name!r}: unknown effect {effect_name!r}; valid effects are "
                                     f"{', '.join(EFFECTS)}")
            if effect_name not in {e.name for e in effect_list}:
                effect_list.extend(make_effects([effect_name]))
        elif key not in NOMINAL_PARAMETERS and key != TENSION_GAIN:
            raise ParameterError(f"unknown parameter {name!r}; expected one of {', '.join(NOMINAL_PARAMETERS)}, "
                                 f"{TENSION_GAIN}, an alias ({', '.join(PARAMETER_ALIASES)}) "
                                 "or 'effect.param'")
        keys.append(key)
    model = TransportModel(effect_list)
    effect_params = dict(effect_params or {})
    for k in list(effect_params):
        if k in PARAMETER_ALIASES:
            effect_params[PARAMETER_ALIASES[k]] = effect_params.pop(k)
    gain0 = float(effect_params.pop(TENSION_GAIN, 1.0))
    start = {PARAMETER_ALIASES.get(k, k): v for k, v in dict(start or {}).items()}
    bounds = {PARAMETER_ALIASES.get(k, k): v for k, v in dict(bounds or {}).items()}
    for k in set(start) | set(bounds):
        if k not in keys:
            raise ParameterError(f"start/bounds given for {k!r}, which is not fitted; fitted: {keys}")
    for k in keys:
        if "." in k and k not in model.parameter_names:
            raise ParameterError(f"parameter {k!r}: the effect has no such parameter; this model has "
                                 f"{[n for n in model.parameter_names if '.' in n]}")
    for k, v in start.items():
        if "." in k:
            effect_params[k] = v
    p0 = model.parameter_vector(plant, effect_params)
    fitted = []
    for k in keys:
        if k == TENSION_GAIN:
            unit, lo, hi, v0 = "-", 0.2, 5.0, float(start.get(k, gain0))
        elif "." in k:
            q = next(q for e in model.effects for q in e.parameters if f"{e.name}.{q.name}" == k)
            unit, lo, hi, v0 = q.unit, q.lower, q.upper, float(p0[model.parameter_names.index(k)])
        else:
            spec = PARAMETER_SPECS[k]
            v0 = float(start.get(k, getattr(plant, k)))
            spec.check(v0, f"start of {k}")
            unit, lo, hi = spec.unit, max(v0 / NOMINAL_RANGE, spec.lower), min(v0 * NOMINAL_RANGE, spec.upper)
        if k in bounds:
            try:
                lo, hi = (float(b) for b in bounds[k])
            except (TypeError, ValueError):
                raise ParameterError(f"bounds[{k!r}] = {bounds[k]!r}; expected (lower, upper)") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ParameterError(f"bounds of {k!r} = ({lo!r}, {hi!r}) {unit}; expected finite lower < upper")
        if not (lo <= v0 <= hi):
            raise ParameterError(f"start of {k!r} = {v0!r} {unit} lies outside its bounds [{lo:g}, {hi:g}]")
        if k != TENSION_GAIN and k in NOMINAL_PARAMETERS:
            p0[model.parameter_names.index(k)] = v0
        scale = abs(v0) if v0 != 0 else max(abs(lo), abs(hi))
        fitted.append(FitParameter(display_name(k), k, unit, lo, hi, scale, v0,
                                   k == model.input_delay_parameter))
    if TENSION_GAIN in keys:
        gain0 = float(start.get(TENSION_GAIN, gain0))
    return model, fitted, p0, gain0


def symbolic_parameters(p0, gain0: float, fitted: Sequence[FitParameter], names: Sequence[str], theta, kind):
    """The model's parameter vector and the tension-sensor gain, with the fitted entries replaced by
    ``theta[i]`` (CasADi symbols of ``kind``, ``ca.SX`` or ``ca.MX``) and the others at ``p0``."""
    parts = [kind(float(v)) for v in p0]
    gain = kind(float(gain0))
    for i, q in enumerate(fitted):
        if q.key == TENSION_GAIN:
            gain = theta[i]
        else:
            parts[list(names).index(q.key)] = theta[i]
    return ca.vertcat(*parts), gain


@dataclass(frozen=True, eq=False)
class FitResult:
    """An immutable fitted model with its uncertainty.

    Attributes
    ----------
    names : tuple of str
        Fitted parameters (``"K"``, ``"D"``, ``"tau"`` = ``transport_delay.tau``, ``"effect.param"``,
        ``"T_gain"``).
    values, se : ndarray
        Estimates and standard errors from the Fisher information, in ``units``.
    units : tuple of str
    covariance : ndarray (n, n)
        Inverse Fisher information at the estimate (from the data's noise covariance).
    cost : float
        The ML cost at the optimum (frequency domain: sum over frequencies of r^H Cov^-1 r; time
        domain: half the weighted sum of squared output errors); ``2*cost`` is chi-square with
        ``dof`` degrees of freedom when the model is right.
    dof : int
        Number of real residuals minus the number of fitted parameters.
    status : str
        IPOPT's return status (only successful fits become results).
    plant : PlantParameters
        The plant table with the fitted nominal values.
    effect_params : mapping
        Every effect parameter of the model by ``"effect.param"`` (fitted ones at their estimate).
    effects : tuple of str
        Effect names of the model (library effects, default options).
    tension_gain : float
        Tension-sensor gain (1 unless fitted).
    operating_point : OperatingPoint
    method : str
        ``"frequency"`` or ``"time"``.
    hold : float or None
        Zero-order-hold period [s] of the sampled-data model the FRF was fitted with (None:
        continuous); see `frequency_response`. The sampled-data model is the exact one of
        `tapeid.model._sampled`.
    velocity_average : bool
        The V rows were modelled as encoder-differenced velocities (the mean over the previous
        sample; the dataset format's ``omega``), so that they carry the hold's average once more.
    se_fisher, se_runs : ndarray or None
        The standard error from the Fisher information and from the scatter between runs
        (delete-one-run jackknife; NaN where it could not be formed); ``se`` is the larger.
    at_bound : tuple of bool
        The estimate lies on a bound of its fit (its standard errors are then not meaningful).
    """

    names: tuple[str, ...]
    values: np.ndarray
    se: np.ndarray
    units: tuple[str, ...]
    covariance: np.ndarray
    cost: float
    dof: int
    status: str
    plant: PlantParameters
    effect_params: Mapping[str, float]
    effects: tuple[str, ...]
    tension_gain: float
    operating_point: OperatingPoint
    method: str = "frequency"
    hold: float | None = None
    velocity_average: bool = False
    se_fisher: np.ndarray | None = None
    se_runs: np.ndarray | None = None
    at_bound: tuple[bool, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "values", readonly(self.values))
        object.__setattr__(self, "se", readonly(self.se))
        object.__setattr__(self, "covariance", readonly(self.covariance))
        object.__setattr__(self, "effect_params", MappingProxyType(dict(self.effect_params)))
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "units", tuple(self.units))
        object.__setattr__(self, "effects", tuple(self.effects))
        for name in ("se_fisher", "se_runs"):
            v = getattr(self, name)
            object.__setattr__(self, name, readonly(self.se if v is None else v))
        object.__setattr__(self, "at_bound", tuple(bool(b) for b in self.at_bound) or (False,) * len(self.names))

    @property
    def params(self) -> dict[str, float]:
        """Estimates by name."""
        return dict(zip(self.names, self.values.tolist()))

    @property
    def standard_errors(self) -> dict[str, float]:
        """Standard errors by name."""
        return dict(zip(self.names, self.se.tolist()))

    def __getitem__(self, name: str) -> float:
        key = display_name(PARAMETER_ALIASES.get(name, name))
        if key not in self.names:
            raise ParameterError(f"{name!r} was not fitted; fitted parameters are {list(self.names)}")
        return float(self.values[self.names.index(key)])

    # ------------------------------------------------------------------ the fitted model
    def plant_model(self) -> PlantModel:
        """The fitted plant as a `PlantModel` (effects, values, sensor gain, measurement convention)."""
        return PlantModel(self.plant, self.effects, dict(self.effect_params), self.tension_gain,
                          self.operating_point, self.hold, self.velocity_average)

    def transport_model(self) -> TransportModel:
        """The `TransportModel` with this result's effects."""
        return self.plant_model().transport()

    def linear_model(self, r1: float | None = None, r2: float | None = None, speed: float | None = None,
                     tension: float | None = None) -> LinearModel:
        """The fitted model linearised at the given radii [m], speed [m/s], tension [N].

        Missing values take the fit's operating point. The tension-sensor gain scales the T row
        of C and D (`PlantModel.linear`).
        """
        op0 = self.operating_point
        op = OperatingPoint(op0.r1 if r1 is None else r1, op0.r2 if r2 is None else r2,
                            op0.speed if speed is None else speed, op0.tension if tension is None else tension)
        return self.plant_model().linear(op)

    def frequency_response(self, freqs_hz, sampled: bool = True) -> np.ndarray:
        """G (nf, 2, 2) of the fitted model as the fit compared it with the data, at ``freqs_hz`` [Hz].

        Not python-control's convention (rad/s in, (out, in, nf) out): `to_control` gives the
        python-control model with the same response.

        With ``sampled`` and a ``hold``, the exact sampled-data response of held inputs
        (`PlantModel.response`); otherwise the continuous G(j w) exp(-j w tau).
        """
        if sampled and self.hold:
            return self.plant_model().response(freqs_hz, sampled=True)
        return self.linear_model().response(freqs_hz)

    def to_control(self, dt: float | None = None, pade_order: int | None = None):
        """The fitted plant at its operating point as a python-control `StateSpace`, delays included.

        By default the exact discrete-time model at the fit's sample period (``hold``, or ``dt``):
        held inputs, the input and measurement delays as delay states, the encoder-differenced
        speeds (`PlantModel.to_control`). Its response at ``z = exp(j 2 pi f dt)`` equals
        `frequency_response` ``(f)`` to rounding. ``pade_order=N`` gives instead a continuous
        model with each delay replaced by its order-N Pade approximant, close to
        ``frequency_response(f, sampled=False)``. A fit to continuous data (``hold`` None) needs
        ``dt`` or ``pade_order``. On paper-fig4 it has 13 states, ``dt`` = 0.002 s
        (tests/test_repr.py).
        """
        return self.plant_model().to_control(dt=dt, pade_order=pade_order)

    # ------------------------------------------------------------------ what a person reads
    def parameter_lines(self) -> list[str]:
        """The parameter table: name, value, standard error and unit, in engineering units with the
        digits each error supports (`tapeid.units`)."""
        rows = [(n, *quantity_parts(v, s, u, b)) for n, v, s, u, b in
                zip(self.names, self.values, self.se, self.units, self.at_bound)]
        width = max([len("parameter")] + [len(r[0]) for r in rows]) + 2
        whole = max([len(r[1].split(".")[0]) for r in rows] + [5])
        err_whole = max([len(r[2].split(".")[0]) for r in rows] + [3])

        def aligned(text: str, left: int) -> str:  # on the decimal point
            head, dot, tail = text.partition(".")
            return head.rjust(left) + dot + tail

        cells = [(n, aligned(v, whole), aligned(e, err_whole) if e.startswith("±") else e, u) for n, v, e, u in rows]
        vw = max(len(c[1]) for c in cells)
        ew = max([len(c[2]) for c in cells] + [len("std. error")])
        lines = [f"  {'parameter':<{width}}{'value':<{vw}}  {'std. error':<{ew}}  unit"]
        lines += [f"  {n:<{width}}{v:<{vw}}  {e:<{ew}}  {u}".rstrip() for n, v, e, u in cells]
        return lines

    def summary(self) -> str:
        """The fit in a few lines: how it was fitted, the structure, the operating point, the
        parameter table with units and errors, the fit's chi-square figure and the tension mode."""
        how = ("time-domain output-error fit (Levenberg-Marquardt)" if self.method == "time"
               else "frequency-domain ML fit (IPOPT)")
        if self.hold:
            how += f" of the exact sampled-data model at {1 / self.hold:.4g} Hz"
        op = self.operating_point
        lines = [f"FitResult: {how}; solver: {self.status}",
                 f"  structure: {' + '.join(self.effects) or 'nominal (no effects)'}",
                 f"  operating point: r1 = {op.r1 * 1e3:.2f} mm, r2 = {op.r2 * 1e3:.2f} mm, {op.speed:g} m/s, "
                 f"{op.tension:g} N"]
        lines += self.parameter_lines()
        if self.dof > 0:
            lines.append(f"  2 cost/dof = {2 * self.cost / self.dof:.3g} (ML cost {fixed(self.cost, 1)} on {self.dof} "
                         "degrees of freedom; 1 when the model is right)")
        try:
            f_mode, lag = self.tension_mode()
            lines.append(f"  tension mode {frequency(f_mode)}, u1->T lags its 0.1 Hz phase by {lag:.1f}° there")
        except (ParameterError, ValueError, np.linalg.LinAlgError):  # a repr must not fail on a model it cannot trim
            lines.append("  tension mode: not computed (the model could not be evaluated)")
        lines.append("  .params, .standard_errors, .covariance; .to_control() (python-control), .to_json()")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return self.summary()

    def tension_mode(self, f_max: float = 250.0, channel: tuple[int, int] = (1, 0)) -> tuple[float, float]:
        """``(f_mode [Hz], phase lag [deg])`` of the fitted model at its operating point.

        The mode is the peak of ``|u1->T|`` (``channel`` = (output, input)) on a fine grid from
        0.1 Hz to ``f_max`` (and below Nyquist for a sampled fit); the lag is the unwrapped phase
        at 0.1 Hz minus that at the mode (positive = lag), as read off the paper's Fig. 4 (22 Hz,
        128 deg). For a fit to sampled data it is the sampled-data response, as the data show it
        (the hold's half-sample delay included), so that it compares with the measured FRF.
        """
        if self.hold:
            f_max = min(f_max, 0.499 / self.hold)
        return response_mode(lambda f: self.frequency_response(f)[:, channel[0], channel[1]], f_max)

    # ------------------------------------------------------------------ JSON contract
    def to_json(self) -> dict:
        """The JSON object of ``tapeid identify --json`` (without ``files``)."""
        f_mode, lag = self.tension_mode()
        effects: dict[str, dict[str, float]] = {name: {} for name in self.effects}
        for key, v in self.effect_params.items():
            e, _, q = key.partition(".")
            effects.setdefault(e, {})[q] = float(v)
        model = {"plant": self.plant.as_dict(), "effects": effects,
                 "operating_point": {"r1": self.operating_point.r1, "r2": self.operating_point.r2,
                                     "speed": self.operating_point.speed,
                                     "tension": self.operating_point.tension}}
        if self.tension_gain != 1.0 or TENSION_GAIN in self.names:
            model["tension_gain"] = float(self.tension_gain)
        def number(x):
            return float(x) if np.isfinite(x) else None

        def param(v, s, sf, sr, u, b):
            doc = {"value": number(v), "se": number(s), "se_fisher": number(sf), "se_runs": number(sr), "unit": u,
                   "at_bound": bool(b)}
            if not np.isfinite(s):
                # an infinite standard error: the data carry no information in this direction
                doc["se_reason"] = ("not identifiable from these data: the Fisher information is singular in this "
                                    "parameter's direction (the error is unbounded)")
            if not np.isfinite(sr):
                doc["se_runs_reason"] = "no scatter between runs or windows to measure (a single realisation)"
            return doc

        return {
            "params": {n: param(v, s, sf, sr, u, b)
                       for n, v, s, sf, sr, u, b in zip(self.names, self.values, self.se, self.se_fisher,
                                                        self.se_runs, self.units, self.at_bound)},
            "tension_mode_hz": float(f_mode),
            "phase_lag_at_mode_deg": float(lag),
            "cost": float(self.cost),
            "dof": int(self.dof),
            "solver_status": self.status,
            "method": self.method,
            # an entry that cannot be computed (an unidentifiable direction) is null: see the params' se_reason
            "covariance": [[number(c) for c in row] for row in np.asarray(self.covariance, float)],
            "hold": self.hold,
            "velocity_average": bool(self.velocity_average),
            "sampling": "exact" if self.hold else "continuous",
            "model": model,
        }

    @classmethod
    def from_json(cls, doc: Mapping) -> FitResult:
        """Rebuild a result from `to_json` output (``covariance`` optional: diag(se^2) if absent)."""
        try:
            params = doc["params"]
            model = doc["model"]
            plant = PlantParameters.from_table(model["plant"], source="fit JSON model.plant")
            opd = model["operating_point"]
            op = OperatingPoint(float(opd["r1"]), float(opd["r2"]), float(opd["speed"]), float(opd["tension"]))
            names = tuple(params)
            values = [float(params[n]["value"]) for n in names]
            se = [math.inf if params[n]["se"] is None else float(params[n]["se"]) for n in names]
            se_fisher = [float(params[n].get("se_fisher") or s) for n, s in zip(names, se)]
            se_runs = [math.nan if params[n].get("se_runs") is None else float(params[n]["se_runs"]) for n in names]
            at_bound = tuple(bool(params[n].get("at_bound", False)) for n in names)
            units = tuple(str(params[n]["unit"]) for n in names)
            effects = tuple(model.get("effects", {}))
            effect_params = {f"{e}.{q}": float(v) for e, qs in model.get("effects", {}).items() for q, v in qs.items()}
            cov = np.asarray(doc.get("covariance", np.diag(np.square(se))), dtype=float)
            status = str(doc["solver_status"])
            cost = float(doc["cost"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"not a tapeid fit JSON object: {exc!r} (expected keys params, model.plant, "
                                 "model.effects, model.operating_point, cost, solver_status)") from None
        unknown = [e for e in effects if e not in EFFECTS]
        if unknown:
            raise ParameterError(f"fit JSON: unknown effect(s) {unknown}; valid effects are {', '.join(EFFECTS)}")
        TransportModel(make_effects(effects)).parameter_vector(plant, effect_params)  # validates ranges
        return cls(names, np.asarray(values), np.asarray(se), units, cov, cost, int(doc.get("dof", 0)), status,
                   plant, effect_params, effects, float(model.get("tension_gain", 1.0)), op,
                   str(doc.get("method", "frequency")),
                   None if doc.get("hold") is None else float(doc["hold"]),
                   bool(doc.get("velocity_average", False)), np.asarray(se_fisher), np.asarray(se_runs), at_bound)


def response_mode(response, f_max: float, f_low: float = 0.1) -> tuple[float, float]:
    """Peak frequency [Hz] of ``|response(f)|`` above ``f_low`` and the phase lag [deg] there relative to ``f_low``."""
    f = np.geomspace(f_low, f_max, 4000)
    g = response(f)
    k = int(np.argmax(np.abs(g)))
    fine = np.linspace(f[max(k - 1, 0)], f[min(k + 1, len(f) - 1)], 400)
    gk = response(fine)
    j = int(np.argmax(np.abs(gk)))
    phase = np.unwrap(np.angle(np.concatenate([g[:k + 1], gk[j:j + 1]])))
    return float(fine[j]), float(np.degrees(phase[0] - phase[-1]))


def tension_mode(lin: LinearModel, f_max: float = 250.0, f_low: float = 1.0) -> tuple[float, float]:
    """Peak frequency [Hz] of ``|u1->T|`` of ``lin`` above ``f_low`` and the phase lag [deg] there relative to ``f_low``."""
    return response_mode(lambda f: transfer_matrix(lin.A, lin.B, lin.C, lin.D, f, lin.delay)[:, 1, 0], f_max, f_low)
