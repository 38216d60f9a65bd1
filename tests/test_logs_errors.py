"""The honest errors of the time-domain fit (issue 24 item 2) and where it observes the spring
(item 1), on linear least-squares problems whose answer is known: no plant simulation."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tapeid.ident._fit_logs import (
    Identifiability,
    Observed,
    bound_verdict,
    operating_point_verdict,
    present,
    profile_verdict,
    timing_verdict,
)
from tapeid.ident._logs_errors import honest_covariance, partial_inverse, profile_error
from tapeid.ident._logs_problem import LogsSolution, Windows, levenberg_marquardt
from tapeid.model import OperatingPoint

R, W, DT = 4, 1000, 2e-3


def _windows() -> Windows:
    return Windows((), np.zeros((R, W, 2)), np.zeros((R, 2)), 0, DT, (), False)


def _scatter(rng, colour: float, trials: int = 200):
    """The spread of the least-squares estimate of a slow regressor's coefficient over ``trials``
    realisations of AR(1) noise of pole ``colour``, against the median reported errors."""
    t = np.arange(W) * DT
    x = np.tile(np.sin(2 * np.pi * 0.7 * t), (R, 1))  # a slow regressor, as a spring's response is
    J = np.zeros((R, W, 2, 1))
    J[:, :, 1, 0] = x
    J = J.reshape(-1, 1)
    estimates, fisher, honest = [], [], []
    for _ in range(trials):
        w = rng.normal(size=(R, W + 200))
        e = np.zeros_like(w)
        for k in range(1, w.shape[1]):
            e[:, k] = colour * e[:, k - 1] + w[:, k]
        e = e[:, 200:] * math.sqrt(1 - colour ** 2)  # unit variance, as the weighted residual has
        y = np.zeros((R, W, 2))
        y[:, :, 1] = e
        y = y.reshape(-1)
        theta = float(J[:, 0] @ y / (J[:, 0] @ J[:, 0]))
        residual = y - J[:, 0] * theta
        c = honest_covariance(LogsSolution(np.array([theta]), 0.0, "Converged", 1, np.ones(2), J, residual), 1,
                              _windows())
        estimates.append(theta)
        fisher.append(c.se_fisher[0])
        honest.append(c.se[0])
    return float(np.std(estimates)), float(np.median(fisher)), float(np.median(honest))


def test_white_residual_the_honest_error_is_fisher_s():
    spread, fisher, honest = _scatter(np.random.default_rng(1), 0.0)
    assert abs(fisher - spread) < 0.15 * spread
    assert fisher <= honest < 1.3 * fisher


def test_a_coloured_residual_widens_the_error_to_its_true_spread():
    """AR(1) noise of pole 0.98 (a 0.1 s correlation at 500 Hz): Fisher's white error is about 7x
    too small; the block sandwich's covers the spread of the estimates."""
    spread, fisher, honest = _scatter(np.random.default_rng(2), 0.98)
    assert fisher < 0.3 * spread
    assert 0.7 * spread < honest < 1.6 * spread


def test_an_error_of_zero_or_unbounded_keeps_no_effect():
    v = Identifiability("amplifier_lag.tau", True, 1.8e-4, 0.0, "s", "")
    assert not present(v, "amplifier_lag.tau", 0.0, 4000)
    assert not present(v, "amplifier_lag.tau", math.inf, 4000)
    # 0.18 ms against an honest error of 0.1 ms: 1.8 errors, below the likelihood ratio's threshold
    assert not present(v, "amplifier_lag.tau", 1e-4, 4000)
    assert present(Identifiability("amplifier_lag.tau", True, 3e-3, 1e-5, "s", ""), "amplifier_lag.tau", 1e-4, 4000)


@pytest.mark.parametrize("share, identifiable", [(0.05, False), (0.9, True)])
def test_the_spring_at_the_operating_speed_only_where_it_was_observed(share, identifiable):
    op = OperatingPoint(0.013, 0.019, 5.0, 0.28)
    verdict = operating_point_verdict("K", Observed(0.52, share, 0.2), 1512.0, 1.2, op, film=False)
    if identifiable:
        assert verdict is None
        return
    assert verdict.name == "K_eff at 5 m/s" and not verdict.identifiable
    assert "where these runs observe it" in verdict.reason and "0.52 m/s" in verdict.reason
    assert "95 % of its information away from 5 m/s" in verdict.reason
    assert "1512" in verdict.reason and "at rest" in verdict.reason
    assert "speed-step or tension-set-point-step run at 5 m/s" in verdict.reason


def test_a_direction_the_runs_do_not_see_leaves_the_others_their_error():
    """One lost direction (a nuisance state the runs do not see) makes only its own variance
    unbounded, not every parameter's."""
    F = np.diag([4.0, 100.0, 1.0])
    F[2, 2] = 0.0  # the third: no information at all
    cov = partial_inverse(F)
    assert cov[0, 0] == pytest.approx(0.25) and cov[1, 1] == pytest.approx(0.01)
    assert math.isinf(cov[2, 2])


