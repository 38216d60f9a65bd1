"""A second, independent data generator for the tests (issue 6 item 3).

Shares no code with ``tapeid``: the paper's nonlinear plant (eqs. 1-11, Table II) in numpy,
integrated by a fixed-step Heun (explicit trapezoid) rule at 0.2 ms, 10 steps per 2 ms sample,
vectorised across the runs (``plant``); the effects of
``shared/spec/diagnosis.md`` implemented from their physics (``effects``); a closed loop at 500 Hz
with decoupling (eq. 19) and two PI loops, uniform-coloured noise injection, a noisy 12-bit tension
sensor and a 2048-count encoder (``experiment``); the dataset written from the format contract
(``writer``).

Public API
----------
``make_dataset(path, effects, seed, runs=20, steady=False) -> truth``
    ``effects``: ``None`` or ``{name: {param: value}}`` with the spec's names and parameters, one or
    several combined. The truth is returned, never written (the dataset has no [truth] table).
``random_case(rng) -> (effect_name or "none", params)``
    uniform over ``none`` and the seven effects, magnitude uniform in ``RANGES``.

What the data can show: every run is at 5 m/s and 0.28 N, so ``coulomb_friction`` only adds a
constant torque (taken up by the integrators: invisible in the FRFs, only in the steady-state
commands) and the speed/tension dependence of ``air_entrainment`` is not exercised.
"""

from __future__ import annotations

import numpy as np

from .effects import T_SET, V_SET, check_effects
from .experiment import FS, R1_STEADY, run_experiment
from .plant import TABLE_II
from .writer import write_dataset

__all__ = ["make_dataset", "random_case", "RANGES", "N_SAMPLES", "N_STEADY", "TABLE_II"]

N_SAMPLES = 1024
N_STEADY = 4096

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


def make_dataset(path, effects: dict[str, dict[str, float]] | None, seed: int, runs: int = 20,
                 steady: bool = False, name: str | None = None,
                 steady_samples: int = N_STEADY) -> dict:
    """Write a dataset of ``runs`` noise-injection runs (1024 samples at 500 Hz, 5 m/s, 0.28 N,
    middle of each run at r1 = 13 mm, r2 = 19 mm) and, if ``steady``, one steady run without
    injection (``steady_samples``, default 4096, r1 from 17.9 mm down to about 13.8 mm). ``name``:
    the dataset name (default from the effects and seed). Returns the truth:
    ``{"effect": name or "none", "params": {...}, "effects": {name: params}, "best": name, "seed": seed}``
    (never written to disk). With several effects, ``effect``/``best`` are their names joined by
    ``+`` (in the order given) and ``params`` is empty: read ``effects``.
    """
    fx = check_effects(effects)
    rng = np.random.default_rng(seed)
    rng_runs, rng_steady = rng.spawn(2)
    out_runs = []
    if runs > 0:
        cols = run_experiment(TABLE_II, fx, rng_runs, runs, N_SAMPLES, inject=True)
        for i in range(runs):
            out_runs.append({"kind": "noise_injection", "columns": {c: v[:, i] for c, v in cols.items()}})
    if steady:
        cols = run_experiment(TABLE_II, fx, rng_steady, 1, int(steady_samples), inject=False, r1_first=R1_STEADY)
        out_runs.append({"kind": "steady", "columns": {c: v[:, 0] for c, v in cols.items()}})
    label = name or ("g2-" + ("+".join(fx) if fx else "none") + f"-s{seed}")
    write_dataset(path, label, FS, TABLE_II, {"speed": V_SET, "tension": T_SET}, out_runs,
                  notes="second independent generator (tests/generator2)")
    best = next(iter(fx)) if len(fx) == 1 else ("none" if not fx else "+".join(fx))
    return {"effect": best, "params": dict(fx[best]) if len(fx) == 1 else {},
            "effects": {k: dict(v) for k, v in fx.items()}, "best": best, "seed": int(seed)}
