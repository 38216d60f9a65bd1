"""The plant set a tuning run designs for: the fitted plant at several reel radii, sampled at 500 Hz.

Each member is the fitted model (``tapeid identify --json``, rebuilt by `FitResult.from_json`)
linearised at one pair of radii by the one CasADi model, with the radius-dependent decoupling
matrix De of eq. (19) at its input, so that its 2x2 transfer matrix is D(s) = G(s) De of eq. (21)
from [v_i, t_i] [V] to [V [m/s], T_measured [N]].

The radii and reel angles are frozen (the quasi-steady linearisation of section II-C: they
drift by one tape thickness per revolution); the remaining states are the stretch, the reel
speeds and the effects' states. The controller runs at sample period T behind a zero-order hold,
so the plant the compensator sees is the exact ZOH sample of ``G(s) exp(-s tau)``: with
``tau = n T + e`` (0 <= e < T)

    x[k+1] = Phi x[k] + Gamma1 u[k-n] + Gamma0 u[k-n-1],
    Phi = exp(A T), Gamma1 = int_0^{T-e} exp(A s) ds B, Gamma0 = exp(A (T-e)) int_0^e exp(A s) ds B,

whose frequency response at z = exp(j w T) includes the hold and the fractional delay exactly. The
sampling and the delay line are `tapeid.model.zoh_sample` and `delay_line_state_space`
(whose Gamma0, Gamma1 are this module's Gamma1, Gamma0), shared with the control module.
"""

from __future__ import annotations

__all__ = [
    "PlantSet",
    "RadiusPlant",
    "build_plant_set",
    "load_fit",
    "radii_for",
]

import math
import os
from dataclasses import dataclass, field, replace

import numpy as np

from tapeid.control import frozen_state_space
from tapeid.errors import ParameterError
from tapeid.files import read_json_object
from tapeid.ident import FitResult
from tapeid.model import LinearModel, decoupling_matrix, delay_line_state_space, sampled_frequency_response, zoh_sample


@dataclass(frozen=True)
class RadiusPlant:
    """The decoupled, sampled plant D(z) = P_zoh(z) De at one pair of radii.

    Attributes
    ----------
    label : str
        Name of the radius case (e.g. ``"reel 1 empty"``).
    r1, r2 : float
        Reel radii [m].
    T : float
        Sample period [s].
    Phi, Gamma1, Gamma0 : ndarray
        The ZOH sample of the continuous plant with fractional delay (module docstring); the
        Gammas are already multiplied by De.
    C : ndarray
        Output matrix, rows [V [m/s], T_measured [N]].
    n_delay : int
        Whole samples of input delay.
    De : ndarray
        Decoupling matrix of eq. (19) at (r1, r2).
    delay : float
        Fitted input delay tau [s].
    continuous : LinearModel
        The linearisation it was sampled from (frozen radii not removed).
    case : str
        Operating case (`tapeid.tune.PlantCase`; "" the nominal: the fit, the design's gains).
    velocity_gain, tension_gain : float
        Factors on the loop gains in this case (the design's schedule).
    goals : mapping loop -> LoopGoals, or None
        Goals of this case (None: the spec's).
    objective : bool
        The case's tension crossover is maximised (bounded below by w_c).
    """

    label: str
    r1: float
    r2: float
    T: float
    Phi: np.ndarray
    Gamma1: np.ndarray
    Gamma0: np.ndarray
    C: np.ndarray
    n_delay: int
    De: np.ndarray
    delay: float
    continuous: LinearModel
    case: str = ""
    velocity_gain: float = 1.0
    tension_gain: float = 1.0
    goals: object = None
    objective: bool = True

    @property
    def name(self) -> str:
        """``radius`` or ``radius / case``."""
        return self.label if not self.case else f"{self.label} / {self.case}"

    def frequency_response(self, w_rad_s) -> np.ndarray:
        """D(e^{j w T}), shape (nw, 2 outputs [V, T], 2 inputs [v_i, t_i])."""
        w = np.atleast_1d(np.asarray(w_rad_s, dtype=float))
        return sampled_frequency_response(self.Phi, self.Gamma1, self.Gamma0, self.C, np.zeros((2, 2)), self.n_delay,
                                          self.n_delay, self.T, w)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Discrete (A, B, C, D) from [v_i, t_i] to [V, T_measured], delay line as states
        (`tapeid.model.delay_line_state_space`)."""
        return delay_line_state_space(self.Phi, self.Gamma1, self.Gamma0, self.C, np.zeros((2, 2)), self.n_delay)


@dataclass(frozen=True)
class PlantSet:
    """All radius cases of a tuning run, from one fit."""

    plants: tuple[RadiusPlant, ...]
    fit: FitResult
    source: str
    #: memo of `responses` (the same fine grid serves every verification of a run)
    _memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def responses(self, w_rad_s: np.ndarray) -> tuple[np.ndarray, ...]:
        """Every member's `RadiusPlant.frequency_response` on ``w_rad_s`` (computed once per grid)."""
        w = np.asarray(w_rad_s, float)
        key = (w.size, float(w[0]), float(w[-1]), float(w.sum()))
        if key not in self._memo:
            if len(self._memo) >= 3:  # a few grids at a time: the memo of a fine grid is a few MB
                self._memo.clear()
            self._memo[key] = tuple(p.frequency_response(w) for p in self.plants)
        return self._memo[key]

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.plants)

    @property
    def nominal(self) -> tuple[RadiusPlant, ...]:
        """The members of the nominal case (the fit at the design's gains)."""
        return tuple(p for p in self.plants if not p.case)