def test_the_last_window_of_a_run_counts_no_sample_twice():
    """A run of 2500 samples in windows of 1000: windows at 0, 1000 and 1500 (the last ends at the
    run's end), the second's last 500 samples (the last window's first) counted in the last only:
    each sample once."""
    from tapeid.data import dataset_in_memory  # the in-memory dataset of one run, for the windows only
    from tapeid.ident._logs_problem import windows_of

    n, fs = 2500, 500.0
    t = np.arange(n) / fs
    cols = {"t": t, "u1": np.full(n, 0.5), "u2": np.full(n, 0.4), "T": 0.28 + 0 * t,
            "theta1": 5.0 / 0.013 * t, "theta2": -5.0 / 0.019 * t, "omega1": np.full(n, 5.0 / 0.013),
            "omega2": np.full(n, -5.0 / 0.019)}
    ds = dataset_in_memory("w", fs, [({"file": "run-00.csv", "kind": "steady", "r1": 0.013, "r2": 0.019}, cols)],
                           operating_point={"speed": 5.0, "tension": 0.28})
    win = windows_of(ds, ds.runs, 5.0, window=1000)
    assert win.y.shape == (3, 1000, 2) and win.tail == (0, 500, 0)
    counted = win.counted()
    assert int(counted.sum()) == n and not counted[1, 500:].any() and counted[1, :500].all() and counted[2].all()
    assert np.allclose(win.y[2, :, 1], ds.runs[0].signals["T"][1500:])


class _Valley:
    """A least-squares problem of two parameters (a, b) on a curved valley, the duck of a
    `LogsProblem` for `levenberg_marquardt` and `profile_error`: the product a b is pinned
    ((a b - 1) / 0.001), b loosely (b - 1) / ``loose``; ``curved`` False makes the first residual
    (a + b - 2) / 0.001, a straight valley (linear: the Wald error is exact)."""

    def __init__(self, loose: float, curved: bool = True):
        self.loose, self.curved = loose, curved
        self.fitted = (SimpleNamespace(key="a"), SimpleNamespace(key="b"))
        self.n_theta = 2
        self.scales = np.ones(2)
        self.lower, self.upper = np.array([0.1, 0.1]), np.array([10.0, 10.0])

    def bounds(self):
        return self.lower.copy(), self.upper.copy()

    def residual(self, w, sigma, jacobian=True):
        a, b = w
        first = (a * b - 1.0) if self.curved else (a + b - 2.0)
        e = np.array([first / 1e-3, (b - 1.0) / self.loose])
        J = np.array([[b, a] if self.curved else [1.0, 1.0], [0.0, 0.0]])
        J[0] /= 1e-3
        J[1, 1] = 1.0 / self.loose
        return e, (J if jacobian else None)

    def gram(self, J, e=None):
        return J.T @ J, (None if e is None else J.T @ e)


def _valley_fit(problem):
    sol = levenberg_marquardt(problem, np.array([1.3, 0.8]), np.ones(2))
    se_wald = float(np.sqrt(np.linalg.inv(problem.gram(sol.jacobian)[0])[0, 0]))
    return sol, se_wald


def test_on_a_curved_valley_the_profile_error_is_the_profile_interval_s():
    """a b = 1 pinned, b = 1 +- 0.2: the Wald error of a at (1, 1) is 0.2, but along the valley
    a = 1 / b, so a held at a0 costs 2 Delta = ((1 / a0 - 1) / 0.2)^2: 2.04 at 1 + 2 x 0.2 (the
    valley flattens above a = 1), and it reaches 4 at a = 5 / 3, a quarter of the profile interval
    an error of 1 / 3 on that side (at 1 - 2 x 0.2 it is 11.1, the side is steeper than Wald's)."""
    problem = _Valley(0.2)
    sol, se_wald = _valley_fit(problem)
    assert sol.w == pytest.approx([1.0, 1.0], abs=0.01)  # within COST_TOL: a twentieth of an error
    assert se_wald == pytest.approx(0.2, rel=1e-3)
    p = profile_error(problem, sol, 0, se_wald, se_wald)
    assert p.held[0] == pytest.approx(0.6, rel=1e-3) and p.two_delta[0] == pytest.approx(11.11, rel=0.01)
    assert p.held[1] == pytest.approx(1.4, rel=1e-3) and p.two_delta[1] == pytest.approx(2.041, rel=0.01)
    assert p.widens and p.se == pytest.approx(1.0 / 3.0, rel=0.05)
    # the residual's colour (the reported error 1.5x Fisher's) scales the profile error alike
    coloured = profile_error(problem, sol, 0, 1.5 * se_wald, se_wald)
    assert coloured.se > 1.5 * se_wald and coloured.inflation == pytest.approx(1.5)


def test_on_a_straight_valley_the_profile_error_is_the_wald_error():
    problem = _Valley(0.2, curved=False)
    sol, se_wald = _valley_fit(problem)
    p = profile_error(problem, sol, 0, se_wald, se_wald)
    # 4 on each side but for the fit's own tolerance (its optimum a twentieth of an error off)
    assert p.two_delta == pytest.approx((4.0, 4.0), rel=0.05)
    assert se_wald <= p.se < 1.03 * se_wald and not p.widens


