"""The convex layer: loop parameters that enter linearly, poles fixed, cvxpy + Clarabel.

With every pole and zero of the structure fixed, the tension compensator is linear in its gain,
``C_ten = K_T phi_T(w)``, and the velocity PI of eq. (22) is linear in ``(k_p, k_i)``:
``gain (s/z + 1)/s = k_p + k_i/s`` (``k_p = gain/z``, ``k_i = gain``), so
``C_vel = (k_p + k_i/(j nu)) phi_V(w)`` with ``nu`` its section's warped frequency. Breaking one
loop with the other closed at its current value (the paper's sequential loop closing, eq. (21)),
``L = theta^T psi(w)`` is affine in that loop's parameters theta.

The non-convex margin constraints "L outside a disc" (`tapeid.tune.margin_disc` and the Ms
circle) are replaced by the tangent half-planes at the previous loop, ``Re{conj(n_k)(L_k - c)}
>= r`` with ``n_k`` the unit vector from the disc centre c to ``L_prev,k``: linear in theta and
conservative (``Re{conj(n) z} <= |z|``), so every iterate is feasible for the true discs on the
grid; re-linearising is the convex-concave procedure. The velocity crossover hold
``|L_vel(j w_v)| >= 1`` is linearised the same way, and so is the spec's low-frequency gain floor
(``[goals] hold_tension_gain_below_rad_s``, ``hold_tension_gain_fraction``): ``|L_ten| >=
fraction |L_ten of the start design|`` below that frequency at every member becomes
``Re{conj(n) L} >= floor`` with ``n = L_prev/|L_prev|`` (exact in the tension stage, where L_ten
is K_T times a fixed shape; capped at what the step's trust region can reach, so that a start
below the floor climbs to it). Objective: the largest tension gain (hence,
with the shape fixed, crossover), then the largest velocity integral gain k_i. A trust region
keeps each step within a factor of the previous values.

Each stage is one cvxpy problem built once, with ``cp.Parameter`` matrices (the products of the
unit vectors with the loop responses, so that the problem stays DPP) re-filled and re-solved by
Clarabel at every iteration.
"""

from __future__ import annotations

__all__ = ["ConvexResult", "GainFloorConflict", "convex_tune"]

import math
import time
from dataclasses import dataclass

import numpy as np

from tapeid.control import LOOPS, ControllerDesign, discretize
from tapeid.errors import ParameterError, SolverError
from tapeid.tune._loopresp import loops_numeric
from tapeid.tune._nlp import margin_disc
from tapeid.tune._plant import PlantSet
from tapeid.tune._spec import TuneSpec
from tapeid.tune._structure import TunableParameter, current_value
from tapeid.tune._verify import loop_functions

TRUST = 1.5  # each iterate stays within this factor of the previous value


@dataclass(frozen=True)
class ConvexResult:
    """Outcome of `convex_tune`: the tuned values (their units, in the spec's order), the
    iterations, the Clarabel status of the last solve, wall time [s], the least tangent-plane
    slack of the last iterate on the true discs (>= 0: every grid constraint holds) and the least
    relative slack of the low-frequency gain floor on the grid (``|L_ten|/floor - 1``; inf without one)."""

    values: tuple[float, ...]
    iterations: int
    status: str
    elapsed_s: float
    least_slack: float
    floor_slack: float = math.inf


def _find(params, loop, quantity=None, section_kind=None):
    for i, p in enumerate(params):
        if p.loop == loop and (quantity is None and p.section is None or
                               quantity is not None and p.quantity == quantity and p.kind == section_kind):
            return i
    return None


