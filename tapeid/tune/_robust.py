"""Tuning for what the fit does not know: margins over the fit's confidence region (issue 26, item 2).

The fitted parameters (K, D, the delay, the lags, ...) come with standard errors, the larger of the
Fisher information's and the scatter between runs (`tapeid.ident.FitResult.se`), and a correlation
(the Fisher covariance's). Their covariance is ``Sigma = S R S`` (S = diag(se), R the correlation);
the ``level`` confidence region is the ellipsoid ``(theta - theta_hat)^T Sigma^-1 (theta -
theta_hat) <= c^2`` with ``c^2`` the chi-square quantile of ``level`` for as many degrees of freedom
as fitted parameters. No range is set by hand: the region is the identification's.

`robust_tune` tunes the spec for the nominal fit (`tapeid.tune.tune`), then checks the tuned design
at the region's corners (``theta_hat +- c sqrt(lambda_k) v_k`` along the principal axes of Sigma, at
every radius of the nominal case); corners where a goal fails join the plant set as cases that
must meet the goals (not maximised), and the tuning is repeated from the last design, until every
corner holds or `MAX_ROUNDS` pass. The result reports per loop the nominal and the worst-case
margins and the parameter set of the worst case. A region too wide to tune for is refused by
`RegionTooWide`, naming the blocking parameter and the experiment that narrows it: one that reaches
nonpositive values of a parameter (a spring, damping, delay or lag the model cannot have), or whose
corners the tuning cannot meet the goals at (the parameter whose excursion alone costs most margin
at the last design is named). Corners along the principal axes are a sample of the region's
boundary, not its worst point: the independent check on parameter sets drawn inside the region
(tests, benchmark) is what shows that none between them falls short.

`region_draws` gives parameter sets drawn from ``N(theta_hat, Sigma)`` inside the region, for an
independent check (tests/test_tune.py, benchmarks/bench_tune.py: python-control on each).
"""

from __future__ import annotations

__all__ = [
    "ConfidenceRegion",
    "RegionTooWide",
    "RobustResult",
    "confidence_region",
    "fit_at",
    "members_at",
    "region_draws",
    "robust_tune",
]

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.special import chdtri  # the chi-square quantile; scipy.stats costs 0.5 s to import

from tapeid.control import LOOPS
from tapeid.errors import ParameterError
from tapeid.ident import FitResult
from tapeid.tune._plant import PlantSet, sample_plant
from tapeid.tune._spec import TuneSpec
from tapeid.tune._structure import current_value
from tapeid.tune._tuner import InfeasibleSpecError, TuneResult, plant_set_for, tune
from tapeid.tune._verify import RadiusMargins, Verification, verify

#: Rounds of "add the failing corners, re-tune" before the region is declared too wide.
MAX_ROUNDS = 3
#: Case label prefix of a confidence-region member of the plant set.
CORNER_CASE = "confidence corner"
#: What narrows each fitted parameter's uncertainty (the refusal names it).
EXPERIMENTS = {
    "K": "noise injection at the operating point (Appendix B: 'tapeid lab noise_injection', or a multisine from "
         "'tapeid excite'): the FRF around the tension mode fixes the spring to a fraction of a percent",
    "D": "noise injection at the operating point (Appendix B) with more runs: the damping sets the tension mode's "
         "peak",
    "tau": "noise injection or a multisine whose band reaches Nyquist: the phase above the tension mode fixes the delay",
}
DEFAULT_EXPERIMENT = ("noise injection or a multisine whose band reaches Nyquist: the phase above the tension mode "
                      "separates the lags and the delay")


class RegionTooWide(InfeasibleSpecError):
    """The fit's confidence region is too wide to tune for; ``parameter`` names the blocking one."""

    def __init__(self, message: str, parameter: str, best: Verification | None = None):
        super().__init__(message, None, parameter, best)
        self.parameter = parameter


