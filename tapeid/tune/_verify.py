"""Margins of a design on a plant set, independent of the optimisers.

The design is discretised by `tapeid.control._discretize` (prewarped biquads at its sample rate);
the plant is the exact ZOH sample of the fitted model with its delay (`tapeid.tune._plant`). For
each radius and loop (broken with the other closed, `tapeid.tune._loopresp`):

- crossover [rad/s]: the lowest frequency where |L| falls through 1; PM [deg]: the least phase
  margin over every crossing of |L| = 1; GM [dB]: ``-20 log10 |L|`` at the crossing of the
  negative real axis (a sampled loop's Nyquist end point included) closest to 0 dB, negative
  when the gain must fall to reach instability there (the convention of
  `tapeid.control._loops` and python-control). Crossings are located on a fine log grid (20,000
  points up to Nyquist) and interpolated between grid points;
- Ms [dB]: max |1/(1 + L)| (L piecewise linear between grid points); disk margin
  alpha = 1/max|S - 1/2| (balanced, Seiler et al. 2020);
- the closed-loop poles of the whole sampled MIMO loop (both compensators, plant, delay line):
  stable when every |z| < 1.

The margins and the closed loop are those of `tapeid.control._loops` (`margins_from_response`,
`sampled_closed_loop`), applied to the tuner's plant set.

`reference_margins` recomputes the same numbers with python-control (`stability_margins`,
`disk_margins`) from its own state-space interconnection, as the reference the tests compare to.
"""

from __future__ import annotations

__all__ = [
    "RadiusMargins",
    "Verification",
    "loop_functions",
    "max_pole_radius",
    "radius_margins",
    "reference_margins",
    "verify",
]

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np

from tapeid.control import LOOPS, ControllerDesign, discretize, margins_from_response, sampled_closed_loop
from tapeid.tune._loopresp import loops_numeric
from tapeid.tune._plant import PlantSet, RadiusPlant


@dataclass(frozen=True)
class RadiusMargins:
    """Margins of one loop at one member of the plant set (its radius and case), as the tuner checks
    its goals (units in the names; inf when there is no crossing). Derived from the full
    `tapeid.control.LoopMargins` of the broken loop by `radius_margins`."""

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

    margins: tuple[RadiusMargins, ...]
    max_pole_radius: tuple[float, ...]  # per member of the plant set, max |z| of the closed loop
    case_goals: Mapping[str, Mapping] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def stable(self) -> bool:
        return all(r < 1.0 for r in self.max_pole_radius)

    def of(self, loop: str, case: str | None = "") -> tuple[RadiusMargins, ...]:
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


def loop_functions(design: ControllerDesign, plant: RadiusPlant, discretized=None):
    """``w -> (L_ten, L_vel)`` of the sampled loops of ``design`` on ``plant`` (its case's gain
    factors); ``discretized``: the design's `discretize` result when at hand."""
    dd = discretized if discretized is not None else discretize(design)

    def f(w):
        w = np.atleast_1d(np.asarray(w, dtype=float))
        return _loops_on(design, dd, plant, w, plant.frequency_response(w))
    return f


def _loops_on(design: ControllerDesign, dd, plant: RadiusPlant, w: np.ndarray, D: np.ndarray):
    """(L_ten, L_vel) on ``w`` from the plant's response ``D`` there."""
    return loops_numeric(D, plant.velocity_gain * dd.velocity.frequency_response(w),
                         plant.tension_gain * dd.tension.frequency_response(w), design.tension_sensor_gain)


def radius_margins(L: np.ndarray, w: np.ndarray, loop: str, radius: str) -> RadiusMargins:
    """Margins of the loop response ``L`` on the grid ``w`` [rad/s]
    (`tapeid.control.margins_from_response`, interpolated between grid points; a sampled
    loop's grid should end at Nyquist, where L is real). The crossover is the lowest frequency
    where ``|L|`` falls through 1."""
    m = margins_from_response(w, L, loop)
    # crossings alternate in direction: the first falls through 1 when |L| starts above it
    down = m.crossovers_rad_s[0 if abs(L[0]) > 1 else 1:][::2]
    wc = down[0] if down else math.inf
    pm = m.pm_deg if m.crossovers_rad_s else math.inf
    pm_w = m.pm_crossover_rad_s if m.crossovers_rad_s else math.nan
    gm_w = m.phase_crossover_rad_s if math.isfinite(m.gm_db) else math.nan
    return RadiusMargins(loop, radius, wc, pm, m.gm_db, m.ms_db, m.disk_margin, pm_w, gm_w, m.ms_rad_s)


