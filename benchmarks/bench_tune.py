"""Controller auto-tuning (issue 5): speed of the two solvers and quality against a multi-start search.

Tasks, on the spec ``design/tune.toml`` (the paper's structure, three reel radii and the schedule's
cases, PM >= 45 deg, GM >= 6 dB, Ms <= 6 dB per loop, velocity crossover held in [1, 2] x its start)
and a fitted plant (``--plant FIT.json`` from ``tapeid identify --json``; default: the stored fit of
``datasets/paper-fig4``, ``tests/data/fit-paper-fig4.json``):

1. the whole tuning (convex start + NLP + independent verification): wall time, iterations, status;
2. the convex layer alone (cvxpy + Clarabel, linear parameters, poles fixed);
3. NLP vs convex: crossover reached, iterations and time of each;
4. a ``--starts``-start search (default 100) of the same structure: the NLP from random points in
   the bounds, every result verified independently; the tuned crossover against the best found;
5. start-up in the virtual lab (nonlinear closed loop with the design's gain schedule on the
   calibrated Fig. 4 plant, ``PAPER_FIG4_EFFECTS``), paper vs tuned, against Table I: speed within 5 % and tension
   within 15 % (settling times from the start of the reference), peak tension <= 0.56 N, no slack,
   and the steady tension standard deviation.

Run:  python benchmarks/bench_tune.py [--plant FIT.json] [--starts 100] [--no-lab]
(one NLP run takes 10-30 s on two shared cores: 100 starts take about half an hour)
Targets: tuning < 10 s, convex layer < 2 s, tuned crossover within 3 % of the best of the search.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from tapeid.tune.convex import convex_tune
from tapeid.tune.nlp import TuningNLP
from tapeid.tune.plant import load_fit
from tapeid.tune.spec import load_spec
from tapeid.tune.structure import apply
from tapeid.tune.spec import spec_from_dict
from tapeid.tune.tuner import (consistent_start, detuned_starts, objective_crossover, plant_set_for, tune,
                               velocity_in_range)
from tapeid.tune.verify import verify

SPEC = Path(__file__).resolve().parents[1] / "design" / "tune.toml"


FIT = Path(__file__).resolve().parents[1] / "tests" / "data" / "fit-paper-fig4.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default=str(FIT), help="FIT.json (default: the stored fit of paper-fig4)")
    ap.add_argument("--no-lab", action="store_true", help="skip the lab start-up (task 5)")
    ap.add_argument("--starts", type=int, default=100, help="starts of the multi-start search (default 100)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--spread", type=float, default=2.0,
                    help="search starts: each tuned number times a log-uniform factor in [1/spread, spread] of the "
                         "start design's (clipped to the bounds); 0: uniform (in log) over the whole bounds")
    args = ap.parse_args()
    spec = load_spec(SPEC)
    fit_path = Path(args.plant)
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

    import tomllib
    d = tomllib.loads(SPEC.read_text())
    d["plant"].pop("case", None)
    spec3 = spec_from_dict(d, str(SPEC), SPEC.parent)
    plants3 = plant_set_for(spec3, fit, str(fit_path))
    t0 = time.perf_counter()
    res3 = tune(spec3, plants3)
    print(f"   the three radii alone (nominal case, no schedule cases): {time.perf_counter() - t0:.2f} s, IPOPT "
          f"{res3.solver_status}, {res3.iterations} iterations, least tension crossover "
          f"{res3.tuned_check.crossover('tension_loop'):.1f} rad/s, goals met: {res3.tuned_check.meets(spec3.goals)}")

    print("2. convex layer alone (cvxpy + Clarabel, built once, re-solved)")
    hold = [m.crossover_rad_s for m in res.start_check.of("velocity_loop")]
    nlp = TuningNLP(spec, plants, hold, velocity_max_ratio=spec.velocity_max_ratio)
    d0 = apply(spec.start, spec.parameters, np.exp(detuned_starts(spec, plants, nlp, 100.0)[0][:-1]))
    cv = convex_tune(spec, plants, d0, hold)
    cchk = verify(apply(spec.start, spec.parameters, cv.values), plants)
    print(f"   {cv.elapsed_s:.3f} s (target < 2 s), {cv.iterations} convex-concave iterations, {cv.status}; "
          f"verified: goals met {cchk.meets(spec.goals)}, least tension crossover {cchk.crossover('tension_loop'):.1f} rad/s")

    print("3. NLP vs convex")
    t0 = time.perf_counter()
    sol = nlp.solve(consistent_start(spec, plants, nlp, cv.values))
    t_nlp = time.perf_counter() - t0
    nchk = verify(apply(spec.start, spec.parameters, sol.values), plants)
    print(f"   convex (tension gain, velocity PI; shapes fixed): {cchk.crossover('tension_loop'):7.1f} rad/s in "
          f"{cv.elapsed_s:.2f} s, {cv.iterations} iterations")
    print(f"   NLP (all {nlp.n} parameters) from it:              {nchk.crossover('tension_loop'):7.1f} rad/s in "
          f"{t_nlp:.2f} s, {sol.iterations} iterations, {sol.status}")

    where = (f"log-uniform within x{args.spread:g} of the start design" if args.spread > 0
             else "uniform in log over the bounds")
    print(f"4. {args.starts}-start search of the same structure (random starts {where}, each verified)")
    best, n_ok, t0 = -math.inf, 0, time.perf_counter()
    rng = np.random.default_rng(args.seed)
    lo, hi = np.array([p.lower for p in spec.parameters]), np.array([p.upper for p in spec.parameters])
    base = np.array([p.start for p in spec.parameters])
    for i in range(args.starts):
        if args.spread > 0:
            v = np.clip(base * np.exp(rng.uniform(-1, 1, len(base)) * math.log(args.spread)), lo, hi)
        else:
            v = np.exp(rng.uniform(np.log(lo), np.log(hi)))
        s = nlp.solve(consistent_start(spec, plants, nlp, v))
        if s.feasible:
            try:
                chk = verify(apply(spec.start, spec.parameters, s.values), plants)
            except Exception as exc:  # an invalid design (e.g. a corner beyond Nyquist): not a candidate
                print(f"    start {i + 1}: rejected ({exc})")
                continue
            if chk.meets(spec.goals) and velocity_in_range(chk, spec, hold):
                n_ok += 1
                best = max(best, objective_crossover(chk, spec))
        if (i + 1) % 5 == 0:
            print(f"    {i + 1} starts, {n_ok} verified designs, best {best:.1f} rad/s, {time.perf_counter() - t0:.0f} s")
    ref = max(best, wc_tuned)
    if n_ok == 0:
        print(f"   no start of the search ended in a verified design (of {args.starts}); tuned {wc_tuned:.1f} rad/s")
    else:
        print(f"   best of the search {best:.1f} rad/s ({n_ok}/{args.starts} starts verified); tuned {wc_tuned:.1f} rad/s "
              f"= {100 * wc_tuned / ref:.1f} % of the best found (target >= 97 %)")
    if not args.no_lab:
        lab_startup(spec, res.tuned)


def _settle(t: np.ndarray, ok: np.ndarray, t_start: float) -> float:
    """Time [s] after ``t_start`` from which ``ok`` holds to the end (inf if it never does)."""
    bad = np.nonzero(~ok)[0]
    if not len(bad):
        return 0.0
    return math.inf if bad[-1] + 1 >= len(t) else float(t[bad[-1] + 1] - t_start)


def lab_startup(spec, tuned) -> None:
    from tapeid.lab.calibration import PAPER_FIG4_EFFECTS
    from tapeid.lab.experiments import Lab, startup, steady

    print("5. start-up in the virtual lab (calibrated Fig. 4 plant: air entrainment, 2 ms delay, 6 ms sensor lag, "
          "3 ms amplifier lag; the design's gain schedule)")
    radii = [(0.013, 0.019), (0.020, 0.0114), (0.0115, 0.01995)]
    hold_s = 0.02
    for name, design in (("paper", spec.start), ("tuned", tuned)):
        lab = Lab.create(design, PAPER_FIG4_EFFECTS)
        res = startup(lab, radii=radii, duration_s=0.6, hold_s=hold_s)
        std = steady(lab, duration_s=2.0).runs[0]["T_true"].std()
        ref = design.reference
        print(f"   {name}: {'no tape event' if res.ok else f'{len(res.events)} tape events (slack/over-tension)'}; "
              f"steady tension std {std * 1e3:.3f} mN")
        for (r1, r2), run in zip(radii, res.runs):
            t, T, V = run.t, run["T_true"], run["V_true"]
            ts = _settle(t, np.abs(V - ref.speed_m_s) <= 0.05 * ref.speed_m_s, hold_s)
            tt = _settle(t, np.abs(T - ref.tension_n) <= 0.15 * ref.tension_n, hold_s)
            print(f"     r1 = {r1 * 1e3:5.2f} mm, r2 = {r2 * 1e3:5.2f} mm: speed settles {ts * 1e3:4.0f} ms, "
                  f"tension {tt * 1e3:4.0f} ms (Table I: < 150 ms), peak {T.max():.3f} N (<= 0.56), "
                  f"min {T.min():.3f} N")


if __name__ == "__main__":
    main()
