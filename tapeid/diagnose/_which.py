"""Which effect: the fitting engine's selection on the response, then friction and eccentricity; rank, chain.

Baseline M0: the nominal model (the dataset's ``[plant]``) with the tape damping D refitted (D is
poorly known). K is held at the ``[plant]`` value: on noise-injection data at one speed a wrong
K and air entrainment are the same thing, so the fitted stiffness is reported as air
entrainment's K_eff, the spring constant at the dataset's operating point (`adequacy` says that
the data cannot separate them).

The effects that change the small-signal response (air entrainment as K, the input and
measurement delays, the sensor and amplifier lags, the torque ratio) are chosen by the one
structure selection of `tapeid.ident._selection` — the same engine, rules and trials as
``tapeid identify`` (nested trials from the parent's optimum, forward selection by the
likelihood ratio, significance against the scatter between runs, backward elimination) — on the
diagnosis's band of the response. Its first step (each effect added to M0) is the ranking's entry
for that effect.

In the one analysis (`tapeid.diagnose.analyse`) that selection is identify's: the diagnosis
takes the identification's response, engine problem, run replicates, structure and fit
(`_from_identification`; air entrainment when its fitted K lies below the [plant] value by more
than `AIR_RESOLUTION`), so that a parameter has one value in every output, and its ranking of
the response effects is read from the identification's trials (`_ranking_from_trials`: each
effect as its first trial fitted it). Without an identification it runs the selection itself.

The diagnosis's own rules on the engine's answer:

* air entrainment only softens the span: a fitted spring constant not below (1 - `AIR_RESOLUTION`)
  K is dropped and the rest refitted (`_drop_stiff_air`);
* when the selected response model still misses the response beyond its acceptance level, one
  exchange step (`exchange`): each member replaced by each other candidate, the best set if its
  likelihood ratio is significant, then the engine's forward selection and elimination again
  from it (forward selection can take, for a delay and a lag summed on T, the wrong one first);
* the response effects are kept only when they shrink the response blocks' misfit by
  `MIN_SHRINK` without spoiling another block (`_not_helping`): on an effect outside the library
  (a load-cell peak) the engine's likelihood ratio takes a torque ratio of 1.4 that spoils the
  steady inputs; then the chain is empty and the answer `unexplained` (`tapeid.diagnose._verdict`).

Then, on top of that model, the effects seen by other evidence:

* coulomb_friction C: weighted least squares of the steady inputs against the model's trim,
  which is affine in C (two trims give the slope);
* reel_eccentricity (reel, e): the model is linear in small e; the measured inputs of a few runs
  are replayed through the model with a reference e and without, the order-1 tension line of the
  difference scales the measured line amplitude (in the tension residual, `residual_lines`) to e;
  the reel whose fitted line removes more of the measured lines is reported.

Score of every candidate: the likelihood-ratio statistic LR = sum over evidence blocks of
(chi2_before - chi2_after)/s_b, s_b the block's dispersion of the best model of the step (a
quasi-likelihood correction, as in an F test; see `score_step`), minus the BIC penalty k ln(n).
Friction and eccentricity are significant when LR exceeds the 99.9 % chi-square quantile with k
degrees of freedom, the score is positive and the misfit shrinks by at least `MIN_SHRINK`; the
response effects are significant when the engine takes them.
"""

from __future__ import annotations

__all__ = ["WhichResult", "which"]

import dataclasses
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from scipy import special  # chi-square tails (scipy.stats costs half a second to import)

from tapeid.diagnose._adequacy import effects_tested_by
from tapeid.diagnose._compare import Assessment, ModelSpec, assess, start_state, steady_prediction
from tapeid.diagnose._evidence import Evidence, band_of, order_line, residual_lines
from tapeid.diagnose._verdict import block_limit
from tapeid.errors import ParameterError, SolverError
from tapeid.ident import (
    ProblemData,
    Selector,
    Trial,
    engine_problem,
    leave_one_out,
    neutral_value,
)
from tapeid.model import (
    EFFECTS,
    FREQUENCY_RESPONSE,
    LINES,
    STEADY_INPUTS,
    Simulator,
    TransportModel,
    delay_effects,
    response_slots,
    spring_effect,
)

