"""Logs without injection (issue 24): does every reported error cover the error of its parameter?

A small logs-only set from the virtual lab: each dataset one 2 s start-up from rest (13/19 mm) and
one 2 s steady run at 0.5 m/s (the dataset's operating point 5 m/s, 0.28 N), no noise injected,
on plants with a plain spring, the air film, lags, a measurement delay, a torque ratio 1.08 with a
slowly drifting tension sensor, and a 4 ms sensor lag with 50 Hz mains hum on the tension. For each
reported parameter it prints the truth, the value with its reported standard error (the largest of
Fisher's, the block sandwich's and the windows' scatter: `tapeid.ident._fit_logs.honest_covariance`),
the error in reported standard errors, Fisher's (white-residual) error alone and the error in
those, and the identifiability verdict; then the share of parameters within 3 reported errors.

Usage: ``python benchmarks/bench_logs_set.py [--cases plain,film,...] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tapeid.control import load_design  # noqa: E402
from tapeid.data import dataset_in_memory  # noqa: E402
from tapeid.ident import identify  # noqa: E402
from tapeid.lab import Lab, startup, steady  # noqa: E402
from tapeid.model import PlantParameters  # noqa: E402

PLANT = PlantParameters()
LAGS = ("transport_delay:tau=0.002", "sensor_lag:tau=0.006", "amplifier_lag:tau=0.003")
NO_EFFECT = {"sensor_lag.tau": 0.0, "amplifier_lag.tau": 0.0, "measurement_delay.tau": 0.0,
             "torque_mismatch.ratio": 1.0, "tau": 0.0}
BASE = {"K": PLANT.K, "D": PLANT.D, "tau": 2e-3, "sensor_lag.tau": 6e-3, "amplifier_lag.tau": 3e-3}
#: name: (lab effects, truth of the reported parameters, what is added to the logged tension)
CASES = {
    "plain": (LAGS, BASE, None),
    "film": (("air_entrainment:K_eff=600,tau_air=0.5", *LAGS),
             {**{k: v for k, v in BASE.items() if k != "K"}, "air_entrainment.K_eff": 600.0,
              "air_entrainment.tau_air": 0.5}, None),
    # 1 ms: with 2 ms more in the tension's measurement the lab's loop (2 ms input delay, 6 and 3 ms
    # lags) oscillates until the tape is slack in most samples, and the dataset is refused; at 1 ms
    # the start-up still swings down to 0.02 N (the loop near its limit), at 0.5 ms it does not
    "meas-delay": ((*LAGS, "measurement_delay:tau=0.001"), {**BASE, "measurement_delay.tau": 1e-3}, None),
    "meas-delay-0.5": ((*LAGS, "measurement_delay:tau=0.0005"), {**BASE, "measurement_delay.tau": 5e-4}, None),
    "lag-hum": (("transport_delay:tau=0.002", "sensor_lag:tau=0.004"),
                {**BASE, "sensor_lag.tau": 4e-3, "amplifier_lag.tau": 0.0}, "hum"),
    "kt-drift": ((*LAGS, "torque_mismatch:ratio=1.08"), {**BASE, "torque_mismatch.ratio": 1.08}, "drift"),
    "no-delay": (("sensor_lag:tau=0.006", "amplifier_lag:tau=0.003"), {**BASE, "tau": 0.0}, None),
}


def added(kind: str | None, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sensor disturbances on the logged tension [N]: 50 Hz hum of 3 mN, or a random-walk drift
    (1 mN/sqrt(s) at 500 Hz)."""
    if kind == "hum":
        return 3e-3 * np.sin(2 * np.pi * 50.0 * t + 0.3)
    if kind == "drift":
        return np.cumsum(rng.normal(0.0, 1e-3 * np.sqrt(t[1] - t[0]), len(t)))
    return np.zeros_like(t)


def dataset(name: str, seed: int):
    effects, _, extra = CASES[name]
    lab = Lab.create(load_design(ROOT / "design" / "paper.toml"), effects)
    logged = startup(lab, radii=[(0.013, 0.019)], duration_s=2.0, seed=seed).dataset.runs + steady(
        lab, duration_s=2.0, speed=0.5, seed=seed + 1).dataset.runs
    rng = np.random.default_rng(seed + 7)
    runs = []
    for i, r in enumerate(logged):
        signals = dict(r.signals)
        signals["T"] = signals["T"] + added(extra, r.t, rng)
        runs.append((dict(r.table, file=f"run-{i:02d}.csv"), {"t": r.t, **signals}))
    return dataset_in_memory(name, 1.0 / lab.closed_loop.dt, runs, plant=PLANT.as_dict(),
                             operating_point={"speed": 5.0, "tension": 0.28})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated, of " + ", ".join(CASES))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(f"{'case':<15}{'parameter':<24}{'truth':>10}{'value':>11}{'+- se':>10}{'err/se':>8}"
          f"{'se Fisher':>11}{'err/seF':>8}  verdict")
    within, total = 0, 0
    for name in args.cases.split(","):
        truth = CASES[name][1]
        t0 = time.perf_counter()
        try:
            ident = identify(dataset(name, args.seed))
        except Exception as exc:  # noqa: BLE001 - the benchmark reports a crash and goes on
            print(f"{name:<15}CRASH {type(exc).__name__}: {exc}", flush=True)
            continue
        elapsed = time.perf_counter() - t0
        verdict = {v.name: v for v in ident.identifiability}
        for n, v, s, sf in zip(ident.fit.names, ident.fit.values, ident.fit.se, ident.fit.se_fisher):
            true = truth.get(n, NO_EFFECT.get(n))
            if true is None:
                print(f"{name:<15}{n:<24}{'?':>10}{v:>11.4g}{s:>10.2g}", flush=True)
                continue
            err = v - true
            z, zf = err / s if s > 0 else np.inf, err / sf if sf > 0 else np.inf
            total += 1
            within += abs(z) <= 3
            ok = verdict[n].identifiable if n in verdict else "-"
            print(f"{name:<15}{n:<24}{true:>10.4g}{v:>11.4g}{s:>10.2g}{z:>8.1f}{sf:>11.2g}{zf:>8.1f}  "
                  f"{'identifiable' if ok is True else 'NOT identifiable' if ok is False else ok}", flush=True)
        for v in ident.identifiability:  # the spring at the operating speed (issue 24 item 1)
            if v.name.startswith("K_eff at"):
                print(f"{name:<15}  {v.name}: {'identifiable' if v.identifiable else 'NOT identifiable'}: "
                      f"{v.reason}", flush=True)
        left = [k for k in truth if k not in ident.fit.names and truth[k] != NO_EFFECT.get(k)]
        print(f"{name:<15}  structure {'+'.join(ident.structure) or 'none'}; adequate {ident.adequate}; "
              f"{elapsed:.0f} s" + (f"; missed: {', '.join(left)}" if left else ""), flush=True)
    print(f"within 3 reported se: {within}/{total}")


if __name__ == "__main__":
    main()