def sample_plant(lin: LinearModel, De: np.ndarray, T: float, label: str) -> RadiusPlant:
    """The ZOH sample (with the fitted fractional delay) of ``lin`` at period ``T`` [s], De at its
    input (`tapeid.model.zoh_sample`: sampling is linear in B, so Gamma(B De) = Gamma(B) De)."""
    A, B, C, D = frozen_state_space(lin)
    if np.any(D):
        raise ParameterError("the fitted model has a direct feedthrough D != 0; the tuner expects a strictly proper plant")
    if lin.output_delay:
        raise ParameterError(f"the fitted model has a measurement delay of {lin.output_delay * 1e3:.3g} ms on the tension; "
                             "the tuner's loops model delays at the plant input only, so its margins would be wrong: "
                             "refit with --fit K,D,tau,... without measurement_delay (an input delay of the same size "
                             "is the conservative stand-in for the tension loop)")
    Phi, G_now, G_prev, n_delay, _ = zoh_sample(A, B @ De, T, float(lin.delay))
    op = lin.operating_point
    return RadiusPlant(label, op.r1, op.r2, T, Phi, G_now, G_prev, C, n_delay, De, lin.delay, lin)


def load_fit(path: str | os.PathLike) -> FitResult:
    """The fit of ``tapeid identify --json`` in file ``path`` (`ParameterError` if unreadable)."""
    what = "fit (the output of 'tapeid identify --json')"
    doc = read_json_object(path, what, ParameterError, label=f"--plant {path}")
    missing = [k for k in ("params", "model", "cost", "solver_status") if k not in doc]
    model = doc.get("model")
    if not missing and isinstance(model, dict):
        missing = [f"model.{k}" for k in ("plant", "operating_point") if k not in model]
    elif not missing:
        missing = ["model (a table)"]
    if missing:
        raise ParameterError(f"--plant {path}: not a {what}: missing {', '.join(missing)}; expected the JSON "
                             f"object with params, model.plant, model.operating_point, cost, solver_status")
    try:
        return FitResult.from_json(doc)
    except ParameterError as exc:
        raise ParameterError(f"--plant {path}: {exc}") from None


def radii_for(position: str, fit: FitResult) -> tuple[float, float]:
    """Radii [m] for ``"empty"``, ``"mid"`` or ``"full"`` (reel 1), keeping the fit's tape length.

    The tape area on both reels is constant: ``r1^2 + r2^2`` equals its value at the fit's
    operating point (eq. (3)'s packs, thickness-independent).
    """
    op, pl = fit.operating_point, fit.plant
    total = op.r1**2 + op.r2**2
    other = total - pl.r_inner**2
    if other <= pl.r_inner**2 or other > pl.r_outer**2 * (1 + 1e-9):
        raise ParameterError(f"plant: the fit's radii ({op.r1 * 1e3:g}, {op.r2 * 1e3:g}) mm leave "
                             f"{math.sqrt(max(other, 0)) * 1e3:.4g} mm on the full reel, outside "
                             f"[r_inner, r_outer] = [{pl.r_inner * 1e3:g}, {pl.r_outer * 1e3:g}] mm")
    full = min(math.sqrt(other), pl.r_outer)
    if position == "empty":
        return pl.r_inner, full
    if position == "full":
        return full, pl.r_inner
    if position == "mid":
        r = math.sqrt(total / 2)
        return r, r
    raise ParameterError(f"plant.radius.position = {position!r}; expected 'empty', 'mid' or 'full'")


def build_plant_set(fit: FitResult, cases, T: float, source: str = "<fit>",
                    speed: float | None = None, tension: float | None = None, operating_cases=()) -> PlantSet:
    """Linearise and sample ``fit`` at every radius case.

    Parameters
    ----------
    fit : FitResult
    cases : sequence of (label, r1 [m], r2 [m])
    T : float
        Controller sample period [s].
    speed, tension : float, optional
        Operating speed [m/s] and tension [N]; default the fit's.
    operating_cases : sequence of `tapeid.tune.PlantCase`
        Further cases, each at every radius, after the nominal ones.
    """
    model = fit.transport_model()
    plants = []
    for oc in operating_cases:
        bad = sorted(set(oc.plant) - set(fit.plant.as_dict()))
        if bad:
            raise ParameterError(f"[[plant.case]] '{oc.label}'.plant: unknown plant parameter(s) {bad}; "
                                 f"valid: {sorted(fit.plant.as_dict())}")
    for label, r1, r2 in cases:
        for name, r in (("r1", r1), ("r2", r2)):
            if not fit.plant.r_inner * (1 - 1e-9) <= r <= fit.plant.r_outer * (1 + 1e-9):
                raise ParameterError(
                    f"spec plant radius '{label}': {name} = {r * 1e3:g} mm does not match the fitted plant "
                    f"({source}), whose reels span [r_inner, r_outer] = [{fit.plant.r_inner * 1e3:g}, "
                    f"{fit.plant.r_outer * 1e3:g}] mm")
        lin = fit.linear_model(r1, r2, speed, tension)
        De = decoupling_matrix(model, fit.plant, r1, r2)
        plants.append(sample_plant(lin, De, T, label))
    nominal = list(plants)
    for oc in operating_cases:
        fc = replace(fit, plant=fit.plant.with_values(**oc.plant)) if oc.plant else fit
        for p in nominal:
            lin = fc.linear_model(p.r1, p.r2, speed, tension) if oc.plant else p.continuous
            sp = sample_plant(lin, p.De, T, p.label) if oc.plant else p
            plants.append(replace(sp, case=oc.label, velocity_gain=oc.velocity_gain, tension_gain=oc.tension_gain,
                                  goals=oc.goals, objective=oc.objective))
    return PlantSet(tuple(plants), fit, source)
