"""The tuning NLP: CasADi symbols for the structure parameters, IPOPT, exact derivatives.

Decision variables: the logarithms of the tuned numbers (`tapeid.tune._structure`) and
``y = log(w_c)``, the tension crossover [rad/s] guaranteed at every radius of the objective
members of the plant set (the nominal case, and cases marked ``objective``). Objective: maximise y.

The plant responses are numbers (the ZOH sample with the fitted delay, `tapeid.tune._plant`); the
compensators are symbolic and respond exactly as their prewarped biquads (`SymbolicLoop`). For
every plant of the set and each loop broken with the other closed (`tapeid.tune._loopresp`), at
every point of a dense log grid up to Nyquist:

- margin disc: L outside ``|L - sigma| < rho``, the disc through ``-1/GM`` and the phase-margin
  points ``exp(j(-180 +- PM))`` of the unit circle (centre ``sigma = (x_g^2 - 1)/(2 (x_g - x_p))``,
  ``x_g = -1/GM``, ``x_p = -cos PM``, radius ``x_g - sigma``: the combined GM/PM disc of Karimi et
  al.). Outside it, every crossing of |L| = 1 has PM or more and every crossing of the negative
  real axis GM or more;
- peak sensitivity: ``|1 + L| >= 1/Ms``, where the Ms circle is not inside the margin disc
  (when it is, as with GM 6 dB and Ms 6 dB, whose circles meet at -1/2, the disc keeps L out of it);

and the crossover, which the verification defines as the *lowest* frequency where |L_ten| falls
through 1: ``|L_ten| >= CROSSOVER_FLOOR`` (1.02) at every point of a fine crossover grid (2 % steps
from w_min to 0.9 Nyquist) below w_c, switched off smoothly above it by a logistic switch in
``log w - y`` (about 0.05 at w_c, 1/2 three steps above it), written bounded as
``|L|^2/(f^2 + |L|^2) - 1/2 + switch >= 0``; and, with the plant evaluated symbolically at w_c,
``|L_ten(j w_c)| >= 1``. (A single point constraint at w_c alone lets |L| dip below 1 at a lower
frequency, e.g. at the 22 Hz notch, and the true crossover falls far below the optimiser's.) The
velocity loop's lowest crossover is held in ``[w_v, ratio w_v]`` of the start design's w_v per
radius: ``|L_vel| >= 1`` on every third crossover-grid point below w_v and at w_v, ``|L_vel| <= 1`` at
``ratio w_v``. With ``[goals] hold_tension_gain_below_rad_s``, ``|L_ten|`` is kept at least
``hold_tension_gain_fraction`` times the start design's on `HOLD_POINTS` log-spaced points
below that frequency, at every member of the plant set whose L_ten is not a multiple of another's.
(Rows that are redundant or nearly parallel, as those of a smooth |L| on a dense grid, make the
problem degenerate and IPOPT slow: ``lean=False`` keeps them, for the benchmark's baseline.)

The compensators are one SX function of the tuned numbers at ``tan(w T/2)``, mapped over the
grids (built and differentiated once, not per point); the loops of every member of the plant set
(radius x case, with the case's gain factors) are elementwise MX operations on its numeric plant
response.

A constraint ``|X| >= r`` is written ``1 - r^2/|X|^2 >= 0``: bounded above by 1 where |X| is
large (the integrator's decades do not swamp the scaling), smooth, and steep where it binds. The
discs are slightly enlarged on the grid (``inflate``) so that margins between grid points, which
the independent verification measures, do not fall short. The margin constraints hold the loop
only on the grid and do not count encirclements: closed-loop stability is checked by the
verification, and designs that fail it are discarded.
"""

from __future__ import annotations

__all__ = ["NLPSolution", "TuningNLP", "margin_disc"]

import math
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tapeid.control import LOOPS
from tapeid.errors import SolverError
from tapeid.model import ipopt_solver
from tapeid.tune._loopresp import Cx, SymbolicLoop, decoupled_loops, plant_at_symbolic
from tapeid.tune._plant import PlantSet
from tapeid.tune._spec import LoopGoals, TuneSpec
from tapeid.tune._verify import loop_functions