#: The effects the engine selects on the response (air entrainment as the spring constant K): the
#: registry's at import (`effects_tested_by` reads it when called).
FRF_EFFECTS: tuple[str, ...] = effects_tested_by(FREQUENCY_RESPONSE)
MIN_SHRINK = 0.2
MAX_CHAIN = 4
SIGNIFICANCE = 0.999
#: Reference values for the linear (in the parameter) effects.
E_REF = 5e-6
C_REF = 1e-3
#: Runs replayed per reel to scale the eccentricity line.
ECC_RUNS = 2
#: Air entrainment only softens the span: a fitted spring constant above (1 - AIR_RESOLUTION) K
#: is no air film (a K a little above the [plant] value on data from an independent simulator
#: of a 15 um tape was otherwise reported as air entrainment with K_eff = K).
AIR_RESOLUTION = 0.02
#: The evidence block (`tapeid.diagnose._compare.assess`) of each kind of evidence outside the response.
BLOCK_OF = MappingProxyType({LINES: "lines", STEADY_INPUTS: "steady"})


def own_block(effect: str) -> str | None:
    """The evidence block an effect seen outside the response shows in (`score_step`)."""
    return next((BLOCK_OF[k] for k in BLOCK_OF if effect in effects_tested_by(k)), None)


def _one(evidence: str) -> str:
    """The one effect the diagnosis tests with ``evidence`` (friction by the steady inputs,
    eccentricity by the lines); a fitting rule is written for it."""
    names = effects_tested_by(evidence)
    if len(names) != 1:
        raise ParameterError(f"the diagnosis has one fitting rule for {evidence}; the library has {names}")
    return names[0]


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
    """Baseline, the first-step ranking (every effect tried on M0), the chain and the engine's trials."""

    baseline: ModelSpec
    baseline_assessment: Assessment
    ranking: tuple[Candidate, ...]
    chain: tuple[Candidate, ...]
    final: ModelSpec
    final_assessment: Assessment
    trials: tuple[Trial, ...] = ()
    #: what the diagnosis did with the engine's selection (a member dropped, a chain rejected)
    notes: tuple[str, ...] = ()
    #: the evidence the chain was scored on (its tension lines those the response chain's replay leaves)
    evidence: Evidence | None = None


def _progress(progress, text):
    if progress is not None:
        progress(text)


@dataclass(frozen=True, eq=False)
class ResponseFit:
    """The engine on the diagnosis's band of the response: problem, data and the run replicates."""

    problem: object
    data: ProblemData
    replicates: tuple[ProblemData, ...]


def response_fit(ev: Evidence, dataset) -> ResponseFit:
    """The engine problem (built once per grid, cached) with this dataset's response, and the
    delete-one-run replicates of the same band."""
    band = ev.frf_band
    problem = engine_problem(band.freqs_hz, 1.0 / ev.fs, ev.plant, ev.operating_point)
    data = problem.data(band.response, band.covariance, ev.plant, ev.operating_point)
    lo, hi = float(band.freqs_hz.min()), float(band.freqs_hz.max())
    replicates = leave_one_out(problem, data, dataset, ev.frf.estimator,
                               lambda f: band_of(f, (lo, hi), ev.excluded_hz)) \
        if dataset is not None else ()
    return ResponseFit(problem, data, replicates)


def _from_identification(selector: Selector, selection, candidates: Sequence[str], ev: Evidence,
                         notes: list[str]):
    """The identification's structure and fit as the diagnosis's response chain (one selection for
    every command): its effects, and air entrainment when its spring constant lies below (1 -
    `AIR_RESOLUTION`) K of ``[plant]`` (an air film only softens the span). Returns (members,
    solution) in the diagnosis's parametrisation (D required, K an air-entrainment slot): one solve
    from the identification's optimum (K at the [plant] value when there is no air film)."""
    id_members, id_sol, _ = selection
    air = spring_effect()
    soft = id_sol.value("K") <= (1.0 - AIR_RESOLUTION) * ev.plant.K
    members = ([air] if soft and air in candidates else []) \
        + [m for m in id_members if m in candidates]
    start = {s_: id_sol.value(s_) for s_ in id_sol.slots}
    if not soft:
        start["K"] = neutral_value("K", ev.plant)
        notes.append(f"{air} not in the chain: the fitted spring constant {id_sol.value('K'):.4g} N/m is "
                     f"not below the [plant] K = {ev.plant.K:.4g} N/m by more than {AIR_RESOLUTION:.0%}; the "
                     "chain's values are refitted with K at the [plant] value")
    free = ("D",) + tuple(slot for m in members for slot in response_slots(m))
    sol, _ = selector.best_of([start], free)
    if sol is None:
        raise SolverError("the identification's structure could not be refitted for the diagnosis", "failed")
    return members, sol


