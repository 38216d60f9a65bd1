"""Faults in the virtual lab (section V): the initialisation tests, the run-time checks at work,
and the ``fault`` experiment whose dataset goes with an ``events.csv``.

The faults (`FAULTS`), each switched on at a time ``at`` [s] of the run:

- ``encoder_disconnect``: reel 1's encoder count freezes (Fig. 11);
- ``tape_break``: the tape parts (K, D -> 0);
- ``unthreaded``: the tape is not threaded (K, D -> 0 from power-up);
- ``guide_stiction``: the tape drags on a guide (`tapeid.model.GuideStiction`);
- ``sensor_offset``: the tension sensor reads ``SENSOR_OFFSET_N`` too much;
- ``amplifier_failure``: reel 1's motor amplifier gives no torque.

A fault present at power-up (``at = 0``, the default of the last four but tape_break) meets the
initialisation tests (section V-A); the drive does not start when they fail, and the user is
told the fault's name. Otherwise the drive starts (the raised cosine of section III-B) with the
run-time tests on (`tapeid.control.MonitorSettings`), and the fault comes at ``at``.

``fault(lab, name, at_s)`` returns the dataset in memory (run 0: the initialisation tests; run 1:
the run, when the drive started) and the events; the edge writes them
(`tapeid.artefacts.write_fault_dataset`), the events as ``events.csv`` with columns ``t`` [s],
``test``, ``fault``, ``action``: one row per check that fired (header only when none did). The ``t`` of an
initialisation-test row (``test = init:NAME``) is the time in run 0 at which that test ended; of a
run-time row, the time in run 1. Limits of the diagnosis (`tapeid.control._faults`): a trip in a
start or stop transition is named ``guide_stiction``; a sensor offset that appears in mid-run is
not seen by the run-time checks (the tension loop holds the offset reading), only by the
initialisation tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tapeid.control import (
    ACTIONS,
    ENCODER_COUNTS,
    ControllerDesign,
    InitReport,
    InitTestSettings,
    MonitorSettings,
    check_name,
    evaluate_init_tests,
    fault_name,
    raised_cosine,
)
from tapeid.data import Dataset, dataset_in_memory
from tapeid.errors import ParameterError
from tapeid.lab._calibration import PAPER_FIG4_EFFECTS
from tapeid.lab._closedloop import FAULT_ROWS, ClosedLoop, ClosedLoopResult
from tapeid.lab._experiments import TENSION_SENSOR_STD, Lab, plant_note
from tapeid.lab._measurement import NoiseLevels
from tapeid.model import DEFAULT_OPERATING_POINT, GuideStiction, PlantParameters, TransportModel, build_effects

FAULTS = ("encoder_disconnect", "tape_break", "unthreaded", "guide_stiction", "sensor_offset", "amplifier_failure")
#: Default time of each fault [s]: in mid-run, or present at power-up.
DEFAULT_AT_S = {"encoder_disconnect": 0.6, "tape_break": 0.6, "amplifier_failure": 0.6, "unthreaded": 0.0,
                "guide_stiction": 0.0, "sensor_offset": 0.0}
#: Offset [N] of the ``sensor_offset`` fault.
SENSOR_OFFSET_N = 0.1
#: Guide friction [N] of the ``guide_stiction`` fault.
GUIDE_STICTION_N = 0.35
#: Tension [N] left on the tape when the drive was switched off (the start of the initialisation tests).
INIT_TENSION_N = 0.1
EVENT_COLUMNS = ("t", "test", "fault", "action")
RUN_COLUMNS = ("u1", "u2", "omega1", "omega2", "T", "V", "r1", "r2", "v_ref", "T_ref", "obs1", "obs2", "mode",
               "test", "fault")


@dataclass(frozen=True)
class FaultEvent:
    """A check that fired: time [s], which check, the fault it named ("" if none), what was done."""

    t: float
    test: str
    fault: str
    action: str


def first_fault(events: Sequence[FaultEvent]) -> str:
    """The first fault named by any of ``events`` ("" when none)."""
    return next((e.fault for e in events if e.fault), "")


@dataclass(frozen=True)
class FaultResult:
    """What the ``fault`` experiment produced.

    Attributes
    ----------
    fault : str or None
        The fault injected (None: a nominal run).
    at_s : float
    init : InitReport
    run : ClosedLoopResult or None
        The run, when the initialisation tests passed.
    events : tuple of FaultEvent
    dataset : Dataset
        The initialisation tests (run 0) and the run (run 1) as a dataset (in memory).
    """

    fault: str | None
    at_s: float
    init: InitReport
    run: ClosedLoopResult | None
    events: tuple[FaultEvent, ...]
    dataset: Dataset

    @property
    def detected(self) -> str:
        """The first fault named by any check ("" when none)."""
        return first_fault(self.events)

    def summary(self) -> str:
        lines = [f"fault experiment: {self.fault or 'no fault'} at {self.at_s:g} s", self.init.describe()]
        if self.run is None:
            lines.append("  the drive was not started")
        lines += [f"  t = {e.t:.3f} s: {e.test} -> {e.fault or '(undiagnosed)'}; {e.action}" for e in self.events]
        if not self.events:
            lines.append("  no check fired")
        return "\n".join(lines)


def fault_lab(design: ControllerDesign, effects: Sequence[str] = PAPER_FIG4_EFFECTS,
              plant: PlantParameters | None = None, compile: bool = True,
              stiction_n: float = GUIDE_STICTION_N, label: str = "") -> Lab:
    """A `Lab` whose model carries the (disengaged) guide-stiction effect, so that every fault can
    be switched on; with no fault it runs exactly as ``Lab.create(design, effects)``."""
    if isinstance(effects, str):
        effects = [effects]
    plant = plant or PlantParameters()
    objs, values = build_effects(effects)
    values.update({f"{GuideStiction.name}.F_s": stiction_n, f"{GuideStiction.name}.{GuideStiction.switch}": 0.0})
    model = TransportModel([*objs, GuideStiction()])
    return Lab(design, plant, tuple(effects), ClosedLoop(model, design, plant, values, compile=compile), label)


def check_fault(name: object, at_s: object, duration_s: float) -> tuple[str, float]:
    """``(name, at)`` checked: a known fault and a time within the run; `ParameterError` otherwise."""
    if name not in FAULTS:
        raise ParameterError(f"unknown fault {name!r}; valid faults are {', '.join(FAULTS)}")
    at = DEFAULT_AT_S[name] if at_s is None else at_s
    if name == "unthreaded" and at != 0:
        raise ParameterError(f"fault time --at {at!r} s: an unthreaded tape is a power-up fault (--at 0); "
                             "a tape that parts in mid-run is tape_break")
    if isinstance(at, bool) or not isinstance(at, (int, float)) or not math.isfinite(at) or not 0 <= at < duration_s:
        raise ParameterError(f"fault time --at {at!r} s; expected a time in [0, {duration_s:g}) s, the run's "
                             f"duration (0: present at power-up)")
    return name, float(at)


def fault_rows(name: str | None, at_s: float, n: int, dt: float) -> np.ndarray:
    """The fault switches (`FAULT_ROWS`) of ``n`` samples: fault ``name`` on from ``at_s`` [s]."""
    rows = np.zeros((n, len(FAULT_ROWS)))
    if name is None:
        return rows
    on = np.arange(n) * dt >= at_s - 1e-12
    col = {"encoder_disconnect": "encoder1", "tape_break": "tape_break", "unthreaded": "tape_break",
           "amplifier_failure": "amplifier1", "sensor_offset": "sensor_offset_n", "guide_stiction": "guide_stiction"}[name]
    rows[on, FAULT_ROWS.index(col)] = SENSOR_OFFSET_N if name == "sensor_offset" else 1.0
    return rows


def monitor_events(res: ClosedLoopResult) -> tuple[FaultEvent, ...]:
    """The checks that fired in a run, from the controller's logged codes (one event per change)."""
    codes = np.column_stack([res["mode"], res["test"], res["fault"]])
    prev = np.vstack([np.zeros((1, 3)), codes[:-1]])
    idx = np.nonzero(np.any(codes != prev, axis=1))[0]
    return tuple(FaultEvent(float(res.t[k]), check_name(codes[k, 1]), fault_name(codes[k, 2]),
                            ACTIONS[int(round(codes[k, 0]))]) for k in idx)


