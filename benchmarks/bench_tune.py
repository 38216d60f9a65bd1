"""Controller auto-tuning (issue 5): speed of the two solvers and quality against a multi-start search.

Tasks, on the spec ``design/tune.toml`` (the paper's structure, three reel radii and the schedule's
cases, PM >= 45 deg, GM >= 6 dB, Ms <= 6 dB per loop, velocity crossover held in [1, 2] x its start)
and a fitted plant (``--plant FIT.json`` from ``tapeid identify --json``; default: the stored fit of
``datasets/paper-fig4``, ``tests/data/fit-paper-fig4.json``):

1. the whole tuning (convex start + NLP + independent verification): wall time, iterations, status,
   on design/tune.toml and on its three radii alone (nominal case), each beside the baseline (the
   NLP with every grid row and the former IPOPT stopping rule, ``TuningNLP(lean=False)``);
2. the convex layer alone (cvxpy + Clarabel, linear parameters, poles fixed): with the spec's
   low-frequency gain floor (which cannot hold with the poles fixed: the error names it), without
   it, and on the nominal case with a floor of 0.4;
3. NLP vs convex: crossover reached, iterations and time of each;
4. a ``--starts``-start search (default 100) of the same structure: the NLP from random points in
   the bounds, every result verified independently; the tuned crossover against the best found;
5. start-up in the virtual lab (nonlinear closed loop with the design's gain schedule on the
   calibrated Fig. 4 plant, ``PAPER_FIG4_EFFECTS``), paper vs tuned, against Table I: speed within 5 % and tension
   within 15 % (settling times from the start of the reference), peak tension <= 0.56 N, no slack,
   and the steady tension standard deviation;
6. (``--check``, issue 26) python-control's margins on the exact discrete loop (the ZOH sample with the
   fitted delay as a delay line, the velocity loop closed; `tapeid.tune.reference_margins`) per radius of the
   tension loop, for the paper's design, the tuner with one NLP start (the spec's former setting) and the
   spec's starts; against the goals: a crossover at least the paper's at every radius, PM >= 45 deg,
   GM >= 6 dB, Ms <= 6 dB;
7. (``--robust``, issue 26) ``tapeid tune --robust 0.95`` beside the nominal tuning (wall time, the
   target: at most 3x), on the fit and on the fit with its standard errors times ``--widen`` (default
   10); the worst-case margins over the region's corners, and an independent check: ``--draws``
   (default 200) parameter sets drawn from the covariance inside the region, python-control's
   margins of the tension loop at every radius on each (`reference_margins`), the count below the
   goals and the worst.

Run:  python benchmarks/bench_tune.py [--plant FIT.json] [--starts 100] [--spread 2] [--no-lab] [--search-only]
      python benchmarks/bench_tune.py --check [--plant FIT.json]   (task 6 alone)
      python benchmarks/bench_tune.py --robust [--draws 200] [--widen 10] [--plant FIT.json]   (task 7 alone)
(one NLP run from a random start takes 5-40 s on two shared cores: 100 starts take half an hour or more;
``--search-only --starts 50 --seed 1`` and ``--seed 2`` in two processes split them)
Targets: tuning < 10 s, convex layer < 2 s, tuned crossover within 3 % of the best of the search.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
from _record import record  # benchmarks/_record.py, beside this script

from tapeid.errors import ParameterError, SolverError
from tapeid.tune import (
    RegionTooWide,
    TuningNLP,
    apply,
    consistent_start,
    convex_tune,
    detuned_starts,
    load_fit,
    load_spec,
    members_at,
    objective_crossover,
    plant_set_for,
    reference_margins,
    region_draws,
    robust_tune,
    spec_from_dict,
    tune,
    velocity_in_range,
    verify,
)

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
    ap.add_argument("--search-only", action="store_true", help="only the multi-start search (task 4)")
    ap.add_argument("--check", action="store_true", help="only the per-radius python-control check (task 6)")
    ap.add_argument("--robust", action="store_true", help="only robust tuning against nominal (task 7)")
    ap.add_argument("--draws", type=int, default=200, help="task 7: parameter sets of the independent check")
    ap.add_argument("--widen", type=float, default=10.0, help="task 7: factor on the standard errors of the wide fit")
    args = ap.parse_args()
    spec = load_spec(SPEC)
    fit_path = Path(args.plant)
    fit = load_fit(fit_path)
    plants = plant_set_for(spec, fit, str(fit_path))

    if args.check:
        radius_check(spec, plants)
        return
    if args.robust:
        robust_check(spec, fit, plants, args)
        return

    if args.search_only:
        hold = [m.crossover_rad_s for m in verify(spec.start, plants).of("velocity_loop")]
        nlp = TuningNLP(spec, plants, hold, velocity_max_ratio=spec.velocity_max_ratio)
        search(spec, plants, nlp, hold, math.nan, args)
        return
    print("1. tension-loop tuning (convex start + IPOPT + verification): now against the baseline (the NLP with "
          "every grid row and the former IPOPT stopping rule, same starts), side by side")
    import tomllib
    d = tomllib.loads(SPEC.read_text())
    d["plant"].pop("case", None)
    spec3 = spec_from_dict(d, str(SPEC), SPEC.parent)
    plants3 = plant_set_for(spec3, fit, str(fit_path))
    rows, res = [], None
    for what, sp, pl in (("design/tune.toml (3 radii x 3 cases)", spec, plants),
                         ("3 radii, nominal case only", spec3, plants3)):
        for lean in (False, True):
            t0, c0 = time.perf_counter(), time.process_time()
            r = tune(sp, pl, lean=lean)
            rows.append((what, "now" if lean else "baseline", time.perf_counter() - t0, time.process_time() - c0, r))
            if lean and sp is spec:
                res = r
    print(f"   {'plant set':38s} {'NLP':9s} {'wall [s]':>8s} {'CPU [s]':>8s} {'iter':>5s} {'status':28s} "
          f"{'w_c [rad/s]':>11s} goals met")
    for what, how, t, c, r in rows:
        print(f"   {what:38s} {how:9s} {t:8.2f} {c:8.2f} {r.iterations:5d} {r.solver_status:28s} "
              f"{r.tuned_check.crossover('tension_loop'):11.1f} {r.tuned_check.meets(spec.goals)}")
    print("   target: < 10 s (CPU time: the process's own, what the wall time is on an idle machine; the two cores "
          "are shared); the start design (paper): least tension crossover "
          f"{res.start_check.crossover('tension_loop'):.1f} rad/s")
    wc_tuned = res.tuned_check.crossover("tension_loop")
    figures = {f"{'nominal' if sp_label.startswith('3 radii') else 'spec'} {how}":
               {"wall_s": t, "cpu_s": c, "iterations": r.iterations, "status": r.solver_status,
                "tension_crossover_rad_s": r.tuned_check.crossover("tension_loop")}
               for sp_label, how, t, c, r in rows}

    print("2. convex layer alone (cvxpy + Clarabel, built once, re-solved), from the detuned start design")
    hold = [m.crossover_rad_s for m in res.start_check.of("velocity_loop")]
    nlp = TuningNLP(spec, plants, hold, velocity_max_ratio=spec.velocity_max_ratio)
    d0 = apply(spec.start, spec.parameters, np.exp(detuned_starts(spec, plants, nlp, 100.0)[0][:-1]))
    t0 = time.perf_counter()
    try:
        convex_tune(spec, plants, d0, hold)
        print("   design/tune.toml: a start")
    except SolverError as exc:
        print(f"   design/tune.toml, with its gain floor: {time.perf_counter() - t0:.3f} s, no start: {exc}")
    d["goals"].pop("hold_tension_gain_below_rad_s")
    d["goals"].pop("hold_tension_gain_fraction")
    d["plant"]["case"] = tomllib.loads(SPEC.read_text())["plant"]["case"]
    spec_nf = spec_from_dict(d, str(SPEC), SPEC.parent)
    for what, sp, pl in (("design/tune.toml without the floor", spec_nf, plants),
                         ("nominal case, floor 0.4", _with_floor(spec3, 0.4), plants3)):
        cv = convex_tune(sp, pl, d0, hold)
        figures.setdefault("convex_s", []).append(cv.elapsed_s)
        cchk = verify(apply(sp.start, sp.parameters, cv.values), pl)
        print(f"   {what}: {cv.elapsed_s:.3f} s (target < 2 s), {cv.iterations} convex-concave iterations, {cv.status}, "
              f"floor slack {cv.floor_slack:.3g}; verified: goals met {cchk.meets(sp.goals)}, least tension crossover "
              f"{cchk.crossover('tension_loop'):.1f} rad/s")

    print("3. NLP vs convex (design/tune.toml; the convex start without the floor)")
    cv = convex_tune(spec_nf, plants, d0, hold)
    cchk = verify(apply(spec.start, spec.parameters, cv.values), plants)
    t0 = time.perf_counter()
    sol = nlp.solve(consistent_start(spec, plants, nlp, cv.values))
    t_nlp = time.perf_counter() - t0
    nchk = verify(apply(spec.start, spec.parameters, sol.values), plants)
    print(f"   convex (tension gain, velocity PI; shapes fixed): {cchk.crossover('tension_loop'):7.1f} rad/s in "
          f"{cv.elapsed_s:.2f} s, {cv.iterations} iterations")
    print(f"   NLP (all {nlp.n} parameters) from it:              {objective_crossover(nchk, spec):7.1f} rad/s in "
          f"{t_nlp:.2f} s, {sol.iterations} iterations, {sol.status}, goals met {nchk.meets(spec.goals)}")
    print(f"   the tuner (task 1):                               {wc_tuned:7.1f} rad/s")
    record("bench_tune", sys.argv[1:], figures)  # tasks 1-3 (the search and the lab run print theirs)

    if args.starts > 0:
        search(spec, plants, nlp, hold, wc_tuned, args)
    if not args.no_lab:
        lab_startup(spec, res.tuned)


def radius_check(spec, plants) -> None:
    """Task 6: python-control per radius (tension loop, nominal case) for the paper's design, one start, the spec's."""
    from dataclasses import replace

    print("6. tension loop per radius, python-control on the exact discrete loop (velocity loop closed)")
    rows = [("paper's design", spec.start, None)]
    for starts in (1, spec.starts):
        t0 = time.perf_counter()
        r = tune(replace(spec, starts=starts), plants)
        rows.append((f"tuned, {starts} NLP start{'s' if starts > 1 else ''}", r.tuned, time.perf_counter() - t0))
    paper = {p.label: reference_margins(spec.start, p, "tension_loop") for p in plants.nominal}
    figures: dict = {}
    print(f"   {'design':24s} {'radius':14s} {'w_c [rad/s]':>11s} {'PM [deg]':>8s} {'GM [dB]':>7s} {'Ms [dB]':>7s}  "
          "goals (w_c >= paper's, PM >= 45, GM >= 6, Ms <= 6)")
    for name, d, wall in rows:
        worst = []
        for p in plants.nominal:
            m = reference_margins(d, p, "tension_loop")
            g = spec.goals["tension_loop"]
            ok = (m["crossover_rad_s"] >= paper[p.label]["crossover_rad_s"] and m["pm_deg"] >= g.pm_deg
                  and m["gm_db"] >= g.gm_db and m["ms_db"] <= g.ms_db)
            worst.append(m)
            print(f"   {name:24s} {p.label:14s} {m['crossover_rad_s']:11.1f} {m['pm_deg']:8.1f} {m['gm_db']:7.2f} "
                  f"{m['ms_db']:7.2f}  {'met' if ok else 'MISSED'}")
        print(f"   {name:24s} {'worst':14s} {'':11s} {min(m['pm_deg'] for m in worst):8.1f} "
              f"{min(m['gm_db'] for m in worst):7.2f} {max(m['ms_db'] for m in worst):7.2f}"
              + (f"  (tuning {wall:.1f} s wall)" if wall is not None else ""))
        figures[name] = {"crossover_rad_s": [m["crossover_rad_s"] for m in worst],
                         "pm_deg": [m["pm_deg"] for m in worst], "gm_db": [m["gm_db"] for m in worst],
                         "ms_db": [m["ms_db"] for m in worst], "tuning_wall_s": wall}
    record("bench_tune", sys.argv[1:], figures)  # task 6: per radius, reel 1 empty / mid / full


def robust_check(spec, fit, plants, args) -> None:
    """Task 7: robust tuning (``--robust 0.95``) beside the nominal, and an independent check on drawn parameter sets."""
    from dataclasses import replace

    print("7. robust tuning over the fit's 95 % confidence region, beside the nominal tuning")
    t0 = time.perf_counter()
    nominal = tune(spec, plants)
    t_nominal = time.perf_counter() - t0
    print(f"   nominal tuning: {t_nominal:.1f} s wall, least tension crossover "
          f"{nominal.tuned_check.crossover('tension_loop'):.1f} rad/s")
    g = spec.goals["tension_loop"]
    figures: dict = {"nominal_wall_s": t_nominal}
    for what, f in (("the fit", fit), (f"the fit, standard errors x {args.widen:g}", replace(fit, se=fit.se * args.widen))):
        t0 = time.perf_counter()
        try:
            rb = robust_tune(spec, f, 0.95)
        except RegionTooWide as exc:
            print(f"   {what}: refused in {time.perf_counter() - t0:.1f} s: {exc}")
            figures[what] = {"refused": str(exc)}
            continue
        wall = time.perf_counter() - t0
        doc = rb.to_json()
        print(f"   {what}: {wall:.1f} s wall ({wall / t_nominal:.2f} x the nominal; target <= 3), {doc['rounds']} round(s), "
              "half-widths " + ", ".join(f"{k} {100 * v / abs(c):.2g} %" for (k, v), c in
                                         zip(doc["half_widths"].items(), rb.region.centre)))
        for loop, v in doc["loops"].items():
            print(f"     {loop}: nominal PM {v['nominal']['pm_deg']:.1f} deg, GM {v['nominal']['gm_db']:.2f} dB, Ms "
                  f"{v['nominal']['ms_db']:.2f} dB; worst PM {v['worst']['pm_deg']:.1f}, GM {v['worst']['gm_db']:.2f}, "
                  f"Ms {v['worst']['ms_db']:.2f} at radius '{v['worst_member']['radius']}'")
        w = doc["worst"]
        print(f"     worst case: {w['loop']} at '{w['radius']}', " + ", ".join(f"{k} = {x:.5g}" for k, x in w["params"].items()))
        t0 = time.perf_counter()
        members = members_at(plants, f, region_draws(rb.region, args.draws, seed=11), "draw")
        refs = [reference_margins(rb.result.tuned, p, "tension_loop", n=1500, disk=False) for p in members]
        below = sum(1 for r in refs if r["pm_deg"] < g.pm_deg or r["gm_db"] < g.gm_db or r["ms_db"] > g.ms_db)
        print(f"     python-control on {args.draws} drawn sets x {len(plants.nominal)} radii ({time.perf_counter() - t0:.0f} s): "
              f"{below} below the goals; least PM {min(r['pm_deg'] for r in refs):.2f} deg, least GM "
              f"{min(r['gm_db'] for r in refs):.2f} dB, largest Ms {max(r['ms_db'] for r in refs):.2f} dB")
        tl = doc["loops"]["tension_loop"]
        figures[what] = {"wall_s": wall, "x_nominal": wall / t_nominal, "rounds": doc["rounds"],
                         "worst": dict(tl["worst"]), "nominal": dict(tl["nominal"]), "draws": args.draws,
                         "draws_below": below, "draws_least_pm_deg": min(r["pm_deg"] for r in refs),
                         "draws_least_gm_db": min(r["gm_db"] for r in refs),
                         "draws_largest_ms_db": max(r["ms_db"] for r in refs)}
    record("bench_tune", sys.argv[1:], figures)  # task 7


def _with_floor(spec, fraction: float):
    from dataclasses import replace
    return replace(spec, tension_gain_hold_fraction=fraction)


def search(spec, plants, nlp, hold, wc_tuned: float, args) -> None:
    """Task 4: the NLP from ``args.starts`` random starts, each result verified independently."""
    where = (f"log-uniform within x{args.spread:g} of the start design" if args.spread > 0
             else "log-uniform over the whole bounds")
    print(f"4. {args.starts}-start search of the same structure (random starts {where}, each verified)")
    best, n_ok, n_conv, n_feas, t0 = -math.inf, 0, 0, 0, time.perf_counter()
    iters = []
    rng = np.random.default_rng(args.seed)
    lo, hi = np.array([p.lower for p in spec.parameters]), np.array([p.upper for p in spec.parameters])
    base = np.array([p.start for p in spec.parameters])
    for i in range(args.starts):
        if args.spread > 0:
            v = np.clip(base * np.exp(rng.uniform(-1, 1, len(base)) * math.log(args.spread)), lo, hi)
        else:
            v = np.exp(rng.uniform(np.log(lo), np.log(hi)))
        s = nlp.solve(consistent_start(spec, plants, nlp, v))
        iters.append(s.iterations)
        n_conv += s.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        n_feas += s.feasible
        if s.feasible:
            try:
                chk = verify(apply(spec.start, spec.parameters, s.values), plants)
            except ParameterError as exc:  # an invalid design (e.g. a corner beyond Nyquist): not a candidate
                print(f"    start {i + 1}: rejected ({exc})")
                continue
            if chk.meets(spec.goals) and velocity_in_range(chk, spec, hold):
                n_ok += 1
                wc = objective_crossover(chk, spec)
                print(f"    start {i + 1}: {s.status}, {s.iterations} iterations, verified objective crossover "
                      f"{wc:.1f} rad/s")
                best = max(best, wc)
        if (i + 1) % 5 == 0:
            print(f"    {i + 1} starts: {n_conv} converged, {n_feas} feasible on the grid, {n_ok} verified; "
                  f"best {best:.1f} rad/s, {time.perf_counter() - t0:.0f} s")
    print(f"   {args.starts} starts in {time.perf_counter() - t0:.0f} s: {n_conv} converged (IPOPT), {n_feas} feasible "
          f"on the grid, {n_ok} verified designs; iterations median {np.median(iters):.0f}, max {max(iters)}")
    ref = max(best, wc_tuned)
    if args.search_only:  # (the full run records tasks 1-3 under its own command line)
        record("bench_tune", sys.argv[1:], {"starts": args.starts, "converged": n_conv, "feasible": n_feas,
                                            "verified": n_ok, "best_rad_s": best if n_ok else None,
                                            "iterations_median": float(np.median(iters)), "wall_s": time.perf_counter() - t0})
    if math.isnan(wc_tuned):
        print(f"   best of the search {best:.1f} rad/s (the tuned design: task 1)")
    elif n_ok == 0:
        print(f"   no start of the search ended in a verified design; tuned {wc_tuned:.1f} rad/s")
    else:
        print(f"   best of the search {best:.1f} rad/s; tuned {wc_tuned:.1f} rad/s = {100 * wc_tuned / ref:.1f} % of the "
              f"best found (target >= 97 %)")


def _settle(t: np.ndarray, ok: np.ndarray, t_start: float) -> float:
    """Time [s] after ``t_start`` from which ``ok`` holds to the end (inf if it never does)."""
    bad = np.nonzero(~ok)[0]
    if not len(bad):
        return 0.0
    return math.inf if bad[-1] + 1 >= len(t) else float(t[bad[-1] + 1] - t_start)


def lab_startup(spec, tuned) -> None:
    from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, startup, steady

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
