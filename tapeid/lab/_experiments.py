"""Experiments of the virtual lab, as the paper ran them, each written as a tapeid dataset.

- `noise_injection` (Appendix B): both loops closed with lowered gains at the operating point,
  white noise injected into both plant inputs, scaled so that the standard deviation of the
  tension is ``tension_variation`` (20 %) of the operating tension; 20 runs of 1024 samples at
  500 Hz, each from the trimmed operating point after an unlogged warm-up; d1, d2 logged.
- `startup` (section III-B): from rest with the tension held, the raised-cosine speed reference
  to 5.08 m/s and 0.28 N.
- `steady`: running at a chosen speed.
- `multisine` (issue 17): plays a `tapeid.ident.MultisineDesign` (the file of
  ``tapeid excite``) at the operating point with the Appendix B loop gains, both Hadamard blocks in
  one continuous record (as a rig plays the file), logged as one run per block (kind ``other``,
  ``multisine_block`` b) into a dataset with the design's ``[multisine]`` table; the start of each
  block is logged too, so its transient is there for the estimator to detect.
- `steps` (`tapeid.lab._steps`, issue 24): plays a schedule of speed and tension set-point steps
  at the operating point (``tapeid excite --steps``), no injection, runs of kind ``other``.

Each returns an `ExperimentResult` whose ``dataset`` is the experiment as a `Dataset` in memory
(``shared/spec/dataset-format.md``) with ``[plant]``, ``[operating_point]`` and a ``[truth]``
table holding the effects and their parameters, the seed, the noise levels, the tension-sensor
gain and any slack/over-tension event (section V-B), which also goes into the notes and the run's
metadata (``ok = false``), so a bad run is never taken for good data. The edge writes it
(`tapeid.artefacts.write_dataset_folder`, with `DATASET_DIGITS`).
"""

from __future__ import annotations

__all__ = [
    "DATASET_DIGITS",
    "EXPERIMENTS",
    "ExperimentResult",
    "Lab",
    "describe_plant",
    "lab_plant_model",
    "multisine",
    "noise_injection",
    "startup",
    "stderr_progress",
    "steady",
]

import dataclasses
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from tapeid.control import ControllerDesign, raised_cosine
from tapeid.data import Dataset, dataset_in_memory
from tapeid.errors import ParameterError
from tapeid.lab._calibration import PAPER_ARC_EFFECTS, PAPER_FIG4_EFFECTS
from tapeid.lab._closedloop import ClosedLoop, ClosedLoopResult, check_radii_range
from tapeid.lab._measurement import NoiseLevels, TapeEvent
from tapeid.model import DEFAULT_OPERATING_POINT, OperatingPoint, PlantModel, PlantParameters, TransportModel, reported_parameters

EXPERIMENTS = ("noise_injection", "startup", "steady", "multisine", "steps")
#: Columns written to the datasets by experiment (the truth columns T_true etc. stay in the
#: results; the reel angles and constant references are left out to keep the files small).
DATASET_COLUMNS = {
    "noise_injection": ("u1", "u2", "omega1", "omega2", "T", "d1", "d2", "r1", "r2"),
    "startup": ("u1", "u2", "omega1", "omega2", "T", "V", "r1", "r2", "v_ref", "T_ref"),
    "steady": ("u1", "u2", "omega1", "omega2", "T", "V", "r1", "r2", "v_ref", "T_ref"),
    "multisine": ("u1", "u2", "omega1", "omega2", "T", "d1", "d2", "r1", "r2"),
}
#: Runs simulated per compiled call (progress is reported between calls).
RUNS_PER_CALL = 20
#: Default tension-sensor noise [N] (not given by the paper).
TENSION_SENSOR_STD = 0.002
#: Significant digits of the signals in a lab dataset's files (far finer than any sensor's noise).
DATASET_DIGITS = 9


