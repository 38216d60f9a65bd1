"""The blind check: datasets with randomly drawn effects (or none), diagnosed without their truth.

Modes (`run_blindcheck`): single effects of the library or none (the default); ``combos``, two or
three distinct library effects per case; ``outside``, an effect outside the library (a load-cell
resonance, an idler roller between the reels: `tapeid.generator2` only), alone or with one library
effect; ``points``, the operating point (speed, tension) and the tape (10 or 15 um) drawn per case
(`OPERATING_RANGES`, `THICKNESSES`); ``nulls``, that many nominal datasets added. A case is right
when: ``none`` for a nominal dataset; the reported chain's set of effects exactly the truth's (with
every parameter within `PARAM_TOLERANCE`, K_eff within `K_TOLERANCE`, the reel right) for library
effects; ``unexplained`` or ``explained: false`` for an effect outside the library, with a
``where`` band containing the extra mode's frequency and, for the load cell, the hint naming the
T channels only. A case with a delay also scores whether the delay's kind (input or measurement)
was told (by the V channel).

A generator (default: the virtual lab, `lab_generator`; the tests also use an independent one)
makes each case's dataset; the blind check drops its ``[truth]`` table (`blinded`: the truth
stays in this module's memory, the `Case` list), runs `tapeid.diagnose.diagnose` on what
remains and scores the answers: top-1 accuracy, the confusion matrix, the false-positive rate on
``none`` cases, the relative error of each fitted effect parameter, and the shrink. The blinded
datasets are handed to ``keep`` when given (``tapeid blindcheck -o`` writes them there). A case
whose generation or diagnosis raised (a diverged simulation, a failed solver) is scored as wrong
with the error's one line kept (`Case.error`), and the check goes on with the next case: one bad
case must not cost the scores of the others. A Ctrl-C (`KeyboardInterrupt`) still stops the check.

A generator is a callable ``generate(effect, params, seed)`` returning a `Dataset` with the effect
``effect`` (a library name or ``"none"``) at the reported parameters ``params``
(``{"tau": 0.006}``, ``{"reel": 2, "e": 3e-6}``, ...); a *scenario* generator
(`lab_scenario`, ``generator2_scenario``) is ``generate(scenario, seed)`` with
``scenario = {"effects": {name: params}, "speed", "tension", "thickness"}``, the parameters as
reported at that operating point (air entrainment's K_eff: the spring constant at its speed and
tension).
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import queue
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from tapeid.control import find_design, load_design
from tapeid.data import Dataset, dataset_in_memory
from tapeid.diagnose._report import diagnose
from tapeid.errors import ParameterError, SolverError
from tapeid.generator2 import simulate_dataset
from tapeid.lab import DATASET_DIGITS, Lab, noise_injection
from tapeid.model import DEFAULT_OPERATING_POINT, EFFECTS, PlantParameters, blind_ranges, delay_effects

#: Magnitudes drawn (uniformly in each interval), stated in the report: each effect's
#: `LibraryEffect.blind_ranges` (clearly present but physically modest; the paper's Fig. 4 effects
#: are larger), the registry's at import (`tapeid.model.blind_ranges` reads it when called).
RANGES: Mapping[str, Mapping[str, tuple[float, float]]] = MappingProxyType(blind_ranges())
CASES = ("none",) + tuple(RANGES)
#: Effects outside the library (`tapeid.generator2` makes them) and their ranges.
OUTSIDE_RANGES: Mapping[str, Mapping[str, tuple[float, float]]] = MappingProxyType({
    "load_cell_resonance": {"f_hz": (60.0, 120.0), "zeta": (0.05, 0.2)},
    "idler_roller": {"f_hz": (60.0, 150.0), "split": (0.35, 0.65)},
})
#: Operating points drawn per case with ``points`` (uniform): speed [m/s], tension [N]; tapes [m].
OPERATING_RANGES: Mapping[str, tuple[float, float]] = MappingProxyType({"speed": (3.0, 5.0), "tension": (0.2, 0.28)})
THICKNESSES = (10e-6, 15e-6)
#: The paper's operating point and tape (without ``points``).
PAPER_POINT = MappingProxyType({"speed": DEFAULT_OPERATING_POINT.speed, "tension": DEFAULT_OPERATING_POINT.tension,
                                "thickness": PlantParameters().thickness})
#: A fitted parameter is right within this relative error; air entrainment's K_eff within K_TOLERANCE.
PARAM_TOLERANCE = 0.25
K_TOLERANCE = 0.05
DELAYS = delay_effects()
#: Loop-gain factors (velocity, tension) of the lab's noise-injection runs.
NOISE_GAINS = (0.5, 0.03)

Generator = Callable[[str, Mapping[str, float], int], Dataset]


def draw_case(rng: np.random.Generator) -> tuple[str, dict]:
    """An effect drawn uniformly from ``none`` and the library's effects with blind ranges, at a
    magnitude drawn by its `LibraryEffect.blind_draw` (eccentricity on reel 1 or 2; a torque ratio
    below 1 or mirrored above)."""
    cases = ("none",) + tuple(blind_ranges())
    name = cases[int(rng.integers(len(cases)))]
    if name == "none":
        return "none", {}
    return name, _draw_params(rng, name)


def _draw_params(rng: np.random.Generator, name: str) -> dict:
    return EFFECTS[name].blind_draw(rng)


def draw_scenario(rng: np.random.Generator, combos: bool = False, outside: bool = False,
                  points: bool = False) -> dict:
    """One case: ``{"kind", "effects", "speed", "tension", "thickness"}`` (module doc). With both
    ``combos`` and ``outside`` each case is one or the other with equal probability."""
    kinds = [k for k, on in (("combination", combos), ("outside", outside)) if on] or ["single"]
    kind = kinds[int(rng.integers(len(kinds)))]
    library = tuple(blind_ranges())
    effects: dict[str, dict] = {}
    if kind == "single":
        name, params = draw_case(rng)
        if name != "none":
            effects[name] = params
    elif kind == "combination":
        k = int(rng.integers(2, 4))
        for i in sorted(rng.choice(len(library), size=k, replace=False)):
            effects[library[int(i)]] = _draw_params(rng, library[int(i)])
    else:
        names = tuple(OUTSIDE_RANGES)
        name = names[int(rng.integers(len(names)))]
        effects[name] = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in OUTSIDE_RANGES[name].items()}
        if rng.uniform() < 0.5:
            extra = library[int(rng.integers(len(library)))]
            effects[extra] = _draw_params(rng, extra)
    point = _draw_point(rng, points)
    return {"kind": kind, "effects": effects, **point}


def _draw_point(rng: np.random.Generator, points: bool) -> dict:
    if not points:
        return dict(PAPER_POINT)
    return {"speed": float(rng.uniform(*OPERATING_RANGES["speed"])),
            "tension": float(rng.uniform(*OPERATING_RANGES["tension"])),
            "thickness": THICKNESSES[int(rng.integers(len(THICKNESSES)))]}


def nominal_scenario(rng: np.random.Generator, points: bool = False) -> dict:
    """A nominal case (no effect), at a drawn operating point with ``points``."""
    return {"kind": "null", "effects": {}, **_draw_point(rng, points)}


def blinded(dataset: Dataset) -> Dataset:
    """``dataset`` without its ``[truth]`` table: what the diagnosis of a blind case sees."""
    return dataclasses.replace(dataset, truth=None)


@dataclass(frozen=True)
class Case:
    """One blind case: the truth (kept here only) and the diagnosis' answer.

    ``truth``: the effect's name, ``none``, the effects joined by ``+`` (a combination) or the
    names with ``unexplained`` expected (outside); ``effect_errors``: per true effect and parameter
    the relative error of the fitted value (only effects the chain reports); ``where_ok``/
    ``path_ok``: an outside case's band containing the mode and the hint's path; ``delay_ok``: a
    case with a delay told its kind (None when the truth has no delay); ``error``: None, or the
    one line of the exception that the case's generation or diagnosis raised (the case is wrong,
    with no answer: ``best`` is ``"error"``).
    """

    index: int
    seed: int
    truth: str
    truth_params: Mapping[str, float]
    best: str
    chain: tuple[str, ...]
    fitted: Mapping[str, float]
    param_errors: Mapping[str, float]
    shrink: float
    adequate: bool
    seconds: float
    kind: str = "single"
    truth_effects: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    point: Mapping[str, float] = field(default_factory=dict)
    explained: bool = True
    effect_errors: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    reel_ok: bool = True
    where_ok: bool | None = None
    path_ok: bool | None = None
    delay_ok: bool | None = None
    misfit: float = 0.0
    error: str | None = None

    @property
    def params_ok(self) -> bool:
        """Every fitted parameter of a true effect within its tolerance (K_eff 5 %, others 25 %);
        False for a case that errored (no parameter was fitted)."""
        if self.error is not None:
            return False
        for errs in self.effect_errors.values():
            for k, v in errs.items():
                if abs(v) > (K_TOLERANCE if k == "K_eff" else PARAM_TOLERANCE):
                    return False
        return self.reel_ok

    @property
    def correct(self) -> bool:
        if self.error is not None:
            return False
        if self.kind in ("single", "null"):
            return self.best == self.truth
        if self.kind == "combination":
            return set(self.chain) == set(self.truth_effects) and self.params_ok
        # outside the library: unexplained (or not explained), placed, and the path named
        return (self.best == "unexplained" or not self.explained) and bool(self.where_ok) and self.path_ok is not False

    def to_json(self) -> dict:
        return {"index": self.index, "seed": self.seed, "kind": self.kind, "truth": self.truth,
                "truth_params": dict(self.truth_params),
                "truth_effects": {k: dict(v) for k, v in self.truth_effects.items()}, "point": dict(self.point),
                "best": self.best, "explained": bool(self.explained), "chain": list(self.chain),
                "fitted": dict(self.fitted), "param_errors": dict(self.param_errors),
                "effect_errors": {k: dict(v) for k, v in self.effect_errors.items()},
                "params_ok": self.params_ok, "where_ok": self.where_ok, "path_ok": self.path_ok,
                "delay_ok": self.delay_ok, "shrink": self.shrink, "misfit": self.misfit,
                "adequate": self.adequate, "correct": self.correct, "seconds": self.seconds, "error": self.error}


def _rate(cases) -> dict:
    n = len(cases)
    ok = sum(c.correct for c in cases)
    return {"n": n, "correct": ok, "rate": ok / n if n else 0.0}


@dataclass(frozen=True)
class BlindCheck:
    """Scores over the cases."""

    cases: tuple[Case, ...]
    generator: str
    ranges: Mapping = field(default_factory=lambda: {k: dict(v) for k, v in RANGES.items()})

    @property
    def accuracy(self) -> float:
        return sum(c.correct for c in self.cases) / len(self.cases) if self.cases else 0.0

    @property
    def errored(self) -> tuple[Case, ...]:
        """The cases whose generation or diagnosis raised (each scored as wrong)."""
        return tuple(c for c in self.cases if c.error is not None)

    @property
    def false_positive_rate(self) -> float:
        """Fraction of ``none`` cases diagnosed as an effect (0 when there is none); a ``none`` case
        that errored is wrong but claimed no effect, so it is no false positive."""
        nones = [c for c in self.cases if c.truth == "none"]
        return sum(_false_positive(c) for c in nones) / len(nones) if nones else 0.0

    @property
    def confusion(self) -> dict[str, dict[str, int]]:
        """truth -> answer -> count, over the single-effect and nominal cases."""
        labels = list(CASES) + ["unexplained"]
        m = {t: {p: 0 for p in labels} for t in CASES}
        for c in self.cases:
            if c.kind not in ("single", "null"):
                continue
            m.setdefault(c.truth, {p: 0 for p in labels})
            m[c.truth][c.best] = m[c.truth].get(c.best, 0) + 1
        return m

    def tables(self) -> dict[str, dict]:
        """The scores per kind of case: singles (top-1), nulls, combos (exact set, parameters),
        outside (unexplained, band, path), delays (kind told)."""
        by = {k: [c for c in self.cases if c.kind == k] for k in ("single", "null", "combination", "outside")}
        nones = [c for c in self.cases if c.truth == "none"]
        out = {"singles": _rate([c for c in by["single"] if c.truth != "none"]),
               "nulls": dict(_rate(nones), false_positives=sum(_false_positive(c) for c in nones)),
               "combos": dict(_rate(by["combination"]),
                              exact_set=sum(set(c.chain) == set(c.truth_effects) for c in by["combination"]),
                              params_ok=sum(c.params_ok for c in by["combination"])),
               "outside": dict(_rate(by["outside"]),
                               not_explained=sum(c.best == "unexplained" or not c.explained for c in by["outside"]),
                               where_ok=sum(bool(c.where_ok) for c in by["outside"]),
                               path_ok=sum(c.path_ok is not False for c in by["outside"]))}
        delays = [c for c in self.cases if c.delay_ok is not None]
        out["delays"] = {"n": len(delays), "correct": sum(bool(c.delay_ok) for c in delays),
                         "rate": sum(bool(c.delay_ok) for c in delays) / len(delays) if delays else 0.0}
        out["errors"] = {"n": len(self.errored), "cases": [c.index for c in self.errored]}
        return out

    def parameter_errors(self) -> dict[str, dict[str, float]]:
        """Per effect and parameter: the largest and mean absolute relative error where the
        effect was reported (every kind of case)."""
        out: dict[str, dict[str, list[float]]] = {}
        for c in self.cases:
            for e, errs in c.effect_errors.items():
                for k, v in errs.items():
                    out.setdefault(e, {}).setdefault(k, []).append(abs(v))
        return {e: {k: {"max_abs_rel": float(max(v)), "mean_abs_rel": float(np.mean(v)), "n": len(v)}
                    for k, v in ps.items()} for e, ps in out.items()}

    def to_json(self) -> dict:
        shrinks = [c.shrink for c in self.cases if c.truth != "none" and c.correct]
        return {"generator": self.generator, "n_cases": len(self.cases), "n_errors": len(self.errored),
                "accuracy": self.accuracy,
                "false_positive_rate_none": self.false_positive_rate, "confusion": self.confusion,
                "tables": self.tables(), "parameter_errors": self.parameter_errors(),
                "shrink": {"mean": float(np.mean(shrinks)) if shrinks else 0.0,
                           "min": float(np.min(shrinks)) if shrinks else 0.0},
                "seconds": {"total": float(sum(c.seconds for c in self.cases)),
                            "max": float(max((c.seconds for c in self.cases), default=0.0))},
                "ranges": self.ranges, "outside_ranges": {k: dict(v) for k, v in OUTSIDE_RANGES.items()},
                "cases": [c.to_json() for c in self.cases]}

    def summary(self) -> str:
        j = self.to_json()
        out = [f"blind check ({self.generator}): {len(self.cases)} cases, right {self.accuracy:.1%}, "
               f"false positives on none {self.false_positive_rate:.1%}, mean shrink {j['shrink']['mean']:.3f}, "
               f"{j['seconds']['total']:.0f} s diagnosing (longest {j['seconds']['max']:.1f} s)"
               + (f", {len(self.errored)} errored (scored as wrong)" if self.errored else "")]
        for c in self.cases:
            if c.error is not None:
                out.append(f"  case {c.index:3d} {c.kind:>11}: {c.truth} -> ERROR: {c.error} ({c.seconds:.1f} s)")
                continue
            errs = ", ".join(f"{e}.{k} {v:+.1%}" for e, ps in c.effect_errors.items() for k, v in ps.items())
            pt = (f" @{c.point['speed']:.2f} m/s {c.point['tension']:.3f} N {c.point['thickness'] * 1e6:.0f} um"
                  if c.point else "")
            answer = "+".join(c.chain) if c.chain else c.best
            if c.kind == "outside" or not c.explained:
                answer += f" [explained {str(c.explained).lower()}, best {c.best}]"
            extra = ""
            if c.kind == "outside":
                extra = f" where {'ok' if c.where_ok else 'MISSED'}, path {'ok' if c.path_ok is not False else 'WRONG'}"
            out.append(f"  case {c.index:3d} {c.kind:>11}: {c.truth} -> {answer} {'ok ' if c.correct else 'BAD'}"
                       f"{pt} {errs}{extra} ({c.seconds:.1f} s)")
        t = j["tables"]
        out.append(f"  singles top-1 {t['singles']['correct']}/{t['singles']['n']}; nulls none "
                   f"{t['nulls']['correct']}/{t['nulls']['n']}; combos exact {t['combos']['correct']}/{t['combos']['n']} "
                   f"(set {t['combos']['exact_set']}, params {t['combos']['params_ok']}); outside "
                   f"{t['outside']['correct']}/{t['outside']['n']} (not explained {t['outside']['not_explained']}, "
                   f"band {t['outside']['where_ok']}, path {t['outside']['path_ok']}); delays told "
                   f"{t['delays']['correct']}/{t['delays']['n']}")
        for e, ps in j["parameter_errors"].items():
            for k, v in ps.items():
                out.append(f"  {e}.{k}: max |error| {v['max_abs_rel']:.1%}, mean {v['mean_abs_rel']:.1%} (n={v['n']})")
        return "\n".join(out)


def _false_positive(case: Case) -> bool:
    return case.best != "none" and case.error is None


def _one_line(stage: str, exc: Exception) -> str:
    """``exc`` as one line of a case's report: where it was raised, its type and its message's
    first line (a solver's message may run on over lines)."""
    text = str(exc).strip().splitlines()
    return f"{stage}: {type(exc).__name__}" + (f": {text[0].strip()}" if text else "")


def _failed(index: int, seed: int, kind: str, effects: Mapping[str, Mapping], point: Mapping, error: str,
            seconds: float) -> Case:
    """The scored case of a generation or diagnosis that raised: wrong, with no answer."""
    single = next(iter(effects)) if len(effects) == 1 and kind == "single" else None
    truth = ("+".join(effects) + " (unexplained)" if kind == "outside" else "+".join(effects) if effects else "none")
    delays = {e for e in effects if e in DELAYS}
    where_ok = False if kind == "outside" else None
    return Case(index, seed, truth, dict(effects[single]) if single else {}, "error", (), {}, {}, 0.0, False,
                seconds, kind, {k: dict(v) for k, v in effects.items()}, dict(point), True, {}, True, where_ok,
                None, False if delays else None, 0.0, error)


def _errors(truth: str, tparams: Mapping, fitted: Mapping) -> dict[str, float]:
    out = {}
    for k, v in tparams.items():
        if k == "reel":
            continue
        if k in fitted and v:
            out[k] = float(fitted[k]) / float(v) - 1.0
    return out


def _outside_scores(d, effects: Mapping[str, Mapping]) -> tuple[bool | None, bool | None]:
    """(band containing the outside mode's frequency, hint naming its path) of an outside case."""
    outside = [(n, p) for n, p in effects.items() if n in OUTSIDE_RANGES]
    if not outside:
        return None, None
    name, p = outside[0]
    f = float(p["f_hz"])
    entries = [g for g in d.gaps if "->" in g.channel]
    holding = [g for g in entries if g.band_hz[0] <= f <= g.band_hz[1]]
    if not holding:
        return False, None
    if name == "load_cell_resonance":
        return True, any(g.hint and "T channels only" in g.hint for g in holding)
    return True, None


def _score(index: int, seed: int, kind: str, effects: Mapping[str, Mapping], point: Mapping, d,
           seconds: float) -> Case:
    chain = d.chain
    effect_errors, reel_ok = {}, True
    for e, tp in effects.items():
        if e in OUTSIDE_RANGES or e not in chain:
            continue
        got = d.fitted(e)
        effect_errors[e] = _errors(e, tp, got)
        if "reel" in tp and got.get("reel") != tp["reel"]:
            reel_ok = False
    library = [e for e in effects if e not in OUTSIDE_RANGES]
    if kind == "outside":
        truth = "+".join(effects) + " (unexplained)"
    elif not effects:
        truth = "none"
    else:
        truth = "+".join(effects)
    single = library[0] if len(effects) == 1 and library else None
    fitted = d.fitted(single) if single else {}
    where_ok, path_ok = _outside_scores(d, effects)
    true_delays = {e for e in library if e in DELAYS}
    delay_ok = (true_delays == {e for e in chain if e in DELAYS}) if true_delays else None
    j = d.to_json()
    shrink = float(j["chain"].get("shrink", 0.0)) if chain else 0.0
    misfit = float(j["chain"].get("misfit_after", 0.0))
    return Case(index, seed, truth, dict(effects[single]) if single else {}, d.best, chain, fitted,
                _errors(single, effects[single], fitted) if single else {}, shrink, d.adequacy.ok, seconds, kind,
                {k: dict(v) for k, v in effects.items()}, dict(point), d.explained, effect_errors, reel_ok,
                where_ok, path_ok, delay_ok, misfit)


def run_blindcheck(n_cases: int, seed: int = 0, generator: Generator | None = None,
                   progress: Callable[[str], None] | None = None,
                   name: str | None = None, *, combos: bool = False, outside: bool = False, points: bool = False,
                   nulls: int = 0, scenario_generator: Callable | None = None,
                   keep: Callable[[int, Dataset], object] | None = None, jobs: int = 1) -> BlindCheck:
    """Generate, blind and diagnose ``n_cases`` datasets (plus ``nulls`` nominal ones); score the answers.

    ``generator``: ``generate(effect, params, seed) -> Dataset`` (single effects at the paper's
    point only); ``scenario_generator``: ``generate(scenario, seed) -> Dataset`` (every mode;
    default `lab_scenario`). ``keep(index, dataset)`` receives each blinded case before its
    diagnosis (the edge writes it; with several jobs, in the worker that made it). ``jobs``:
    worker processes (forked: the cases are independent, and the result is the same for any
    number of them, in the order of the plan).
    """
    if not (isinstance(jobs, int) and jobs >= 1):
        raise ParameterError(f"jobs = {jobs!r}; expected a whole number >= 1")
    if generator is not None and (combos or outside or points):
        raise ParameterError("combos, outside and points need a scenario generator (generate(scenario, seed))")
    if generator is None and scenario_generator is None:
        scenario_generator = lab_scenario
    if outside and getattr(scenario_generator, "library_only", False):
        raise ParameterError("the virtual lab has no effect outside the library (a load-cell resonance, an idler "
                             "roller): use the second generator (--generator generator2)")
    rng = np.random.default_rng(seed)
    cases = []
    plan = [draw_scenario(rng, combos, outside, points) for _ in range(int(n_cases))]
    plan += [nominal_scenario(rng, points) for _ in range(int(nulls))]
    seeds = [int(rng.integers(1, 2**31 - 1)) for _ in plan]
    total = len(plan)

    def run_case(i: int) -> Case:
        sc, case_seed = plan[i], seeds[i]
        effects = sc["effects"]
        point = {k: sc[k] for k in ("speed", "tension", "thickness")}
        # an Exception of the generator or the diagnosis is this case's (scored, the check goes
        # on); a KeyboardInterrupt is no Exception and stops the check
        try:
            if generator is not None:
                (eff, params), = effects.items() if effects else (("none", {}),)
                dataset = blinded(generator(eff, dict(params), case_seed))
            else:
                dataset = blinded(scenario_generator(sc, case_seed))
        except Exception as exc:
            return _failed(i, case_seed, sc["kind"], effects, point, _one_line("generating", exc), 0.0)
        if keep is not None:
            keep(i, dataset)
        t0 = time.perf_counter()
        try:
            d = diagnose(dataset)
        except Exception as exc:
            return _failed(i, case_seed, sc["kind"], effects, point, _one_line("diagnosing", exc),
                           time.perf_counter() - t0)
        return _score(i, case_seed, sc["kind"], effects, point, d, time.perf_counter() - t0)

    def told(case: Case, done: int) -> None:
        if not progress:
            return
        if case.error is not None:
            progress(f"case {case.index + 1}/{total} ({done} done): truth {case.truth} -> ERROR: {case.error}")
            return
        progress(f"case {case.index + 1}/{total} ({done} done): truth {case.truth} -> "
                 f"{'+'.join(case.chain) or case.best} (explained {str(case.explained).lower()}) "
                 f"{'ok' if case.correct else 'BAD'} ({case.seconds:.1f} s)")

    if jobs == 1 or total < 2:
        for i in range(total):
            if progress:
                progress(f"case {i + 1}/{total}: generating {plan[i]['kind']} {plan[i]['effects'] or 'none'}")
            cases.append(run_case(i))
            told(cases[-1], i + 1)
    else:
        cases = _in_workers(run_case, total, min(jobs, total), told)
    label = name or getattr(scenario_generator or generator, "__name__", "generator")
    return BlindCheck(tuple(cases), label)


#: How often [s] the parent of the blind check's workers looks whether one ended without its cases.
WORKER_POLL_S = 0.5


def _worker(run_case: Callable[[int], Case], tasks, results) -> None:
    """A forked worker: cases by index from ``tasks`` until None, each result (or the error's
    text) onto ``results``. A case's generation and diagnosis errors are in its `Case` already
    (``run_case`` scores them); what is caught here is the check's own failure (writing a kept
    case), which stops it as in one process."""
    while (i := tasks.get()) is not None:
        try:
            results.put((i, run_case(i), None))
        except Exception as exc:  # reported by the parent, which stops the check
            results.put((i, None, f"{type(exc).__name__}: {exc}"))


def _in_workers(run_case: Callable[[int], Case], total: int, jobs: int,
                told: Callable[[Case, int], None]) -> list[Case]:
    """``run_case`` for every index in ``jobs`` forked processes (the closure and the generator
    are inherited, not pickled; only the results travel); the cases in index order."""
    ctx = multiprocessing.get_context("fork")
    tasks, results = ctx.Queue(), ctx.Queue()
    for i in range(total):
        tasks.put(i)
    for _ in range(jobs):
        tasks.put(None)
    procs = [ctx.Process(target=_worker, args=(run_case, tasks, results), daemon=True) for _ in range(jobs)]
    for proc in procs:
        proc.start()
    out: dict[int, Case] = {}
    try:
        while len(out) < total:
            try:
                i, case, error = results.get(timeout=WORKER_POLL_S)
            except queue.Empty:
                # a worker that ended without its cases (killed, out of memory, a SIGINT of its own)
                # sends nothing more: waiting on would wait for ever
                ended = [p for p in procs if p.exitcode not in (None, 0)]
                if ended:
                    raise SolverError(f"blind check: a worker process ended (exit status {ended[0].exitcode}) "
                                      f"with {total - len(out)} of {total} cases not done") from None
                continue
            if error is not None:
                raise SolverError(f"blind check case {i + 1}/{total} failed in a worker: {error}")
            out[i] = case
            told(case, len(out))
    finally:
        for proc in procs:
            if proc.is_alive() and len(out) < total:
                proc.terminate()
            proc.join()
    return [out[i] for i in range(total)]


def _lab_option(effect: str, params: Mapping[str, float]) -> list[str]:
    """The ``--effect`` option of already converted lab parameters (`LibraryEffect.lab_parameters`)."""
    if effect == "none":
        return []
    return [effect + ":" + ",".join(f"{k}={v!r}" for k, v in params.items())]


def lab_generator(effect: str, params: Mapping[str, float], seed: int, design: str | Path | None = None) -> Dataset:
    """The virtual lab (`tapeid.lab`) running ``design`` (default: the paper's, `tapeid.control.find_design`):
    20 noise-injection runs and a steady run at 5 m/s."""
    effects = {} if effect == "none" else {effect: dict(params)}
    return lab_scenario({"effects": effects, **PAPER_POINT}, seed, design=design)


def _logged(values: np.ndarray) -> np.ndarray:
    """``values`` as a lab dataset's file holds them (`DATASET_DIGITS` significant digits)."""
    return np.array([float(f"{v:.{DATASET_DIGITS}g}") for v in np.asarray(values, float).tolist()])


def lab_scenario(scenario: Mapping, seed: int, design: str | Path | None = None) -> Dataset:
    """The virtual lab running ``design`` with the scenario's library effects at its operating point
    and tape: 20 noise-injection runs and a steady run. Air entrainment's K_eff (the spring
    constant at the scenario's speed and tension) is given to the lab as its reference value
    (`tapeid.model.air_reference_K_eff`). The signals are those a lab dataset's files hold
    (`DATASET_DIGITS` digits), so that a case diagnoses the same in memory and written."""
    speed, tension = float(scenario["speed"]), float(scenario["tension"])
    thickness = float(scenario.get("thickness", PAPER_POINT["thickness"]))
    base = PlantParameters()
    plant = base.with_values(thickness=thickness, K=base.K * thickness / base.thickness)
    options = []
    for effect, params in scenario["effects"].items():
        if effect not in EFFECTS:
            raise ParameterError(f"the virtual lab has no effect {effect!r} (outside the library): use the second "
                                 "generator (--generator generator2)")
        # reported values at the scenario's point -> the lab's parameters (air entrainment's
        # K_eff its reference value, the film's time constant held)
        options += _lab_option(effect, EFFECTS[effect].lab_parameters(dict(params), plant, speed, tension))
    design_file = Path(design) if design is not None else find_design()
    lab = Lab.create(load_design(design_file), options, plant=plant)
    # Appendix B's lowered loop gains, with the tension gain low enough for the stiff nominal
    # plant (as datasets/make.py does for nominal-noise)
    a = noise_injection(lab, seed=seed, speed=speed, tension=tension, gain_scale=NOISE_GAINS, name="noise").dataset
    # steady running: the lab's `steady` experiment runs the full loop gains, which the stiff
    # nominal plant does not tolerate; a run with the lowered gains and a negligible injection
    # (0.1 % tension variation) is steady running for the diagnosis (logged without d)
    b = noise_injection(lab, seed=seed + 1, runs=2, samples=2048, tension_variation=1e-3, r1=0.016, r2=0.0165,
                        speed=speed, tension=tension, gain_scale=NOISE_GAINS, name="steady").dataset
    runs = []
    for k, run in enumerate(a.runs + b.runs[:1]):
        kind = run.kind if k < len(a.runs) else "steady"
        cols = {"t": np.asarray(run.t), **{c: _logged(v) for c, v in run.signals.items()
                                          if kind != "steady" or c not in ("d1", "d2")}}
        runs.append(({"file": f"run-{k:02d}.csv", "kind": kind, "r1": run.r1, "r2": run.r2}, cols))
    return dataset_in_memory(f"blind-{seed}", a.sample_rate_hz, runs, a.plant_table, a.operating_point, None,
                             "blind-check case (virtual lab)")


lab_scenario.library_only = True  # type: ignore[attr-defined]


def generator2_scenario():
    """The second, independent generator (`tapeid.generator2`) as a scenario generator (20 noise runs
    and a 4096-sample steady run)."""

    def generator2(scenario, seed):
        made = simulate_dataset({k: dict(v) for k, v in scenario["effects"].items()} or None, seed, steady=True,
                                speed=scenario["speed"], tension=scenario["tension"],
                                thickness=scenario["thickness"])
        runs = [({"file": f"run-{i:02d}.csv", "kind": r["kind"], "r1": float(r["columns"]["r1"][0]),
                  "r2": float(r["columns"]["r2"][0])}, r["columns"]) for i, r in enumerate(made["runs"])]
        return dataset_in_memory(made["name"], made["sample_rate_hz"], runs, made["plant"], made["operating_point"],
                                 None, made["notes"])

    return generator2


__all__ = [
    "BlindCheck",
    "Case",
    "DELAYS",
    "NOISE_GAINS",
    "OPERATING_RANGES",
    "OUTSIDE_RANGES",
    "PAPER_POINT",
    "RANGES",
    "THICKNESSES",
    "blinded",
    "draw_case",
    "draw_scenario",
    "generator2_scenario",
    "lab_generator",
    "lab_scenario",
    "nominal_scenario",
    "run_blindcheck",
]
