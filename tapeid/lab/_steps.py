"""Set-point steps in ordinary operation: logs that carry information without injection (issue 24, item 4).

A start-up passes through the tape at rest and a steady run moves the plant only with the sensor
noise fed back, so logs of ordinary operation bound the spring at the operating speed poorly (on
the lab's Fig. 4 plant two start-ups and a steady run give K_eff to about 9 %). What ordinary
operation can include at little cost is a few small steps of the set-points at the operating point:
each step kicks the loops, and the loops' transient swings the tension through the tape's resonance
at the operating speed, where the spring (with its air film) is what the data show. The speed steps
are needed (at least `MIN_SPEED_STEP`): they move V, which witnesses the input delay and the
amplifier lag; tension steps alone leave those to the tension, which cannot tell them from the
sensor lag (on the Fig. 4 plant the fit then keeps both at values it cannot identify, and the spring
holds only through them: 592.5 +- 13 N/m, seed 2; `tests/test_steps.py`). The tension steps
carry most of the spring's information (speed steps alone bound it to about 5 %).

`design_steps` lays out the schedule: each run holds the operating point for a dwell, then steps the
speed set-point up by ``speed_step`` (a fraction of the operating speed) and back, down and back,
then the tension set-point up by ``tension_step`` (a fraction of the operating tension) and back,
down and back, each set-point held for ``dwell_s``: nine dwells, all at the operating speed within
``speed_step``; ``runs`` (default 2) such runs, each from the same radii (a rig rewinds between them).
One 4.5 s run of the default schedule bounds the spring at 5 m/s on the Fig. 4 plant to 2.1-3.7 %
(seeds 2, 5, 7: 602.8 +- 12.5, 608.5 +- 19.3, 599.8 +- 22.0 N/m), so the 2.5 % the fit asks before it
calls it identified there is met in one of three; two runs: 614.5 +- 10.2 N/m (seed 7).
Each run starts where the middle of its record is at the operating point's radii
(eqs. (1)-(2): the reels hold a few seconds of tape at 5 m/s), and the schedule is refused when the
pack cannot hold it. The schedule is checked on the model before anyone plays it: it is run on the
virtual lab's closed loop of the design on that plant (no noise) and refused, naming the step and
what to change, when the predicted tension leaves the band around the set-points
(``tension_band`` of the operating tension beyond the lowest and the highest set-point; never
slack, never over `OVER_TENSION` N), when a command leaves ``max_command`` [V] (the design carries
no actuator range, so it is the user's: the amplifiers' input range), or when a step has not
settled within its dwell (speed within `SETTLE_SPEED` of the operating speed, tension within
`SETTLE_TENSION` of the operating tension of the set-point).

`steps` plays a schedule on a lab and writes its dataset: one run per schedule run, of kind
``other`` (the dataset format's kinds; a step run is ordinary operation but not a steady one: its
mean commands are no equilibrium), with the references logged in the format's ``v_ref`` and
``T_ref`` columns. `load_steps` reads the schedule ``tapeid excite --steps`` wrote.
"""

from __future__ import annotations

__all__ = ["STEP_COLUMNS", "StepPrediction", "StepSchedule", "design_steps", "load_steps", "steps"]

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tapeid.data import dataset_in_memory
from tapeid.errors import DatasetError, ParameterError
from tapeid.files import read_excite_folder
from tapeid.lab._closedloop import check_radii_range
from tapeid.lab._experiments import (
    DATASET_COLUMNS,
    TENSION_SENSOR_STD,
    ExperimentResult,
    Lab,
    _check_float,
    _check_int,
    _progress,
    events_note,
    plant_note,
)
from tapeid.lab._measurement import NoiseLevels
from tapeid.model import DEFAULT_OPERATING_POINT

#: The columns of a step run's file: those of a steady run (the references v_ref, T_ref carry the steps).
STEP_COLUMNS = DATASET_COLUMNS["steady"]
#: The lab's over-tension [N] (section V-B: a tape event above it).
OVER_TENSION = 0.6
#: A step has settled when the true speed is within this fraction of the operating speed of its
#: set-point and the true tension within `SETTLE_TENSION` of the operating tension of its set-point.
SETTLE_SPEED = 0.005
SETTLE_TENSION = 0.02
#: The smallest speed step (a fraction of the speed): the speed steps let V witness the input delay
#: and the amplifier lag (tension steps alone leave them to the tension, which confuses them with
#: the sensor lag: tests/test_steps.py).
MIN_SPEED_STEP = 0.02
#: The dwells of one run: (speed factor, tension factor) in steps of the set-points.
PATTERN = ((0, 0), (1, 0), (0, 0), (-1, 0), (0, 0), (0, 1), (0, 0), (0, -1), (0, 0))


