"""Speed and scale of ``tapeid report`` (issue 7): serial against a process pool, memory per worker,
runs per dataset, and a batch with bad datasets among good ones.

Task: a fleet of N datasets (default 24) made by the virtual lab, each a drive with an effect drawn
as the blind check draws them (`tapeid.diagnose.draw_case`; 20 noise-injection runs of
1024 samples and a steady run, `lab_generator`), of which three are bad: one with a corrupt CSV
cell, one folder that is not a dataset, one unexcited dataset. Every good dataset is reported in
full (validate, FRF, auto-selected fit, diagnosis, figures, HTML, PDF, JSON).

Prints
- wall time of the batch with ``--jobs 1`` and ``--jobs 2`` and the speed-up (target >= 1.7x on
  2 free cores), and whether the two indexes agree;
- the failures the index names with their reasons (expected: the three bad ones; 21 reports of 24) and
  the exit code of ``tapeid report`` on the same folder (expected: 3);
- peak resident memory of each worker process (target < 1 GB);
- time per dataset against the runs per dataset (10, 20, 40; noise-injection datasets of the
  nominal lab) with a
  straight-line fit (reading, the FRF and the diagnosis's replay grow with the runs; the fit and
  the figures do not).

Run:  python benchmarks/bench_report.py [--datasets 24] [--runs 10,20,40] [--per-size 2] [--scaling-only]
(about 35 minutes on two quiet cores; other processes on the machine distort the speed-up)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")

from tapeid.artefacts import write_dataset_folder
from tapeid.cli import main as tapeid_main
from tapeid.control import find_design, load_design
from tapeid.data import load_dataset
from tapeid.diagnose import NOISE_GAINS, draw_case, lab_generator
from tapeid.ident import estimate_frf
from tapeid.lab import DATASET_DIGITS, Lab, noise_injection
from tapeid.report import Settings, run_batch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from _record import record  # noqa: E402  (benchmarks/_record.py, beside this script)
from test_report import make_dataset  # noqa: E402  (the tests' synthetic transport, for the unexcited one)


def bad_positions(n: int) -> dict[int, str]:
    """Where the three bad datasets sit in a fleet of ``n`` (5, 12 and 19 of 24)."""
    return {round(0.22 * n): "corrupt", round(0.5 * n): "notes", round(0.8 * n): "unexcited"}


def make_fleet(root: Path, n: int, seed: int) -> tuple[list[Path], dict[str, str]]:
    """``n`` dataset folders (three bad, at `bad_positions`); returns the paths and the truth of each drive."""
    rng = np.random.default_rng(seed)
    bad = bad_positions(n)
    paths, truth = [], {}
    for i in range(n):
        name = f"drive-{i:02d}"
        path = root / name
        kind = bad.get(i)
        if kind is None or kind == "corrupt":
            effect, params = draw_case(rng)
            write_dataset_folder(lab_generator(effect, params, seed=1000 + i), path)
            truth[name] = effect
        if kind == "corrupt":
            run = path / "run-03.csv"
            lines = run.read_text().splitlines()
            cells = lines[9].split(",")
            cells[2] = "0.1.3"  # a cell of data row 9
            lines[9] = ",".join(cells)
            run.write_text("\n".join(lines) + "\n")
        elif kind == "notes":
            path.mkdir(parents=True)
            (path / "readme.txt").write_text("bench notes: not a dataset\n")
        elif kind == "unexcited":
            make_dataset(path, seed=i, excite=False, n_runs=20)
        paths.append(path)
    return paths, truth


def batch(paths, out, jobs):
    t0 = time.perf_counter()
    res = run_batch(paths, out, Settings(), jobs=jobs, force=True)
    return time.perf_counter() - t0, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", type=int, default=24)
    ap.add_argument("--runs", default="10,20,40", help="runs per dataset for the scaling table")
    ap.add_argument("--per-size", type=int, default=2, help="datasets per size in the scaling table")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--scaling-only", action="store_true", help="only the runs-per-dataset table")
    args = ap.parse_args()
    if args.datasets < 4:
        raise SystemExit("--datasets must be at least 4 (three of them are bad)")
    tmp = Path(tempfile.mkdtemp(prefix="bench-report-"))
    try:
        figures = {} if args.scaling_only else fleet(tmp, args)
        figures["scaling"] = scaling(tmp, args)
        record("bench_report", sys.argv[1:], figures)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def fleet(tmp: Path, args) -> dict:
    """The batch of `make_fleet` with --jobs 1 and 2, its failures, memory and the CLI's exit code."""
    t0 = time.perf_counter()
    paths, truth = make_fleet(tmp / "data", args.datasets, args.seed)
    effects = defaultdict(int)
    for e in truth.values():
        effects[e] += 1
    print(f"{args.datasets} lab datasets written in {time.perf_counter() - t0:.0f} s (effects: "
          + ", ".join(f"{k} {v}" for k, v in sorted(effects.items())) + "; bad: "
          + ", ".join(f"drive-{i:02d} {k}" for i, k in bad_positions(args.datasets).items()) + ")")
    w1, r1 = batch(paths, tmp / "out1", 1)
    w2, r2 = batch(paths, tmp / "out2", 2)
    n_ok = sum(e["status"] == "ok" for e in r2.index["datasets"])
    print(f"\n{'jobs':>4} {'wall [s]':>9} {'per dataset [s]':>16} {'reports':>8} {'failures':>9}")
    for jobs, w, r in ((1, w1, r1), (2, w2, r2)):
        ok = sum(e["status"] == "ok" for e in r.index["datasets"])
        print(f"{jobs:>4} {w:>9.1f} {w / len(paths):>16.2f} {ok:>8} {r.failures:>9}")
    print(f"speed-up --jobs 2 over --jobs 1: {w1 / w2:.2f}x (target >= 1.7x); time per dataset inside a "
          f"worker: {np.mean([o['seconds'] for o in r1.outcomes]):.1f} s serial, "
          f"{np.mean([o['seconds'] for o in r2.outcomes]):.1f} s with 2 workers; "
          f"{os.cpu_count()} CPUs, load average now {os.getloadavg()[0]:.1f} (other processes count)")
    # (each entry's next steps name their -o inside the report's own folder: out1 and out2 told apart)
    same = (json.dumps(r1.index["datasets"]).replace("out1/", "OUT/")
            == json.dumps(r2.index["datasets"]).replace("out2/", "OUT/"))
    print(f"--jobs 1 and --jobs 2 indexes equal (but for the output folder's name in the suggested commands): {same}")
    print(f"\n{n_ok} reports; failures named in the index:")
    for e in r2.index["datasets"]:
        if e["status"] != "ok":
            print(f"  {e['dataset']}: {e['status']}: {e.get('error')}")
    peak = defaultdict(float)
    for o in r2.outcomes:
        if o["pid"] is not None:
            peak[o["pid"]] = max(peak[o["pid"]], o["peak_rss_mb"])
    print("peak memory per worker (--jobs 2): " + ", ".join(f"pid {p}: {m:.0f} MB" for p, m in sorted(peak.items()))
          + f" (target < 1024 MB); serial process: {max(o['peak_rss_mb'] for o in r1.outcomes):.0f} MB")
    # the CLI on the same folder: the 21 reports are up to date (skipped), the three bad ones redone
    t = time.perf_counter()
    code = tapeid_main(["report", *map(str, paths), "-o", str(tmp / "out2"), "--jobs", "2", "--quiet"])
    index = json.loads((tmp / "out2" / "index.json").read_text())
    print(f"`tapeid report DATASETS -o OUT --jobs 2` rerun: exit code {code} (expected: the number of failures, 3) in "
          f"{time.perf_counter() - t:.1f} s; index lists {len(index['datasets'])} datasets")
    return {"datasets": len(paths), "wall_jobs1_s": w1, "wall_jobs2_s": w2, "speedup": w1 / w2, "reports": n_ok,
            "failures": r2.failures, "indexes_equal": same,
            "failed": sorted(e["dataset"] for e in r2.index["datasets"] if e["status"] != "ok"),
            "peak_mb_per_worker": sorted(peak.values()), "exit_code": code}


