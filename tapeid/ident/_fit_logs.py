"""Identification from logs without injection: the time-domain output-error fit of start-up, steady
and other operating runs, and what such data can and cannot identify.

Runs without injected noise carry no frequency response to fit; what they carry is the response of
the plant to the inputs the controller applied. The output-error fit replays the logged inputs
u1, u2 through the one model's RK4 sample (`tapeid.model.Simulator.sample`) and fits the
parameters and each window's initial state to the logged outputs [V, T]:

    V = 1/2 sum_windows sum_k sum_o ((y_o,model[k] - y_o,meas[k]) / sigma_o)^2,

with V as the encoders give it (each reel's angle differenced over the sample before). When every
run is steady the speed's residual is compared as the tape position, its running sum over the
window (`encoder_position`): the encoder's quantisation is white noise on the angle, so differenced
white noise on V, and the loop, excited by its own sensor noise alone, feeds it into the logged
inputs; weighted as white it pulled the lab's sensor lag on steady runs at 0.5 and 2 m/s to twice
its value (`position_windows`). The runs
are cut into windows of `WINDOW_SAMPLES`, each with its own initial state: the plant's speed is
an integrator, so over a long record an open-loop replay drifts with any small error of the
motor parameters, and a window bounds that drift while keeping every sample.

Exact derivatives without a compile per dataset: one CasADi function takes one sample and carries
the forward sensitivities of the state to the fitted parameters and the window's initial state
(through the sample's Jacobians: exact, no finite differences). It depends only on the model's
structure, so it is compiled to C once per structure, with a driver that steps it over the samples
of every window (the windows in parallel), and cached on disk under a key of the code it is built
from, for every dataset, record length and number of runs (`tapeid.ident._logs_chain.SensitivityStep`): a dataset whose
structures are cached builds no expression graph and compiles nothing.

The minimisation is Levenberg-Marquardt on the Gauss-Newton Hessian J^T J (a trial step's cost
replayed without the sensitivities, the bounds by an active set), which is also the Fisher
information with white residuals: the Cramer-Rao bounds come from it with the initial states as
nuisance parameters, and so does the identifiability below. The time-domain residual is
not white (a lag or a drift the model misses, mains hum), so the reported standard error is the
largest of Fisher's, the block sandwich's (blocks of 0.1 and 0.4 s) and the scatter between
windows (`honest_covariance`), and the candidates are kept by the likelihood ratio's threshold in
its Wald form with that error (`present`). A parameter the probe does not identify but the final
fit keeps reports at least its honest error in the probe, where the parameters it cannot be told
from are free (`_with_probe_errors`): in the final fit, with those held, its error is conditional
on them. The cost has more than one minimum along the valley
of the input delay, the amplifier lag and the damping, so each probe is restarted from the
registry's starts of its lags (`restarts`) and keeps the better minimum. A lag is fitted from one RK4 substep up (`lag_floor`):
a shorter one is not replayed and its sensitivities blow up. On such a curved valley the Wald
error (the curvature at the optimum) is too small: the spring's error, and that of a parameter at
or near a bound, is its profile likelihood's where that is larger (`profiled`: held at the
estimate +- two errors, the rest refitted), and a parameter at a bound is not called identifiable
(`bound_verdict`); a delay or lag the runs cannot tell from another is told so, with the run that
separates them (`timing_verdict`).

Where the runs observe each parameter (`observed_at`): the speed its information comes from. The
spring at the dataset's operating speed is called identifiable only when the runs observe it there
(`operating_point_verdict`), to within `tapeid.ident._step_advice.SPRING_AIM` of its value: otherwise
the output says so, gives the spring where they observe it, and names the run that would identify
it (a speed-step or tension-set-point step at that speed: ``tapeid excite --steps``).

The measurement delay (the tension only, V not delayed) is exact as in the `Simulator`: the
measured T at sample k is the tension at the fraction g = 1 - b of sample k - m - 1 for a delay
(m + b) dt, differentiable in b; before a run its tension is the first sample's (steady
pre-history), and in a window inside a run the first tensions, measured before it, are left out.

What these data can identify: the Fisher information of the probe structure (K or the air film,
D, the input and measurement delays, both lags, the torque ratio), fitted with every candidate
free, with the initial states as nuisance. A parameter whose Cramer-Rao bound is not small
against its value (`identifiable_limit`) is named as not identifiable with its bound and the reason (the
runs do not excite it, or it cannot be told from another parameter), held at its neutral value (a
lag absent, no delay) and left out of the fit; so is an identifiable one whose estimate does not
differ from its neutral value (`present`), unless holding it moves a kept parameter beyond
`MOVED` of its probe error (`_moved`): then it is kept, not called identifiable. The bound
selects the model; the output calls a reported parameter identifiable only when two of its
reported errors fit inside the error it promises (`promised_error`, `reported_verdict`).

The spring: a start-up from rest (`START_FRACTION`) passes through the tape at rest, and an air
film that builds with speed (``air_entrainment``) shows as a spring that softens over the run. So
from rest the probe is fitted twice, with the plain spring K and with the air film (the plant
table's K the spring at rest, the film's ``K_eff`` at 5 m/s and 0.28 N and its time constant
fitted), and the film is taken when its likelihood ratio (`film_statistic`) clears the threshold
of the frequency-domain selection (`tapeid.ident._selection.ALPHA`, and the BIC's 2 ln N for its
two parameters) and the runs bound it (`film_weakness`: its parameters' honest errors finite, its
spring's within `RELATIVE_LIMIT`). The film's K_eff is the spring at the operating speed: it is
called identifiable only when that is (`operating_point_verdict`). Without the film the fitted
spring is K. The film's K_eff is seen only once the
film has built (about tau_air after the start-up's transient), where the loop moves the plant with
little more than the fed-back sensor noise: on the lab's Fig. 4 plant two 2 s start-ups and a
steady run bound it to about 9 % (twelve start-ups: 5 %), where the same runs of a plain spring
bound K to 1 %.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from scipy import special

from tapeid.data import Dataset
from tapeid.errors import SolverError
from tapeid.ident._fit_result import PARAMETER_ALIASES, FitResult, display_name
from tapeid.ident._logs_errors import (
    PROFILE_STEP,
    Profile,
    correlation,
    honest_covariance,
    partial_inverse,
    profiled,
    with_errors,
)
from tapeid.ident._logs_problem import (
    OFFSET_SCALE,
    START_FRACTION,
    LogsProblem,
    LogsSolution,
    Windows,
    fit_structure,
    is_lag,
    levenberg_marquardt,
    log_runs,
    noise_floor,
    restarts,
    windows_of,
)
from tapeid.ident._residuals import whiteness
from tapeid.ident._selection import ALPHA, Adequacy, Trial, resolution
from tapeid.ident._step_advice import SPRING_AIM, step_experiment
from tapeid.model import (
    TIME_DOMAIN,
    OperatingPoint,
    PlantParameters,
    delay_parameter,
    effects_seen_by,
    measurement_effects,
    parameter_of,
    parameters_seen_by,
    spring_effect,
)

#: The Table II values the time-domain fit can be given.
NOMINAL_FITTABLE: tuple[str, ...] = ("K", "D", "beta", "Kt", "J_m")


def fittable() -> tuple[str, ...]:
    """The parameters the time-domain fit can be given: Table II's, and every effect parameter the
    time domain sees (the registry's `EffectParameter.evidence`)."""
    return NOMINAL_FITTABLE + parameters_seen_by(TIME_DOMAIN, own_slots=False)


def candidates() -> tuple[str, ...]:
    """The candidate effects of the time-domain probe: every effect the time domain sees, but the
    air film, which is a probe of its own (`fit_logs`)."""
    return tuple(e for e in effects_seen_by(TIME_DOMAIN) if e != spring_effect())


def probe_value(key: str) -> float | None:
    """The value at which the sensitivity to ``key`` is probed (`EffectParameter.probe`: a lag of
    2 ms, a delay of 1 ms; the sensitivity of the outputs to a lag at 0 vanishes)."""
    return parameter_of(key)[1].probe if "." in key else None


def identifiable_limit(key: str, value: float) -> float:
    """A parameter is identifiable when its Cramer-Rao bound is below this: the parameter's own
    absolute limit (`EffectParameter.identifiable`: a delay [s], the ratio [-]), else
    `RELATIVE_LIMIT` of its value."""
    q = parameter_of(key)[1] if "." in key else None
    return q.identifiable if q is not None and q.identifiable is not None else RELATIVE_LIMIT * abs(value)


def promised_error(key: str, value: float) -> float:
    """The error the output promises for a parameter it calls identifiable: the parameter's own
    absolute limit (`EffectParameter.identifiable`: a delay's 0.5 ms, the ratio's 0.02), a lag's
    `LAG_PROMISE` of its value (a time constant moves the response less than a gain), else
    `PROMISE` of its value. The reported parameter is called identifiable only when two of its
    honest standard errors fit inside it (`reported_verdict`): a value known to 4 % is no 5 %
    answer (the spring at the operating speed keeps the same rule, `SPRING_AIM`)."""
    q = parameter_of(key)[1] if "." in key else None
    if q is not None and q.identifiable is not None:
        return q.identifiable
    return (LAG_PROMISE if is_lag(key) else PROMISE) * abs(value)


#: The relative error promised for a parameter called identifiable (`promised_error`), and for a lag.
PROMISE = 0.05
LAG_PROMISE = 0.15
#: A parameter the final fit keeps takes the probe's error of a parameter held at its neutral value
#: when their estimates correlate beyond this in the probe (`_with_probe_errors`).
LEANS_ON = 0.9
#: A kept parameter moved by more than this many of its probe errors when the others are held
#: leans on them (`_moved`).
MOVED = 2.0
#: The registry's tables at import.
FITTABLE: tuple[str, ...] = fittable()
#: The relative Cramer-Rao bound below which a parameter without a limit of its own is identifiable.
RELATIVE_LIMIT = 0.1
#: The candidate effects of the time-domain probe (the registry's at import; `candidates`).
CANDIDATES: tuple[str, ...] = candidates()
#: Two parameters whose estimates correlate beyond this cannot be told apart by these runs.
CORRELATED = 0.995
#: The adequacy gate: the tension residual's variance against the noise floor of the tension
#: (from second differences of the logged tension) may exceed 1 by this factor.
ADEQUACY_LIMIT = 1.5
#: The orders of the differences whose smallest noise estimate is the gate's floor (`noise_floor`):
#: the lab with a 1 ms measurement delay, its start-up swinging near the loop's limit, gave
#: 4.6 mN from the second differences, 2.6 mN from the fourth, against the 2.1 mN of the plants
#: whose response is smooth (all three orders agree there within 3 %).
GATE_ORDERS: tuple[int, ...] = (2, 4)


@dataclass(frozen=True)
class Identifiability:
    """Whether the runs identify one parameter: its Cramer-Rao bound at the probe, and why not."""

    name: str
    identifiable: bool
    value: float
    crlb: float
    unit: str
    reason: str

    def to_json(self) -> dict:
        return {"name": self.name, "identifiable": bool(self.identifiable),
                "value": float(self.value) if math.isfinite(self.value) else None,
                "crlb": float(self.crlb) if math.isfinite(self.crlb) else None, "unit": self.unit,
                "reason": self.reason}


@dataclass(frozen=True, eq=False)
class LogsFit:
    """What `fit_logs` produced: the fit, the identifiability of each probed parameter, the adequacy."""

    fit: FitResult
    identifiability: tuple
    adequacy: Adequacy
    structure: tuple
    windows: int
    runs: tuple
    trials: tuple = ()
    observed: Mapping = dataclasses.field(default_factory=dict)  # parameter name -> `Observed`


#: The runs observe the spring at the operating speed when at least this share of its information
#: (`observed_at`) comes from samples within `SPEED_BAND` of that speed.
OPERATING_SHARE = 0.5
#: Relative band of speeds around the operating speed counted as "at the operating speed".
SPEED_BAND = 0.1


@dataclass(frozen=True)
class Observed:
    """Where the runs observe one parameter: the speed [m/s] its information comes from (the
    samples' |V| weighted by their share of its Fisher information, the other parameters and the
    initial states profiled out), the share from the operating speed (within `SPEED_BAND`) and the
    share from the tape at rest (|V| below `START_FRACTION` of it)."""

    speed: float
    share_at_operating_speed: float
    share_at_rest: float

    def to_json(self) -> dict:
        return {"speed_m_s": float(self.speed), "share_at_operating_speed": float(self.share_at_operating_speed),
                "share_at_rest": float(self.share_at_rest)}


def observed_at(sol: LogsSolution, problem: LogsProblem, op: OperatingPoint) -> dict[str, Observed]:
    """`Observed` of each fitted parameter of ``sol``: its Jacobian column less its projection on
    every other column (what only this parameter explains), squared per sample, as the weight."""
    J = sol.jacobian
    H = problem.gram(J)[0]
    R, W, _ = problem.win.y.shape
    speed = np.abs(problem.win.y[:, :, 0])  # (R, W) the logged tape speed
    v_op = max(abs(op.speed), 1e-9)
    out = {}
    for i, q in enumerate(problem.fitted):
        # the least-squares projection on the other columns, by their normal equations
        others = np.delete(np.arange(J.shape[1]), i)
        coef, *_ = np.linalg.lstsq(H[np.ix_(others, others)], H[others, i], rcond=None)
        own = (J[:, i] - J[:, others] @ coef).reshape(R, W, 2)
        info = np.sum(own ** 2, axis=2)
        total = float(np.sum(info))
        if not (math.isfinite(total) and total > 0):
            continue
        out[q.name] = Observed(float(np.sum(info * speed) / total),
                               float(np.sum(info[np.abs(speed - v_op) <= SPEED_BAND * v_op]) / total),
                               float(np.sum(info[speed < START_FRACTION * v_op]) / total))
    return out


def operating_point_verdict(name: str, observed: Observed, value: float, se: float, op: OperatingPoint,
                            film: bool) -> Identifiability | None:
    """The spring at the dataset's operating speed: identifiable only when the runs observe the tape
    there (`OPERATING_SHARE` of the spring's information) and bound it to `SPRING_AIM` of its value
    (None: identified); otherwise what they do identify (the spring at the speed they observe it,
    or how loosely) and the experiment that would identify it (`step_experiment`)."""
    what = "the air film's K_eff" if film else "K"
    if observed.share_at_operating_speed >= OPERATING_SHARE:
        if math.isfinite(se) and se <= SPRING_AIM * abs(value):
            return None
        # observed there, but too loosely for an answer (`tapeid.ident._step_advice`)
        return Identifiability(f"K_eff at {op.speed:g} m/s", False, value, se, "N/m",
                               f"{what} = {value:.4g} +- {se:.2g} N/m is seen at {observed.speed:.3g} m/s, but its "
                               f"error is {100 * se / max(abs(value), 1e-300):.3g} % of its value, above the "
                               f"{100 * SPRING_AIM:g} % that puts a 5 % answer at two standard errors: not "
                               f"identifiable to 5 % from these runs; {step_experiment(op)}")
    at = (f"{what} = {value:.4g} +- {se:.2g} N/m is the spring at {observed.speed:.3g} m/s where these runs observe it "
          f"({100 * (1 - observed.share_at_operating_speed):.0f} % of its information away from {op.speed:g} m/s"
          + (f", {100 * observed.share_at_rest:.0f} % from the tape at rest in the start-ups" if observed.share_at_rest
             >= 0.05 else "") + ")")
    return Identifiability(f"K_eff at {op.speed:g} m/s", False, value, se, "N/m",
                           at
                           + ("; the film's law carries it to the operating speed, an extrapolation" if film else
                              "; with an air film the spring softens with speed, so K there need not be K_eff at "
                              "the operating speed")
                           + f"; {step_experiment(op)}")


def _neutral_value(key: str) -> float:
    """The value of ``key`` that stands for no effect (`present`)."""
    q = parameter_of(key)[1] if "." in key else None
    if q is None or q.neutral is None:
        return math.nan
    return q.neutral if q.lower <= q.neutral <= q.upper else 0.0


def _neutral(key: str) -> str:
    q = parameter_of(key)[1] if "." in key else None
    return q.absent if q is not None and q.absent and q.neutral is not None else "the plant table's value"


def present(verdict: Identifiability, key: str, se: float | None = None, n_samples: int = 0) -> bool:
    """The effect an identifiable candidate stands for is there: its estimate differs from its
    neutral value (no delay, no lag, equal torque constants; a lag's neutral 1 us as 0) by more
    than the model's resolution (`tapeid.ident._selection.resolution`) and by the likelihood
    ratio's threshold of the frequency-domain selection (chi-square(1) at `ALPHA`, and the BIC's
    ln N) in its Wald form with the honest variance ``se`` (`honest_covariance`: the residual's
    colour, not white noise, sets it; default the Cramer-Rao bound): ((value - neutral) / se)^2.
    An error that is 0 or unbounded is no evidence: the effect is not kept."""
    q = parameter_of(key)[1]
    neutral = q.neutral if q.lower <= q.neutral <= q.upper else 0.0
    se = verdict.crlb if se is None else se
    if not (math.isfinite(se) and se > 0):
        return False
    threshold = max(float(special.chdtri(1, ALPHA)), math.log(max(n_samples, 1)))
    return abs(verdict.value - neutral) > max(math.sqrt(threshold) * se, resolution(key))


def judge(keys: Sequence[str], values: np.ndarray, cov: np.ndarray, units: Sequence[str],
          always: Sequence[str] = ()) -> list[Identifiability]:
    """Identifiable or not, for each parameter, from its Cramer-Rao bound and its correlations;
    the parameters ``always`` fitted are kept in the fit all the same (their error says how well)."""
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = correlation(cov)
    out = []
    for i, key in enumerate(keys):
        v, s = float(values[i]), float(sd[i])
        limit = identifiable_limit(key, v)
        shown = display_name(key)
        if math.isfinite(s) and s <= limit:
            out.append(Identifiability(shown, True, v, s, units[i], f"Cramer-Rao bound {s:.3g} {units[i]} "
                                                                     f"(limit {limit:.3g})"))
            continue
        partner = [display_name(keys[j]) for j in range(len(keys))
                   if j != i and math.isfinite(corr[i, j]) and abs(corr[i, j]) > CORRELATED]
        why = (f"it cannot be told from {', '.join(partner)} on these runs (correlation above {CORRELATED})"
               if partner else "the runs do not excite it: the outputs hardly change with it")
        bound = f"{s:.3g} {units[i]}" if math.isfinite(s) else "unbounded"
        fate = "fitted all the same (always part of this model)" if key in always else f"held at {_neutral(key)}"
        out.append(Identifiability(shown, False, v, s, units[i],
                                   f"Cramer-Rao bound {bound} at {v:.3g} {units[i]} (limit {limit:.3g}): {why}; "
                                   f"{fate}"))
    return out


def _fit_result(problem: LogsProblem, sol: LogsSolution, plant: PlantParameters, op: OperatingPoint,
                order: Sequence[str]) -> FitResult:
    honest = honest_covariance(sol, problem.n_theta, problem.win, problem.gram(sol.jacobian)[0])
    idx = [next(i for i, q in enumerate(problem.fitted) if q.key == k) for k in order]
    theta = sol.w[:problem.n_theta] * problem.scales
    cov = (honest.covariance * np.outer(problem.scales, problem.scales))[np.ix_(idx, idx)]
    # the reported error: the largest of Fisher's, the block sandwich's and the windows' scatter
    se = (honest.se * problem.scales)[idx]
    se_fisher = (honest.se_fisher * problem.scales)[idx]
    se_windows = (honest.se_windows * problem.scales)[idx]
    fitted = [problem.fitted[i] for i in idx]
    values = theta[idx]
    # the bounds of the fit (a lag's the shortest the replay resolves, `lag_floor`)
    lower, upper = (problem.lower * problem.scales)[idx], (problem.upper * problem.scales)[idx]
    at_bound = tuple(bool(abs(v - a) <= 1e-6 * q.scale or abs(v - b) <= 1e-6 * q.scale)
                     for v, a, b, q in zip(values, lower, upper, fitted))
    nominal = {q.key: float(v) for q, v in zip(fitted, values) if "." not in q.key}
    p = problem.parameter_vector(sol.w)
    effect_params = {n: float(v) for n, v in zip(problem.names, p) if "." in n}
    dof = 2 * int(problem.win.counted().sum()) - len(sol.w)
    return FitResult(tuple(q.name for q in fitted), values, se, tuple(q.unit for q in fitted), cov, sol.cost, dof,
                     sol.status, plant.with_values(**nominal) if nominal else plant, effect_params,
                     tuple(e.name for e in problem.model.effects), 1.0, op, "time", problem.win.sample_time,
                     problem.velocity_average, se_fisher, se_windows, at_bound)


def _with_probe_errors(result: FitResult, keys: Sequence[str], by_key: Mapping[str, Identifiability],
                       se_probe: Mapping[str, float], probe: _Probe | None = None) -> FitResult:
    """``result`` (fitted in the order of ``keys``) with the error of each parameter the probe does
    not identify (``by_key``) raised to its honest error in the probe (``se_probe``, every candidate
    free), and so the error of one whose probe estimate correlates beyond `LEANS_ON` with a
    parameter the final fit holds (``probe``'s keys not in ``keys``): held, the other's error is
    conditional on it being at its neutral value; the covariance scaled to keep its correlations."""
    se = np.array(result.se, dtype=float)
    held = [j for j, k in enumerate(probe.keys) if k not in keys] if probe is not None else []
    for i, k in enumerate(keys):
        s = se_probe.get(k)
        leans = bool(held) and k in probe.keys and any(
            abs(probe.correlation[probe.keys.index(k), j]) > LEANS_ON for j in held)
        if k in by_key and (not by_key[k].identifiable or leans) and s is not None and math.isfinite(s) and s > se[i]:
            se[i] = s
    return with_errors(result, se)


def reported_verdict(verdict: Sequence[Identifiability], keys: Sequence[str],
                     result: FitResult) -> list[Identifiability]:
    """``verdict`` with each reported parameter (``keys``, in ``result``'s order) called identifiable
    only when two of its reported standard errors fit inside its promised error (`promised_error`):
    the probe's Cramer-Rao bound selects the model, the reported error says how well it is known
    (G-steps-lags: D = 1.864 +- 0.076, called identifiable at the probe's 10 % rule, lay 6.8 % off)."""
    reported = {display_name(k): (promised_error(k, float(v)), float(s)) for k, v, s in zip(keys, result.values,
                                                                                              result.se)}
    out = []
    for v in verdict:
        if v.identifiable and v.name in reported:
            promise, s = reported[v.name]
            if not (math.isfinite(s) and 2 * s <= promise):
                v = dataclasses.replace(v, identifiable=False, reason=(
                    f"{v.reason}; its reported error {s:.3g} {v.unit} is above half the {promise:.3g} {v.unit} "
                    "an identifiable parameter promises (two standard errors inside it): fitted, but not "
                    "identifiable to that from these runs"))
        out.append(v)
    return out


def profile_text(p: Profile, unit: str) -> str:
    """What the profile likelihood ``p`` says of a parameter's error (its verdict's reason)."""
    sides = ", ".join(f"{h:.4g} {unit} (2 Delta {d:.3g})" for h, d in zip(p.held, p.two_delta))
    return (f"its profile likelihood (held at {sides}, the others refitted) gives the error {p.se:.3g} {unit}, "
            f"against the {p.se_reported:.3g} {unit} from the curvature at the optimum: the likelihood's valley "
            "curves, and the larger error is reported")


def profile_verdict(verdict: Sequence[Identifiability], profiles: Mapping[str, Profile]) -> list[Identifiability]:
    """``verdict`` with what each profiled parameter's likelihood says (``profiles`` by display name):
    a wider error (`profile_text`), or that no side could be refitted (the replay diverged where it
    was held, or a bound is beside it): its error is then the curvature's alone, which a curved
    valley understates, and the reason says so."""
    out = []
    for v in verdict:
        p = profiles.get(v.name)
        if p is not None and p.widens:
            v = dataclasses.replace(v, reason=f"{v.reason}; {profile_text(p, v.unit)}")
        elif p is not None and not p.held:
            v = dataclasses.replace(v, reason=(
                f"{v.reason}; its profile likelihood could not be computed (held at {PROFILE_STEP:g} errors on "
                "either side, the replay of the logged inputs diverged or a bound was reached): its error is the "
                "curvature's at the optimum alone, which understates it if the likelihood's valley curves"))
        out.append(v)
    return out


def bound_verdict(verdict: Sequence[Identifiability], result: FitResult) -> list[Identifiability]:
    """``verdict`` with each reported parameter at a bound of its fit (``result.at_bound``) not
    identifiable: the optimum there is no minimum of the likelihood, so its error is one-sided
    and its value says only that the data push it to the bound (G-lags-start: D at 0.02 against
    the truth 2 N s/m)."""
    at = {n for n, b in zip(result.names, result.at_bound) if b}
    value = dict(zip(result.names, result.values))
    return [dataclasses.replace(v, identifiable=False, reason=(
        f"{v.reason}; it sits at a bound of its fit ({value[v.name]:.3g} {v.unit}): the optimum there is no "
        "minimum of the likelihood, its error is one-sided, and these runs only push it to the bound: "
        "not identifiable from these runs")) if v.name in at else v for v in verdict]


#: Two delays or lags (`is_timing`) whose reported estimates correlate beyond this: the verdict of
#: one not identifiable names the other, their sum, and the run that separates them (`timing_verdict`).
TIMING_CORRELATED = 0.9


def is_timing(key: str) -> bool:
    """A delay (input or measurement) or a first-order lag (`is_lag`)."""
    return key in (delay_parameter("input"), delay_parameter("output")) or is_lag(key)


def _on_measurement(key: str) -> bool:
    """The delay or lag holds back only the logged tension (the measurement delay, the sensor lag),
    not the input that moves both outputs."""
    return key == delay_parameter("output") or key.partition(".")[0] in measurement_effects()


def _separating_run(a: str, b: str, kinds: Sequence[str]) -> str:
    """The run that tells the delay or lag ``a`` from ``b`` (the run kinds of the dataset ``kinds``)."""
    if _on_measurement(a) != _on_measurement(b):
        only_steady = bool(kinds) and all(k == "steady" for k in kinds)
        return ("one holds back only the logged tension, the other the input to both outputs, so a run in which "
                "the speed follows the input separates them: a start-up from rest or a speed-step run (`tapeid excite "
                "--steps`)" + ("; steady runs alone cannot tell them apart (the loop sees their sum)"
                               if only_steady else ""))
    return ("a delay and a lag of about the same sum differ only in the fast part of the response: a run of sharp "
            "set-point steps (`tapeid excite --steps`) or a noise-injection run separates them")


def timing_verdict(verdict: Sequence[Identifiability], keys: Sequence[str], result: FitResult,
                   kinds: Sequence[str]) -> list[Identifiability]:
    """``verdict`` with the reason of each reported delay or lag not identifiable whose estimate
    correlates beyond `TIMING_CORRELATED` with another's (``result``'s covariance, in the order of
    ``keys``) naming it, their sum (what the runs identify) and the run that separates them
    (``kinds``: the dataset's run kinds). The correlation alone calls nothing not identifiable: the
    reported error counts it (lag-hum: the input delay 1.995 +- 0.0065 ms beside a measurement delay
    of 0.006 +- 0.063 ms, correlated beyond 0.995; the lab's plain plant: the input delay and the
    amplifier lag at -0.985, 1.98 +- 0.064 ms and 3.02 +- 0.065 ms against 2 and 3), and where the
    valley curves the spring's and a bounded parameter's profile errors do (`profiled`)."""
    cov = np.asarray(result.covariance, dtype=float)
    corr = correlation(cov)
    why: dict[str, list[str]] = {}
    told = {v.name: v.identifiable for v in verdict}
    for i, a in enumerate(keys):
        for j, b in enumerate(keys):
            if i == j or not (is_timing(a) and is_timing(b)) or not (math.isfinite(corr[i, j])
                                                                     and abs(corr[i, j]) > TIMING_CORRELATED):
                continue
            if told.get(display_name(a), True):
                continue  # its reported error bounds it all the same (or it has no verdict)
            total = float(result.values[i] + result.values[j])
            var = cov[i, i] + cov[j, j] + 2.0 * cov[i, j]
            bound = f"{math.sqrt(var) * 1e3:.2g} ms" if math.isfinite(var) and var >= 0 else "an unbounded error"
            why.setdefault(display_name(a), []).append(
                f"it cannot be told from {display_name(b)} on these runs (their estimates correlate at "
                f"{corr[i, j]:+.3f}; their sum {total * 1e3:.3g} ms +- {bound} is what they identify): "
                f"{_separating_run(a, b, kinds)}")
    return [dataclasses.replace(v, reason=f"{v.reason}; " + "; ".join(why[v.name])) if v.name in why else v
            for v in verdict]


def adequacy_of(sol: LogsSolution, win: Windows) -> Adequacy:
    """The residual against the outputs' noise floor (`noise_floor`): a right model leaves only the
    noise, so the tension residual's variance over the floor's is near 1; gated on T (the encoder
    speed's quantisation noise is uniform, not Gaussian, so its floor's robust estimate is not its
    level)."""
    R, W, _ = win.y.shape
    r = sol.residual.reshape(R, W, 2) * sol.sigma
    floor = noise_floor(win, GATE_ORDERS)
    keep = win.counted()  # each sample once
    ratio = {name: float(np.mean(r[:, :, o][keep] ** 2) / floor[o] ** 2) for o, name in enumerate(("V", "T"))}
    white = {name: float(whiteness([r[i, keep[i], o] for i in range(R)], lags=min(25, W // 4)).p_value)
             for o, name in enumerate(("V", "T"))}
    n = int(keep.sum())
    p_value = float(special.chdtrc(n, n * ratio["T"]))
    ok = ratio["T"] <= ADEQUACY_LIMIT
    reason = (f"tension residual {ratio['T']:.3g} times the noise floor of the logged tension "
              + ("(limit " if ok else "exceeds the limit ") + f"{ADEQUACY_LIMIT:g}" + (")" if ok else
              ": the model misses the logged response beyond its noise"))
    return Adequacy(ok, ratio["T"], ADEQUACY_LIMIT, p_value, MappingProxyType(ratio), MappingProxyType(white), reason)


def _trial(step: int, action: str, effect: str | None, effects: Sequence[str], problem: LogsProblem,
           sol: LogsSolution, decision: str, note: str, lr: float | None = None, threshold: float = 0.0) -> Trial:
    values = {q.name: float(v) for q, v in zip(problem.fitted, sol.w[:problem.n_theta] * problem.scales)}
    return Trial(step, action, effect, tuple(effects), values, sol.cost, 2 * int(problem.win.counted().sum())
                 - len(sol.w), sol.status, lr,
                 threshold, decision, note)


@dataclass(frozen=True, eq=False)
class _Probe:
    """One probe fit: the spring (plain, or with the air film), the damping and every candidate free."""

    keys: list
    effects: list
    base: list
    problem: LogsProblem
    solution: LogsSolution
    values: np.ndarray
    verdict: list
    se: np.ndarray  # the honest standard errors (`honest_covariance`) [physical units]
    correlation: np.ndarray  # the estimates' correlations (Fisher's; NaN where a bound is 0 or unbounded)


def _probe_effects(film: bool) -> list[str]:
    """The effects of a probe: every candidate, after the air film for ``film``."""
    return ([spring_effect()] if film else []) + list(candidates())


def _film_keys() -> list[str]:
    """The air film's parameters the time domain sees (its K_eff and its time constant)."""
    return [k for k in parameters_seen_by(TIME_DOMAIN, own_slots=False) if k.partition(".")[0] == spring_effect()]


def _probe_problem(plant: PlantParameters, op: OperatingPoint, win: Windows, film: bool, offsets: bool = False,
                   warm: _Probe | None = None) -> tuple[list, list, list, LogsProblem]:
    """The keys, effects, base keys and problem of a probe (`_probe`)."""
    film_keys = _film_keys()
    # the film's spring, then D, then its other parameters (its time constant)
    base = [film_keys[0], "D", *film_keys[1:]] if film else ["K", "D"]
    effects = _probe_effects(film)
    keys = base + [k for k in parameters_seen_by(TIME_DOMAIN) if k.partition(".")[0] in candidates()]
    start = {k: probe_value(k) for k in keys if probe_value(k) is not None}
    if film:
        start[film_keys[0]] = plant.K * 0.5
    if warm is not None:
        start.update(zip(warm.keys, warm.values))
    return keys, effects, base, LogsProblem(keys, effects, {}, plant, op, win, start=start, offsets=offsets)


def position_windows(plant: PlantParameters, op: OperatingPoint, win: Windows, sigma0: np.ndarray,
                     film: bool) -> tuple[Windows, np.ndarray | None]:
    """``win`` with the speed's residual compared as the tape position (`encoder_position`) when
    every run is a steady run, and the start of the probe there: a first fit with the speed
    weighted as white (from the plain start the position's fit of the lab's steady runs stalled at a
    cost of 2367 against 2000).

    Why steady runs only: there the loop's only excitation is its own sensor noise, so the speed's
    quantisation, fed back into the logged inputs, correlates with the residual's past unless its
    colour is modelled (the closed-loop bias of an output-error fit with the noise's colour wrong:
    the lab's lags at 0.5 and 2 m/s, L-steady2-lags, the sensor lag twice its value, called
    identifiable). A start-up or a step run is excited from outside, and the position weighs by
    its drift what the replay misses at low frequency: the lab's plain plant from a 2 s start-up
    and a steady run came out with a spurious air film (K_eff 220 N/m against K 2010, the plain
    spring's steady window fitted to 1.9 times the position's floor, its residual lag-1
    autocorrelated at +0.77: a drift, not the quantisation), the lab's Fig. 4 plant from a step run
    with a plain spring with D = 1.79 +- 0.04 against 2 (speed weighted as white: 2.005 +- 0.07)."""
    if not all(r.kind == "steady" for r in win.runs):
        return win, None
    problem = _probe_problem(plant, op, win, film)[3]
    first = levenberg_marquardt(problem, problem.start(), sigma0)
    return dataclasses.replace(win, position=True), first.w


def _probe(plant: PlantParameters, op: OperatingPoint, win: Windows, sigma0: np.ndarray, film: bool,
           offsets: bool = False, warm: _Probe | None = None, w0: np.ndarray | None = None) -> _Probe:
    """The probe of one spring model: ``film`` the air film (its K_eff at the operating point and its
    time constant fitted, the spring at rest the plant table's K), else the plain spring K;
    ``offsets`` each window's tension sensor offset a nuisance (`offset_statistic`); ``warm`` a probe
    of the same spring whose solution starts this one, or ``w0`` its start."""
    keys, effects, base, problem = _probe_problem(plant, op, win, film, offsets, warm)
    if warm is not None:
        w0 = problem.carried(warm.problem, warm.solution.w)
    sol = restarts(problem, fit_structure(problem, sigma0, w0))
    honest = honest_covariance(sol, problem.n_theta, win, problem.gram(sol.jacobian)[0])
    cov = honest.fisher * np.outer(problem.scales, problem.scales)
    values = sol.w[:problem.n_theta] * problem.scales
    return _Probe(keys, effects, base, problem, sol, values,
                  judge(keys, values, cov, [q.unit for q in problem.fitted], base), honest.se * problem.scales,
                  correlation(cov))


def film_weakness(film: _Probe) -> str | None:
    """Why the air film of the probe ``film`` is not bounded by its runs, or None: each of its
    parameters needs a finite, nonzero honest error, and its spring one within its limit
    (`identifiable_limit`), the rule the candidates' selection keeps (`present`)."""
    spring = _film_keys()[0]
    for k, v, s in zip(film.keys, film.values, film.se):
        if k.partition(".")[0] != spring_effect():
            continue
        if not (math.isfinite(s) and s > 0):
            return (f"its {display_name(k)}'s standard error is {'0' if s == 0 else 'unbounded'}: the runs do not "
                    "identify the film")
        if k == spring and s > identifiable_limit(k, v):
            return (f"its {display_name(k)} = {v:.4g} +- {s:.2g} N/m, an error above the "
                    f"{100 * RELATIVE_LIMIT:g} % that identifies it: the runs do not identify the film")
    return None


def offset_statistic(problem: LogsProblem, sol: LogsSolution) -> tuple[float, float]:
    """The score (Lagrange multiplier) test of a tension sensor offset per window at ``sol``, a fit
    without them, and its threshold: the statistic g^T I^-1 g of the offsets' score g (each window's
    weighted tension residual summed) with their information I, the fitted parameters and the
    initial states profiled out (chi-square with one degree per window when the sensor holds its
    zero); the threshold that of the frequency-domain selection (`ALPHA`, and the BIC's ln N per
    offset)."""
    R, W, _ = problem.win.y.shape
    e = sol.residual.reshape(R, W, 2)[:, :, 1]
    col = problem.weights()[:, :, 1] * OFFSET_SCALE / sol.sigma[1]  # (R, W): d e / d offset_r
    g = np.sum(col * e, axis=1)
    C = np.einsum("rk,rkn->rn", col, sol.jacobian.reshape(R, W, 2, -1)[:, :, 1, :])  # the offsets' J^T J against w
    H_inv = partial_inverse(problem.gram(sol.jacobian)[0])
    H_inv = np.where(np.isfinite(H_inv), H_inv, 0.0)  # a direction the runs do not see takes no share
    info = np.diag(np.sum(col ** 2, axis=1)) - C @ H_inv @ C.T
    statistic = float(g @ np.linalg.lstsq(info, g, rcond=None)[0])
    n = 2 * int(problem.win.counted().sum())
    return statistic, max(float(special.chdtri(R, ALPHA)), R * math.log(n))


def _effects_of(probe: _Probe, keys: Sequence[str]) -> list[str]:
    """The effects of a fit of ``keys`` after ``probe``: its air film when it has one, then the
    effect of each effect parameter."""
    effects = [e for e in probe.effects if e == spring_effect()]
    for k in keys:
        e = k.partition(".")[0] if "." in k else None
        if e and e not in effects:
            effects.append(e)
    return effects


def _final_fit(name: str, probe: _Probe, keys: Sequence[str], plant: PlantParameters, op: OperatingPoint,
               win: Windows, offsets: bool, trials: list, say: Callable[[str], None]) -> tuple[LogsProblem, LogsSolution]:
    """The fit of ``keys`` from ``probe``'s solution, its trial appended to ``trials``."""
    effects = _effects_of(probe, keys)
    fitted_now = dict(zip(probe.keys, probe.values))
    final = LogsProblem(list(keys), effects, {}, plant, op, win, start={k: fitted_now[k] for k in keys
                                                                          if k in fitted_now}, offsets=offsets)
    say(f"{name}: fitting {', '.join(display_name(k) for k in keys)}")
    sol = fit_structure(final, probe.solution.sigma, final.carried(probe.problem, probe.solution.w))
    dropped = [display_name(k) for k in probe.keys if k not in keys]
    trials.append(_trial(len(trials), "drop", ", ".join(dropped) or None, effects, final, sol, "taken",
                         "the final fit: " + (f"without {', '.join(dropped)}, which these runs do not identify"
                                              if dropped else "the structure as given")))
    return final, sol


def _moved(probe: _Probe, final: LogsProblem, sol: LogsSolution, keys: Sequence[str]) -> str | None:
    """How holding the parameters the probe does not identify moved the others, or None: a kept
    parameter whose final estimate lies more than `MOVED` of its honest probe error from its probe
    estimate leans on them (generator2 at 1 kHz, a 1 ms measurement delay and a 4 ms sensor lag on a
    step run: the probe's 0.74 +- 0.67 ms delay held at none pulled K from 1995 +- 17 to 1900 and
    the sensor lag from 3.99 to 4.94 ms, while the likelihood ratio stayed under its threshold)."""
    values = dict(zip((q.key for q in final.fitted), sol.w[:final.n_theta] * final.scales))
    worst, text = 0.0, None
    for k, v, s in zip(probe.keys, probe.values, probe.se):
        if k in keys and k in values and math.isfinite(s) and s > 0:
            shift = abs(values[k] - v) / s
            if shift > max(worst, MOVED):
                worst, text = shift, (f"held, they move {display_name(k)} from {v:.4g} to {values[k]:.4g}, "
                                      f"{shift:.2g} of its probe error")
    return text


def drop_statistic(full: LogsSolution, reduced: LogsSolution, dropped: Sequence[str], n: int) -> tuple[float, float]:
    """The likelihood ratio of the ``full`` fit against the ``reduced`` one without ``dropped``
    (`film_statistic`, over the ``n`` samples counted of each output) and its threshold: that of the
    frequency-domain selection's backward step (chi-square at `ALPHA` with a degree per dropped
    parameter, and the BIC's ln N for each)."""
    k = max(len(dropped), 1)
    return film_statistic(reduced, full, n), max(float(special.chdtri(k, ALPHA)), k * math.log(2 * n))


def film_statistic(plain: LogsSolution, film: LogsSolution, n: int | None = None) -> float:
    """The likelihood ratio of the air film against the plain spring, each output's noise variance
    estimated: ``N sum_o ln(RSS_o,plain / RSS_o,film)`` over the N samples of each output
    (chi-square with the film's two parameters when there is no film)."""
    def rss(sol):
        n = len(sol.residual) // 2
        return np.sum((sol.residual.reshape(n, 2) * sol.sigma) ** 2, axis=0), n

    (a, m), (b, _) = rss(plain), rss(film)
    return float((m if n is None else n) * np.sum(np.log(a / np.maximum(b, 1e-300))))


def fit_logs(dataset: Dataset, op: OperatingPoint, parameters: Sequence[str] | str = "auto",
             progress: Callable[[str], None] | None = None) -> LogsFit:
    """The time-domain identification of ``dataset``'s start-up, steady and other runs (module doc).

    ``parameters``: ``"auto"`` (the spring K, or the air film's K_eff and time constant when
    start-ups from rest show one, D and the probed effects the runs identify) or names (``K``,
    ``D``, ``tau``, ``sensor_lag``, ``amplifier_lag``, ``Kt_ratio``, ``air_entrainment.K_eff``,
    ...): exactly these, their identifiability reported all the same.
    """
    say = progress or (lambda text: None)
    runs = log_runs(dataset)
    plant = dataset.plant
    win = windows_of(dataset, runs, op.speed)
    R, W, _ = win.y.shape
    sigma0 = noise_floor(win)
    names = None if parameters == "auto" else ([parameters] if isinstance(parameters, str) else list(parameters))
    wants_film = names is not None and any(n.partition(".")[0] == spring_effect() for n in names)
    say(f"{dataset.name}: time-domain fit of {len(runs)} runs in {R} windows of {W} samples")
    trials = []
    # the speed's residual as the tape position where every run is steady (`position_windows`)
    win, w_first = position_windows(plant, op, win, sigma0, wants_film)
    sigma0 = noise_floor(win)
    # the probe: the spring, the damping and every candidate at its probe value, fitted together;
    # the Fisher information at its optimum says what these runs identify
    say(f"{dataset.name}: fitting the probe structure with " + ("the air film" if wants_film else "the plain spring"))
    probe = _probe(plant, op, win, sigma0, film=wants_film, w0=w_first)
    trials.append(_trial(0, "start", None, probe.effects, probe.problem, probe.solution, "start",
                         "the probe: the spring, the damping and every candidate free"))
    # a tension sensor that drifts (its zero wanders over the runs) biases what the tension's
    # level carries (the torque ratio): each window's offset a nuisance when the score test asks
    statistic, threshold = offset_statistic(probe.problem, probe.solution)
    offsets = bool(statistic > threshold)
    if offsets:
        say(f"{dataset.name}: the tension sensor's zero moves between windows: fitting an offset per window")
        probe = _probe(plant, op, win, sigma0, film=wants_film, offsets=True, warm=probe)
    trials.append(_trial(len(trials), "add", "tension offsets", probe.effects, probe.problem, probe.solution,
                         "taken" if offsets else "rejected",
                         f"a tension sensor offset per window: score statistic {statistic:.3g}, threshold "
                         f"{threshold:.3g}" + (" (offsets " + ", ".join(
                             f"{1e3 * b:.3g}" for b in probe.problem.tension_offsets(probe.solution.w)) + " mN)"
                                                if offsets else ""), lr=statistic, threshold=threshold))
    if names is None and win.from_rest:
        # a start-up from rest passes through the tape at rest; an air film that builds with speed
        # (section II) shows as a spring that softens over the run: the film's two parameters are
        # taken when the likelihood ratio clears the engine's threshold
        say(f"{dataset.name}: a start-up from rest: fitting the probe with the air film")
        threshold = max(float(special.chdtri(2, ALPHA)), 2.0 * math.log(2 * R * W))
        try:
            film = _probe(plant, op, win, sigma0, film=True, offsets=offsets)
        except SolverError as exc:  # the plain spring's fit stands; the trial says why the film has none
            trials.append(Trial(len(trials), "add", spring_effect(), tuple(_probe_effects(True)), {}, None, 0,
                                exc.status or "failed", None, threshold, "failed",
                                f"the air film: its fit failed ({exc}); the plain spring is kept"))
        else:
            statistic = film_statistic(probe.solution, film.solution, int(win.counted().sum()))
            # an effect is kept only when its likelihood ratio passes and the runs bound its
            # parameters: a film whose spring the honest error does not bound explains a misfit,
            # not a film (generator2's plain plant, a start-up and steady runs at 0.5 and 2 m/s: a
            # "film" of 148 +- 59 N/m against K 2000, its time constant 28 ms and D at its bound,
            # likelihood ratio 42 against 17; the residual's colour inflates the ratio, which counts
            # every sample as white, while the plain spring's own bound there is 26 %)
            weak = film_weakness(film)
            taken = statistic > threshold and weak is None
            trials.append(_trial(len(trials), "add", spring_effect(), film.effects, film.problem, film.solution,
                                 "taken" if taken else "rejected",
                                 f"the air film: likelihood ratio {statistic:.3g} against the plain spring, "
                                 f"threshold {threshold:.3g}" + ("" if weak is None or statistic <= threshold
                                                                 else f"; refused: {weak}"),
                                 lr=statistic, threshold=threshold))
            if taken:
                probe = film
    by_key = dict(zip(probe.keys, probe.verdict))
    verdict = probe.verdict
    if names is None:
        honest = dict(zip(probe.keys, probe.se))
        floor = probe.problem.floor
        at_floor = {k for k, v in zip(probe.keys, probe.values) if is_lag(k) and v <= 1.01 * floor}
        keys = [k for k in probe.keys if k in probe.base
                or (by_key[k].identifiable and k not in at_floor and present(by_key[k], k, honest[k], 2 * R * W))]
        verdict = [v if k in keys or not v.identifiable else dataclasses.replace(
            v, reason=f"{v.reason}; the estimate {v.value:.3g} {v.unit} does not differ from "
                      f"{_neutral(k)} (its honest error {honest[k]:.3g} {v.unit}, the residual's colour counted: "
                      f"the likelihood ratio's threshold, or the model's resolution)"
                      + (f"; it sits at the shortest lag the replay resolves ({floor * 1e3:.3g} ms), so the runs "
                         "do not tell it from no lag" if k in at_floor else "") + ": left out")
                   for k, v in zip(probe.keys, verdict)]
    else:
        keys = [PARAMETER_ALIASES.get(n, n) for n in names]
        at_floor = set()
    final, sol = probe.problem, probe.solution
    if keys != probe.keys:
        final, sol = _final_fit(dataset.name, probe, keys, plant, op, win, offsets, trials, say)
        # the backward step's test (`drop_statistic`): a parameter the runs do not identify is held
        # at its neutral value only when that leaves the fit as good; one whose value the others
        # lean on (a lag that tension steps alone do not tell from the sensor lag, held at no lag,
        # pulled the spring from 591 to 442 N/m) is kept in the fit, its verdict unchanged, so the
        # others' errors carry its uncertainty
        statistic, threshold = drop_statistic(probe.solution, sol, [k for k in probe.keys if k not in keys],
                                              int(win.counted().sum()))
        se_probe = dict(zip(probe.keys, probe.se))
        kept = [k for k in probe.keys if k not in keys and not by_key[k].identifiable and k not in at_floor
                and abs(by_key[k].value - _neutral_value(k)) > resolution(k)  # one at its neutral value moves nothing
                and math.isfinite(se_probe[k]) and se_probe[k] > 0]  # one the runs leave unbounded bounds nothing
        moved = _moved(probe, final, sol, keys)
        # held, they move the others beyond their probe errors: so is a candidate the probe bounds
        # but the selection finds no different from its neutral value (`present`) leaned on, and
        # kept, not called identifiable (its error the probe's, `_with_probe_errors`)
        leaned = [] if moved is None else [
            k for k in probe.keys if k not in keys and k not in kept and by_key[k].identifiable
            and k not in at_floor and abs(by_key[k].value - _neutral_value(k)) > resolution(k)
            and math.isfinite(se_probe[k]) and se_probe[k] > 0]
        if leaned:
            by_key = {k: dataclasses.replace(v, identifiable=False) if k in leaned else v for k, v in by_key.items()}
            verdict = [dataclasses.replace(v, identifiable=False, reason=f"{v.reason.replace(': left out', '')}; "
                                           f"kept in the fit all the same: {moved}, so the other parameters' errors "
                                           "carry its uncertainty") if k in leaned else v
                       for k, v in zip(probe.keys, verdict)]
            kept = kept + leaned
        if names is None and kept and (statistic > threshold or moved is not None):
            keys = [k for k in probe.keys if k in keys or k in kept]
            trials[-1] = dataclasses.replace(trials[-1], decision="rejected", lr=statistic, threshold=threshold,
                                             note=f"{trials[-1].note}: likelihood ratio {statistic:.3g} against "
                                                  f"the probe, threshold {threshold:.3g}"
                                                  + ("" if moved is None else f"; {moved}") + ": refused")
            verdict = [dataclasses.replace(v, reason=v.reason.replace(
                f"held at {_neutral(k)}", f"kept in the fit all the same: held at {_neutral(k)} it moves the fit "
                f"(likelihood ratio {statistic:.3g} against the probe, threshold {threshold:.3g}), so the other "
                "parameters' errors carry its uncertainty")) if k in kept else v for k, v in zip(probe.keys, verdict)]
            final, sol = (probe.problem, probe.solution) if keys == probe.keys else _final_fit(
                dataset.name, probe, keys, plant, op, win, offsets, trials, say)
        elif trials[-1].action == "drop":
            trials[-1] = dataclasses.replace(trials[-1], lr=statistic, threshold=threshold,
                                             note=f"{trials[-1].note}: likelihood ratio {statistic:.3g} against "
                                                  f"the probe, threshold {threshold:.3g}")
    effects = _effects_of(probe, keys)
    result = _fit_result(final, sol, plant, op, keys)
    # a parameter the probe does not identify (kept all the same, or always fitted) has in the final
    # fit an error conditional on the parameters it cannot be told from being held at their neutral
    # values: its error is at least the probe's, where they are free (generator2's 3 ms input delay
    # at 500 Hz: the probe's delay and amplifier lag correlate at -1.000, each 0 or 3.0 +- 2.8 ms;
    # the delay, at 0, was held and the lag kept at 3.01 +- 0.036 ms, 83 standard errors from none)
    result = _with_probe_errors(result, keys, by_key, dict(zip(probe.keys, probe.se)), probe)
    # the Wald error is the curvature at the optimum: the spring's, and that of a parameter at (or
    # near) a bound, from its profile likelihood where the valley curves (`profiled`; G-lags-start:
    # K 2235 +- 48 N/m, 11.8 % off and called identifiable, its profile flat to 2 Delta 1.1 at 2300)
    result, profiles = profiled(final, sol, result, keys, ("K", _film_keys()[0]))
    verdict = profile_verdict(verdict, {display_name(k): p for k, p in profiles.items()})
    # a reported error of 0 or unbounded is no error bar: the parameter is marked not identifiable
    shown = {display_name(k): k for k in keys}
    bad = {n: s for n, s in zip(result.names, result.se) if not (math.isfinite(s) and s > 0)}
    verdict = [dataclasses.replace(v, identifiable=False, reason=f"{v.reason}; in the final fit its standard error is "
                                   f"{'0' if bad[v.name] == 0 else 'unbounded'}: not identifiable from these runs, "
                                   "its value is no estimate")
               if v.name in bad and v.name in shown else v for v in verdict]
    # where the runs observe each parameter; the spring at the operating speed only when they observe it there
    observed = observed_at(sol, final, op)
    spring = next((n for n in result.names if n in ("K", display_name(_film_keys()[0]))), None)
    if spring is not None and spring in observed:
        i = result.names.index(spring)
        at_op = operating_point_verdict(spring, observed[spring], float(result.values[i]), float(result.se[i]), op,
                                        spring != "K")
        if at_op is not None:
            # one verdict per quantity: the film's K_eff is the spring at the operating speed, and so
            # is a plain K that the runs observe mostly there (a step log at 5 m/s): neither is called
            # identifiable when that is not (a K observed at another speed is the spring there)
            same = spring != "K" or observed[spring].share_at_operating_speed >= 0.5
            verdict = [dataclasses.replace(v, identifiable=False, reason=(
                f"{v.reason}; it is the spring at the operating speed, which these runs do not identify "
                f"(see {at_op.name})")) if same and v.name == spring and v.identifiable else v
                for v in verdict]
            verdict = [*verdict, at_op]
    # after the operating point's verdict, whose reason a spring it calls not identifiable points to
    verdict = reported_verdict(verdict, keys, result)
    verdict = bound_verdict(verdict, result)
    verdict = timing_verdict(verdict, keys, result, [r.kind for r in runs])
    return LogsFit(result, tuple(verdict), adequacy_of(sol, win), tuple(effects), R, tuple(r.file.name for r in runs),
                   tuple(trials), MappingProxyType(observed))

