"""`PlantModel`: one home for a plant as a fit, the diagnosis, the lab or the tuner sees it.

A plant model is the paper's physics with a set of library effects and their values, the
Table II parameters, the tension-sensor gain and the measurement convention of the data it is
compared with (the sample period of the held inputs and whether the speeds are
encoder-differenced). Everything downstream asks it for the one `TransportModel`, its
linearisation at an operating point, or its frequency response — continuous, or sampled exactly
as the data are (`tapeid.model._sampled`).
"""

from __future__ import annotations

__all__ = ["PlantModel", "output_reaching_states"]

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np

from tapeid.errors import ParameterError
from tapeid.model._effects import build_effects, make_effects
from tapeid.model._linearize import LinearModel, linearise
from tapeid.model._parameters import OperatingPoint, PlantParameters
from tapeid.model._physics import TransportModel
from tapeid.model._sampled import sampled_response, sampled_state_space


def output_reaching_states(A: np.ndarray, C: np.ndarray) -> list[int]:
    """Indices of the states that reach an output (directly or through other states).

    The reel angles, for instance, reach neither output of an untouched model and are dropped
    before a state-space response is computed (their integrators would only add poles at 0).
    The radii stay: their epsilon terms (eqs. (1)-(2)) shift the low-frequency response of the two
    reels differently by a few tenths of a per cent at 2 Hz, which a fit would otherwise read as
    a torque-constant ratio of 1.002.
    """
    keep = set(np.flatnonzero(np.any(C != 0, axis=0)).tolist())
    changed = True
    while changed:
        changed = False
        for j in range(A.shape[1]):
            if j not in keep and np.any(A[sorted(keep), j] != 0):
                keep.add(j)
                changed = True
    return sorted(keep)


