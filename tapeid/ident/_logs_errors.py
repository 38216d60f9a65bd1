"""Honest standard errors of the time-domain fit (`tapeid.ident._fit_logs`): the largest of Fisher's,
the block sandwich's and the scatter between windows (`honest_covariance`), and the profile
likelihood where the valley curves or a bound is near (`profiled`)."""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tapeid.errors import SolverError
from tapeid.ident._fit_result import FitResult
from tapeid.ident._logs_problem import COST_TOL, LogsProblem, LogsSolution, Windows, levenberg_marquardt, restarts


def partial_inverse(F: np.ndarray) -> np.ndarray:
    """F^-1 of a Fisher information, with an infinite variance only on the directions that take
    part in its null space (`tapeid.ident._engine.inverse_fisher` makes every variance infinite
    when one direction is lost: one nuisance state the runs do not see would leave no error bar)."""
    d = np.sqrt(np.maximum(np.diag(F), 1e-300))
    Fn = F / np.outer(d, d)
    if not np.all(np.isfinite(Fn)):
        return np.full_like(F, np.inf)
    lam, V = np.linalg.eigh(Fn)
    lost = lam < 1e-12 * max(float(lam[-1]), 1e-300)
    if not lost.any():
        return np.linalg.inv(Fn) / np.outer(d, d)
    keep = ~lost
    cov = (V[:, keep] / lam[keep]) @ V[:, keep].T / np.outer(d, d)
    in_null = np.sum(V[:, lost] ** 2, axis=1) > 1e-6
    cov[in_null, :] = np.inf
    cov[:, in_null] = np.inf
    return cov


def correlation(cov: np.ndarray) -> np.ndarray:
    """The correlation matrix of the covariance ``cov`` (NaN where a variance is 0 or unbounded)."""
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return cov / np.outer(sd, sd)


@dataclass(frozen=True, eq=False)
class HonestCovariance:
    """The fitted parameters' errors [scaled units] three ways, and the one reported (the largest).

    ``fisher``: J^T J with white residuals (the Cramer-Rao bound); ``sandwich``: the block sandwich
    H^-1 (sum_b g_b g_b^T) H^-1 over blocks of `SANDWICH_BLOCKS_S` (g_b the block's score J_b^T e_b),
    which holds when the residual is coloured (a lag or a drift the model misses, mains hum; the
    time-domain residual is never white); ``windows``: the same with each window a block, the
    linearised jackknife over windows (the scatter between them; NaN below `MIN_WINDOWS_SCATTER`).
    ``se`` the largest of the three for each parameter, ``covariance`` Fisher's correlations at it.
    """

    fisher: np.ndarray
    se_fisher: np.ndarray
    se_sandwich: np.ndarray
    se_windows: np.ndarray
    se: np.ndarray
    covariance: np.ndarray


#: Block lengths [s] of the block sandwich: a residual correlated over less than a block is
#: covered; the largest of the two is reported (0.4 s: five blocks in a 2 s window).
SANDWICH_BLOCKS_S = (0.1, 0.4)
#: Windows needed for their scatter to be a standard error of its own.
MIN_WINDOWS_SCATTER = 4


def honest_covariance(sol: LogsSolution, n_theta: int, win: Windows, H: np.ndarray | None = None) -> HonestCovariance:
    """`HonestCovariance` of ``sol``: Fisher, the block sandwich and the scatter between windows;
    ``H`` J^T J when known (`LogsProblem.gram`)."""
    J, e = sol.jacobian, sol.residual
    R, W, _ = win.y.shape
    n = J.shape[1]
    H_inv = partial_inverse(J.T @ J if H is None else H)
    fisher = H_inv[:n_theta, :n_theta]
    with np.errstate(invalid="ignore"):
        se_f = np.sqrt(np.where(np.isfinite(np.diag(fisher)), np.maximum(np.diag(fisher), 0.0), np.inf))
    # each sample's score, summed over the two outputs
    score = (J * e[:, None]).reshape(R, W, 2, n).sum(axis=2)  # (R, W, n)
    # the sandwich only on the identified directions (an unbounded one stays unbounded)
    H_fin = np.where(np.isfinite(H_inv), H_inv, 0.0)

    def sandwich(blocks: np.ndarray) -> np.ndarray:
        G = len(blocks)
        B = blocks.T @ blocks * (G / max(G - 1, 1))  # the small-sample factor of the cluster sandwich
        var = np.diag(H_fin @ B @ H_fin)[:n_theta]
        return np.where(np.isfinite(se_f), np.sqrt(np.maximum(var, 0.0)), np.inf)

    se_s = np.zeros(n_theta)
    for block_s in SANDWICH_BLOCKS_S:
        L = max(1, min(W, int(round(block_s / win.sample_time))))
        starts = np.arange(0, W, L)
        se_s = np.maximum(se_s, sandwich(np.add.reduceat(score, starts, axis=1).reshape(-1, n)))
    se_w = sandwich(score.sum(axis=1)) if R >= MIN_WINDOWS_SCATTER else np.full(n_theta, np.nan)
    se = np.fmax(np.maximum(se_f, se_s), se_w)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = fisher / np.outer(se_f, se_f)
    # an unbounded parameter: infinite variance, no covariance with the others (not 0 x inf)
    finite = np.where(np.isfinite(se), se, 0.0)
    cov = np.where(np.isfinite(corr), corr, 0.0) * np.outer(finite, finite)
    cov[np.diag_indices(n_theta)] = se ** 2
    return HonestCovariance(fisher, se_f, se_s, se_w, se, cov)


