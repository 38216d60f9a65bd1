"""The exact sampled-data frequency response of the transport: zero-order hold, delays, encoder averaging.

The data are samples: the commands u_i are held over each sample period h (the drive's
zero-order hold), the tension is sampled every h after a delay, and the speeds are encoder
angles differenced over one sample (section II-A, the mean of omega over the previous sample).
This module is the one home of that measurement convention. It is exact — no alias series is
truncated (the structure-selection notes, "Exact sampled-data models"):

* the held input: ``x[k+1] = Phi x[k] + Gamma u[k]`` with ``Phi = e^{A h}``,
  ``Gamma = int_0^h e^{A s} ds B``, both from one matrix exponential of ``[[A, B], [0, 0]] h``;
* an output delayed by ``delta = m h + beta`` (0 <= beta < h) is the state between two samples
  (the modified z-transform): ``y(k h - delta) = c (e^{A s} x[k-m-1] + Gamma(s) u[k-m-1])``,
  ``s = h - beta``, so ``Y(z) = c (e^{A s} (zI - Phi)^-1 Gamma + Gamma(s)) z^-(m+1) U(z)``;
  an input delay common to both inputs is the same delay on every output (linear time
  invariance), so the V row is delayed by the input delay and the T row by the input delay plus
  the measurement delay;
* an encoder-differenced speed is exact with the state augmented by the integral q of the speed
  output: ``V[k] = (q(k h - delta) - q((k-1) h - delta))/h``, i.e. the q row times ``(1 - z^-1)/h``.

The same code serves numbers (``casadi.DM``) and the symbolic fit (``casadi.SX``): the matrix
exponential is a Taylor polynomial after scaling and squaring (CasADi has no differentiable expm
for SX), with the number of squarings chosen for the largest norm the caller expects, and the
resolvent ``(zI - Phi)^-1`` enters through the Faddeev-LeVerrier polynomials of Phi, so that a
frequency costs a few multiply-adds with the numeric powers ``z^p``.
"""

from __future__ import annotations

__all__ = [
    "balancing",
    "delay_line_state_space",
    "hold_factor",
    "reference_response",
    "response_on_grid",
    "response_parts",
    "response_polynomials",
    "sampled_frequency_response",
    "sampled_response",
    "sampled_state_space",
    "squarings_for",
    "zoh_sample",
]

import math

import casadi as ca
import numpy as np
import scipy.linalg

from tapeid.errors import ParameterError

#: Order of the Taylor polynomial of the scaled matrix exponential: with the scaled norm <= 1/4
#: its relative truncation error is below 0.25^9/9! = 1.1e-11 (the fit's derivatives go through
#: every term, so the order is kept no higher than the data need).
TAYLOR_ORDER = 8
#: The norm the scaled block matrix is brought below before the Taylor polynomial.
SCALED_NORM = 0.25


def squarings_for(norm: float) -> int:
    """Squarings that bring a matrix of 1-norm ``norm`` to at most `SCALED_NORM`."""
    if not math.isfinite(norm) or norm < 0:
        raise ParameterError(f"matrix norm {norm!r}: expected a finite non-negative number")
    return max(0, math.ceil(math.log2(max(norm, 1e-300) / SCALED_NORM)))


def expm_minus_identity(M, squarings: int):
    """e^M - I by scaling and squaring of a Taylor polynomial, in CasADi operations (SX, MX or DM).

    The identity is never added: the series ``psi = X + X^2/2! + ...`` of the scaled X is squared
    as ``psi <- 2 psi + psi^2`` (that is, (I + psi)^2 - I), so the slow modes of a fast-sampled
    plant (e^{a h} - 1 ~ a h) keep their precision (the delta-operator form).
    """
    n = M.shape[0]
    eye = ca.DM.eye(n)
    X = M / (2.0 ** squarings)
    S = eye
    for k in range(TAYLOR_ORDER, 1, -1):  # Horner: psi = X (I + X/2 (I + X/3 (... X/8)))
        S = eye + ca.mtimes(X, S) / k
    psi = ca.mtimes(X, S)
    for _ in range(squarings):
        psi = 2 * psi + ca.mtimes(psi, psi)
    return psi


