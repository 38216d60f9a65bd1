"""A candidate model against the evidence: residuals, chi-square and the one misfit measure.

A `ModelSpec` is the plant table (with its fitted D), a set of library effects and their
parameter values; it is always the one `TransportModel(effects)`. `assess` gives, per block of
evidence, the chi-square of the standardised residuals and its degrees of freedom:

* ``frf``: the u1->T and u2->T response in `BAND_HZ`, residual r_k = G_data - G_model against the
  2x2 complex covariance of those entries: 2 r^H C^-1 r (4 real degrees of freedom per line);
  ``frf_V`` the same for u1->V and u2->V (a separate block: the speed from differenced encoder
  counts carries quantisation and radius errors of its own);
* ``lines``: the once-per-revolution tension lines, 2 P/floor per line (2*LINE_BINS dof); an
  eccentric model removes its predicted amplitude from the line first;
* ``steady``: the mean inputs of constant-speed runs against the model's trim, with a systematic
  floor `STEADY_REL_FLOOR` of the input added to the standard error.

The misfit is ``sqrt(mean_b chi2_b/dof_b)``: the RMS standardised residual of each block of
evidence, averaged over the blocks with equal weight (so that the few steady inputs count as
much as the hundreds of response lines), 1 when the model agrees with the data within their
uncertainty.
"""

from __future__ import annotations

__all__ = ["Assessment", "ModelSpec", "assess", "start_state"]

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from tapeid.diagnose._evidence import LINE_BINS, Evidence
from tapeid.model import (
    EFFECTS,
    FREQUENCY_RESPONSE,
    OperatingPoint,
    PlantModel,
    PlantParameters,
    Simulator,
    TransportModel,
    make_effects,
    min_substeps,
    parameters_seen_by,
    trim,
)

#: Relative systematic uncertainty of a modelled steady input (the [plant] friction and torque
#: constants are known to about this): below it an input offset is not called a gap.
STEADY_REL_FLOOR = 0.005


def small_signal_effects() -> tuple[str, ...]:
    """Effects the small-signal response carries as they are: those with a parameter of their own
    the response sees (air entrainment enters as its spring constant at the operating point;
    friction and eccentricity do not change the response)."""
    return tuple(dict.fromkeys(k.partition(".")[0] for k in parameters_seen_by(FREQUENCY_RESPONSE)))


def fixed_values() -> dict[str, float]:
    """Effect parameters held fixed by the diagnosis (`EffectParameter.held`: not reported, poorly
    determined by the data)."""
    return {f"{name}.{q.name}": q.held for name, cls in EFFECTS.items() for q in cls.parameters if q.held is not None}


#: The registry's tables at import.
SMALL_SIGNAL_EFFECTS = small_signal_effects()
FIXED = MappingProxyType(fixed_values())


@dataclass(frozen=True)
class ModelSpec:
    """Plant, effect names and their parameter values (``"effect.param"``), plus eccentricity line
    amplitudes [N] per (run, reel) that the model predicts (filled by the eccentricity fit)."""

    plant: PlantParameters
    effects: tuple[str, ...] = ()
    values: Mapping[str, float] = field(default_factory=dict)
    line_amplitudes: Mapping[tuple[int, int], float] = field(default_factory=dict)

    def with_effect(self, name: str, values: Mapping[str, float], plant: PlantParameters | None = None,
                    line_amplitudes: Mapping | None = None) -> ModelSpec:
        effects = self.effects if name in self.effects else self.effects + (name,)
        merged = dict(self.values)
        merged.update(values)
        amps = dict(self.line_amplitudes)
        amps.update(line_amplitudes or {})
        return ModelSpec(plant or self.plant, effects, merged, amps)

    def model(self) -> TransportModel:
        return TransportModel(make_effects(self.effects))

    def parameters(self, model: TransportModel | None = None) -> dict[str, float]:
        model = model or self.model()
        names = set(model.parameter_names)
        out = {k: v for k, v in fixed_values().items() if k in names}
        out.update({k: float(v) for k, v in self.values.items() if k in names})
        return out

    def replayer(self, fs: float) -> tuple[TransportModel, Simulator, dict[str, float], np.ndarray]:
        """The model, its simulator at ``fs`` [Hz], its values and its parameter vector: the one way a
        diagnosis replays measured inputs. The RK4 substeps are those its fastest lag needs
        (`tapeid.model.min_substeps`): a chain with an amplifier lag of 40 us, replayed at 500 Hz with
        the default 4 substeps, diverged to a non-finite state (a blind check's case)."""
        model = self.model()
        vals = self.parameters(model)
        p = model.parameter_vector(self.plant, vals)
        sim = Simulator(model, sample_time=1.0 / fs, substeps=min_substeps(model, p, 1.0 / fs), compile="sample")
        return model, sim, vals, p


