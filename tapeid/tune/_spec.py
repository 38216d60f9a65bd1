"""Tuning specs (``tapeid-tune/1``, e.g. ``design/tune.toml``): structure, bounds, plant set, goals.

A spec names a start design (``start``, a ``tapeid-design/1`` file, relative to the spec), the
tunable parameters of its loops with bounds (`tapeid.tune._structure`), the radius cases of the
plant set, the hard goals of each loop (phase margin [deg], gain margin [dB], peak sensitivity
[dB], every loop broken in turn with the other closed, as the paper's sequential loop closing)
and the objective. Every key is checked: unknown keys, lower > upper, a start outside its
bounds, or a bad value raise `ParameterError` naming the key.
"""

from __future__ import annotations

__all__ = [
    "LoopGoals",
    "OBJECTIVES",
    "POSITIONS",
    "PlantCase",
    "RadiusCase",
    "TuneSpec",
    "load_spec",
    "spec_from_dict",
]

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from tapeid.control import LOOPS, ControllerDesign, load_design
from tapeid.errors import ParameterError
from tapeid.files import read_toml
from tapeid.tables import TableReader
from tapeid.tune._structure import TunableParameter, resolve

FORMAT = "tapeid-tune/1"
OBJECTIVES = ("tension_crossover",)
POSITIONS = ("empty", "mid", "full")


@dataclass(frozen=True)
class LoopGoals:
    """Hard goals of one loop: PM >= pm_deg [deg], GM >= gm_db [dB], ``max |S|`` <= ms_db [dB]."""

    pm_deg: float = 45.0
    gm_db: float = 6.0
    ms_db: float = 6.0


@dataclass(frozen=True)
class RadiusCase:
    """A member of the plant set: ``position`` ("empty"/"mid"/"full" reel 1) or radii r1, r2 [m]."""

    label: str
    position: str | None = None
    r1: float | None = None
    r2: float | None = None


@dataclass(frozen=True)
class PlantCase:
    """An operating case of the plant set, applied at every radius.

    ``plant`` overrides nominal plant parameters of the fit (e.g. ``K`` [N/m]: the stiff tape at
    rest, before the air film builds); ``velocity_gain`` and ``tension_gain`` multiply the loop
    gains (the design's gain schedule, section III-B); ``goals`` replace the spec's goals of a
    loop in this case (None: the spec's); ``objective``: the case's tension crossover is bounded
    below by the optimised w_c too.
    """

    label: str
    plant: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    velocity_gain: float = 1.0
    tension_gain: float = 1.0
    goals: Mapping[str, LoopGoals] | None = None
    objective: bool = False


@dataclass(frozen=True)
class TuneSpec:
    """A validated tuning spec.

    Attributes
    ----------
    start : ControllerDesign
        The design whose structure is tuned (and the starting values).
    parameters : tuple of TunableParameter
    radii : tuple of RadiusCase
    goals : mapping loop -> LoopGoals
    hold_velocity_crossover : bool
        Keep the velocity crossover at every radius at least at the start design's.
    velocity_max_ratio : float or None
        ... and at most this factor above it.
    tension_gain_hold_rad_s : float or None
        Keep ``|L_ten|`` at least at the start design's at every frequency below this [rad/s], for
        every member of the plant set (the low-frequency tension regulation of the start-up),
        times ``tension_gain_hold_fraction``.
    cases : tuple of PlantCase
    w_min, w_max_fraction : float
        Frequency grid from ``w_min`` [rad/s] to ``w_max_fraction`` of Nyquist, ``points`` log-spaced.
    starts, seed, max_iter : int
        NLP starts (in the order of `tapeid.tune.tune`: the convex layer's start, the detuned
        start design, the start design, then random points in the bounds), RNG seed, IPOPT iterations.
    convex_start : bool
        Add the convex layer's result as a start.
    """

    name: str
    source: str
    start_path: Path
    start: ControllerDesign
    objective: str
    parameters: tuple[TunableParameter, ...]
    radii: tuple[RadiusCase, ...]
    goals: Mapping[str, LoopGoals]
    hold_velocity_crossover: bool
    required_effects: tuple[str, ...]
    speed: float | None
    tension: float | None
    w_min: float
    w_max_fraction: float
    points: int
    starts: int
    seed: int
    max_iter: int
    convex_start: bool
    description: str = ""
    cases: tuple[PlantCase, ...] = ()
    velocity_max_ratio: float | None = None
    tension_gain_hold_rad_s: float | None = None
    tension_gain_hold_fraction: float = 1.0


