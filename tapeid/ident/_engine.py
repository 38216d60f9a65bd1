"""The fitting engine: one compiled frequency-domain ML problem that serves every structure.

Every structure the frequency response can express is a subset of one model: the paper's physics
with every library effect whose own parameters the response sees (`engine_effects`: the input and
measurement delays, the torque-constant ratio, the amplifier and sensor lags, the tension-sensor
gain), plus the Table II parameters. The slots, their neutral values, fit bounds, scales and units
are the effects' own (`tapeid.model.EffectParameter`), read from the registry when a problem is
built. A structure fits some of these slots and holds the others at their neutral values (delays
0, ratio 1, gain 1, lags `LAG_NEUTRAL`, the plant's own values), so one CasADi/IPOPT problem — built once per frequency
grid and sample period and kept in a process-wide cache — answers every trial of the structure
selection, for every dataset on that grid: the data, their covariance, the operating point, the
fixed plant values and the scales are parameters of the NLP, and a held slot is a variable with
equal bounds (IPOPT makes it a parameter).

A nested trial therefore starts exactly at its parent's optimum (the new slot at its neutral
value has the parent's cost), and IPOPT is told not to push that start off its bounds.

The model is the exact sampled-data response (`tapeid.model._sampled`): held inputs, the delays
placed exactly, encoder-differenced speeds. The cost is the frequency-domain ML cost
``V = sum_k r_k^H Cov_k^-1 r_k`` (``whitening``), the trim of the operating point is a set of
equality constraints (z = [S, u1, u2, effect states] are decision variables, so the operating
point's state follows the parameters exactly, e.g. S = T0/K), and the Gauss-Newton Hessian J^T J
is the Fisher information; `EngineProblem.fisher` gives it through the trim (implicit function),
and `inverse_fisher` the covariance. IPOPT is set up by `tapeid.model.ipopt_solver` (the options
every solve shares, and a Ctrl-C that stops the command).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import casadi as ca
import numpy as np

from tapeid.errors import ParameterError
from tapeid.model import (
    FREQUENCY_RESPONSE,
    LAG_NEUTRAL,
    OK_STATUSES,
    PARAMETER_SPECS,
    STATE_NAMES,
    OperatingPoint,
    PlantModel,
    PlantParameters,
    TransportModel,
    balancing,
    delay_parameter,
    interruptible,
    ipopt_solver,
    make_effects,
    output_reaching_states,
    parameter_of,
    parameters_seen_by,
    response_on_grid,
    response_polynomials,
    squarings_for,
    trim,
)

#: The Table II parameters the response fits (the first slots of the parameter vector).
NOMINAL_SLOTS: tuple[str, ...] = ("K", "D", "beta", "Kt", "J_m")
#: Fitted Table II values may move this factor either side of the dataset's value.
NOMINAL_RANGE = 10.0
#: Plant values that are never fitted by the response (they enter as NLP parameters).
FIXED_PLANT: tuple[str, ...] = ("thickness", "density", "width", "r_inner")
#: The Table II slots a fit frees only when it is asked for them by name (the structure selection
#: fits K and D and the effects): the problem's Jacobians and Hessian leave them out, and a solve
#: that frees one uses a second set of functions with them, built on first use.
NAMED_ONLY: tuple[str, ...] = ("beta", "Kt", "J_m")


def engine_slots() -> tuple[str, ...]:
    """The slots of the parameter vector, in order: the Table II values, then every effect
    parameter the frequency response sees as a parameter of its own (registry order)."""
    return NOMINAL_SLOTS + parameters_seen_by(FREQUENCY_RESPONSE)


def engine_effects() -> tuple[str, ...]:
    """The engine's effects: those with a slot (air entrainment is the spring constant K)."""
    return tuple(dict.fromkeys(s.partition(".")[0] for s in engine_slots() if "." in s))


#: The registry's tables at import (the engine itself reads the registry when it is built).
ENGINE_EFFECTS: tuple[str, ...] = engine_effects()
SLOTS: tuple[str, ...] = engine_slots()
#: Neutral values of the effect slots (a structure without the effect holds them there).
NEUTRAL: Mapping[str, float] = MappingProxyType({s: parameter_of(s)[1].neutral for s in SLOTS if "." in s})
#: Fit bounds of the effect slots (`EffectParameter.fit_bounds`).
EFFECT_BOUNDS: Mapping[str, tuple[float, float]] = MappingProxyType({
    s: parameter_of(s)[1].fit_bounds for s in SLOTS if "." in s})