# --------------------------------------------------------------------------- run time

def run_time(lab: Lab, faults: Sequence[tuple[str | None, float]], *, r1: float = DEFAULT_OPERATING_POINT.r1,
             r2: float = DEFAULT_OPERATING_POINT.r2,
             duration_s: float = 1.2, hold_s: float = 0.02, monitor: MonitorSettings | None = None,
             tension_sensor_std: float = TENSION_SENSOR_STD, seed: int = 0,
             angles: Sequence[tuple[float, float]] | None = None) -> list[ClosedLoopResult]:
    """Start-and-run cycles with the run-time tests on: one run per ``(fault or None, at_s)``.

    From rest at the design's tension, the raised cosine to the design's speed after ``hold_s``;
    every run in one call of the mapped closed loop, each with its own sensor noise and, given
    ``angles``, its own start angles (theta1, theta2) [rad] of the reels (where the eccentric
    packs' high points start).
    """
    cl = lab.closed_loop
    ref = lab.design.reference
    n = int(round(duration_s / cl.dt))
    k = len(faults)
    if k == 0:
        raise ParameterError("run_time needs at least one run")
    x0, u0 = lab.trimmed_state(r1, r2, 0.0, ref.tension_n)
    angles = [(0.0, 0.0)] * k if angles is None else [tuple(map(float, a)) for a in angles]
    if len(angles) != k:
        raise ParameterError(f"{len(angles)} start angles for {k} runs")
    names = lab.model.state_names
    x0s = np.repeat(x0[None], k, axis=0)
    x0s[:, names.index("theta1")] = [a[0] for a in angles]
    x0s[:, names.index("theta2")] = [a[1] for a in angles]
    xc0s = np.array([cl.runtime.initial_state(u0, r1, r2, 0.0, 0.0, a[0], a[1], v_ref=0.0, settled=True)
                     for a in angles])
    q = cl.runtime.parameters(r1, r2, monitor=monitor or MonitorSettings())
    _, noise = NoiseLevels(tension_sensor_std, 0.0).draw(np.random.default_rng(seed), k, n)
    t = np.arange(n) * cl.dt
    v_ref = np.repeat(raised_cosine(t, ref.speed_m_s, ref.rise_time_s, hold_s)[None], k, axis=0)
    rows = np.stack([fault_rows(name, at, n, cl.dt) for name, at in faults])
    rep = lambda a: np.repeat(a[None], k, axis=0)  # noqa: E731
    return cl.run(x0s, xc0s, rep(u0), v_ref, np.full((k, n), ref.tension_n), np.zeros((k, n, 2)), noise,
                  [q] * k, faults=rows)


