"""Measurement realism of the virtual lab: encoder quantisation, tension-sensor noise, tape events.

Section II-A: each reel's angle is read by a 1024-line encoder in 4x quadrature (4096 counts per
revolution) and velocity is the count differenced at 500 Hz; tension comes from a strain gauge.
Section V-B: a run in which the tape goes slack or the tension exceeds 0.6 N is a fault; the lab
records such events so that a bad run is never taken for good data.
"""

from __future__ import annotations

__all__ = [
    "NoiseLevels",
    "OVER_TENSION_N",
    "TapeEvent",
    "encoder_counts",
    "tape_events",
]

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tapeid.control import ENCODER_COUNTS
from tapeid.errors import ParameterError

#: Section V-B: the peak tension [N] above which the drive is stopped.
OVER_TENSION_N = 0.6
#: True tension [N] at or below which the tape is slack (eq. (9) clips at exactly 0).
SLACK_TENSION_N = 1e-9


def encoder_counts(theta, counts_per_rev: int = ENCODER_COUNTS):
    """Encoder count ``floor(theta counts/(2 pi))`` of a reel angle [rad] (CasADi or numpy)."""
    if isinstance(theta, (ca.SX, ca.MX, ca.DM)):
        return ca.floor(theta * counts_per_rev / (2 * math.pi))
    return np.floor(np.asarray(theta, dtype=float) * counts_per_rev / (2 * math.pi))


@dataclass(frozen=True)
class NoiseLevels:
    """Noise of one experiment.

    Attributes
    ----------
    tension_sensor_std : float
        Standard deviation [N] of the white noise added to each tension sample.
    injection_std : float
        Standard deviation [V] of the white noise injected into each plant input (0: none).
    """

    tension_sensor_std: float = 0.002
    injection_std: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tension_sensor_std", "injection_std"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= 10:
                raise ParameterError(f"noise level {name} = {v!r}; expected a standard deviation in [0, 10]")

    def draw(self, rng: np.random.Generator, n_runs: int, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
        """Pre-drawn unit-free arrays: injection (runs, samples, 2) [V] and sensor noise (runs, samples) [N].

        The order of draws is fixed (injection first, then sensor), so a seed gives the same data.
        """
        d = rng.standard_normal((n_runs, n_samples, 2)) * self.injection_std
        n = rng.standard_normal((n_runs, n_samples)) * self.tension_sensor_std
        return d, n


@dataclass(frozen=True)
class TapeEvent:
    """A stretch of samples in which the tape was slack or over-tensioned.

    Attributes
    ----------
    kind : str
        ``"slack"`` (true tension 0) or ``"over_tension"`` (true tension > 0.6 N).
    run : int
        Index of the run.
    start_s, duration_s : float
        Time of the first sample [s] and length [s] of the event.
    extreme_n : float
        Least (slack) or largest (over-tension) true tension in it [N].
    """

    kind: str
    run: int
    start_s: float
    duration_s: float
    extreme_n: float

    def as_dict(self) -> dict:
        return {"kind": self.kind, "run": self.run, "start_s": self.start_s, "duration_s": self.duration_s,
                "extreme_n": self.extreme_n}

    def describe(self) -> str:
        return (f"run {self.run}: {self.kind.replace('_', '-')} at t = {self.start_s:.3f} s for "
                f"{self.duration_s * 1e3:.0f} ms (tension {self.extreme_n:.3f} N)")


def tape_events(t: np.ndarray, T_true: np.ndarray, run: int = 0, over_tension: float = OVER_TENSION_N) -> list[TapeEvent]:
    """Slack and over-tension events in a record of true tension ``T_true`` [N] at times ``t`` [s]."""
    t = np.asarray(t, dtype=float)
    T_true = np.asarray(T_true, dtype=float)
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    events = []
    for kind, mask, pick in (("slack", T_true <= SLACK_TENSION_N, np.min),
                             ("over_tension", T_true > over_tension, np.max)):
        if not mask.any():
            continue
        edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
        for a, b in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
            events.append(TapeEvent(kind, run, float(t[a]), float((b - a) * dt), float(pick(T_true[a:b]))))
    return sorted(events, key=lambda e: e.start_s)
