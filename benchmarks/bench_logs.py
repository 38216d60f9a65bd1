"""Accuracy of the time-domain fit of logs without injection: the spring from start-ups and a steady run.

For each number of 2 s start-ups from rest (radii on the lab's tape, r1^2 + r2^2 = 5.3e-4 m^2) plus
one 2 s steady run, on the lab's Fig. 4 plant (the air film: K_eff 600 N/m at 5 m/s and 0.28 N,
time constant 0.5 s, input delay 2 ms, lags 6 and 3 ms), prints the fitted K_eff with its standard
error, its error against the lab's truth, the structure chosen and the time of `identify`; next to
it, as the baseline of the same run, the same runs of the Fig. 4 plant without the air film (the
tape's plain spring, K = 2010 N/m from the plant table). The film's K_eff is seen only once the film
has built, in the loop's response to the sensor noise, so its error shrinks as 1/sqrt(start-ups)
from about 9 % with two; the plain spring is within 2 % with two.

Usage: ``python benchmarks/bench_logs.py [--startups 2,6,12] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _record import record  # noqa: E402  (benchmarks/_record.py, beside this script)

from tapeid.control import load_design  # noqa: E402
from tapeid.data import dataset_in_memory  # noqa: E402
from tapeid.ident import identify  # noqa: E402
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, startup, steady  # noqa: E402
from tapeid.model import PlantParameters  # noqa: E402

#: r1^2 + r2^2 [m^2] of the start-ups' radii (the tape of the lab's Fig. 4 point, 13 and 19 mm).
PACK = 5.3e-4


def logs(lab: Lab, n_startups: int, seed: int):
    """``n_startups`` start-ups from rest at radii spread over the reels, and one steady run, as a dataset."""
    r1 = np.linspace(0.0125, 0.018, n_startups) if n_startups > 1 else np.array([0.013])
    radii = [(float(a), float(np.sqrt(PACK - a * a))) for a in r1]
    logged = startup(lab, radii=radii, duration_s=2.0, seed=seed).dataset.runs + steady(
        lab, duration_s=2.0, seed=seed + 1).dataset.runs
    # the experiments' own runs (their tables and columns), renumbered into one dataset
    runs = [(dict(r.table, file=f"run-{i:02d}.csv"), {"t": r.t, **r.signals}) for i, r in enumerate(logged)]
    return dataset_in_memory(f"logs-{n_startups}", 1.0 / lab.closed_loop.dt, runs, plant=PlantParameters().as_dict(),
                             operating_point={"speed": 5.0, "tension": 0.28})


def fit(lab: Lab, n_startups: int, seed: int):
    ds = logs(lab, n_startups, seed)
    t0 = time.perf_counter()
    ident = identify(ds)
    elapsed = time.perf_counter() - t0
    values, se = dict(zip(ident.fit.names, ident.fit.values)), dict(zip(ident.fit.names, ident.fit.se))
    key = "air_entrainment.K_eff" if "air_entrainment.K_eff" in values else "K"
    return key, values[key], se[key], ident.structure, elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--startups", default="2,6,12", help="numbers of start-ups, comma-separated")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    counts = [int(c) for c in args.startups.split(",")]
    design = load_design(ROOT / "design" / "paper.toml")
    film_lab = Lab.create(design, PAPER_FIG4_EFFECTS)
    plain_lab = Lab.create(design, tuple(e for e in PAPER_FIG4_EFFECTS if not e.startswith("air_entrainment")))
    truth = {"air_entrainment.K_eff": 600.0, "K": PlantParameters().K}
    print("start-ups + 1 steady run, 2 s each | Fig. 4 plant (air film): spring, error, structure, time | "
          "[baseline: the plain spring]")
    figures = {}
    for n in counts:
        row = []
        for which, lab in (("film", film_lab), ("plain", plain_lab)):
            key, k, s, structure, elapsed = fit(lab, n, args.seed)
            err = 100 * (k - truth[key]) / truth[key]
            row.append(f"{key} {k:.1f} +- {s:.1f} N/m ({100 * s / k:.1f} %), error {err:+.1f} %, "
                       f"{'+'.join(structure) or 'none'}, {elapsed:.0f} s")
            figures[f"{n} {which}"] = {"spring": key, "K": k, "se": s, "error_pct": err,
                                       "structure": list(structure), "identify_s": elapsed}
        print(f"  {n:2d} start-ups: {row[0]}   [{row[1]}]", flush=True)
    record("bench_logs", sys.argv[1:], figures)


if __name__ == "__main__":
    main()
