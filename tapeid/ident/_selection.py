"""Structure selection: which effects the frequency response asks for, and whether the result is adequate.

One engine (`tapeid.ident._engine`) and one procedure for `identify` and the diagnosis:

1. the start structure is fitted from a few starts (the multimodal slots — K, the delays —
   screened on a grid);
2. forward selection: each candidate effect is added to the current structure in a nested trial
   that starts at the parent's optimum with the new slot at its neutral value (plus a screened
   start for a delay, a second start for a lag); the candidate with the largest likelihood ratio
   ``LR = 2 (V_parent - V_child) / s`` joins while LR exceeds both the chi-square quantile at
   `ALPHA` and the BIC penalty ``ln(nu)`` — ``s = max(1, 2 V_child/nu_child)`` is the
   quasi-likelihood dispersion, so that a model that misses the data for another reason does not
   make every added parameter look significant (the structure-selection notes);
3. backward elimination: each member of the final set is dropped in turn (refitted without it);
   a member whose LR of being kept is no longer significant is dropped, so the order of
   discovery cannot leave a wrong member in;

   in both directions an effect must also be significant against the scatter between runs: the
   Wald statistic of its value against its neutral one with the delete-one-run jackknife's
   standard error (when the runs are given as replicates). The radii drift within and between
   runs, which the model at the mean radii does not see; and it must exceed the model's
   resolution (each parameter's `EffectParameter.resolution`: a torque ratio of 1.003 is significant on data from an independent
   simulator with matched motors, and means nothing);
4. the adequacy gate: the final fit's ``2 V/nu`` against its distribution (`ADEQUACY_LEVEL`), per
   channel as well, and the whiteness of the standardised residual across frequency.

A trial that fails (IPOPT's status) or ends above its parent — impossible at the optimum of a
model that contains the parent — is retried from other starts and, if it still does, recorded as
``failed``: it is never read as evidence. Every trial is kept, with its values, cost, status and
decision.
"""

from __future__ import annotations

__all__ = [
    "ADEQUACY_SIGMAS",
    "Adequacy",
    "CANDIDATE_SLOTS",
    "COVARIANCE_FACTOR",
    "SelectionResult",
    "Selector",
    "Trial",
]

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from scipy import special  # chi-square tails (scipy.stats costs half a second to import)

from tapeid.errors import SolverError
from tapeid.ident._engine import EngineProblem, ProblemData, Solution, neutral_value
from tapeid.ident._residuals import whiteness
from tapeid.model import FREQUENCY_RESPONSE, effects_seen_by, response_slots, slot_parameter


def candidate_slots() -> dict[str, tuple[str, ...]]:
    """The effects the structure selection can add, by the slots they fit: every effect the
    frequency response sees (air entrainment as the spring constant K), from the registry now."""
    return {name: response_slots(name) for name in effects_seen_by(FREQUENCY_RESPONSE)}


#: The candidates of the registry at import (`candidate_slots` reads it when called).
CANDIDATE_SLOTS: Mapping[str, tuple[str, ...]] = MappingProxyType(candidate_slots())
#: Significance level of a likelihood-ratio step.
ALPHA = 1e-3
#: The adequacy gate: the fit is inadequate when 2V/nu exceeds its expected value by more than
#: this many standard deviations sqrt(2/nu) of a chi-square, after the covariance factor.
ADEQUACY_SIGMAS = 6.0
#: Expected 2V/nu of a right model with an FRF covariance estimated from the runs (the sample ML
#: inflation, of the order of 10 % for 20 runs and two inputs; measured on the lab: see the tests).
COVARIANCE_FACTOR = 1.08
#: At most this many effects in one structure (every candidate at once is five).
MAX_MEMBERS = 6
#: Relative tolerance of "a richer model ends above its parent".
ABOVE_PARENT_TOL = 1e-7


def resolution(slot: str) -> float:
    """The smallest effect the selection reports, as a distance from the neutral value
    (`EffectParameter.resolution`): below it an effect changes the response by less than the
    systematic error of the linearised, frozen-radius model on data from an independent simulator
    (a torque ratio of 1.002-1.004 was found significant on the lab and generator2 with matched
    motors: the radius drift over a run and the simulators' own discretisation); the tolerances of
    the must-show are 2 % and 0.5 ms."""
    q = slot_parameter(slot)
    return q.resolution if q is not None else 0.0