def hold_blocks(A, B, s, squarings: int):
    """``(e^{A s} - I, int_0^s e^{A r} dr B)`` from one exponential of ``[[A, B], [0, 0]] s``."""
    n, m = A.shape[0], B.shape[1]
    M = ca.vertcat(ca.horzcat(A, B), ca.DM.zeros(m, n + m)) * s
    P = expm_minus_identity(M, squarings)
    return P[:n, :n], P[:n, n:]


def _faddeev_leverrier(F):
    """``(c, Ms)``: det(zI - F) = sum_k c[k] z^k and adj(zI - F) = sum_k Ms[k] z^(N-1-k)."""
    N = F.shape[0]
    c = [None] * (N + 1)
    c[N] = 1.0
    M = ca.DM.eye(N)
    Ms = []
    for k in range(1, N + 1):
        Ms.append(M)
        FM = ca.mtimes(F, M)
        c[N - k] = -ca.trace(FM) / k
        M = FM + c[N - k] * ca.DM.eye(N)
    return c, Ms


def response_parts(A, B, C, hold: float, delay_v, delay_t, freqs_hz, squarings: int, omega0: float,
                   velocity_average: bool = True):
    """Real and imaginary parts (nf, 4) of the sampled-data response, columns in vec(G) order
    (input-major: u1->V, u1->T, u2->V, u2->T).

    ``A`` (n, n), ``B`` (n, 2), ``C`` (2, n) with rows [V, T] are the continuous linearisation
    (no direct feedthrough: every output of the transport is a state function); ``delay_v`` and
    ``delay_t`` [s] the total delays of the V and T rows; ``freqs_hz`` numeric; ``omega0``
    [rad/s] a scale of the fastest mode. Works on `casadi.DM` and `casadi.SX` alike: it is
    `response_polynomials` (the frequency-independent part) then `response_on_grid`.
    """
    polys = response_polynomials(A, B, C, hold, delay_v, delay_t, squarings, omega0, velocity_average)
    return response_on_grid(*polys, freqs_hz, hold, hold * omega0, velocity_average)


def response_polynomials(A, B, C, hold: float, delay_v, delay_t, squarings: int, omega0: float,
                         velocity_average: bool = True):
    """The frequency-independent part of `response_parts`: ``(den, num_v, num_t, shift_v, shift_t)``.

    In the delta operator ``zeta = (z - 1)/(h omega0)``, with ``F = (Phi - I)/(h omega0)``,
    ``(zI - Phi)^-1 = (zeta I - F)^-1 / (h omega0)``: F's Faddeev-LeVerrier polynomials are as
    well scaled as those of the continuous A/omega0. ``den`` (N+1, 1) holds det(zeta I - F) by
    ascending power, ``num_*`` (N+1, 2) each row's numerator by ascending power of zeta, and
    ``shift_*`` the whole samples m of each row's delay (its response is times z^-(m+1)).
    Being small, it is what a fit differentiates; `response_on_grid` evaluates it per frequency.
    """
    n = A.shape[0]
    if velocity_average:  # q' = V: the speed's integral, differenced over one sample on the grid
        A = ca.vertcat(ca.horzcat(A, ca.DM.zeros(n, 1)), ca.horzcat(C[0, :], 0))
        B = ca.vertcat(B, ca.DM.zeros(1, B.shape[1]))
        rows = [ca.horzcat(ca.DM.zeros(1, n), 1), ca.horzcat(C[1, :], 0)]
    else:
        rows = [C[0, :], C[1, :]]
    scale = hold * omega0
    Psi, Gamma = hold_blocks(A, B, hold, squarings)
    c, Ms = _faddeev_leverrier(Psi / scale)
    N = Psi.shape[0]
    nu = B.shape[1]
    den = ca.vertcat(*c)
    out = []
    for row, delta in zip(rows, (delay_v, delay_t)):
        m = ca.floor(delta / hold)
        Ps, Gs = hold_blocks(A, B, hold - (delta - m * hold), squarings)
        lead = row + ca.mtimes(row, Ps)  # c e^{A s}
        coef = [ca.mtimes(ca.mtimes(lead, Ms[k]), Gamma) / scale for k in range(N)]  # of zeta^(N-1-k)
        num = ca.vertcat(*([coef[N - 1 - q] for q in range(N)] + [ca.DM.zeros(1, nu)]))
        out.append((num + ca.mtimes(den, ca.mtimes(row, Gs)), m))  # + c Gamma(s) det
    (num_v, m_v), (num_t, m_t) = out
    return den, num_v, num_t, m_v, m_t


