"""Time-domain output-error fit of the same parameters over logged runs (single shooting).

Each run's measured inputs are replayed through the one model's fixed-step integrator
(`tapeid.model.Simulator.sample`, chained by ``mapaccum`` over the record and ``map``
over the runs), from an initial state estimated per run (stretch S, omega1, omega2 and the
effects' states; radii from the run, angles 0). The cost is the output error

    V = 1/2 sum_runs sum_k sum_o ((y_o,model[k] - y_o,meas[k]) / sigma_o)^2,    y = [V, T],

the negative log-likelihood for white Gaussian output noise of standard deviation sigma_o
(estimated from the residuals of a first pass unless given). IPOPT minimises it with exact
derivatives from CasADi: the gradient by reverse mode, the Gauss-Newton Hessian J^T J (the
Fisher information) by forward mode, all compiled to C. Standard errors come from J^T J at the
optimum, with the initial states as nuisance parameters.

An input delay tau = m dt + f dt enters the simulator as an integer shift m (the padding of the
held input) and the fraction f (differentiable); m is fixed during one solve and moved when f
ends at 0 or 1.
"""

from __future__ import annotations

__all__ = ["TimeDomainFit", "TimeRecords"]

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tapeid.errors import DatasetError, ParameterError, SolverError
from tapeid.frozen import readonly
from tapeid.ident._fit_frequency import OK_STATUSES, inverse_fisher, ipopt_print_level
from tapeid.ident._fit_result import TENSION_GAIN, FitResult, resolve_parameters, symbolic_parameters
from tapeid.model import STATE_NAMES, Effect, OperatingPoint, PlantParameters, Simulator, compiled, trim


@dataclass(frozen=True, eq=False)
class TimeRecords:
    """Runs for the time-domain fit: inputs u (R, N, 2) [V], outputs y (R, N, 2) [m/s, N],
    start radii (R, 2) [m] and the sample time [s]."""

    u: np.ndarray
    y: np.ndarray
    radii: np.ndarray
    sample_time: float

    def __post_init__(self):
        u, y, r = (np.asarray(a, dtype=float) for a in (self.u, self.y, self.radii))
        if u.ndim != 3 or u.shape[2] != 2 or y.shape != u.shape or r.shape != (u.shape[0], 2):
            raise DatasetError(f"time records: need u and y of shape (runs, samples, 2) and radii (runs, 2); "
                               f"got u {u.shape}, y {y.shape}, radii {r.shape}")
        if u.shape[1] < 10:
            raise DatasetError(f"time records: {u.shape[1]} samples per run; at least 10 are needed")
        for name, a in (("u", u), ("y", y), ("radii", r)):
            if not np.all(np.isfinite(a)):
                run, k = np.argwhere(~np.isfinite(a))[0][:2]
                raise DatasetError(f"time records: {name} holds NaN or inf (run {run}, sample {k})")
        if not (isinstance(self.sample_time, (int, float)) and math.isfinite(self.sample_time) and self.sample_time > 0):
            raise ParameterError(f"sample_time = {self.sample_time!r} s; expected a positive period")
        for a, v in (("u", u), ("y", y), ("radii", r)):
            object.__setattr__(self, a, readonly(v))
        object.__setattr__(self, "sample_time", float(self.sample_time))

    @classmethod
    def from_dataset(cls, dataset, kinds: Sequence[str] = ("noise_injection",)) -> TimeRecords:
        """Runs of the given kinds (equal length) of a `tapeid.data.Dataset`; y = [V (eq. 10), T]."""
        runs = [r for r in dataset.runs if r.kind in kinds]
        if not runs:
            raise DatasetError(f"{dataset.path}: no runs of kind {list(kinds)} for the time-domain fit")
        n = {r.n_samples for r in runs}
        if len(n) != 1:
            raise DatasetError(f"{dataset.path}: the runs differ in length ({sorted(n)} samples); the "
                               "time-domain fit needs equally long runs")
        eps = float(dataset.plant_table.get("thickness", 10e-6))
        return cls(np.stack([r.u for r in runs]),
                   np.stack([np.column_stack((r.tape_speed(eps), r.signals["T"])) for r in runs]),
                   np.array([[r.r1, r.r2] for r in runs]), 1.0 / dataset.sample_rate_hz)