def _ranking_from_trials(selection, candidates: Sequence[str], members: Sequence[str], ev: Evidence,
                         base: Assessment) -> list[Candidate]:
    """The ranking's response effects from the identification's selection (no second fit): each
    effect as its first trial fitted it (the start structure for the effects it holds, step 1 for
    the others; air entrainment from the start's spring constant), assessed on every block."""
    _, _, trials = selection
    air = spring_effect()
    response_effects = effects_tested_by(FREQUENCY_RESPONSE)
    start = next((t for t in trials if t.action == "start" and t.cost is not None), None)
    out = []
    for effect in candidates:
        if effect == air:
            t = start
        elif start is not None and effect in start.structure:
            t = start
        else:
            t = next((t for t in trials if t.step == 1 and t.action == "add" and t.effect == effect), None)
        if t is None or t.cost is None or t.decision == "failed":
            m = base.misfit
            out.append(Candidate(effect, None, {}, m, m, 0.0, 0.0, 0, 0, 0.0, False, None,
                                 "not tried by the identification's selection" if t is None else
                                 f"fit failed: {t.note}"))
            continue
        soft = float(t.values["K"]) <= (1.0 - AIR_RESOLUTION) * ev.plant.K
        if effect == air:
            trial_members = [air]
        else:
            trial_members = ([air] if soft else []) + [x for x in t.structure if x in response_effects]
        spec = spec_of(t.values, trial_members, ev)
        after = assess(spec, ev)
        m = base.misfit
        shrink = 1.0 - after.misfit / m if m > 0 else 0.0
        taken = effect in members
        note = ("" if taken else "not in the identification's structure") + \
            f" (as fitted by the identification's {'start' if t is start else 'step 1'}: " \
            f"{' + '.join(trial_members)})"
        lr = t.lr
        if t is start:
            # the start structure was not added, so its trial has no ratio: an effect of it is scored
            # by the backward step that tried to drop it (its ratio against the structure without it)
            drop = next((d for d in trials if d.action == "drop" and d.effect == effect and d.lr is not None), None)
            lr = drop.lr if drop is not None else None
        out.append(Candidate(effect, spec, reported(spec, effect, ev.operating_point), m, after.misfit, shrink,
                             float(lr or 0.0), 1, 0, 0.0, taken, after, note.strip()))
    return out


def spec_of(values: Mapping[str, float], members: Sequence[str], ev: Evidence) -> ModelSpec:
    """The `ModelSpec` of engine slot values: D fitted, and each member's parameters
    (`LibraryEffect.from_response`: air entrainment's K_eff from the fitted spring constant at the
    dataset's operating point)."""
    plant = ev.plant.with_values(D=float(values["D"]))
    out = {}
    for m in members:
        out.update(EFFECTS[m].from_response(values, ev.plant, ev.operating_point))
    return ModelSpec(plant, tuple(members), out)


def fit_coulomb(spec: ModelSpec, ev: Evidence) -> ModelSpec:
    """C >= 0 by weighted least squares of the steady inputs (affine in C through the model's trim)."""
    name = _one(STEADY_INPUTS)
    q = next(q for q in EFFECTS[name].parameters if q.seen_by(STEADY_INPUTS))
    key = f"{name}.{q.name}"
    base = spec.with_effect(name, {key: 0.0})
    ref = spec.with_effect(name, {key: C_REF})
    mb, mr = base.model(), ref.model()
    num = den = 0.0
    for item in ev.steady_inputs:
        u0 = steady_prediction(base, item.operating_point, mb)
        slope = (steady_prediction(ref, item.operating_point, mr) - u0) / C_REF
        se2 = np.square(item.u_se) + np.square(0.005 * u0)
        d = np.asarray(item.u_mean) - u0
        num += float(np.sum(slope * d / se2))
        den += float(np.sum(slope * slope / se2))
    C = min(max(num / den, 0.0), q.upper) if den > 0 else 0.0
    return spec.with_effect(name, {key: C})