#: The profile likelihood (`profile_error`): a parameter is held at its estimate +- this many of its
#: reported errors, the rest refitted; a 2 Delta below this many squared says the valley curves.
PROFILE_STEP = 2.0
#: A kept parameter within this many of its reported errors of a bound of its fit is profiled: its
#: Wald error there is one-sided (G-lags-start: D at its bound 0.02 +- 0.37 against the truth 2).
NEAR_BOUND = 1.0
#: Holds of one side of a profile (`profile_error`), and the widening of its error below which the
#: side is settled (a quadratic valley: 1).
PROFILE_ROUNDS = 3
PROFILE_SETTLED = 1.1


@dataclass(frozen=True)
class Profile:
    """The profile likelihood of one parameter at its estimate +- `PROFILE_STEP` reported errors.

    ``held`` the values held [physical units] and ``two_delta`` 2 (cost - the optimum's cost) at
    each, the others and the initial states refitted; ``inflation`` the reported error over
    Fisher's (the residual's colour); ``se`` the profile error [physical units]: the larger over the
    sides of inflation |held - value| / sqrt(2 Delta), NaN when no side was refitted.
    """

    key: str
    value: float
    se_reported: float
    held: tuple
    two_delta: tuple
    inflation: float
    se: float

    @property
    def widens(self) -> bool:
        """The profile error is larger than the reported one by more than `PROFILE_SETTLED` (the
        valley curves within two errors; less is the fit's own tolerance, its optimum a few
        hundredths of an error off, which tilts the two sides' 2 Delta by a few %)."""
        return math.isfinite(self.se) and self.se > PROFILE_SETTLED * self.se_reported