def start_state(model: TransportModel, plant: PlantParameters, r1: float, r2: float, omega1: float, omega2: float,
                tension: float, vals: Mapping[str, float], p: np.ndarray) -> np.ndarray:
    """The state of a replay started from a measured one: radii [m], reel speeds [rad/s] and the
    stretch S whose spring force is the measured ``tension`` [N].

    S = T/K is that of the plain spring (eq. (9)); an air film in series softens the spring to
    K(c) = 1/(1/K + c) (air_entrainment), and from T/K a replay started at T K(c)/K (0.08 N of
    0.28 N with K_eff 575 N/m), where the film, softer at a low tension, changed the replayed
    response: a blind check's eccentricity came out 33 % low with an air film. The film's own
    state is that of the measured tension already (`initial_state` gives it for the tension K S),
    so the stretch alone is scaled, by K/K(c); the spring's K(c) is the slope of the model's
    tension in S (eq. (9) is affine in S: K(c) S + D dS/dt)."""
    x = model.initial_state(plant, r1, r2, omega1, omega2, tension / plant.K, vals)
    i = model.state_names.index("S")
    S = float(x[i])
    if S <= 0:
        return x
    x2 = x.copy()
    x2[i] = 2 * S
    T1, T2 = float(model.tension(x, np.zeros(2), p)), float(model.tension(x2, np.zeros(2), p))
    spring = (T2 - T1) / S
    # (the plain spring's stretch left as it is, to the bit; a slack start, T1 = 0, has no slope)
    if T1 > 0 and spring > 0 and abs(spring - plant.K) > 1e-9 * plant.K:
        x[i] = S * plant.K / spring
    return x


@dataclass(frozen=True)
class Assessment:
    """Chi-square and degrees of freedom per evidence block, and the lead's u->T relative RMS gap."""

    chi2: Mapping[str, float]
    dof: Mapping[str, int]
    rel_rms_uT: float

    @property
    def misfit(self) -> float:
        """sqrt of the mean over blocks of chi2_b/dof_b (every block weighs the same)."""
        per = [self.chi2[b] / self.dof[b] for b in self.chi2 if self.dof[b] > 0]
        return math.sqrt(sum(per) / len(per)) if per else 0.0


def small_signal(spec: ModelSpec, op: OperatingPoint, hold: float | None = None) -> PlantModel:
    """The spec's small-signal plant at ``op``, as the fitting engine fits it: each effect as its
    `LibraryEffect.small_signal` gives it (air entrainment is the spring constant its steady film
    gives at ``op``; the film's own slow dynamics, tau_air >= 0.5 s, move the resonance by less than
    0.5 %), and only the effects that change the response."""
    carried = small_signal_effects()
    plant, values, effects = spec.plant, {}, []
    for e in spec.effects:
        plant, values_e = EFFECTS[e].small_signal(spec.values, plant, op)
        if e in carried:
            effects.append(e)
            values.update(values_e)
    return PlantModel(plant, tuple(effects), values, 1.0, op, hold, True)


