"""Speed and scale of ``tapeid report``: serial against a process pool, memory per worker, runs per dataset.

Task: N datasets (default 24) of 20 noise-injection runs x 1024 samples (the linear synthetic
transport of ``tests/test_report.py``: K = 2000 N/m, D = 2 N s/m, 4 ms delay, noise injected at
both inputs), each reported in full (validate, FRF, K/D/tau fit, figures, HTML, PDF, JSON).

Prints
- wall time of the batch with ``--jobs 1`` and ``--jobs 2`` and the speed-up (target >= 1.7x on
  2 free cores);
- peak resident memory of each worker process (target < 1 GB);
- time per dataset against the runs per dataset (10, 20, 40) with a straight-line fit (growth
  should be linear in the runs: reading and the FRF are O(runs); the fit and the figures are
  independent of them).

Run:  python benchmarks/bench_report.py [--datasets 24] [--runs 10,20,40] [--per-size 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ.setdefault("MPLBACKEND", "Agg")

from test_report import make_dataset  # noqa: E402  (the tests' synthetic transport)

from tapeid.report import Settings, run_batch  # noqa: E402


def batch(paths, out, jobs):
    t0 = time.perf_counter()
    res = run_batch(paths, out, Settings(), jobs=jobs, force=True)
    wall = time.perf_counter() - t0
    if res.failures:
        raise SystemExit(f"{res.failures} dataset(s) failed: "
                         + "; ".join(e["error"] for e in res.index["datasets"] if e["status"] != "ok"))
    return wall, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", type=int, default=24)
    ap.add_argument("--runs", default="10,20,40", help="runs per dataset for the scaling table")
    ap.add_argument("--per-size", type=int, default=2, help="datasets per size in the scaling table")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-report-") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        paths = [make_dataset(root / "data" / f"drive-{i:02d}", seed=100 + i, n_runs=20) for i in range(args.datasets)]
        print(f"{args.datasets} datasets of 20 runs x 1024 samples written in {time.perf_counter() - t0:.1f} s")
        w1, r1 = batch(paths, root / "out1", 1)
        w2, r2 = batch(paths, root / "out2", 2)
        print(f"\n{'jobs':>4} {'wall [s]':>9} {'per dataset [s]':>16}")
        print(f"{1:>4} {w1:>9.1f} {w1 / len(paths):>16.2f}")
        print(f"{2:>4} {w2:>9.1f} {w2 / len(paths):>16.2f}")
        print(f"speed-up --jobs 2 over --jobs 1: {w1 / w2:.2f}x (target >= 1.7x); time per dataset inside a "
              f"worker: {np.mean([o['seconds'] for o in r1.outcomes]):.2f} s serial, "
              f"{np.mean([o['seconds'] for o in r2.outcomes]):.2f} s with 2 workers; "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} (other processes count)")
        peak = defaultdict(float)
        for o in r2.outcomes:
            peak[o["pid"]] = max(peak[o["pid"]], o["peak_rss_mb"])
        print("peak memory per worker (--jobs 2): " + ", ".join(f"pid {p}: {m:.0f} MB" for p, m in sorted(peak.items()))
              + f" (target < 1024 MB); serial process: {max(o['peak_rss_mb'] for o in r1.outcomes):.0f} MB")
        sizes = [int(x) for x in args.runs.split(",")]
        per = []
        print(f"\n{'runs':>5} {'time per dataset [s]':>21}")
        for n in sizes:
            ps = [make_dataset(root / f"size-{n}" / f"drive-{k}", seed=500 + k, n_runs=n) for k in range(args.per_size)]
            _, res = batch(ps, root / f"out-size-{n}", 1)
            t = float(np.mean([o["seconds"] for o in res.outcomes]))
            per.append(t)
            print(f"{n:>5} {t:>21.2f}")
        slope, icpt = np.polyfit(sizes, per, 1)
        pred = np.polyval([slope, icpt], sizes)
        print(f"straight line: {icpt:.2f} s + {slope * 1e3:.1f} ms per run; largest deviation "
              f"{np.max(np.abs(pred - per)) / np.mean(per) * 100:.1f}% of the mean")


if __name__ == "__main__":
    main()