def response_on_grid(den, num_v, num_t, shift_v, shift_t, freqs_hz, hold: float, scale: float,
                     velocity_average: bool = True):
    """`response_parts` from its `response_polynomials` on the numeric grid ``freqs_hz``.

    ``scale`` = h omega0 of the polynomials. Every operation is on whole columns over the grid
    (numeric powers of zeta times the coefficients), so in CasADi's MX it is a few dozen nodes.
    """
    N = den.shape[0] - 1
    nu = num_v.shape[1]
    w = 2 * np.pi * np.asarray(freqs_hz, dtype=float)
    z = np.exp(1j * w * hold)
    zeta_p = ((z - 1) / scale)[:, None] ** np.arange(N + 1)[None, :]
    Pr, Pi = ca.DM(zeta_p.real), ca.DM(zeta_p.imag)
    den_r, den_i = ca.mtimes(Pr, den), ca.mtimes(Pi, den)
    mag = den_r**2 + den_i**2
    wv = ca.DM(w)
    out_r, out_i = [], []
    for i, (num, m) in enumerate(((num_v, shift_v), (num_t, shift_t))):
        nr, ni = ca.mtimes(Pr, num), ca.mtimes(Pi, num)
        dr, di, mg = (ca.repmat(v, 1, nu) for v in (den_r, den_i, mag))
        gr, gi = (nr * dr + ni * di) / mg, (ni * dr - nr * di) / mg
        phase = wv * hold * (m + 1)  # z^-(m+1)
        cs, sn = ca.repmat(ca.cos(phase), 1, nu), ca.repmat(ca.sin(phase), 1, nu)
        gr, gi = gr * cs + gi * sn, gi * cs - gr * sn
        if velocity_average and i == 0:  # (1 - z^-1)/h
            d = (1 - 1 / z) / hold
            fr, fi = ca.repmat(ca.DM(d.real), 1, nu), ca.repmat(ca.DM(d.imag), 1, nu)
            gr, gi = gr * fr - gi * fi, gr * fi + gi * fr
        out_r.append(gr)
        out_i.append(gi)
    order = [(0, 0), (1, 0), (0, 1), (1, 1)]  # (row, input) in vec order
    re = ca.horzcat(*[out_r[r][:, j] for r, j in order])
    im = ca.horzcat(*[out_i[r][:, j] for r, j in order])
    return re, im


# ---------------------------------------------------------------- the discrete state space

def hold_factor(w_rad_s, T: float) -> np.ndarray:
    """The zero-order hold ``(1 - e^{-j w T})/(j w T)`` (magnitude sinc(wT/2), phase -wT/2): the
    held input's fundamental, for a response known only on a grid (its aliases neglected)."""
    x = np.asarray(w_rad_s, dtype=float) * T
    return (1 - np.exp(-1j * x)) / (1j * x)