@dataclass(frozen=True)
class ConfidenceRegion:
    """The ``level`` confidence region of a fit's parameters (module docstring).

    Attributes
    ----------
    names : tuple of str
    centre : ndarray
        The estimates.
    covariance : ndarray
        ``Sigma = S R S``.
    level : float
    radius : float
        ``c``: the region is ``(theta - centre)^T Sigma^-1 (theta - centre) <= c^2``.
    """

    names: tuple[str, ...]
    centre: np.ndarray
    covariance: np.ndarray
    level: float
    radius: float

    def corners(self) -> list[np.ndarray]:
        """``centre +- c sqrt(lambda_k) v_k`` along Sigma's principal axes (2 n points)."""
        lam, vec = np.linalg.eigh(self.covariance)
        out = []
        for k in range(len(lam)):
            step = self.radius * math.sqrt(max(lam[k], 0.0)) * vec[:, k]
            out += [self.centre + step, self.centre - step]
        return out

    def axis_corners(self, i: int) -> list[np.ndarray]:
        """Parameter ``i`` alone at ``centre_i +- c se_i`` (the others at their estimate)."""
        step = np.zeros(len(self.centre))
        step[i] = self.radius * math.sqrt(self.covariance[i, i])
        return [self.centre + step, self.centre - step]

    def half_widths(self) -> np.ndarray:
        """``c se_i``: each parameter's half-width over the region."""
        return self.radius * np.sqrt(np.diag(self.covariance))


def confidence_region(fit: FitResult, level: float) -> ConfidenceRegion:
    """The ``level`` confidence region of ``fit`` (module docstring)."""
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0.5 <= level < 1.0:
        raise ParameterError(f"--robust {level!r}: expected a confidence level in [0.5, 1), e.g. 0.95")
    se = np.asarray(fit.se, dtype=float)
    if not np.all(np.isfinite(se)) or np.any(se < 0):
        bad = [n for n, s in zip(fit.names, se) if not (math.isfinite(s) and s >= 0)]
        raise ParameterError(f"--robust: the fit has no usable standard error for {bad}; refit with more runs "
                             "(the scatter between runs needs at least two)")
    cov = np.asarray(fit.covariance, dtype=float)
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    R = cov / np.outer(sd, sd)
    Sigma = R * np.outer(se, se)
    c = math.sqrt(float(chdtri(len(se), 1.0 - level)))
    return ConfidenceRegion(tuple(fit.names), np.asarray(fit.values, dtype=float), Sigma, float(level), c)


def region_draws(region: ConfidenceRegion, n: int, seed: int = 0) -> np.ndarray:
    """``n`` parameter sets drawn from ``N(centre, Sigma)`` and kept inside the region (rows)."""
    rng = np.random.default_rng(seed)
    Sinv = np.linalg.pinv(region.covariance)
    out = []
    while len(out) < n:
        x = rng.multivariate_normal(region.centre, region.covariance, size=max(2 * n, 16))
        d = x - region.centre
        inside = np.einsum("ij,jk,ik->i", d, Sinv, d) <= region.radius ** 2
        out += list(x[inside])
    return np.asarray(out[:n])


def fit_at(fit: FitResult, theta) -> FitResult:
    """``fit`` with its fitted parameters set to ``theta`` (plant table, effect parameters, sensor gain)."""
    plant_keys = set(fit.plant.as_dict())
    plant, effects, gain = {}, dict(fit.effect_params), fit.tension_gain
    for name, v in zip(fit.names, np.asarray(theta, dtype=float)):
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(f"{name} = {v:g} in the confidence region: expected a positive value")
        if name in plant_keys:
            plant[name] = float(v)
        elif name == "T_gain":
            gain = float(v)
        elif name == "tau":
            effects["transport_delay.tau"] = float(v)
        elif name in effects:
            effects[name] = float(v)
        else:
            raise ParameterError(f"fitted parameter {name!r}: not a plant, effect or sensor-gain parameter")
    return replace(fit, plant=fit.plant.with_values(**plant), effect_params=effects, tension_gain=gain,
                   values=np.asarray(theta, dtype=float))


def members_at(plants: PlantSet, fit: FitResult, thetas, label: str) -> list:
    """The nominal members of ``plants`` rebuilt from ``fit`` at each parameter set of ``thetas``, as
    cases ``label k`` that must meet the goals (their crossover not maximised). De stays the
    controller's (the decoupling does not know the fit's uncertainty)."""
    out = []
    for k, theta in enumerate(thetas):
        fk = fit_at(fit, theta)
        for p in plants.nominal:
            op = p.continuous.operating_point
            lin = fk.linear_model(p.r1, p.r2, op.speed, op.tension)
            out.append(replace(sample_plant(lin, p.De, p.T, p.label), case=f"{label} {k + 1}", objective=False))
    return out