def verification_grid(T: float, n: int = 20000, w_min: float = 0.1) -> np.ndarray:
    """Fine log grid from ``w_min`` to Nyquist (included) [rad/s]."""
    return np.geomspace(w_min, math.pi / T, n)


def max_pole_radius(design: ControllerDesign, plant: RadiusPlant, discretized=None) -> float:
    """Largest ``|z|`` of the sampled MIMO closed loop (plant with its delay line, both compensators,
    the case's gain factors; `tapeid.control.sampled_closed_loop`)."""
    return sampled_closed_loop(plant.state_space(), design, (plant.velocity_gain, plant.tension_gain),
                               discretized).worst


def verify(design: ControllerDesign, plants: PlantSet, n: int = 20000) -> Verification:
    """Margins of both loops of ``design`` at every radius of ``plants``, and closed-loop stability."""
    out, poles, cg = [], [], {}
    w = verification_grid(design.sample_time, n)
    dd = discretize(design)
    for p, D in zip(plants.plants, plants.responses(w)):
        for loop, L in zip(LOOPS, _loops_on(design, dd, p, w, D)):
            out.append(replace(radius_margins(L, w, loop, p.label), case=p.case))
        poles.append(max_pole_radius(design, p, dd))
        if p.case and p.goals is not None:
            cg[p.case] = p.goals
    return Verification(tuple(out), tuple(poles), MappingProxyType(cg))


def reference_margins(design: ControllerDesign, plant: RadiusPlant, loop: str, n: int = 3000, disk: bool = True) -> dict:
    """python-control's margins of one broken loop, from its own state-space interconnection.

    The plant is the exact discrete loop of `RadiusPlant.state_space` (the ZOH sample with the
    fitted delay as a delay line of states), the compensators their discretised state spaces; the
    other loop is closed by `control.feedback`. Returns ``{"gm_db", "pm_deg", "wpc", "wgc",
    "disk_margin", "ms_db", "crossover_rad_s"}``: `control.stability_margins` (on the loop's
    frequency response data computed by python-control; the gain margin also at Nyquist, z = -1,
    where a sampled loop is real, and the crossing closest to 0 dB taken, as `verify` does),
    `control.disk_margins` (balanced, skew 0; NaN with ``disk=False``, which saves its time), the
    peak of the sensitivity ``control.feedback(1, L)`` on the grid, and the lowest frequency where
    ``|L|`` falls through 1 (interpolated in log frequency and log magnitude).
    """
    import control  # python-control loads on first use (0.5 s)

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
    dm = control.disk_margins(L, w, skew=0.0)[0] if disk else np.array([math.nan])  # disk=False: not computed
    S = np.abs(control.frequency_response(control.feedback(1, L), w).complex.ravel())
    mag = np.abs(resp.complex.ravel())
    down = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if len(down):
        k = down[0]
        lm0, lm1 = math.log(mag[k]), math.log(mag[k + 1])
        wc = math.exp(math.log(w[k]) + (math.log(w[k + 1]) - math.log(w[k])) * lm0 / (lm0 - lm1))
    else:
        wc = math.nan
    gm_db = 20 * math.log10(gm) if gm and math.isfinite(gm) else math.inf
    # a sampled loop is real at Nyquist (z = -1): negative there, it crosses the negative real axis
    # at the end of the frequency axis, which stability_margins' interior crossings do not include
    L_nyquist = complex(control.evalfr(L, -1.0))
    if L_nyquist.real < 0 and abs(L_nyquist) > 0:
        gm_nyquist = -20 * math.log10(abs(L_nyquist))
        if abs(gm_nyquist) < abs(gm_db):  # the crossing closest to 0 dB, as `verify`
            gm_db, wpc = gm_nyquist, math.pi / T
    return {"gm_db": gm_db, "pm_deg": float(pm),
            "wpc": float(wpc), "wgc": float(wgc), "disk_margin": float(np.min(dm)),
            "ms_db": float(20 * math.log10(np.max(S))), "crossover_rad_s": float(wc)}
