"""Residual tests of a model on the noise-injection runs: whiteness and independence from the injection.

The residual is the measured output minus the model's response to the same inputs: the measured
plant inputs u of each noise-injection run replayed through the one `TransportModel` (open loop,
from the model's trim at the run's start; the nonlinear model, so the radii drift over the run as in the
data). With the right plant, y - G u is the measurement noise whatever the feedback did to u.
The first `SKIP_S` of each replay (the fast decay of the start-state error) is dropped.

* ``T``: measured tension minus the model's.
* ``V``: measured speed minus the model's speed *as measured*: the model's reel angles
  differenced over one sample, as the encoder speed is (eq. (10) with the run's radii), so that
  the one-sample average is on the model side. The speed noise is differenced encoder
  quantisation, autocorrelation -1/2 at lag 1 by construction, so the whiteness of the speed
  residual is not tested (an output-error model has no noise model to whiten it with); the
  independence test stays valid (its covariance allows for a coloured residual).

Tests (`tapeid.ident._residuals`): whiteness of the tension residual (Ljung-Box), and per channel
``u_j->y`` independence of y's residual from the *injected* signal d_j (the motor inputs are
correlated with the noise through the feedback, d_j is not). A channel is "flagged" when its
independence test fails: a model error in that channel puts the injection into the residual.

The initial state: each replay starts at the model's trim for the run's first samples, which is
only near the state the run started in; an effect with a slow state of its own (the air film,
0.5 s) is not at its trim when a record starts (the lab warms up for 0.2 s, and the mean film
under excitation differs from the film at the mean tension), and the stiffness it sets changes the
response over the whole run. So the initial state is estimated per run, linearly, as an
output-error fit would: the residual minus its least-squares fit by the exact sensitivities of the
replayed outputs to the initial state (`tapeid.model.Simulator.output_sensitivity`),
besides a constant and a trend. (paper-fig4, the lab's own model: the tension residual of a
noise-free record falls from 0.2-2 mN to 0.01-0.1 mN; the final chain then passes both tests.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tapeid.diagnose._compare import ModelSpec
from tapeid.errors import ParameterError, SolverError
from tapeid.ident import RESIDUAL_ALPHA, RESIDUAL_LAGS, ResidualTest, independence, whiteness
from tapeid.model import OperatingPoint, trim

#: Start of each replay dropped [s]: the start-state error (the run starts near, not at, the trim)
#: decays with the tension mode and the 0.1 s speed mode.
SKIP_S = 0.2
#: Start of a run [s] whose mean speed and tension the replay starts from (`_start`).
START_S = 0.02


@dataclass(frozen=True)
class ChannelTest:
    """The residual tests of channel ``u_j->y``: whiteness of y's residual (None for V, see module
    doc), independence from d_j."""

    channel: str
    whiteness: ResidualTest | None
    independence: ResidualTest

    @property
    def flagged(self) -> bool:
        return not self.independence.passed

    def to_json(self) -> dict:
        white = self.whiteness.to_json() if self.whiteness is not None else None
        return {"channel": self.channel, "whiteness": white,
                "independence": self.independence.to_json(), "flagged": self.flagged}


@dataclass(frozen=True)
class ResidualTests:
    """Per channel tests of one model (``channels`` empty and ``note`` saying why when untestable)."""

    model: str
    channels: tuple[ChannelTest, ...]
    lags: int
    alpha: float
    note: str = ""

    def channel(self, name: str) -> ChannelTest | None:
        return next((c for c in self.channels if c.channel == name), None)

    def to_json(self) -> dict:
        out = {"model": self.model, "lags": int(self.lags), "alpha": float(self.alpha),
               "channels": [c.to_json() for c in self.channels]}
        if self.note:
            out["note"] = self.note
        return out


def _start(model, plant, run, p: np.ndarray, eps: float, fs: float) -> np.ndarray:
    """The model's trim at the run's start (radii, and speed and tension averaged over `START_S`),
    the replay's initial state before its correction (`replay_residuals`).

    A trim, not the measured stretch T0/K: with effects that change the stiffness (air
    entrainment) or have states of their own (lags, the air film with its 0.5 s time constant)
    only the trim is a consistent state.
    """
    k = max(int(round(START_S * fs)), 1)
    op = OperatingPoint(float(np.clip(run.r1, plant.r_inner, plant.r_outer)),
                        float(np.clip(run.r2, plant.r_inner, plant.r_outer)),
                        float(np.mean(run.tape_speed(eps)[:k])), max(float(np.mean(run.signals["T"][:k])), 1e-6))
    return trim(model, plant, op, p)[0]


def _project_out(e: np.ndarray, free: np.ndarray) -> np.ndarray:
    """``e`` minus its least-squares fit by a constant, a linear trend and the columns of ``free``:
    the part of the residual that a different initial state of the model would explain."""
    k = np.arange(len(e), dtype=float) / max(len(e) - 1, 1)
    X = np.column_stack([np.ones_like(k), k, free])
    scale = np.linalg.norm(X, axis=0)
    keep = scale > 1e-12 * max(float(scale.max()), 1e-300)
    Xs = X[:, keep] / scale[keep]
    coef, *_ = np.linalg.lstsq(Xs, e, rcond=1e-9)
    return e - Xs @ coef


def replay_residuals(spec: ModelSpec, runs, fs: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(tension residuals, speed residuals) of ``runs`` replayed through ``spec``, one array per run
    in the order of ``runs``, each starting `SKIP_S` into the run (module doc)."""
    model, sim, vals, p = spec.replayer(fs)
    eps = spec.plant.thickness
    i1, i2 = model.state_names.index("theta1"), model.state_names.index("theta2")
    skip = max(int(round(SKIP_S * fs)), 1)  # the model speed needs one sample before
    res_T, res_V = [None] * len(runs), [None] * len(runs)
    for n in sorted({r.n_samples for r in runs}):
        idx = [i for i, r in enumerate(runs) if r.n_samples == n]  # equal lengths simulate together
        group = [runs[i] for i in idx]
        x0s = np.array([_start(model, spec.plant, r, p, eps, fs) for r in group])
        sims = sim.simulate_runs(x0s, np.stack([r.u for r in group]), p)
        for i, run, s, x0 in zip(idx, group, sims, x0s):
            r1, r2 = run.radii(eps)
            # encoder speed of the model: angle difference over the previous sample (eq. (10))
            w1, w2 = np.diff(s.x[:n, i1]) * fs, np.diff(s.x[:n, i2]) * fs
            v_model = 0.5 * (r1[1:] * w1 + r2[1:] * w2)
            eT = np.asarray(run.signals["T"])[skip:] - s.y[skip:, 1]
            eV = run.tape_speed(eps)[1:][skip - 1:] - v_model[skip - 1:]
            # the initial state is estimated per run (one Gauss-Newton step from the trim, exact
            # sensitivities along the replay), as an output-error fit would: the trim is only near
            # the state the run started in (slow effect states above all: the air film)
            free = sim.output_sensitivity(x0, run.u, p)[skip:]
            res_T[i], res_V[i] = _project_out(eT, free[:, 1]), _project_out(eV, free[:, 0])
    return res_T, res_V


