"""generator2's datasets and its random cases and scenarios (see the package docstring).

``simulate_dataset`` returns a dataset as plain data (``{"name", "sample_rate_hz", "plant",
"operating_point", "runs", "notes", "truth"}``); writing it to a folder is for its caller (the
tests write it from the format contract, the blind check hands it to `tapeid.data.dataset_in_memory`).
"""


from __future__ import annotations

__all__ = ["simulate_dataset", "random_case", "random_scenario", "RANGES", "LIBRARY_RANGES", "OUTSIDE_RANGES",
           "OPERATING_RANGES", "THICKNESSES", "N_SAMPLES", "N_STEADY"]

import math

import numpy as np

from . import _experiment  # its FS read at each call: a caller may replace it (tests/rig_set.py does)
from ._effects import OUTSIDE, T_SET, V_SET, check_effects
from ._experiment import R1_MID, R1_STEADY, run_experiment
from ._plant import TABLE_II

N_SAMPLES = 1024
N_STEADY = 4096
#: A start-up (``startups``): the speed set-point rises from rest to the operating speed along a
#: raised cosine of this duration [s], starting `START_HOLD` s into the record, the tension held.
#: Half a second: this generator's speed loop (crossover near 1 Hz) and its feed-forward (no
#: acceleration term) would let a faster ramp pull the tape slack.
START_RISE = 0.5
START_HOLD = 0.02

#: the magnitudes ``random_case`` draws from (uniform in each interval)
RANGES = {
    "transport_delay": {"tau": (0.003, 0.010)},  # s
    "sensor_lag": {"tau": (0.003, 0.010)},  # s
    "amplifier_lag": {"tau": (0.002, 0.006)},  # s
    "air_entrainment": {"K_eff": (450.0, 1300.0)},  # N/m (nominal K = 2000)
    "coulomb_friction": {"C": (1.0e-3, 4.0e-3)},  # N m
    "reel_eccentricity": {"e": (1.5e-6, 4e-6)},  # m; reel 1 or 2 with equal probability
    "torque_mismatch": {"ratio": (0.80, 0.92)},  # or its mirror (1.08, 1.20), equal probability
}
CASES = ("none",) + tuple(RANGES)
#: the library effects `random_scenario` combines: ``RANGES`` and the measurement delay
LIBRARY_RANGES = {**RANGES, "measurement_delay": {"tau": (0.002, 0.008)}}  # s
#: the effects outside the library `random_scenario` draws
OUTSIDE_RANGES = {
    "load_cell_resonance": {"f_hz": (60.0, 120.0), "zeta": (0.05, 0.2)},  # Hz, -
    "idler_roller": {"f_hz": (60.0, 150.0), "split": (0.35, 0.65)},  # Hz, -
}
#: operating points `random_scenario` draws (uniform): speed [m/s], tension [N]
OPERATING_RANGES = {"speed": (3.0, 5.0), "tension": (0.2, 0.28)}
#: tape thicknesses [m] `random_scenario` draws from (equal probability)
THICKNESSES = (10e-6, 15e-6)


def random_case(rng: np.random.Generator) -> tuple[str, dict[str, float]]:
    """An effect drawn uniformly from ``none`` and the seven library effects, and a magnitude drawn
    uniformly from ``RANGES`` (``reel`` 1 or 2; a torque ratio below or above 1)."""
    name = CASES[int(rng.integers(len(CASES)))]
    if name == "none":
        return "none", {}
    params = {}
    for k, (lo, hi) in RANGES[name].items():
        params[k] = float(rng.uniform(lo, hi))
    if name == "reel_eccentricity":
        params = {"reel": int(rng.integers(1, 3)), "e": params["e"]}
    if name == "torque_mismatch" and rng.uniform() < 0.5:
        params["ratio"] = 2.0 - params["ratio"]  # mirror into (1.08, 1.20)
    return name, params


def _checked(name: str, v, lo: float, hi: float, unit: str) -> float:
    v = float(v)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{name} = {v} {unit} outside [{lo}, {hi}] {unit}")
    return v