def _replay_line(spec: ModelSpec, run, sim: Simulator, model: TransportModel, reel: int) -> float:
    """Order-1 amplitude [N] of the tension difference between e = E_REF on ``reel`` and e = 0."""
    p_vals = spec.parameters(model)
    w1, w2 = run.signals["omega1"][0], run.signals["omega2"][0]
    T0 = max(float(run.signals["T"][0]), 0.0)
    ys = []
    name = _one(LINES)
    for e in (0.0, E_REF):
        vals = dict(p_vals, **{f"{name}.{k}": v for k, v in EFFECTS[name].from_report(reel, e).items()})
        p = model.parameter_vector(spec.plant, vals)
        x0 = start_state(model, spec.plant, run.r1, run.r2, w1, w2, T0, vals, p)
        ys.append(sim.simulate(x0, run.u, p).y[:, 1])
    line = order_line(run.t, ys[1] - ys[0], run.signals[f"omega{reel}"], 0, reel)
    return 2.0 * math.sqrt(line.power) / line.n_points if line is not None else 0.0


def _with_friction(spec: ModelSpec, ev: Evidence, allowed: bool = True) -> ModelSpec:
    """``spec`` with its Coulomb friction fitted to the steady inputs when it has none yet (and
    ``allowed``): a replay of the measured inputs that is to hold the reels' speeds needs it,
    whether or not friction is significant enough to join the chain (C near 0 changes nothing)."""
    if _one(STEADY_INPUTS) in spec.effects or not allowed or not ev.steady_inputs:
        return spec
    return fit_coulomb(spec, ev)


def fit_eccentricity(spec: ModelSpec, ev: Evidence, dataset) -> ModelSpec:
    """The reel and e whose predicted once-per-revolution line best removes the measured lines."""
    # the replay carries the chain's effects that set the reels' speeds (friction, a torque ratio):
    # without them the open-loop replay of the measured inputs drifts off the measured speed, and
    # the ripple, tracked in the measured reel angle, smears (a 17-fold e with 3 mN m of friction)
    # (and the sensor lag, which attenuates the measured line: 0.55 at 30 Hz with 8 ms, the air
    # film's softer spring and the amplifier lag; a pure delay leaves the amplitude as it is)
    # (friction fitted to the steady inputs even before it joins the chain: an eccentricity tried
    # first replayed without it gave e 4-7 times too large with 2.5 mN m of friction)
    # (every effect of the chain but the pure delays and the eccentricity itself)
    ecc = _one(LINES)
    ref = _with_friction(spec, ev)
    keep = tuple(e for e in ref.effects if e not in delay_effects() and e != ecc)
    vals = {k: v for k, v in ref.values.items() if k.partition(".")[0] in keep}
    base = ModelSpec(spec.plant, keep + (ecc,), vals)
    model, sim, _, _ = base.replayer(ev.fs)  # (the eccentricity's values change per replay, not its lags)
    best = None
    for reel in (1, 2):
        lines = [ln for ln in ev.lines if ln.reel == reel]
        if not lines:
            continue
        # the line per unit e depends on the run's radii and speed: a gain per kind of run (the
        # noise runs share one operating point, a steady run has radii of its own), e from the
        # kind with the most lines, each line predicted with its own kind's gain
        groups: dict[str, list] = {}
        for ln in lines:
            groups.setdefault(dataset.runs[ln.run].kind, []).append(ln)
        gain_of = {}
        for kind, lns in groups.items():
            chosen = sorted(lns, key=lambda ln: -ln.ratio)[:ECC_RUNS]
            g = float(np.mean([_replay_line(base, dataset.runs[ln.run], sim, model, reel) / E_REF for ln in chosen]))
            if g > 0:
                gain_of[kind] = g
        if not gain_of:
            continue
        main = max(gain_of, key=lambda k: len(groups[k]))
        e = float(np.mean([ln.amplitude for ln in groups[main]]) / gain_of[main])
        e = min(e, EFFECTS[ecc].parameters[0].upper)
        amps = {(ln.run, reel): e * gain_of.get(kind, gain_of[main]) for kind, lns in groups.items() for ln in lns}
        values = {f"{ecc}.{k}": v for k, v in EFFECTS[ecc].from_report(reel, e).items()}
        cand = spec.with_effect(ecc, values, line_amplitudes=amps)
        a = assess(cand, ev)
        if best is None or a.chi2.get("lines", 0.0) < best[1]:
            best = (cand, a.chi2.get("lines", 0.0))
    if best is None:
        raise SolverError("no order line could be scaled to an eccentricity (replay gave no line)", "no_line")
    return best[0]


