"""Benchmarks of the diagnosis (issue 6): speed of one diagnosis, and the blind checks.

    python benchmarks/bench_diagnose.py speed            # one diagnosis: 20 noise runs + a steady run (generator2)
    python benchmarks/bench_diagnose.py blind --cases 24 --seed 1 [--generator lab|generator2]
    python benchmarks/bench_diagnose.py datasets         # the shipped datasets

The blind check prints top-1 accuracy, the false-positive rate on ``none``, the confusion and the
parameter errors, and the goals of the issue (accuracy >= 90 %, no false positive on none,
delay and lag time constants within 25 %).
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

from tapeid.data import load_dataset  # noqa: E402
from tapeid.diagnose import diagnose  # noqa: E402
from tapeid.diagnose.blindcheck import lab_generator, run_blindcheck  # noqa: E402
from tapeid.diagnose.compare import ModelSpec  # noqa: E402
from tapeid.diagnose.residual import residual_tests  # noqa: E402


def generator2(path, effect, params, seed):
    """The independent generator of the tests, with a 4096-sample steady run."""
    from generator2 import make_dataset

    make_dataset(path, {} if effect == "none" else {effect: dict(params)}, seed, steady=True)


def bench_speed() -> None:
    from generator2 import make_dataset

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "case"
        make_dataset(path, {"sensor_lag": {"tau": 0.006}}, 5, steady=True)
        ds = load_dataset(path)
        t0 = time.perf_counter()
        d = diagnose(ds, progress=lambda s: print(f"  [{time.perf_counter() - t0:6.1f} s] {s}", file=sys.stderr))
        dt = time.perf_counter() - t0
    kinds = [r.kind for r in ds.runs]
    print(f"diagnosis of {kinds.count('noise_injection')} noise runs + {kinds.count('steady')} steady run: "
          f"{dt:.1f} s (goal < 60 s); best = {d.best}, chain = {list(d.chain)}")


def bench_blind(cases: int, seed: int, which: str, out: str | None) -> int:
    gen = {"lab": lab_generator, "generator2": generator2}[which]
    t0 = time.perf_counter()
    res = run_blindcheck(cases, seed, generator=gen, progress=lambda s: print(s, file=sys.stderr), name=which)
    print(res.summary())
    j = res.to_json()
    taus = [abs(c.param_errors.get("tau", 0.0)) for c in res.cases if c.correct and "tau" in c.param_errors]
    print(f"\n{which}: accuracy {res.accuracy:.1%} (goal >= 90 %), false positives on none "
          f"{res.false_positive_rate:.1%} (goal 0), largest time-constant error "
          f"{max(taus) if taus else 0.0:.1%} (goal <= 25 %), {time.perf_counter() - t0:.0f} s")
    if out:
        Path(out).write_text(json.dumps(j, indent=2))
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
    sub.add_parser("datasets")
    a = p.parse_args()
    if a.what == "speed":
        bench_speed()
    elif a.what == "blind":
        return bench_blind(a.cases, a.seed, a.generator, a.output)
    else:
        bench_datasets()
    return 0


if __name__ == "__main__":
    sys.exit(main())