def zoh_sample(A: np.ndarray, B: np.ndarray, T: float, delay_s: float = 0.0):
    """Exact zero-order-hold sample at period ``T`` [s] of ``x' = A x + B u(t - delay_s)``.

    With ``delay_s = d T + tau'`` (``0 <= tau' < T``) the held input reaches the plant as
    ``u[k-d-1]`` for the first ``tau'`` of each interval and ``u[k-d]`` for the rest, so
    ``x[k+1] = Phi x[k] + Gamma0 u[k-d] + Gamma1 u[k-d-1]`` with
    ``Gamma0 = int_0^{T-tau'} e^{A s} ds B`` and ``Gamma1 = e^{A (T-tau')} int_0^{tau'} e^{A s} ds B``
    (the modified z-transform; aliasing is included exactly). Returns ``(Phi, Gamma0, Gamma1, d,
    d_direct)``, ``d_direct`` the samples of delay of a direct feedthrough (``u(kT - delay_s)`` is
    ``u[k-d-1]`` when ``tau' > 0``).
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = B.shape
    d = int(math.floor(delay_s / T + 1e-9))
    tp = max(delay_s - d * T, 0.0)
    if tp < 1e-12 * T:
        tp = 0.0
    squarings = squarings_for(np.abs(np.hstack([A, B])).sum(axis=0).max() * T)

    def exp_int(t):  # (e^{A t}, int_0^t e^{A s} ds B): the one hold of this module
        P, G = hold_blocks(ca.DM(A), ca.DM(B), t, squarings)
        return np.eye(n) + np.asarray(P), np.asarray(G)

    Phi, _ = exp_int(T)
    P0, G0 = exp_int(T - tp)
    G1 = P0 @ exp_int(tp)[1] if tp > 0 else np.zeros_like(G0)
    return Phi, G0, G1, d, d + 1 if tp > 0 else d


def delay_line_state_space(Phi, Gamma0, Gamma1, C, D, d: int, d_direct: int | None = None):
    """Discrete ``(A, B, C, D)`` of ``x[k+1] = Phi x[k] + Gamma0 u[k-d] + Gamma1 u[k-d-1]``,
    ``y[k] = C x[k] + D u[k-d_direct]`` (`zoh_sample`; ``d_direct`` default ``d``), the past inputs
    u[k-1] ... u[k-d-1] as states."""
    n, m = Gamma0.shape
    nq = m * (d + 1)  # past inputs u[k-1] ... u[k-d-1]
    N = n + nq

    def past(j):  # (matrix on the state, matrix on u) giving u[k-j]
        if j == 0:
            return np.zeros((m, N)), np.eye(m)
        E = np.zeros((m, N))
        E[:, n + m * (j - 1): n + m * j] = np.eye(m)
        return E, np.zeros((m, m))

    Ad, Bd = np.zeros((N, N)), np.zeros((N, m))
    Ad[:n, :n] = Phi
    for G, j in ((Gamma0, d), (Gamma1, d + 1)):
        Ez, Eu = past(j)
        Ad[:n] += G @ Ez
        Bd[:n] += G @ Eu
    Bd[n:n + m] = np.eye(m)
    for j in range(1, d + 1):
        Ad[n + m * j: n + m * (j + 1), n + m * (j - 1): n + m * j] = np.eye(m)
    Ez, Eu = past(d if d_direct is None else d_direct)
    Cd = np.hstack([C, np.zeros((C.shape[0], nq))]) + D @ Ez
    return Ad, Bd, Cd, D @ Eu


def sampled_state_space(A, B, C, hold: float, delay_v: float = 0.0, delay_t: float = 0.0,
                        velocity_average: bool = True):
    """The discrete state space whose response is exactly `sampled_response`: ``(Ad, Bd, Cd, Dd, names)``.

    ``A`` (n, n), ``B`` (n, 2), ``C`` (2, n) with rows [V, T] (no feedthrough), as `sampled_response`
    takes them. The first n states are the continuous states at the sample instants,
    ``x[k+1] = Phi x[k] + Gamma u[k]``. Each row's delay ``delta = m h + beta`` (`response_parts`)
    is a line of ``m + 1`` scalar delay states fed by the state between two samples,
    ``c (e^{A s} x[k] + Gamma(s) u[k])`` with ``s = h - beta``: the row reads the line's last state.
    An encoder-differenced speed, ``(q(kh - delta) - q((k-1)h - delta))/h`` with q the integral of
    the speed, needs no integrator state (its pole at z = 1 would cancel against the difference):
    with the augmented exponential of `response_polynomials` the difference is
    ``p[j-1] + b u[j]``, ``p[j] = c_hat x[j] + g_hat u[j]``, so one state ``V.encoder`` holds
    ``p[k-1]`` and feeds the V row's delay line. ``names`` are those of the added states
    (``V.encoder``, ``V.delay1``..., ``T.delay1``...); the matrices use the same exponential
    as the fit (`hold_blocks`).
    """
    A, B, C = (np.asarray(x, float) for x in (A, B, C))
    n, nu = B.shape
    if not (isinstance(hold, (int, float)) and math.isfinite(hold) and hold > 0):
        raise ParameterError(f"hold = {hold!r} s; expected the sample period of the held inputs")
    for name, d in (("delay_v", delay_v), ("delay_t", delay_t)):
        if not (math.isfinite(d) and d >= 0):
            raise ParameterError(f"{name} = {d!r} s; expected a non-negative delay")
    scale = balancing(A)  # the exponentials in balanced coordinates, the result in the original ones
    Ab, Bb, Cb = (A * scale[None, :]) / scale[:, None], B / scale[:, None], C * scale[None, :]
    Aa = np.block([[Ab, np.zeros((n, 1))], [Cb[:1], np.zeros((1, 1))]])  # q' = V
    Ba = np.vstack([Bb, np.zeros((1, nu))])
    sq = squarings_for(np.abs(np.block([[Aa, Ba], [np.zeros((nu, n + 1 + nu))]])).sum(axis=0).max() * hold)

    def blocks(t):  # (e^{Aa t} - I, Gamma_a(t)) of the augmented model: its first n rows are the plant's
        P, G = hold_blocks(ca.DM(Aa), ca.DM(Ba), t, sq)
        return np.asarray(P), np.asarray(G)

    P_h, G_h = blocks(hold)
    Phi, Gamma = np.eye(n) + P_h[:n, :n], G_h[:n]
    rows = []  # (feed on x, feed on u, extra states before the line, names)
    for i, delta in enumerate((float(delay_v), float(delay_t))):
        m = math.floor(delta / hold)
        P_s, G_s = blocks(hold - (delta - m * hold))
        name = ("V", "T")[i]
        if i == 0 and velocity_average:
            alpha, beta = P_s[n, :n], G_s[n]  # v[j] = alpha x[j] + q[j] + beta u[j]
            c_hat = alpha @ P_h[:n, :n] + P_h[n, :n]  # q[j] - q[j-1] = P_h[n, :n] x[j-1] + G_h[n] u[j-1]
            g_hat = alpha @ Gamma + G_h[n] - beta
            rows.append((c_hat, g_hat, beta, m + 1, 1.0 / hold, name))
        else:
            c = Cb[i]
            rows.append((c @ (np.eye(n) + P_s[:n, :n]), c @ G_s[:n], None, m + 1, 1.0, name))
    N = n + sum(L + (b is not None) for _, _, b, L, _, _ in rows)
    Ad, Bd, Cd = np.zeros((N, N)), np.zeros((N, nu)), np.zeros((len(rows), N))
    Ad[:n, :n], Bd[:n] = Phi, Gamma
    names = []
    k = n
    for r, (fx, fu, b, L, gain, name) in enumerate(rows):
        if b is not None:  # V.encoder = p[k-1]; the line is fed by p[k-1] + b u[k]
            Ad[k, :n], Bd[k] = fx, fu
            names.append(f"{name}.encoder")
            Ad[k + 1, k], Bd[k + 1] = 1.0, b
            k += 1
        else:
            Ad[k, :n], Bd[k] = fx, fu
        for j in range(1, L):
            Ad[k + j, k + j - 1] = 1.0
        names += [f"{name}.delay{j}" for j in range(1, L + 1)]
        Cd[r, k + L - 1] = gain
        k += L
    Ad[:n, :n] = Ad[:n, :n] * (1 / scale)[None, :] * scale[:, None]  # back to the original coordinates
    Ad[:n, n:] = Ad[:n, n:] * scale[:, None]
    Ad[n:, :n] = Ad[n:, :n] / scale[None, :]
    Bd[:n] = Bd[:n] * scale[:, None]
    return Ad, Bd, Cd, np.zeros((len(rows), nu)), tuple(names)


def sampled_frequency_response(Phi, Gamma0, Gamma1, C, D, d: int, d_direct: int, T: float, w_rad_s) -> np.ndarray:
    """The response at ``z = e^{jwT}`` of the sampled plant of `zoh_sample` (shape (nf, outputs,
    inputs)): ``C (zI - Phi)^-1 (Gamma0 + Gamma1 z^-1) z^-d + D z^-d_direct``, without the delay
    line's states (`delay_line_state_space` has the same response)."""
    z = np.exp(1j * np.asarray(w_rad_s, float) * T)
    M = z[:, None, None] * np.eye(Phi.shape[0])[None] - Phi[None]
    X = np.linalg.solve(M, Gamma0[None] + Gamma1[None] / z[:, None, None])
    return (C[None] @ X) * (z ** -d)[:, None, None] + D[None] * (z ** -d_direct)[:, None, None]