def multimodal(slot: str) -> bool:
    """The cost is multimodal in ``slot`` (the spring K, a delay): its starts are screened."""
    q = slot_parameter(slot)
    return bool(q is not None and q.multimodal)


def extra_starts(slot: str) -> tuple[float, ...]:
    """Starts of a new ``slot`` besides its neutral value (a lag's typical time constant)."""
    q = slot_parameter(slot)
    return q.starts if q is not None else ()


@dataclass(frozen=True)
class Trial:
    """One fit of the selection: what was tried, the outcome and the decision taken on it."""

    step: int
    action: str  # "start", "add", "drop"
    effect: str | None
    structure: tuple[str, ...]
    values: Mapping[str, float]
    cost: float | None
    dof: int
    status: str
    lr: float | None
    threshold: float
    decision: str  # "start", "taken", "rejected", "failed", "kept", "dropped"
    note: str = ""
    parent_cost: float | None = None  # the cost of the model the trial added to or dropped from

    def to_json(self) -> dict:
        return {"step": self.step, "action": self.action, "effect": self.effect, "structure": list(self.structure),
                "values": {k: float(v) for k, v in self.values.items()},
                "cost": None if self.cost is None else float(self.cost), "dof": int(self.dof),
                "solver_status": self.status, "lr": None if self.lr is None else float(self.lr),
                "threshold": float(self.threshold), "decision": self.decision, "note": self.note,
                "parent_cost": None if self.parent_cost is None else float(self.parent_cost)}


@dataclass(frozen=True)
class Adequacy:
    """The adequacy gate of a fit: the chi-square test overall and per channel, and whiteness."""

    adequate: bool
    ratio: float  # 2V/nu
    limit: float
    p_value: float
    channel_ratio: Mapping[str, float]
    whiteness_p: Mapping[str, float]
    reason: str

    def to_json(self) -> dict:
        return {"adequate": bool(self.adequate), "chi2_ratio": float(self.ratio), "limit": float(self.limit),
                "p_value": float(self.p_value), "channel_chi2_ratio": {k: float(v) for k, v in self.channel_ratio.items()},
                "whiteness_p": {k: float(v) for k, v in self.whiteness_p.items()}, "reason": self.reason}


@dataclass(frozen=True)
class SelectionResult:
    """The selected structure, its fit, every trial, and the adequacy of the final fit."""

    members: tuple[str, ...]
    required: tuple[str, ...]
    solution: Solution
    dof: int
    trials: tuple[Trial, ...] = field(default=())


def _free(required: Sequence[str], members: Sequence[str]) -> tuple[str, ...]:
    slots = list(required)
    for m in members:
        slots += [s for s in response_slots(m) if s not in slots]
    return tuple(slots)


def _values(sol: Solution) -> dict[str, float]:
    return {s: sol.value(s) for s in sol.free}


def _start_of(sol: Solution) -> dict[str, float]:
    return {s: sol.value(s) for s in sol.slots}


