"""The two classical residual tests of a model (Ljung, *System Identification*, 2nd ed., sec. 16.6;
MATLAB ``resid``): whiteness of the residual and its independence from an input.

Both take the residual (and the input) as a list of records, e.g. one per run: the correlations
are pooled over the records (sums of lagged products over each record, never across a record's
end), so that the statistics use every sample without joining unrelated runs. Each record is
made zero-mean first.

* `whiteness`: the normalised autocorrelation rho(k) = R_e(k)/R_e(0), k = 1..M, and the
  Ljung-Box portmanteau Q = N(N+2) sum_k rho(k)^2/(N-k), chi-square with M degrees of freedom
  when e is white (Ljung & Box 1978).
* `independence`: the normalised cross-correlation rho_eu(tau) = R_eu(tau)/sqrt(R_e(0) R_u(0)),
  tau = -M..M, R_eu(tau) the mean of e(t) u(t - tau) (tau > 0: the residual after the input), and
  S = N rho^T P^-1 rho, chi-square with 2M+1 degrees of freedom when e and u are independent.
  P is the covariance of sqrt(N) rho under independence (Bartlett's formula, Ljung eq. (16.61)):
  P[a, b] = sum_k rho_e(k) rho_u(k + a - b), so that neither a coloured residual nor a coloured
  input makes the test reject by itself; for a white residual or a white input P is the other
  signal's autocorrelation (P = I when both are white).

In closed loop the plant inputs are correlated with the noise through the feedback; test the
residual against the external (injected) signal, which is independent of the noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import special  # chi-square tails (scipy.stats costs half a second to import)
from scipy.linalg import pinvh, toeplitz

from tapeid.errors import ParameterError

#: Number of lags tested (MATLAB ``resid``'s default).
RESIDUAL_LAGS = 25
#: Level of the tests: a test fails when its p-value is below it.
RESIDUAL_ALPHA = 0.01


@dataclass(frozen=True)
class ResidualTest:
    """One residual test: statistic, degrees of freedom, p-value, verdict at ``alpha``.

    ``correlation`` holds the normalised correlations tested (lags 1..M for whiteness, -M..M for
    independence, ``lags`` says which); ``n`` is the number of samples pooled.
    """

    kind: str
    statistic: float
    dof: int
    p_value: float
    alpha: float
    n: int
    lags: tuple[int, ...]
    correlation: tuple[float, ...]

    @property
    def passed(self) -> bool:
        return bool(self.p_value >= self.alpha)

    def to_json(self) -> dict:
        return {"test": self.kind, "statistic": float(self.statistic), "dof": int(self.dof),
                "p_value": float(self.p_value), "alpha": float(self.alpha), "passed": self.passed,
                "n": int(self.n), "max_abs_correlation": float(np.max(np.abs(self.correlation)))}


def _records(x, name: str) -> list[np.ndarray]:
    single = isinstance(x, np.ndarray) and x.ndim == 1
    recs = [np.asarray(r, float).ravel() for r in ([x] if single else x)]
    if not recs or any(r.size < 2 for r in recs):
        raise ParameterError(f"{name}: expected one or more records of at least 2 samples")
    if not all(np.all(np.isfinite(r)) for r in recs):
        raise ParameterError(f"{name}: records must be finite (NaN or inf found)")
    recs = [r - r.mean() for r in recs]
    if not any(np.any(r != 0.0) for r in recs):
        raise ParameterError(f"{name}: every record is constant; a correlation needs a varying signal")
    return recs


def _check(lags: int, alpha: float, n_min: int) -> None:
    if not (isinstance(lags, (int, np.integer)) and lags >= 1):
        raise ParameterError(f"lags = {lags!r}; expected a positive integer")
    if not 0.0 < alpha < 1.0:
        raise ParameterError(f"alpha = {alpha!r}; expected a level in (0, 1)")
    if n_min <= 2 * lags:
        raise ParameterError(f"records of {n_min} samples are too short for {lags} lags (need > {2 * lags})")


def _lagged(a: Sequence[np.ndarray], b: Sequence[np.ndarray], lags: np.ndarray) -> np.ndarray:
    """sum over records and t of a(t) b(t - tau), for each tau in ``lags``."""
    out = np.zeros(len(lags))
    for x, y in zip(a, b):
        n = len(x)
        for i, tau in enumerate(lags):
            out[i] += x[tau:] @ y[:n - tau] if tau >= 0 else x[:n + tau] @ y[-tau:]
    return out


def autocorrelation(e, lags: int = RESIDUAL_LAGS) -> np.ndarray:
    """rho_e(k), k = 0..``lags``, pooled over the records of ``e``."""
    recs = _records(e, "residual")
    r = _lagged(recs, recs, np.arange(lags + 1))
    return r / r[0]


def whiteness(e, lags: int = RESIDUAL_LAGS, alpha: float = RESIDUAL_ALPHA) -> ResidualTest:
    """Ljung-Box test that the residual ``e`` (one record or a list) is white (module doc)."""
    recs = _records(e, "residual")
    _check(lags, alpha, min(len(r) for r in recs))
    rho = autocorrelation(recs, lags)[1:]
    n = sum(len(r) for r in recs)
    k = np.arange(1, lags + 1)
    q = float(n * (n + 2) * np.sum(rho**2 / (n - k)))
    return ResidualTest("whiteness", q, lags, float(special.chdtrc(lags, q)), alpha, n, tuple(int(i) for i in k),
                        tuple(map(float, rho)))


def independence(e, u, lags: int = RESIDUAL_LAGS, alpha: float = RESIDUAL_ALPHA) -> ResidualTest:
    """Test that the residual ``e`` is independent of the input ``u`` at lags -M..M (module doc)."""
    es, us = _records(e, "residual"), _records(u, "input")
    if len(es) != len(us) or any(len(a) != len(b) for a, b in zip(es, us)):
        raise ParameterError("residual and input: expected records of equal lengths, "
                             "one input record per residual record")
    _check(lags, alpha, min(len(r) for r in es))
    taus = np.arange(-lags, lags + 1)
    L = 2 * lags  # the autocorrelations entering P, out to the widest lag difference
    ree, ruu = _lagged(es, es, np.arange(L + 1)), _lagged(us, us, np.arange(L + 1))
    rho = _lagged(es, us, taus) / np.sqrt(ree[0] * ruu[0])
    # Bartlett: P[a, b] = sum_k rho_e(k) rho_u(k + a - b). Both estimated autocorrelations are
    # tapered by a triangular (Bartlett) window: their spectra are then non-negative, so is
    # the spectrum of P's generating sequence, and P is positive semi-definite (the truncated
    # sum of raw estimates is not: a slowly varying residual made S negative).
    ks = np.arange(-L, L + 1)
    taper = 1.0 - np.abs(ks) / (L + 1)
    re, ru = taper * ree[np.abs(ks)] / ree[0], taper * ruu[np.abs(ks)] / ruu[0]
    ru_pad = np.concatenate([np.zeros(L), ru, np.zeros(L)])  # rho_u(k) at index k + 2L, zero beyond L
    col = np.array([re @ ru_pad[ks + j + 2 * L] for j in range(L + 1)])
    P = toeplitz(col)
    n = sum(len(r) for r in es)
    # pseudo-inverse: a residual dominated by a slow component leaves P nearly singular, and
    # the directions it does not excite carry no information (the dof are P's rank)
    Pinv, rank = pinvh(P, atol=1e-9 * float(np.max(np.abs(col))), return_rank=True)
    s = float(n * rho @ Pinv @ rho)
    dof = int(rank)
    return ResidualTest("independence", s, dof, float(special.chdtrc(dof, s)), alpha, n,
                        tuple(int(t) for t in taus), tuple(map(float, rho)))


__all__ = ["RESIDUAL_ALPHA", "RESIDUAL_LAGS", "ResidualTest", "autocorrelation", "independence", "whiteness"]
