"""Logs that carry information without injection: the spring at 5 m/s from set-point steps (issue 24, item 4).

The schedule of ``tapeid excite --steps`` (speed +-10 %, tension +-20 %, 0.5 s dwells, 4.5 s runs
at 5 m/s and 0.28 N; ``--runs``, default 1 here, of the command's 2) is played by the lab's Fig. 4
plant (air film, K_eff 600 N/m at 5 m/s) and by generator2 (its own plant and controller, air film
K_eff 800 N/m); next to them, as the baseline of the same run, the Fig. 4 check: two 2 s start-ups
and a 2 s steady run, without and with the step log added. For each dataset it prints the spring
fitted (the air film's K_eff or the plain K), its honest standard error, its error against the
truth, the verdict at 5 m/s (identifiable to `tapeid.ident._step_advice.SPRING_AIM`, or why not)
and the time of `identify`.

Usage: ``python benchmarks/bench_steps.py [--seed 2] [--runs 1] [--only lab,g2,fig4,fig4+steps]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _record import record  # noqa: E402  (benchmarks/_record.py, beside this script)

from tapeid.control import load_design  # noqa: E402
from tapeid.data import dataset_in_memory  # noqa: E402
from tapeid.generator2 import simulate_dataset  # noqa: E402
from tapeid.ident import identify  # noqa: E402
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, design_steps, startup, steady, steps  # noqa: E402
from tapeid.model import PlantParameters  # noqa: E402

CASES = ("lab", "g2", "fig4", "fig4+steps")


def _dataset(name, logged, fs=500.0, plant=None):
    runs = [(dict(r.table, file=f"run-{i:02d}.csv"), {"t": r.t, **r.signals}) for i, r in enumerate(logged)]
    return dataset_in_memory(name, fs, runs, plant=plant or PlantParameters().as_dict(),
                             operating_point={"speed": 5.0, "tension": 0.28})


def _g2(schedule, seed):
    made = simulate_dataset({"air_entrainment": {"K_eff": 800.0}}, seed=seed + 1, runs=0,
                            steps={"v_ref": schedule.v_ref, "T_ref": schedule.T_ref})
    runs = [({"file": f"run-{i:02d}.csv", "kind": r["kind"], "r1": float(r["columns"]["r1"][0]),
              "r2": float(r["columns"]["r2"][0])}, r["columns"]) for i, r in enumerate(made["runs"])]
    return dataset_in_memory(made["name"], made["sample_rate_hz"], runs, plant=made["plant"],
                             operating_point=made["operating_point"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--runs", type=int, default=1, help="runs of the step schedule (default 1)")
    ap.add_argument("--only", default=",".join(CASES))
    args = ap.parse_args()
    lab = Lab.create(load_design(ROOT / "design" / "paper.toml"), PAPER_FIG4_EFFECTS)
    t0 = time.perf_counter()
    schedule = design_steps(lab, runs=args.runs)
    print(schedule.summary())
    print(f"  (designed and checked on the model in {time.perf_counter() - t0:.2f} s)")
    step_runs = steps(lab, schedule, seed=args.seed).dataset.runs

    def fig4(with_steps):
        logged = (startup(lab, radii=((0.013, 0.019), (0.017, 0.015)), duration_s=2.0).dataset.runs
                  + steady(lab, duration_s=2.0, seed=1).dataset.runs)
        return _dataset("fig4" + ("+steps" if with_steps else ""), logged + (step_runs if with_steps else ()))

    makers = {"lab": (600.0, lambda: _dataset("lab-steps", step_runs)), "g2": (800.0, lambda: _g2(schedule, args.seed)),
              "fig4": (600.0, lambda: fig4(False)), "fig4+steps": (600.0, lambda: fig4(True))}
    print(f"\n{'dataset':<12}{'runs':>5}{'spring':>24}{'value':>9}{'se':>7}{'se %':>6}{'error':>8}  {'at 5 m/s':<24}"
          f"{'identify':>9}")
    figures = {}
    for case in args.only.split(","):
        truth, make = makers[case]
        ds = make()
        t = time.perf_counter()
        ident = identify(ds)
        elapsed = time.perf_counter() - t
        values, se = dict(zip(ident.fit.names, ident.fit.values)), dict(zip(ident.fit.names, ident.fit.se))
        key = "air_entrainment.K_eff" if "air_entrainment.K_eff" in values else "K"
        at_op = next((v for v in ident.identifiability if v.name == "K_eff at 5 m/s"), None)
        verdict = "identifiable" if at_op is None else "NOT identifiable"
        print(f"{case:<12}{len(ds.runs):>5}{key:>24}{values[key]:>9.1f}{se[key]:>7.1f}{100 * se[key] / values[key]:>6.1f}"
              f"{100 * (values[key] / truth - 1):>+7.1f}%  {verdict:<24}{elapsed:>8.0f}s")
        if at_op is not None:
            print(f"{'':<12}{at_op.reason}")
        figures[case] = {"spring": key, "K": values[key], "se": se[key], "error_pct": 100 * (values[key] / truth - 1),
                         "error_in_se": (values[key] - truth) / se[key], "identifiable_at_5_m_s": at_op is None,
                         "identify_s": elapsed}
    record("bench_steps", sys.argv[1:], figures)


if __name__ == "__main__":
    main()