def spec_from_dict(data: Mapping[str, Any], source: str = "<spec>", base: Path | None = None) -> TuneSpec:
    """Validate a parsed spec table; ``base`` is the folder ``start`` is relative to."""
    c = TableReader(source)
    top = c.table(data, "top level")
    c.keys(top, "top level", required=("format", "name", "start", "plant", "parameters"),
           optional=("description", "objective", "goals", "grid", "solver"))
    if top["format"] != FORMAT:
        raise c.fail("format", f"{top['format']!r}; expected {FORMAT!r}")
    for k in ("name", "description", "start"):
        if not isinstance(top.get(k, ""), str):
            raise c.fail(k, f"{top[k]!r} is not a string")
    objective = top.get("objective", OBJECTIVES[0])
    if objective not in OBJECTIVES:
        raise c.fail("objective", f"{objective!r}; valid objectives are {list(OBJECTIVES)}")
    start_path = Path(top["start"])
    if not start_path.is_absolute():
        start_path = (base or Path.cwd()) / start_path
    if not start_path.is_file():
        where = "" if Path(top["start"]).is_absolute() else \
            f" (a relative start is resolved against the spec's own folder, {(base or Path.cwd()).resolve()})"
        raise c.fail("start", f"{top['start']!r}: no design file {start_path.resolve()}{where}; expected a "
                              f"tapeid-design/1 file such as design/paper.toml")
    start = load_design(start_path)

    pl = c.table(top["plant"], "[plant]")
    c.keys(pl, "[plant]", required=("radius",), optional=("speed_m_s", "tension_n", "required_effects", "case"))
    speed = c.number(pl, "speed_m_s", "[plant]", -50.0, 50.0) if "speed_m_s" in pl else None
    tension = c.number(pl, "tension_n", "[plant]", 1e-6, 100.0) if "tension_n" in pl else None
    req = pl.get("required_effects", [])
    if not isinstance(req, list) or not all(isinstance(e, str) for e in req):
        raise c.fail("[plant].required_effects", f"{req!r}; expected a list of effect names")
    raw = pl["radius"]
    if not isinstance(raw, list) or not raw:
        raise c.fail("[[plant.radius]]", "expected one or more radius cases")
    radii = []
    for i, rd in enumerate(raw):
        key = f"[[plant.radius]] #{i + 1}"
        rd = c.table(rd, key)
        c.keys(rd, key, required=("label",), optional=("position", "r1_mm", "r2_mm"))
        if not isinstance(rd["label"], str):
            raise c.fail(f"{key}.label", "expected a string")
        if "position" in rd:
            if "r1_mm" in rd or "r2_mm" in rd:
                raise c.fail(key, "give either 'position' or 'r1_mm' and 'r2_mm', not both")
            if rd["position"] not in POSITIONS:
                raise c.fail(f"{key}.position", f"{rd['position']!r}; expected one of {list(POSITIONS)}")
            radii.append(RadiusCase(rd["label"], rd["position"]))
        else:
            if not ("r1_mm" in rd and "r2_mm" in rd):
                raise c.fail(key, "expected 'position' or both 'r1_mm' and 'r2_mm'")
            radii.append(RadiusCase(rd["label"], None, c.number(rd, "r1_mm", key, 1e-3, 1e4) * 1e-3,
                                    c.number(rd, "r2_mm", key, 1e-3, 1e4) * 1e-3))

    gd = c.table(top.get("goals", {}), "[goals]")
    c.keys(gd, "[goals]", optional=LOOPS + ("hold_velocity_crossover", "velocity_crossover_max_ratio",
                                             "hold_tension_gain_below_rad_s", "hold_tension_gain_fraction"))
    hold = gd.get("hold_velocity_crossover", True)
    if not isinstance(hold, bool):
        raise c.fail("[goals].hold_velocity_crossover", f"{hold!r}; expected true or false")
    vmax = c.number(gd, "velocity_crossover_max_ratio", "[goals]", 1.05, 100.0) \
        if "velocity_crossover_max_ratio" in gd else None
    lf_hold = c.number(gd, "hold_tension_gain_below_rad_s", "[goals]", 1e-3, 1e4) \
        if "hold_tension_gain_below_rad_s" in gd else None
    lf_frac = c.number(gd, "hold_tension_gain_fraction", "[goals]", 1e-3, 10.0, default=1.0)
    if vmax is not None and not hold:
        raise c.fail("[goals].velocity_crossover_max_ratio", "needs hold_velocity_crossover = true")

    def loop_goals(g: Mapping, key: str, base: LoopGoals | None = None) -> LoopGoals:
        g = c.table(g, key)
        c.keys(g, key, optional=("pm_deg", "gm_db", "ms_db"))
        b = base or LoopGoals()
        return LoopGoals(c.number(g, "pm_deg", key, 0.0, 89.0, default=b.pm_deg),
                         c.number(g, "gm_db", key, 0.0, 40.0, default=b.gm_db),
                         c.number(g, "ms_db", key, 0.1, 40.0, default=b.ms_db))

    goals = {lp: loop_goals(gd.get(lp, {}), f"[goals.{lp}]") for lp in LOOPS}

    cases = []
    raw_cases = pl.get("case", [])
    if not isinstance(raw_cases, list):
        raise c.fail("[[plant.case]]", "expected an array of tables")
    for i, cd in enumerate(raw_cases):
        key = f"[[plant.case]] #{i + 1}"
        cd = c.table(cd, key)
        c.keys(cd, key, required=("label",), optional=("plant", "velocity_gain", "tension_gain", "goals", "objective"))
        if not isinstance(cd["label"], str) or not cd["label"]:
            raise c.fail(f"{key}.label", "expected a non-empty string")
        over = c.table(cd.get("plant", {}), f"{key}.plant")
        for k in over:
            c.number(over, k, f"{key}.plant", 1e-12, 1e12)
        cg = None
        if "goals" in cd:
            gt = c.table(cd["goals"], f"{key}.goals")
            c.keys(gt, f"{key}.goals", optional=LOOPS)
            cg = MappingProxyType({lp: loop_goals(gt.get(lp, {}), f"{key}.goals.{lp}", goals[lp]) for lp in LOOPS})
        obj = cd.get("objective", False)
        if not isinstance(obj, bool):
            raise c.fail(f"{key}.objective", f"{obj!r}; expected true or false")
        cases.append(PlantCase(cd["label"], MappingProxyType({k: float(v) for k, v in over.items()}),
                               c.number(cd, "velocity_gain", key, 1e-3, 1e3, default=1.0),
                               c.number(cd, "tension_gain", key, 1e-3, 1e3, default=1.0), cg, obj))

    gr = c.table(top.get("grid", {}), "[grid]")
    c.keys(gr, "[grid]", optional=("w_min_rad_s", "w_max_fraction_of_nyquist", "points"))
    w_min = c.number(gr, "w_min_rad_s", "[grid]", 1e-3, 1e3, default=1.0)
    w_frac = c.number(gr, "w_max_fraction_of_nyquist", "[grid]", 0.1, 0.999, default=0.98)
    points = c.number(gr, "points", "[grid]", 20, 20000, default=300, integer=True)
    if w_min >= w_frac * math.pi * start.sample_rate_hz:
        raise c.fail("[grid].w_min_rad_s", f"{w_min:g} rad/s is above the top of the grid")

    so = c.table(top.get("solver", {}), "[solver]")
    c.keys(so, "[solver]", optional=("starts", "seed", "max_iter", "convex_start"))
    starts = c.number(so, "starts", "[solver]", 1, 1000, default=3, integer=True)
    seed = c.number(so, "seed", "[solver]", 0, 2**31, default=0, integer=True)
    max_iter = c.number(so, "max_iter", "[solver]", 1, 10000, default=200, integer=True)
    convex = so.get("convex_start", True)
    if not isinstance(convex, bool):
        raise c.fail("[solver].convex_start", f"{convex!r}; expected true or false")

    pt = c.table(top["parameters"], "[parameters]")
    c.keys(pt, "[parameters]", optional=LOOPS)
    params = []
    for lp in LOOPS:
        for path, bd in c.table(pt.get(lp, {}), f"[parameters.{lp}]").items():
            key = f"[parameters.{lp}].\"{path}\""
            p = resolve(start, lp, path, f"{source}: {key}")
            bd = c.table(bd, key)
            c.keys(bd, key, required=("lower", "upper"), optional=("start",))
            lo = c.number(bd, "lower", key, 1e-9, 1e9)
            hi = c.number(bd, "upper", key, 1e-9, 1e9)
            if lo > hi:
                raise c.fail(key, f"lower = {lo:g} > upper = {hi:g}")
            if p.quantity in ("zeta", "re_over_im") and p.kind == "zeros" and hi >= 1.0:
                raise c.fail(f"{key}.upper", f"{hi:g}; a tuned notch needs re_over_im (or zeta) < 1")
            st = c.number(bd, "start", key, 1e-9, 1e9, default=p.start)
            if not lo <= st <= hi:
                raise c.fail(key, f"start value {st:g} (from {'the spec' if 'start' in bd else 'the start design'}) "
                                  f"is outside [lower, upper] = [{lo:g}, {hi:g}]")
            params.append(TunableParameter(p.loop, p.path, lo, hi, st, p.section, p.kind, p.index, p.quantity))
    if not params:
        raise c.fail("[parameters]", "no tunable parameter given")
    return TuneSpec(top["name"], source, start_path, start, objective, tuple(params), tuple(radii),
                    MappingProxyType(goals), hold,
                    tuple(req), speed, tension, w_min, w_frac, points, starts, seed, max_iter, convex,
                    top.get("description", ""), tuple(cases), vmax, lf_hold, lf_frac)


def load_spec(path: str | os.PathLike) -> TuneSpec:
    """Read and validate a tuning spec file (`ParameterError` naming the file and key)."""
    path = Path(path)
    data = read_toml(path, "tuning spec", ParameterError)
    return spec_from_dict(data, str(path), path.parent)
