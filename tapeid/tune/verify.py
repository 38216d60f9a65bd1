"""Margins of a design on a plant set, independent of the optimisers.

The design is discretised by `tapeid.control.discretize` (prewarped biquads at its sample rate);
the plant is the exact ZOH sample of the fitted model with its delay (`tapeid.tune.plant`). For
each radius and loop (broken with the other closed, `tapeid.tune.loopresp`):

- crossover [rad/s]: the lowest frequency where |L| falls through 1; PM [deg]: the least phase
  margin over every crossing of |L| = 1; GM [dB]: ``-20 log10 |L|`` at the crossing of the
  negative real axis (a sampled loop's Nyquist end point included) closest to 0 dB, negative
  when the gain must fall to reach instability there (the convention of
  `tapeid.control.loops` and python-control). Crossings are located on a fine log grid and
  refined between grid points by bisection on the exact response;
- Ms [dB]: max |1/(1 + L)|; disk margin alpha = 1/max|S - 1/2| (balanced, Seiler et al. 2020);
- the closed-loop poles of the whole sampled MIMO loop (both compensators, plant, delay line):
  stable when every |z| < 1.

`reference_margins` recomputes the same numbers with python-control (`stability_margins`,
`disk_margins`) from its own state-space interconnection, as the reference the tests compare to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Mapping

import numpy as np
from scipy.linalg import block_diag
from scipy.optimize import brentq

from tapeid.control.design import ControllerDesign
from tapeid.control.discretize import discretize
from tapeid.tune.loopresp import loops_numeric
from tapeid.tune.plant import PlantSet, RadiusPlant

LOOP_NAMES = ("tension_loop", "velocity_loop")


@dataclass(frozen=True)
class LoopMargins:
    """Margins of one loop at one radius (units in the names; inf when there is no crossing)."""

    loop: str
    radius: str
    crossover_rad_s: float
    pm_deg: float
    gm_db: float
    ms_db: float
    disk_margin: float
    pm_at_rad_s: float
    gm_at_rad_s: float
    ms_at_rad_s: float
    case: str = ""

    def to_dict(self) -> dict:
        return {"loop": self.loop, "radius": self.radius, "case": self.case,
                "crossover_rad_s": _num(self.crossover_rad_s),
                "pm_deg": _num(self.pm_deg), "gm_db": _num(self.gm_db), "ms_db": _num(self.ms_db),
                "disk_margin": _num(self.disk_margin)}


def _num(v: float):
    return float(v) if math.isfinite(v) else None


@dataclass(frozen=True)
class Verification:
    """Margins of both loops at every member of the plant set (radius, case), and closed-loop stability.

    ``crossover``, ``of`` and the margin table default to the nominal case (``case == ""``: the
    fit at the design's gains); ``case_goals`` holds the goals of the other cases that have their own.
    """

    margins: tuple[LoopMargins, ...]
    max_pole_radius: tuple[float, ...]  # per member of the plant set, max |z| of the closed loop
    case_goals: Mapping[str, Mapping] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def stable(self) -> bool:
        return all(r < 1.0 for r in self.max_pole_radius)

    def of(self, loop: str, case: str | None = "") -> tuple[LoopMargins, ...]:
        """Margins of ``loop`` in ``case`` ("": nominal; None: every case)."""
        return tuple(m for m in self.margins if m.loop == loop and (case is None or m.case == case))

    @property
    def cases(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(m.case for m in self.margins))

    def crossover(self, loop: str, case: str = "") -> float:
        """Least crossover [rad/s] of ``loop`` over the radii (nominal case by default)."""
        return min(m.crossover_rad_s for m in self.of(loop, case))

    def failures(self, goals) -> tuple[str, ...]:
        """Each missed goal as text (loop, radius, case, value against bound); unstable members too."""
        out = []
        for m in self.margins:
            g = self.case_goals.get(m.case, goals)[m.loop]
            where = f"{m.loop} at '{m.radius}'" + (f" ({m.case})" if m.case else "")
            if m.pm_deg < g.pm_deg - 1e-6:
                out.append(f"{where}: PM {m.pm_deg:.1f} < {g.pm_deg:g} deg")
            if m.gm_db < g.gm_db - 1e-6:
                out.append(f"{where}: GM {m.gm_db:.2f} < {g.gm_db:g} dB")
            if m.ms_db > g.ms_db + 1e-6:
                out.append(f"{where}: Ms {m.ms_db:.2f} > {g.ms_db:g} dB")
        out += [f"closed loop #{i} unstable (max |z| = {r:.4f})" for i, r in enumerate(self.max_pole_radius) if r >= 1]
        return tuple(out)

    def meets(self, goals) -> bool:
        """True when every loop meets its `LoopGoals` (a case's own, where it has them) at every
        member of the plant set and every closed loop is stable."""
        return not self.failures(goals)


def loop_functions(design: ControllerDesign, plant: RadiusPlant):
    """``w -> (L_ten, L_vel)`` of the sampled loops of ``design`` on ``plant`` (its case's gain factors)."""
    dd = discretize(design)
    kv, kt = plant.velocity_gain, plant.tension_gain

    def f(w):
        w = np.atleast_1d(np.asarray(w, dtype=float))
        return loops_numeric(plant.frequency_response(w), kv * dd.velocity.frequency_response(w),
                             kt * dd.tension.frequency_response(w), design.tension_sensor_gain)
    return f


def _refine(g, a: float, b: float) -> float:
    try:
        return brentq(g, a, b, xtol=1e-10 * b, rtol=1e-12)
    except ValueError:
        return 0.5 * (a + b)


def loop_margins(L_of, w: np.ndarray, loop: str, radius: str, w_nyquist: float | None = None) -> LoopMargins:
    """Margins of the loop ``L_of(w)`` (vectorised) on grid ``w``, refined between points.

    ``w_nyquist`` [rad/s]: for a sampled loop, the Nyquist frequency, where L is real.
    """
    L = L_of(w)
    mag = np.abs(L)
    lm = np.log(mag)
    # gain crossings |L| = 1
    idx = np.nonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))[0]
    cross = [_refine(lambda x: math.log(abs(L_of(x)[0])), w[k], w[k + 1]) for k in idx]
    down = [c for k, c in zip(idx, cross) if lm[k] > 0]
    wc = min(down) if down else math.inf
    if cross:
        pms = [abs(math.degrees(np.angle(-L_of(c)[0]))) for c in cross]
        i = int(np.argmin(pms))
        pm, pm_w = pms[i], cross[i]
    else:
        pm, pm_w = math.inf, math.nan
    # phase crossings: L on the negative real axis
    im = L.imag
    idx = np.nonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (L.real[:-1] + L.real[1:] < 0))[0]
    gms, gws = [], []
    for k in idx:
        c = _refine(lambda x: float(L_of(x)[0].imag), w[k], w[k + 1])
        v = L_of(c)[0]
        if v.real < 0:
            gms.append(-20 * math.log10(abs(v)))
            gws.append(c)
    if w_nyquist is not None:  # L is real at Nyquist: a phase crossing when it is negative there
        v = L_of(w_nyquist)[0]
        if v.real < 0:
            gms.append(-20 * math.log10(abs(v)))
            gws.append(w_nyquist)
    if gms:
        i = int(np.argmin(np.abs(gms)))
        gm, gm_w = gms[i], gws[i]
    else:
        gm, gm_w = math.inf, math.nan
    S = 1.0 / (1.0 + L)
    k = int(np.argmax(np.abs(S)))
    ms = 20 * math.log10(float(np.abs(S[k])))
    alpha = 1.0 / float(np.max(np.abs(S - 0.5)))
    return LoopMargins(loop, radius, wc, pm, gm, ms, alpha, pm_w, gm_w, float(w[k]))


