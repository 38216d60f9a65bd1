"""Benchmarks of the diagnosis (issues 6, 13): speed of one diagnosis, and the blind checks.

    python benchmarks/bench_diagnose.py speed            # one diagnosis with a chain of three (generator2):
                                                         # 20 noise runs + a steady run
    python benchmarks/bench_diagnose.py blind --cases 24 --seed 1 [--generator lab|generator2]
                                          [--combos] [--outside] [--points] [--nulls N] [--jobs 2]
    python benchmarks/bench_diagnose.py datasets         # the shipped datasets

The blind check prints its per-kind tables (singles top-1, nulls, combos exact set with
parameters, outside unexplained with band and path, delays told apart) and the goals of issue 13
(combos and outside >= 90 %, no false positive on none, singles >= 95 %, every delay told, 24
cases within 6 minutes; one diagnosis with a chain of three within 15 s).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _record import record  # noqa: E402  (benchmarks/_record.py, beside this script)

from tapeid.data import load_dataset  # noqa: E402
from tapeid.diagnose import (  # noqa: E402
    ModelSpec,  # noqa: E402
    diagnose,  # noqa: E402
    generator2_scenario,
    lab_scenario,
    residual_tests,  # noqa: E402
    run_blindcheck,
)


def bench_speed() -> None:
    from generator2_files import make_dataset

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "case"
        effects = {"air_entrainment": {"K_eff": 800.0}, "amplifier_lag": {"tau": 0.004},
                   "measurement_delay": {"tau": 0.004}}
        make_dataset(path, effects, 5, steady=True)
        ds = load_dataset(path)
        t0 = time.perf_counter()
        d = diagnose(ds, progress=lambda s: print(f"  [{time.perf_counter() - t0:6.1f} s] {s}", file=sys.stderr))
        dt = time.perf_counter() - t0
    kinds = [r.kind for r in ds.runs]
    print(f"diagnosis of {kinds.count('noise_injection')} noise runs + {kinds.count('steady')} steady run with "
          f"three effects: {dt:.1f} s (goal <= 15 s); best = {d.best}, chain = {list(d.chain)}, "
          f"explained = {d.explained}")
    record("bench_diagnose", sys.argv[1:], {"diagnose_s": dt, "noise_runs": kinds.count("noise_injection"),
                                            "steady_runs": kinds.count("steady"), "best": d.best,
                                            "chain": list(d.chain), "explained": bool(d.explained)})


def bench_blind(cases: int, seed: int, which: str, out: str | None, combos: bool, outside: bool, points: bool,
                nulls: int, jobs: int) -> int:
    gen = {"lab": lab_scenario, "generator2": generator2_scenario() if which == "generator2" else None}[which]
    t0 = time.perf_counter()
    res = run_blindcheck(cases, seed, scenario_generator=gen, progress=lambda s: print(s, file=sys.stderr),
                         name=which, combos=combos, outside=outside, points=points, nulls=nulls, jobs=jobs)
    wall = time.perf_counter() - t0
    print(res.summary())
    j = res.to_json()
    t = j["tables"]
    print(f"\n{which}: {len(res.cases)} cases in {wall:.0f} s wall (goal <= 360 s for 24)")
    for key, goal in (("singles", "top-1 >= 95 %"), ("nulls", "every one none"), ("combos", "exact set >= 90 %"),
                      ("outside", "unexplained, band, path >= 90 %"), ("delays", "every one told")):
        if t[key]["n"]:
            print(f"  {key:>8}: {t[key]['correct']}/{t[key]['n']} = {t[key]['rate']:.0%} (goal: {goal})")
    if out:
        Path(out).write_text(json.dumps(j, indent=2))
    # the README's row quotes the tables, the wall time and the parameters' largest errors (eccentricity apart)
    record("bench_diagnose", sys.argv[1:], {
        "wall_s": wall, "cases": len(res.cases), "tables": t,
        "parameter_errors": {f"{e}.{k}": v["max_abs_rel"] for e, ps in j["parameter_errors"].items()
                             for k, v in ps.items()}})
    return 0


def bench_datasets() -> None:
    for name in ("nominal-noise", "paper-fig4", "paper-startup"):
        ds = load_dataset(ROOT / "datasets" / name)
        t0 = time.perf_counter()
        d = diagnose(ds)
        dt = time.perf_counter() - t0
        print(d.summary())
        t1 = time.perf_counter()
        residual_tests(ModelSpec(d.evidence.plant), ds, d.evidence.fs, "nominal")
        print(f"({dt:.1f} s; of which one model's residual tests, replay included: {time.perf_counter() - t1:.2f} s)\n")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    sub.add_parser("speed")
    b = sub.add_parser("blind")
    b.add_argument("--cases", type=int, default=24)
    b.add_argument("--seed", type=int, default=1)
    b.add_argument("--generator", choices=("lab", "generator2"), default="generator2")
    b.add_argument("-o", "--output")
    b.add_argument("--combos", action="store_true")
    b.add_argument("--outside", action="store_true")
    b.add_argument("--points", action="store_true")
    b.add_argument("--nulls", type=int, default=0)
    b.add_argument("--jobs", type=int, default=2, help="worker processes (default 2: the quiet 2-core machine)")
    sub.add_parser("datasets")
    a = p.parse_args()
    if a.what == "speed":
        bench_speed()
    elif a.what == "blind":
        return bench_blind(a.cases, a.seed, a.generator, a.output, a.combos, a.outside, a.points, a.nulls, a.jobs)
    else:
        bench_datasets()
    return 0


if __name__ == "__main__":
    sys.exit(main())