def scaling(tmp: Path, args) -> dict:
    """Time per dataset against its number of runs; the O(runs) part (reading, the FRF) apart."""
    sizes = [int(x) for x in args.runs.split(",")]
    # the nominal lab (no effect): every size gets the same diagnosis path (answer `none`),
    # so the table shows how the time grows with the runs alone
    lab = Lab.create(load_design(find_design()))
    # one untimed report first: the first in a process pays the first use of the compiled steps and
    # of matplotlib's fonts (the 10-run size came out slower than the 20-run one without it)
    warm = tmp / "warm-up" / "drive"
    write_dataset_folder(noise_injection(lab, seed=499, runs=sizes[0], gain_scale=NOISE_GAINS, name="drive").dataset,
                         warm, digits=DATASET_DIGITS)
    batch([warm], tmp / "out-warm-up", 1)
    per, io = [], []
    print(f"\n{'runs':>5} {'time per dataset [s]':>21} {'read + FRF [s]':>15} {'peak RSS [MB]':>14}")
    for n in sizes:
        ps = []
        for k in range(args.per_size):
            p = tmp / f"size-{n}" / f"drive-{k}"
            res = noise_injection(lab, seed=500 + k, runs=n, gain_scale=NOISE_GAINS, name=p.name)
            write_dataset_folder(res.dataset, p, digits=DATASET_DIGITS)
            ps.append(p)
        _, res = batch(ps, tmp / f"out-size-{n}", 1)
        if res.failures:
            raise SystemExit(f"scaling dataset failed: {res.index['datasets']}")
        t = float(np.mean([o["seconds"] for o in res.outcomes]))
        per.append(t)
        t1 = time.perf_counter()
        for path in ps:  # the stages whose work grows with the runs: read and validate, the FRF
            estimate_frf(load_dataset(path))
        io.append((time.perf_counter() - t1) / len(ps))
        print(f"{n:>5} {t:>21.1f} {io[-1]:>15.3f} {max(o['peak_rss_mb'] for o in res.outcomes):>14.0f}")
    line = {}
    for label, y in (("whole report", per), ("read + FRF", io)):
        slope, icpt = np.polyfit(sizes, y, 1)
        pred = np.polyval([slope, icpt], sizes)
        deviation = np.max(np.abs(pred - np.asarray(y))) / np.mean(y) * 100
        print(f"{label}: straight line {icpt:.3g} s + {slope * 1e3:.3g} ms per run; largest deviation "
              f"{deviation:.1f}% of the mean")
        line[label] = {"intercept_s": float(icpt), "per_run_s": float(slope), "deviation_pct": float(deviation)}
    return {"runs": sizes, "per_dataset_s": per, "read_frf_s": io, "line": line}


if __name__ == "__main__":
    main()
