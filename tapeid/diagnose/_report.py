"""The diagnosis of one dataset and its report (``shared/spec/diagnosis.md``).

`diagnose(dataset)` -> `Diagnosis` (immutable); `Diagnosis.to_json()` is the report of
``tapeid diagnose --json``: the spec's ``dataset``, ``best``, ``where``, ``ranking`` and the extra
keys ``adequate``, ``problems``, ``chain`` (each step as fitted when it was added, the final
jointly refitted ``params`` of every effect of the chain, and the total), ``misfit_measure``,
``testable``/``untestable`` (effect -> reason), ``residual_tests`` (per channel whiteness and
independence tests of the nominal model, and of the chain's final model when there is a chain;
`tapeid.diagnose._residual`) and ``warnings``. The diagnosis never reads the
dataset's ``[truth]`` table.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType

from tapeid.diagnose._adequacy import DataAdequacy, assess_data
from tapeid.diagnose._compare import ModelSpec
from tapeid.diagnose._evidence import BAND_HZ, Evidence, gather, residual_lines
from tapeid.diagnose._residual import ResidualTests, residual_tests
from tapeid.diagnose._verdict import Verdict, hinted, judge, remaining_gaps, top_hz
from tapeid.diagnose._where import WHERE_BAND, Gap, bias_notes, where
from tapeid.diagnose._which import Candidate, ResponseFit, WhichResult, baseline, replay, reported, which
from tapeid.errors import SolverError
from tapeid.ident import DataAssessment, Identification, analysis_band, assess_dataset, identify
from tapeid.model import EFFECTS, LINES, effects_seen_by
from tapeid.units import percent, quantity, significant, wrap_phase

MISFIT_MEASURE = (
    "sqrt(mean over evidence blocks of chi2/dof), each block's mean squared standardised residual, "
    "blocks weighted equally: the u->T and the u->V frequency "
    f"response in {BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz against its covariance (model: sampled-data response), the "
    "once-per-revolution tension lines against their noise floor, and the steady inputs against the "
    "model's trim; 1 means agreement within the data's own uncertainty. shrink = 1 - misfit_after/misfit_before. "
    "gap_uT_rel_rms is the relative RMS complex error sqrt(mean |G_data - G_model|^2/|G_data|^2) of "
    "the u->T channels in the same band."
)


def _finite(x: float) -> float:
    x = float(x)
    return x if math.isfinite(x) else 0.0


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """The answer for one dataset: adequacy, where, the ranking and the chain."""

    dataset: str
    adequacy: DataAdequacy
    evidence: Evidence
    gaps: tuple[Gap, ...]
    result: WhichResult | None
    #: residual tests of the nominal model and (with a chain) of the final model
    residuals: tuple[ResidualTests, ...] = ()
    #: does the final model explain the data (None: the data cannot support a conclusion)
    verdict: Verdict | None = None
    #: the dataset's assessment (runs used and excluded, and why; the same for every command)
    assessment: DataAssessment | None = None
    #: misses of a direct response within its closed-loop bias bound (`tapeid.diagnose._where.bias_notes`)
    bias_notes: tuple[str, ...] = ()

    @property
    def explained(self) -> bool:
        return bool(self.verdict is not None and self.verdict.explained)

    @property
    def best(self) -> str:
        """The chain's first effect; ``none`` when the nominal model agrees with the data (and when
        the data cannot support a conclusion: ``adequate`` false); ``unexplained`` when it does
        not and no effect of the library helps."""
        if self.result is None or self.verdict is None:
            return "none"
        if self.result.chain:
            return self.result.chain[0].effect
        return "none" if self.verdict.explained else "unexplained"

    @property
    def chain(self) -> tuple[str, ...]:
        return tuple(c.effect for c in self.result.chain) if self.result else ()

    def fitted(self, effect: str) -> dict:
        """Reported parameters of ``effect``: in the final chain model (all refitted together), else
        as fitted on M0 in the ranking."""
        if self.result is None:
            return {}
        if effect in self.chain:
            return reported(self.result.final, effect, self.evidence.operating_point)
        for c in self.result.ranking:
            if c.effect == effect:
                return dict(c.params)
        return {}

    @staticmethod
    def _entry(c: Candidate) -> dict:
        out = {"effect": c.effect, "params": {k: (int(v) if k == "reel" else _finite(v)) for k, v in c.params.items()},
               "misfit_before": _finite(c.misfit_before), "misfit_after": _finite(c.misfit_after),
               "shrink": _finite(c.shrink), "score": _finite(c.score), "significant": bool(c.significant)}
        if c.note:
            out["note"] = c.note
        return out

    def to_json(self) -> dict:
        """The report (spec keys first, then the extras)."""
        r = self.result
        ranking = [self._entry(c) for c in r.ranking] if r else []
        chain = {"effects": list(self.chain), "steps": [self._entry(c) for c in r.chain] if r else [],
                 "params": {e: self.fitted(e) for e in self.chain}}
        if r is not None:
            m0, m1 = r.baseline_assessment.misfit, r.final_assessment.misfit
            g0, g1 = r.baseline_assessment.rel_rms_uT, r.final_assessment.rel_rms_uT
            chain.update({"misfit_before": _finite(m0), "misfit_after": _finite(m1),
                          "shrink": _finite(1 - m1 / m0) if m0 > 0 else 0.0,
                          "gap_uT_rel_rms_before": _finite(g0), "gap_uT_rel_rms_after": _finite(g1),
                          "gap_uT_shrink": _finite(1 - g1 / g0) if g0 > 0 else 0.0,
                          "baseline_D": _finite(r.baseline.plant.D)})
        return {
            "dataset": self.dataset,
            "best": self.best,
            "explained": self.explained,
            "where": [g.to_json() for g in self.gaps],
            "ranking": ranking,
            "chain": chain,
            "verdict": self.verdict.to_json() if self.verdict is not None else None,
            "operating_point": {"speed": _finite(self.evidence.operating_point.speed),
                                "tension": _finite(self.evidence.operating_point.tension),
                                "r1": _finite(self.evidence.operating_point.r1),
                                "r2": _finite(self.evidence.operating_point.r2),
                                "thickness": _finite(self.evidence.plant.thickness),
                                "K": _finite(self.evidence.plant.K)},
            "adequate": self.adequacy.ok,
            "problems": list(self.adequacy.problems),
            "misfit_measure": MISFIT_MEASURE,
            "testable": dict(self.adequacy.testable),
            "untestable": dict(self.adequacy.untestable),
            "residual_tests": {t.model: t.to_json() for t in self.residuals},
            "selection": [t.to_json() for t in r.trials] if r else [],
            "warnings": list(self.adequacy.warnings) + self._extra_warnings(),
            **({"assessment": self.assessment.to_json(), "notes": list(self.assessment.notes)}
               if self.assessment is not None else {}),
        }

    def _extra_warnings(self) -> list[str]:
        out = list(self.result.notes) if self.result is not None else []
        out += list(self.bias_notes)
        if self.best in ("none", "unexplained") and self.gaps and self.adequacy.untestable:
            out.append(f"the model misses the data in {len(self.gaps)} place(s) (see where) but no testable effect "
                       f"explains it; these data cannot test {', '.join(self.adequacy.untestable)}")
        if self.verdict is not None and not self.verdict.explained and self.adequacy.untestable:
            out.append("not explained with the effects these data can test; untestable here: "
                       + ", ".join(f"{k} ({v})" for k, v in self.adequacy.untestable.items()))
        return out

    def headline(self) -> str:
        """The verdict in one sentence (the text report's first line)."""
        if self.verdict is None:
            return f"dataset {self.dataset}: no conclusion (the data cannot support one; see below)"
        op = self.evidence.operating_point
        at = f" (at {op.speed:.3g} m/s, {op.tension:.3g} N, {self.evidence.plant.thickness * 1e6:.3g} um tape)"
        if self.best == "none":
            return f"dataset {self.dataset}: none: the nominal model agrees with the data within their uncertainty{at}"
        lead = next((g for g in self.gaps if g.hint and "->" in g.channel), None)
        where = ""
        if lead is not None:
            where = f"; remaining gap {lead.channel} {lead.band_hz[0]:.3g}-{lead.band_hz[1]:.3g} Hz: {lead.hint}"
        if self.best == "unexplained":
            return (f"dataset {self.dataset}: UNEXPLAINED: the nominal model misses the data and no effect of the "
                    f"library explains it{at}{where}")
        chain = " + ".join(self.chain)
        if self.explained:
            return f"dataset {self.dataset}: explained by {chain}{at}"
        return f"dataset {self.dataset}: {chain} helps but does NOT explain the data (explained: false){at}{where}"

    def __repr__(self) -> str:  # the verdict, the chain and the gaps in about 20 lines, not the evidence's arrays
        return self.brief()

    def brief(self, top: int = 3) -> str:
        """The diagnosis in about 20 lines (its ``repr``): the headline, the chain with its fitted
        parameters and shrink, the ``top`` candidates of the ranking and the ``top`` gaps, in
        engineering units (`tapeid.units`); `summary` is the full text."""
        out = [f"Diagnosis: {self.headline()}",
               f"  best = {self.best}, explained = {str(self.explained).lower()}, data adequate = "
               f"{str(self.adequacy.ok).lower()}"]
        out += [f"  the data cannot support a conclusion: {p}" for p in self.adequacy.problems[:top]]
        if self.verdict is not None:
            out += [f"  not explained: {r}" for r in self.verdict.reasons[:top]]
        r = self.result
        if r is not None and r.chain:
            j = self.to_json()["chain"]
            out.append(f"  chain {' + '.join(self.chain)}: misfit {significant(j['misfit_before'], 4)} -> "
                       f"{significant(j['misfit_after'], 3)} (shrink {percent(j['shrink'])}), u->T gap shrink "
                       f"{percent(j['gap_uT_shrink'])}")
            for effect, params in j["params"].items():
                units = {q.name: q.unit for q in EFFECTS[effect]().parameters} if effect in EFFECTS else {}
                shown = ", ".join(f"{k} = {v}" if k == "reel" else f"{k} = {quantity(v, None, units.get(k, ''))}"
                                  .replace(" (no error)", "") for k, v in params.items())
                out.append(f"    {effect}: {shown}")
        if r is not None and r.ranking:
            out.append(f"  ranking (first {min(top, len(r.ranking))} of {len(r.ranking)}; * significant):")
            for c in r.ranking[:top]:
                out.append(f"    {c.effect:<20} misfit {significant(c.misfit_before, 4)} -> "
                           f"{significant(c.misfit_after, 4)} (shrink {percent(c.shrink)}){' *' if c.significant else ''}")
        if self.gaps:
            out.append(f"  where the model misses (first {min(top, len(self.gaps))} of {len(self.gaps)}):")
            for g in self.gaps[:top]:
                size = f"{wrap_phase(g.size):.1f}°" if g.unit in ("deg", "°") else f"{significant(g.size, 3)} {g.unit}"
                at = (f"{g.run} {g.window_s[0]:.3f}-{g.window_s[1]:.3f} s" if g.window_s else
                      f"{significant(g.band_hz[0], 3)}-{significant(g.band_hz[1], 3)} Hz")
                out.append(f"    {g.channel} {at} {g.quantity}: {size}" + (f" [{g.model}]" if g.model else ""))
        n_warn = len(self.adequacy.warnings) + len(self._extra_warnings())
        out.append(f"  {n_warn} warning{'s' if n_warn != 1 else ''}; .summary() for the full text, .to_json() for "
                   "the report")
        return "\n".join(out)

    def summary(self) -> str:
        """Human-readable text of ``tapeid diagnose``: the verdict first."""
        out = [self.headline(), f"best = {self.best}, explained = {str(self.explained).lower()}"]
        if self.verdict is not None and self.verdict.reasons:
            out.append("why not explained:")
            out += [f"  - {r}" for r in self.verdict.reasons]
        if not self.adequacy.ok:
            out.append("the data cannot support a conclusion:")
            out += [f"  - {p}" for p in self.adequacy.problems]
        if self.gaps:
            out.append("where the nominal model misses:")
            for g in self.gaps:
                win = f" window {g.window_s[0]:.3f}-{g.window_s[1]:.3f} s ({g.run})" if g.window_s else ""
                size = f"{wrap_phase(g.size):.1f}°" if g.unit in ("deg", "°") else f"{g.size:.4g} {g.unit}"
                out.append(f"  {g.channel:>16} {g.band_hz[0]:7.2f}-{g.band_hz[1]:7.2f} Hz {g.quantity}: "
                           f"{size}{win}" + (f" [{g.model}]" if g.model else ""))
                if g.hint:
                    out.append(f"  {'':>16} -> {g.hint}")
        if self.result is not None:
            out.append("ranking (each effect as its first fit had it; misfit against the nominal model with D "
                       "refitted):")
            for c in self.result.ranking:
                ps = ", ".join(f"{k}={v:.4g}" for k, v in c.params.items())
                out.append(f"  {c.effect:>18}: misfit {c.misfit_before:.4g} -> {c.misfit_after:.4g} "
                           f"(shrink {c.shrink:6.1%}), score {c.score:10.4g} {'*' if c.significant else ' '} {ps}")
            if self.result.chain:
                j = self.to_json()["chain"]
                ps = "; ".join(f"{e}: " + ", ".join(f"{k}={v:.4g}" for k, v in p.items()) for e, p in j["params"].items())
                out.append(f"chain (final fit): {ps}")
                out.append(f"chain: {' + '.join(self.chain)}: misfit {j['misfit_before']:.4g} -> "
                           f"{j['misfit_after']:.4g} (shrink {j['shrink']:.1%}); u->T relative gap "
                           f"{j['gap_uT_rel_rms_before']:.3g} -> {j['gap_uT_rel_rms_after']:.3g} "
                           f"(shrink {j['gap_uT_shrink']:.1%})")
        for t in self.residuals:
            out.append(f"residual tests of the {t.model} model (lags {t.lags}, level {t.alpha:g}; "
                       "independence from the injected signal):")
            for c in t.channels:
                w = (f"whiteness Q = {c.whiteness.statistic:.4g} (dof {c.whiteness.dof}, p = {c.whiteness.p_value:.3g})"
                     if c.whiteness is not None else "whiteness not tested")
                i = c.independence
                out.append(f"  {c.channel:>6}: independence S = {i.statistic:.4g} (dof {i.dof}, p = {i.p_value:.3g}) "
                           f"{'FAIL' if c.flagged else 'pass'}; {w}")
            if t.note:
                out.append(f"  ({t.note})")
        for k, v in self.adequacy.untestable.items():
            out.append(f"untestable: {k}: {v}")
        for w in list(self.adequacy.warnings) + self._extra_warnings():
            out.append(f"warning: {w}")
        return "\n".join(out)


def _without_ripple(spec: ModelSpec) -> ModelSpec:
    """``spec`` without reel eccentricity, for the residual tests: the ripple's phase is not fitted
    (only its amplitude, from the order lines), and a replayed ripple of the wrong phase is a
    model error the tests of the response to the injection must not see."""
    ripple = [e for e in spec.effects if e in effects_seen_by(LINES)]
    if not ripple:
        return spec
    return ModelSpec(spec.plant, tuple(e for e in spec.effects if e not in ripple),
                     {k: v for k, v in spec.values.items() if k.partition(".")[0] not in ripple})


def diagnose(dataset, progress: Callable[[str], None] | None = None, *, assessment: DataAssessment | None = None,
             identification: Identification | None = None, identify_first: bool = True) -> Diagnosis:
    """Diagnose ``dataset``: where the nominal model misses, which effect explains it, how far the gap shrinks.

    Never reads the dataset's ``[truth]`` table.

    Parameters
    ----------
    dataset : Dataset
        A loaded dataset (`tapeid.data.load_dataset`).
    progress : callable, optional
        Called with one line per stage.
    assessment : DataAssessment, optional
        The dataset's assessment (`tapeid.ident.assess_dataset`; made here by default): its
        excluded runs are left out, its operating point and estimator used, its refusal raised.
    identification : Identification, optional
        The identification of the same dataset (`tapeid.ident.identify`): its response, engine,
        assessment and (for a selected structure) its structure and fit are reused (one analysis;
        `tapeid.diagnose.analyse`). Made here for a noise-injection dataset when not given (and
        ``identify_first``; false: the caller's fit failed, the diagnosis selects on its own).

    Returns
    -------
    Diagnosis
        Adequacy, the gaps (``where``), the ranking and chain of effects, the residual tests and
        the verdict; ``to_json()`` is the report of ``shared/spec/diagnosis.md``.

    Raises
    ------
    DatasetError
        An ``[operating_point]`` missing or contradicting what the runs measure; too few usable runs
        (the assessment's refusal).

    Examples
    --------
    The shipped start-up runs (no noise injection): the steady parts test the friction, and the
    replayed start-ups show where in time the nominal model leaves the data:

    >>> from tapeid.data import load_dataset
    >>> from tapeid.diagnose import diagnose
    >>> d = diagnose(load_dataset("datasets/paper-startup"))
    >>> d.best, d.explained, d.chain
    ('none', True, ())
    >>> gap = d.gaps[0]
    >>> gap.channel, gap.quantity, gap.run, round(gap.size, 2), gap.unit
    ('time', 'tension', 'run-00.csv', 0.18, 'N')
    """
    if identification is not None and identification.assessment is not None:
        assessment = identification.assessment
    assessment = assessment or assess_dataset(dataset)
    if assessment.refusal is not None:
        if assessment.operating_point is None:
            assessment.check()  # nothing to report the refusal at: the error itself
        # too few usable runs: the refusal (naming them) is the one problem, nothing is diagnosed
        ev = gather(assessment.original, None, assessment.operating_point)
        refused = DataAdequacy((assessment.refusal,), MappingProxyType({}), MappingProxyType({}),
                               tuple(assessment.notes) + tuple(ev.warnings), True)
        return Diagnosis(dataset.name, refused, ev, (), None, assessment=assessment)
    if identification is None and identify_first and assessment.source == "frequency_response":
        # the one analysis: the response, engine and structure are identify's, made here when the
        # caller has none (`tapeid.diagnose.analyse`); a fit that fails leaves the diagnosis its own
        try:
            identification = identify(dataset, band_hz=analysis_band(dataset.sample_rate_hz), progress=progress,
                                      jackknife=False, assessment=assessment)
        except SolverError:
            identification = None
    dataset = assessment.dataset
    frf = response = selection = None
    band = BAND_HZ
    if identification is not None and identification.engine is not None \
            and identification.frf.transient != "periodic":
        frf = identification.frf
        problem, data, replicates, sol = identification.engine
        band = (float(problem.freqs.min()), float(problem.freqs.max()))
        response = ResponseFit(problem, data, tuple(replicates))
        if identification.automatic:
            selection = (tuple(identification.structure), sol, tuple(identification.selection))
    ev = gather(dataset, frf, assessment.operating_point, band, assessment.estimator or "instrumented",
                assessment.excluded_hz)
    adequacy = assess_data(dataset, ev, assessment)
    if not adequacy.ok:
        # runs that are fine but test no effect (start-up runs only): still say where the model misses
        if adequacy.run_problems:
            return Diagnosis(dataset.name, adequacy, ev, (), None, assessment=assessment)
        tests = residual_tests(ModelSpec(ev.plant), dataset, ev.fs, "nominal")
        return Diagnosis(dataset.name, adequacy, ev, tuple(where(ModelSpec(ev.plant), ev, dataset, tests)), None,
                         (tests,), assessment=assessment)
    base = baseline(ev, progress)
    if ev.lines:
        ev = residual_lines(ev, dataset, replay(base, ev.fs))
    result = which(ev, dataset, list(adequacy.testable), progress, base, response, selection)
    ev = result.evidence or ev  # the lines the chain was scored on
    nominal = ModelSpec(result.baseline.plant)
    tests = (residual_tests(nominal, dataset, ev.fs, "nominal"),)
    if result.chain:
        tests += (residual_tests(_without_ripple(result.final), dataset, ev.fs, "final"),)
    top = max(top_hz(ev), WHERE_BAND[1])
    gaps = hinted(nominal, ev, where(nominal, ev, dataset, tests[0], band=(WHERE_BAND[0], top)),
                  "nominal")
    final_tests = tests[-1]
    remaining = remaining_gaps(result.final, ev, final_tests)
    verdict = judge(result.final_assessment, final_tests, remaining)
    if result.chain and not verdict.explained:
        gaps = hinted(result.final, ev, remaining, "final") + gaps
    # the final model's misses of a direct response that its closed-loop bias can make (no gap)
    notes = bias_notes(result.final, ev, final_tests, band=(1.0, top_hz(ev))) if top_hz(ev) > 0 else []
    return Diagnosis(dataset.name, adequacy, ev, tuple(gaps), result, tests, verdict, assessment, tuple(notes))


__all__ = ["Diagnosis", "MISFIT_MEASURE", "diagnose"]
