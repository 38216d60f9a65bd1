"""A whole tuning run: spec + fitted plant -> tuned design, verified independently.

`tune` builds the plant set of the spec from the fit, measures the start design
(`tapeid.tune._verify`), solves the NLP (`tapeid.tune._nlp`) from ``spec.starts`` starting points
(in this order: the convex layer's result (`tapeid.tune._convex`, a start certified on the grid,
from the best detuned start design; without the spec's low-frequency gain floor when that cannot
hold with the poles fixed) when ``spec.convex_start``; the start design detuned until its sampled
loop is stable, `detuned_starts`; the start design itself; any ``extra_starts``; then random points in
the bounds), and keeps the candidate whose *verified* margins meet every goal at every
radius with the largest verified tension crossover (least over the radii). The NLP is not convex:
one run's optimum depends on IPOPT's path, which a change of the plant at rounding level can turn
(design/tune.toml's note), so a spec takes more than one start to be reproducible. When no candidate
meets the goals, `InfeasibleSpecError` names the binding constraint (loop, radius, frequency)
and the best margins reached.
"""

from __future__ import annotations

__all__ = [
    "InfeasibleSpecError",
    "TuneResult",
    "consistent_start",
    "detuned_starts",
    "objective_crossover",
    "plant_set_for",
    "tune",
    "velocity_in_range",
]

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from tapeid.control import LOOPS, ControllerDesign, discretize
from tapeid.errors import ParameterError, SolverError
from tapeid.ident import FitResult
from tapeid.tune._convex import ConvexResult, GainFloorConflict, convex_tune
from tapeid.tune._nlp import NLPSolution, TuningNLP
from tapeid.tune._plant import PlantSet, build_plant_set, radii_for
from tapeid.tune._spec import TuneSpec
from tapeid.tune._structure import apply
from tapeid.tune._verify import Verification, max_pole_radius, verify


class InfeasibleSpecError(SolverError):
    """No design of the structure meets the spec's goals; names the binding constraint.

    Attributes: ``binding`` (text: constraint, loop, radius, frequency) and ``best``
    (`Verification` of the design closest to feasible).
    """

    def __init__(self, message: str, status: str | None, binding: str, best: Verification | None):
        super().__init__(message, status)
        self.binding, self.best = binding, best


@dataclass(frozen=True)
class TuneResult:
    """Outcome of `tune` (immutable).

    Attributes
    ----------
    start, tuned : ControllerDesign
    start_check, tuned_check : Verification
        Independent margins of each design on the plant set.
    solver_status : str
        IPOPT's status of the chosen run.
    iterations : int
        IPOPT iterations of the chosen run (``total_iterations`` over all starts).
    runs : tuple of NLPSolution
    elapsed_s : float
        Wall time [s].
    """

    start: ControllerDesign
    tuned: ControllerDesign
    start_check: Verification
    tuned_check: Verification
    solver_status: str
    iterations: int
    total_iterations: int
    runs: tuple[NLPSolution, ...]
    elapsed_s: float
    convex: ConvexResult | None = None

    def crossover_rad_s(self) -> dict[str, float]:
        """Least crossover over the radii of each loop of the tuned design [rad/s]."""
        return {lp: self.tuned_check.crossover(lp) for lp in LOOPS}

    def to_json(self, design_path: str | None = None) -> dict:
        """The JSON object of ``tapeid tune --json`` (``design``: the path the tuned design was written to)."""
        return {"crossover_rad_s": self.crossover_rad_s(),
                "start_crossover_rad_s": {lp: self.start_check.crossover(lp) for lp in LOOPS},
                "margins": [m.to_dict() for m in self.tuned_check.margins],
                "start_margins": [m.to_dict() for m in self.start_check.margins],
                "stable": self.tuned_check.stable,
                "solver_status": self.solver_status, "iterations": self.iterations,
                "total_iterations": self.total_iterations, "elapsed_s": self.elapsed_s, "design": design_path}


def plant_set_for(spec: TuneSpec, fit: FitResult, source: str = "<fit>") -> PlantSet:
    """The spec's radius cases of ``fit``, sampled at the start design's rate.

    Raises `ParameterError` naming the key when the fit does not match the spec (a required
    effect missing, a radius outside the fitted reel).
    """
    missing = [e for e in spec.required_effects if e not in fit.effects]
    if missing:
        raise ParameterError(f"{spec.source}: [plant].required_effects: the fitted plant ({source}) has no "
                             f"{missing}; its effects are {list(fit.effects) or 'none'}")
    cases = []
    for c in spec.radii:
        r1, r2 = radii_for(c.position, fit) if c.position else (c.r1, c.r2)
        cases.append((c.label, r1, r2))
    return build_plant_set(fit, cases, spec.start.sample_time, source, spec.speed, spec.tension, spec.cases)


def objective_crossover(check: Verification, spec: TuneSpec) -> float:
    """The crossover the NLP maximises, as verified: the least tension crossover [rad/s] over the
    radii of the nominal case and of every case marked ``objective``."""
    cases = [""] + [c.label for c in spec.cases if c.objective]
    return min(check.crossover("tension_loop", c) for c in cases)