def _slack(m: RadiusMargins, spec: TuneSpec) -> float:
    """The least relative slack of a member's margins against the spec's goals (< 0: a goal missed)."""
    g = spec.goals[m.loop]
    return min((m.pm_deg - g.pm_deg) / g.pm_deg, (m.gm_db - g.gm_db) / g.gm_db, (g.ms_db - m.ms_db) / g.ms_db)


def _where(m: RadiusMargins) -> str:
    return f"{m.loop} at radius '{m.radius}', {m.case}: PM {m.pm_deg:.1f} deg, GM {m.gm_db:.2f} dB, Ms {m.ms_db:.2f} dB"


def _case_index(case: str) -> int:
    return int(case.rsplit(" ", 1)[1]) - 1


@dataclass(frozen=True)
class RobustResult:
    """`robust_tune`'s outcome: the tuning (`TuneResult` on the final plant set) and the region's check.

    Attributes
    ----------
    result : TuneResult
    region : ConfidenceRegion
    corner_check : Verification
        The tuned design at every corner of the region and every radius.
    corners : list of ndarray
    rounds : int
        Tunings run (1: the nominal design held at every corner).
    spec : TuneSpec
        The goals the slack is measured against.
    """

    result: TuneResult
    region: ConfidenceRegion
    corner_check: Verification
    corners: tuple
    rounds: int
    spec: TuneSpec

    def worst(self, loop: str | None = None) -> RadiusMargins:
        """The member (nominal or corner) with the least slack against the goals, of ``loop`` or of both."""
        ms = [m for m in self.result.tuned_check.margins + self.corner_check.margins
              if not m.case or m.case.startswith(CORNER_CASE)]
        ms = [m for m in ms if loop is None or m.loop == loop]
        return min(ms, key=lambda m: _slack(m, self.spec))

    def params_of(self, m: RadiusMargins) -> dict[str, float]:
        """The parameter set of member ``m`` (the estimate for a nominal member)."""
        theta = self.region.centre if not m.case.startswith(CORNER_CASE) else self.corners[_case_index(m.case)]
        return dict(zip(self.region.names, (float(v) for v in theta)))

    def to_json(self) -> dict:
        """``robust: {level, worst: {loop, radius, pm_deg, gm_db, ms_db, params}, loops: {...}}``."""
        w = self.worst()
        loops = {}
        for lp in LOOPS:
            nominal = [m for m in self.result.tuned_check.margins if m.loop == lp and not m.case]
            allm = nominal + [m for m in self.corner_check.margins if m.loop == lp]
            wl = self.worst(lp)
            loops[lp] = {"nominal": {"pm_deg": min(m.pm_deg for m in nominal), "gm_db": min(m.gm_db for m in nominal),
                                     "ms_db": max(m.ms_db for m in nominal)},
                         "worst": {"pm_deg": min(m.pm_deg for m in allm), "gm_db": min(m.gm_db for m in allm),
                                   "ms_db": max(m.ms_db for m in allm)},
                         "worst_member": {"radius": wl.radius, "params": self.params_of(wl)}}
        return {"level": self.region.level, "rounds": self.rounds, "corners": len(self.corners),
                "half_widths": dict(zip(self.region.names, self.region.half_widths().tolist())),
                "worst": {"loop": w.loop, "radius": w.radius, "pm_deg": w.pm_deg, "gm_db": w.gm_db, "ms_db": w.ms_db,
                          "params": self.params_of(w)},
                "loops": loops}


def _blocking_parameter(spec, plants, fit, region, design) -> tuple[str, str]:
    """(name, text): the parameter whose excursion alone (``+- c se``) costs most slack at ``design``."""
    worst = None
    for i, name in enumerate(region.names):
        members = members_at(plants, fit, region.axis_corners(i), CORNER_CASE)
        chk = verify(design, PlantSet(tuple(members), fit, plants.source))
        m = min(chk.margins, key=lambda m: _slack(m, spec))
        s = _slack(m, spec)
        if worst is None or s < worst[0]:
            worst = (s, name, m)
    _, name, m = worst
    return name, (f"at its edge the {m.loop} at radius '{m.radius}' has PM {m.pm_deg:.1f} deg, GM {m.gm_db:.2f} dB, "
                  f"Ms {m.ms_db:.2f} dB")


