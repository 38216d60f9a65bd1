"""ARC in the lab (section IV): steady runs with and without the ripple cancellation, the ripple
measures of Figs. 9-10, the paper's phase search by instability boundaries (`search_arc_phase`),
and the full-reel run with the automatic phase.

All runs of one comparison go through the mapped closed loop in one call (`ClosedLoop.run`).
The ripple is measured on the true tension after the adaptation has settled:

- ``std``: standard deviation [N] of the tension about its mean (the paper's 58 %);
- ``lines``: amplitude [N] of the tension component locked to each reel's angle (least squares
  on cos/sin of the true reel angle): the lines at the two rotation frequencies of Fig. 9.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tapeid.control import ArcSettings, arc_plant, automatic_arc, raised_cosine
from tapeid.data import Dataset, dataset_in_memory
from tapeid.errors import ParameterError
from tapeid.lab._closedloop import ClosedLoopResult, check_radii_range
from tapeid.lab._experiments import TENSION_SENSOR_STD, Lab, plant_note
from tapeid.lab._measurement import NoiseLevels
from tapeid.model import OperatingPoint

#: Convergence time [s] of the averaged adaptation that `convergent_gains` aims at (not in the paper).
ARC_CONVERGENCE_S = 0.2


@dataclass(frozen=True)
class Ripple:
    """Tension ripple of a record segment.

    Attributes
    ----------
    std : float
        Standard deviation of the true tension [N].
    lines : (float, float)
        Amplitude [N] of the components at reel 1's and reel 2's rotation.
    """

    std: float
    lines: tuple[float, float]


def ripple(res: ClosedLoopResult, start_s: float, stop_s: float | None = None) -> Ripple:
    """`Ripple` of ``res`` between ``start_s`` and ``stop_s`` [s]."""
    t = res.t
    sel = (t >= start_s) & (t < (t[-1] + 1 if stop_s is None else stop_s))
    if sel.sum() < 20:
        raise ParameterError(f"ripple window [{start_s:g}, {stop_s}] s holds {int(sel.sum())} samples; need >= 20")
    T = res["T_true"][sel]
    T = T - T.mean()
    lines = []
    for name in ("theta1", "theta2"):
        th = res[name][sel]
        X = np.column_stack([np.cos(th), np.sin(th), np.ones_like(th)])
        c, *_ = np.linalg.lstsq(X, T, rcond=None)
        lines.append(float(math.hypot(c[0], c[1])))
    return Ripple(float(T.std()), (lines[0], lines[1]))


@dataclass(frozen=True)
class RippleReduction:
    """What ARC took off the ripple of a window: ``std_fraction`` = 1 - std_on/std_off (the
    paper's 58 %) and ``lines_db`` = 20 log10(line_off/line_on) [dB] at reel 1's and reel 2's
    rotation (Fig. 9)."""

    std_fraction: float
    lines_db: tuple[float, float]


def reduction(off: Ripple, on: Ripple) -> RippleReduction:
    """`RippleReduction` of ``on`` against ``off`` (the same window of runs without and with ARC)."""
    return RippleReduction(1.0 - on.std / off.std,
                           tuple(20.0 * math.log10(a / b) for a, b in zip(off.lines, on.lines)))


def convergent_gains(lab: Lab, op: OperatingPoint, convergence_s: float = ARC_CONVERGENCE_S) -> tuple[float, float]:
    """Adaptation gains k_i giving the averaged ARC loop the time constant ``convergence_s`` [s]:
    ``k_i = 2 T/(g_s |P_i| convergence_s)`` (see `tapeid.control._arc`)."""
    pl = arc_plant(lab.model, lab.plant, lab.design, op, lab.closed_loop.effect_params)
    T = lab.design.sample_time
    return tuple(2 * T / (pl.sensor_gain * g * convergence_s) for g in pl.gain_n_per_v)


def automatic(lab: Lab, r1_range: tuple[float, float], area: float, speed: float, tension: float | None = None,
              points: int = 12, convergence_s: float = ARC_CONVERGENCE_S) -> ArcSettings:
    """The automatic ARC of `tapeid.control.automatic_arc` over reel-1 radii ``r1_range`` [m]:
    phases and gains (for ``convergence_s`` at every radius) from the lab's linearised plant."""
    tension = lab.design.reference.tension_n if tension is None else tension
    r1s = np.linspace(min(r1_range), max(r1_range), points)
    settings, _ = automatic_arc(lab.model, lab.plant, lab.design, r1s, area, speed, tension,
                                effect_params=lab.closed_loop.effect_params, convergence_s=convergence_s)
    return settings


def steady_runs(lab: Lab, arcs: Sequence[ArcSettings | None], *, r1: float, r2: float, speed: float,
                duration_s: float, tension: float | None = None, tension_sensor_std: float = TENSION_SENSOR_STD,
                seed: int = 0) -> list[ClosedLoopResult]:
    """One steady run per ARC setting (None: off), from the trimmed point, the same noise in each.

    The settings are not checked against the stability region (`tapeid.control._arc.ArcPlant.check`
    does that; the CLI and `parse_arc` call it), so that an unstable one can be shown diverging.
    """
    cl = lab.closed_loop
    tension = lab.design.reference.tension_n if tension is None else tension
    check_radii_range(lab.plant, r1, r2, speed, duration_s)
    n = int(round(duration_s / cl.dt))
    x0, u0, xc0 = lab.running_state(r1, r2, speed, tension, (1.0, 1.0))
    _, noise = NoiseLevels(tension_sensor_std, 0.0).draw(np.random.default_rng(seed), 1, n)
    out = []
    for a in arcs:  # one call per setting (`ClosedLoop.run` tiles distinct q across samples)
        out += cl.run(x0[None], xc0[None], u0[None], np.full((1, n), speed), np.full((1, n), tension),
                      np.zeros((1, n, 2)), noise, [cl.runtime.parameters(r1, r2, arc=a)])
    return out


__all__ = [
    "Ripple",
    "RippleReduction",
    "arc_steady",
    "automatic",
    "convergent_gains",
    "reduction",
    "ripple",
    "startup_runs",
    "steady_runs",
]


def arc_steady(lab: Lab, arc: ArcSettings | None, *, r1: float, r2: float, speed: float, duration_s: float,
               seed: int = 0, name: str | None = None) -> tuple[ClosedLoopResult, Dataset]:
    """Steady running with ARC (``arc``; None: off) and its dataset (in memory) with the
    feedforward columns ``arc1``, ``arc2`` [V] and the reel angles. Returns ``(result, dataset)``."""
    res = steady_runs(lab, [arc], r1=r1, r2=r2, speed=speed, duration_s=duration_s, seed=seed)[0]
    cols = ("u1", "u2", "omega1", "omega2", "T", "theta1", "theta2", "V", "r1", "r2", "v_ref", "T_ref", "arc1", "arc2")
    meta = {"file": "run-00.csv", "kind": "steady", "arc": arc is not None, "r1": r1, "r2": r2, "ok": res.ok}
    truth = lab.truth(seed, NoiseLevels(TENSION_SENSOR_STD, 0.0), arc_enabled=arc is not None and arc.enabled,
                      arc_k=list(arc.k) if arc else [], arc_phi_deg=list(arc.phi_deg) if arc else [],
                      arc_schedule=[list(r) for r in (arc.schedule or ())] if arc else [])
    notes = (f"Virtual-lab steady running with adaptive ripple cancellation (section IV) "
             f"{'on' if arc else 'off'} at {speed:g} m/s from r1 = {r1 * 1e3:g} mm, r2 = {r2 * 1e3:g} mm."
             + plant_note(lab))
    dataset = dataset_in_memory(name or "arc", lab.design.sample_rate_hz, [(meta, {"t": res.t, **{c: res[c] for c in cols}})],
                                plant=lab.plant.as_dict(),
                                operating_point={"speed": speed, "tension": lab.design.reference.tension_n},
                                truth=truth, notes=notes)
    return res, dataset


def startup_runs(lab: Lab, arcs: Sequence[ArcSettings | None], *, r1: float, r2: float, direction: int = 1,
                 duration_s: float = 2.0, hold_s: float = 0.02, tension_sensor_std: float = TENSION_SENSOR_STD,
                 seed: int = 0) -> list[ClosedLoopResult]:
    """Start-up from rest and run (Fig. 10), one run per ARC setting: ARC waits through the start
    (the schedule's start-up phase) and adapts once the run has settled."""
    if direction not in (1, -1):
        raise ParameterError(f"direction = {direction!r}; expected +1 (onto reel 2) or -1 (onto reel 1)")
    cl = lab.closed_loop
    ref = lab.design.reference
    speed = direction * ref.speed_m_s
    check_radii_range(lab.plant, r1, r2, speed, duration_s)
    n = int(round(duration_s / cl.dt))
    x0, u0 = lab.trimmed_state(r1, r2, 0.0, ref.tension_n)
    xc0 = cl.runtime.initial_state(u0, r1, r2, 0.0, 0.0, v_ref=0.0, settled=True)
    _, noise = NoiseLevels(tension_sensor_std, 0.0).draw(np.random.default_rng(seed), 1, n)
    v_ref = raised_cosine(np.arange(n) * cl.dt, speed, ref.rise_time_s, hold_s)[None]
    out = []
    for a in arcs:
        out += cl.run(x0[None], xc0[None], u0[None], v_ref, np.full((1, n), ref.tension_n), np.zeros((1, n, 2)),
                      noise, [cl.runtime.parameters(r1, r2, arc=a)])
    return out