class Selector:
    """Runs the selection on one dataset's `ProblemData` with an `EngineProblem`."""

    def __init__(self, problem: EngineProblem, data: ProblemData, required: Sequence[str],
                 progress: Callable[[str], None] | None = None, alpha: float = ALPHA,
                 replicates: Sequence[ProblemData] = ()):
        self.problem, self.data = problem, data
        self.required = tuple(required)
        self.replicates = tuple(replicates)
        self.say = progress or (lambda text: None)
        self.threshold = max(float(special.chdtri(1, alpha)), math.log(problem.n_res))
        self.trials: list[Trial] = []
        #: the best optimum found so far of each structure, by its set of free slots (`optimum`)
        self.optima: dict[frozenset[str], Solution] = {}

    def _keep(self, sol: Solution | None) -> None:
        if sol is not None and sol.ok:
            known = self.optima.get(frozenset(sol.free))
            if known is None or sol.cost < known.cost:
                self.optima[frozenset(sol.free)] = sol

    def dof(self, free: Sequence[str]) -> int:
        return self.problem.n_res - len(free)

    def _record(self, step, action, effect, members, sol, lr, decision, note="", parent=None):
        free = _free(self.required, members)
        self.trials.append(Trial(step, action, effect, tuple(members), _values(sol) if sol is not None else {},
                                 None if sol is None or not sol.ok else sol.cost, self.dof(free),
                                 "not_run" if sol is None else sol.status, lr, self.threshold, decision, note,
                                 None if parent is None else parent.cost))

    def jackknife(self, sol: Solution) -> np.ndarray:
        """Delete-one-run jackknife standard errors of ``sol``'s free slots (NaN without replicates):
        se_J^2 = (M-1)/M sum_i (theta_(i) - mean)^2, each theta_(i) one Gauss-Newton step from
        ``sol`` on the data without run i."""
        M = len(self.replicates)
        if M < 4:
            return np.full(len(sol.free), np.nan)
        est = self.problem.jackknife_estimates(sol, self.data, self.replicates)
        return np.sqrt((M - 1) / M * np.sum((est - est.mean(axis=0)) ** 2, axis=0))

    def wald(self, sol: Solution, effect: str, se_runs: np.ndarray | None = None) -> float:
        """((value - neutral)/se_runs)^2 of the effect's slot: its significance against the scatter
        between runs (inf without replicates, so that the likelihood ratio alone decides)."""
        se = self.jackknife(sol) if se_runs is None else se_runs
        out = math.inf
        for slot in response_slots(effect):
            i = sol.free.index(slot)
            if np.isfinite(se[i]) and se[i] > 0:
                out = min(out, ((sol.value(slot) - neutral_value(slot, self.data.plant)) / se[i]) ** 2)
        return out

    def resolved(self, sol: Solution, effect: str) -> bool:
        """The effect's value lies beyond its `resolution` from its neutral value."""
        return all(abs(sol.value(s) - neutral_value(s, self.data.plant)) > resolution(s)
                   for s in response_slots(effect))

    def best_of(self, starts: Sequence[Mapping[str, float]], free: Sequence[str]) -> tuple[Solution | None, list[Solution]]:
        sols = [self.problem.solve(self.data, st, free) for st in starts]
        ok = [s for s in sols if s.ok]
        for s in ok:
            self._keep(s)
        return (min(ok, key=lambda s: s.cost) if ok else None), sols

    def fit_start(self, members: Sequence[str]) -> Solution:
        """The start structure: its multimodal slots (K, the delays) screened on their grids first
        (one after the other, from the plant's values), one solve from the best point, then a solve
        from any other screened minimum that beats that solution."""
        free = _free(self.required, members)
        plant = self.data.plant
        slots = self.problem.slots
        point = Solution(np.array([neutral_value(s, plant) for s in slots]), self.data.z_start, math.inf, "", 0,
                         tuple(free), slots)
        start: dict[str, float] = {}
        screened = [s for s in free if multimodal(s)]
        for slot in screened:
            if slot in free:
                best_v = self.problem.screen(self.data, point, slot, n_best=1)
                if best_v:
                    start[slot] = best_v[0]
                    theta = point.theta.copy()
                    theta[slots.index(slot)] = best_v[0]
                    point = Solution(theta, point.z, math.inf, "", 0, point.free, slots)
        first = self.problem.solve(self.data, start, free)
        base = first if first.ok else point
        starts = [{**_start_of(base), slot: v} for slot in screened
                  for v in self.problem.screen(self.data, base, slot, below=base.cost)]
        best, sols = self.best_of(starts, free)
        cands = [s for s in [first, best] if s is not None and s.ok]
        if not cands:
            statuses = sorted({s.status for s in [first] + sols})
            raise SolverError(f"IPOPT failed to fit the start structure {list(free)} from all {len(starts) + 1} "
                              f"starts (statuses {', '.join(statuses)})", statuses[-1] if statuses else "failed")
        return min(cands, key=lambda s: s.cost)

    def fit_given(self, members: Sequence[str], order: Sequence[str] | None = None) -> SelectionResult:
        """A given structure (no selection): its start fit, recorded as the one trial; the free
        slots reported in ``order`` (default: required, then the members')."""
        sol = self.fit_start(members)
        if order is not None:
            sol = Solution(sol.theta, sol.z, sol.cost, sol.status, sol.iterations, tuple(order), sol.slots)
        self._record(0, "start", None, members, sol, None, "start")
        return SelectionResult(tuple(members), self.required, sol, self.dof(sol.free), tuple(self.trials))

    def add(self, parent: Solution, members: Sequence[str], effect: str, step: int) -> tuple[Solution | None, float | None]:
        """The nested trial ``members + [effect]`` from the parent's optimum (and screened starts)."""
        free = _free(self.required, list(members) + [effect])
        start = _start_of(parent)  # the new slot at its neutral value: the parent's cost exactly
        first, sols = self.best_of([start], free)
        below = first.cost if first is not None else math.inf
        starts = []
        for slot in response_slots(effect):
            if multimodal(slot):  # screened starts that beat the first
                starts += [{**start, slot: v} for v in self.problem.screen(self.data, parent, slot, below=below)]
            starts += [{**start, slot: v} for v in extra_starts(slot)]
        more, more_sols = self.best_of(starts, free)
        sols += more_sols
        ok = [s for s in (first, more) if s is not None]
        best = min(ok, key=lambda s: s.cost) if ok else None
        if best is not None and best.cost > parent.cost * (1 + ABOVE_PARENT_TOL) + 1e-9:
            # cannot be the optimum of a model containing the parent: retry from the parent's
            # optimum with the new slot a little off neutral, then give up on it
            retry, _ = self.best_of([{**start, s: neutral_value(s, self.data.plant) * 1.01 + 1e-4}
                                     for s in response_slots(effect)], free)
            best = retry if retry is not None and retry.cost <= parent.cost * (1 + ABOVE_PARENT_TOL) + 1e-9 else None
            if best is None:
                self._record(step, "add", effect, list(members) + [effect], min(sols, key=lambda s: s.cost)
                             if sols else None, None, "failed",
                             "ended above its parent from every start (not the optimum of the richer model)",
                             parent)
                return None, None
        if best is None:
            statuses = sorted({s.status for s in sols})
            self._record(step, "add", effect, list(members) + [effect], sols[0], None, "failed",
                         f"IPOPT failed from all {len(sols)} starts ({', '.join(statuses)})", parent)
            return None, None
        disp = max(1.0, 2 * best.cost / self.dof(free))
        return best, 2 * (parent.cost - best.cost) / disp

    def run(self, members: Sequence[str], candidates: Sequence[str]) -> SelectionResult:
        members = list(members)
        self.say(f"fitting the start structure {self._label(members)}")
        current = self.fit_start(members)
        self._record(0, "start", None, members, current, None, "start")
        step = 0
        while len(members) < MAX_MEMBERS:
            step += 1
            results = []
            for effect in candidates:
                if effect in members:
                    continue
                self.say(f"step {step}: trying {effect}")
                sol, lr = self.add(current, members, effect, step)
                if sol is not None:
                    results.append((lr, effect, sol))
            if not results:
                break
            results.sort(key=lambda r: -r[0])
            # the best candidate by LR that is also significant against the scatter between runs
            pick, notes = None, {}
            for lr_i, eff_i, sol_i in results:
                if lr_i <= self.threshold:
                    notes[eff_i] = f"LR {lr_i:.3g} <= {self.threshold:.3g}"
                    continue
                if pick is not None:
                    notes[eff_i] = f"LR {lr_i:.3g} below {pick[1]}'s {pick[0]:.3g}"
                    continue
                if not self.resolved(sol_i, eff_i):
                    notes[eff_i] = (f"LR {lr_i:.3g}, but its value is within the resolution of the model "
                                    f"({', '.join(f'{s} = {sol_i.value(s):.4g}' for s in response_slots(eff_i))})")
                    continue
                w = self.wald(sol_i, eff_i)
                if w <= self.threshold:
                    notes[eff_i] = (f"LR {lr_i:.3g}, but its value is within the scatter between runs "
                                    f"(jackknife Wald {w:.3g} <= {self.threshold:.3g})")
                    continue
                pick = (lr_i, eff_i, sol_i)
            for lr_i, eff_i, sol_i in results:
                taken = pick is not None and eff_i == pick[1]
                self._record(step, "add", eff_i, members + [eff_i], sol_i, lr_i, "taken" if taken else "rejected",
                             notes.get(eff_i, ""), current)
            if pick is None:
                break
            members.append(pick[1])
            current = pick[2]
        members, current = self.eliminate(members, current, step + 1)
        return SelectionResult(tuple(members), self.required, current, self.dof(current.free), tuple(self.trials))

    def eliminate(self, members: list[str], current: Solution, step: int) -> tuple[list[str], Solution]:
        """Backward elimination: drop the least significant member while it is not significant."""
        while True:
            disp = max(1.0, 2 * current.cost / self.dof(current.free))
            se_runs = self.jackknife(current)
            worst = None
            for m in members:
                rest = [x for x in members if x != m]
                free = _free(self.required, rest)
                start = _start_of(current)
                for s in response_slots(m):
                    if s not in self.required:
                        start[s] = neutral_value(s, self.data.plant)
                # The reduced structure was fitted by a forward step (from its parent's optimum and
                # the starts of its new slot): that optimum is its fit when its cost is below that of
                # this start. A solve from it only settles again (IPOPT takes 4 to 10 iterations to
                # reach its tolerance from an acceptable optimum; paper-fig4: two of its three drops,
                # 0.27 s of solves).
                known = self.optima.get(frozenset(free))
                if known is not None and known.cost <= self.problem.cost_at(self.data, start):
                    sol = Solution(known.theta, known.z, known.cost, known.status, known.iterations, free,
                                   known.slots)
                else:
                    sol, _ = self.best_of([start], free)
                if sol is None:
                    self._record(step, "drop", m, rest, None, None, "failed", "the reduced model did not solve",
                                 current)
                    continue
                lr = 2 * (sol.cost - current.cost) / disp
                w = self.wald(current, m, se_runs)
                evidence = min(lr, w) if self.resolved(current, m) else 0.0
                if worst is None or evidence < worst[0]:
                    worst = (evidence, m, rest, sol)
                self._record(step, "drop", m, rest, sol, lr, "kept" if evidence > self.threshold else "dropped",
                             f"LR of keeping {m}: {lr:.3g}" + (f", jackknife Wald {w:.3g}" if math.isfinite(w) else ""),
                             current)
            if worst is None or worst[0] > self.threshold:
                return members, current
            _, m, members, current = worst
            step += 1

    def _label(self, members) -> str:
        return "{" + ", ".join(list(self.required) + list(members)) + "}"