def residual_tests(spec: ModelSpec, dataset, fs: float, label: str, lags: int = RESIDUAL_LAGS,
                   alpha: float = RESIDUAL_ALPHA) -> ResidualTests:
    """Whiteness and independence tests of ``spec`` per channel on the noise-injection runs."""
    runs = [r for r in dataset.runs_of_kind("noise_injection") if r.has_excitation]
    if not runs:
        return ResidualTests(label, (), lags, alpha, "no noise-injection run with the injected signals d1, d2")
    if min(r.n_samples for r in runs) - int(round(SKIP_S * fs)) <= 4 * lags:
        return ResidualTests(label, (), lags, alpha, f"noise-injection runs too short for {lags} lags")
    try:
        res_T, res_V = replay_residuals(spec, runs, fs)
    except (SolverError, ParameterError) as exc:
        return ResidualTests(label, (), lags, alpha, f"replay failed: {exc}")
    # the injection over the samples kept (both residuals start SKIP_S into the run); each input's
    # test pools the runs that inject into it (runs exciting one input at a time test that one)
    d = [[np.asarray(r.signals[f"d{j}"])[-len(e):] for r, e in zip(runs, res_T)] for j in (1, 2)]
    live = [[k for k, x in enumerate(d[j]) if np.ptp(x) > 0] for j in (0, 1)]
    try:
        white_T = whiteness(res_T, lags, alpha)
        channels = [ChannelTest(f"u{j + 1}->{y}", white, independence([res[k] for k in live[j]],
                                                                     [d[j][k] for k in live[j]], lags, alpha))
                    for y, res, white in (("V", res_V, None), ("T", res_T, white_T)) for j in (0, 1)]
    except ParameterError as exc:  # e.g. an injection that is constant (unexcited runs)
        return ResidualTests(label, (), lags, alpha, f"not tested: {exc}")
    return ResidualTests(label, tuple(channels), lags, alpha,
                         "speed residual: whiteness not tested (differenced encoder quantisation is "
                         "coloured by construction)")


__all__ = ["ResidualTests", "residual_tests"]