def response(spec: ModelSpec, op: OperatingPoint, freqs_hz, hold: float | None = None) -> np.ndarray:
    """G (nf, [V, T], [u1, u2]) of the spec's small-signal plant at ``op`` (`small_signal`).

    With ``hold`` [s] the exact sampled-data response the data see (`tapeid.model._sampled`: held
    inputs, the delays placed exactly, encoder-differenced speeds); otherwise the continuous one.
    """
    return small_signal(spec, op, hold).response(np.asarray(freqs_hz, float), sampled=bool(hold))


def _chi2(r: np.ndarray, C: np.ndarray) -> float:
    x = np.linalg.solve(C, r[:, :, None])[:, :, 0]
    return float(2.0 * np.sum(np.real(np.conj(r) * x)))


def frf_block(spec: ModelSpec, ev: Evidence) -> tuple[float, int, float, np.ndarray, float]:
    """(chi2 of u->T, dof, relative RMS gap of u->T, complex residual (nf, 2), chi2 of u->V) on the band."""
    frf = ev.frf_band
    G = response(spec, ev.operating_point, frf.freqs_hz, 1.0 / ev.fs)
    r = frf.response[:, 1, :] - G[:, 1, :]
    chi2 = _chi2(r, frf.covariance[:, [1, 3]][:, :, [1, 3]])
    chi2_v = _chi2(frf.response[:, 0, :] - G[:, 0, :], frf.covariance[:, [0, 2]][:, :, [0, 2]])
    rel = float(np.sqrt(np.mean(np.abs(r) ** 2 / np.abs(frf.response[:, 1, :]) ** 2)))
    return chi2, 4 * len(G), rel, r, chi2_v


def steady_prediction(spec: ModelSpec, op: OperatingPoint, model: TransportModel | None = None) -> np.ndarray:
    """The model's steady inputs [V] at ``op``."""
    model = model or spec.model()
    p = model.parameter_vector(spec.plant, spec.parameters(model))
    return np.asarray(trim(model, spec.plant, op, p)[1], float)


def steady_block(spec: ModelSpec, ev: Evidence) -> tuple[float, int, list[np.ndarray]]:
    """(chi2, dof, standardised offsets per item) of the steady inputs."""
    model = spec.model()
    chi2, z = 0.0, []
    for item in ev.steady_inputs:
        u0 = steady_prediction(spec, item.operating_point, model)
        se = np.sqrt(np.square(item.u_se) + np.square(STEADY_REL_FLOOR * u0))
        zi = (np.asarray(item.u_mean) - u0) / se
        z.append(zi)
        chi2 += float(np.sum(zi**2))
    return chi2, 2 * len(ev.steady_inputs), z


def line_block(spec: ModelSpec, ev: Evidence) -> tuple[float, int]:
    """(chi2, dof) of the order lines after removing the amplitudes the spec predicts."""
    chi2 = 0.0
    for ln in ev.lines:
        a = spec.line_amplitudes.get((ln.run, ln.reel), 0.0) * ln.n_points / 2.0
        excess = max(ln.power - LINE_BINS * ln.floor, 0.0)
        resid = LINE_BINS * ln.floor + (math.sqrt(excess) - a) ** 2 if a > 0 else ln.power
        chi2 += 2.0 * resid / ln.floor
    return chi2, 2 * LINE_BINS * len(ev.lines)


def assess(spec: ModelSpec, ev: Evidence) -> Assessment:
    """Every block of evidence against ``spec``."""
    chi2, dof = {}, {}
    rel = 0.0
    if ev.frf_band is not None:
        chi2["frf"], dof["frf"], rel, _, chi2["frf_V"] = frf_block(spec, ev)
        dof["frf_V"] = dof["frf"]
    if ev.lines:
        chi2["lines"], dof["lines"] = line_block(spec, ev)
    if ev.steady_inputs:
        chi2["steady"], dof["steady"], _ = steady_block(spec, ev)
    return Assessment(MappingProxyType(chi2), MappingProxyType(dof), rel)