@dataclass(frozen=True)
class StepPrediction:
    """The schedule run on the model (the design's closed loop on the plant, no noise): true tension
    [N] and commands [V] min and max over all runs, and the settling time [s] of each step."""

    tension_range: tuple[float, float]
    command_range: tuple[float, float]
    settling_s: tuple[float, ...]
    plant: str

    def to_json(self) -> dict:
        return {"tension_range_n": list(self.tension_range), "command_range_v": list(self.command_range),
                "settling_s": list(self.settling_s), "plant": self.plant}


@dataclass(frozen=True, eq=False)
class StepSchedule:
    """A schedule of set-point steps at an operating point: ``v_ref``, ``T_ref`` (runs, samples) [m/s], [N]
    at ``fs`` [Hz]; each run from the radii ``r1``, ``r2`` [m] (its middle at the operating point's)."""

    fs: float
    speed: float
    tension: float
    speed_step: float
    tension_step: float
    dwell_s: float
    v_ref: np.ndarray
    T_ref: np.ndarray
    r1: tuple[float, ...]
    r2: tuple[float, ...]
    op_r1: float | None = None  # the radii [m] at the middle of each run (None: a schedule read from files)
    op_r2: float | None = None
    tension_band: float = 0.2
    prediction: StepPrediction | None = None

    def __post_init__(self):
        for name in ("v_ref", "T_ref"):
            a = np.array(getattr(self, name), float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def runs(self) -> int:
        return int(self.v_ref.shape[0])

    @property
    def samples(self) -> int:
        """Samples per run."""
        return int(self.v_ref.shape[1])

    @property
    def duration_s(self) -> float:
        """Logged time of the whole schedule [s] (all runs)."""
        return self.runs * self.samples / self.fs

    def step_times(self) -> tuple[float, ...]:
        """The time [s] of each set-point change within a run."""
        dwell = self.samples // len(PATTERN)
        return tuple(k * dwell / self.fs for k in range(1, len(PATTERN)))

    def summary(self) -> str:
        lines = [f"set-point steps at {self.speed:g} m/s, {self.tension:g} N: {self.runs} run(s) of "
                 f"{self.samples / self.fs:g} s ({self.samples} samples at {self.fs:g} Hz), speed steps "
                 f"+-{100 * self.speed_step:g} %, tension steps +-{100 * self.tension_step:g} %, dwell "
                 f"{self.dwell_s:g} s"]
        middle = (f" (its middle at r1 = {self.op_r1 * 1e3:.4g} mm, r2 = {self.op_r2 * 1e3:.4g} mm)"
                  if self.op_r1 is not None and self.op_r2 is not None else "")
        for r in range(self.runs):
            lines.append(f"  run {r}: from r1 = {self.r1[r] * 1e3:.4g} mm, r2 = {self.r2[r] * 1e3:.4g} mm{middle}")
        p = self.prediction
        if p is not None:
            lines.append(f"  predicted on {p.plant}: tension {p.tension_range[0]:.4g} to {p.tension_range[1]:.4g} N, "
                         f"commands {p.command_range[0]:.4g} to {p.command_range[1]:.4g} V, settled "
                         f"{max(p.settling_s):.3g} s after a step at the latest (dwell {self.dwell_s:g} s)")
        return "\n".join(lines)

    def table(self) -> dict:
        """The schedule's settings and prediction (for ``--json`` and the rig's file)."""
        return {"speed_m_s": self.speed, "tension_n": self.tension, "speed_step": self.speed_step,
                "tension_step": self.tension_step, "dwell_s": self.dwell_s, "runs": self.runs,
                "samples_per_run": self.samples, "sample_rate_hz": self.fs, "r1_m": list(self.r1),
                "r2_m": list(self.r2), "tension_band": self.tension_band,
                "step_times_s": list(self.step_times()),
                "prediction": None if self.prediction is None else self.prediction.to_json()}


def _start_radii(lab: Lab, r1: float, r2: float, v_ref: np.ndarray, dt: float) -> tuple[float, float]:
    """The radii at the start of a run whose middle is at (r1, r2): the first half's tape comes off
    reel 1 (positive speed) and onto reel 2, each pack's area changing by eps x length (eqs. (1)-(2))."""
    eps = lab.plant.thickness
    half = float(np.sum(v_ref[: len(v_ref) // 2]) * dt)  # tape length [m] of the first half
    shift = eps * half / math.pi
    r1_0_sq, r2_0_sq = r1 ** 2 + shift, r2 ** 2 - shift
    if r2_0_sq <= 0:
        raise ParameterError("it would start past reel 2's hub")
    return math.sqrt(r1_0_sq), math.sqrt(r2_0_sq)


def _settling(t: np.ndarray, V: np.ndarray, T: np.ndarray, v_set: np.ndarray, T_set: np.ndarray, speed: float,
              tension: float, starts: Sequence[int], dwell: int) -> list[float]:
    """Settling time [s] after each step: the last sample of its dwell out of the settled band, plus one."""
    out = []
    for k in starts:
        seg = slice(k, k + dwell)
        off = (np.abs(V[seg] - v_set[seg]) > SETTLE_SPEED * abs(speed)) | \
              (np.abs(T[seg] - T_set[seg]) > SETTLE_TENSION * tension)
        idx = np.nonzero(off)[0]
        out.append(float((idx[-1] + 1) * (t[1] - t[0])) if len(idx) else 0.0)
    return out


def _play(lab: Lab, schedule: StepSchedule, noise: np.ndarray) -> list:
    """Each run of ``schedule`` on ``lab`` from its running state (the design's steady gains)."""
    cl = lab.closed_loop
    results = []
    for r in range(schedule.runs):
        r1, r2 = schedule.r1[r], schedule.r2[r]
        x0, u0, xc0 = lab.running_state(r1, r2, schedule.speed, schedule.tension, (1.0, 1.0))
        n = schedule.samples
        results += cl.run(x0[None], xc0[None], u0[None], schedule.v_ref[r][None], schedule.T_ref[r][None],
                          np.zeros((1, n, 2)), noise[r][None], [cl.runtime.parameters(r1, r2)])
    return results


def design_steps(lab: Lab, *, r1: float = DEFAULT_OPERATING_POINT.r1, r2: float = DEFAULT_OPERATING_POINT.r2,
                 speed: float = DEFAULT_OPERATING_POINT.speed, tension: float = DEFAULT_OPERATING_POINT.tension,
                 speed_step: float = 0.1, tension_step: float = 0.2, dwell_s: float = 0.5, runs: int = 2,
                 tension_band: float = 0.2, max_command: float | None = None) -> StepSchedule:
    """The schedule of set-point steps at the operating point (module doc), checked on ``lab`` (the
    design's closed loop on the model's plant): refused with a `ParameterError` naming the setting
    to change when the tape, the tension band, the commands or the settling would not allow it."""
    cl = lab.closed_loop
    fs = float(lab.design.sample_rate_hz)
    speed = _check_float("speed", speed, -20.0, 20.0, "m/s")
    if abs(speed) < 0.1:
        raise ParameterError(f"speed = {speed!r} m/s; set-point steps are for running at speed (|speed| >= 0.1 m/s)")
    tension = _check_float("tension", tension, 0.01, OVER_TENSION, "N")
    speed_step = _check_float("speed_step", speed_step, 0.0, 0.3, "(fraction of the speed)")
    tension_step = _check_float("tension_step", tension_step, 0.0, 0.5, "(fraction of the tension)")
    if speed_step < MIN_SPEED_STEP:
        raise ParameterError(f"speed_step = {speed_step:g}: a log of tension steps alone moves the speed too little "
                             f"for V to witness the input delay and the amplifier lag, and the tension alone cannot "
                             f"tell them from the sensor lag (on the lab's Fig. 4 plant the fit then cannot identify "
                             f"either); give a speed step of at least {MIN_SPEED_STEP:g} "
                             f"(--speed-step)")
    tension_band = _check_float("tension_band", tension_band, 0.01, 0.9, "(fraction of the tension)")
    runs = _check_int("runs", runs, 1, 100)
    dwell_s = _check_float("dwell_s", dwell_s, 0.05, 60.0, "s")
    if max_command is not None:
        max_command = _check_float("max_command", max_command, 1e-3, 1e3, "V")
    dwell = int(round(dwell_s * fs))
    v_pattern = np.array([speed * (1 + s * speed_step) for s, _ in PATTERN])
    T_pattern = np.array([tension * (1 + s * tension_step) for _, s in PATTERN])
    v_ref, T_ref = np.repeat(v_pattern, dwell), np.repeat(T_pattern, dwell)
    n = len(v_ref)
    try:
        radii = _start_radii(lab, r1, r2, v_ref, cl.dt)
        check_radii_range(lab.plant, radii[0], radii[1], float(np.mean(v_ref)), n * cl.dt)
    except ParameterError as exc:
        raise ParameterError(f"the reels do not hold a run of {n * cl.dt:g} s ({float(np.sum(v_ref)) * cl.dt:.4g} m of "
                             f"tape) with its middle at r1 = {r1:g} m, r2 = {r2:g} m ({exc}); shorten --dwell") from None
    schedule = StepSchedule(fs, speed, tension, speed_step, tension_step, dwell * cl.dt, np.tile(v_ref, (runs, 1)),
                            np.tile(T_ref, (runs, 1)), (radii[0],) * runs, (radii[1],) * runs, r1, r2, tension_band)
    # the prediction: the schedule on the model, no noise (one run: every run is the same)
    one = StepSchedule(fs, speed, tension, speed_step, tension_step, schedule.dwell_s, v_ref[None], T_ref[None],
                       radii[:1], radii[1:], r1, r2, tension_band)
    res = _play(lab, one, np.zeros((1, n)))[0]
    T_true, V_true, u = res["T_true"], res["V_true"], np.column_stack([res["u1"], res["u2"]])
    starts = [k * dwell for k in range(1, len(PATTERN))]
    settle = _settling(res.t, V_true, T_true, v_ref, T_ref, speed, tension, starts, dwell)
    lo, hi = float(T_pattern.min() - tension_band * tension), float(T_pattern.max() + tension_band * tension)
    for k, start in enumerate([0, *starts]):
        seg = slice(start, start + dwell)
        t_min, t_max = float(T_true[seg].min()), float(T_true[seg].max())
        where = (f"dwell {k} (speed {v_pattern[k]:.4g} m/s, tension {T_pattern[k]:.4g} N, from t = {start / fs:g} s)")
        if t_min <= 0.0 or t_min < lo or t_max > hi or t_max > OVER_TENSION:
            raise ParameterError(
                f"the model predicts the tension at {t_min:.4g} to {t_max:.4g} N in {where}, outside the band "
                f"{max(lo, 0.0):.4g} to {min(hi, OVER_TENSION):.4g} N (the set-points +-{100 * tension_band:g} % of "
                f"{tension:g} N, below {OVER_TENSION:g} N); lower --speed-step / --tension-step or widen --tension-band")
        if max_command is not None and float(np.max(np.abs(u[seg]))) > max_command:
            raise ParameterError(f"the model predicts a command of {float(np.max(np.abs(u[seg]))):.4g} V in {where}, "
                                 f"beyond --max-command {max_command:g} V; lower --speed-step / --tension-step")
    for k, s in enumerate(settle):
        if s >= schedule.dwell_s - 0.5 / fs:
            raise ParameterError(f"the model predicts that step {k + 1} (at t = {starts[k] / fs:g} s) has not settled "
                                 f"within its dwell of {schedule.dwell_s:g} s (speed within "
                                 f"{100 * SETTLE_SPEED:g} %, tension within {100 * SETTLE_TENSION:g} %); lengthen "
                                 f"--dwell")
    prediction = StepPrediction((float(T_true.min()), float(T_true.max())), (float(u.min()), float(u.max())),
                                tuple(settle), lab.label or "the lab's plant")
    return StepSchedule(fs, speed, tension, speed_step, tension_step, schedule.dwell_s, schedule.v_ref, schedule.T_ref,
                        schedule.r1, schedule.r2, r1, r2, tension_band, prediction)


def steps(lab: Lab, schedule: StepSchedule, *, tension_sensor_std: float = TENSION_SENSOR_STD, seed: int = 0,
          name: str | None = None, progress: Callable[[str], None] | None = None) -> ExperimentResult:
    """Play ``schedule`` on ``lab``: each run from its radii in steady running at the operating point,
    the set-points stepped as the schedule says, no injection; one run of kind ``other`` per schedule run."""
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    cl = lab.closed_loop
    if abs(schedule.fs - lab.design.sample_rate_hz) > 1e-9 * schedule.fs:
        raise ParameterError(f"the step schedule is sampled at {schedule.fs:g} Hz but the design '{lab.design.name}' "
                             f"runs at {lab.design.sample_rate_hz:g} Hz; design it for this controller")
    for r in range(schedule.runs):
        check_radii_range(lab.plant, schedule.r1[r], schedule.r2[r], float(np.mean(schedule.v_ref[r])),
                          schedule.samples * cl.dt)
    noise = NoiseLevels(tension_sensor_std, 0.0)
    _, n_sensor = noise.draw(np.random.default_rng(seed), schedule.runs, schedule.samples)
    _progress(progress, f"steps: {schedule.runs} run(s) of {schedule.samples / schedule.fs:g} s")
    results = _play(lab, schedule, n_sensor)
    events = tuple(e for r in results for e in r.events)
    truth = dict(lab.truth(seed, noise), ok=not events, events=[e.as_dict() for e in events])
    notes = (f"Virtual-lab set-point steps (tapeid excite --steps): {schedule.runs} run(s) of "
             f"{schedule.samples / schedule.fs:g} s at {schedule.speed:g} m/s and {schedule.tension:g} N, the speed "
             f"set-point stepped by +-{100 * schedule.speed_step:g} % and the tension set-point by "
             f"+-{100 * schedule.tension_step:g} %, each held {schedule.dwell_s:g} s (v_ref, T_ref); no injection.")
    notes += events_note(events) + plant_note(lab)
    metas = []
    for r, res in enumerate(results):
        meta = {"file": f"run-{r:02d}.csv", "kind": "other", "r1": float(res["r1_true"][0]),
                "r2": float(res["r2_true"][0]), "ok": res.ok}
        metas.append((meta, {"t": res.t, **{c: res[c] for c in STEP_COLUMNS}}))
    dataset = dataset_in_memory(name or "steps", lab.design.sample_rate_hz, metas, plant=lab.plant.as_dict(),
                                operating_point={"speed": schedule.speed, "tension": schedule.tension}, truth=truth,
                                notes=notes)
    return ExperimentResult("steps", tuple(results), events, truth, dataset)


def load_steps(folder) -> StepSchedule:
    """Read the schedule ``tapeid excite --steps`` wrote into ``folder`` (``steps.csv`` with run, t,
    v_ref, T_ref, and the ``dataset.toml`` stub: its rate, operating point and runs' radii). Raises
    `DatasetError` naming the file and what was expected."""
    folder = Path(folder)
    stub, csv = folder / "dataset.toml", folder / "steps.csv"
    doc, data = read_excite_folder(folder, "steps.csv", ("run", "t", "v_ref", "T_ref"), "tapeid excite --steps",
                                   DatasetError)
    fs = doc.get("sample_rate_hz")
    op = doc.get("operating_point")
    runs = doc.get("run")
    if not isinstance(fs, (int, float)) or isinstance(fs, bool) or not fs > 0:
        raise DatasetError(f"{stub}: sample_rate_hz = {fs!r}; expected a positive rate [Hz]")
    if not isinstance(op, dict) or not all(isinstance(op.get(k), (int, float)) for k in ("speed", "tension")):
        raise DatasetError(f"{stub}: no [operating_point] with speed and tension; expected the stub tapeid excite "
                           f"--steps wrote")
    if not isinstance(runs, list) or not runs or not all(isinstance(r, dict) and isinstance(r.get("r1"), (int, float))
                                                         and isinstance(r.get("r2"), (int, float)) for r in runs):
        raise DatasetError(f"{stub}: no [[run]] tables with r1 and r2; expected the stub tapeid excite --steps wrote")
    index = data[:, 0]
    if not np.array_equal(np.unique(index), np.arange(len(runs))):
        raise DatasetError(f"{csv}: run column holds {sorted(set(index.astype(int).tolist()))}; expected the runs "
                           f"0..{len(runs) - 1} of the [[run]] tables of {stub}")
    per = [data[index == r] for r in range(len(runs))]
    if len({len(p) for p in per}) != 1:
        raise DatasetError(f"{csv}: runs of {sorted({len(p) for p in per})} samples; expected equal runs")
    v_ref, T_ref = np.stack([p[:, 2] for p in per]), np.stack([p[:, 3] for p in per])
    speed, tension = float(op["speed"]), float(op["tension"])
    if np.any(T_ref <= 0) or np.any(T_ref > OVER_TENSION):
        raise DatasetError(f"{csv}: T_ref outside (0, {OVER_TENSION:g}] N")
    n = v_ref.shape[1]
    if n % len(PATTERN):
        raise DatasetError(f"{csv}: {n} samples a run; expected {len(PATTERN)} dwells of equal length")
    speed_step = float(np.max(np.abs(v_ref / speed - 1.0)))
    tension_step = float(np.max(np.abs(T_ref / tension - 1.0)))
    return StepSchedule(float(fs), speed, tension, speed_step, tension_step, n / len(PATTERN) / float(fs), v_ref,
                        T_ref, tuple(float(r["r1"]) for r in runs), tuple(float(r["r2"]) for r in runs))