def simulate_dataset(effects: dict[str, dict[str, float]] | None, seed: int, runs: int = 20,
                     steady: bool = False, name: str | None = None,
                     steady_samples: int = N_STEADY, speed: float | None = None, tension: float | None = None,
                     thickness: float | None = None, steps: dict | None = None, sample_rate_hz: float | None = None,
                     startups: int = 0, startup_s: float = 2.0, steady_speeds=(), steady_s: float = 2.0) -> dict:
    """The dataset of ``runs`` noise-injection runs (1024 samples at 500 Hz, 5 m/s, 0.28 N,
    middle of each run at r1 = 13 mm, r2 = 19 mm) and, if ``steady``, one steady run without
    injection (``steady_samples``, default 4096, r1 from 17.9 mm down to about 13.8 mm). ``name``:
    the dataset name (default from the effects and seed). Returns ``{"name", "sample_rate_hz",
    "plant", "operating_point", "runs", "notes", "truth"}`` (``runs``: ``{"kind", "columns": {name: 1-D array}}``
    each), the truth being:
    ``{"effect": name or "none", "params": {...}, "effects": {name: params}, "best": name, "seed": seed}``
    (never written to disk). With several effects, ``effect``/``best`` are their names joined by
    ``+`` (in the order given) and ``params`` is empty: read ``effects``. With an effect outside the
    library, ``best`` is ``"unexplained"`` (what a diagnosis should answer).

    ``speed`` [m/s] (0.5..10), ``tension`` [N] (0.05..0.6): the operating point, the controller's
    set-points, written to ``[operating_point]`` (default 5 m/s, 0.28 N). ``thickness`` [m]
    (2..30 um): the tape, written to ``[plant]`` with ``K`` scaled by thickness/10 um (E t w / L;
    default Table II: 10 um, K = 2000 N/m). Given any of them, the truth also holds
    ``"operating_point": {"speed", "tension"}`` and ``"thickness"``.

    ``steps``: ``{"v_ref": (R, n), "T_ref": (R, n)}`` [m/s], [N], set-point schedules (a rig playing
    speed and tension steps, e.g. the file of ``tapeid excite --steps``): R more runs without
    injection, of kind ``other``, each from the operating point with the middle of its record at
    r1 = 13 mm, r2 = 19 mm, the set-points stepped as given.

    ``sample_rate_hz``: the loop's and the logs' rate (default 500 Hz; 1000 for a 1 kHz rig; the
    runs keep their sample counts). ``startups``: that many start-ups of ``startup_s`` [s] (kind
    ``startup``), each from rest at the operating tension, the speed set-point a raised cosine to
    the operating speed over `START_RISE`; ``steady_speeds`` [m/s]: one steady run of ``steady_s``
    [s] at each speed (kind ``steady``; the operating point, the film's reference, stays ``speed``).
    Both after the runs above (their random streams are drawn after them, so adding them leaves the
    others as they were), each with the middle of its record at r1 = 13 mm.
    """
    fx = check_effects(effects)
    custom = not (speed is None and tension is None and thickness is None)
    speed = V_SET if speed is None else _checked("speed", speed, 0.5, 10.0, "m/s")
    tension = T_SET if tension is None else _checked("tension", tension, 0.05, 0.6, "N")
    params = dict(TABLE_II)
    if thickness is not None:
        params["thickness"] = _checked("thickness", thickness, 2e-6, 30e-6, "m")
        params["K"] = TABLE_II["K"] * params["thickness"] / TABLE_II["thickness"]
    fs = _experiment.FS if sample_rate_hz is None else _checked("sample_rate_hz", sample_rate_hz, 100.0, 5000.0, "Hz")
    startups = int(startups)
    if startups < 0:
        raise ValueError(f"startups = {startups}; expected a count >= 0")
    steady_speeds = [_checked("steady_speeds", v, 0.1, 10.0, "m/s") for v in steady_speeds]
    rng = np.random.default_rng(seed)
    rng_runs, rng_steady = rng.spawn(2)
    out_runs = []
    if runs > 0:
        cols = run_experiment(params, fx, rng_runs, runs, N_SAMPLES, inject=True, speed=speed, tension=tension, fs=fs)
        for i in range(runs):
            out_runs.append({"kind": "noise_injection", "columns": {c: v[:, i] for c, v in cols.items()}})
    if steady:
        cols = run_experiment(params, fx, rng_steady, 1, int(steady_samples), inject=False, r1_first=R1_STEADY,
                              speed=speed, tension=tension, fs=fs)
        out_runs.append({"kind": "steady", "columns": {c: v[:, 0] for c, v in cols.items()}})
    if steps is not None:
        v_set, T_set = (np.atleast_2d(np.asarray(steps[k], float)) for k in ("v_ref", "T_ref"))
        if v_set.shape != T_set.shape or not (np.all(np.isfinite(v_set)) and np.all(np.isfinite(T_set))):
            raise ValueError(f"steps: v_ref {v_set.shape} and T_ref {T_set.shape}: expected two finite (runs, samples)"
                             f" arrays of one shape")
        if np.any(T_set < 0.05) or np.any(T_set > 0.6) or np.any(np.abs(v_set) > 10.0):
            raise ValueError("steps: set-points outside |v_ref| <= 10 m/s, 0.05 <= T_ref <= 0.6 N")
        (rng_steps,) = rng.spawn(1)  # after the two above: the noise and steady runs stay as they were
        for i in range(len(v_set)):
            cols = run_experiment(params, fx, rng_steps, 1, v_set.shape[1], inject=False, speed=speed,
                                  tension=tension, v_set=v_set[i], T_set=T_set[i], fs=fs)
            out_runs.append({"kind": "other", "columns": {c: v[:, 0] for c, v in cols.items()}})
    plays = []  # (kind, speed set-points, starting speed)
    if startups:
        for n in [int(round(startup_s * fs))] * startups:
            s = np.clip((np.arange(n) / fs - START_HOLD) / START_RISE, 0.0, 1.0)
            plays.append(("startup", speed * 0.5 * (1.0 - np.cos(math.pi * s)), 0.0))
    for v in steady_speeds:
        plays.append(("steady", np.full(int(round(steady_s * fs)), v), v))
    if plays:
        (rng_more,) = rng.spawn(1)  # after the runs above, which stay as they were
        for kind, v_sched, v0 in plays:
            # the first radius that puts the record's middle at r1 = 13 mm (eq. 1: d(r1^2)/dt = -eps V / pi)
            wound = float(np.sum(np.abs(v_sched[:len(v_sched) // 2]))) / fs
            r1_first = math.sqrt(R1_MID**2 + params["thickness"] * wound / math.pi)
            cols = run_experiment(params, fx, rng_more, 1, len(v_sched), inject=False, r1_first=r1_first,
                                  speed=speed, tension=tension, v_set=v_sched, T_set=np.full(len(v_sched), tension),
                                  v_start=v0, fs=fs)
            out_runs.append({"kind": kind, "columns": {c: v[:, 0] for c, v in cols.items()}})
    label = name or ("g2-" + ("+".join(fx) if fx else "none") + f"-s{seed}")
    effect = next(iter(fx)) if len(fx) == 1 else ("none" if not fx else "+".join(fx))
    best = "unexplained" if any(n in OUTSIDE for n in fx) else effect
    truth = {"effect": effect, "params": dict(fx[effect]) if len(fx) == 1 else {},
             "effects": {k: dict(v) for k, v in fx.items()}, "best": best, "seed": int(seed)}
    if custom:
        truth["operating_point"] = {"speed": speed, "tension": tension}
        truth["thickness"] = params["thickness"]
    return {"name": label, "sample_rate_hz": fs, "plant": params, "operating_point": {"speed": speed, "tension": tension},
            "runs": out_runs, "notes": "second independent generator (tapeid.generator2)", "truth": truth}


def _draw_library(rng: np.random.Generator, name: str) -> dict[str, float]:
    """Magnitudes of library effect ``name`` from ``LIBRARY_RANGES``, as `random_case` draws them."""
    params = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in LIBRARY_RANGES[name].items()}
    if name == "reel_eccentricity":
        params = {"reel": int(rng.integers(1, 3)), "e": params["e"]}
    if name == "torque_mismatch" and rng.uniform() < 0.5:
        params["ratio"] = 2.0 - params["ratio"]  # mirror into (1.08, 1.20)
    return params


def random_scenario(rng: np.random.Generator, kind: str | None = None) -> dict:
    """A scenario: effects, operating point and tape, all from ``rng`` (reproducible by seed).

    ``kind`` (drawn with equal probability when None): ``"combination"``, 2 or 3 distinct library
    effects of ``LIBRARY_RANGES``; ``"outside"``, one effect of ``OUTSIDE_RANGES``, alone or (half
    the time) with one library effect. Speed and tension uniform in ``OPERATING_RANGES``, the
    thickness one of ``THICKNESSES``. Returns ``{"kind", "effects": {name: params}, "speed",
    "tension", "thickness", "expected"}``, ``expected`` being the effects' names (combination) or
    ``"unexplained"`` (outside).
    """
    kinds = ("combination", "outside")
    if kind is None:
        kind = kinds[int(rng.integers(2))]
    if kind not in kinds:
        raise ValueError(f"kind = {kind!r}; expected one of {kinds} or None")
    library = tuple(LIBRARY_RANGES)
    effects: dict[str, dict[str, float]] = {}
    if kind == "combination":
        k = int(rng.integers(2, 4))
        for i in sorted(rng.choice(len(library), size=k, replace=False)):
            effects[library[int(i)]] = _draw_library(rng, library[int(i)])
    else:
        outside = tuple(OUTSIDE_RANGES)
        name = outside[int(rng.integers(len(outside)))]
        effects[name] = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in OUTSIDE_RANGES[name].items()}
        if rng.uniform() < 0.5:
            extra = library[int(rng.integers(len(library)))]
            effects[extra] = _draw_library(rng, extra)
    speed = float(rng.uniform(*OPERATING_RANGES["speed"]))
    tension = float(rng.uniform(*OPERATING_RANGES["tension"]))
    thickness = THICKNESSES[int(rng.integers(len(THICKNESSES)))]
    expected = "+".join(effects) if kind == "combination" else "unexplained"
    return {"kind": kind, "effects": effects, "speed": speed, "tension": tension, "thickness": thickness,
            "expected": expected}
