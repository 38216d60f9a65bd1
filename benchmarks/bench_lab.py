"""Speed of the virtual lab's closed loop against a plain Python loop, side by side in one run.

Tasks, on the Fig. 4 plant of ``datasets/make.py`` under ``design/paper.toml``:

1. a 2 s closed-loop start-up (1000 samples at 500 Hz);
2. a full noise-injection experiment: 2 pilots + 20 runs of 0.2 s warm-up + 1024 samples.

tapeid: the plant sample and the controller step chained in one CasADi graph, ``mapaccum`` over
the record, ``map`` over the runs, compiled to C. Baseline: a Python ``for`` loop over samples
that calls the same controller step (`ControllerRuntime.step`) and integrates the same plant
(`TransportModel.ode`) over each sample with ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-6),
the input-delay split done as two integrations. The baseline of task 2 runs 2 of the 22 records
and is scaled to 22.

Run:  python benchmarks/bench_lab.py
Target: >= 200x realtime for the closed loop.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import time
from pathlib import Path

import numpy as np
from _record import record  # benchmarks/_record.py, beside this script
from scipy.integrate import solve_ivp

from tapeid.control import ENCODER_COUNTS, load_design
from tapeid.lab import Lab, noise_injection, startup
from tapeid.model import OperatingPoint, trim

ROOT = Path(__file__).resolve().parents[1]


def _make_module():
    spec = importlib.util.spec_from_file_location("datasets_make", ROOT / "datasets" / "make.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def python_loop(lab: Lab, x0, xc0, u0, v_ref, T_ref, d, noise, q) -> np.ndarray:
    """Baseline: per-sample Python loop, same controller step, plant by solve_ivp. Returns T_true."""
    cl = lab.closed_loop
    model, p, dt = lab.model, cl.p, cl.dt
    names = model.state_names
    i_th = [names.index("theta1"), names.index("theta2")]
    m, frac = cl.delay_samples, cl.delay_frac
    ode = model.ode

    def rhs(t, x, u):
        return np.asarray(ode(x, u, p)).ravel()

    x, xc = np.array(x0, float), np.array(xc0, float)
    hist = [np.asarray(u0, float)] * (m + 2)
    T_true = np.empty(len(v_ref))
    for k in range(len(v_ref)):
        y = np.asarray(model.output(x, np.zeros(2), p)).ravel()
        T_true[k] = float(model.tension(x, np.zeros(2), p))
        counts = np.floor(x[i_th] * ENCODER_COUNTS / (2 * math.pi))
        meas = np.concatenate([counts, [y[1] + noise[k]], x[[1, 2]]])
        xc_next, u, _ = cl.runtime.step(xc, meas, [v_ref[k], T_ref[k]], d[k], q)
        xc = np.asarray(xc_next).ravel()
        hist.append(np.asarray(u).ravel())
        if model.input_delay_parameter is None:
            parts = [(hist[-1], dt)]
        else:
            parts = [(hist[-m - 2], frac * dt), (hist[-m - 1], (1 - frac) * dt)]
        for uu, h in parts:
            if h > 0:
                x = solve_ivp(rhs, (0.0, h), x, args=(uu,), rtol=1e-6, atol=1e-9, method="RK45").y[:, -1]
    return T_true


def _median_time(run, repeats: int):
    """``run()``'s last result and its median wall time [s] over ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = run()
        times.append(time.perf_counter() - t0)
    return result, float(np.median(times))


def main() -> None:
    mk = _make_module()
    design = load_design(ROOT / "design" / "paper.toml")
    t0 = time.perf_counter()
    lab = Lab.create(design, mk.PAPER_FIG4_EFFECTS, sensor_gain=mk.PAPER_FIG4_SENSOR_GAIN)
    startup(lab, duration_s=2.0)  # builds and compiles (or loads from the cache)
    noise_injection(lab, seed=1)
    first = time.perf_counter() - t0

    su, t_su = _median_time(lambda: startup(lab, duration_s=2.0), 5)
    ni, t_ni = _median_time(lambda: noise_injection(lab, seed=1), 3)
    sim_su = 2.0
    n_ni = 22 * (100 + 1024)  # two pilots and 20 runs, warm-up included
    sim_ni = n_ni * lab.closed_loop.dt

    # Baseline: the same start-up.
    cl = lab.closed_loop
    r1, r2 = 0.013, 0.019
    n = 1000
    x0, u0 = trim(lab.model, lab.plant, OperatingPoint(r1, r2, 0.0, 0.28), cl.p)
    xc0 = cl.runtime.initial_state(u0, r1, r2, 0.0, 0.0, v_ref=0.0)
    q = cl.runtime.parameters(r1, r2)
    v_ref = su.runs[0]["v_ref"]
    rng = np.random.default_rng(0)
    noise = rng.standard_normal(n) * 0.002
    t0 = time.perf_counter()
    T_py = python_loop(lab, x0, xc0, u0, v_ref, np.full(n, 0.28), np.zeros((n, 2)), noise, q)
    t_py_su = time.perf_counter() - t0
    res_cmp = cl.run(x0[None], xc0[None], u0[None], v_ref[None], np.full((1, n), 0.28), np.zeros((1, n, 2)),
                     noise[None], [q])[0]
    dev = float(np.max(np.abs(T_py - res_cmp["T_true"])))

    # Baseline: 2 noise-injection records at the experiment's level, scaled to 22.
    xs, us = trim(lab.model, lab.plant, OperatingPoint(r1, r2, 5.0, 0.28), cl.p)
    gs = (0.5, 0.5)
    xcs = cl.runtime.initial_state(us, r1, r2, 5.0 / r1, 5.0 / r2, v_ref=5.0, gain_scale=gs)
    qs = cl.runtime.parameters(r1, r2, gs)
    m = 1124
    d = rng.standard_normal((m, 2)) * ni.truth["injection_std"]
    t0 = time.perf_counter()
    for _ in range(2):
        python_loop(lab, xs, xcs, us, np.full(m, 5.0), np.full(m, 0.28), d, rng.standard_normal(m) * 0.002, qs)
    t_py_ni = (time.perf_counter() - t0) * 11

    print(f"first call (build + compile or cache load): {first:.2f} s")
    print(f"{'task':<36} {'tapeid [s]':>11} {'realtime x':>11} {'python loop [s]':>16} {'realtime x':>11} {'speed-up':>9}")
    print(f"{'2 s start-up':<36} {t_su:>11.4f} {sim_su / t_su:>11.0f} {t_py_su:>16.2f} {sim_su / t_py_su:>11.2f} "
          f"{t_py_su / t_su:>9.0f}")
    print(f"{'noise injection, 20 runs + 2 pilots':<36} {t_ni:>11.4f} {sim_ni / t_ni:>11.0f} {t_py_ni:>16.2f} "
          f"{sim_ni / t_py_ni:>11.2f} {t_py_ni / t_ni:>9.0f}")
    print(f"(noise injection: {sim_ni:.1f} s of tape motion; baseline timed on 2 records and scaled by 11)")
    print(f"start-up tension, python loop vs tapeid: max |difference| {dev:.2e} N "
          f"(RK45 at rtol 1e-6 vs RK4 with {cl.sim.substeps} substeps)")
    record("bench_lab", sys.argv[1:], {
        "startup_s": t_su, "startup_realtime_x": sim_su / t_su, "startup_baseline_s": t_py_su,
        "noise_injection_s": t_ni, "noise_injection_realtime_x": sim_ni / t_ni, "noise_injection_baseline_s": t_py_ni,
        "startup_difference_n": dev})


if __name__ == "__main__":
    main()