class _Stage:
    """One loop's convex problem: max c^T theta s.t. G theta >= h, trust box; built once."""

    def __init__(self, n_rows: int, p: int, objective: np.ndarray):
        import cvxpy as cp  # on first use: cvxpy costs most of a second to import

        self.theta = cp.Variable(p)
        self.G = cp.Parameter((n_rows, p))
        self.h = cp.Parameter(n_rows)
        self.lo = cp.Parameter(p)
        self.hi = cp.Parameter(p)
        cons = [self.G @ self.theta >= self.h, self.theta >= self.lo, self.theta <= self.hi]
        self.problem = cp.Problem(cp.Maximize(objective @ self.theta), cons)

    def solve(self, G, h, lo, hi):
        self.G.value, self.h.value, self.lo.value, self.hi.value = G, h, lo, hi
        self.problem.solve(solver="CLARABEL")  # cvxpy's name of the solver (cp.CLARABEL)
        if self.problem.status not in ("optimal", "optimal_inaccurate"):
            raise SolverError("convex layer: Clarabel did not solve the linearised problem", self.problem.status)
        return np.asarray(self.theta.value, float), self.problem.status


def _rows(L_prev: np.ndarray, psi: np.ndarray, centre: complex, radius: float):
    """Half-planes Re{conj(n)(psi theta - centre)} >= radius, n = unit(L_prev - centre): (G, h)."""
    nvec = (L_prev - centre) / np.abs(L_prev - centre)
    G = np.real(np.conj(nvec)[:, None] * psi)
    h = radius + np.real(np.conj(nvec) * centre)
    return G, h


class GainFloorConflict(SolverError):
    """The low-frequency gain floor and the margins cannot both hold with the poles fixed."""


def _floor_conflict(spec, plants, wl, Hs, low, floor, K_margin: float) -> GainFloorConflict:
    """The error when the gain floor and the margins cannot both hold with the poles fixed: the
    floor's least fraction reached at the margins' largest tension gain, where (radius, frequency)."""
    ratios = [K_margin * np.abs(H[low]) / f for H, f in zip(Hs, floor)]
    i = int(np.argmin([r.min() for r in ratios]))
    k = int(np.argmin(ratios[i]))
    return GainFloorConflict(f"convex layer: the low-frequency gain floor ([goals] hold_tension_gain_fraction = "
                       f"{spec.tension_gain_hold_fraction:g}) and the margins cannot both hold with the poles fixed: at "
                       f"the largest tension gain the margins allow ({K_margin:.4g}), |L_ten| is "
                       f"{ratios[i][k] * spec.tension_gain_hold_fraction:.3g} x the start design's at radius "
                       f"'{plants.plants[i].name}', {wl[k]:.3g} rad/s", "infeasible")