def verification_grid(T: float, n: int = 20000, w_min: float = 0.1) -> np.ndarray:
    """Fine log grid from ``w_min`` to 0.9999 of Nyquist [rad/s]."""
    return np.geomspace(w_min, 0.9999 * math.pi / T, n)


def closed_loop_matrix(design: ControllerDesign, plant: RadiusPlant) -> np.ndarray:
    """State matrix of the sampled MIMO closed loop (plant with delay line, both compensators)."""
    dd = discretize(design)
    Ap, Bp, Cp, _ = plant.state_space()
    Av, Bv, Cv, Dv = dd.velocity.state_space()
    At, Bt, Ct, Dt = dd.tension.state_space()
    Ac, Bc, Cc, Dc = block_diag(Av, At), block_diag(Bv, Bt), block_diag(Cv, Ct), block_diag(Dv, Dt)
    # errors: e = -G y (zero references), the case's gain factors on the compensator inputs
    G = np.diag([plant.velocity_gain, plant.tension_gain * design.tension_sensor_gain])
    top = np.hstack([Ap - Bp @ Dc @ G @ Cp, Bp @ Cc])
    bot = np.hstack([-Bc @ G @ Cp, Ac])
    return np.vstack([top, bot])


def verify(design: ControllerDesign, plants: PlantSet, n: int = 20000) -> Verification:
    """Margins of both loops of ``design`` at every radius of ``plants``, and closed-loop stability."""
    out, poles, cg = [], [], {}
    w = verification_grid(design.sample_time, n)
    for p in plants.plants:
        f = loop_functions(design, p)
        wn = math.pi / design.sample_time
        for i, loop in enumerate(LOOP_NAMES):
            m = loop_margins(lambda x: f(x)[i], w, loop, p.label, wn)
            out.append(replace(m, case=p.case))
        poles.append(float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(design, p))))))
        if p.case and p.goals is not None:
            cg[p.case] = p.goals
    return Verification(tuple(out), tuple(poles), MappingProxyType(cg))


def reference_margins(design: ControllerDesign, plant: RadiusPlant, loop: str, n: int = 3000) -> dict:
    """python-control's margins of one broken loop, from its own state-space interconnection.

    Returns ``{"gm_db", "pm_deg", "wpc", "wgc", "disk_margin"}`` of `control.stability_margins`
    (on the loop's frequency response data computed by python-control) and
    `control.disk_margins` (balanced, skew 0).
    """
    import control

    T = design.sample_time
    dd = discretize(design)
    P = control.ss(*plant.state_space(), dt=T)
    Cv = control.ss(*dd.velocity.state_space(), dt=T) * plant.velocity_gain
    Ct = control.ss(*dd.tension.state_space(), dt=T) * (design.tension_sensor_gain * plant.tension_gain)
    zero = control.ss([], [], [], [[0.0]], dt=T)
    if loop == "tension_loop":
        inner = control.feedback(P, control.append(Cv, zero))  # velocity loop closed
        L = Ct * inner[1, 1]
    else:
        inner = control.feedback(P, control.append(zero, Ct))
        L = Cv * inner[0, 0]
    w = verification_grid(T, n)
    resp = control.frequency_response(L, w)
    frd = control.frd(resp.complex.ravel(), w, dt=T)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(frd, returnall=False)
    dm, _, _ = control.disk_margins(L, w, skew=0.0)
    return {"gm_db": 20 * math.log10(gm) if gm and math.isfinite(gm) else math.inf, "pm_deg": float(pm),
            "wpc": float(wpc), "wgc": float(wgc), "disk_margin": float(np.min(dm))}