# --------------------------------------------------------------------------- initialisation tests

def init_tests(lab: Lab, fault: str | None = None, *, r1: float = DEFAULT_OPERATING_POINT.r1,
               r2: float = DEFAULT_OPERATING_POINT.r2,
               settings: InitTestSettings | None = None, area: float | None = None,
               tension_sensor_std: float = TENSION_SENSOR_STD, seed: int = 0) -> tuple[InitReport, dict]:
    """Run the three initialisation tests of section V-A open loop on the lab plant.

    The drive was left with ``INIT_TENSION_N`` on the tape. (1) Both currents zero for
    ``settle_s``; (2) opposite-polarity ramps ``u1 = -s T_r r1/Kt``, ``u2 = s T_r r2/Kt``, s from 0
    to 1 (the static tension is then ``s T_r``); (3) the same held plus ``beta (v/r_i)/Kt`` on
    each reel, spooling the tape at v onto reel 2 for about a quarter revolution of reel 1; the
    radii come from the encoder angles (eqs. (33)-(34)) with ``area`` = r1^2 + r2^2 (default:
    that of the noted radii). ``r1``, ``r2`` [m] are the radii noted before the run (Appendix
    C). ``fault``, if given, is present throughout. Returns the report and the record
    (``t``, ``u1``, ``u2``, ``omega1``, ``omega2``, ``T``).
    """
    s = settings or InitTestSettings()
    if fault is not None:
        check_fault(fault, 0.0, 1.0)
    cl = lab.closed_loop
    dt, plant = cl.dt, lab.plant
    n1, n2, n3 = (int(round(v / dt)) for v in (s.settle_s, s.ramp_s, s.spool_s))
    n = n1 + n2 + n3
    t = np.arange(n) * dt
    sc = np.concatenate([np.zeros(n1), np.arange(n2) / n2, np.ones(n3)])
    Kt, beta = plant.Kt, plant.beta
    u = np.column_stack([-sc * s.ramp_tension_n * r1 / Kt, sc * s.ramp_tension_n * r2 / Kt])
    spool = t >= (n1 + n2) * dt - 1e-12
    u[spool, 0] += beta * (s.spool_speed_m_s / r1) / Kt
    u[spool, 1] += beta * (s.spool_speed_m_s / r2) / Kt
    p = cl.p.copy()
    names = lab.model.parameter_names
    if fault in ("unthreaded", "tape_break"):
        p[names.index("K")] = p[names.index("D")] = 0.0
    if fault == "guide_stiction" and f"{GuideStiction.name}.{GuideStiction.switch}" in names:
        p[names.index(f"{GuideStiction.name}.{GuideStiction.switch}")] = 1.0
    u_plant = u.copy()
    if fault == "amplifier_failure":
        u_plant[:, 0] = 0.0
    x0, _ = lab.trimmed_state(r1, r2, 0.0, INIT_TENSION_N)
    sim = cl.sim.simulate(x0, u_plant, p)
    T = sim.y[:, 1] + NoiseLevels(tension_sensor_std, 0.0).draw(np.random.default_rng(seed), 1, n)[1][0]
    if fault == "sensor_offset":
        T = T + SENSOR_OFFSET_N
    counts = np.floor(sim.x[:n, [lab.model.state_names.index("theta1"), lab.model.state_names.index("theta2")]]
                      * ENCODER_COUNTS / (2 * math.pi))
    if fault == "encoder_disconnect":
        counts[:, 0] = counts[0, 0]
    theta = counts * 2 * math.pi / ENCODER_COUNTS
    report = evaluate_init_tests(t, T, theta[:, 0], theta[:, 1], s, r1**2 + r2**2 if area is None else area)
    omega = np.vstack([np.zeros((1, 2)), np.diff(theta, axis=0) / dt])
    record = {"t": t, "u1": u[:, 0], "u2": u[:, 1], "omega1": omega[:, 0], "omega2": omega[:, 1], "T": T}
    return report, record


