"""The tuning NLP: CasADi symbols for the structure parameters, IPOPT, exact derivatives.

Decision variables: the logarithms of the tuned numbers (`tapeid.tune.structure`) and
``y = log(w_c)``, the tension crossover [rad/s] guaranteed at every radius. Objective: maximise y.

The plant responses are numbers (the ZOH sample with the fitted delay, `tapeid.tune.plant`); the
compensators are symbolic and respond exactly as their prewarped biquads (`SymbolicLoop`). For
every plant of the set and each loop broken with the other closed (`tapeid.tune.loopresp`), at
every point of a dense log grid up to Nyquist:

- margin disc: L outside ``|L - sigma| < rho``, the disc through ``-1/GM`` and the phase-margin
  points ``exp(j(-180 +- PM))`` of the unit circle (centre ``sigma = (x_g^2 - 1)/(2 (x_g - x_p))``,
  ``x_g = -1/GM``, ``x_p = -cos PM``, radius ``x_g - sigma``: the combined GM/PM disc of Karimi et
  al.). Outside it, every crossing of |L| = 1 has PM or more and every crossing of the negative
  real axis GM or more;
- peak sensitivity: ``|1 + L| >= 1/Ms``;

and, with the plant evaluated symbolically at w_c, ``|L_ten(j w_c)| >= 1`` at every radius; the
velocity crossover is held by ``|L_vel(j w_v)| >= 1`` at the start design's w_v per radius.

A constraint ``|X| >= r`` is written ``1 - r^2/|X|^2 >= 0``: bounded above by 1 where |X| is
large (the integrator's decades do not swamp the scaling), smooth, and steep where it binds. The
discs are slightly enlarged on the grid (``inflate``) so that margins between grid points, which
the independent verification measures, do not fall short. The margin constraints hold the loop
only on the grid and do not count encirclements: closed-loop stability is checked by the
verification, and designs that fail it are discarded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import casadi as ca
import numpy as np

from tapeid.errors import SolverError
from tapeid.tune.loopresp import Cx, SymbolicLoop, broken_loops, plant_at_symbolic
from tapeid.tune.plant import PlantSet
from tapeid.tune.spec import LoopGoals, TuneSpec

LOOPS = ("tension_loop", "velocity_loop")


def margin_disc(goals: LoopGoals) -> tuple[float, float]:
    """(sigma, rho): the disc |L - sigma| < rho that L must avoid for PM and GM (module docstring)."""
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
    status, iterations, whether the constraints hold (to 1e-5), the largest violation and the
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
    """

    def __init__(self, spec: TuneSpec, plants: PlantSet, velocity_hold: Sequence[float] = (),
                 inflate: float = 1.01):
        self.spec, self.plants = spec, plants
        params = spec.parameters
        T = spec.start.sample_time
        n = len(params)
        self.n = n
        self.lbx = np.log([p.lower for p in params] + [spec.w_min])
        self.ubx = np.log([p.upper for p in params] + [0.9 * math.pi / T])
        z = ca.SX.sym("z", n + 1)
        vals = [ca.exp(z[i]) for i in range(n)]
        wc = ca.exp(z[n])
        w = np.geomspace(spec.w_min, spec.w_max_fraction * math.pi / T, spec.points)
        w = np.append(w, math.pi / T)
        self.grid = w
        cten = SymbolicLoop(spec.start.tension_loop, T, params, vals)
        cvel = SymbolicLoop(spec.start.velocity_loop, T, params, vals)
        gs = spec.start.tension_sensor_gain
        ct_w, cv_w = cten.at(w), cvel.at(w)
        g, self.labels = [], []

        def outside(X: Cx, r: float):  # |X| >= r, as 1 - r^2/|X|^2 >= 0
            return 1.0 - r * r / X.abs2()

        for p in plants.plants:
            Dn = p.frequency_response(w)
            D = [[Cx.of(Dn[:, i, j]) for j in range(2)] for i in range(2)]
            for loop, L in zip(LOOPS, broken_loops(D, cv_w, ct_w, gs)):
                goals = spec.goals[loop]
                sigma, rho = margin_disc(goals)
                g.append(outside(L - sigma, rho * inflate))
                self.labels += [(loop, p.label, "PM/GM disc", wk) for wk in w]
                g.append(outside(L + 1.0, inflate * 10 ** (-goals.ms_db / 20)))
                self.labels += [(loop, p.label, "peak sensitivity", wk) for wk in w]
            lt_c, _ = broken_loops(plant_at_symbolic(p, wc), cvel.at(wc), cten.at(wc), gs)
            g.append(outside(lt_c, 1.0))
            self.labels.append(("tension_loop", p.label, "crossover", ("z", n)))
        for p, wv in zip(plants.plants, velocity_hold):
            Dn = p.frequency_response(np.array([wv]))
            D = [[Cx.of(Dn[:, i, j]) for j in range(2)] for i in range(2)]
            _, lv = broken_loops(D, cvel.at(np.array([wv])), cten.at(np.array([wv])), gs)
            g.append(outside(lv, 1.0))
            self.labels.append(("velocity_loop", p.label, "velocity crossover hold", wv))
        gvec = ca.vertcat(*g)
        self.lbg = np.zeros(gvec.shape[0])
        self.g_fun = ca.Function("g", [z], [gvec])
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.max_iter": spec.max_iter,
                "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4, "ipopt.acceptable_iter": 5,
                "ipopt.hessian_approximation": "limited-memory", "ipopt.sb": "yes", "ipopt.constr_viol_tol": 1e-7}
        self.solver = ca.nlpsol("tune", "ipopt", {"x": z, "f": -z[n], "g": gvec}, opts)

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
                           int(st.get("iter_count", 0)), viol < 1e-6, viol, binding)
