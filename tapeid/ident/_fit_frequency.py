"""Frequency-domain maximum-likelihood fit of the CasADi model's linearisation to a measured FRF.

The model is the one `TransportModel(effects)`; its linearisation is written as a symbolic
function of the fitted parameters theta: the trim unknowns z = [S, u1, u2, effect states] (as in
`tapeid.model.trim`) are decision variables of the NLP with the trim conditions
(T = T0, d omega_i/dt = 0, steady effect states) as equality constraints, so the operating-point
state follows theta exactly (e.g. S = T0/K). With A(theta, z), B, C, D the exact CasADi Jacobians
of ``model.ode``/``model.output``,

    G(j w; theta) = g_T (C (j w I - A)^-1 B + D) exp(-j w tau)      (paper eqs. (12)-(16) + delay)

is evaluated with real and imaginary parts carried separately (CasADi has no complex type), for
all frequencies at once. Rather than a real 2n x 2n solve per frequency, the transfer matrix is
written as C adj(sI - A) B / det(sI - A) with the polynomial coefficients from the
Faddeev-LeVerrier recursion on the balanced, frequency-scaled A (once per evaluation, independent
of frequency); each frequency then costs a few multiply-adds with the numeric powers (j w)^m.
That is 6x fewer operations than the per-frequency symbolic solve (66k against 368k for 204
lines) and 15x faster to build; it agrees with `LinearModel.response` to ~1e-9
relative (tested). States that influence neither the outputs nor other states (the reel angles)
are dropped structurally. For sampled data with held inputs (``hold``) the model is the exact
sampled-data response of `tapeid.model._sampled` (the fitting engine's).

Cost (frequency-domain ML for circular complex Gaussian errors of known covariance
Cov_k = Cov(vec G_k)): ``V = sum_k r_k^H Cov_k^-1 r_k``, r_k = vec(G_meas - G_model) (column
stacked, as `FrequencyResponse.covariance`). With the whitened real residual eps_k = Q_k [Re r;
Im r], Q_k^T Q_k = Sigma_k^-1, Sigma_k = 1/2 [[Re C, -Im C], [Im C, Re C]]: V = ||eps||^2 / 2,
the negative log-likelihood. The Fisher information is F = J^T J with J = d eps/d theta (total
derivative, through the trim: dz/dtheta = -g_z^-1 g_theta), exact from CasADi; the standard errors
are sqrt(diag F^-1) at the estimate, and F^-1 at the truth is the Cramer-Rao bound.

IPOPT (``ca.nlpsol``) with exact Hessian, parameters scaled by their start values, bounds, and a
grid of starts for the input delay (the cost is multimodal in tau: every 1/f of phase).
"""

from __future__ import annotations

__all__ = [
    "FrequencyDomainFit",
    "OK_STATUSES",
    "inverse_fisher",
    "whitening",
]

import math
import os
from collections.abc import Mapping, Sequence

import casadi as ca
import numpy as np

from tapeid.errors import ParameterError, SolverError
from tapeid.ident._fit_result import TENSION_GAIN, FitResult, resolve_parameters, symbolic_parameters
from tapeid.model import STATE_NAMES, Effect, OperatingPoint, PlantParameters, balancing, response_parts, squarings_for, trim

#: Points of the grid on which the cost is screened for starting values of the input delay.
DELAY_GRID = 41
OK_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def ipopt_print_level() -> int:
    """IPOPT's print level: 0, or 5 when the environment sets ``TAPEID_IPOPT_DEBUG`` (for diagnosis)."""
    return 5 if os.environ.get("TAPEID_IPOPT_DEBUG") else 0