@dataclass(frozen=True)
class ExperimentResult:
    """What an experiment produced.

    Attributes
    ----------
    kind : str
    runs : tuple of ClosedLoopResult
    events : tuple of TapeEvent
        Slack / over-tension events of all runs (empty for a good experiment).
    truth : dict
        The dataset's ``[truth]`` table.
    dataset : Dataset
        The logged columns of the runs as a dataset (in memory; the edge writes it).
    """

    kind: str
    runs: tuple[ClosedLoopResult, ...]
    events: tuple[TapeEvent, ...]
    truth: Mapping
    dataset: Dataset

    @property
    def ok(self) -> bool:
        """True when no run went slack or over 0.6 N."""
        return not self.events

    def summary(self) -> str:
        """One line per run plus the events."""
        lines = [f"{self.kind}: {len(self.runs)} run(s), " + ("ok" if self.ok else f"{len(self.events)} tape event(s)")]
        for i, r in enumerate(self.runs):
            T = r["T_true"]
            lines.append(f"  run {i}: {len(r.t)} samples, T mean {T.mean():.4f} N std {T.std():.4f} N "
                         f"[{T.min():.3f}, {T.max():.3f}], V_end {r['V_true'][-1]:.3f} m/s")
        lines += ["  " + e.describe() for e in self.events]
        return "\n".join(lines)


@dataclass(frozen=True)
class Lab:
    """A plant (with effects) under a controller design: the common setup of every experiment.

    Build it with `Lab.create`.
    """

    design: ControllerDesign
    plant: PlantParameters
    effect_options: tuple[str, ...]
    closed_loop: ClosedLoop
    #: Which plant this is, in words (`describe_plant`); written into the dataset's notes when set.
    label: str = ""

    @classmethod
    def create(cls, design: ControllerDesign, effects: Sequence[str] = (), plant: PlantParameters | None = None,
               sensor_gain: float | None = None, compile: bool = True, label: str = "") -> Lab:
        """``effects``: options ``NAME[:param=value,...]`` (`tapeid.model.parse_effect_option`).

        ``sensor_gain`` [V/N] replaces the design's ``tension_sensor_gain`` when given.
        """
        if isinstance(effects, str):
            effects = [effects]
        if sensor_gain is not None:
            if isinstance(sensor_gain, bool) or not isinstance(sensor_gain, (int, float)) \
                    or not math.isfinite(sensor_gain) or sensor_gain <= 0:
                raise ParameterError(f"sensor_gain = {sensor_gain!r} V/N; expected a positive number")
            design = dataclasses.replace(design, tension_sensor_gain=float(sensor_gain))
        pm = PlantModel.from_options(effects, plant=plant)
        return cls(design, pm.plant, tuple(effects), ClosedLoop(pm.transport(), design, pm.plant, dict(pm.values),
                                                                compile=compile), label)

    @property
    def model(self) -> TransportModel:
        return self.closed_loop.model

    def truth(self, seed: int, noise: NoiseLevels, **extra) -> dict:
        """The ``[truth]`` table: effects and every parameter value, seed, noise levels, sensor gain."""
        model, p = self.model, self.closed_loop.p
        values = dict(zip(model.parameter_names, p.tolist()))
        effects = {e.name: {q.name: values[f"{e.name}.{q.name}"] for q in e.parameters} for e in model.effects}
        return {
            "generator": "tapeid.lab",
            "effect_names": [e.name for e in model.effects],
            "effects": effects,
            "reported": reported_parameters(model, p),
            "seed": int(seed),
            "tension_sensor_std": noise.tension_sensor_std,
            "injection_std": noise.injection_std,
            "tension_sensor_gain": self.design.tension_sensor_gain,
            "design": self.design.name,
            "substeps": self.closed_loop.sim.substeps,
            **extra,
        }

    # ------------------------------------------------------------------ helpers
    def trimmed_state(self, r1: float, r2: float, speed: float, tension: float):
        """``(x0, u0)``: the plant's state and inputs in equilibrium at radii [m], speed [m/s], tension [N]."""
        return self.closed_loop.trim(OperatingPoint(r1, r2, speed, tension))

    def running_state(self, r1: float, r2: float, speed: float, tension: float, gain_scale: tuple[float, float]):
        """``(x0, u0, xc0)``: the plant trimmed at the operating point and the controller settled there
        (loop gains scaled by ``gain_scale``), so that a run starts in steady running."""
        x0, u0 = self.trimmed_state(r1, r2, speed, tension)
        xc0 = self.closed_loop.runtime.initial_state(u0, r1, r2, speed / r1, speed / r2, v_ref=speed,
                                                      settled=True, gain_scale=gain_scale)
        return x0, u0, xc0