def velocity_in_range(check: Verification, spec: TuneSpec, hold) -> bool:
    """The verified velocity crossover at each radius within [hold, ratio hold] (1 % slack)."""
    if not hold:
        return True
    ratio = spec.velocity_max_ratio or math.inf
    return all(0.99 * h <= m.crossover_rad_s <= 1.01 * ratio * h for m, h in zip(check.of("velocity_loop"), hold))


def consistent_start(spec: TuneSpec, plants: PlantSet, nlp: TuningNLP, values, fallback: float = 100.0) -> np.ndarray:
    """The NLP's start for tuned ``values``, with w_c just below the design's own verified
    (lowest) crossover (coarse grid), so that the crossover constraints hold at the start: IPOPT
    from a w_c the design does not reach can drive w_c to its lower bound and stall."""
    try:
        wc = objective_crossover(verify(apply(spec.start, spec.parameters, values), plants, n=2000), spec)
    except ParameterError:
        wc = math.nan
    return nlp.start_vector(values, 0.97 * wc if math.isfinite(wc) and wc > spec.w_min else fallback)


def detuned_starts(spec: TuneSpec, plants: PlantSet, nlp: TuningNLP, wc: float, keep: int = 1) -> list[np.ndarray]:
    """Starts near the start design that the NLP can work from: the tension gain scaled by
    0.25...1 and the tension loop's tuned poles (roll-off, lead) moved down by up to 2x, clipped to
    the bounds; the ``keep`` closed-loop-stable ones (at every radius) with the least violated
    grid constraint. The paper's design itself has too much gain near Nyquist for a fitted delay
    of a few ms (its sampled loop is unstable), and IPOPT from an unstable start can stall."""
    base = np.array([p.start for p in spec.parameters])
    scored = []
    for gain in (1.0, 0.7, 0.5, 0.35, 0.25):
        for roll in (1.0, 0.7, 0.5):
            v = base.copy()
            for i, p in enumerate(spec.parameters):
                if p.loop == "tension_loop" and p.section is None:
                    v[i] *= gain
                elif p.loop == "tension_loop" and p.kind == "poles":
                    v[i] *= roll
            v = np.clip(v, [p.lower for p in spec.parameters], [p.upper for p in spec.parameters])
            try:
                d = apply(spec.start, spec.parameters, v)
            except ParameterError:
                continue
            dd = discretize(d)
            if all(max_pole_radius(d, p, dd) < 1.0 for p in plants.plants):
                z = nlp.start_vector(v, wc * gain)
                scored.append((nlp.binding(z)[0], v))
    scored.sort(key=lambda t: -t[0])
    return [consistent_start(spec, plants, nlp, v, wc) for _, v in scored[:keep]]


