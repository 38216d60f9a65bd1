"""The honest errors of the time-domain fit (issue 24 item 2) and where it observes the spring
(item 1), on linear least-squares problems whose answer is known: no plant simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tapeid.ident._fit_logs import (
    Identifiability,
    LogsSolution,
    Observed,
    Windows,
    honest_covariance,
    operating_point_verdict,
    partial_inverse,
    present,
)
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
    from tapeid.ident._fit_logs import windows_of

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