def convex_tune(spec: TuneSpec, plants: PlantSet, design: ControllerDesign, velocity_hold=(),
                max_iter: int = 30, tol: float = 1e-4) -> ConvexResult:
    """Tune the linear parameters of ``design`` (tension gain; velocity gain and PI zero, when the
    spec tunes them) by the convex-concave procedure (module docstring), from ``design``.

    Returns values for every parameter of ``spec`` (the non-linear ones as in ``design``).
    Raises `ParameterError` when the spec does not tune the tension gain.
    """
    t0 = time.perf_counter()
    params: tuple[TunableParameter, ...] = spec.parameters
    it_gain = _find(params, "tension_loop")
    if it_gain is None:
        raise ParameterError(f"{spec.source}: the convex layer needs the tension-loop gain among the tuned parameters")
    iv_gain = _find(params, "velocity_loop")
    iv_zero = _find(params, "velocity_loop", "rad_s", "zeros")
    pi = iv_gain is not None and iv_zero is not None
    T = design.sample_time
    w = np.append(np.geomspace(spec.w_min, spec.w_max_fraction * math.pi / T, spec.points), math.pi / T)
    dd = discretize(design)
    gs = design.tension_sensor_gain
    phi_t = dd.tension.frequency_response(w) / dd.tension.gain  # the tension loop's fixed shape
    cv_w = dd.velocity.frequency_response(w)
    K_T = dd.tension.gain
    vel_sec = None
    if pi:
        names = [s.name for s in design.velocity_loop.sections]
        vel_sec = names.index(params[iv_zero].section)
        bq = dd.velocity.biquads[vel_sec]
        sec = design.velocity_loop.sections[vel_sec]
        w0 = sec.prewarp_rad_s
        c = w0 / math.tan(w0 * T / 2) if w0 > 0 else 2.0 / T
        nu = c * np.tan(w * T / 2)
        rest = dd.velocity.frequency_response(w) / (dd.velocity.gain * bq.frequency_response(w, T))
        z = sec.zeros[0].wn
        theta_v = np.array([design.velocity_loop.gain / z, design.velocity_loop.gain])  # (k_p, k_i)
        psi_v_base = np.stack([rest, rest / (1j * nu)], axis=1)
    D = [p.frequency_response(w) for p in plants.plants]
    Dh = [p.frequency_response(np.asarray(velocity_hold, float)[[i]]) for i, p in enumerate(plants.plants)
          if i < len(velocity_hold)]
    R, M = len(plants.plants), len(w)
    # the low-frequency gain floor |L_ten| >= fraction |L_ten of the start design| below the spec's
    # frequency, at every member: with the shape fixed L_ten = K_T H, so the tangent half-plane
    # Re{conj(n) L} >= floor (n = L_prev/|L_prev|) is K_T |H| >= floor itself, exact
    low = np.nonzero(w <= spec.tension_gain_hold_rad_s)[0] if spec.tension_gain_hold_rad_s is not None else []
    floor = [spec.tension_gain_hold_fraction * np.abs(loop_functions(spec.start, pl)(w[low])[0]) for pl in plants.plants] \
        if len(low) else []
    st = _Stage(2 * M * R + len(low) * R, 1, np.array([1.0]))
    st0 = _Stage(2 * M * R, 1, np.array([1.0])) if len(low) else None  # without the floor: diagnosis
    sv = _Stage(2 * M * R + len(Dh) + 2, 2, np.array([0.0, 1.0])) if pi else None
    status, k = "not run", 0
    p_lo = [params[it_gain].lower, params[it_gain].upper]
    for k in range(1, max_iter + 1):  # noqa: B007 (k: the iterations taken, reported)
        old = (K_T, theta_v.copy() if pi else None)
        # tension stage, velocity loop closed at its current value
        Gs, hs, Hs = [], [], []
        for pl, Dr in zip(plants.plants, D):
            gt = (pl.goals or spec.goals)["tension_loop"]
            sigma_t, rho_t = margin_disc(gt)
            # L_ten per unit tension gain, with the member's gain factors
            H = loops_numeric(Dr, pl.velocity_gain * cv_w, pl.tension_gain * phi_t, gs)[0]
            for centre, radius in ((sigma_t, rho_t), (-1.0, 10 ** (-gt.ms_db / 20))):
                G, h = _rows(K_T * H, H[:, None], centre, radius)
                Gs.append(G)
                hs.append(h)
            Hs.append(H)
        lo = max(K_T / TRUST, p_lo[0])
        hi = min(K_T * TRUST, p_lo[1])
        n_margin = len(Gs)
        for i, H in enumerate(Hs if len(low) else ()):
            # the floor, capped at what this step's trust region reaches (a start below it climbs)
            G, h = _rows(K_T * H[low], H[low][:, None], 0.0, np.minimum(floor[i], 0.999 * hi * np.abs(H[low])))
            Gs.append(G)
            hs.append(h)
        try:
            th, status = st.solve(np.vstack(Gs), np.concatenate(hs), np.array([lo]), np.array([hi]))
        except SolverError:
            if n_margin == len(Gs):
                raise
            raise _floor_conflict(spec, plants, w[low], Hs, low, floor,
                                  st0.solve(np.vstack(Gs[:n_margin]), np.concatenate(hs[:n_margin]),
                                            np.array([lo]), np.array([hi]))[0][0]) from None
        K_T = float(th[0])
        ct_w = K_T * phi_t
        if pi:
            Gs, hs = [], []
            for pl, Dr in zip(plants.plants, D):
                # L_vel = C_vel * (d11 - d12 kt d21/(1 + kt d22)), C_vel = psi_v theta_v
                gv = (pl.goals or spec.goals)["velocity_loop"]
                d11, d12, d21, d22 = Dr[:, 0, 0], Dr[:, 0, 1], Dr[:, 1, 0], Dr[:, 1, 1]
                kt = pl.tension_gain * ct_w * gs
                Hv = d11 - d12 * kt * d21 / (1 + kt * d22)
                psi = pl.velocity_gain * psi_v_base * Hv[:, None]
                L_prev = psi @ theta_v
                for centre, radius in ((margin_disc(gv)[0], margin_disc(gv)[1]),
                                       (-1.0, 10 ** (-gv.ms_db / 20))):
                    G, h = _rows(L_prev, psi, centre, radius)
                    Gs.append(G)
                    hs.append(h)
            for i, Dr in enumerate(Dh):
                wv = np.asarray(velocity_hold, float)[[i]]
                ct = K_T * dd.tension.frequency_response(wv) / dd.tension.gain
                d11, d12, d21, d22 = Dr[:, 0, 0], Dr[:, 0, 1], Dr[:, 1, 0], Dr[:, 1, 1]
                Hv = d11 - d12 * ct * gs * d21 / (1 + ct * gs * d22)
                nu_v = c * np.tan(wv * T / 2)
                rest_v = (dd.velocity.frequency_response(wv) / (dd.velocity.gain * bq.frequency_response(wv, T)))
                psi = np.stack([rest_v, rest_v / (1j * nu_v)], axis=1) * Hv[:, None]
                G, h = _rows(psi @ theta_v, psi, 0.0, 1.0)
                Gs.append(G)
                hs.append(h)
            g_lo = [params[iv_gain].lower, params[iv_gain].upper]
            z_lo = [params[iv_zero].lower, params[iv_zero].upper]
            # the PI zero k_i/k_p within its bounds: k_i - z_lo k_p >= 0, z_hi k_p - k_i >= 0
            Gs.append(np.array([[-z_lo[0], 1.0], [z_lo[1], -1.0]]))
            hs.append(np.zeros(2))
            lo = np.array([max(theta_v[0] / TRUST, g_lo[0] / z_lo[1]), max(theta_v[1] / TRUST, g_lo[0])])
            hi = np.array([min(theta_v[0] * TRUST, g_lo[1] / z_lo[0]), min(theta_v[1] * TRUST, g_lo[1])])
            theta_v, status = sv.solve(np.vstack(Gs), np.concatenate(hs), lo, hi)
            cv_w = psi_v_base @ theta_v
        change = abs(K_T / old[0] - 1) + (np.max(np.abs(theta_v / old[1] - 1)) if pi else 0.0)
        if change < tol:
            break
    values = []
    for p in params:
        if p is params[it_gain]:
            values.append(K_T)
        elif pi and p is params[iv_gain]:
            values.append(float(theta_v[1]))
        elif pi and p is params[iv_zero]:
            values.append(float(theta_v[1] / theta_v[0]))
        else:
            values.append(current_value(design, p))
    values = [min(max(v, p.lower), p.upper) for v, p in zip(values, params)]
    # least slack of the true discs on the grid at the result
    least = math.inf
    for pl, Dr in zip(plants.plants, D):
        for loop, L in zip(LOOPS,
                           loops_numeric(Dr, pl.velocity_gain * cv_w, pl.tension_gain * ct_w, gs)):
            gl = (pl.goals or spec.goals)[loop]
            sigma, rho = margin_disc(gl)
            least = min(least, float(np.min(np.abs(L - sigma) - rho)),
                        float(np.min(np.abs(1 + L) - 10 ** (-gl.ms_db / 20))))
    floor_slack = math.inf
    for fl, pl, Dr in zip(floor, plants.plants, D):
        L = loops_numeric(Dr, pl.velocity_gain * cv_w, pl.tension_gain * ct_w, gs)[0][low]
        floor_slack = min(floor_slack, float(np.min(np.abs(L) / fl - 1.0)))
    return ConvexResult(tuple(values), k, status, time.perf_counter() - t0, least, floor_slack)
