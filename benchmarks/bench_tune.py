"""Controller auto-tuning (issue 5): speed of the two solvers and quality against a multi-start search.

Tasks, on the spec ``design/tune.toml`` (the paper's structure, three reel radii, PM >= 45 deg,
GM >= 6 dB, Ms <= 6 dB per loop, velocity crossover held) and a fitted plant (``--plant FIT.json``
from ``tapeid identify --json``; default: the placeholder calibration of the tests, Table II with
K = 0.219*2000 N/m, transport delay 4 ms, sensor lag 2 ms):

1. the whole tuning (convex start + NLP + independent verification): wall time, iterations, status;
2. the convex layer alone (cvxpy + Clarabel, linear parameters, poles fixed);
3. NLP vs convex: crossover reached, iterations and time of each;
4. a ``--starts``-start search (default 100) of the same structure: the NLP from random points in
   the bounds, every result verified independently; the tuned crossover against the best found;
5. start-up in the virtual lab (nonlinear closed loop with the design's gain schedule, the
   placeholder plant and effects), paper vs tuned, against Table I: speed within 5 % and tension
   within 15 % (settling times from the start of the reference), peak tension <= 0.56 N, no slack,
   and the steady tension standard deviation.

Run:  python benchmarks/bench_tune.py [--plant FIT.json] [--starts 100]
Targets: tuning < 10 s, convex layer < 2 s, tuned crossover within 3 % of the best of the search.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from tapeid.model.parameters import PlantParameters
from tapeid.tune.convex import convex_tune
from tapeid.tune.nlp import TuningNLP
from tapeid.tune.plant import load_fit
from tapeid.tune.spec import load_spec
from tapeid.tune.structure import apply
from tapeid.tune.tuner import detuned_starts, plant_set_for, tune
from tapeid.tune.verify import verify

SPEC = Path(__file__).resolve().parents[1] / "design" / "tune.toml"


def placeholder_fit(path: Path) -> Path:
    pl = PlantParameters.table_ii().with_values(K=0.219 * 2000)
    doc = {"params": {"K": {"value": pl.K, "se": 1.0, "unit": "N/m"}, "tau": {"value": 0.004, "se": 1e-4, "unit": "s"}},
           "tension_mode_hz": 22.0, "phase_lag_at_mode_deg": 128.0, "cost": 1.0, "solver_status": "Solve_Succeeded",
           "model": {"plant": pl.as_dict(), "effects": {"transport_delay": {"tau": 0.004}, "sensor_lag": {"tau": 0.002}},
                     "operating_point": {"r1": 0.013, "r2": 0.019, "speed": 5.0, "tension": 0.28}}}
    path.write_text(json.dumps(doc))
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default=None, help="FIT.json (default: the placeholder calibration)")
    ap.add_argument("--starts", type=int, default=100, help="starts of the multi-start search (default 100)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    spec = load_spec(SPEC)
    with tempfile.TemporaryDirectory() as tmp:
        fit_path = Path(args.plant) if args.plant else placeholder_fit(Path(tmp) / "fit.json")
        fit = load_fit(fit_path)
    plants = plant_set_for(spec, fit, str(fit_path))

    print("1. tension-loop tuning over three radii (convex start + IPOPT + verification)")
    t0 = time.perf_counter()
    res = tune(spec, plants, progress=lambda s: print("   ", s))
    t_tune = time.perf_counter() - t0
    wc_tuned = res.tuned_check.crossover("tension_loop")
    print(f"   {t_tune:.2f} s (target < 10 s), IPOPT {res.solver_status}, {res.iterations} iterations; "
          f"least tension crossover {res.start_check.crossover('tension_loop'):.1f} (paper, sampled loop "
          f"{'stable' if res.start_check.stable else 'UNSTABLE'}) -> {wc_tuned:.1f} rad/s, goals met: "
          f"{res.tuned_check.meets(spec.goals)}")

    print("2. convex layer alone (cvxpy + Clarabel, built once, re-solved)")
    hold = [m.crossover_rad_s for m in res.start_check.of("velocity_loop")]
    nlp = TuningNLP(spec, plants, hold)
    d0 = apply(spec.start, spec.parameters, np.exp(detuned_starts(spec, plants, nlp, 100.0)[0][:-1]))
    cv = convex_tune(spec, plants, d0, hold)
    cchk = verify(apply(spec.start, spec.parameters, cv.values), plants)
    print(f"   {cv.elapsed_s:.3f} s (target < 2 s), {cv.iterations} convex-concave iterations, {cv.status}; "
          f"verified: goals met {cchk.meets(spec.goals)}, least tension crossover {cchk.crossover('tension_loop'):.1f} rad/s")

    print("3. NLP vs convex")
    t0 = time.perf_counter()
    sol = nlp.solve(nlp.start_vector(cv.values, cchk.crossover("tension_loop")))
    t_nlp = time.perf_counter() - t0
    nchk = verify(apply(spec.start, spec.parameters, sol.values), plants)
    print(f"   convex (tension gain, velocity PI; shapes fixed): {cchk.crossover('tension_loop'):7.1f} rad/s in "
          f"{cv.elapsed_s:.2f} s, {cv.iterations} iterations")
    print(f"   NLP (all {nlp.n} parameters) from it:              {nchk.crossover('tension_loop'):7.1f} rad/s in "
          f"{t_nlp:.2f} s, {sol.iterations} iterations, {sol.status}")

    print(f"4. {args.starts}-start search of the same structure (random starts in the bounds, each verified)")
    best, n_ok, t0 = -math.inf, 0, time.perf_counter()
    for i, z0 in enumerate(nlp.random_starts(args.starts, args.seed)):
        s = nlp.solve(z0)
        if s.feasible:
            try:
                chk = verify(apply(spec.start, spec.parameters, s.values), plants)
            except Exception as exc:  # an invalid design (e.g. a corner beyond Nyquist): not a candidate
                print(f"    start {i + 1}: rejected ({exc})")
                continue
            if chk.meets(spec.goals):
                n_ok += 1
                best = max(best, chk.crossover("tension_loop"))
        if (i + 1) % 10 == 0:
            print(f"    {i + 1} starts, {n_ok} verified designs, best {best:.1f} rad/s, {time.perf_counter() - t0:.0f} s")
    ref = max(best, wc_tuned)
    if n_ok == 0:
        print(f"   no start of the search ended in a verified design (of {args.starts}); tuned {wc_tuned:.1f} rad/s")
    else:
        print(f"   best of the search {best:.1f} rad/s ({n_ok}/{args.starts} starts verified); tuned {wc_tuned:.1f} rad/s "
              f"= {100 * wc_tuned / ref:.1f} % of the best found (target >= 97 %)")
    if args.plant is None:
        lab_startup(spec, res.tuned)


def _settle(t: np.ndarray, ok: np.ndarray, t_start: float) -> float:
    """Time [s] after ``t_start`` from which ``ok`` holds to the end (inf if it never does)."""
    bad = np.nonzero(~ok)[0]
    if not len(bad):
        return 0.0
    return math.inf if bad[-1] + 1 >= len(t) else float(t[bad[-1] + 1] - t_start)


def lab_startup(spec, tuned) -> None:
    from tapeid.lab.experiments import Lab, startup

    print("5. start-up in the virtual lab (placeholder plant: Table II, K = 438 N/m, delay 4 ms, sensor lag 2 ms)")
    plant = PlantParameters.table_ii().with_values(K=0.219 * 2000)
    radii = [(0.0106, 0.0205), (0.01628, 0.01628), (0.0205, 0.0106)]
    hold_s = 0.02
    for name, design in (("paper", spec.start), ("tuned", tuned)):
        lab = Lab.create(design, ["transport_delay:tau=0.004", "sensor_lag:tau=0.002"], plant=plant, compile=False)
        res = startup(lab, radii=radii, duration_s=0.8, hold_s=hold_s)
        ref = design.reference
        print(f"   {name}: {'no tape event' if res.ok else f'{len(res.events)} tape events (slack/over-tension)'}")
        for (r1, _), run in zip(radii, res.runs):
            t, T, V = run.t, run["T_true"], run["V_true"]
            ts = _settle(t, np.abs(V - ref.speed_m_s) <= 0.05 * ref.speed_m_s, hold_s)
            tt = _settle(t, np.abs(T - ref.tension_n) <= 0.15 * ref.tension_n, hold_s)
            print(f"     r1 = {r1 * 1e3:5.2f} mm: speed settles {ts * 1e3:5.0f} ms, tension {tt * 1e3:5.0f} ms "
                  f"(Table I: < 150 ms), peak {T.max():.3f} N (<= 0.56), min {T.min():.3f} N, "
                  f"steady std {T[t > 0.5].std() * 1e3:.2f} mN")


if __name__ == "__main__":
    main()