def _check_int(name: str, v: object, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ParameterError(f"{name} = {v!r}; expected an integer in [{lo}, {hi}]")
    return int(v)


def _check_float(name: str, v: object, lo: float, hi: float, unit: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise ParameterError(f"{name} = {v!r} {unit}; expected a number in [{lo:g}, {hi:g}] {unit}")
    return float(v)


def _columns(res: ClosedLoopResult, kind: str) -> dict[str, np.ndarray]:
    return {"t": res.t, **{c: res[c] for c in DATASET_COLUMNS[kind]}}


def describe_plant(effects: Sequence[str]) -> str:
    """The plant of a lab in words: the calibrated Fig. 4 plant, the bare model, or the effects given."""
    effects = tuple(effects)
    if effects == tuple(PAPER_FIG4_EFFECTS):
        return ("the calibrated Fig. 4 plant (tapeid/lab/_calibration.py: " + ", ".join(effects) + ")")
    if effects == tuple(PAPER_ARC_EFFECTS):
        return ("the calibrated Fig. 4 plant with the reel eccentricity of the ARC experiments "
                "(tapeid/lab/_calibration.py: " + ", ".join(effects) + ")")
    if not effects:
        return "the nominal model of section II (no unmodelled effect)"
    return "the model of section II with " + ", ".join(effects)


def events_note(events) -> str:
    """The dataset note's warning of the runs' slack or over-tension events (up to ten described; "" with none)."""
    if not events:
        return ""
    return (" WARNING: this dataset holds slack or over-tension events (section V-B); it is not good data: "
            + "; ".join(e.describe() for e in events[:10]) + (" ..." if len(events) > 10 else ""))


def plant_note(lab: Lab) -> str:
    """`Lab.label` as a sentence of the dataset's notes ("" when unset)."""
    return f" Plant: {lab.label}." if lab.label else ""


def _dataset(lab: Lab, name: str, kind: str, results: Sequence[ClosedLoopResult], truth: dict,
              op: Mapping[str, float], notes: str) -> Dataset:
    runs = []
    for i, res in enumerate(results):
        meta = {"file": f"run-{i:02d}.csv", "kind": kind, "r1": float(res["r1_true"][0]), "r2": float(res["r2_true"][0]),
                "ok": res.ok, "slack_samples": int(np.sum(res["T_true"] <= 1e-9)),
                "over_tension_samples": int(np.sum(res["T_true"] > 0.6))}
        runs.append((meta, _columns(res, kind)))
    events = [e for r in results for e in r.events]
    notes += events_note(events) + plant_note(lab)
    plant = lab.plant.as_dict()
    return dataset_in_memory(name, lab.design.sample_rate_hz, runs, plant=plant, operating_point=op, truth=truth,
                             notes=notes)


def _finish(lab, kind, results, truth, op, notes, name) -> ExperimentResult:
    events = tuple(e for r in results for e in r.events)
    truth = dict(truth, ok=not events, events=[e.as_dict() for e in events])
    return ExperimentResult(kind, tuple(results), events, truth,
                            _dataset(lab, name or kind, kind, results, truth, op, notes))


def _progress(progress: Callable[[str], None] | None, text: str) -> None:
    if progress is not None:
        progress(text)


def stderr_progress(text: str) -> None:
    """Progress callback printing to stderr."""
    print(text, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- experiments

def noise_injection(lab: Lab, *, r1: float = DEFAULT_OPERATING_POINT.r1, r2: float = DEFAULT_OPERATING_POINT.r2,
                    speed: float = DEFAULT_OPERATING_POINT.speed, tension: float = DEFAULT_OPERATING_POINT.tension,
                    runs: int = 20, samples: int = 1024, warmup_s: float = 0.2, tension_variation: float = 0.2,
                    gain_scale: tuple[float, float] = (0.5, 0.5), tension_sensor_std: float = TENSION_SENSOR_STD,
                    seed: int = 0, name: str | None = None,
                    progress: Callable[[str], None] | None = None) -> ExperimentResult:
    """Appendix B: ``runs`` records of ``samples`` with white noise injected into both inputs.

    The injected level is found by two pilot runs (on run 0's noise) so that the standard
    deviation of the true tension is ``tension_variation * tension`` [N]; the loop gains are the
    design's steady ones times ``gain_scale`` (velocity, tension).
    """
    runs = _check_int("runs", runs, 2, 1000)
    samples = _check_int("samples", samples, 16, 1_000_000)
    warmup_s = _check_float("warmup_s", warmup_s, 0.0, 60.0, "s")
    tension_variation = _check_float("tension_variation", tension_variation, 1e-4, 1.0, "(fraction)")
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    cl = lab.closed_loop
    skip = int(round(warmup_s / cl.dt))
    n = skip + samples
    check_radii_range(lab.plant, r1, r2, speed, n * cl.dt)
    x0, u0, xc0 = lab.running_state(r1, r2, speed, tension, gain_scale)
    q = cl.runtime.parameters(r1, r2, gain_scale)
    unit = NoiseLevels(tension_sensor_std, 1.0)
    d_unit, n_sensor = unit.draw(np.random.default_rng(seed), runs, n)
    target = tension_variation * tension

    def simulate(level: float, first: int, k: int) -> list[ClosedLoopResult]:
        reps = lambda a: np.repeat(a[None], k, axis=0)  # noqa: E731
        return cl.run(reps(x0), reps(xc0), reps(u0), np.full((k, n), speed), np.full((k, n), tension),
                      level * d_unit[first:first + k], n_sensor[first:first + k], [q] * k, skip=skip)

    level = 0.01
    for it in range(2):  # the tension is nearly linear in the level: two pilots settle it
        _progress(progress, f"noise_injection: pilot {it + 1}, injection std {level:.4g} V")
        pilot = simulate(level, 0, 1)[0]
        level *= target / max(float(np.std(pilot["T_true"])), 1e-12)
    results: list[ClosedLoopResult] = []
    for first in range(0, runs, RUNS_PER_CALL):  # one compiled call per block of runs
        k = min(RUNS_PER_CALL, runs - first)
        _progress(progress, f"noise_injection: runs {first + 1}-{first + k} of {runs} ({samples} samples each), "
                            f"injection std {level:.4g} V")
        results += simulate(level, first, k)
    noise = NoiseLevels(tension_sensor_std, level)
    truth = lab.truth(seed, noise, tension_variation=tension_variation, warmup_s=skip * cl.dt,
                      gain_scale=list(gain_scale))
    notes = (f"Virtual-lab noise injection (Appendix B): {runs} runs of {samples} samples at "
             f"{lab.design.sample_rate_hz:g} Hz from r1 = {r1 * 1e3:g} mm, r2 = {r2 * 1e3:g} mm, {speed:g} m/s, "
             f"{tension:g} N; white noise of {level:.4g} V std injected into both inputs (d1, d2).")
    return _finish(lab, "noise_injection", results, truth, {"speed": speed, "tension": tension}, notes, name)


def startup(lab: Lab, *, radii: Sequence[tuple[float, float]] = ((DEFAULT_OPERATING_POINT.r1, DEFAULT_OPERATING_POINT.r2),),
            duration_s: float = 2.0, hold_s: float = 0.02, direction: int = 1,
            tension_sensor_std: float = TENSION_SENSOR_STD,
            seed: int = 0, name: str | None = None,
            progress: Callable[[str], None] | None = None) -> ExperimentResult:
    """Start-up from rest with the tension held: the design's raised cosine to its speed after ``hold_s``.

    One run per ``(r1, r2)`` pair [m]; ``direction`` +1 winds onto reel 2, -1 onto reel 1.
    """
    cl = lab.closed_loop
    ref = lab.design.reference
    if direction not in (1, -1):
        raise ParameterError(f"direction = {direction!r}; expected +1 (onto reel 2) or -1 (onto reel 1)")
    duration_s = _check_float("duration_s", duration_s, 10 * cl.dt, 3600.0, "s")
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    radii = [tuple(map(float, rr)) for rr in radii]
    if not radii:
        raise ParameterError("startup needs at least one (r1, r2) pair")
    n = int(round(duration_s / cl.dt))
    speed = direction * ref.speed_m_s
    x0s, u0s, xc0s, qs = [], [], [], []
    for r1, r2 in radii:
        check_radii_range(lab.plant, r1, r2, speed, duration_s)
        x0, u0 = lab.trimmed_state(r1, r2, 0.0, ref.tension_n)
        x0s.append(x0)
        u0s.append(u0)
        xc0s.append(cl.runtime.initial_state(u0, r1, r2, 0.0, 0.0, v_ref=0.0, settled=True))
        qs.append(cl.runtime.parameters(r1, r2))
    k = len(radii)
    noise = NoiseLevels(tension_sensor_std, 0.0)
    _, n_sensor = noise.draw(np.random.default_rng(seed), k, n)
    t = np.arange(n) * cl.dt
    v_ref = np.repeat(raised_cosine(t, speed, ref.rise_time_s, hold_s)[None], k, axis=0)
    _progress(progress, f"startup: {k} run(s) of {duration_s:g} s")
    results = cl.run(np.array(x0s), np.array(xc0s), np.array(u0s), v_ref, np.full((k, n), ref.tension_n),
                     np.zeros((k, n, 2)), n_sensor, qs)
    truth = lab.truth(seed, noise, hold_s=hold_s)
    notes = (f"Virtual-lab start-up (section III-B): from rest at {ref.tension_n:g} N, raised cosine to "
             f"{speed:g} m/s over {ref.rise_time_s:g} s starting at t = {hold_s:g} s.")
    return _finish(lab, "startup", results, truth, {"speed": speed, "tension": ref.tension_n}, notes, name)


def steady(lab: Lab, *, r1: float = DEFAULT_OPERATING_POINT.r1, r2: float = DEFAULT_OPERATING_POINT.r2,
           speed: float = DEFAULT_OPERATING_POINT.speed, tension: float | None = None, duration_s: float = 2.0,
           tension_sensor_std: float = TENSION_SENSOR_STD, seed: int = 0,
           name: str | None = None,
           progress: Callable[[str], None] | None = None) -> ExperimentResult:
    """Steady running at ``speed`` [m/s] (tension: the design's reference) from the trimmed point."""
    cl = lab.closed_loop
    tension = lab.design.reference.tension_n if tension is None else tension
    duration_s = _check_float("duration_s", duration_s, 10 * cl.dt, 3600.0, "s")
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    n = int(round(duration_s / cl.dt))
    check_radii_range(lab.plant, r1, r2, speed, duration_s)
    x0, u0, xc0 = lab.running_state(r1, r2, speed, tension, (1.0, 1.0))
    noise = NoiseLevels(tension_sensor_std, 0.0)
    _, n_sensor = noise.draw(np.random.default_rng(seed), 1, n)
    _progress(progress, f"steady: {duration_s:g} s at {speed:g} m/s")
    results = cl.run(x0[None], xc0[None], u0[None], np.full((1, n), speed), np.full((1, n), tension),
                     np.zeros((1, n, 2)), n_sensor, [cl.runtime.parameters(r1, r2)])
    truth = lab.truth(seed, noise)
    notes = f"Virtual-lab steady running at {speed:g} m/s and {tension:g} N from r1 = {r1 * 1e3:g} mm, r2 = {r2 * 1e3:g} mm."
    return _finish(lab, "steady", results, truth, {"speed": speed, "tension": tension}, notes, name)


def lab_plant_model(lab: Lab, r1: float, r2: float, speed: float, tension: float):
    """The lab's plant as a `PlantModel` (its effects and values, sampled at the design's rate)."""
    return PlantModel.from_options(lab.effect_options, OperatingPoint(r1, r2, speed, tension), lab.closed_loop.dt,
                                   lab.plant)


def multisine(lab: Lab, excitation, *, r1: float = DEFAULT_OPERATING_POINT.r1, r2: float = DEFAULT_OPERATING_POINT.r2,
              speed: float = DEFAULT_OPERATING_POINT.speed, tension: float = DEFAULT_OPERATING_POINT.tension,
              warmup_s: float = 0.2, gain_scale: tuple[float, float] | None = None,
              tension_sensor_std: float = TENSION_SENSOR_STD, seed: int = 0, name: str | None = None,
              progress: Callable[[str], None] | None = None) -> ExperimentResult:
    """Play ``excitation`` (a `MultisineDesign`): ``excitation.runs`` runs, run r Hadamard block r % 2 of
    realisation r // 2.

    Each run starts at the trimmed operating point and plays its block for ``warmup_s`` (unlogged,
    rounded to samples) before the logged whole periods, as `noise_injection` warms up; the loop
    gains are the design's times ``gain_scale`` (default: those the excitation was designed for).
    """
    warmup_s = _check_float("warmup_s", warmup_s, 0.0, 60.0, "s")
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    gain_scale = tuple(excitation.gain_scale) if gain_scale is None else tuple(gain_scale)
    cl = lab.closed_loop
    if abs(excitation.fs - lab.design.sample_rate_hz) > 1e-9 * excitation.fs:
        raise ParameterError(f"the excitation is sampled at {excitation.fs:g} Hz but the design '{lab.design.name}' "
                             f"runs at {lab.design.sample_rate_hz:g} Hz; design it for this controller")
    skip = int(round(warmup_s / cl.dt))
    n_log = excitation.periods * excitation.period
    n = skip + n_log
    check_radii_range(lab.plant, r1, r2, speed, n * cl.dt)
    x0, u0, xc0 = lab.running_state(r1, r2, speed, tension, gain_scale)
    q = cl.runtime.parameters(r1, r2, gain_scale)
    runs = excitation.runs
    _, n_sensor = NoiseLevels(tension_sensor_std, 0.0).draw(np.random.default_rng(seed), runs, n)
    d = np.stack([excitation.run_signal(r, lead=skip) for r in range(runs)])
    results: list[ClosedLoopResult] = []
    for first in range(0, runs, RUNS_PER_CALL):
        k = min(RUNS_PER_CALL, runs - first)
        _progress(progress, f"multisine: runs {first + 1}-{first + k} of {runs} ({excitation.periods} period(s) of "
                            f"{excitation.period} samples), {excitation.rms_v:.4g} V RMS per input")
        reps = lambda a: np.repeat(a[None], k, axis=0)  # noqa: E731, B023 (used in this iteration)
        results += cl.run(reps(x0), reps(xc0), reps(u0), np.full((k, n), speed), np.full((k, n), tension),
                          d[first:first + k], n_sensor[first:first + k], [q] * k, skip=skip)
    events = tuple(e for r in results for e in r.events)
    noise = NoiseLevels(tension_sensor_std, 0.0)
    truth = dict(lab.truth(seed, noise, warmup_s=skip * cl.dt, gain_scale=list(gain_scale)),
                 ok=not events, events=[e.as_dict() for e in events])
    notes = (f"Virtual-lab multisine (tapeid excite): {len(excitation.lines)} {excitation.grid} lines, "
             f"{excitation.band_hz[0]:.3g}-{excitation.band_hz[1]:.3g} Hz, {excitation.rms_v:.4g} V RMS per input; "
             f"{runs} runs of {excitation.periods} period(s) of {excitation.period} samples alternating two "
             f"Hadamard blocks (d2's sign flipped in block 1), each from r1 = {r1 * 1e3:g} mm, r2 = {r2 * 1e3:g} mm, "
             f"{speed:g} m/s, {tension:g} N after {skip * cl.dt:g} s of unlogged warm-up with the excitation on.")
    notes += events_note(events) + plant_note(lab)
    metas = []
    for r, res in enumerate(results):
        meta = {"file": f"run-{r:02d}.csv", "kind": "other", "multisine_block": r % 2, "multisine_realisation": r // 2,
                "r1": float(res["r1_true"][0]), "r2": float(res["r2_true"][0]), "ok": res.ok}
        metas.append((meta, _columns(res, "multisine")))
    dataset = dataset_in_memory(name or "multisine", lab.design.sample_rate_hz, metas, plant=lab.plant.as_dict(),
                                operating_point={"speed": speed, "tension": tension}, truth=truth, notes=notes,
                                multisine=excitation.table())
    return ExperimentResult("multisine", tuple(results), events, truth, dataset)