def reported(spec: ModelSpec, effect: str, op=None) -> dict[str, object]:
    """The spec's reported parameters of ``effect`` (diagnosis.md); air entrainment's K_eff is the
    spring constant at the operating point ``op`` (the dataset's) when given."""
    cls = EFFECTS[effect]
    values = {k: v for k, v in spec.values.items() if k.partition(".")[0] == effect}
    out = cls.reported_at(values, spec.plant, op)
    return {k: (int(v) if k == "reel" else float(v)) for k, v in out.items()}


def try_effect(effect: str, spec: ModelSpec, before: Assessment, ev: Evidence, dataset) -> Candidate:
    """Fit ``effect`` on top of ``spec``; the candidate is scored later, with its rivals (`score_step`)."""
    m = before.misfit
    try:
        if effect in effects_tested_by(STEADY_INPUTS):
            cand, k = fit_coulomb(spec, ev), 1
        elif effect in effects_tested_by(LINES):
            cand, k = fit_eccentricity(spec, ev, dataset), 2
        else:
            raise ParameterError(f"the diagnosis has no fitting rule for effect {effect!r}")
        after = assess(cand, ev)
    except (SolverError, ParameterError, np.linalg.LinAlgError) as exc:
        return Candidate(effect, None, {}, m, m, 0.0, 0.0, 0, 0, 0.0, False, None, f"fit failed: {exc}")
    m1 = after.misfit
    shrink = 1.0 - m1 / m if m > 0 else 0.0
    return Candidate(effect, cand, reported(cand, effect, ev.operating_point), m, m1, shrink, 0.0, k, 0, 0.0, False,
                     after)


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
        threshold = float(special.chdtri(c.k, 1.0 - SIGNIFICANCE))
        # the shrink of the effect's own block counts too: a ripple left in the lines alone moves
        # the misfit (a mean over four blocks) by less than MIN_SHRINK when everything else fits
        own = own_block(c.effect)
        shrink = c.shrink
        if own in before.chi2 and before.chi2[own] > 0:
            shrink = max(shrink, 1.0 - math.sqrt(max(c.assessment.chi2[own], 0.0) / before.chi2[own]))
        significant = bool(lr > threshold and score > 0 and shrink >= MIN_SHRINK)
        note = "" if significant else (f"not significant: LR = {lr:.3g} (needs > {threshold:.3g} and > "
                                       f"{c.k} ln n = {penalty:.3g}), shrink {c.shrink:.3f} (needs >= {MIN_SHRINK})")
        out.append(dataclasses.replace(c, lr=lr, n=n, score=score, significant=significant, note=note))
    return out


def baseline(ev: Evidence, progress: Callable[[str], None] | None = None) -> ModelSpec:
    """M0: the nominal model with D refitted on the response (the [plant] model without one)."""
    if ev.frf_band is None:
        return ModelSpec(ev.plant)
    _progress(progress, "baseline: nominal model with D refitted")
    rf = response_fit(ev, None)
    sol = Selector(rf.problem, rf.data, ("D",)).fit_start([])
    return spec_of({"D": sol.value("D")}, (), ev)


def replay(spec: ModelSpec, fs: float):
    """``predict(run) -> T`` [N]: the run's measured inputs through ``spec`` from its measured start."""
    model, sim, vals, p = spec.replayer(fs)

    def predict(run):
        T0 = max(float(run.signals["T"][0]), 0.0)
        x0 = start_state(model, spec.plant, run.r1, run.r2, run.signals["omega1"][0], run.signals["omega2"][0], T0,
                         vals, p)
        return sim.simulate(x0, run.u, p).y[:, 1]

    return predict


def _trial_candidate(t: Trial, ev: Evidence, before: Assessment, members: Sequence[str]) -> Candidate:
    """A candidate from an engine trial: its model assessed on every block of evidence."""
    m = before.misfit
    if t.cost is None or t.decision == "failed":
        return Candidate(t.effect, None, {}, m, m, 0.0, 0.0, 0, 0, 0.0, False, None, f"fit failed: {t.note}")
    spec = spec_of(t.values, list(members), ev)
    after = assess(spec, ev)
    shrink = 1.0 - after.misfit / m if m > 0 else 0.0
    note = "" if t.decision == "taken" else t.note
    return Candidate(t.effect, spec, reported(spec, t.effect, ev.operating_point), m, after.misfit, shrink,
                     float(t.lr or 0.0), 1, 0, 0.0, t.decision == "taken", after, note)


