"""Speed of the fixed-step simulator against scipy's solve_ivp, side by side in one run.

Task: simulate 20 runs of 1024 samples at 500 Hz (41 s of tape motion) around 5 m/s and 0.28 N
with random inputs. tapeid: one compiled CasADi record function (RK4, 4 substeps, mapaccum + map).
Baseline: ``scipy.integrate.solve_ivp`` (RK45) sample by sample with the input held, on a plain
numpy right-hand side of the same equations (written here only as the baseline), with tolerances
chosen so that its error against a tight CVODES reference is no better than tapeid's.
Both errors are printed, so "at the same accuracy" can be read off.

Run:  python benchmarks/bench_simulate.py
Targets: >= 1000x realtime, >= 20x faster than the baseline.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
from _record import record  # benchmarks/_record.py, beside this script
from scipy.integrate import solve_ivp

from tapeid.model import OperatingPoint, PlantParameters, Simulator, TransportModel, simulate_reference, trim

DT = 0.002
RUNS, SAMPLES = 20, 1024


def numpy_rhs(plant: PlantParameters):
    """Baseline only: eqs. (1)-(10) by hand in numpy, state [S, r1, r2, w1, w2, th1, th2]."""
    K, D, Jm, Kt, b, eps, KJ, ri = (plant.K, plant.D, plant.J_m, plant.Kt, plant.beta, plant.thickness,
                                    plant.K_J, plant.r_inner)

    def f(t, x, u):
        S, r1, r2, w1, w2 = x[:5]
        J1 = Jm + KJ * (r1**4 - ri**4)
        J2 = Jm + KJ * (r2**4 - ri**4)
        dS = r2 * w2 - r1 * w1
        T = max(0.0, K * S + D * dS)
        dw1 = (Kt * u[0] - b * w1 + T * r1 + 4 * eps * KJ * r1**3 * w1**2 / (2 * math.pi)) / J1
        dw2 = (Kt * u[1] - b * w2 - T * r2 - 4 * eps * KJ * r2**3 * w2**2 / (2 * math.pi)) / J2
        return [dS, -eps * w1 / (2 * math.pi), eps * w2 / (2 * math.pi), dw1, dw2, w1, w2]

    return f


def main() -> None:
    model = TransportModel()
    plant = PlantParameters()
    p = model.parameter_vector(plant)
    x0, u0 = trim(model, plant, OperatingPoint(), p)
    rng = np.random.default_rng(0)
    us = u0 + 0.05 * rng.standard_normal((RUNS, SAMPLES, 2))
    x0s = np.repeat(x0[None], RUNS, axis=0)
    sim_seconds = RUNS * SAMPLES * DT

    t0 = time.perf_counter()
    sim = Simulator(model, sample_time=DT, substeps=4)
    sim.simulate_runs(x0s, us, p)
    first = time.perf_counter() - t0
    times = []
    for _ in range(15):
        t0 = time.perf_counter()
        runs = sim.simulate_runs(x0s, us, p)
        times.append(time.perf_counter() - t0)
    t_casadi = float(np.median(times))

    # Accuracy of both on run 0 against CVODES at rtol 1e-10.
    ref = simulate_reference(model, x0, us[0], p, sample_time=DT)
    scale = np.max(np.abs(ref.x[:, :5]), axis=0)
    err_casadi = np.max(np.abs(runs[0].x[:, :5] - ref.x[:, :5]) / scale)

    f = numpy_rhs(plant)
    rtol, atol = 1e-6, 1e-9
    t0 = time.perf_counter()
    xs = [x0.copy()]
    x = x0.copy()
    for k in range(SAMPLES):  # run 0, also for its accuracy
        x = solve_ivp(f, (0.0, DT), x, args=(us[0, k],), rtol=rtol, atol=atol, method="RK45").y[:, -1]
        xs.append(x)
    t_one = time.perf_counter() - t0
    err_scipy = np.max(np.abs(np.array(xs)[:, :5] - ref.x[:, :5]) / scale)
    t0 = time.perf_counter()
    for r in range(1, 4):  # three more runs; the rest extrapolated linearly (each run costs the same)
        x = x0.copy()
        for k in range(SAMPLES):
            x = solve_ivp(f, (0.0, DT), x, args=(us[r, k],), rtol=rtol, atol=atol, method="RK45").y[:, -1]
    t_scipy = (t_one + time.perf_counter() - t0) / 4 * RUNS

    print(f"simulate {RUNS} runs x {SAMPLES} samples at {1 / DT:.0f} Hz ({sim_seconds:.1f} s of tape motion)")
    print(f"{'method':<44}{'wall [s]':>10}{'realtime x':>12}{'max rel. error':>16}")
    print(f"{'tapeid CasADi RK4x4, compiled, mapaccum+map':<44}{t_casadi:>10.4f}{sim_seconds / t_casadi:>12.0f}"
          f"{err_casadi:>16.2e}")
    print(f"{'scipy solve_ivp RK45 (rtol 1e-6), numpy rhs':<44}{t_scipy:>10.3f}{sim_seconds / t_scipy:>12.1f}{err_scipy:>16.2e}")
    print(f"speed-up over the baseline: {t_scipy / t_casadi:.0f}x  "
          f"(first call incl. build and compile/cache load: {first:.2f} s)")
    print(f"targets: >= 1000x realtime [{'met' if sim_seconds / t_casadi >= 1000 else 'MISSED'}], "
          f">= 20x faster than baseline [{'met' if t_scipy / t_casadi >= 20 else 'MISSED'}]")
    verdict = "less accurate, which favours it" if err_scipy > err_casadi else "at least as accurate"
    print(f"baseline error is {err_scipy / err_casadi:.1f}x tapeid's: the baseline is {verdict}")
    record("bench_simulate", sys.argv[1:], {
        "tapeid_s": t_casadi, "tapeid_realtime_x": sim_seconds / t_casadi, "tapeid_error": float(err_casadi),
        "baseline_s": t_scipy, "baseline_realtime_x": sim_seconds / t_scipy, "baseline_error": float(err_scipy)})


if __name__ == "__main__":
    main()
