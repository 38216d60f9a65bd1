"""The tension-sensor gain (``sensor_gain``) found by the structure selection: gain errors of 3 to
8 % either way, alone and with one other effect, on the virtual lab and on the independent
generator (tapeid.generator2), at the selection set's two operating points.

Prints one row per case (the truth, the structure found, the fitted gain and its error) and the
totals: right structure, gain within 1 %. Run from the repository root:

    python benchmarks/bench_sensor_gain.py [--cases N] [--seed S]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import selection_set as S  # noqa: E402  (tests/ on the path just above)

from tapeid.ident import identify  # noqa: E402

GAINS = (0.92, 0.95, 0.97, 1.03, 1.05, 1.08)


def draw(n: int, seed: int) -> list[S.Case]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        gen = ("lab", "generator2")[i % 2]
        effects = {"sensor_gain": {"gain": float(GAINS[i % len(GAINS)])}}
        if i % 3:  # two cases in three with one other effect of the selection set
            other = sorted(S.RANGES)[int(rng.integers(len(S.RANGES)))]
            params = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in S.RANGES[other].items()}
            effects[other] = params
        speed, tension = S.POINTS[int(rng.integers(len(S.POINTS)))]
        out.append(S.Case(gen, int(rng.integers(1, 2**31)), effects, speed, tension, None, f"{gen}-sg{i:02d}"))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    rows, right, within = [], 0, 0
    print(f"{'case':<18}{'point':>9}  {'truth':<50}{'found':<36}{'gain':>8}{'err %':>8}{'s':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for case in draw(args.cases, args.seed):
            path = S.make_case(case, Path(tmp) / case.label)
            t0 = time.perf_counter()
            res = identify(path, jackknife=False)
            dt = time.perf_counter() - t0
            truth = case.effects["sensor_gain"]["gain"]
            got = res.fit.params.get("sensor_gain.gain", float("nan"))
            err = 100 * (got - truth) / truth
            ok_s = set(res.structure) == set(case.effects)
            right += ok_s
            within += bool(abs(err) <= 1.0)
            t = "+".join(f"{k}({', '.join(f'{v:.4g}' for v in p.values())})" for k, p in sorted(case.effects.items()))
            print(f"{case.label:<18}{case.speed:>4g}/{case.tension:<4g}  {t:<50}{'+'.join(sorted(res.structure)):<36}"
                  f"{got:>8.4f}{err:>+8.2f}{dt:>6.1f}" + ("" if ok_s else "  WRONG STRUCTURE"), flush=True)
            rows.append(err)
    errs = np.abs(np.asarray(rows))
    print(f"right structure {right}/{len(rows)}, gain within 1 % {within}/{len(rows)}; |gain error| median "
          f"{np.nanmedian(errs):.3f} %, max {np.nanmax(errs):.3f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