def balancing(A: np.ndarray) -> np.ndarray:
    """Diagonal similarity scaling d (x = diag(d) x_b) that balances ``A``: the same response, better conditioned."""
    _, (scale, _) = scipy.linalg.matrix_balance(np.asarray(A, float), permute=False, separate=True)
    return np.asarray(scale, float)


def sampled_response(A, B, C, D, freqs_hz, hold: float, delay_v: float = 0.0, delay_t: float = 0.0,
                     velocity_average: bool = True) -> np.ndarray:
    """The exact sampled-data response (nf, 2, 2), rows [V, T], of a numeric continuous model.

    See `response_parts`; the state is balanced first and the squarings follow the matrix norm.
    """
    A, B, C, D = (np.asarray(x, float) for x in (A, B, C, D))
    if np.any(D != 0):
        raise ParameterError("the sampled-data response assumes outputs without direct feedthrough (D = 0)")
    if not (isinstance(hold, (int, float)) and math.isfinite(hold) and hold > 0):
        raise ParameterError(f"hold = {hold!r} s; expected the sample period of the held inputs")
    for name, d in (("delay_v", delay_v), ("delay_t", delay_t)):
        if not (math.isfinite(d) and d >= 0):
            raise ParameterError(f"{name} = {d!r} s; expected a non-negative delay")
    scale = balancing(A)
    Ab, Bb, Cb = (A * scale[None, :]) / scale[:, None], B / scale[:, None], C * scale[None, :]
    aug_norm = np.abs(np.block([[Ab, Bb], [np.zeros((2, len(A) + 2))]])).sum(axis=0).max() * hold
    sq = squarings_for(aug_norm + (np.abs(Cb[0]).sum() * hold if velocity_average else 0.0))
    omega0 = max(float(np.max(np.abs(np.linalg.eigvals(Ab)))), 1.0)
    re, im = response_parts(ca.DM(Ab), ca.DM(Bb), ca.DM(Cb), hold, delay_v, delay_t, freqs_hz, sq, omega0,
                            velocity_average)
    g = np.asarray(re) + 1j * np.asarray(im)  # (nf, 4), vec order
    return np.swapaxes(g.reshape(len(g), 2, 2), 1, 2)