def _drop_stiff_air(selector: Selector, members: list[str], sol, ev: Evidence, notes: list[str]):
    """Air entrainment with a spring constant not below (1 - `AIR_RESOLUTION`) K is no air film:
    the rest refitted without it (K at the [plant] value)."""
    air = spring_effect()
    if air not in members or sol.value("K") <= (1.0 - AIR_RESOLUTION) * ev.plant.K:
        return members, sol
    rest = [m for m in members if m != air]
    start = {s_: sol.value(s_) for s_ in sol.slots}
    start["K"] = neutral_value("K", ev.plant)
    free = ("D",) + tuple(slot for m in rest for slot in response_slots(m))
    refit, _ = selector.best_of([start], free)
    if refit is None:
        return members, sol
    notes.append(f"{air} dropped: the fitted spring constant {sol.value('K'):.4g} N/m is not "
                 f"below the [plant] K = {ev.plant.K:.4g} N/m by more than {AIR_RESOLUTION:.0%} "
                 "(an air film only softens the span)")
    return rest, refit


RESPONSE_BLOCKS = ("frf", "frf_V")


def _not_helping(before: Assessment, after: Assessment) -> str:
    """Why the response effects of ``after`` do not help (empty when they do): the response
    blocks' misfit must shrink by `MIN_SHRINK`, and no other block (lines, steady inputs) may be
    pushed above its acceptance level and its former value (a torque ratio of 1.4 fitted to a
    load-cell peak spoils the steady inputs)."""
    def resp(a):
        per = [a.chi2[b] / a.dof[b] for b in RESPONSE_BLOCKS if a.dof.get(b, 0) > 0]
        return math.sqrt(sum(per) / len(per)) if per else 0.0

    r0, r1 = resp(before), resp(after)
    if r1 > (1.0 - MIN_SHRINK) * r0:
        return f"the response misfit {r0:.4g} -> {r1:.4g} does not shrink by {MIN_SHRINK:.0%}"
    for b, c2 in after.chi2.items():
        if b in RESPONSE_BLOCKS or after.dof[b] <= 0:
            continue
        x0, x1 = before.chi2[b] / before.dof[b], c2 / after.dof[b]
        if x1 > max(block_limit(after.dof[b]), 2.0 * x0):
            return f"they spoil the {b} block (chi2/dof {x0:.3g} -> {x1:.3g})"
    return ""


def _response_adequate(spec: ModelSpec, ev: Evidence) -> bool:
    """The spec's u->T and u->V response blocks within their acceptance level (`verdict.block_limit`)."""
    a = assess(spec, ev)
    return all(a.chi2[b] / a.dof[b] <= block_limit(a.dof[b]) for b in ("frf", "frf_V") if a.dof.get(b, 0) > 0)