def assess_adequacy(problem: EngineProblem, data: ProblemData, sol: Solution, dof: int,
                    g_meas: np.ndarray, covariance: np.ndarray,
                    covariance_factor: float = COVARIANCE_FACTOR) -> Adequacy:
    """The adequacy gate of ``sol`` (module doc).

    Overall: 2V/nu against ``covariance_factor`` (1 + `ADEQUACY_SIGMAS` sqrt(2/nu)); the factor is
    the expected 2V/nu of a right model with this estimate of the covariance (`COVARIANCE_FACTOR`
    for the noise-injection FRF; larger for a covariance from the scatter of a few realisations). Per channel:
    the mean of |r|^2/var over the lines (1 for a right model), which says where a misfit lies.
    The whiteness of each channel's standardised residual across frequency (Ljung-Box) is
    reported, not gated on: the local polynomial method correlates neighbouring lines, so a right
    model's residual is not white across frequency at the shortest lags.
    """
    ratio = 2 * sol.cost / dof
    limit = covariance_factor * (1 + ADEQUACY_SIGMAS * math.sqrt(2.0 / dof))
    p_value = float(special.chdtrc(dof, 2 * sol.cost / covariance_factor))
    r = np.asarray(g_meas) - problem.model_response(sol, data)
    var = np.real(np.diagonal(np.asarray(covariance), axis1=1, axis2=2))  # vec order
    names = ("u1->V", "u1->T", "u2->V", "u2->T")
    channel_ratio, white = {}, {}
    for c, name in enumerate(names):
        z = r[:, c % 2, c // 2] / np.sqrt(var[:, c])
        channel_ratio[name] = float(np.mean(np.abs(z) ** 2))
        white[name] = float(whiteness([z.real, z.imag], lags=max(2, min(25, len(z) // 4))).p_value)
    bad = [n for n, v in channel_ratio.items() if v > limit]
    if ratio > limit:
        reason = (f"2V/nu = {ratio:.3g} exceeds {limit:.3g} (p = {p_value:.2g}): the model misses the data beyond "
                  f"their own uncertainty" + (f", on {', '.join(bad)}" if bad else ""))
    else:
        reason = f"2V/nu = {ratio:.3g} within its expected range (limit {limit:.3g})"
    return Adequacy(ratio <= limit, ratio, limit, p_value, MappingProxyType(channel_ratio),
                    MappingProxyType(white), reason)