def _refuse(spec, plants, fit, region, design, why: str, best=None) -> RegionTooWide:
    name, text = _blocking_parameter(spec, plants, fit, region, design)
    i = region.names.index(name)
    hw, v = region.half_widths()[i], region.centre[i]
    return RegionTooWide(
        f"--robust {region.level:g}: the fit's {region.level:.0%} confidence region is too wide to tune for ({why}); "
        f"the uncertainty of {name} = {v:.4g} +- {hw:.3g} ({100 * hw / abs(v):.1f} %) blocks it: {text}; "
        f"narrow it with {EXPERIMENTS.get(name, DEFAULT_EXPERIMENT)}", name, best)


def robust_tune(spec: TuneSpec, fit: FitResult, level: float, source: str = "<fit>", progress=None) -> RobustResult:
    """Tune ``spec`` so that its goals hold over ``fit``'s ``level`` confidence region (module docstring).

    Raises `RegionTooWide` when they cannot, naming the parameter whose uncertainty blocks it.
    """
    say = progress or (lambda s: None)
    region = confidence_region(fit, level)
    plants = plant_set_for(spec, fit, source)
    corners = region.corners()
    say(f"robust {level:g}: {len(corners)} corners of the confidence region (c = {region.radius:.3f}; half-widths "
        + ", ".join(f"{n} {100 * h / abs(v):.2g} %" for n, h, v in zip(region.names, region.half_widths(), region.centre))
        + ")")
    outside = [i for i in range(len(region.names)) if any(c[i] <= 0 for c in corners)]
    if outside:
        # a corner with a nonpositive spring, damping, delay or lag: the region reaches past what
        # the model can be, and no design is checked there; the widest such parameter blocks it
        i = max(outside, key=lambda k: region.half_widths()[k] / abs(region.centre[k]))
        name, hw, v = region.names[i], region.half_widths()[i], region.centre[i]
        raise RegionTooWide(
            f"--robust {level:g}: the fit's {level:.0%} confidence region is too wide to tune for: it reaches "
            f"nonpositive values of {', '.join(region.names[k] for k in outside)}; the uncertainty of {name} = "
            f"{v:.4g} +- {hw:.3g} ({100 * hw / abs(v):.0f} %) blocks it; narrow it with "
            f"{EXPERIMENTS.get(name, DEFAULT_EXPERIMENT)}", name)
    members = members_at(plants, fit, corners, CORNER_CASE)
    all_corners = PlantSet(tuple(members), fit, source)
    result = tune(spec, plants, progress)
    added: list = []
    for rounds in range(1, MAX_ROUNDS + 2):
        chk = verify(result.tuned, all_corners)
        failing = [m for m in chk.margins if _slack(m, spec) < 0]
        say(f"robust round {rounds}: {len(failing)} corner margins below the goals"
            + (f" (worst: {_where(min(failing, key=lambda m: _slack(m, spec)))})" if failing else ""))
        if not failing and chk.stable:
            return RobustResult(result, region, chk, tuple(corners), rounds, spec)
        if rounds > MAX_ROUNDS:
            break
        names = {(m.radius, m.case) for m in failing}
        if not chk.stable:
            names |= {(p.label, p.case) for p, r in zip(all_corners.plants, chk.max_pole_radius) if r >= 1.0}
        added += [p for p in all_corners.plants if (p.label, p.case) in names and p not in added]
        robust_plants = PlantSet(plants.plants + tuple(added), fit, source)
        warm = [current_value(result.tuned, p) for p in spec.parameters]
        try:
            result = tune(replace(spec, starts=1, convex_start=False), robust_plants, progress, warm_start=warm)
        except InfeasibleSpecError as exc:
            raise _refuse(spec, plants, fit, region, result.tuned, f"tuned with {len(added)} corner members: "
                          f"{exc.binding}", exc.best) from None
    raise _refuse(spec, plants, fit, region, result.tuned, f"corners still fail after {MAX_ROUNDS} rounds")