# --------------------------------------------------------------------------- the experiment

def fault(lab: Lab, name: str | None, at_s: float | None = None, *, r1: float = DEFAULT_OPERATING_POINT.r1,
          r2: float = DEFAULT_OPERATING_POINT.r2, duration_s: float = 1.2, seed: int = 0, dataset_name: str | None = None,
          progress: Callable[[str], None] | None = None) -> FaultResult:
    """The ``fault`` experiment: initialisation tests, then (if they pass) a start-and-run with the
    run-time tests on and fault ``name`` (None: none) at ``at_s`` [s] (default `DEFAULT_AT_S`).

    ``lab`` should come from `fault_lab` (the guide-stiction fault needs its effect).
    """
    if name is None:
        at = 0.0 if at_s is None else float(at_s)
    else:
        name, at = check_fault(name, at_s, duration_s)
    present = name if (name is not None and at == 0.0) else None
    if progress:
        progress(f"fault: initialisation tests{' with ' + present if present else ''}")
    report, init_record = init_tests(lab, present, r1=r1, r2=r2, seed=seed)
    events: list[FaultEvent] = []
    run = None
    if not report.passed:
        failed = report.tests[-1]
        s = InitTestSettings()
        t_end = {"zero_current": s.settle_s, "tension_ramp": s.settle_s + s.ramp_s,
                 "quarter_spool": s.settle_s + s.ramp_s + s.spool_s}[failed.name]
        events.append(FaultEvent(t_end, f"init:{failed.name}", report.fault,
                                 f"drive not started; the user is told: {report.fault}"))
    else:
        if progress:
            progress(f"fault: start-and-run of {duration_s:g} s" + (f", {name} at {at:g} s" if name else ""))
        run = run_time(lab, [(name, at)], r1=r1, r2=r2, duration_s=duration_s, seed=seed)[0]
        events += monitor_events(run)
    dataset = _dataset(lab, dataset_name or "fault", name, at, report, run, tuple(events), init_record, seed)
    return FaultResult(name, at, report, run, tuple(events), dataset)


def _dataset(lab: Lab, name: str, fault: str | None, at_s: float, init: InitReport, run: ClosedLoopResult | None,
             events: tuple[FaultEvent, ...], init_record: dict, seed: int) -> Dataset:
    r1, r2 = init.radii or (DEFAULT_OPERATING_POINT.r1, DEFAULT_OPERATING_POINT.r2)
    runs = [({"file": "run-00.csv", "kind": "other", "test": "init_tests", "r1": r1, "r2": r2,
              "ok": init.passed}, init_record)]
    if run is not None:
        res = run
        runs.append(({"file": "run-01.csv", "kind": "fault", "r1": float(res["r1_true"][0]),
                      "r2": float(res["r2_true"][0]), "ok": res.ok},
                     {"t": res.t, **{c: res[c] for c in RUN_COLUMNS}}))
    truth = lab.truth(seed, NoiseLevels(TENSION_SENSOR_STD, 0.0), fault=fault or "", fault_at_s=at_s,
                      detected=first_fault(events), init_tests=[t.__dict__ for t in init.tests],
                      events=[e.__dict__ for e in events])
    notes = (f"Virtual-lab fault experiment (section V): {fault or 'no fault'} at {at_s:g} s. "
             f"Run 0 holds the initialisation tests (section V-A); run 1, when the drive started, the "
             f"start-and-run with the run-time tests on (section V-B). The checks that fired are in events.csv."
             + plant_note(lab))
    return dataset_in_memory(name, lab.design.sample_rate_hz, runs, plant=lab.plant.as_dict(),
                             operating_point={"speed": lab.design.reference.speed_m_s,
                                              "tension": lab.design.reference.tension_n},
                             truth=truth, notes=notes)


__all__ = [
    "EVENT_COLUMNS",
    "FAULTS",
    "FaultEvent",
    "FaultResult",
    "check_fault",
    "fault",
    "fault_lab",
    "init_tests",
    "monitor_events",
    "run_time",
]