def tune(spec: TuneSpec, plants: PlantSet, progress: Callable[[str], None] | None = None,
         extra_starts: tuple = (), lean: bool = True, warm_start=None) -> TuneResult:
    """Tune ``spec`` on ``plants`` (see module docstring).

    Parameters
    ----------
    spec : TuneSpec
        The tuning spec (`tapeid.tune.load_spec`): start design, tuned parameters and their
        bounds, goals per loop, radii and operating cases.
    plants : PlantSet
        The fitted plant at the spec's radii and cases (`plant_set_for`).
    progress : callable, optional
        Called with one line per stage.
    extra_starts : tuple
        Further starts of the NLP (parameter vectors, log scale), tried after the spec's.
    lean : bool
        See `TuningNLP` (False: the benchmark's baseline).
    warm_start : sequence of float, optional
        Tuned values (their units) of a design to start from first, before the spec's starts
        (`tapeid.tune._robust` re-tunes so from the last design with more members).

    Returns
    -------
    TuneResult
        The start and tuned designs with their independently verified margins.

    Raises
    ------
    ParameterError
        ``hold_velocity_crossover`` with a start design whose velocity loop has no crossover.
    InfeasibleSpecError
        No candidate meets every goal at every radius; the message names the binding constraint.

    Examples
    --------
    The spec of ``design/tune.toml`` on the stored fit of paper-fig4, three radii times three
    cases (nominal, steady gains, start-up without the air film):

    >>> from tapeid.tune import load_fit, load_spec, plant_set_for, tune
    >>> spec = load_spec("design/tune.toml")
    >>> plants = plant_set_for(spec, load_fit("tests/data/fit-paper-fig4.json"))
    >>> spec.start.name, len(plants.plants)
    ('paper', 9)

    The tuning itself (three NLP starts) takes about 20 s (``tests/test_tune.py`` runs it and checks its margins):

    >>> result = tune(spec, plants)  # doctest: +SKIP
    >>> round(result.crossover_rad_s()["tension_loop"])  # doctest: +SKIP
    103
    """
    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    start_check = verify(spec.start, plants)
    hold = [m.crossover_rad_s for m in start_check.of("velocity_loop")] if spec.hold_velocity_crossover else []
    if any(not math.isfinite(h) for h in hold):
        raise ParameterError(f"{spec.source}: [goals].hold_velocity_crossover: the start design's velocity loop "
                             "has no crossover at some radius; set it false")
    say(f"start design '{spec.start.name}': tension crossover {start_check.crossover('tension_loop'):.1f} rad/s "
        f"(least over {len(plants.plants)} radii)")
    nlp = TuningNLP(spec, plants, hold, velocity_max_ratio=spec.velocity_max_ratio, lean=lean)
    say(f"NLP: {nlp.n} parameters, {len(nlp.lbg)} constraints on {len(nlp.grid)} frequencies")
    wc0 = objective_crossover(start_check, spec)
    wc0 = wc0 if math.isfinite(wc0) else 100.0
    detuned = detuned_starts(spec, plants, nlp, wc0)
    starts = list(detuned)
    convex = None
    if spec.convex_start and detuned:
        d0 = apply(spec.start, spec.parameters, np.exp(detuned[0][:nlp.n]))
        try:
            convex = convex_tune(spec, plants, d0, hold)
        except GainFloorConflict as exc:
            # the floor needs the poles to move, which only the NLP does: the convex layer's start
            # without the floor, from which the NLP restores it (on design/tune.toml into a local
            # optimum, 96.3 rad/s, below the 102.6 of the other two starts: hence three starts)
            say(f"{exc}; the convex layer's start without the floor")
            try:
                convex = convex_tune(replace(spec, tension_gain_hold_rad_s=None), plants, d0, hold)
            except SolverError as exc2:
                say(f"convex layer: no start ({exc2})")
        except SolverError as exc:  # the linearised goals have no solution near the detuned start
            say(f"convex layer: no start ({exc})")
        if convex is not None:
            dc = apply(spec.start, spec.parameters, convex.values)
            cchk = verify(dc, plants)
            say(f"convex layer (Clarabel): {convex.iterations} iterations, {convex.status}, {convex.elapsed_s:.2f} s; "
                f"verified: {'meets the goals' if cchk.meets(spec.goals) else 'misses a goal'}, tension crossover "
                f"{cchk.crossover('tension_loop'):.1f} rad/s")
            starts.insert(0, consistent_start(spec, plants, nlp, convex.values, wc0))
    starts += [consistent_start(spec, plants, nlp, [p.start for p in spec.parameters], wc0)]
    starts += [consistent_start(spec, plants, nlp, v, wc0) for v in extra_starts]
    if warm_start is not None:
        starts.insert(0, consistent_start(spec, plants, nlp, warm_start, wc0))
    starts = starts[:spec.starts] + [consistent_start(spec, plants, nlp, np.exp(z[:nlp.n]), wc0) for z in
                                     nlp.random_starts(max(spec.starts - len(starts), 0), spec.seed)]
    runs, best = [], None
    for i, z0 in enumerate(starts):
        sol = nlp.solve(z0)
        runs.append(sol)
        msg = f"start {i + 1}/{len(starts)}: {sol.status}, {sol.iterations} iterations, w_c >= {sol.crossover_rad_s:.1f} rad/s"
        if sol.feasible:
            try:
                d = apply(spec.start, spec.parameters, sol.values, name=f"{spec.name}")
            except ParameterError as exc:
                say(msg + f"; rejected ({exc})")
                continue
            chk = verify(d, plants)
            ok = chk.meets(spec.goals) and velocity_in_range(chk, spec, hold)
            fails = chk.failures(spec.goals)
            msg += (f"; verified: {'meets the goals' if ok else 'misses a goal'}"
                    + (f" ({fails[0]})" if fails else "" if ok else " (velocity crossover out of range)")
                    + f", tension crossover {chk.crossover('tension_loop'):.1f} rad/s (objective "
                      f"{objective_crossover(chk, spec):.1f})")
            if ok and (best is None or objective_crossover(chk, spec) > objective_crossover(best[2], spec)):
                best = (sol, d, chk)
        say(msg)
    total = sum(r.iterations for r in runs)
    if best is None:
        closest = min(runs, key=lambda r: r.max_violation)
        try:
            chk = verify(apply(spec.start, spec.parameters, closest.values), plants)
        except ParameterError:
            chk = None
        reach = ""
        if chk is not None:
            reach = "; best margins reached: " + ", ".join(
                f"{m.loop}@{m.radius}{' (' + m.case + ')' if m.case else ''}: PM {m.pm_deg:.1f} deg, "
                f"GM {m.gm_db:.1f} dB, Ms {m.ms_db:.1f} dB"
                for m in chk.margins)
        raise InfeasibleSpecError(f"{spec.source}: the goals cannot all hold with this structure and bounds; "
                                  f"binding constraint: {closest.binding}{reach}", closest.status, closest.binding, chk)
    sol, design, chk = best
    return TuneResult(spec.start, design, start_check, chk, sol.status, sol.iterations, total, tuple(runs),
                      time.perf_counter() - t0, convex)