def test_a_parameter_at_a_bound_is_profiled_on_its_free_side_only():
    """a bounded below by 1.2 (its free optimum 1): the fit ends on the bound, where b = 1 / 1.2; held
    at 1.2 + 2 se the cost rises by 2 Delta = ((1 / a0 - 1) / 0.2)^2 - ((1 / 1.2 - 1) / 0.2)^2."""
    problem = _Valley(0.2)
    problem.lower = np.array([1.2, 0.1])
    sol, se_wald = _valley_fit(problem)
    assert sol.w[0] == 1.2
    p = profile_error(problem, sol, 0, se_wald, se_wald)
    assert p.held[0] == pytest.approx(1.2 + 2 * se_wald) and all(h > 1.2 for h in p.held)
    a0 = p.held[0]
    assert p.two_delta[0] == pytest.approx(((1 / a0 - 1) / 0.2) ** 2 - ((1 / 1.2 - 1) / 0.2) ** 2, rel=0.02)


def test_a_profile_whose_replays_diverge_on_both_sides_is_said_in_the_verdict(monkeypatch):
    """Held at +-2 errors, every refit raises (the replay of the logged inputs diverged there): no side
    is refitted, the error stays the curvature's, and the verdict's reason says the profile could not be
    computed; a profile that widens says its error, one that settles says nothing."""
    import tapeid.ident._logs_errors as errors
    from tapeid.errors import SolverError

    problem = _Valley(0.2)
    sol, se_wald = _valley_fit(problem)

    def diverged(*args, **kwargs):
        raise SolverError("the replay of the logged inputs failed in 3 windows", "diverged")

    with monkeypatch.context() as m:
        m.setattr(errors, "levenberg_marquardt", diverged)
        failed = profile_error(problem, sol, 0, se_wald, se_wald)
    assert failed.held == () and math.isnan(failed.se) and not failed.widens
    curved = profile_error(problem, sol, 0, se_wald, se_wald)
    straight_problem = _Valley(0.2, curved=False)
    straight_sol, straight_se = _valley_fit(straight_problem)
    straight = profile_error(straight_problem, straight_sol, 0, straight_se, straight_se)
    verdict = [Identifiability(n, True, 1.0, se_wald, "", "Cramer-Rao bound") for n in ("a", "b", "c")]
    out = profile_verdict(verdict, {"a": failed, "b": curved, "c": straight})
    assert out[0].identifiable and "its profile likelihood could not be computed" in out[0].reason
    assert f"gives the error {curved.se:.3g}" in out[1].reason and "could not" not in out[1].reason
    assert out[2] == verdict[2]


def test_a_parameter_at_a_bound_is_never_called_identifiable():
    verdict = [Identifiability("K", True, 2235.0, 20.0, "N/m", "Cramer-Rao bound 20 N/m"),
               Identifiability("D", True, 0.2, 0.01, "N s/m", "Cramer-Rao bound 0.01 N s/m")]
    result = SimpleNamespace(names=("K", "D"), values=np.array([2235.0, 0.02]), at_bound=(False, True))
    out = bound_verdict(verdict, result)
    assert out[0] == verdict[0]
    assert not out[1].identifiable and "it sits at a bound of its fit (0.02 N s/m)" in out[1].reason


def test_two_delays_that_cannot_be_told_apart_name_each_other_and_the_run_that_separates_them():
    """An input delay and a measurement delay correlated after steady runs: the one not identifiable
    names the other, their sum and the run that separates them; the one its error bounds stays
    identifiable (its error counts the correlation), and below 0.9 nothing is said."""
    keys = ["K", "transport_delay.tau", "measurement_delay.tau"]
    verdict = [Identifiability("K", True, 2000.0, 5.0, "N/m", "bound"),
               Identifiability("tau", True, 2e-3, 1e-4, "s", "bound"),
               Identifiability("measurement_delay.tau", False, 1e-3, 1e-3, "s", "bound")]
    for r, said in ((-0.998, True), (-0.95, True), (-0.8, False)):
        se = np.array([5.0, 1e-4, 1e-4])
        corr = np.eye(3)
        corr[1, 2] = corr[2, 1] = r
        result = SimpleNamespace(values=np.array([2000.0, 2e-3, 1e-3]), covariance=corr * np.outer(se, se))
        out = timing_verdict(verdict, keys, result, ["steady", "steady"])
        assert out[:2] == verdict[:2]
        if not said:
            assert out[2] == verdict[2]
            continue
        assert not out[2].identifiable and "cannot be told from tau" in out[2].reason
        # the sum's error sqrt(2 (1 + r)) x 0.1 ms
        assert f"their sum 3 ms +- {'0.0063' if r < -0.99 else '0.032'} ms" in out[2].reason
        assert "steady runs alone cannot tell them apart" in out[2].reason