#: Scales of the effect slots (typical magnitudes) for the scaled decision variables.
EFFECT_SCALES: Mapping[str, float] = MappingProxyType({s: parameter_of(s)[1].typical for s in SLOTS if "." in s})


def slot_unit(slot: str) -> str:
    return parameter_of(slot)[1].unit if "." in slot else PARAMETER_SPECS[slot].unit


#: Units of the slots.
UNITS: Mapping[str, str] = MappingProxyType({s: slot_unit(s) for s in SLOTS})
#: IPOPT's iteration limit per solve.
MAX_ITERATIONS = 150
#: The engine's solves run the Ctrl-C check (CasADi's iteration callback) at every this many
#: IPOPT iterations (~12 ms each), not at each one: the check costs a gradient evaluation.
CALLBACK_STEP = 8
#: Points of the grid on which the cost is screened for the starts of a multimodal slot.
SCREEN_POINTS = 41


def whitening(covariance: np.ndarray) -> np.ndarray:
    """Q_k (nf, 2m, 2m) with Q^T Q = Sigma^-1, Sigma the real covariance of [Re r; Im r].

    ``covariance`` is Cov(vec G) (nf, m, m), Hermitian positive definite (circular errors):
    Sigma = 1/2 [[Re C, -Im C], [Im C, Re C]], so that the whitened residual eps = Q [Re r; Im r]
    gives r^H C^-1 r = ||eps||^2 / 2, the frequency-domain ML cost.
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


def _stack(g: np.ndarray) -> np.ndarray:
    """[Re vec G; Im vec G] (nf, 2m), vec column-stacked (input-major)."""
    v = np.swapaxes(g, 1, 2).reshape(len(g), -1)
    return np.concatenate([v.real, v.imag], axis=1)


def slot_bounds(slot: str, plant: PlantParameters) -> tuple[float, float]:
    """Fit bounds of ``slot`` for a dataset with this plant table."""
    if "." in slot:
        return parameter_of(slot)[1].fit_bounds
    v, spec = getattr(plant, slot), PARAMETER_SPECS[slot]
    return max(v / NOMINAL_RANGE, spec.lower), min(v * NOMINAL_RANGE, spec.upper)


def neutral_value(slot: str, plant: PlantParameters) -> float:
    """The value a structure without ``slot`` holds it at."""
    return float(parameter_of(slot)[1].neutral) if "." in slot else float(getattr(plant, slot))


def slot_scale(slot: str, plant: PlantParameters) -> float:
    return parameter_of(slot)[1].typical if "." in slot else float(getattr(plant, slot))


def slot_reference(slot: str, plant: PlantParameters) -> float:
    """A value of ``slot`` with its effect present but small (`EffectParameter.reference`: a lag at
    its typical 2 ms, not at its neutral 1 us), at which the problem is balanced and trimmed."""
    return parameter_of(slot)[1].reference if "." in slot else float(getattr(plant, slot))


@dataclass(frozen=True)
class Solution:
    """One solve of the engine problem: slot values, the trim, cost, IPOPT status and iterations."""

    theta: np.ndarray
    z: np.ndarray
    cost: float
    status: str
    iterations: int
    free: tuple[str, ...]
    #: the slots of ``theta`` (the problem's `EngineProblem.slots`)
    slots: tuple[str, ...] = SLOTS

    @property
    def ok(self) -> bool:
        return self.status in OK_STATUSES and math.isfinite(self.cost) and bool(np.all(np.isfinite(self.theta)))

    def value(self, slot: str) -> float:
        return float(self.theta[self.slots.index(slot)])


class EngineProblem:
    """The compiled problem on one frequency grid and sample period (see the module).

    Build it through `engine_problem` (cached); `data` packs a dataset's FRF, covariance, plant
    and operating point into the NLP's parameters, `solve` fits a set of free slots.
    """

    def __init__(self, freqs_hz: np.ndarray, hold: float, velocity_average: bool,
                 plant_ref: PlantParameters, op_ref: OperatingPoint):
        self.freqs = np.asarray(freqs_hz, float)
        self.hold, self.velocity_average = float(hold), bool(velocity_average)
        nf = len(self.freqs)
        #: the slots of this problem and its effects, from the registry as it is now
        self.slots = slots = engine_slots()
        self.effects = engine_effects()
        model = TransportModel(make_effects(self.effects))
        self.model = model
        names = model.parameter_names
        n = len(slots)
        theta_s = ca.SX.sym("theta_s", n)
        theta_scale = ca.SX.sym("theta_scale", n)
        theta = theta_s * theta_scale
        fixed = ca.SX.sym("fixed_plant", len(FIXED_PLANT))
        opv = ca.SX.sym("op", 4)  # r1, r2, speed, tension
        by_name = {s: theta[i] for i, s in enumerate(slots)}
        by_name.update({s: fixed[i] for i, s in enumerate(FIXED_PLANT)})
        # an engine effect's parameters the response does not see (a sensor's offset) are held at
        # their neutral values
        by_name.update({k: ca.SX(self._held(k)) for k in names if k not in by_name})
        p = ca.vertcat(*[by_name[k] for k in names])
        n_extra = model.n_states - len(STATE_NAMES)
        self.nz = 3 + n_extra
        z_s, z_scale = ca.SX.sym("z_s", self.nz), ca.SX.sym("z_scale", self.nz)
        z = z_s * z_scale
        r1, r2, V0, T0 = (opv[i] for i in range(4))
        x = ca.vertcat(z[0], r1, r2, V0 / r1, V0 / r2, 0.0, 0.0, z[3:])
        u = z[1:3]
        xs, us, ps = ca.SX.sym("x", model.n_states), ca.SX.sym("u", 2), ca.SX.sym("p", len(names))
        jac = ca.Function("engine_lin", [xs, us, ps], [ca.jacobian(model.ode(xs, us, ps), xs),
                                                      ca.jacobian(model.ode(xs, us, ps), us),
                                                      ca.jacobian(model.output(xs, us, ps), xs)])
        A, B, C = jac(x, u, p)
        # the reel angles reach no output: the same states as PlantModel.response, from the structure
        sp_a = (np.array(ca.DM(jac.sparsity_out(0), 1)) != 0).astype(float)
        sp_c = (np.array(ca.DM(jac.sparsity_out(2), 1)) != 0).astype(float)
        keep = output_reaching_states(sp_a, sp_c)
        A, B, C = A[keep, keep], B[keep, :], C[:, keep]
        xdot = model.ode(x, u, p)
        # the trim holds the measured tension (the reading the loop holds; `tapeid.model.trim`)
        g = ca.vertcat(model.reading(x, u, p) - T0, xdot[3], xdot[4], xdot[len(STATE_NAMES):]) / T0
        # A fixed similarity (balancing at the reference plant) and the squarings for the largest
        # norm the bounds allow (a lag at its shortest fitted time constant, its neutral 1 us):
        # numbers chosen once per build.
        ref = self._reference(plant_ref, op_ref)
        A_num = np.asarray(ca.Function("a_ref", [theta_s, theta_scale, fixed, opv, z_s, z_scale], [A])(*ref))
        d = balancing(A_num)
        Ab = ca.mtimes(ca.mtimes(ca.diag(ca.DM(1.0 / d)), A), ca.diag(ca.DM(d)))
        Bb = ca.mtimes(ca.diag(ca.DM(1.0 / d)), B)
        Cb = ca.mtimes(C, ca.diag(ca.DM(d)))
        Ab_num = np.diag(1 / d) @ A_num @ np.diag(d)
        B_num = np.asarray(ca.Function("b_ref", [theta_s, theta_scale, fixed, opv, z_s, z_scale], [Bb])(*ref))
        fastest = min([parameter_of(s)[1].fit_bounds[0] for s in slots if "." in s and parameter_of(s)[1].unit == "s"
                       and parameter_of(s)[1].fit_bounds[0] > 0] or [LAG_NEUTRAL])
        norm = (np.abs(np.hstack([Ab_num, B_num])).sum(axis=0).max() + 1.0 / fastest) * self.hold
        self.squarings = squarings_for(norm)
        omega0 = min(max(float(np.max(np.abs(np.linalg.eigvals(Ab_num)))), 1.0), 2.0 / self.hold)
        tau_u, tau_m = by_name[delay_parameter("input")], by_name[delay_parameter("output")]
        # Two levels, as CasADi's sysid example: the frequency-independent polynomials of the
        # response (SX, small: the exponentials and Faddeev-LeVerrier of one state matrix) in one
        # Function, and their evaluation on the grid, the residual and the cost in MX on whole
        # columns. The derivatives of the grid level are a few dozen vectorised nodes; those of
        # the polynomials the SX Function's own (a Jacobian of the whole SX chain per line cost
        # seconds to form).
        polys = response_polynomials(Ab, Bb, Cb, self.hold, tau_u, tau_u + tau_m, self.squarings, omega0,
                                     self.velocity_average)
        w_sx = ca.vertcat(theta_s, z_s)
        small_sx = ca.vertcat(theta_scale, fixed, opv, z_scale)
        poly_fn = ca.Function("engine_polynomials", [w_sx, small_sx], [*polys])
        trim_fn = ca.Function("engine_trim", [w_sx, small_sx], [g])
        self.n_theta = n
        nw = w_sx.shape[0]
        self.n_data = 72 * nf
        # w as runs of symbols, so that the derivatives can be taken with respect to the slots the
        # selection frees (`w_fitted`) and not the `NAMED_ONLY` ones
        named = np.zeros(nw, bool)
        named[[slots.index(s) for s in NAMED_ONLY if s in slots]] = True
        edges = [0] + [i for i in range(1, nw) if named[i] != named[i - 1]] + [nw]
        self._runs = [(a, b, bool(named[a])) for a, b in zip(edges[:-1], edges[1:])]
        parts = [ca.MX.sym(f"w_{a}", b - a) for a, b, _ in self._runs]
        w = ca.vertcat(*parts)
        w_fitted = ca.vertcat(*[q for q, (_, _, is_named) in zip(parts, self._runs) if not is_named])
        self.named_only = tuple(s for s in slots if named[slots.index(s)])
        par = ca.MX.sym("par", self.n_data + small_sx.shape[0])  # [vec GM; each Q_k by columns; scales, plant, op, z scales]
        small = par[self.n_data:]
        freqs, hold, velocity_average = self.freqs, self.hold, self.velocity_average
        # Q = blockdiag(Q_k): column 8k+j holds Q_k[:, j] (`data` packs each Q_k by columns)
        whitening_sparsity = ca.diagcat(*[ca.Sparsity.dense(8, 8)] * nf)

        def grid(den, num_v, num_t, m_v, m_t, par):
            """The model's response on the grid (8, nf) and the whitened residual from the polynomials."""
            re, im = response_on_grid(den, num_v, num_t, m_v, m_t, freqs, hold, hold * omega0, velocity_average)
            model_ri = ca.horzcat(re, im).T  # (8, nf)
            # eps_k = Q_k e_k, frequency-major: one product with the block-diagonal whitening
            # (a node per derivative direction, not one per entry of Q_k)
            Q = ca.sparsity_cast(par[8 * nf:self.n_data], whitening_sparsity)
            return model_ri, ca.mtimes(Q, par[:8 * nf] - ca.vec(model_ri))

        model_ri, eps = grid(*poly_fn(w, small), par)
        # The derivatives by the chain rule through the polynomials (`_functions`):
        # the polynomials' Jacobian is the SX Function's own, the grid level's forward sweep takes
        # its columns as seeds.
        shapes = [polys[0].shape, polys[1].shape, polys[2].shape]
        cut = np.cumsum([0] + [a * b for a, b in shapes])
        P, m_sym = ca.MX.sym("polys", int(cut[-1])), ca.MX.sym("shifts", 2)
        parts_p = [ca.reshape(P[cut[i]:cut[i + 1]], *shapes[i]) for i in range(3)]
        par_g = ca.MX.sym("par_g", par.shape[0])
        ri_g, eps_g = grid(*parts_p, m_sym[0], m_sym[1], par_g)
        self._grid = (P, m_sym, par_g, ri_g, eps_g)
        self._poly_sx = (w_sx, small_sx, ca.vertcat(*[ca.vec(q) for q in polys[:3]]), ca.vertcat(polys[3], polys[4]))
        g = trim_fn(w, small)
        self.n_res = 8 * nf
        self.residual = ca.Function("engine_eps", [w, par], [eps])
        Gw = ca.jacobian(g, w)
        self.constraint = ca.Function("engine_g", [w, par], [g])
        self.constraint_jac = ca.Function("engine_g_z", [w, par], [Gw[:, n:]])
        cost = ca.Function("engine_cost", [w, par], [0.5 * ca.sumsqr(eps)])
        self.cost = cost
        self.cost_grid = cost.map("engine_cost_grid", "serial", SCREEN_POINTS, [1], [])
        self.response = ca.Function("engine_response", [w, par], [model_ri])
        lam_sx = ca.SX.sym("lam_g", g.shape[0])
        con_hess = ca.Function("engine_con_hess", [w_sx, small_sx, lam_sx],
                               [ca.hessian(ca.dot(lam_sx, trim_fn(w_sx, small_sx)), w_sx)[0]])
        self._symbols = (w, w_fitted, par, small, eps, g, Gw, model_ri, con_hess)
        # The derivatives with respect to the fitted slots only (the NAMED_ONLY columns zero): the
        # polynomials' Jacobian takes one column per slot, the grid's sweep one direction, and three
        # of paper-fig4's fourteen were never used (the Hessian 8.6 -> 7.0 ms an iteration).
        self.jacobians, self.response_jacobians, self.solver = self._functions(w_fitted)
        self._with_named: tuple | None = None
        self._lock = threading.Lock()

    def _widen(self, jac: ca.MX) -> ca.MX:
        """A Jacobian with respect to the fitted slots (and z) as one with respect to w: zero
        columns at the `NAMED_ONLY` slots."""
        cols, k = [], 0
        for a, b, is_named in self._runs:
            cols.append(ca.MX(jac.shape[0], b - a) if is_named else jac[:, k:k + b - a])
            k += 0 if is_named else b - a
        return ca.horzcat(*cols)

    def _functions(self, wrt: ca.MX) -> tuple:
        """The Jacobians of the residual and of the response, and the IPOPT solver, with their
        derivatives taken with respect to ``wrt`` (all of w, or the fitted slots and z)."""
        w, w_fitted, par, small, eps, g, Gw, model_ri, con_hess = self._symbols
        n = self.n_theta
        widen = self._widen if wrt is w_fitted else (lambda jac: jac)
        # d eps/d w = d eps/d polys . d polys/d w: the polynomials' Jacobian with respect to the
        # columns of ``wrt`` from their SX Function (609k operations for 17 columns, against 1.3M for
        # the 17 forward directions CasADi's MX Jacobian would push through it), the grid level's
        # forward sweep seeded with its columns
        w_sx, small_sx, p_vec, shifts = self._poly_sx
        cols = [i for a, b, is_named in self._runs if wrt is w or not is_named for i in range(a, b)]
        tag = "fitted" if wrt is w_fitted else "all"
        poly_jac = ca.Function(f"engine_polynomials_jac_{tag}", [w_sx, small_sx],
                               [p_vec, shifts, ca.jacobian(p_vec, w_sx[cols])])
        P, m_sym, par_g, ri_g, eps_g = self._grid
        V = ca.MX.sym("V", P.shape[0], len(cols))
        fwd_eps = ca.Function(f"engine_grid_jac_{tag}", [P, m_sym, par_g, V], [ca.jtimes(eps_g, P, V)])
        fwd_ri = ca.Function(f"engine_grid_response_jac_{tag}", [P, m_sym, par_g, V],
                             [ca.jtimes(ca.vec(ri_g), P, V)])
        pv, sh, dp = poly_jac(w, small)
        Jw = widen(fwd_eps(pv, sh, par, dp))
        jacobians = ca.Function("engine_jac", [w, par], [Jw[:, :n], Jw[:, n:], Gw[:, :n], Gw[:, n:]])
        # the model's response and its Jacobian (line-major rows) and the trim's: data-independent
        response_jacobians = ca.Function("engine_response_jac", [w, par], [
            model_ri, widen(fwd_ri(pv, sh, par, dp)), Gw[:, :n], Gw[:, n:]])
        # the Gauss-Newton Hessian J^T J (the Fisher information) plus the trim's exact curvature
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
        Jd = ca.densify(Jw)
        Hm = lam_f * ca.mtimes(Jd.T, Jd) + con_hess(w, small, lam_g)
        hess = ca.Function("engine_hess", [w, par, lam_f, lam_g], [ca.triu(Hm)])
        solver = ipopt_solver("engine", {"x": w, "p": par, "f": 0.5 * ca.sumsqr(eps), "g": g}, {
            # a fit from a warm start settles in < 100 iterations; beyond, IPOPT is cycling
            # between the lobes of a delay's cost (a wrong structure far from the data):
            # that trial is failed either way, and retried from other starts
            "max_iter": MAX_ITERATIONS, "tol": 1e-8, "acceptable_tol": 1e-3,
            # a selection needs the cost to ~1e-9 relative, not the gradient to 1e-8: stop
            # once the cost has settled at an acceptable point
            "acceptable_iter": 2, "acceptable_obj_change_tol": 1e-10,
            "mu_strategy": "adaptive",
            # keep a warm start where it is: a nested trial starts at its parent's optimum
            "bound_push": 1e-10, "bound_frac": 1e-10, "mu_init": 1e-6,
            "warm_start_init_point": "yes", "warm_start_bound_push": 1e-10,
            "warm_start_bound_frac": 1e-10, "warm_start_mult_bound_push": 1e-10}, hess_lag=hess,
            # CasADi's iteration callback (the Ctrl-C check, `tapeid.model.ipopt_solver`) evaluates
            # the cost's gradient once more at each iterate it runs at (paper-fig4: 457 gradients
            # for 194 iterations, 262 without it); every CALLBACK_STEP-th iteration: the same
            # iterates, a Ctrl-C within CALLBACK_STEP iterations (~0.1 s)
            iteration_callback_step=CALLBACK_STEP)
        return jacobians, response_jacobians, solver

    def functions_for(self, free: Sequence[str]) -> tuple:
        """(jacobians, response_jacobians, solver) for a fit of ``free``: those of the fitted slots,
        or, when ``free`` holds a `NAMED_ONLY` slot, those of all of w (built on its first use)."""
        if not set(free) & set(self.named_only):
            return self.jacobians, self.response_jacobians, self.solver
        if self._with_named is None:
            # seconds of CasADi calls that look for no signal: in a thread, so that Ctrl-C stops it
            self._with_named = interruptible(lambda: self._functions(self._symbols[0]))
        return self._with_named

    @staticmethod
    def _held(key: str) -> float:
        q = parameter_of(key)[1]
        return float(q.neutral if q.neutral is not None else q.default)

    def reference_values(self, plant: PlantParameters) -> dict[str, float]:
        """Every effect parameter of the problem's model at its reference value (`slot_reference`;
        a parameter without a slot at its neutral one)."""
        return {k: (slot_reference(k, plant) if k in self.slots else self._held(k))
                for k in self.model.parameter_names if "." in k}

    def _reference(self, plant: PlantParameters, op: OperatingPoint):
        theta = np.array([slot_reference(s, plant) for s in self.slots])
        scales = np.array([slot_scale(s, plant) for s in self.slots])
        z = np.ones(3 + self.model.n_states - len(STATE_NAMES))
        fixed = np.array([getattr(plant, k) for k in FIXED_PLANT])
        opv = np.array([op.r1, op.r2, op.speed, op.tension])
        return theta / scales, scales, fixed, opv, z, z * op.tension / plant.K

    # ------------------------------------------------------------------ data
    def data(self, g_meas: np.ndarray, covariance: np.ndarray, plant: PlantParameters,
             op: OperatingPoint) -> ProblemData:
        """The NLP parameters for one FRF (nf, 2, 2) with covariance (nf, 4, 4) of a dataset."""
        if len(g_meas) != len(self.freqs):
            raise ParameterError(f"the FRF has {len(g_meas)} lines; this problem was built for {len(self.freqs)}")
        q = whitening(covariance)
        scales = np.array([slot_scale(s, plant) for s in self.slots])
        fixed = np.array([getattr(plant, k) for k in FIXED_PLANT])
        opv = np.array([op.r1, op.r2, op.speed, op.tension])
        model = self.model
        p0 = model.parameter_vector(plant, self.reference_values(plant))
        x0, u0 = trim(model, plant, op, p0)
        z_nom = np.concatenate([[x0[0]], u0, x0[len(STATE_NAMES):]])
        z_scale = np.where(np.abs(z_nom) > 1e-12, np.abs(z_nom), 1.0)
        head = np.concatenate([_stack(g_meas).T.ravel(order="F"), np.transpose(q, (0, 2, 1)).ravel()])
        return ProblemData(np.concatenate([head, scales, fixed, opv, z_scale]), scales, z_nom / z_scale, plant, op,
                           _stack(g_meas), q)

    def with_response(self, data: ProblemData, g_meas: np.ndarray, covariance: np.ndarray) -> ProblemData:
        """``data`` with another FRF and covariance on the same grid (the same dataset's runs)."""
        q = whitening(covariance)
        head = np.concatenate([_stack(g_meas).T.ravel(order="F"), np.transpose(q, (0, 2, 1)).ravel()])
        return ProblemData(np.concatenate([head, data.vector[len(head):]]), data.scales, data.z_start, data.plant,
                           data.op, _stack(g_meas), q)

    # ------------------------------------------------------------------ solving
    def solve(self, data: ProblemData, start: Mapping[str, float], free: Sequence[str],
              z_start: np.ndarray | None = None) -> Solution:
        """Fit the ``free`` slots from ``start`` (every slot's value; held slots stay there)."""
        plant = data.plant
        theta0 = np.array([float(start.get(s, neutral_value(s, plant))) for s in self.slots])
        lbx = theta0.copy()
        ubx = theta0.copy()
        for s in free:
            i = self.slots.index(s)
            lo, hi = slot_bounds(s, plant)
            lbx[i], ubx[i] = lo, hi
            theta0[i] = min(max(theta0[i], lo), hi)
        zs = data.z_start if z_start is None else z_start
        w0 = np.concatenate([theta0 / data.scales, zs])
        lb = np.concatenate([lbx / data.scales, -np.inf * np.ones(self.nz)])
        ub = np.concatenate([ubx / data.scales, np.inf * np.ones(self.nz)])
        with self._lock:  # one solver object; IPOPT's state is not shared between threads
            solver = self.functions_for(free)[2]
            sol = solver(x0=w0, p=data.vector, lbx=lb, ubx=ub, lbg=0.0, ubg=0.0)
            stats = solver.stats()
        wv = np.asarray(sol["x"]).ravel()
        theta = np.clip(wv[:self.n_theta] * data.scales, lbx, ubx)
        return Solution(theta, wv[self.n_theta:], float(sol["f"]), str(stats["return_status"]),
                        int(stats.get("iter_count", -1)), tuple(free), self.slots)

    def cost_at(self, data: ProblemData, start: Mapping[str, float], z_start: np.ndarray | None = None) -> float:
        """The cost V at ``start`` (every slot's value; a missing one at its neutral value) with the
        trim states ``z_start`` (default the dataset's nominal trim), as `solve` would start."""
        theta = np.array([float(start.get(s, neutral_value(s, data.plant))) for s in self.slots])
        zs = data.z_start if z_start is None else z_start
        cost = float(self.cost(np.concatenate([theta / data.scales, zs]), data.vector))
        return cost if math.isfinite(cost) else math.inf

    def screen(self, data: ProblemData, base: Solution, slot: str, n_best: int = 2,
               below: float = math.inf) -> list[float]:
        """The lowest local minima of the cost along ``slot`` (others at ``base``): starts of a
        multimodal slot (a delay's phase wraps every 1/f). Only minima whose cost is below
        ``below`` are returned (a start that cannot beat a known solution is not worth a solve)."""
        lo, hi = slot_bounds(slot, data.plant)
        if "." not in slot:  # a Table II value (the spring K): its bounds are a factor either side
            grid = np.geomspace(lo, hi, SCREEN_POINTS)
        else:
            grid = np.linspace(lo, hi, SCREEN_POINTS)
        i = self.slots.index(slot)
        th = np.repeat((base.theta / data.scales)[:, None], SCREEN_POINTS, axis=1)
        th[i] = grid / data.scales[i]
        zs = np.repeat(base.z[:, None], SCREEN_POINTS, axis=1)
        cost = np.asarray(self.cost_grid(np.vstack([th, zs]), data.vector)).ravel()
        cost = np.where(np.isfinite(cost), cost, np.inf)
        is_min = np.r_[True, cost[1:] < cost[:-1]] & np.r_[cost[:-1] < cost[1:], True]
        order = np.argsort(cost[is_min])
        return [float(v) for v, c in zip(grid[is_min][order][:n_best], cost[is_min][order][:n_best]) if c < below]

    def fisher(self, sol: Solution, data: ProblemData) -> np.ndarray:
        """F = J^T J of the free slots in physical units, J = d eps/d theta through the trim."""
        w = np.concatenate([sol.theta / data.scales, sol.z])
        e_t, e_z, g_t, g_z = (np.asarray(m) for m in self.functions_for(sol.free)[0](w, data.vector))
        J = e_t - e_z @ np.linalg.solve(g_z, g_t)
        idx = [self.slots.index(s) for s in sol.free]
        J = J[:, idx] / data.scales[idx][None, :]
        return J.T @ J

    def jackknife_estimates(self, sol: Solution, data: ProblemData,
                            replicates: Sequence[ProblemData]) -> np.ndarray:
        """(M, n_free): the free slots after one Gauss-Newton step from ``sol`` on each replicate.

        From the optimum on all runs, one step on the data without one run is the delete-one
        jackknife's estimate to second order in the perturbation (the run's share is 1/M). The
        model's response and its Jacobian do not depend on the data: they are evaluated once, and
        each replicate only whitens its own residual (numpy).
        """
        w = np.concatenate([sol.theta / data.scales, sol.z])
        model_ri, dmodel, g_t, g_z = (np.asarray(m) for m in self.functions_for(sol.free)[1](w, data.vector))
        nf, nw = len(self.freqs), len(w)
        dmodel = dmodel.reshape(nf, 8, nw)  # d [Re; Im] vec G_model / d w per line
        d_theta = dmodel[:, :, :self.n_theta] - dmodel[:, :, self.n_theta:] @ np.linalg.solve(g_z, g_t)
        idx = [self.slots.index(s) for s in sol.free]
        d_theta = d_theta[:, :, idx]
        out = []
        for rep in replicates:
            e = rep.g_stack - model_ri.T  # (nf, 8)
            eps = np.einsum("kij,kj->ki", rep.q, e).ravel()
            J = -np.einsum("kij,kjw->kiw", rep.q, d_theta).reshape(8 * nf, len(idx))
            step = np.linalg.lstsq(J, -eps, rcond=None)[0]
            out.append(sol.theta[idx] + step * data.scales[idx])
        return np.asarray(out)

    def model_response(self, sol: Solution, data: ProblemData) -> np.ndarray:
        """The fitted model's sampled response (nf, 2, 2) on the grid, as the cost saw it."""
        w = np.concatenate([sol.theta / data.scales, sol.z])
        ri = np.asarray(self.response(w, data.vector))  # (8, nf)
        v = ri[:4].T + 1j * ri[4:].T
        return np.swapaxes(v.reshape(len(v), 2, 2), 1, 2)