def whitening(covariance: np.ndarray) -> np.ndarray:
    """Q_k (nf, 2m, 2m) with Q^T Q = Sigma^-1, Sigma the real covariance of [Re r; Im r].

    ``covariance`` is Cov(vec G) (nf, m, m), Hermitian positive definite (circular errors).
    """
    c = np.asarray(covariance, dtype=complex)
    if c.ndim != 3 or c.shape[1] != c.shape[2]:
        raise ParameterError(f"covariance must have shape (nf, m, m), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ParameterError("covariance holds NaN or infinite entries")
    sig = 0.5 * np.block([[c.real, -c.imag], [c.imag, c.real]])
    sig = 0.5 * (sig + np.swapaxes(sig, 1, 2))
    try:
        L = np.linalg.cholesky(sig)  # Sigma = L L^T -> Sigma^-1 = L^-T L^-1, Q = L^-1
    except np.linalg.LinAlgError:
        ev = np.linalg.eigvalsh(sig)
        bad = np.flatnonzero(ev.min(axis=1) <= 0)
        raise ParameterError(f"the FRF covariance is not positive definite at frequency index(es) "
                             f"{bad[:10].tolist()}; expected Cov(vec G) > 0 at every frequency") from None
    eye = np.broadcast_to(np.eye(sig.shape[1]), sig.shape)
    return np.linalg.solve(L, eye)


def _rational(A, B, C, D, w):
    """Real and imaginary parts of numerator (nf, 4) and denominator (nf, 1) of C (sI-A)^-1 B + D at s = j w.

    Faddeev-LeVerrier: det(sI - A) = sum_k c_k s^k and adj(sI - A) = sum_k M_k s^(n-k), so that
    G(s) = (C adj(sI - A) B + D det(sI - A)) / det(sI - A); the frequency enters only through
    the numeric powers (j w)^m. Columns in vec(G) order (input-major).
    """
    n = A.shape[0]
    M = ca.SX.eye(n)
    c = [None] * (n + 1)
    c[n] = ca.SX(1)
    N = [None] * n
    for k in range(1, n + 1):
        N[n - k] = ca.vec(C @ M @ B).T  # coefficient of s^(n-k)
        AM = A @ M
        c[n - k] = -ca.trace(AM) / k
        M = AM + c[n - k] * ca.SX.eye(n)
    Nc = ca.vertcat(*N) + ca.vertcat(*c[:n]) @ ca.vec(D).T
    Nc = ca.vertcat(Nc, ca.vec(D).T)  # s^n term
    cc = ca.vertcat(*c)
    m = np.arange(n + 1)
    wm = np.asarray(w)[:, None] ** m[None, :]
    Pr = ca.DM(np.where(m % 2 == 0, (-1.0) ** (m // 2), 0.0) * wm)
    Pi = ca.DM(np.where(m % 2 == 1, (-1.0) ** ((m - 1) // 2), 0.0) * wm)
    return Pr @ Nc, Pi @ Nc, Pr @ cc, Pi @ cc


def _stack(g: np.ndarray) -> np.ndarray:
    """[Re vec G; Im vec G] (nf, 2m), vec column-stacked (input-major)."""
    v = np.swapaxes(g, 1, 2).reshape(len(g), -1)
    return np.concatenate([v.real, v.imag], axis=1)


class _Problem:
    """The symbolic FD-ML problem for one model, fitted set, plant, operating point and frequency grid."""

    def __init__(self, model, fitted, p0, gain0, plant: PlantParameters, op: OperatingPoint, freqs_hz,
                 max_iter: int, tol: float, hold: float | None = None, velocity_average: bool = True):
        self.model, self.fitted, self.p0, self.gain0 = model, fitted, p0, gain0
        self.freqs = np.asarray(freqs_hz, float)
        nf = len(self.freqs)
        n_theta = len(fitted)
        names = model.parameter_names
        theta_s = ca.SX.sym("theta_s", n_theta)
        theta = ca.vertcat(*[theta_s[i] * q.scale for i, q in enumerate(fitted)])
        p, gain = symbolic_parameters(p0, gain0, fitted, names, theta, ca.SX)
        # Trim unknowns, as tapeid.model.trim, scaled by the start trim.
        x_trim, u_trim = trim(model, plant, op, p0)
        z_nom = np.concatenate([[x_trim[0]], u_trim, x_trim[len(STATE_NAMES):]])
        self.z_scale = np.where(np.abs(z_nom) > 1e-12, np.abs(z_nom), 1.0)
        self.z_start = z_nom / self.z_scale
        z_s = ca.SX.sym("z_s", len(z_nom))
        z = z_s * ca.DM(self.z_scale)
        w1, w2 = op.speed / op.r1, op.speed / op.r2  # eq. (10) with no stretch rate
        x = ca.vertcat(z[0], op.r1, op.r2, w1, w2, 0.0, 0.0, z[3:])
        u = z[1:3]
        xs, us = ca.SX.sym("x", model.n_states), ca.SX.sym("u", 2)
        fx, yx = model.ode(xs, us, p), model.output(xs, us, p)
        jac = ca.Function("fdml_lin", [xs, us, theta_s], [ca.jacobian(fx, xs), ca.jacobian(fx, us),
                                                     ca.jacobian(yx, xs), ca.jacobian(yx, us)])
        keep = self._structural_states(jac)
        A, B, C, D = jac(x, u, theta_s)
        A, B, C = A[keep, keep], B[keep, :], C[:, keep]
        xdot = model.ode(x, u, p)
        g = ca.vertcat(model.tension(x, u, p) - op.tension, xdot[3], xdot[4], xdot[len(STATE_NAMES):])
        self.g_scale = 1.0 / max(op.tension, 1e-6)
        g = g * self.g_scale
        tau = p[names.index(model.input_delay_parameter)] if model.input_delay_parameter else ca.SX(0)
        # Balance the (numeric, start-value) realisation: a fixed similarity transform, which
        # leaves G unchanged and keeps the polynomial coefficients below well scaled.
        w_start = np.concatenate([[q.start / q.scale for q in fitted], self.z_start])
        A_num = np.asarray(ca.Function("fdml_a0", [theta_s, z_s], [A])(w_start[:n_theta], w_start[n_theta:]))
        bal = balancing(A_num)
        omega0 = max(float(np.max(np.abs(np.linalg.eigvals(A_num)))), 1.0)
        T, Tinv = ca.DM(np.diag(bal)), ca.DM(np.diag(1.0 / bal))
        if hold:
            # the exact sampled-data response of held inputs (tapeid.model._sampled), its squarings
            # for 16x the start's norm (a fitted lag or stiffness may move that far)
            Ab, Bb, Cb = Tinv @ A @ T, Tinv @ B, C @ T
            B_num = np.asarray(ca.Function("fdml_b0", [theta_s, z_s], [Bb])(w_start[:n_theta], w_start[n_theta:]))
            Ab_num = np.diag(1 / bal) @ A_num @ np.diag(bal)
            norm = 16 * np.abs(np.hstack([Ab_num, B_num])).sum(axis=0).max() * hold
            Gr, Gi = response_parts(Ab, Bb, Cb, hold, tau, tau, self.freqs, squarings_for(norm),
                                    min(omega0, 2.0 / hold), velocity_average)
        else:
            As, Bs, Cs = Tinv @ A @ T / omega0, Tinv @ B / omega0, C @ T
            num_r, num_i, den_r, den_i = _rational(As, Bs, Cs, D, 2 * np.pi * self.freqs / omega0)
            # G = num/den (complex division), times exp(-j w tau)
            mag = den_r**2 + den_i**2
            Gr = (num_r * den_r + num_i * den_i) / mag
            Gi = (num_i * den_r - num_r * den_i) / mag
            wvec = ca.DM(2 * np.pi * self.freqs)
            c, s = ca.cos(wvec * tau), ca.sin(wvec * tau)
            Gr, Gi = Gr * c + Gi * s, Gi * c - Gr * s
        row_gain = ca.horzcat(1, gain, 1, gain)  # vec order: u1->V, u1->T, u2->V, u2->T
        Gr = Gr * ca.repmat(row_gain, nf, 1)
        Gi = Gi * ca.repmat(row_gain, nf, 1)
        model_ri = ca.horzcat(Gr, Gi).T  # (8, nf)
        GMm = ca.SX.sym("GM", 8, nf)
        QMm = ca.SX.sym("QM", 64, nf)
        e = GMm - model_ri
        rows = [sum(QMm[8 * i + j, :] * e[j, :] for j in range(8)) for i in range(8)]
        eps_all = ca.vec(ca.vertcat(*rows))  # eps_k = Q_k e_k, stacked frequency-major
        data = ca.vertcat(ca.vec(GMm), ca.vec(QMm))
        w = ca.vertcat(theta_s, z_s)
        self.n_theta = n_theta
        self.nz = len(z_nom)
        self.n_res = 8 * nf
        self.residual = ca.Function("fdml_eps", [w, data], [eps_all])
        self.jacobians = ca.Function("fdml_jac", [w, data], [ca.jacobian(eps_all, theta_s), ca.jacobian(eps_all, z_s),
                                                            ca.jacobian(g, theta_s), ca.jacobian(g, z_s)])
        self.constraint = ca.Function("trim_g", [w], [g])
        self.constraint_jac = ca.Function("trim_g_z", [w], [ca.jacobian(g, z_s)])
        cost = ca.Function("fdml_cost", [w, data], [0.5 * ca.sumsqr(eps_all)])
        self.cost_grid = cost.map("fdml_cost_grid", "serial", DELAY_GRID, [1], [])  # data not mapped
        nlp = {"x": w, "p": data, "f": 0.5 * ca.sumsqr(eps_all), "g": g}
        # Gauss-Newton Hessian of the cost (J^T J, the Fisher information) plus the exact
        # curvature of the trim constraints.
        lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.shape[0])
        J = ca.jacobian(eps_all, w)
        H = lam_f * (J.T @ J) + ca.hessian(ca.dot(lam_g, g), w)[0]
        hess = ca.Function("fdml_hess", [w, data, lam_f, lam_g], [ca.triu(H)])
        opts = {"hess_lag": hess, "ipopt.print_level": ipopt_print_level(), "print_time": False, "ipopt.sb": "yes",
                "ipopt.max_iter": int(max_iter), "ipopt.tol": float(tol), "ipopt.mu_strategy": "adaptive",
                "ipopt.acceptable_tol": 1e-6, "ipopt.acceptable_iter": 5}
        self.solver = ca.nlpsol("fdml", "ipopt", nlp, opts)
        self.lbx = np.concatenate([[q.lower / q.scale for q in fitted], -np.inf * np.ones(self.nz)])
        self.ubx = np.concatenate([[q.upper / q.scale for q in fitted], np.inf * np.ones(self.nz)])

    def _structural_states(self, jac) -> list[int]:
        """Indices of states that reach the outputs (drop e.g. the reel angles)."""
        sp_a, _, sp_c, _ = (jac.sparsity_out(i) for i in range(4))
        a = np.array(ca.DM(sp_a, 1)) != 0
        c = np.array(ca.DM(sp_c, 1)) != 0
        keep = set(np.flatnonzero(c.any(axis=0)).tolist())
        changed = True
        while changed:  # states feeding a kept state are kept
            changed = False
            for j in range(a.shape[1]):
                if j not in keep and a[sorted(keep), j].any():
                    keep.add(j)
                    changed = True
        return sorted(keep)

    def data_vector(self, g_meas: np.ndarray, covariance: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """NLP parameters: [Re; Im] vec G_meas per frequency, then Q_k row-major per frequency.

        ``q`` is `whitening(covariance)` when already computed.
        """
        q = whitening(covariance) if q is None else q
        return np.concatenate([_stack(g_meas).T.ravel(order="F"), q.reshape(len(q), 64).T.ravel(order="F")])

    def starts(self, data: np.ndarray, delay_starts: Sequence[float] | None, n_best: int = 2) -> list[np.ndarray]:
        """Start points: the given starts, and for the input delay the best local minima of the cost on a grid.

        ``delay_starts=None`` screens ``DELAY_GRID`` points across the delay's bounds (one mapped
        cost evaluation) and keeps the ``n_best`` lowest local minima; a sequence uses those delays.
        """
        base = np.array([q.start / q.scale for q in self.fitted])
        out = [base]
        for i, q in enumerate(self.fitted):
            if not q.is_delay:
                continue
            if delay_starts is None:
                grid = np.linspace(q.lower, q.upper, DELAY_GRID)
                th = np.repeat(base[:, None], DELAY_GRID, axis=1)
                th[i] = grid / q.scale
                wz = np.vstack([th, np.repeat(self.z_start[:, None], DELAY_GRID, axis=1)])
                cost = np.asarray(self.cost_grid(wz, data)).ravel()
                is_min = np.r_[True, cost[1:] < cost[:-1]] & np.r_[cost[:-1] < cost[1:], True]
                order = np.argsort(cost[is_min])
                # the lowest local minima, leaving out those far worse than the best (factor 2)
                cands = [v for v, c in zip(grid[is_min][order][:n_best], cost[is_min][order][:n_best])
                         if c <= 2.0 * cost[is_min][order][0]]
            else:
                cands = [min(max(d, q.lower), q.upper) for d in delay_starts]
            for v in cands:
                if not any(abs(o[i] * q.scale - v) < 1e-9 for o in out):
                    s = base.copy()
                    s[i] = v / q.scale
                    out.append(s)
        return out

    def solve(self, data: np.ndarray, theta_start: np.ndarray):
        w0 = np.concatenate([theta_start, self.z_start])
        sol = self.solver(x0=w0, p=data, lbx=self.lbx, ubx=self.ubx, lbg=0.0, ubg=0.0)
        status = self.solver.stats()["return_status"]
        return np.asarray(sol["x"]).ravel(), float(sol["f"]), status

    def trim_at(self, theta_s: np.ndarray) -> np.ndarray:
        """z_s solving the trim at theta (Newton on the constraint, from the start trim)."""
        z = self.z_start.copy()
        for _ in range(50):
            w = np.concatenate([theta_s, z])
            g = np.asarray(self.constraint(w)).ravel()
            if np.max(np.abs(g)) < 1e-13:
                break
            z = z - np.linalg.solve(np.asarray(self.constraint_jac(w)), g)
        return z

    def fisher(self, w: np.ndarray, data: np.ndarray) -> np.ndarray:
        """F = J^T J in physical units, J = d eps/d theta through the trim (implicit function)."""
        e_t, e_z, g_t, g_z = (np.asarray(m) for m in self.jacobians(w, data))
        J = e_t - e_z @ np.linalg.solve(g_z, g_t)
        J = J / np.array([q.scale for q in self.fitted])[None, :]
        return J.T @ J


def inverse_fisher(F: np.ndarray) -> np.ndarray:
    """F^-1, with an infinite variance on unidentifiable directions (never a NaN)."""
    d = np.sqrt(np.maximum(np.diag(F), 1e-300))
    Fn = F / np.outer(d, d)
    if not np.all(np.isfinite(Fn)) or np.linalg.cond(Fn) > 1e12:
        cov = np.linalg.pinv(Fn, rcond=1e-12) / np.outer(d, d)
        bad = np.linalg.svd(Fn)[1] < 1e-12 * np.linalg.svd(Fn)[1].max()
        if bad.any():
            cov = np.where(np.eye(len(F), dtype=bool), np.inf, cov)  # unidentifiable: infinite se
        return cov
    return np.linalg.inv(Fn) / np.outer(d, d)


class FrequencyDomainFit:
    """Frequency-domain ML fit of parameters of `TransportModel(effects)` to a `FrequencyResponse`.

    Parameters
    ----------
    parameters : sequence of str
        Names to fit: nominal ones (``K`` [N/m], ``D`` [N s/m], ``beta``, ``Kt``, ``J_m``...),
        ``tau`` (= ``transport_delay.tau`` [s]), ``Kt_ratio`` (= ``torque_mismatch.ratio``),
        ``sensor_lag`` (= ``sensor_lag.tau``), ``amplifier_lag``, ``T_gain`` (tension-sensor gain)
        or any ``"effect.param"``. An effect a name needs is added to the model.
    effects : sequence of str or Effect
        Effects of the model besides those the names imply.
    effect_params : mapping, optional
        Fixed values of effect parameters (``"effect.param"``) and starts of fitted ones.
    bounds, start : mapping, optional
        Per fitted name ``(lower, upper)`` and start value (defaults: the plant value, bounds a
        factor 10 either side; effect parameters: the effect's default and range).
    delay_starts : sequence of float, optional
        Starts [s] of the input delay (the cost is multimodal in tau). Default: screen the cost
        on a grid across the delay's bounds and start from its ``n_delay_starts`` lowest local
        minima (besides the start value).
    fmin, fmax : float
        Frequency band used [Hz].
    hold : float or None
        Sample period [s] of the zero-order hold of the inputs (default 2 ms, the paper's 500 Hz
        controller; pass ``1/sample_rate_hz`` of the dataset). The model is then the exact
        sampled-data response of the held inputs (`tapeid.model._sampled`), so that tau is the
        plant's own delay. None fits the continuous model (for an FRF computed from a continuous
        model).
    velocity_average : bool
        With ``hold``: the measured velocities are encoder angles differenced over one sample
        (the paper's section II-A and the dataset format's ``omega``), i.e. the mean of omega
        over the previous sample, so the V rows carry the hold's average once more (another
        half-sample delay). False for velocities sampled instantaneously.
    max_iter, tol : int, float
        IPOPT settings.

    Attributes
    ----------
    params_, se_ : dict
        After `fit`: estimates and standard errors by name.
    cost_ : float
        After `fit`: sum_k r_k^H Cov_k^-1 r_k at the optimum.
    status_ : str
        After `fit`: IPOPT's status.
    result_ : FitResult
        After `fit`: the fitted model.
    starts_ : list of (start values, cost or None, status)
        After `fit`: every start tried.

    Raises
    ------
    ParameterError
        A ``hold`` that is not a positive period, ``aliases`` outside [0, 50]; at `fit`, an unknown
        parameter name, a band without lines, an FRF that is not 2x2.

    Examples
    --------
    K and D of the bare model from its measured response on 30-60 Hz (the tension resonance),
    with the dataset's own hold and operating point:

    >>> from tapeid.data import load_dataset
    >>> from tapeid.ident import OK_STATUSES, FrequencyDomainFit, estimate_frf, operating_point_of
    >>> ds = load_dataset("datasets/nominal-noise")
    >>> fit = FrequencyDomainFit(["K", "D"], fmin=30.0, fmax=60.0, hold=1 / ds.sample_rate_hz)
    >>> fit = fit.fit(estimate_frf(ds), ds.plant, operating_point_of(ds))
    >>> fit.status_ in OK_STATUSES, round(fit.params_["K"]), round(fit.params_["D"], 2)  # IPOPT converged
    (True, 2011, 2.0)
    >>> round(2 * fit.cost_ / fit.result_.dof, 1)  # 2V/nu: the model explains the data to their noise
    1.0
    """

    def __init__(self, parameters: Sequence[str] = ("K", "D", "tau"), effects: Sequence[Effect | str] = (),
                 effect_params: Mapping[str, float] | None = None, *, bounds: Mapping | None = None,
                 start: Mapping[str, float] | None = None, delay_starts: Sequence[float] | None = None, n_delay_starts: int = 2,
                 fmin: float = 0.0, fmax: float = math.inf, hold: float | None = 0.002,
                 velocity_average: bool = True, max_iter: int = 200,
                 tol: float = 1e-8):
        self.parameters = tuple(parameters) if not isinstance(parameters, str) else parameters
        self.effects = tuple(effects)
        self.effect_params = dict(effect_params or {})
        self.bounds = dict(bounds or {})
        self.start = dict(start or {})
        self.delay_starts = None if delay_starts is None else tuple(delay_starts)
        self.n_delay_starts = n_delay_starts
        self.fmin, self.fmax = fmin, fmax
        if hold is not None and not (isinstance(hold, (int, float)) and math.isfinite(hold) and hold > 0):
            raise ParameterError(f"hold = {hold!r} s; expected the sample period of the held inputs or None")
        self.hold = hold
        self.velocity_average = bool(velocity_average)
        self.max_iter, self.tol = max_iter, tol
        self._cache: tuple | None = None

    # ------------------------------------------------------------------ set-up
    def problem(self, freqs_hz, plant: PlantParameters, operating_point: OperatingPoint) -> _Problem:
        """The (cached) symbolic problem on this frequency grid."""
        if not isinstance(plant, PlantParameters):
            raise ParameterError(f"plant must be a PlantParameters, got {type(plant).__name__}")
        if not isinstance(operating_point, OperatingPoint):
            raise ParameterError(f"operating_point must be an OperatingPoint, got {type(operating_point).__name__}")
        operating_point.validated(plant)
        freqs = np.asarray(freqs_hz, dtype=float)
        if freqs.ndim != 1 or len(freqs) == 0 or not np.all(np.isfinite(freqs)) or np.any(freqs <= 0):
            raise ParameterError(f"frequencies must be a non-empty 1-D array of positive Hz, got shape {freqs.shape}")
        key = (freqs.tobytes(), plant, operating_point)
        if self._cache is None or self._cache[0] != key:
            model, fitted, p0, gain0 = resolve_parameters(self.parameters, self.effects, plant, self.effect_params,
                                                          self.bounds, self.start)
            if len(freqs) * 8 <= len(fitted):
                raise ParameterError(f"{len(freqs)} frequencies cannot determine {len(fitted)} parameters")
            self._cache = (key, _Problem(model, fitted, p0, gain0, plant, operating_point, freqs,
                                         self.max_iter, self.tol, self.hold, self.velocity_average))
        return self._cache[1]

    def _select(self, frf):
        for attr in ("freqs_hz", "response", "covariance"):
            if not hasattr(frf, attr):
                raise ParameterError(f"frf must be a FrequencyResponse (missing '{attr}')")
        f = np.asarray(frf.freqs_hz)
        keep = (f >= self.fmin) & (f <= self.fmax)
        if not keep.any():
            raise ParameterError(f"no frequencies of the FRF lie in [fmin, fmax] = [{self.fmin}, {self.fmax}] Hz "
                                 f"(it covers {f.min():g}..{f.max():g} Hz)")
        g, c = np.asarray(frf.response)[keep], np.asarray(frf.covariance)[keep]
        if g.shape[1:] != (2, 2) or c.shape[1:] != (4, 4):
            raise ParameterError(f"expected a 2x2 response [V, T] x [u1, u2] with 4x4 covariance, got {g.shape[1:]} "
                                 f"and {c.shape[1:]}")
        if not np.all(np.isfinite(g)):
            raise ParameterError("the FRF response holds NaN or infinite values")
        return f[keep], g, c

    # ------------------------------------------------------------------ fit
    def fit(self, frf, plant: PlantParameters, operating_point: OperatingPoint) -> FrequencyDomainFit:
        """Fit to ``frf`` about ``operating_point``.

        Parameters
        ----------
        frf : FrequencyResponse
            The measured 2x2 response with its covariance.
        plant : PlantParameters
            The plant whose unfitted values are held and whose fitted values are the starts.
        operating_point : OperatingPoint
            Radii, speed and tension of the linearisation.

        Returns
        -------
        FrequencyDomainFit
            self, with ``params_``, ``se_``, ``cost_``, ``status_``, ``result_`` and ``starts_`` set.

        Raises
        ------
        ParameterError
            No line of ``frf`` in [fmin, fmax], an FRF that is not 2x2, a covariance that is not
            positive definite.
        SolverError
            When IPOPT fails from every start (the message carries the statuses).
        """
        freqs, g, c = self._select(frf)
        q = whitening(c)  # refuses a covariance that is not positive definite before any build
        prob = self.problem(freqs, plant, operating_point)
        data = prob.data_vector(g, c, q)
        best, starts = None, []
        for th0 in prob.starts(data, self.delay_starts, self.n_delay_starts):
            w, f, status = prob.solve(data, th0)
            ok = status in OK_STATUSES and np.all(np.isfinite(w)) and math.isfinite(f)
            starts.append((tuple(th0 * [q.scale for q in prob.fitted]), f if ok else None, status))
            if ok and (best is None or f < best[1]):
                best = (w, f, status)
        if best is None:
            raise SolverError(f"IPOPT failed to fit {[q.name for q in prob.fitted]} from all {len(starts)} starts "
                              f"(statuses {sorted({s for _, _, s in starts})})", starts[-1][2])
        w, f, status = best
        self.starts_ = starts
        self.result_ = self._result(prob, w, data, f, status, plant, operating_point)
        self.params_ = self.result_.params
        self.se_ = self.result_.standard_errors
        self.cost_ = self.result_.cost
        self.status_ = status
        return self

    def _result(self, prob: _Problem, w, data, cost, status, plant, op) -> FitResult:
        theta = w[:prob.n_theta] * np.array([q.scale for q in prob.fitted])
        # IPOPT may end a hair outside a bound (its bound_relax_factor); the estimate is on the bound.
        theta = np.clip(theta, [q.lower for q in prob.fitted], [q.upper for q in prob.fitted])
        cov = inverse_fisher(prob.fisher(w, data))
        se = np.sqrt(np.diag(cov))
        nominal = {q.key: float(v) for q, v in zip(prob.fitted, theta) if "." not in q.key and q.key != TENSION_GAIN}
        fitted_plant = plant.with_values(**nominal) if nominal else plant
        p = prob.p0.copy()
        gain = prob.gain0
        for q, v in zip(prob.fitted, theta):
            if q.key == TENSION_GAIN:
                gain = float(v)
            else:
                p[prob.model.parameter_names.index(q.key)] = v
        effect_params = {n: float(v) for n, v in zip(prob.model.parameter_names, p) if "." in n}
        return FitResult(tuple(q.name for q in prob.fitted), theta, se, tuple(q.unit for q in prob.fitted), cov,
                         float(cost), prob.n_res - prob.n_theta, status, fitted_plant, effect_params,
                         tuple(e.name for e in prob.model.effects), gain, op, "frequency", self.hold,
                         bool(self.hold) and self.velocity_average)

    # ------------------------------------------------------------------ Cramer-Rao
    def fisher_information(self, freqs_hz, covariance, plant: PlantParameters, operating_point: OperatingPoint,
                           values: Mapping[str, float] | None = None) -> np.ndarray:
        """Fisher information (n, n) [1/unit_i unit_j] of the experiment at parameter ``values``.

        ``covariance`` (nf, 4, 4) is the known Cov(vec G) of the experiment; ``values`` by fitted
        name (default: the start values, i.e. the plant/effect values given). Its inverse is the
        Cramer-Rao lower bound on the covariance of any unbiased estimate.
        """
        prob = self.problem(freqs_hz, plant, operating_point)
        values = dict(values or {})
        th = np.array([values.get(q.name, values.get(q.key, q.start)) / q.scale for q in prob.fitted])
        z = prob.trim_at(th)
        data = prob.data_vector(np.zeros((len(prob.freqs), 2, 2), complex), covariance)
        return prob.fisher(np.concatenate([th, z]), data)

    def cramer_rao_bound(self, freqs_hz, covariance, plant, operating_point, values=None) -> np.ndarray:
        """The Cramer-Rao lower bound F^-1 (n, n) at ``values`` (see `fisher_information`)."""
        return inverse_fisher(self.fisher_information(freqs_hz, covariance, plant, operating_point, values))
