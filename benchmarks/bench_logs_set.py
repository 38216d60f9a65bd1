"""Logs without injection (issue 24, "What it must show"): the logs-only set, per dataset and parameter.

The set of tests/logs_set.py: start-ups, steady runs at two speeds and set-point step runs
(``tapeid excite --steps``), from the virtual lab and from generator2, at 500 Hz and 1 kHz, with
the air film, lags, delays and a torque ratio; no noise injected. Each dataset is fitted by
`tapeid.ident.identify` (the path of ``tapeid identify`` for logs without injection). For each
reported parameter it prints the truth, the value with its reported standard error (the largest of
Fisher's, the block sandwich's and the windows' scatter), the error in reported standard errors,
the output's verdict (identifiable or not) and, when identifiable, whether it is within its
tolerance (5 %, lags 15 %, delays 0.5 ms); then the spring at the operating speed (``K_eff at 5
m/s``: its verdict, and its tolerance when identifiable), each dataset's pass or miss, and the
counts: datasets fully within 3 se, parameters within 3 se, identifiable ones within tolerance,
crashes; the wall and CPU time of the fits. A plain spring fitted on a film plant is compared with
the spring at the speed the output says the runs observe it.

Last full run: README.md's benchmark table (its record: benchmarks/records/bench_logs_set.json).
25/25 datasets with every reported parameter within 3 se since the encoder speed of runs that are
all steady is compared as the tape position (`tapeid.ident._logs_problem.encoder_position`;
L-steady2-lags' sensor lag had come out 12.07 +- 0.53 ms against 6, called identifiable) and the
spring's error, and that of a parameter near a bound, is its profile likelihood's where the valley
curves (`tapeid.ident._logs_errors.profiled`; G-lags-start's K 2235 +- 48 called identifiable);
23/25 before those two; 22/25 before a parameter was called identifiable only with two reported
errors inside its tolerance and a held delay the others lean on kept; 18/25 before the final
fit's carried start and the probe's errors for the parameters it does not identify.

Usage: ``python benchmarks/bench_logs_set.py [--cases plain,film,...] [--seed 0]`` (``--seed``
is added to every case's seed; ``--list`` lists the cases).
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from _record import record  # noqa: E402  (benchmarks/_record.py, beside this script)
from logs_set import BY_LABEL, CASES, DELAYS, Z_LIMIT, dataset, score, tolerance  # noqa: E402

from tapeid.ident import identify  # noqa: E402


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "?" if x is None else format(x, spec)


def _error(r) -> str:
    """A row's error: in ms for a delay (or an absent lag), else in per cent of the truth."""
    if r.name in DELAYS or not r.truth:
        return f"{1e3 * (r.value - r.truth):+.2f} ms"
    return f"{100 * (r.value / r.truth - 1):+.1f} %"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(c.label for c in CASES), help="comma-separated labels (--list)")
    ap.add_argument("--seed", type=int, default=0, help="added to every case's seed (default 0)")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    args = ap.parse_args()
    if args.list:
        for c in CASES:
            print(f"{c.label:<17}{c.generator:<11}{c.rate_hz:>6g} Hz  {c.runs_text():<45}{c.effects_text()}")
        return
    names = [n for n in args.cases.split(",") if n]
    unknown = [n for n in names if n not in BY_LABEL]
    if unknown:
        raise SystemExit(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(BY_LABEL)}")
    print(f"{'case':<17}{'parameter':<24}{'truth':>10}{'value':>11}{'+- se':>10}{'err/se':>8}  verdict")
    n_pass = n_within_all = n_params = n_within = n_ident = n_ident_ok = 0
    crashes, misses = [], []
    wall = cpu = 0.0
    for name in names:
        case = BY_LABEL[name]
        try:
            ds = dataset(case, args.seed)
            print(f"{name:<17}[{case.generator}, {case.rate_hz:g} Hz; {case.runs_text()}; {case.effects_text()}; "
                  f"{ds.notes.rsplit('; ', 1)[-1]}]", flush=True)
            t0, c0 = time.perf_counter(), time.process_time()
            ident = identify(ds)
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            sc = score(case, ident)
        except Exception as exc:  # noqa: BLE001 - the benchmark reports a crash and goes on
            print(f"{name:<17}CRASH {type(exc).__name__}: {exc}", flush=True)
            traceback.print_exc(file=sys.stdout)
            crashes.append(name)
            continue
        wall, cpu = wall + dt, cpu + dc
        for r in sc.rows:
            verdict = {True: "identifiable", False: "NOT identifiable", None: "-"}[r.identifiable]
            if r.within_tolerance is not None:
                verdict += f" ({'within' if r.within_tolerance else 'OUTSIDE'} {tolerance(r.name, r.truth)[1]})"
            print(f"{name:<17}{r.name:<24}{_fmt(r.truth):>10}{r.value:>11.4g}{r.se:>10.2g}{r.z:>8.1f}  {verdict}"
                  + (f"  [{r.note}]" if r.note else ""), flush=True)
        op = sc.operating
        if op is not None:
            tol = "" if op.within_tolerance is None else \
                f" ({'within' if op.within_tolerance else 'OUTSIDE'} 5 % of {op.truth:.4g})"
            print(f"{name:<17}  {op.name}: {'identifiable' if op.identifiable else 'NOT identifiable'}{tol}: "
                  f"{op.value:.4g} +- {op.se:.2g} (bound)", flush=True)
        scored = sc.scored
        n_params += len(scored)
        n_within += sum(r.within_se for r in scored)
        n_within_all += sc.all_within_se
        n_ident += len(sc.identifiable_rows)
        n_ident_ok += sum(bool(r.within_tolerance) for r in sc.identifiable_rows)
        n_pass += sc.passed
        why = [f"{r.name} {r.z:+.1f} se" for r in scored if not r.within_se]
        why += [f"{r.name} {_error(r)} (called identifiable)" for r in sc.identifiable_rows if not r.within_tolerance]
        if why:
            misses.append(f"{name}: {'; '.join(why)}")
        print(f"{name:<17}  {'PASS' if sc.passed else 'MISS'}: {len(scored)} parameters, "
              f"{sum(r.within_se for r in scored)} within {Z_LIMIT:g} se; structure {sc.structure}; "
              f"adequate {sc.adequate}; {dt:.1f} s wall, {dc:.1f} s CPU"
              + (f"; missed: {', '.join(sc.missed)}" if sc.missed else ""), flush=True)
    done = len(names) - len(crashes)
    print()
    print(f"datasets: {len(names)} ({done} fitted, {len(crashes)} crashed"
          + (f": {', '.join(crashes)}" if crashes else "") + ")")
    print(f"datasets with every reported parameter within {Z_LIMIT:g} se: {n_within_all}/{len(names)}"
          f" ({100 * n_within_all / max(len(names), 1):.0f} %; the issue asks >= 95 %)")
    print(f"parameters within {Z_LIMIT:g} reported se: {n_within}/{n_params}")
    print(f"identifiable (as the output calls them) within tolerance: {n_ident_ok}/{n_ident}")
    print(f"datasets passing both: {n_pass}/{len(names)}")
    print(f"fit time: {wall:.0f} s wall, {cpu:.0f} s CPU ({wall / max(done, 1):.1f} s wall per dataset)")
    for m in misses:
        print(f"  miss {m}")
    record("bench_logs_set", sys.argv[1:], {
        "datasets": len(names), "crashes": len(crashes), "within_se": n_within_all, "parameters": n_params,
        "parameters_within_se": n_within, "identifiable": n_ident, "identifiable_within": n_ident_ok,
        "passed": n_pass, "wall_s": round(wall), "cpu_s": round(cpu), "misses": [m.split(":")[0] for m in misses]})


if __name__ == "__main__":
    main()