@dataclass(frozen=True, eq=False)
class ProblemData:
    """A dataset's FRF, covariance, plant and operating point, packed for `EngineProblem`."""

    vector: np.ndarray
    scales: np.ndarray
    z_start: np.ndarray
    plant: PlantParameters
    op: OperatingPoint
    g_stack: np.ndarray  # (nf, 8) [Re; Im] vec G_meas
    q: np.ndarray  # (nf, 8, 8) whitening, Q^T Q = Sigma^-1


_CACHE: dict[tuple, EngineProblem] = {}
_CACHE_LOCK = threading.Lock()


def engine_problem(freqs_hz, hold: float, plant: PlantParameters, op: OperatingPoint,
                   velocity_average: bool = True) -> EngineProblem:
    """The compiled problem for this frequency grid and sample period, built on first use.

    Later datasets on the same grid (same sample rate, record length and band) reuse it: their
    plant, operating point and data are parameters, so nothing is rebuilt.
    """
    freqs = np.asarray(freqs_hz, float)
    key = (freqs.tobytes(), float(hold), bool(velocity_average), engine_slots())
    with _CACHE_LOCK:
        if key not in _CACHE:
            # seconds of CasADi calls that look for no signal: in a thread, so that Ctrl-C stops it
            _CACHE[key] = interruptible(lambda: EngineProblem(freqs, hold, velocity_average, plant, op))
        return _CACHE[key]


def effect_value(slot: str, value: float) -> float:
    """An effect slot's value within its effect's physical range (a lag the fit left at its neutral
    1 us sits below a lag the library can model, and is as absent as that)."""
    q = parameter_of(slot)[1]
    return min(max(float(value), q.lower), q.upper)


def plant_model_of(sol: Solution, plant: PlantParameters, op: OperatingPoint, hold: float,
                   velocity_average: bool, members: Sequence[str]) -> PlantModel:
    """The `PlantModel` of a solution: the fitted Table II values, and the effects of ``members``
    (effect names) with their values; the slots of absent effects are at their neutral values."""
    nominal = {s: sol.value(s) for s in NOMINAL_SLOTS}
    fitted_plant = plant.with_values(**{k: v for k, v in nominal.items() if v != getattr(plant, k)})
    values = {s: effect_value(s, sol.value(s)) for s in sol.slots if "." in s and s.partition(".")[0] in members}
    return PlantModel(fitted_plant, tuple(members), values, 1.0, op, hold, velocity_average)


__all__ = [
    "SLOTS",
    "EngineProblem",
    "ProblemData",
    "Solution",
    "effect_value",
    "engine_problem",
    "inverse_fisher",
    "neutral_value",
    "plant_model_of",
    "whitening",
]
