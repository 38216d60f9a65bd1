"""The residual tests (tapeid.ident._residuals): known statistics, power against coloured and
correlated residuals, false-alarm rates near the level on white and on coloured-but-independent
sequences, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from tapeid.errors import ParameterError
from tapeid.ident import autocorrelation, independence, whiteness


def _ar1(rng, a: float, n: int) -> np.ndarray:
    from scipy import signal  # here, not at the top: the collection does not pay for it

    return signal.lfilter([1.0], [1.0, -a], rng.standard_normal(n))


def test_ljung_box_statistic_of_an_alternating_sequence_has_its_closed_form():
    n, m = 400, 10
    e = np.tile([1.0, -1.0], n // 2)  # zero mean; rho(k) = (-1)^k (n - k)/n exactly
    k = np.arange(1, m + 1)
    rho = (-1.0) ** k * (n - k) / n
    assert autocorrelation(e, m)[1:] == pytest.approx(rho, rel=1e-12)
    expected = n * (n + 2) * np.sum(rho**2 / (n - k))
    res = whiteness(e, lags=m)
    assert res.statistic == pytest.approx(expected, rel=1e-12)
    assert res.dof == m and not res.passed


def test_an_ar1_residual_fails_whiteness_with_the_expected_statistic():
    rng = np.random.default_rng(0)
    a, n, m = 0.3, 4000, 25
    res = whiteness(_ar1(rng, a, n), lags=m)
    # rho(k) = a^k: Q ~ n sum_k a^(2k) = n a^2/(1 - a^2) = 396 (one record's sampling spread ~10 %)
    assert res.statistic == pytest.approx(n * a**2 / (1 - a**2), rel=0.25)
    assert res.p_value < 1e-30 and not res.passed
    assert res.correlation[0] == pytest.approx(a, abs=0.05)


def test_white_noise_passes_both_tests_at_a_false_alarm_rate_near_the_level():
    alpha, trials = 0.05, 300
    rejected_w = rejected_i = 0
    for seed in range(trials):
        rng = np.random.default_rng(seed)
        e = [rng.standard_normal(600) for _ in range(3)]  # three records, pooled
        u = [rng.standard_normal(600) for _ in range(3)]
        rejected_w += not whiteness(e, alpha=alpha).passed
        rejected_i += not independence(e, u, alpha=alpha).passed
    # binomial(300, 0.05): mean 15, sd 3.8; the bounds are about +-3 sd
    assert 4 <= rejected_w <= 27
    assert 4 <= rejected_i <= 27


def test_independence_allows_for_a_coloured_residual_and_a_coloured_input():
    """Both AR(1) with a = 0.8 and independent: sum_k rho_e(k) rho_u(k) = (1 + ab)/(1 - ab) = 4.6,
    so a statistic that ignored the colour would reject nearly always; Bartlett's covariance
    keeps the false-alarm rate at the level."""
    from scipy import stats  # here, not at the top: the collection does not pay for it

    alpha, trials = 0.05, 200
    rejected = naive = 0
    for seed in range(trials):
        rng = np.random.default_rng(1000 + seed)
        e, u = _ar1(rng, 0.8, 3000), _ar1(rng, 0.8, 3000)
        res = independence(e, u, lags=10, alpha=alpha)
        rejected += not res.passed
        naive += stats.chi2.sf(res.n * np.sum(np.square(res.correlation)), 21) < alpha
    assert rejected <= 25  # binomial(200, 0.05): mean 10, sd 3.1
    assert naive > 0.5 * trials


def test_a_residual_that_follows_the_input_fails_independence_at_the_right_lag():
    rng = np.random.default_rng(3)
    n = 3000
    u = rng.standard_normal(n)
    e = 0.5 * np.concatenate([np.zeros(3), u[:-3]]) + rng.standard_normal(n)  # e(t) = 0.5 u(t - 3) + white
    res = independence(e, u, lags=10)
    assert not res.passed and res.p_value < 1e-20
    corr = dict(zip(res.lags, res.correlation))
    assert max(corr, key=lambda t: abs(corr[t])) == 3
    assert corr[3] == pytest.approx(0.5 / np.sqrt(1.25), abs=0.05)
    assert res.dof == 21
    # swapped roles, the residual leads the input: the peak moves to lag -3
    swapped = independence(u, e, lags=10)
    corr = dict(zip(swapped.lags, swapped.correlation))
    assert max(corr, key=lambda t: abs(corr[t])) == -3


def test_bad_input_is_refused_with_a_reason():
    with pytest.raises(ParameterError, match="too short"):
        whiteness(np.random.default_rng(0).standard_normal(40), lags=25)
    with pytest.raises(ParameterError, match="equal lengths"):
        independence([np.arange(100.0)], [np.arange(99.0)], lags=5)
    with pytest.raises(ParameterError, match="finite"):
        whiteness(np.full(100, np.nan), lags=5)
    with pytest.raises(ParameterError, match="alpha"):
        whiteness(np.arange(100.0), lags=5, alpha=1.5)
    with pytest.raises(ParameterError, match="constant"):
        independence(np.ones(100), np.arange(100.0), lags=5)
