"""How an ARC setting is chosen on the lab: the paper's phase search (section IV), or a setting
given by name or numbers (`parse_arc`, what ``tapeid lab run --arc`` takes).

"The phase of the plant was determined by manually setting each phi and searching for the two
corresponding instability boundaries. The actual phase of the plant is close to the average of
these two measurements." `search_arc_phase` does this by experiment on the lab: one reel's ARC
alone at the paper's gain, a short run per trial phase, the growth rate of that reel's ripple line
from a log-linear fit; the boundaries are where the rate changes sign. The model's own region
(`tapeid.control._arc`) is kept beside the result for comparison; the search never uses it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tapeid.control import PAPER_ARC, ArcSettings, arc_plant
from tapeid.errors import ParameterError, SolverError
from tapeid.lab._arc_experiments import automatic, steady_runs
from tapeid.lab._closedloop import ClosedLoopResult
from tapeid.lab._experiments import Lab
from tapeid.model import OperatingPoint

#: Length [s] of one trial run of the phase search (the radii drift by under 0.5 mm at 5 m/s).
SEARCH_TRIAL_S = 2.0
#: Windows [s] in which a trial's ripple line is measured (8 revolutions of reel 2 at 40 Hz).
SEARCH_WINDOW_S = 0.2


@dataclass(frozen=True)
class PhaseTrial:
    """One trial of the phase search: ``phi_deg`` [deg] and the growth rate [1/s] of the reel's
    ripple line it gave (> 0: the ARC diverges, < 0: it adapts)."""

    phi_deg: float
    rate_per_s: float


@dataclass(frozen=True)
class PhaseSearch:
    """The outcome of `search_arc_phase` for one reel.

    Attributes
    ----------
    reel : int
    k : float
        Adaptation gain of the trials [1/(V sample)].
    operating_point : OperatingPoint
        Where the trials started.
    boundaries_deg : (float, float)
        The instability boundaries [deg] found on the lab: ARC adapts for phi from the first
        to the second, going up (mod 360).
    phi_deg : float
        Their average [deg], wrapped to (-180, 180]: the paper's choice of phi_i.
    trials : tuple of PhaseTrial
        Every trial, in the order run.
    model_region_deg : (float, float) or None
        The stable interval of phi [deg] at this k computed by `tapeid.control._arc`
        (`ArcPlant.stable_phases`) on the linearised plant, for comparison.
    model_phase_deg : float
        The linearised plant's phase psi_i [deg] (what `automatic_arc` would set).
    """

    reel: int
    k: float
    operating_point: OperatingPoint
    boundaries_deg: tuple[float, float]
    phi_deg: float
    trials: tuple[PhaseTrial, ...]
    model_region_deg: tuple[float, float] | None
    model_phase_deg: float

    def summary(self) -> str:
        lo, hi = self.boundaries_deg
        model = "none" if self.model_region_deg is None else \
            f"({self.model_region_deg[0]:.1f}, {self.model_region_deg[1]:.1f})"
        return (f"reel {self.reel}, k = {self.k:g}: lab boundaries phi = {lo:.1f} and {hi:.1f} deg "
                f"({len(self.trials)} trials) -> phi_{self.reel} = {self.phi_deg:.1f} deg; model region {model} "
                f"deg, model phase {self.model_phase_deg:.1f} deg")


def _wrap(deg: float) -> float:
    return float(180.0 - (180.0 - deg) % 360.0)  # to (-180, 180]


def line_growth_rate(res: ClosedLoopResult, reel: int, start_s: float = 0.1,
                     window_s: float = SEARCH_WINDOW_S) -> float:
    """Growth rate [1/s] of the ripple line at reel ``reel``'s rotation in a run.

    The line's amplitude is fitted (least squares on cos/sin of both reel angles and a constant)
    on the *measured* tension in successive windows of ``window_s`` from ``start_s``; the rate
    is the slope of a straight line through the log amplitudes. The line left after the ARC has
    converged is proportional to the distance of its weights from the cancelling ones, so the
    slope is the rate of the slowest ARC mode: it changes sign at an instability boundary. The
    fit stops at the first window whose amplitude leaves [1/4, 4] times the first one (a line
    decayed into the noise, or a growing one that the tension limits would bend).
    """
    t = res.t
    starts = np.arange(start_s, t[-1] - window_s + 1e-9, window_s)
    if len(starts) < 3:
        raise ParameterError(f"a run of {t[-1]:g} s holds {len(starts)} windows of {window_s:g} s; need >= 3")
    amps = []
    for a in starts:
        sel = (t >= a) & (t < a + window_s)
        th1, th2 = res["theta1"][sel], res["theta2"][sel]
        X = np.column_stack([np.cos(th1), np.sin(th1), np.cos(th2), np.sin(th2), np.ones_like(th1)])
        c, *_ = np.linalg.lstsq(X, res["T"][sel], rcond=None)
        amps.append(math.hypot(c[2 * reel - 2], c[2 * reel - 1]))
        if len(amps) >= 2 and not amps[0] / 4 <= amps[-1] <= 4 * amps[0]:
            break
    tc = starts[:len(amps)] + window_s / 2
    return float(np.polyfit(tc, np.log(amps), 1)[0])


def search_arc_phase(lab: Lab, reel: int, *, r1: float, r2: float, speed: float, k: float = 0.06,
                     coarse_deg: float = 30.0, tol_deg: float = 1.0, trial_s: float = SEARCH_TRIAL_S,
                     seed: int = 0) -> PhaseSearch:
    """The paper's search for reel ``reel``'s regressor phase, run on the lab.

    Reel ``reel``'s ARC alone (the other's off) at gain ``k`` is run for ``trial_s`` from the
    trimmed point (r1, r2 [m], speed [m/s]) at each phi of a scan every ``coarse_deg``; the sign
    of `line_growth_rate` brackets the two instability boundaries, each is bisected to
    ``tol_deg`` and then placed by linear interpolation of the rate between its bracket's ends.
    phi is their average (section IV). Nothing here uses the model's phase; the model's region
    is only evaluated for comparison (`PhaseSearch.model_region_deg`).
    """
    if reel not in (1, 2):
        raise ParameterError(f"reel = {reel!r}; expected 1 or 2")
    if isinstance(k, bool) or not (isinstance(k, (int, float)) and 0 < k <= 10):
        raise ParameterError(f"k = {k!r}; expected an adaptation gain in (0, 10]")
    if not (0 < tol_deg < coarse_deg <= 90 and (360.0 / coarse_deg).is_integer()):
        raise ParameterError(f"coarse_deg = {coarse_deg!r}, tol_deg = {tol_deg!r}; expected 0 < tol < coarse <= 90 "
                             "with coarse dividing 360")
    trials: list[PhaseTrial] = []

    def rate(phi: float) -> float:
        arc = ArcSettings(phi_deg=(phi, 0.0) if reel == 1 else (0.0, phi), k=(k, 0.0) if reel == 1 else (0.0, k))
        try:
            res = steady_runs(lab, [arc], r1=r1, r2=r2, speed=speed, duration_s=trial_s, seed=seed)[0]
            growth = line_growth_rate(res, reel)
        except SolverError as err:
            if err.status != "diverged":
                raise
            growth = math.inf  # the tape went slack and the simulation blew up: unstable
        trials.append(PhaseTrial(float(phi), growth))
        return trials[-1].rate_per_s

    grid = np.arange(-180.0, 180.0, coarse_deg)
    rates = [rate(p) for p in grid]
    n = len(grid)
    # going up in phi: a stable -> unstable change is the upper boundary, the reverse the lower
    ups = [j for j in range(n) if rates[j] < 0 <= rates[(j + 1) % n]]
    downs = [j for j in range(n) if rates[j] >= 0 > rates[(j + 1) % n]]
    if len(ups) != 1 or len(downs) != 1:
        raise SolverError(f"reel {reel}: the scan every {coarse_deg:g} deg at k = {k:g} found {len(downs)} lower and "
                          f"{len(ups)} upper instability boundaries; expected one of each (rates "
                          + ", ".join(f"{p:g}: {r:.3f}" for p, r in zip(grid, rates)) + " 1/s)", "no single region")

    def boundary(j: int) -> float:
        a, b = grid[j], grid[j] + coarse_deg
        ra, rb = rates[j], rates[(j + 1) % n]
        while b - a > tol_deg:
            m = 0.5 * (a + b)
            rm = rate(m)
            a, ra, b, rb = (m, rm, b, rb) if (rm < 0) == (ra < 0) else (a, ra, m, rm)
        if not (math.isfinite(ra) and math.isfinite(rb)):
            return 0.5 * (a + b)
        return a + (b - a) * ra / (ra - rb)  # the zero of the rate between a and b

    lo, hi = _wrap(boundary(downs[0])), _wrap(boundary(ups[0]))
    width = (hi - lo) % 360.0
    op = OperatingPoint(r1, r2, speed, lab.design.reference.tension_n)
    pl = arc_plant(lab.model, lab.plant, lab.design, op, lab.closed_loop.effect_params)
    region = pl.stable_phases(reel, k, step_deg=0.5)
    return PhaseSearch(reel, float(k), op, (lo, hi), _wrap(lo + width / 2), tuple(trials),
                       None if region is None else (float(region[0]), float(region[1])), pl.phase_deg[reel - 1])


def search_arc_phases(lab: Lab, *, r1: float, r2: float, speed: float, k: tuple[float, float] = (0.06, 0.06),
                      **options) -> tuple[PhaseSearch, PhaseSearch]:
    """`search_arc_phase` for both reels (``options`` are passed on)."""
    return tuple(search_arc_phase(lab, reel, r1=r1, r2=r2, speed=speed, k=k[reel - 1], **options) for reel in (1, 2))


def searched_arc(searches: Sequence[PhaseSearch]) -> ArcSettings:
    """The ARC setting of the paper's procedure: each reel's phi from its search, its k."""
    by_reel = {s.reel: s for s in searches}
    if sorted(by_reel) != [1, 2]:
        raise ParameterError("searched_arc needs one PhaseSearch per reel (1 and 2)")
    return ArcSettings(phi_deg=(by_reel[1].phi_deg, by_reel[2].phi_deg), k=(by_reel[1].k, by_reel[2].k))


__all__ = [
    "PhaseSearch",
    "PhaseTrial",
    "line_growth_rate",
    "parse_arc",
    "search_arc_phase",
    "search_arc_phases",
    "searched_arc",
]


def parse_arc(text: str, lab: Lab, r1: float, r2: float, speed: float) -> ArcSettings | None:
    """An ARC setting from the CLI: ``off``, ``paper`` (section IV's numbers), ``search`` (the
    paper's procedure: phi_i from the lab's instability boundaries at k = 0.06, `search_arc_phase`),
    ``auto`` (the automatic phase at these radii, scheduled over the whole reel) or
    ``PHI1,PHI2[:K1,K2]`` [deg][, gains].

    A fixed setting is checked against the stability region at ``(r1, r2, speed)``.
    """
    if not isinstance(text, str):
        raise ParameterError(f"ARC setting {text!r}; expected off, paper, search, auto or PHI1,PHI2[:K1,K2]")
    text = text.strip()
    if text == "off":
        return None
    tension = lab.design.reference.tension_n
    op = OperatingPoint(r1, r2, speed, tension)
    if text == "auto":
        area = r1**2 + r2**2
        margin = 1e-5  # [m], keeps both radii inside the reel after rounding
        lo = max(lab.plant.r_inner, math.sqrt(max(area - lab.plant.r_outer**2, 0.0))) + margin
        hi = min(lab.plant.r_outer, math.sqrt(area - lab.plant.r_inner**2)) - margin
        return automatic(lab, (lo, hi), area, speed, tension)
    if text == "search":
        return searched_arc(search_arc_phases(lab, r1=r1, r2=r2, speed=speed))
    if text == "paper":
        settings = PAPER_ARC
    else:
        phis, _, ks = text.partition(":")
        try:
            phi = tuple(float(v) for v in phis.split(","))
            k = tuple(float(v) for v in ks.split(",")) if ks else (0.06, 0.06)
        except ValueError:
            raise ParameterError(f"ARC setting {text!r}: expected off, paper, search, auto or PHI1,PHI2[:K1,K2] "
                                 "(numbers)") from None
        if len(phi) != 2 or len(k) != 2:
            raise ParameterError(f"ARC setting {text!r}: give two phases [deg] and optionally two gains")
        settings = ArcSettings(phi_deg=phi, k=k)
    arc_plant(lab.model, lab.plant, lab.design, op, lab.closed_loop.effect_params).check(settings)
    return settings
