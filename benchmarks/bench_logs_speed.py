"""Speed of the time-domain fit of logs without injection (issue 24 item 5), side by side with a
baseline commit's code in the same run.

Each dataset is fitted by ``identify`` in a child process per code tree: today's tree and the
baseline's ``tapeid/`` (extracted with ``git archive``, `_baseline.baseline_tree`), alternately,
so that both meet the same load of a shared machine. A first, untimed fit per tree and dataset
compiles what the cache lacks (each tree compiles its model structures once, cached on disk); the
timed fits follow. Printed per dataset and tree: the wall time and the CPU time (all threads) of
``identify``, median over the repeats; then each reported parameter of today's tree against the
baseline's, the difference in the baseline's standard errors.

Datasets: ``fig4`` is the lab's Fig. 4 plant (the air film, K_eff 600 N/m at 5 m/s, lags and an
input delay), two 2 s start-ups from rest and one 2 s steady run at 5 m/s (`bench_logs.logs`);
the others are the cases of `bench_logs_set` (a 2 s start-up and a 2 s steady run at 0.5 m/s).

Usage: ``python benchmarks/bench_logs_speed.py [--cases fig4,plain,...] [--baseline e85e271]
[--repeats 2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _baseline import baseline_tree  # noqa: E402

#: The commit before the fast fit (main of 2026-12-24: the Jacobian by jtimes, a chain per shape).
BASELINE = "e85e271"

#: The child: imports the tree's tapeid first (the benchmark modules then find it imported),
#: builds the dataset, times ``identify`` and prints one JSON line.
CHILD = r"""
import json, sys, time
import tapeid, tapeid.ident, tapeid.lab, tapeid.data, tapeid.control, tapeid.model
sys.path.insert(0, sys.argv[1])
import bench_logs, bench_logs_set
from tapeid.control import load_design
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab
case, seed = sys.argv[2], int(sys.argv[3])
if case == "fig4":
    ds = bench_logs.logs(Lab.create(load_design(bench_logs.ROOT / "design" / "paper.toml"), PAPER_FIG4_EFFECTS), 2, seed)
else:
    ds = bench_logs_set.dataset(bench_logs_set.BY_LABEL[case], seed)
t0, c0 = time.perf_counter(), time.process_time()
ident = tapeid.ident.identify(ds)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
print(json.dumps({"tapeid": tapeid.__file__, "wall": wall, "cpu": cpu, "names": list(ident.fit.names),
                  "values": [float(v) for v in ident.fit.values], "se": [float(s) for s in ident.fit.se],
                  "structure": list(ident.structure)}))
"""


def fit(tree: Path, case: str, seed: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", CHILD, str(ROOT / "benchmarks"), case, str(seed)], cwd=tree, env=env,
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: {case}: {out.stderr.strip()[-2000:]}")
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    if not doc["tapeid"].startswith(str(tree)):
        raise RuntimeError(f"the child imported {doc['tapeid']}, not the tree {tree}")
    return doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="fig4", help="comma-separated: fig4 and the cases of bench_logs_set")
    ap.add_argument("--baseline", default=BASELINE, help="the baseline commit")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with baseline_tree(args.baseline) as base:
        trees = {"baseline": base, "today": ROOT}
        print(f"baseline {args.baseline} vs today's tree; wall and CPU time of identify [s], median of "
              f"{args.repeats} (after one untimed fit per tree that compiles what the cache lacks)", flush=True)
        for case in args.cases.split(","):
            runs: dict[str, list[dict]] = {"baseline": [], "today": []}
            for name, tree in trees.items():
                first = fit(tree, case, args.seed)
                print(f"  {case:<11}{name:<9} first fit {first['wall']:6.1f} s wall {first['cpu']:6.1f} s CPU",
                      flush=True)
            for rep in range(args.repeats):
                for name in (("baseline", "today") if rep % 2 == 0 else ("today", "baseline")):
                    runs[name].append(fit(trees[name], case, args.seed))
            med = {n: (statistics.median(r["wall"] for r in rs), statistics.median(r["cpu"] for r in rs))
                   for n, rs in runs.items()}
            print(f"{case:<11}baseline {med['baseline'][0]:6.1f} s wall {med['baseline'][1]:6.1f} s CPU | today "
                  f"{med['today'][0]:6.1f} s wall {med['today'][1]:6.1f} s CPU | x{med['baseline'][0] / med['today'][0]:.1f}"
                  f" wall, x{med['baseline'][1] / med['today'][1]:.1f} CPU", flush=True)
            b, t = runs["baseline"][0], runs["today"][0]
            print(f"  structure: baseline {'+'.join(b['structure']) or 'none'}; today {'+'.join(t['structure']) or 'none'}")
            tb = dict(zip(b["names"], zip(b["values"], b["se"])))
            for n, v, s in zip(t["names"], t["values"], t["se"]):
                if n in tb:
                    vb, sb = tb[n]
                    print(f"  {n:<24} today {v:11.5g} +- {s:9.3g}   baseline {vb:11.5g} +- {sb:9.3g}   "
                          f"diff {(v - vb) / sb if sb > 0 else float('nan'):+6.2f} se")
                else:
                    print(f"  {n:<24} today {v:11.5g} +- {s:9.3g}   (not in the baseline's structure)")
            for n in tb:
                if n not in t["names"]:
                    print(f"  {n:<24} baseline only {tb[n][0]:11.5g} +- {tb[n][1]:9.3g}")


if __name__ == "__main__":
    main()
