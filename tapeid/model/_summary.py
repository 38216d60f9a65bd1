"""What ``tapeid model`` reports: the linear model at an operating point and its tension mode."""

from __future__ import annotations

__all__ = [
    "ChannelAtMode",
    "ModelSummary",
    "describe",
    "tension_pole",
]

from dataclasses import dataclass

import numpy as np

from tapeid.errors import ParameterError
from tapeid.model._linearize import LinearModel, linearise, reduce_to_paper_state
from tapeid.model._parameters import OperatingPoint, PlantParameters
from tapeid.model._physics import TransportModel


@dataclass(frozen=True)
class ChannelAtMode:
    """Gain and phase of one tension channel at the tension mode's peak."""

    channel: str
    gain_db: float
    phase_deg: float
    lag_deg: float  # phase at the peak behind the channel's low-frequency phase


@dataclass(frozen=True)
class ModelSummary:
    """The linear model at an operating point with its tension mode.

    Attributes
    ----------
    linear : LinearModel
        The model reported (the paper's reduced [T, omega1, omega2] model, or the full one).
    tension_pole_hz : float
        Natural frequency |lambda|/(2 pi) of the tension mode (the complex pole pair) [Hz].
    tension_pole_damping : float
        Its damping ratio -Re(lambda)/|lambda| [-].
    peak_hz : float
        Frequency of the |u2->T| peak near the mode [Hz].
    channels : tuple of ChannelAtMode
        u1->T and u2->T at ``peak_hz``.
    """

    linear: LinearModel
    tension_pole_hz: float
    tension_pole_damping: float
    peak_hz: float
    channels: tuple[ChannelAtMode, ...]

    def to_dict(self) -> dict:
        """JSON-ready dictionary (keys of ``tapeid model --json``)."""
        lin = self.linear
        op = lin.operating_point
        return {
            "operating_point": {"r1": op.r1, "r2": op.r2, "speed": op.speed, "tension": op.tension},
            "states": list(lin.state_names),
            "inputs": list(lin.input_names),
            "outputs": list(lin.output_names),
            "A": lin.A.tolist(),
            "B": lin.B.tolist(),
            "C": lin.C.tolist(),
            "D": lin.D.tolist(),
            "poles": [[float(p.real), float(p.imag)] for p in lin.poles],
            "tension_pole_hz": self.tension_pole_hz,
            "tension_pole_damping": self.tension_pole_damping,
            "peak_hz": self.peak_hz,
            "channels_at_mode": {
                c.channel: {"gain_db": c.gain_db, "phase_deg": c.phase_deg, "lag_deg": c.lag_deg}
                for c in self.channels
            },
        }


def tension_pole(lin: LinearModel) -> complex:
    """The pole of the tension mode: the complex pole with the largest positive imaginary part."""
    poles = lin.poles
    upper = poles[poles.imag > 1e-9]
    if upper.size == 0:
        raise ParameterError("the linear model has no oscillatory (tension) mode")
    return complex(upper[np.argmax(upper.imag)])


def channel_at_peak(lin: LinearModel, mode: complex) -> tuple[float, tuple[ChannelAtMode, ...]]:
    """Peak of |u2->T| near ``mode`` and both tension channels there (lag vs 0.01 Hz)."""
    out, inp = lin.channel_index("u2->T")
    f_d = abs(mode.imag) / (2 * np.pi)

    def neg_gain(f):
        return -abs(lin.response(np.array([f]))[0, out, inp])

    from scipy.optimize import minimize_scalar  # on first use: scipy.optimize costs most of a second to import

    peak = minimize_scalar(neg_gain, bounds=(0.5 * f_d, 1.5 * f_d), method="bounded",
                           options={"xatol": 1e-6}).x
    # Unwrap from low frequency up to the peak, so the lag is the phase actually accumulated.
    grid = np.concatenate([np.geomspace(0.01, peak, 2000)])
    G = lin.response(grid)
    rows = []
    for ch in ("u1->T", "u2->T"):
        o, i = lin.channel_index(ch)
        phase = np.degrees(np.unwrap(np.angle(G[:, o, i])))
        rows.append(ChannelAtMode(ch, float(20 * np.log10(abs(G[-1, o, i]))), float(phase[-1]),
                                  float(phase[0] - phase[-1])))
    return float(peak), tuple(rows)


def describe(plant: PlantParameters, op: OperatingPoint, full: bool = False,
             model: TransportModel | None = None) -> ModelSummary:
    """Linearise at ``op`` and summarise (the paper's reduced model unless ``full``)."""
    model = model or TransportModel()
    lin = linearise(model, plant, op) if full else reduce_to_paper_state(model, plant, op)
    mode = tension_pole(lin)
    peak, rows = channel_at_peak(lin, mode)
    return ModelSummary(lin, abs(mode) / (2 * np.pi), -mode.real / abs(mode), peak, rows)