#: Spacing of the crossover grid in log frequency (2 %).
CROSSOVER_STEP = 0.02
#: |L_ten| >= this below w_c (0.17 dB): no tangency of |L| with 1 below the crossover.
CROSSOVER_FLOOR = 1.02
#: Expanding the MX graph to SX makes an iteration about 1.5x faster here but takes about 5 s to
#: build (measured on design/tune.toml): not worth it for one solve of about 70 iterations.
EXPAND = False
#: IPOPT options of every solve (besides the iteration limit of the spec and the L-BFGS Hessian):
#: "acceptable" once the objective (log w_c) changes by less than 1e-4 for 3 iterations with the
#: constraints met to 1e-4 (`FEASIBLE_TOL`; the tail of a tighter tolerance moves w_c by well under 1 %, and
#: the verification, not IPOPT's optimality, decides what is kept).
IPOPT_OPTIONS = {"tol": 1e-6, "acceptable_tol": 1e-2, "acceptable_iter": 3, "acceptable_obj_change_tol": 1e-4,
                 "acceptable_constr_viol_tol": 1e-4, "constr_viol_tol": 1e-7}
#: A solution holds the constraints when none is below -FEASIBLE_TOL (the IPOPT acceptable level):
#: 1 - r^2/|L - c|^2 >= -1e-4 is |L - c| >= (1 - 5e-5) r, far inside the 2 % the discs are inflated by,
#: and the independent verification decides anyway.
FEASIBLE_TOL = 1e-4
#: ... before the speed-up (``lean=False``, the benchmark's baseline): no stop on a stalled objective.
IPOPT_OPTIONS_BASELINE = {"tol": 1e-6, "acceptable_tol": 1e-4, "acceptable_iter": 5, "constr_viol_tol": 1e-7}
#: The switch that frees |L_ten| >= 1 above w_c is 1/(1 + e^SHIFT) at w_c and 1/2 SHIFT steps above it.
SWITCH_SHIFT = 3.0
#: Points of the low-frequency gain hold (log-spaced from w_min to the spec's frequency).
HOLD_POINTS = 6
#: The velocity crossover hold |L_vel| >= 1 on every this-many-th crossover-grid point below w_v
#: (|L_vel| is smooth there: denser rows are nearly parallel).
VELOCITY_HOLD_EVERY = 3


def _distinct_tension_shapes(plants):
    """The members of ``plants`` whose L_ten is not a constant multiple of an earlier one's: L_ten
    scales with the tension gain factor alone when the plant and the velocity gain are the same."""
    out = []
    for p in plants:
        if not any(q.label == p.label and q.velocity_gain == p.velocity_gain and _same_plant(p, q) for q in out):
            out.append(p)
    return out


def _same_plant(p, q) -> bool:
    return p.n_delay == q.n_delay and all(np.array_equal(getattr(p, k), getattr(q, k))
                                          for k in ("Phi", "Gamma1", "Gamma0", "C"))


def margin_disc(goals: LoopGoals) -> tuple[float, float]:
    """(sigma, rho): the disc ``|L - sigma| < rho`` that L must avoid for PM and GM (module docstring)."""
    xg = -10 ** (-goals.gm_db / 20)
    xp = -math.cos(math.radians(goals.pm_deg))
    if xg - xp < 0.02:  # GM point left of the PM chord: a disc about -1 through the PM points
        rho = max(2 * math.sin(math.radians(goals.pm_deg) / 2), 1 + xg)
        return -1.0, rho
    sigma = 0.5 * (xg * xg - 1) / (xg - xp)
    return sigma, xg - sigma


@dataclass(frozen=True)
class NLPSolution:
    """One IPOPT run: values of the tuned numbers (their units), least tension crossover [rad/s],
    status, iterations, whether the constraints hold (to `FEASIBLE_TOL`), the largest violation and the
    binding (or most violated) constraint as text (constraint, loop, radius, frequency)."""

    values: tuple[float, ...]
    crossover_rad_s: float
    status: str
    iterations: int
    feasible: bool
    max_violation: float
    binding: str