def exchange(selector: Selector, members: Sequence[str], sol, candidates: Sequence[str], ev: Evidence,
             progress=None):
    """One exchange step when the selected response model still misses the data: each member in
    turn replaced by each other candidate (the rest refitted without it, then the candidate added
    as a nested trial with its screened starts); the set of the lowest cost if it beats the
    selection's by a significant likelihood ratio (forward selection can take, for a delay and a
    lag summed on T, the wrong one first and never undo it), else None."""
    plant = ev.plant
    best_cost, best = sol.cost, None
    def reduced_without(removed):
        """The selection's model refitted without the ``removed`` members (theirs at neutral)."""
        rest = [x for x in members if x not in removed]
        start = {s_: sol.value(s_) for s_ in sol.slots}
        for m in removed:
            for slot in response_slots(m):
                start[slot] = neutral_value(slot, plant)
        free = ("D",) + tuple(slot for x in rest for slot in response_slots(x))
        return rest, selector.best_of([start], free)[0]

    for m in members:
        rest, reduced = reduced_without((m,))
        if reduced is None:
            continue
        for c in candidates:
            if c in members:
                continue
            _progress(progress, f"exchange: {m} -> {c}")
            new, _ = selector.add(reduced, rest, c, 99)
            if new is not None and new.cost < best_cost:
                best_cost, best = new.cost, (rest + [c], new)
    if best is None and len(members) >= 2:
        # a pair exchanged (a delay and a lag mirrored between the input and the measurement:
        # T sees the same, only V tells them apart, and no single exchange improves)
        for pair in itertools.combinations(members, 2):
            rest, reduced = reduced_without(pair)
            if reduced is None:
                continue
            others = [c for c in candidates if c not in members]
            for c1, c2 in itertools.combinations(others, 2):
                _progress(progress, f"exchange: {' + '.join(pair)} -> {c1} + {c2}")
                mid, _ = selector.add(reduced, rest, c1, 99)
                if mid is None:
                    continue
                new, _ = selector.add(mid, rest + [c1], c2, 99)
                if new is not None and new.cost < best_cost:
                    best_cost, best = new.cost, (rest + [c1, c2], new)
    if best is None:
        return None
    disp = max(1.0, 2 * best_cost / selector.dof(best[1].free))
    return best if 2 * (sol.cost - best_cost) / disp > selector.threshold else None


def _final_candidate(effect: str, members: Sequence[str], sol, ev: Evidence, before: Assessment,
                     note: str = "came in by an exchange (final fit's values)") -> Candidate:
    """A chain step from the final fit's values of ``members`` (the effects up to ``effect``)."""
    spec = spec_of({s_: sol.value(s_) for s_ in sol.free}, list(members), ev)
    after = assess(spec, ev)
    m = before.misfit
    shrink = 1.0 - after.misfit / m if m > 0 else 0.0
    return Candidate(effect, spec, reported(spec, effect, ev.operating_point), m, after.misfit, shrink, 0.0, 1, 0,
                     0.0, True, after, note)