@dataclass(frozen=True)
class PlantModel:
    """A plant: physics, effects with values, sensor gain and measurement convention.

    Parameters
    ----------
    plant : PlantParameters
        Table II values (fitted ones included).
    effects : tuple of str
        Library effects of the model.
    values : mapping
        Effect parameter values by ``"effect.param"``; missing ones take the effect's default.
    tension_gain : float
        Calibration scale of the measured tension [-] (1: the sensor reads the tension).
    operating_point : OperatingPoint or None
        The default operating point of `linear` and `response`.
    hold : float or None
        Sample period [s] of the held inputs and sampled outputs (None: continuous data).
    velocity_average : bool
        The speeds are encoder angles differenced over one sample (section II-A).

    Raises
    ------
    ParameterError
        A tension gain that is not positive, a ``hold`` that is not a positive period; an effect
        value outside its range when the model is built.

    Examples
    --------
    Table II with a 2 ms transport delay, sampled at 500 Hz as the data see it:

    >>> from tapeid.model import OperatingPoint, PlantModel, PlantParameters
    >>> pm = PlantModel(PlantParameters(), ("transport_delay",), {"transport_delay.tau": 0.002},
    ...                 operating_point=OperatingPoint(0.013, 0.019, 5.0, 0.28), hold=0.002)
    >>> G = pm.response([10.0, 46.0])  # (nf, [V, T], [u1, u2])
    >>> G.shape
    (2, 2, 2)
    >>> [round(float(abs(g)), 3) for g in G[:, 1, 1]]  # |u2->T| [N/V] at 10 Hz and at the resonance
    [0.877, 2.69]
    >>> pm.linear().state_names[:3]
    ('S', 'r1', 'r2')
    """

    plant: PlantParameters
    effects: tuple[str, ...] = ()
    values: Mapping[str, float] = field(default_factory=dict)
    tension_gain: float = 1.0
    operating_point: OperatingPoint | None = None
    hold: float | None = None
    velocity_average: bool = True

    def __post_init__(self):
        object.__setattr__(self, "effects", tuple(self.effects))
        object.__setattr__(self, "values", MappingProxyType({k: float(v) for k, v in dict(self.values).items()}))
        if not (math.isfinite(self.tension_gain) and self.tension_gain > 0):
            raise ParameterError(f"tension_gain = {self.tension_gain!r}; expected a positive number")
        if self.hold is not None and not (math.isfinite(self.hold) and self.hold > 0):
            raise ParameterError(f"hold = {self.hold!r} s; expected the sample period or None")

    @classmethod
    def from_options(cls, options, operating_point: OperatingPoint | None = None, hold: float | None = None,
                     plant: PlantParameters | None = None, velocity_average: bool = True) -> PlantModel:
        """The plant of effect options ``NAME[:param=value,...]`` (`tapeid.model.build_effects`,
        as the lab and the CLI take them) on ``plant`` (default Table II), the sensor reading the tension."""
        objs, values = build_effects([options] if isinstance(options, str) else options)
        return cls(plant or PlantParameters(), tuple(e.name for e in objs), values, 1.0, operating_point, hold,
                   velocity_average)

    def transport(self) -> TransportModel:
        """The one `TransportModel` with this plant's effects."""
        return TransportModel(make_effects(self.effects))

    def parameter_vector(self, model: TransportModel | None = None) -> np.ndarray:
        """The numeric parameter vector of `transport` (values checked against the effects' ranges)."""
        model = model or self.transport()
        return model.parameter_vector(self.plant, dict(self.values))

    def with_values(self, **changes) -> PlantModel:
        return replace(self, **changes)

    def _op(self, op: OperatingPoint | None) -> OperatingPoint:
        op = op or self.operating_point
        if op is None:
            raise ParameterError("no operating point: give one, or build the PlantModel with operating_point")
        return op

    def linear(self, op: OperatingPoint | None = None) -> LinearModel:
        """The linearisation at ``op`` (default: the model's operating point), the T row scaled by the sensor gain."""
        lin = linearise(self.transport(), self.plant, self._op(op), dict(self.values))
        if self.tension_gain == 1.0:
            return lin
        C, D = lin.C.copy(), lin.D.copy()
        C[1] *= self.tension_gain
        D[1] *= self.tension_gain
        return replace(lin, C=C, D=D)

    def response(self, freqs_hz, op: OperatingPoint | None = None, sampled: bool = True) -> np.ndarray:
        """G (nf, [V, T], [u1, u2]) at ``op``.

        ``sampled`` (and a ``hold``): the exact sampled-data response the data see (held inputs,
        delays placed exactly, encoder-averaged speeds when ``velocity_average``); otherwise the
        continuous G(j w) with its delays.
        """
        lin = self.linear(op)
        if not (sampled and self.hold):
            return lin.response(freqs_hz)
        keep = output_reaching_states(lin.A, lin.C)
        A, B, C = lin.A[np.ix_(keep, keep)], lin.B[keep], lin.C[:, keep]
        return sampled_response(A, B, C, lin.D, freqs_hz, self.hold, lin.delay, lin.delay + lin.output_delay,
                                self.velocity_average)

    def to_control(self, op: OperatingPoint | None = None, dt: float | None = None, pade_order: int | None = None):
        """The plant at ``op`` as a python-control `StateSpace`, its delays included.

        By default it is the exact discrete-time model at the sample period ``dt`` (default
        ``hold``) of the data's convention: inputs held over each sample, the input delay and the
        measurement delay placed exactly between samples, the speeds encoder-differenced when
        ``velocity_average`` (`tapeid.model._sampled.sampled_state_space`). Its response at
        ``z = exp(j 2 pi f dt)`` is `response` ``(f)`` to rounding (1e-11 relative). Its states
        are those of the linearisation that reach an output (`output_reaching_states`: the reel
        angles are dropped), then ``V.encoder`` and the delay lines ``V.delay1``...,
        ``T.delay1``... (one state per sample of each row's delay, plus one).

        ``pade_order=N`` gives the continuous model instead, each delay replaced by its order-N
        Pade approximant (`LinearModel.to_control`): it approximates ``response(f, sampled=False)``
        (the hold and the encoder averaging are sampled-data effects and are not in it).
        """
        import control  # python-control is an export target only (0.5 s to import)

        lin = self.linear(op)
        if pade_order is not None:
            if dt is not None:
                raise ParameterError("give dt (the exact discrete model) or pade_order (a continuous "
                                     "approximant), not both")
            return lin.to_control(pade_order=pade_order)
        dt = self.hold if dt is None else dt
        if dt is None:
            raise ParameterError("a continuous plant (hold None) has no sample period: give dt [s] for the exact "
                                 "discrete model, or pade_order=N for a continuous Pade approximant")
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and dt > 0):
            raise ParameterError(f"dt = {dt!r} s; expected a positive sample period")
        keep = output_reaching_states(lin.A, lin.C)
        A, B, C = lin.A[np.ix_(keep, keep)], lin.B[keep], lin.C[:, keep]
        if np.any(lin.D != 0):
            raise ParameterError("the sampled-data model assumes outputs without direct feedthrough (D = 0)")
        Ad, Bd, Cd, Dd, extra = sampled_state_space(A, B, C, float(dt), lin.delay, lin.delay + lin.output_delay,
                                                    self.velocity_average)
        states = [lin.state_names[k] for k in keep] + list(extra)
        return control.ss(Ad, Bd, Cd, Dd, float(dt), states=states, inputs=list(lin.input_names),
                          outputs=list(lin.output_names))