def profile_error(problem: LogsProblem, sol: LogsSolution, i: int, se: float, se_fisher: float) -> Profile:
    """`Profile` of the fitted parameter ``i`` of ``sol`` with its reported error ``se`` and Fisher's
    ``se_fisher`` [physical units].

    The Wald error se is the curvature at the optimum: on a curved valley (G-lags-start, the input
    delay and the amplifier lag correlated at -1.000, the spring's profile flat and bimodal) it
    is not what the data allow. So the parameter is held at its estimate +- `PROFILE_STEP` se
    (within its bounds: one side only at a bound), the others and the initial states refitted by
    `levenberg_marquardt` (exact Jacobians) from the linearised profile path (the others moved by
    their regression on it, Fisher's), then `restarts` where the side settles (the valley's other
    minima); 2 Delta there is a chi-square(1) in white units. On a quadratic valley 2 Delta = (2 se / se_fisher)^2, so
    the side's profile error c |Delta theta| / sqrt(2 Delta), c = se / se_fisher (the residual's
    colour, which the white cost does not count), equals se. A side whose error comes out larger
    is held again at two of its new errors (`PROFILE_ROUNDS` in all, while it widens by more than
    `PROFILE_SETTLED`): the error then is a quarter of the profile interval where 2 Delta reaches
    4 c^2 (the last hold's), on the side where the valley is flattest (the larger side is taken),
    and at most half the parameter's range in the fit."""
    scale = problem.scales[i]
    inflation = max(se / se_fisher, 1.0) if math.isfinite(se_fisher) and se_fisher > 0 else 1.0
    # the linearised profile path: d w / d w_i along the valley, from the whole Fisher inverse
    cov = partial_inverse(problem.gram(sol.jacobian)[0])
    path = cov[:, i] / cov[i, i] if np.all(np.isfinite(cov[:, i])) and cov[i, i] > 0 else np.eye(len(sol.w))[i]
    lo, hi = problem.bounds()
    held_problem = copy.copy(problem)
    held, two_delta, widest = [], [], math.nan
    for sign in (-1.0, 1.0):
        side_se, w_from, last = se, sol.w, math.nan  # last: the side's error from its last hold
        for _ in range(PROFILE_ROUNDS):
            v = float(np.clip(sol.w[i] + sign * PROFILE_STEP * side_se / scale, problem.lower[i], problem.upper[i]))
            if abs(v - w_from[i]) <= 1e-9 * max(abs(sol.w[i]), 1.0):
                break  # at the bound on this side: nothing (further) to hold
            held_problem.lower, held_problem.upper = problem.lower.copy(), problem.upper.copy()
            held_problem.lower[i] = held_problem.upper[i] = v
            w0 = np.clip(w_from + (v - w_from[i]) * path, lo, hi)
            w0[i] = v
            try:
                fit = levenberg_marquardt(held_problem, w0, sol.sigma)
                new = _side_error(fit, sol, v, i, scale, inflation)
                if new <= PROFILE_SETTLED * side_se:
                    # the side looks settled: another minimum of the valley there would widen it
                    # (a side that widens is held further out anyway, its restarts then)
                    fit = restarts(held_problem, fit)
                    new = _side_error(fit, sol, v, i, scale, inflation)
            except SolverError:
                break  # the replay diverged there: no evidence from this side
            held.append(v * scale)
            two_delta.append(2.0 * (fit.cost - sol.cost))
            last = new
            if new <= PROFILE_SETTLED * side_se:
                break
            side_se, w_from = new, fit.w
        if math.isfinite(last):
            widest = last if not math.isfinite(widest) else max(widest, last)
    # a profile flat to the bound: the runs do not bound it within its range, whose half is the most
    # an error can say (L-steady2-lags: a measurement delay of 3.2 ms, flat from 0 to 20 ms)
    widest = min(widest, 0.5 * (problem.upper[i] - problem.lower[i]) * scale)
    return Profile(problem.fitted[i].key, float(sol.w[i] * scale), float(se), tuple(held), tuple(two_delta),
                   float(inflation), float(widest))


def _side_error(fit: LogsSolution, sol: LogsSolution, v: float, i: int, scale: float, inflation: float) -> float:
    """The profile error [physical units] of one side: ``fit`` with parameter ``i`` held at ``v``
    [scaled] against the optimum ``sol``. A side no worse than the optimum: the data do not bound it
    within the step, and the error is at least the step over the smallest 2 Delta the fit resolves
    (its cost tolerance)."""
    return inflation * abs(v - sol.w[i]) * scale / math.sqrt(max(2.0 * (fit.cost - sol.cost), 2.0 * COST_TOL))


def profiled(problem: LogsProblem, sol: LogsSolution, result: FitResult, keys: Sequence[str],
             spring_keys: Sequence[str]) -> tuple[FitResult, dict[str, Profile]]:
    """``result`` (fitted in the order of ``keys``) with the error of the spring (``spring_keys``)
    and of each parameter within `NEAR_BOUND` reported errors of a bound widened to its profile
    error (`profile_error`) where that is larger; the profiles by key."""
    se = np.array(result.se, dtype=float)
    se_fisher = np.asarray(result.se_fisher if result.se_fisher is not None else result.se, dtype=float)
    index = {q.key: j for j, q in enumerate(problem.fitted)}
    profiles = {}
    for n, k in enumerate(keys):
        q, v, s = problem.fitted[index[k]], float(result.values[n]), float(se[n])
        if not (math.isfinite(s) and s > 0):
            continue  # no error to widen: the verdict says so (`fit_logs`)
        j = index[k]
        near = min(v - problem.lower[j] * q.scale, problem.upper[j] * q.scale - v) <= NEAR_BOUND * s
        if k not in spring_keys and not near:
            continue
        p = profile_error(problem, sol, j, s, float(se_fisher[n]))
        profiles[k] = p
        if p.widens:
            se[n] = p.se
    return with_errors(result, se), profiles


def with_errors(result: FitResult, se: np.ndarray) -> FitResult:
    """``result`` with the standard errors ``se``, the covariance scaled to keep its correlations."""
    if np.array_equal(se, result.se):
        return result
    old = np.asarray(result.se, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where((old > 0) & np.isfinite(old), se / old, 1.0)
    cov = np.asarray(result.covariance, dtype=float) * np.outer(scale, scale)
    cov[np.diag_indices(len(se))] = se ** 2
    return dataclasses.replace(result, se=se, covariance=cov)
