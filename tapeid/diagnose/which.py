"""Which effect: add each library effect to the current model, fit it, score it, rank, chain.

Baseline M0: the nominal model (the dataset's ``[plant]``) with the tape damping D refitted (D is
poorly known). K is held at the ``[plant]`` value: on noise-injection data at one speed a wrong
K and air entrainment are the same thing, so the fitted stiffness is reported as air
entrainment's K_eff (`adequacy` says that the data cannot separate them).

Each candidate = current model + one effect, fitted with the parameters it is confounded with:

* effects that change the small-signal response (air_entrainment K_eff, transport_delay tau,
  sensor_lag tau, amplifier_lag tau, torque_mismatch ratio): frequency-domain maximum likelihood
  (`tapeid.ident.fit.FrequencyDomainFit`, IPOPT, exact derivatives) of D, every parameter of the
  effects already in the chain and the new ones; the model is the sampled-data response (hold and
  one alias either side, ``hold=1/fs``, the V row averaged over one sample as encoder speeds are);
* coulomb_friction C: weighted least squares of the steady inputs against the model's trim,
  which is affine in C (two trims give the slope);
* reel_eccentricity (reel, e): the model is linear in small e; the measured inputs of a few runs
  are replayed through the model with a reference e and without, the order-1 tension line of the
  difference scales the measured line amplitude (in the tension residual, `residual_lines`) to e;
  the reel whose fitted line removes more of the measured lines is reported.

Score: the likelihood-ratio statistic LR = sum over evidence blocks of (chi2_before - chi2_after)/s_b,
s_b the block's dispersion of the best model of the step (a quasi-likelihood correction, as in an
F test, so that a block with unmodelled scatter cannot produce significance by itself; see
`score_step`), minus the BIC penalty k ln(n) for the k parameters added on n residuals. An effect is significant when LR exceeds the 99.9 % chi-square
quantile with k degrees of freedom, the score is positive, and the misfit shrinks by at least
`MIN_SHRINK`. The best significant effect joins the chain and the search repeats (at most
`MAX_CHAIN` effects); none significant at the first step gives ``none``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy import stats

from tapeid.diagnose.compare import ALIASES, FIXED, Assessment, ModelSpec, assess, steady_prediction
from tapeid.diagnose.evidence import Evidence, order_line
from tapeid.errors import ParameterError, SolverError
from tapeid.ident.fit import FrequencyDomainFit
from tapeid.model.effects import EFFECTS
from tapeid.model.physics import TransportModel
from tapeid.model.simulate import Simulator

#: Fitted parameters of the effects that change the small-signal response.
FRF_PARAMETERS: Mapping[str, tuple[str, ...]] = {
    "air_entrainment": ("air_entrainment.K_eff",),
    "transport_delay": ("transport_delay.tau",),
    "sensor_lag": ("sensor_lag.tau",),
    "amplifier_lag": ("amplifier_lag.tau",),
    "torque_mismatch": ("torque_mismatch.ratio",),
}
MIN_SHRINK = 0.2
MAX_CHAIN = 4
SIGNIFICANCE = 0.999
#: Reference values for the linear (in the parameter) effects.
E_REF = 5e-6
C_REF = 1e-3
#: Runs replayed per reel to scale the eccentricity line.
ECC_RUNS = 2
#: IPOPT iterations per fit (a fit that needs more is reported as failed, not significant).
MAX_ITER = 80


@dataclass(frozen=True)
class Candidate:
    """One effect tried on top of a model: fitted spec, statistics and verdict."""

    effect: str
    spec: ModelSpec | None
    params: Mapping[str, object]
    misfit_before: float
    misfit_after: float
    shrink: float
    lr: float
    k: int
    n: int
    score: float
    significant: bool
    assessment: Assessment | None
    note: str = ""


@dataclass(frozen=True)
class WhichResult:
    """Baseline, the first-step ranking (every effect tried on M0) and the greedy chain."""

    baseline: ModelSpec
    baseline_assessment: Assessment
    ranking: tuple[Candidate, ...]
    chain: tuple[Candidate, ...]
    final: ModelSpec
    final_assessment: Assessment


def _progress(progress, text):
    if progress is not None:
        progress(text)


def _frf_effects(spec: ModelSpec) -> list[str]:
    return [e for e in spec.effects if e in FRF_PARAMETERS]


#: Extra starts (fractions of the [plant] K for K_eff, of the default for time constants) tried
#: for a new effect: the cost is multimodal in K_eff (the resonance can be matched to the wrong
#: peak) and a fit can stall at a bound when the effect is absent.
EXTRA_STARTS: Mapping[str, tuple[float, ...]] = {
    "air_entrainment.K_eff": (0.6,),
    "amplifier_lag.tau": (0.3, 3.0),
    "sensor_lag.tau": (0.5, 2.0),
    "torque_mismatch.ratio": (0.9, 1.1),
}


#: Fit bounds narrower than the effects' physical ranges: a lag far below the 2 ms sample period
#: is invisible in the data and makes the problem stiff (IPOPT stalls at the bound).
FIT_BOUNDS: Mapping[str, tuple[float, float]] = {
    "amplifier_lag.tau": (3e-5, 0.05),
    "sensor_lag.tau": (3e-5, 0.2),
}


def _param_spec(key: str):
    effect, _, local = key.partition(".")
    return next(q for q in EFFECTS[effect].parameters if q.name == local)


def _clip(key: str, value: float) -> float:
    q = _param_spec(key)
    lo, hi = FIT_BOUNDS.get(key, (q.lower, q.upper))
    return min(max(float(value), lo), hi)


def _fit_once(spec: ModelSpec, ev: Evidence, effects: list[str], params: list[str], start: dict):
    fixed = {k: v for k, v in FIXED.items() if k.partition(".")[0] in effects}
    bounds = {k: v for k, v in FIT_BOUNDS.items() if k in params}
    fit = FrequencyDomainFit(parameters=params, effects=effects, effect_params=fixed, start=start, max_iter=MAX_ITER,
                             bounds=bounds,
                             hold=1.0 / ev.fs, aliases=ALIASES, velocity_average=True)
    fit.fit(ev.frf_band, spec.plant, ev.operating_point)
    return fit.result_


def fit_frf(spec: ModelSpec, ev: Evidence, new: str | None) -> ModelSpec:
    """D, the chain's response parameters and (``new``'s) refitted on the band response.

    Several starts for the new effect's parameter (`EXTRA_STARTS`); the lowest ML cost wins.
    """
    effects = _frf_effects(spec) + ([new] if new and new not in spec.effects else [])
    params = ["D"] + [p for e in effects for p in FRF_PARAMETERS[e]]
    start = {p: _clip(p, spec.values[p]) for p in params if p in spec.values}
    start["D"] = float(spec.plant.D)
    starts = [start]
    for p in (FRF_PARAMETERS[new] if new else ()):
        q = _param_spec(p)
        base = spec.plant.K if p == "air_entrainment.K_eff" else q.default
        starts += [dict(start, **{p: _clip(p, f * base)}) for f in EXTRA_STARTS.get(p, ())]
    best, errors = None, []
    for i, st in enumerate(starts):
        if i > 0 and new != "air_entrainment" and (best is not None or i > 1):
            break  # one extra start only after a failure, except for the multimodal K_eff
        try:
            res = _fit_once(spec, ev, effects, params, st)
        except (SolverError, ParameterError) as exc:
            errors.append(exc)
            continue
        if best is None or res.cost < best.cost:
            best = res
    if best is None:
        raise errors[-1]
    values = {k: _clip(k, v) for k, v in best.effect_params.items() if k in params}
    out = ModelSpec(spec.plant.with_values(D=float(best.plant.D)), spec.effects, dict(spec.values),
                    dict(spec.line_amplitudes))
    return out.with_effect(new, values) if new else ModelSpec(out.plant, out.effects, {**out.values, **values},
                                                             out.line_amplitudes)


def fit_coulomb(spec: ModelSpec, ev: Evidence) -> ModelSpec:
    """C >= 0 by weighted least squares of the steady inputs (affine in C through the model's trim)."""
    base = spec.with_effect("coulomb_friction", {"coulomb_friction.C": 0.0})
    ref = spec.with_effect("coulomb_friction", {"coulomb_friction.C": C_REF})
    mb, mr = base.model(), ref.model()
    num = den = 0.0
    for item in ev.steady_inputs:
        u0 = steady_prediction(base, item.operating_point, mb)
        slope = (steady_prediction(ref, item.operating_point, mr) - u0) / C_REF
        se2 = np.square(item.u_se) + np.square(0.005 * u0)
        d = np.asarray(item.u_mean) - u0
        num += float(np.sum(slope * d / se2))
        den += float(np.sum(slope * slope / se2))
    hi = EFFECTS["coulomb_friction"].parameters[0].upper
    C = min(max(num / den, 0.0), hi) if den > 0 else 0.0
    return spec.with_effect("coulomb_friction", {"coulomb_friction.C": C})


def _replay_line(spec: ModelSpec, run, sim: Simulator, model: TransportModel, reel: int) -> float:
    """Order-1 amplitude [N] of the tension difference between e = E_REF on ``reel`` and e = 0."""
    p_vals = spec.parameters(model)
    w1, w2 = run.signals["omega1"][0], run.signals["omega2"][0]
    stretch = max(float(run.signals["T"][0]), 0.0) / spec.plant.K
    ys = []
    for e in (0.0, E_REF):
        vals = dict(p_vals, **{f"reel_eccentricity.e{reel}": e, f"reel_eccentricity.e{3 - reel}": 0.0})
        p = model.parameter_vector(spec.plant, vals)
        x0 = model.initial_state(spec.plant, run.r1, run.r2, w1, w2, stretch, vals)
        ys.append(sim.simulate(x0, run.u, p).y[:, 1])
    line = order_line(run.t, ys[1] - ys[0], run.signals[f"omega{reel}"], 0, reel)
    return 2.0 * math.sqrt(line.power) / line.n_points if line is not None else 0.0


def fit_eccentricity(spec: ModelSpec, ev: Evidence, dataset) -> ModelSpec:
    """The reel and e whose predicted once-per-revolution line best removes the measured lines."""
    base = ModelSpec(spec.plant, ("reel_eccentricity",), {"reel_eccentricity.phase1": 0.0})
    model = base.model()
    sim = Simulator(model, sample_time=1.0 / ev.fs, compile=False)
    best = None
    for reel in (1, 2):
        lines = [ln for ln in ev.lines if ln.reel == reel]
        if not lines:
            continue
        chosen = sorted(lines, key=lambda ln: -ln.ratio)[:ECC_RUNS]
        gains = [_replay_line(base, dataset.runs[ln.run], sim, model, reel) / E_REF for ln in chosen]
        gain = float(np.mean(gains))
        if not gain > 0:
            continue
        e = float(np.mean([ln.amplitude for ln in lines]) / gain)
        e = min(e, EFFECTS["reel_eccentricity"].parameters[0].upper)
        amps = {(ln.run, reel): e * gain for ln in lines}
        values = {"reel_eccentricity.e1": e if reel == 1 else 0.0, "reel_eccentricity.e2": e if reel == 2 else 0.0}
        cand = spec.with_effect("reel_eccentricity", values, line_amplitudes=amps)
        a = assess(cand, ev)
        if best is None or a.chi2.get("lines", 0.0) < best[1]:
            best = (cand, a.chi2.get("lines", 0.0))
    if best is None:
        raise SolverError("no order line could be scaled to an eccentricity (replay gave no line)", "no_line")
    return best[0]


def reported(spec: ModelSpec, effect: str) -> dict[str, object]:
    """The spec's reported parameters of ``effect`` (diagnosis.md)."""
    cls = EFFECTS[effect]
    values = {k: v for k, v in spec.values.items() if k.startswith(effect + ".")}
    out = cls().report(values)
    return {k: (int(v) if k == "reel" else float(v)) for k, v in out.items()}


def try_effect(effect: str, spec: ModelSpec, before: Assessment, ev: Evidence, dataset) -> Candidate:
    """Fit ``effect`` on top of ``spec``; the candidate is scored later, with its rivals (`score_step`)."""
    m = before.misfit
    try:
        if effect in FRF_PARAMETERS:
            cand = fit_frf(spec, ev, effect)
            k = len(FRF_PARAMETERS[effect])
        elif effect == "coulomb_friction":
            cand, k = fit_coulomb(spec, ev), 1
        elif effect == "reel_eccentricity":
            cand, k = fit_eccentricity(spec, ev, dataset), 2
        else:
            raise ParameterError(f"the diagnosis has no fitting rule for effect {effect!r}")
        after = assess(cand, ev)
    except (SolverError, ParameterError, np.linalg.LinAlgError) as exc:
        return Candidate(effect, None, {}, m, m, 0.0, 0.0, 0, 0, 0.0, False, None, f"fit failed: {exc}")
    m1 = after.misfit
    shrink = 1.0 - m1 / m if m > 0 else 0.0
    return Candidate(effect, cand, reported(cand, effect), m, m1, shrink, 0.0, k, 0, 0.0, False, after)


def score_step(cands: Sequence[Candidate], before: Assessment) -> list[Candidate]:
    """LR, score and significance of each candidate of one step (module doc).

    The dispersion of block b is common to the step: s_b = max(1, min(chi2_b/dof_b) over the model
    before and every candidate), the best model's residual variance, as in an F test against the
    fullest model; a per-candidate dispersion would let a candidate that spoils one block (a sensor
    lag leaving the speed channels unexplained) discount its own failure.
    """
    fitted = [c for c in cands if c.assessment is not None]
    disp = {}
    for b, c2 in before.chi2.items():
        dof = max(before.dof[b], 1)
        disp[b] = max(1.0, min([c2 / dof] + [c.assessment.chi2[b] / dof for c in fitted]))
    out = []
    for c in cands:
        if c.assessment is None:
            out.append(c)
            continue
        lr = sum((c2 - c.assessment.chi2[b]) / disp[b] for b, c2 in before.chi2.items())
        n = sum(before.dof.values())
        penalty = c.k * math.log(max(n, 2))
        score = lr - penalty
        threshold = float(stats.chi2.ppf(SIGNIFICANCE, c.k))
        significant = bool(lr > threshold and score > 0 and c.shrink >= MIN_SHRINK)
        note = "" if significant else (f"not significant: LR = {lr:.3g} (needs > {threshold:.3g} and > "
                                       f"{c.k} ln n = {penalty:.3g}), shrink {c.shrink:.3f} (needs >= {MIN_SHRINK})")
        out.append(dataclasses.replace(c, lr=lr, n=n, score=score, significant=significant, note=note))
    return out


def baseline(ev: Evidence, progress: Callable[[str], None] | None = None) -> ModelSpec:
    """M0: the nominal model with D refitted on the response (the [plant] model without one)."""
    spec = ModelSpec(ev.plant)
    if ev.frf_band is not None:
        _progress(progress, "baseline: nominal model with D refitted")
        spec = fit_frf(spec, ev, None)
    return spec


def replay(spec: ModelSpec, fs: float):
    """``predict(run) -> T`` [N]: the run's measured inputs through ``spec`` from its measured start."""
    model = spec.model()
    sim = Simulator(model, sample_time=1.0 / fs, compile=False)
    vals = spec.parameters(model)
    p = model.parameter_vector(spec.plant, vals)

    def predict(run):
        T0 = max(float(run.signals["T"][0]), 0.0)
        x0 = model.initial_state(spec.plant, run.r1, run.r2, run.signals["omega1"][0], run.signals["omega2"][0],
                                 T0 / spec.plant.K, vals)
        return sim.simulate(x0, run.u, p).y[:, 1]

    return predict


def which(ev: Evidence, dataset, testable: Sequence[str], progress: Callable[[str], None] | None = None,
          base_spec: ModelSpec | None = None) -> WhichResult:
    """Rank every testable effect on M0 (``base_spec``, default `baseline`) and build the greedy chain."""
    base_spec = base_spec or baseline(ev, progress)
    base = assess(base_spec, ev)
    current, current_a = base_spec, base
    ranking: list[Candidate] = []
    chain: list[Candidate] = []
    for step in range(MAX_CHAIN):
        cands = []
        for name in testable:
            if name in current.effects:
                continue
            _progress(progress, f"step {step + 1}: trying {name}")
            c = try_effect(name, current, current_a, ev, dataset)
            _progress(progress, f"step {step + 1}: {name}: misfit {c.misfit_before:.4g} -> {c.misfit_after:.4g}"
                                + (f" ({c.note})" if c.note else ""))
            cands.append(c)
        cands = sorted(score_step(cands, current_a), key=lambda c: -c.score)
        if step == 0:
            ranking = cands
        winners = [c for c in cands if c.significant]
        if not winners:
            break
        pick = winners[0]
        chain.append(pick)
        current, current_a = pick.spec, pick.assessment
    return WhichResult(base_spec, base, tuple(ranking), tuple(chain), current, current_a)