def reference_response(A, B, C, freqs_hz, hold: float, delay_v: float = 0.0, delay_t: float = 0.0,
                       velocity_average: bool = True) -> np.ndarray:
    """The same response by scipy's expm and a complex solve per frequency: the independent check
    of `sampled_response` (tests only; slower, not differentiable)."""
    A, B, C = (np.asarray(x, float) for x in (A, B, C))
    n = len(A)
    if velocity_average:
        A = np.block([[A, np.zeros((n, 1))], [C[:1], np.zeros((1, 1))]])
        B = np.vstack([B, np.zeros((1, 2))])
        rows = [np.r_[np.zeros(n), 1.0], np.r_[C[1], 0.0]]
    else:
        rows = [C[0], C[1]]
    N = len(A)

    def blocks(s):
        E = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, N + 2))]]) * s)
        return E[:N, :N], E[:N, N:]

    Phi, Gam = blocks(hold)
    z = np.exp(2j * np.pi * np.asarray(freqs_hz, float) * hold)
    out = np.zeros((len(z), 2, 2), complex)
    for i, (row, delta) in enumerate(zip(rows, (delay_v, delay_t))):
        m = math.floor(delta / hold)
        Es, Gs = blocks(hold - (delta - m * hold))
        for k, zk in enumerate(z):
            X = np.linalg.solve(zk * np.eye(N) - Phi, Gam)
            g = (row @ Es @ X + row @ Gs) * zk ** (-(m + 1))
            if velocity_average and i == 0:
                g = g * (1 - 1 / zk) / hold
            out[k, i] = g
    return out