class TuningNLP:
    """The NLP of a spec on a plant set, built once and solved from several starts.

    Parameters
    ----------
    spec : TuneSpec
    plants : PlantSet
    velocity_hold : sequence of float
        Velocity crossover [rad/s] to hold at each radius (empty: no hold).
    inflate : float
        Factor (>= 1) by which the margin discs are enlarged on the grid.
    velocity_max_ratio : float or None
        The velocity crossover at most this factor above ``velocity_hold``.
    crossover_step : float
        Spacing of the crossover grid in log frequency.
    lean : bool
        Leave out the redundant and nearly parallel rows (module docstring) and stop once the
        objective stalls (`IPOPT_OPTIONS`); False builds every row and uses the former stopping
        rule (`IPOPT_OPTIONS_BASELINE`): the benchmark's baseline, same optimum, about 2x the rows.
    """

    def __init__(self, spec: TuneSpec, plants: PlantSet, velocity_hold: Sequence[float] = (),
                 inflate: float = 1.02, velocity_max_ratio: float | None = None,
                 crossover_step: float = CROSSOVER_STEP, lean: bool = True):
        self.spec, self.plants = spec, plants
        params = spec.parameters
        T = spec.start.sample_time
        n = len(params)
        self.n = n
        w_top = 0.9 * math.pi / T
        self.lbx = np.log([p.lower for p in params] + [spec.w_min])
        self.ubx = np.log([p.upper for p in params] + [w_top])
        gs = spec.start.tension_sensor_gain
        w = np.geomspace(spec.w_min, spec.w_max_fraction * math.pi / T, spec.points)
        w = np.append(w, math.pi / T)
        self.grid = w
        wx = np.exp(np.arange(math.log(spec.w_min), math.log(w_top), crossover_step))
        self.crossover_grid = wx

        # the compensators at one frequency as an SX function of the tuned numbers, at
        # tan(w T/2) = t (the prewarped biquads depend on w only so); mapped over the grids (built and
        # differentiated once, not per point), and combined with the numeric plant responses by
        # elementwise MX operations
        zs, ts = ca.SX.sym("z", n + 1), ca.SX.sym("t")
        vals = [ca.exp(zs[i]) for i in range(n)]
        cten = SymbolicLoop(spec.start.tension_loop, T, params, vals)
        cvel = SymbolicLoop(spec.start.velocity_loop, T, params, vals)
        ct_s, cv_s = cten.at_tan(ts), cvel.at_tan(ts)
        point = ca.Function("compensators_at", [zs, ts], [ct_s.re, ct_s.im, cv_s.re, cv_s.im])
        z = ca.MX.sym("z", n + 1)
        y = z[n]

        def compensators(wk):
            out = point.map("compensators_map", "serial", len(wk), [0], [])(z, ca.DM(np.tan(wk * T / 2)).T)
            return Cx(out[0], out[1]), Cx(out[2], out[3])

        def loops_at(members, comp=None):
            """(L_ten, L_vel) as `Cx` of MX rows over [(plant, w), ...] concatenated; ``comp``:
            the compensators on the (shared) grid of every member."""
            lts, lvs = [], []
            for p, wk in members:
                ct, cv = comp if comp is not None else compensators(wk)
                Dn = p.frequency_response(wk)
                D = [[Cx(ca.DM(Dn[:, i, j].real).T, ca.DM(Dn[:, i, j].imag).T) for j in range(2)] for i in range(2)]
                lt, lv = decoupled_loops(D, cv * p.velocity_gain, ct * p.tension_gain, gs)
                lts.append(lt)
                lvs.append(lv)
            return (Cx(ca.horzcat(*[r.re for r in lts]).T, ca.horzcat(*[r.im for r in lts]).T),
                    Cx(ca.horzcat(*[r.re for r in lvs]).T, ca.horzcat(*[r.im for r in lvs]).T))

        def outside(re, im, centre, r):  # |L - centre| >= r, as 1 - r^2/|L - centre|^2 >= 0
            return 1.0 - r * r / ((re - centre) ** 2 + im * im)

        g, self.labels = [], []
        # margin disc and peak sensitivity, both loops, every member of the plant set; the peak-
        # sensitivity rows only where the Ms circle |1 + L| < 1/Ms is not inside the (inflated)
        # margin disc, which keeps L out of it already (with the nominal goals, PM 45 deg, GM 6 dB,
        # Ms 6 dB, both pass through -1/2 and the circle is inside: half of the rows are redundant)
        Lt, Lv = loops_at([(p, w) for p in plants.plants], compensators(w))
        nw = len(w)
        for loop, (re, im) in zip(LOOPS, ((Lt.re, Lt.im), (Lv.re, Lv.im))):
            sig, rho, ms, need_ms = [], [], [], []
            for p in plants.plants:
                goals = (p.goals or spec.goals)[loop]
                s, r = margin_disc(goals)
                r_ms = inflate * 10 ** (-goals.ms_db / 20)
                sig.append(np.full(nw, s))
                rho.append(np.full(nw, r * inflate))
                ms.append(np.full(nw, r_ms))
                need_ms.append(np.full(nw, abs(s + 1.0) + r_ms > r * inflate or not lean))
            g.append(outside(re, im, ca.DM(np.concatenate(sig)), ca.DM(np.concatenate(rho))))
            self.labels += [(loop, p.name, "PM/GM disc", wk) for p in plants.plants for wk in w]
            rows = np.nonzero(np.concatenate(need_ms))[0]
            if len(rows):
                g.append(outside(re[rows.tolist()], im[rows.tolist()], -1.0, ca.DM(np.concatenate(ms)[rows])))
                self.labels += [(loop, plants.plants[k // nw].name, "peak sensitivity", w[k % nw]) for k in rows]
        # |L_ten| >= CROSSOVER_FLOOR at every crossover-grid point below w_c, for the objective
        # members; the switch frees the points above w_c smoothly
        obj = [p for p in plants.plants if p.objective]
        if obj:
            Lt, _ = loops_at([(p, wx) for p in obj], compensators(wx))
            re, im = Lt.re, Lt.im
            lw = ca.DM(np.tile(np.log(wx), len(obj)))
            switch = 0.5 * (1.0 + ca.tanh(0.5 * ((lw - y) / crossover_step - SWITCH_SHIFT)))
            a = re * re + im * im
            g.append(a / (CROSSOVER_FLOOR ** 2 + a) - 0.5 + switch)
            self.labels += [("tension_loop", p.name, "|L| >= 1 below the crossover", wk) for p in obj for wk in wx]
        # |L_ten(e^{j w_c T})| >= 1, the plant evaluated symbolically at w_c
        wcs = ca.exp(zs[n])
        for p in obj:
            lt_c, _ = decoupled_loops(plant_at_symbolic(p, wcs), cvel.at(wcs) * p.velocity_gain,
                                      cten.at(wcs) * p.tension_gain, gs)
            fc = ca.Function("crossover", [zs], [1.0 - 1.0 / lt_c.abs2()])
            g.append(fc(z))
            self.labels.append(("tension_loop", p.name, "crossover", ("z", n)))
        # |L_ten| at least the start design's below spec.tension_gain_hold_rad_s, on a few log-spaced
        # points: below the crossover |L_ten| is smooth (the integrator's slope), so the rows of a dense
        # grid are nearly parallel, and such degenerate constraints slow IPOPT down; members whose
        # L_ten is a multiple of another's (same plant and velocity gain, another tension gain factor:
        # the steady case) have the same rows, and only the first is kept
        if spec.tension_gain_hold_rad_s is not None:
            wl = wx[wx <= spec.tension_gain_hold_rad_s]
            if not lean:
                wl = wl[::3]
            elif len(wl) > HOLD_POINTS:
                wl = np.exp(np.linspace(math.log(wl[0]), math.log(wl[-1]), HOLD_POINTS))
            members = _distinct_tension_shapes(plants.plants) if lean else plants.plants
            if len(wl):
                Lt, _ = loops_at([(p, wl) for p in members], compensators(wl))
                ref = spec.tension_gain_hold_fraction * np.concatenate(
                    [np.abs(loop_functions(spec.start, p)(wl)[0]) for p in members])
                g.append(outside(Lt.re, Lt.im, 0.0, ca.DM(ref)))
                self.labels += [("tension_loop", p.name, "low-frequency gain hold", wk) for p in members
                                for wk in wl]
        # the velocity loop's (lowest) crossover in [w_v, ratio w_v]: |L_vel| >= 1 on every third
        # crossover-grid point below w_v (|L_vel| is smooth there) and at w_v, |L_vel| <= 1 at
        # ratio w_v (nominal members)
        nominal = plants.nominal
        if velocity_hold:
            every = VELOCITY_HOLD_EVERY if lean else 1
            hold = [(p, np.append(wx[wx < wv][::-1][::every][::-1], wv)) for p, wv in zip(nominal, velocity_hold)]
            _, Lv = loops_at(hold)
            re, im = Lv.re, Lv.im
            g.append(outside(re, im, 0.0, 1.0))
            self.labels += [("velocity_loop", p.name, "velocity crossover hold", wk) for p, wh in hold for wk in wh]
            if velocity_max_ratio is not None:
                up = [(p, np.array([wv * velocity_max_ratio])) for p, wv in zip(nominal, velocity_hold)]
                _, Lv = loops_at(up)
                re, im = Lv.re, Lv.im
                g.append(1.0 - (re * re + im * im))
                self.labels += [("velocity_loop", p.name, f"velocity crossover <= {velocity_max_ratio:g} x start",
                                 float(wu[0])) for p, wu in up]
        gvec = ca.vertcat(*g)
        self.lbg = np.zeros(gvec.shape[0])
        self.g_fun = ca.Function("g", [z], [gvec])
        self.solver = ipopt_solver("tune", {"x": z, "f": -z[n], "g": gvec}, {"max_iter": spec.max_iter, "hessian_approximation":
                                   "limited-memory", **(IPOPT_OPTIONS if lean else IPOPT_OPTIONS_BASELINE)}, expand=EXPAND)

    def start_vector(self, values: Sequence[float], wc: float) -> np.ndarray:
        """z for tuned ``values`` (their units) and tension crossover ``wc`` [rad/s]."""
        z = np.log(np.concatenate([np.asarray(values, float), [wc]]))
        return np.clip(z, self.lbx, self.ubx)

    def random_starts(self, k: int, seed: int) -> list[np.ndarray]:
        """``k`` starts uniform (in log) within the bounds."""
        rng = np.random.default_rng(seed)
        return [rng.uniform(self.lbx, self.ubx) for _ in range(k)]

    def binding(self, z: np.ndarray) -> tuple[float, str]:
        """(least constraint value, text naming constraint, loop, radius, frequency) at ``z``."""
        gv = np.asarray(self.g_fun(z)).ravel()
        k = int(np.argmin(gv))
        loop, radius, what, wk = self.labels[k]
        if isinstance(wk, tuple):
            wk = float(np.exp(z[wk[1]]))
        return float(gv[k]), f"{what} of {loop} at radius '{radius}', {wk:.4g} rad/s"

    def solve(self, z0: np.ndarray) -> NLPSolution:
        """One IPOPT run from ``z0`` (see `start_vector`)."""
        res = self.solver(x0=np.clip(z0, self.lbx, self.ubx), lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=np.inf)
        st = self.solver.stats()
        z = np.asarray(res["x"]).ravel()
        if not np.all(np.isfinite(z)):
            raise SolverError("IPOPT returned a non-finite point", st.get("return_status"))
        least, binding = self.binding(z)
        viol = max(-least, 0.0)
        return NLPSolution(tuple(np.exp(z[:self.n])), float(np.exp(z[self.n])), str(st.get("return_status")),
                           int(st.get("iter_count", 0)), viol < FEASIBLE_TOL, viol, binding)