class TimeDomainFit:
    """Output-error fit of parameters of `TransportModel(effects)` to time records.

    Parameters
    ----------
    parameters, effects, effect_params, bounds, start
        As `tapeid.ident.FrequencyDomainFit`.
    noise_std : (float, float), optional
        Output noise standard deviations (sigma_V [m/s], sigma_T [N]); default: estimated from
        the residuals of a first pass.
    substeps : int
        RK4 steps per sample.
    max_iter, tol : IPOPT settings.

    Each run starts from the trim at its first sample (its radii, logged speed and tension: a
    start-up starts at rest), and its initial stretch, velocities and effect states are fitted.
    The model's measurement delay (``measurement_delay``: the measured tension only) is refused:
    the shift of T against V is not part of this fit (`tapeid.ident._fit_logs` models it).

    Attributes (after `fit`)
    ------------------------
    params_, se_, cost_, status_, result_ as for the frequency-domain fit; ``noise_std_`` the
    sigmas used; ``x0_`` (R, n_free) the estimated initial states.
    """

    def __init__(self, parameters: Sequence[str] = ("K", "D", "tau"), effects: Sequence[Effect | str] = (),
                 effect_params: Mapping[str, float] | None = None, *, bounds: Mapping | None = None,
                 start: Mapping[str, float] | None = None, noise_std: tuple[float, float] | None = None,
                 substeps: int = 4, max_iter: int = 50, tol: float = 1e-6):
        self.parameters = tuple(parameters) if not isinstance(parameters, str) else parameters
        self.effects = tuple(effects)
        self.effect_params = dict(effect_params or {})
        self.bounds = dict(bounds or {})
        self.start = dict(start or {})
        self.noise_std = noise_std
        self.substeps = substeps
        self.max_iter, self.tol = max_iter, tol

    def fit(self, data, plant: PlantParameters, operating_point: OperatingPoint) -> TimeDomainFit:
        """Fit to ``data`` (`TimeRecords` or a `tapeid.data.Dataset`); returns self.

        ``operating_point`` gives the trim used as the start of every run's initial state.
        """
        rec = data if isinstance(data, TimeRecords) else TimeRecords.from_dataset(data)
        if not isinstance(plant, PlantParameters):
            raise ParameterError(f"plant must be a PlantParameters, got {type(plant).__name__}")
        operating_point.validated(plant)
        model, fitted, p0, gain0 = resolve_parameters(self.parameters, self.effects, plant, self.effect_params,
                                                      self.bounds, self.start)
        if model.output_delay_parameter is not None:
            raise ParameterError(f"the time-domain fit does not model '{model.output_delay_parameter}' (a delay of "
                                 "the measured tension only); fit it from the frequency response of noise-injection "
                                 "or multisine runs, or leave measurement_delay out of the structure")
        R, N, _ = rec.u.shape
        dt = rec.sample_time
        names = model.parameter_names
        n_th = len(fitted)
        sim = Simulator(model, dt, self.substeps, compile=False)
        x_trim, u_trim = trim(model, plant, operating_point, p0)
        free = [0, 3, 4] + list(range(len(STATE_NAMES), model.n_states))
        x_runs = np.array([start_state(model, plant, operating_point, p0, rec.radii[r], rec.y[r, 0, 0],
                                       rec.y[r, 0, 1])[free] for r in range(R)])
        x_scale = np.where(np.abs(x_trim[free]) > 1e-12, np.abs(x_trim[free]), 1.0)
        scales = np.array([q.scale for q in fitted])

        theta_s = ca.MX.sym("theta_s", n_th)
        x0_s = ca.MX.sym("x0_s", len(free), R)
        w = ca.vertcat(theta_s, ca.vec(x0_s))
        U_prev, U_now = ca.MX.sym("U_prev", 2, R * N), ca.MX.sym("U_now", 2, R * N)
        Y_meas, radii = ca.MX.sym("Y_meas", 2, R * N), ca.MX.sym("radii", 2, R)
        inv_sigma, m_dt = ca.MX.sym("inv_sigma", 2), ca.MX.sym("m_dt")
        par = ca.vertcat(ca.vec(U_prev), ca.vec(U_now), ca.vec(Y_meas), ca.vec(radii), inv_sigma, m_dt)
        theta = theta_s * ca.DM(scales)
        p, gain = symbolic_parameters(p0, gain0, fitted, names, theta, ca.MX)
        tau = p[names.index(model.input_delay_parameter)] if model.input_delay_parameter else ca.MX(0)
        frac = tau / dt - m_dt
        xs = x0_s * ca.repmat(ca.DM(x_scale), 1, R)
        rows = [xs[0, :], radii[0, :], radii[1, :], xs[1, :], xs[2, :], ca.MX.zeros(2, R)]
        if model.n_states > len(STATE_NAMES):
            rows.append(xs[3:, :])
        X0 = ca.vertcat(*rows)
        record = sim.record_function(N, R)
        _, Y = record(X0, U_prev, U_now, ca.repmat(p, 1, R), ca.repmat(frac, 1, R))
        Y = ca.vertcat(Y[0, :], gain * Y[1, :])
        e = ca.vec((Y - Y_meas) * ca.repmat(inv_sigma, 1, R * N))
        f = 0.5 * ca.sumsqr(e)
        tag = "tdfit_" + hashlib.sha1(repr((names, [q.key for q in fitted], list(p0), gain0, R, N, dt, self.substeps,
                                           list(x_scale), list(scales))).encode()).hexdigest()[:10]
        # Residual, gradient (reverse mode) and the Gauss-Newton Hessian J^T J (forward-mode
        # Jacobian), all compiled to C once per problem shape (cached on disk).
        resid = compiled(ca.Function(f"{tag}_e", [w, par], [e]), ("-O1",))
        jac = compiled(ca.Function(f"{tag}_j", [w, par], [ca.jacobian(e, w)]), ("-O1",))
        grad = compiled(ca.Function(f"{tag}_g", [w, par], [f, ca.gradient(f, w)]), ("-O1",))
        ws, ps = ca.MX.sym("w", w.shape[0]), ca.MX.sym("p", par.shape[0])
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
        J = jac(ws, ps)
        hess = ca.Function(f"{tag}_h", [ws, ps, lam_f, lam_g], [ca.triu(lam_f * (J.T @ J))])
        fs, gs = grad(ws, ps)
        grad_f = ca.Function(f"{tag}_gf", [ws, ps], [fs, gs])
        nlp = {"x": ws, "p": ps, "f": 0.5 * ca.sumsqr(resid(ws, ps))}
        opts = {"ipopt.print_level": ipopt_print_level(), "print_time": False, "ipopt.sb": "yes",
                "ipopt.max_iter": int(self.max_iter), "ipopt.tol": float(self.tol), "ipopt.acceptable_tol": 1e-3,
                "ipopt.acceptable_iter": 2,
                "ipopt.acceptable_obj_change_tol": 1e-10, "hess_lag": hess, "grad_f": grad_f, "no_nlp_grad": True,
                "calc_lam_p": False, "calc_lam_x": False}
        solver = ca.nlpsol(f"{tag}_nlp", "ipopt", nlp, opts)

        delay_i = next((i for i, q in enumerate(fitted) if q.is_delay), None)
        tau_now = model.input_delay(p0)
        w0 = np.concatenate([[q.start / q.scale for q in fitted], (x_runs / x_scale).ravel()])
        y_meas = rec.y
        if self.noise_std is not None:
            sig = np.asarray(self.noise_std, float)
            if sig.shape != (2,) or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
                raise ParameterError(f"noise_std = {self.noise_std!r}; expected two positive numbers (sigma_V m/s, sigma_T N)")
            passes = [sig]
        else:
            sig = np.maximum(np.std(y_meas - y_meas.mean(axis=1, keepdims=True), axis=(0, 1)), 1e-12)
            passes = [sig, None]
        statuses = []
        lbx = np.concatenate([[q.lower / q.scale for q in fitted], -np.inf * np.ones(len(w0) - n_th)])
        ubx = np.concatenate([[q.upper / q.scale for q in fitted], np.inf * np.ones(len(w0) - n_th)])
        for sig in passes:
            if sig is None:  # re-weight with the residual noise of the first pass
                e_opt = np.asarray(resid(w_opt, pvec)).ravel().reshape(R * N, 2) / inv  # noqa: F821 (bound by the first pass)
                sig = np.maximum(np.sqrt(np.mean(e_opt**2, axis=0)), 1e-12)
            inv = 1.0 / sig
            visited = set()
            for _ in range(4):  # move the integer part of the delay when the fraction hits 0 or 1
                m = int(math.floor(tau_now / dt + 1e-12))
                visited.add(m)
                pad = [np.concatenate([np.repeat(rec.u[r, :1], m + 1, axis=0), rec.u[r]]) for r in range(R)]
                up = np.hstack([pp[:N].T for pp in pad])
                un = np.hstack([pp[1:N + 1].T for pp in pad])
                pvec = np.concatenate([up.ravel("F"), un.ravel("F"), np.hstack([y.T for y in y_meas]).ravel("F"),
                                       rec.radii.T.ravel("F"), inv, [m]])
                if delay_i is not None:
                    q = fitted[delay_i]
                    lbx[delay_i] = max(q.lower, m * dt) / q.scale
                    ubx[delay_i] = min(q.upper, (m + 1) * dt) / q.scale
                    w0[delay_i] = min(max(w0[delay_i], lbx[delay_i]), ubx[delay_i])
                sol = solver(x0=w0, p=pvec, lbx=lbx, ubx=ubx)
                status = solver.stats()["return_status"]
                statuses.append(status)
                w_opt = np.asarray(sol["x"]).ravel()
                if status not in OK_STATUSES or not np.all(np.isfinite(w_opt)):
                    raise SolverError(f"IPOPT failed in the time-domain fit of {[q.name for q in fitted]}", status)
                w0 = w_opt.copy()
                if delay_i is None:
                    break
                q = fitted[delay_i]
                tau_opt = w_opt[delay_i] * q.scale
                at_low = tau_opt <= m * dt + 1e-9 * dt and m * dt > q.lower
                at_high = tau_opt >= (m + 1) * dt - 1e-9 * dt and (m + 1) * dt < q.upper
                if not (at_low or at_high) or (m + (1 if at_high else -1)) in visited:
                    break
                tau_now = tau_opt + (0.5 * dt if at_high else -0.5 * dt)
                w0[delay_i] = tau_now / q.scale
        cost = float(sol["f"])
        Jn = np.asarray(jac(w_opt, pvec))
        Jn = Jn / np.concatenate([scales, np.tile(x_scale, R)])[None, :]
        cov_full = inverse_fisher(Jn.T @ Jn)
        cov = cov_full[:n_th, :n_th]
        theta_v = w_opt[:n_th] * scales
        nominal = {q.key: float(v) for q, v in zip(fitted, theta_v) if "." not in q.key and q.key != TENSION_GAIN}
        pf = p0.copy()
        g_fit = gain0
        for q, v in zip(fitted, theta_v):
            if q.key == TENSION_GAIN:
                g_fit = float(v)
            else:
                pf[names.index(q.key)] = v
        self.result_ = FitResult(tuple(q.name for q in fitted), theta_v, np.sqrt(np.diag(cov)),
                                 tuple(q.unit for q in fitted), cov, cost, 2 * R * N - len(w_opt), status,
                                 plant.with_values(**nominal) if nominal else plant,
                                 {n: float(v) for n, v in zip(names, pf) if "." in n},
                                 tuple(e.name for e in model.effects), g_fit, operating_point, "time")
        self.params_ = self.result_.params
        self.se_ = self.result_.standard_errors
        self.cost_ = cost
        self.status_ = status
        self.noise_std_ = tuple(float(s) for s in sig)
        self.x0_ = w_opt[n_th:].reshape(R, len(free)) * x_scale
        self.statuses_ = tuple(statuses)
        #: (residual function (w, data) -> weighted errors, data vector, start w, lower, upper bounds of w,
        #: scales of the fitted parameters [unit per scaled unit])
        #: of the last solve, e.g. for a finite-difference baseline on the same cost.
        self.problem_ = (resid, pvec, np.concatenate([[q.start / q.scale for q in fitted], (x_runs / x_scale).ravel()]),
                         lbx.copy(), ubx.copy(), scales)
        return self


def start_state(model, plant: PlantParameters, operating_point: OperatingPoint, p0, radii, speed: float,
                tension: float) -> np.ndarray:
    """The trim at a record's first sample (its radii [m], logged speed [m/s] and tension [N]): the
    start of its initial state (a start-up begins at rest, a steady run at speed); the operating
    point's trim where the logged tension is implausibly low or the model cannot hold that state."""
    tension = tension if tension > 0.05 * operating_point.tension else operating_point.tension
    try:
        return trim(model, plant, OperatingPoint(float(radii[0]), float(radii[1]), float(speed), tension), p0)[0]
    except SolverError:
        return trim(model, plant, operating_point, p0)[0]