def which(ev: Evidence, dataset, testable: Sequence[str], progress: Callable[[str], None] | None = None,
          base_spec: ModelSpec | None = None, response: ResponseFit | None = None,
          selection: tuple | None = None) -> WhichResult:
    """Rank every testable effect on M0 and build the chain: the engine's selection on the response,
    then friction and eccentricity greedily on top (module doc).

    ``response``: the engine problem, data and replicates the identification fitted (reused, not
    rebuilt); ``selection``: the identification's ``(structure, solution)``, taken as the response
    chain instead of a second selection (`_from_identification`)."""
    base_spec = base_spec or baseline(ev, progress)
    base = assess(base_spec, ev)
    frf_effects = effects_tested_by(FREQUENCY_RESPONSE)
    frf = [e for e in testable if e in frf_effects]
    others = [e for e in testable if e not in frf_effects]
    ranking: list[Candidate] = []
    chain: list[Candidate] = []
    current, current_a, trials = base_spec, base, ()
    notes: list[str] = []
    if frf and ev.frf_band is not None:
        rf = response or response_fit(ev, dataset)
        selector = Selector(rf.problem, rf.data, ("D",), progress=progress, replicates=rf.replicates)
        if selection is not None:
            members, sol = _from_identification(selector, selection, frf, ev, notes)
            trials = tuple(selection[2])
        else:
            sel = selector.run([], frf)
            trials = sel.trials
            members, sol = list(sel.members), sel.solution
        members, sol = _drop_stiff_air(selector, members, sol, ev, notes)
        if selection is not None:
            ranking = _ranking_from_trials(selection, frf, members, ev, base)
        else:
            step1 = [t for t in trials if t.step == 1 and t.action == "add"]
            ranking = [_trial_candidate(t, ev, base, [t.effect]) for t in step1]
        selected = spec_of({s_: sol.value(s_) for s_ in sol.free}, members, ev) if members else None
        # the exchange only where the selection helps but misses (a wrong member); not where
        # nothing of the library helps (an effect outside it: dozens of wasted refits)
        if members and not _not_helping(base, assess(selected, ev)) and not _response_adequate(selected, ev):
            swapped = exchange(selector, members, sol, frf, ev, progress)
            if swapped is not None:
                old_members = list(members)
                sel2 = selector.run(swapped[0], frf)
                if sel2.solution.cost <= swapped[1].cost * (1 + 1e-6):
                    new_members, new_sol = list(sel2.members), sel2.solution
                else:  # the restart missed the exchange's optimum: eliminate from it instead
                    new_members, new_sol = selector.eliminate(list(swapped[0]), swapped[1], 100)
                notes.append(f"exchange: {' + '.join(old_members)} missed the response; "
                             f"{' + '.join(swapped[0])} fits it better ({' + '.join(new_members)} after "
                             "forward selection and elimination)")
                members, sol = _drop_stiff_air(selector, list(new_members), new_sol, ev, notes)
                trials = tuple(selector.trials) if selection is None else tuple(selection[2]) + tuple(selector.trials)
        # the chain: the final members in the order they were found, each step as fitted when added
        # (a member that came in by an exchange: the final fit's values)
        prev = base
        seen: list[str] = []
        for t in (trials if selection is None else ()):  # the identification's joint fit: its values
            if t.decision == "taken" and t.effect in members and t.effect not in seen:
                seen.append(t.effect)
                c = _trial_candidate(t, ev, prev, [x for x in t.structure if x in members])
                chain.append(c)
                prev = c.assessment or prev
        for m in members:
            if m not in seen:
                seen.append(m)
                c = _final_candidate(m, seen, sol, ev, prev) if selection is None else _final_candidate(
                    m, seen, sol, ev, prev, "the identification's joint fit (its values)")
                chain.append(c)
                prev = c.assessment or prev
        if members:
            cand = spec_of({s_: sol.value(s_) for s_ in sol.free}, members, ev)
            cand_a = assess(cand, ev)
            why = _not_helping(base, cand_a)
            if not why:
                current, current_a = cand, cand_a
            else:
                # the engine's likelihood ratio took them on the response, but they do not bring the
                # model closer to the data: not an explanation
                notes.append(f"the response effects {' + '.join(members)} selected on the frequency response are "
                             f"not kept: {why}")
                chain = []
    if ev.lines and any(e in effects_tested_by(LINES) for e in others):
        # the lines the response chain's replay leaves: under feedback the measured inputs carry the
        # controller's reaction to a ripple, and only a model with the chain's response (its lags,
        # air film, delays) removes it at the line's frequency; against the nominal replay an
        # amplifier lag left a third of the line in the residual (e 20-30 % off)
        ref = _with_friction(current, ev, allowed=any(e in effects_tested_by(STEADY_INPUTS) for e in others))
        if ref.effects:
            ev = residual_lines(ev, dataset, replay(ref, ev.fs))
            base, current_a = assess(base_spec, ev), assess(current, ev)
    # friction and eccentricity, on the base for the ranking and greedily on the chain's model
    first = [try_effect(name, base_spec, base, ev, dataset) for name in others]
    ranking += score_step(first, base) if first else []
    for _ in range(MAX_CHAIN):
        cands = []
        for name in others:
            if name in current.effects:
                continue
            _progress(progress, f"trying {name} on top of {' + '.join(current.effects) or 'the nominal model'}")
            cands.append(try_effect(name, current, current_a, ev, dataset))
        winners = [c for c in sorted(score_step(cands, current_a), key=lambda c: -c.score) if c.significant]
        if not winners:
            break
        chain.append(winners[0])
        current, current_a = winners[0].spec, winners[0].assessment
    ranking = _ranked(ranking, base, {c.effect for c in chain})
    return WhichResult(base_spec, base, tuple(ranking), tuple(chain), current, current_a, tuple(trials),
                       tuple(notes), ev)


def _ranked(ranking: list[Candidate], base: Assessment, chain: set[str]) -> list[Candidate]:
    """Every candidate with its score (the LR less the BIC penalty), best first (the effects of the
    final chain, then the others, each group by score); a response effect's LR is the engine's, the
    others' the evidence blocks' (`score_step`). An effect is significant here only when it is in the
    final chain (a first step the elimination or the misfit rule removed is not)."""
    n = sum(base.dof.values())
    out = []
    for c in ranking:
        if c.assessment is None:
            out.append(c)
            continue
        k = max(c.k, 1)
        sig = bool(c.significant and c.effect in chain)
        note = c.note or ("" if sig or not c.significant else "significant when added first, not in the final chain")
        out.append(dataclasses.replace(c, k=k, n=n, score=c.lr - k * math.log(max(n, 2)), significant=sig, note=note))
    return sorted(out, key=lambda c: (-c.significant, -c.score))
