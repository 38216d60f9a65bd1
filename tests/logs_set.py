"""The logs-only set (issue 24, "What it must show"): datasets of ordinary operation, no noise injected.

Start-ups from rest, steady runs at two speeds and the set-point step runs of ``tapeid excite
--steps`` (`tapeid.lab.design_steps`), from the virtual lab (`tapeid.lab`, the paper's design) and
from the independent generator (`tapeid.generator2`, its own plant, PI loops and sensors), at
500 Hz and 1 kHz, on plants with the air film (speed-dependent), lags, delays (input and
measurement) and a torque ratio. Each `LogCase` holds its truth; `dataset` makes it in memory
(deterministic: seeded), `score` compares what `tapeid.ident.identify` reports with the truth:

* every reported parameter's error within `Z_LIMIT` of its reported standard error;
* every parameter the output calls identifiable within `tolerance` of the truth (5 %, lags 15 %,
  delays 0.5 ms), the spring at the operating speed (``K_eff at 5 m/s``) included;
* no crash (the caller catches it).

The truth of a plain spring ``K`` fitted on a plant with an air film is the spring at the speed the
runs observe it (`tapeid.ident` reports that speed, ``observed``), by each generator's own film law
(the lab: `tapeid.model.air_spring_constant`, (V/5)^(2/3) (0.28/T)^(2/3); generator2: its span grows
as (|V|/5) sqrt(0.28/T)): a weighted mean speed, so an approximation when the runs mix speeds.

Used by tests/test_logs_set.py (a slice) and benchmarks/bench_logs_set.py (the whole set, the table).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tapeid.control import load_design
from tapeid.data import dataset_in_memory
from tapeid.generator2 import TABLE_II, simulate_dataset
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, design_steps, startup, steady, steps
from tapeid.model import PlantParameters, air_spring_constant

ROOT = Path(__file__).resolve().parents[1]
PLANT = PlantParameters()
#: The dataset's operating point (both generators' film is referred to it: K_eff at 5 m/s, 0.28 N).
OPERATING_POINT = {"speed": 5.0, "tension": 0.28}
#: Record lengths [s]: a start-up, a steady run (a step run is the schedule's nine 0.5 s dwells).
STARTUP_S = 2.0
STEADY_S = 2.0
#: generator2's air-film time constant [s] (fixed in it: ``_effects.AIR_TAU``).
G2_TAU_AIR = 0.3
#: Errors within this many reported standard errors.
Z_LIMIT = 3.0
#: The neutral value of each parameter an effect adds (what the truth is when the plant has none).
NEUTRAL = {"tau": 0.0, "measurement_delay.tau": 0.0, "sensor_lag.tau": 0.0, "amplifier_lag.tau": 0.0,
           "torque_mismatch.ratio": 1.0}
#: The fit's name of each effect's parameter (the spec's effect name -> parameter -> reported name).
REPORTED_NAME = {("transport_delay", "tau"): "tau", ("measurement_delay", "tau"): "measurement_delay.tau",
                 ("sensor_lag", "tau"): "sensor_lag.tau", ("amplifier_lag", "tau"): "amplifier_lag.tau",
                 ("torque_mismatch", "ratio"): "torque_mismatch.ratio",
                 ("air_entrainment", "K_eff"): "air_entrainment.K_eff",
                 ("air_entrainment", "tau_air"): "air_entrainment.tau_air"}
DELAYS = ("tau", "measurement_delay.tau")
LAGS = ("sensor_lag.tau", "amplifier_lag.tau", "air_entrainment.tau_air")
DELAY_TOLERANCE = 5e-4  # s
LAG_TOLERANCE = 0.15
TOLERANCE = 0.05


@dataclass(frozen=True)
class LogCase:
    """One dataset: its generator, rate, plant effects (the spec's names), runs and seed.

    ``startups`` start-ups from rest (2 s each), one steady run (2 s) per speed of ``steady_speeds``
    [m/s], ``step_runs`` runs of the default step schedule (4.5 s each); ``sensor`` adds a
    disturbance to the lab's logged tension (``hum``: 3 mN of 50 Hz; ``drift``: a random walk).
    """

    label: str
    generator: str  # "lab" or "generator2"
    rate_hz: float
    effects: dict = field(default_factory=dict)
    startups: int = 1
    steady_speeds: tuple[float, ...] = (0.5,)
    step_runs: int = 0
    sensor: str | None = None
    seed: int = 0

    def runs_text(self) -> str:
        parts = [f"{self.startups} start-up" + ("s" if self.startups > 1 else "")] if self.startups else []
        parts += [f"steady {v:g} m/s" for v in self.steady_speeds]
        parts += [f"{self.step_runs} step run" + ("s" if self.step_runs > 1 else "")] if self.step_runs else []
        return " + ".join(parts)

    def effects_text(self) -> str:
        return ", ".join(f"{n} " + ",".join(f"{k}={v:g}" for k, v in p.items()) for n, p in self.effects.items()) \
            or "none"


_LAB_LAGS = {"transport_delay": {"tau": 2e-3}, "sensor_lag": {"tau": 6e-3}, "amplifier_lag": {"tau": 3e-3}}
_FIG4 = {"air_entrainment": {"K_eff": 600.0, "tau_air": 0.5}, **_LAB_LAGS}
_LAB, _G2 = "lab", "generator2"

CASES: tuple[LogCase, ...] = (
    # the lab, 500 Hz: one 2 s start-up and one 2 s steady run at 0.5 m/s (the set's first seven)
    LogCase("plain", _LAB, 500, _LAB_LAGS),
    LogCase("film", _LAB, 500, _FIG4),
    # 1 ms: with 2 ms more in the tension's measurement the lab's loop (2 ms input delay, 6 and 3 ms
    # lags) oscillates until the tape is slack in most samples, and the dataset is refused; at 1 ms
    # the start-up still swings down to 0.02 N (the loop near its limit), at 0.5 ms it does not
    LogCase("meas-delay", _LAB, 500, {**_LAB_LAGS, "measurement_delay": {"tau": 1e-3}}),
    LogCase("meas-delay-0.5", _LAB, 500, {**_LAB_LAGS, "measurement_delay": {"tau": 5e-4}}),
    LogCase("lag-hum", _LAB, 500, {"transport_delay": {"tau": 2e-3}, "sensor_lag": {"tau": 4e-3}}, sensor="hum"),
    LogCase("kt-drift", _LAB, 500, {**_LAB_LAGS, "torque_mismatch": {"ratio": 1.08}}, sensor="drift"),
    LogCase("no-delay", _LAB, 500, {"sensor_lag": {"tau": 6e-3}, "amplifier_lag": {"tau": 3e-3}}),
    # the lab, 500 Hz: steady runs at two speeds, the step runs
    LogCase("L-film-2speeds", _LAB, 500, _FIG4, steady_speeds=(0.5, 5.0), seed=3),
    LogCase("L-steady2-lags", _LAB, 500, _LAB_LAGS, startups=0, steady_speeds=(0.5, 2.0), seed=4),
    LogCase("L-steps-fig4", _LAB, 500, _FIG4, startups=0, steady_speeds=(), step_runs=1, seed=5),
    LogCase("L-steps-kt-md", _LAB, 500, {**_LAB_LAGS, "torque_mismatch": {"ratio": 0.92},
                                         "measurement_delay": {"tau": 5e-4}},
            startups=0, steady_speeds=(), step_runs=1, seed=6),
    LogCase("L-fig4+steps", _LAB, 500, _FIG4, startups=2, steady_speeds=(0.5,), step_runs=1, seed=7),
    # the lab, 1 kHz
    LogCase("L1k-plain", _LAB, 1000, _LAB_LAGS, seed=11),
    LogCase("L1k-steps-fig4", _LAB, 1000, _FIG4, startups=0, steady_speeds=(), step_runs=1, seed=12),
    LogCase("L1k-kt-2speeds", _LAB, 1000, {**_LAB_LAGS, "torque_mismatch": {"ratio": 1.08}},
            steady_speeds=(0.5, 2.0), seed=13),
    LogCase("L1k-meas-delay", _LAB, 1000, {**_LAB_LAGS, "measurement_delay": {"tau": 1e-3}}, seed=14),
    # generator2, 500 Hz
    LogCase("G-steps-film", _G2, 500, {"air_entrainment": {"K_eff": 800.0}, "sensor_lag": {"tau": 4e-3}},
            startups=0, steady_speeds=(), step_runs=1, seed=21),
    LogCase("G-steps-lags", _G2, 500, {"transport_delay": {"tau": 3e-3}, "sensor_lag": {"tau": 5e-3},
                                       "amplifier_lag": {"tau": 3e-3}},
            startups=0, steady_speeds=(), step_runs=1, seed=22),
    LogCase("G-steps-kt-md", _G2, 500, {"torque_mismatch": {"ratio": 1.1}, "measurement_delay": {"tau": 2e-3}},
            startups=0, steady_speeds=(), step_runs=1, seed=23),
    LogCase("G-film-2speeds", _G2, 500, {"air_entrainment": {"K_eff": 800.0}, "transport_delay": {"tau": 3e-3}},
            steady_speeds=(0.5, 5.0), seed=24),
    LogCase("G-lags-start", _G2, 500, {"transport_delay": {"tau": 2e-3}, "sensor_lag": {"tau": 6e-3},
                                       "amplifier_lag": {"tau": 3e-3}}, seed=25),
    LogCase("G-plain-2speeds", _G2, 500, {}, steady_speeds=(0.5, 2.0), seed=26),
    # generator2, 1 kHz
    LogCase("G1k-steps-film", _G2, 1000, {"air_entrainment": {"K_eff": 700.0}, "amplifier_lag": {"tau": 3e-3}},
            startups=0, steady_speeds=(), step_runs=1, seed=31),
    LogCase("G1k-kt-2speeds", _G2, 1000, {"transport_delay": {"tau": 3e-3}, "torque_mismatch": {"ratio": 0.9}},
            steady_speeds=(0.5, 2.0), seed=32),
    LogCase("G1k-steps-md", _G2, 1000, {"measurement_delay": {"tau": 1e-3}, "sensor_lag": {"tau": 4e-3}},
            startups=0, steady_speeds=(), step_runs=1, seed=33),
)
BY_LABEL = {c.label: c for c in CASES}


# ----------------------------------------------------------------------------- truth

def truth(case: LogCase) -> dict[str, float]:
    """The true value of every parameter the fit can report, by its reported name (a lag or delay
    the plant has not: 0; no torque mismatch: 1; no air film: ``air_entrainment.K_eff`` = K)."""
    out = {"K": PLANT.K if case.generator == _LAB else TABLE_II["K"],
           "D": PLANT.D if case.generator == _LAB else TABLE_II["D"], **NEUTRAL}
    for name, params in case.effects.items():
        for k, v in params.items():
            out[REPORTED_NAME[(name, k)]] = float(v)
    if "air_entrainment" in case.effects and case.generator == _G2:
        out["air_entrainment.tau_air"] = G2_TAU_AIR
    if "air_entrainment" not in case.effects:  # a film the plant has not: absent at K_eff = K (tau_air: no truth)
        out["air_entrainment.K_eff"] = out["K"]
    return out


def spring_at(case: LogCase, speed: float, tension: float = OPERATING_POINT["tension"]) -> float:
    """The steady spring constant [N/m] of the case's plant at ``speed`` [m/s] and ``tension`` [N]."""
    t = truth(case)
    if "air_entrainment" not in case.effects:
        return t["K"]
    K, K_eff = t["K"], t["air_entrainment.K_eff"]
    if case.generator == _LAB:
        return air_spring_constant(K, K_eff, speed, tension)
    # generator2: span L + dL, dL = L (K/K_eff - 1) (|V|/5) sqrt(0.28/T) (its _effects.py)
    grow = (K / K_eff - 1.0) * abs(speed) / OPERATING_POINT["speed"] * math.sqrt(
        OPERATING_POINT["tension"] / max(tension, 0.05))
    return K / (1.0 + grow)


# ----------------------------------------------------------------------------- building

def _sensor_added(kind: str | None, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sensor disturbances on the lab's logged tension [N]: 50 Hz hum of 3 mN, or a random-walk
    drift (1 mN/sqrt(s))."""
    if kind == "hum":
        return 3e-3 * np.sin(2 * np.pi * 50.0 * t + 0.3)
    if kind == "drift":
        return np.cumsum(rng.normal(0.0, 1e-3 * np.sqrt(t[1] - t[0]), len(t)))
    return np.zeros_like(t)


def _options(effects: dict) -> list[str]:
    return [f"{name}:" + ",".join(f"{k}={v!r}" for k, v in p.items()) for name, p in effects.items()]


def _design(rate_hz: float):
    return dataclasses.replace(load_design(ROOT / "design" / "paper.toml"), sample_rate_hz=float(rate_hz))


@functools.cache
def _lab(rate_hz: float, options: tuple[str, ...]) -> Lab:
    return Lab.create(_design(rate_hz), options)


@functools.cache
def _nominal_schedule(rate_hz: float, runs: int):
    """The default step schedule, designed (and checked) on the paper's design at this rate on the
    calibrated Fig. 4 plant, as ``tapeid excite --steps`` does by default: what a rig (the lab's
    plant of the case, or generator2) is then given to play. (Its set-points do not depend on the
    plant, its check does: on the lab's plant with a torque ratio 0.92 and a 0.5 ms measurement delay
    the check refuses the default steps, the tension peaking at 0.397 N past the 0.392 N band.)"""
    lab = Lab.create(_design(rate_hz), PAPER_FIG4_EFFECTS, compile=False)  # as excite: no compile
    return design_steps(lab, runs=runs)


def _lab_runs(case: LogCase, seed: int) -> list:
    lab = _lab(case.rate_hz, tuple(_options(case.effects)))
    played = []
    if case.startups:
        played.append(startup(lab, radii=[(0.013, 0.019)] * case.startups, duration_s=STARTUP_S, seed=seed))
    for i, v in enumerate(case.steady_speeds):
        played.append(steady(lab, duration_s=STEADY_S, speed=v, seed=seed + 1 + i))
    if case.step_runs:  # the schedule excite writes by default (checked on the Fig. 4 plant), played on this one
        played.append(steps(lab, _nominal_schedule(case.rate_hz, case.step_runs), seed=seed + 10))
    logged = [run for res in played for run in res.dataset.runs]
    rng = np.random.default_rng(seed + 7)
    runs = []
    for i, r in enumerate(logged):
        signals = dict(r.signals)
        signals["T"] = signals["T"] + _sensor_added(case.sensor, r.t, rng)
        runs.append((dict(r.table, file=f"run-{i:02d}.csv"), {"t": r.t, **signals}))
    return runs, sum(len(res.events) for res in played)


def _g2_runs(case: LogCase, seed: int) -> tuple[list, dict]:
    if case.sensor is not None:
        raise ValueError(f"{case.label}: the added sensor disturbances are the lab's only")
    sched = _nominal_schedule(case.rate_hz, case.step_runs) if case.step_runs else None
    made = simulate_dataset(case.effects or None, seed, runs=0, name=case.label,
                            steps=None if sched is None else {"v_ref": sched.v_ref, "T_ref": sched.T_ref},
                            sample_rate_hz=case.rate_hz, startups=case.startups, startup_s=STARTUP_S,
                            steady_speeds=case.steady_speeds, steady_s=STEADY_S)
    runs = [({"file": f"run-{i:02d}.csv", "kind": r["kind"], "r1": float(r["columns"]["r1"][0]),
              "r2": float(r["columns"]["r2"][0])}, r["columns"]) for i, r in enumerate(made["runs"])]
    return runs, made["plant"]


def dataset(case: LogCase, seed_offset: int = 0):
    """The case's dataset in memory (`tapeid.data.dataset_in_memory`; no ``[truth]`` table), at the
    operating point 5 m/s, 0.28 N; ``seed_offset`` is added to the case's seed. Its notes count the
    tape events (the lab's: slack or over 0.6 N; generator2's: in the logged tension): the lab's
    start-ups of ``meas-delay`` and ``lag-hum`` hold some (the loop near its limit), kept as the set's
    first seven had them."""
    seed = case.seed + seed_offset
    if case.generator == _LAB:
        (runs, events), plant = _lab_runs(case, seed), PLANT.as_dict()
    elif case.generator == _G2:
        runs, plant = _g2_runs(case, seed)
        events = sum(int(np.sum((c["T"] <= 0.0) | (c["T"] > 0.6))) for _, c in runs)
    else:
        raise ValueError(f"{case.label}: generator {case.generator!r}; expected 'lab' or 'generator2'")
    notes = f"logs-only set (issue 24): {case.runs_text()}; {events} tape event(s) (slack or over 0.6 N)"
    return dataset_in_memory(case.label, float(case.rate_hz), runs, plant=plant, operating_point=OPERATING_POINT,
                             notes=notes)


# ----------------------------------------------------------------------------- scoring

def tolerance(name: str, true: float) -> tuple[float, str]:
    """How close an identifiable parameter must be: (absolute tolerance, in words)."""
    if name in DELAYS:
        return DELAY_TOLERANCE, "0.5 ms"
    if name in LAGS:
        # a lag that is absent (truth 0) is held to the delays' 0.5 ms
        return (LAG_TOLERANCE * abs(true), "15 %") if true > 0 else (DELAY_TOLERANCE, "0.5 ms")
    return TOLERANCE * abs(true), "5 %"


@dataclass
class Row:
    """One reported parameter against its truth."""

    name: str
    truth: float | None
    value: float
    se: float
    identifiable: bool | None  # the output's verdict (None: it gives none)
    note: str = ""

    @property
    def z(self) -> float:
        if self.truth is None:
            return math.nan
        return (self.value - self.truth) / self.se if self.se > 0 and math.isfinite(self.se) else math.inf

    @property
    def within_se(self) -> bool:
        return self.truth is not None and abs(self.z) <= Z_LIMIT

    @property
    def within_tolerance(self) -> bool | None:
        """Within its tolerance when called identifiable (None: not called identifiable)."""
        if self.identifiable is not True or self.truth is None:
            return None
        return abs(self.value - self.truth) <= tolerance(self.name, self.truth)[0]


@dataclass
class Score:
    """A dataset's rows, the spring at the operating speed, and what the fit left out."""

    rows: list[Row]
    operating: Row | None  # "K_eff at 5 m/s": its verdict and value (scored for tolerance only)
    missed: list[str]
    structure: str
    adequate: bool

    @property
    def scored(self) -> list[Row]:
        return [r for r in self.rows if r.truth is not None]

    @property
    def all_within_se(self) -> bool:
        return all(r.within_se for r in self.scored)

    @property
    def identifiable_rows(self) -> list[Row]:
        return [r for r in [*self.rows, self.operating] if r is not None and r.within_tolerance is not None]

    @property
    def identifiable_ok(self) -> bool:
        return all(r.within_tolerance for r in self.identifiable_rows)

    @property
    def passed(self) -> bool:
        return self.all_within_se and self.identifiable_ok


def score(case: LogCase, ident) -> Score:
    """Compare `tapeid.ident.identify`'s answer on the case's dataset with its truth."""
    t = truth(case)
    verdict = {v.name: v for v in ident.identifiability}
    observed = dict(getattr(ident, "observed", {}) or {})
    film = "air_entrainment" in case.effects
    rows = []
    for n, v, s in zip(ident.fit.names, ident.fit.values, ident.fit.se):
        true, note = t.get(n), ""
        if n == "K" and film:  # a plain spring on a film plant: the spring where the runs observe it
            at = observed["K"].speed if "K" in observed else OPERATING_POINT["speed"]
            true, note = spring_at(case, at), f"K at {at:.3g} m/s"
        ok = verdict[n].identifiable if n in verdict else None
        rows.append(Row(n, true, float(v), float(s), ok, note))
    operating = None
    for v in ident.identifiability:
        if v.name.startswith("K_eff at"):
            operating = Row(v.name, spring_at(case, OPERATING_POINT["speed"]), float(v.value), float(v.crlb),
                            bool(v.identifiable), v.reason)
    missed = [k for k, true in t.items() if k not in ("K", "D") and k not in ident.fit.names
              and true != NEUTRAL.get(k) and (film or k != "air_entrainment.K_eff")]
    return Score(rows, operating, missed, "+".join(ident.structure) or "none", bool(ident.adequate))
