"""Time to collect the test suite (``python -m pytest --collect-only -q``), against a baseline tree in the same run.

The baseline is another commit of this repository (default 0725c05, the tree before issue 22's collection
work); it and this tree (its tracked files as they are now, uncommitted edits included) are exported with
``git archive`` into a temporary folder, so that neither finds compiled modules cached by an earlier run. Both
are collected in turns, ``--repeats`` times each, each in a fresh interpreter with its own tree on
``PYTHONPATH``. Printed per tree: the collection time pytest reports ("N tests collected in X s"), the wall
time of the whole command (start-up and the plugins' summaries included) and the CPU time of the process
(user + system: on a shared machine the figure that depends least on the load), medians and minima.
``--bytecode`` lets Python cache compiled modules (after a warm-up run), which an environment with
``PYTHONDONTWRITEBYTECODE=1`` forbids: there every run compiles tapeid and rewrites the tests' asserts again.

Run:  python benchmarks/bench_collect.py [--baseline REF] [--repeats 3] [--bytecode]
Target: pytest's collection time under 3 s (16 s in issue 22).
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _record import record  # benchmarks/_record.py, beside this script

ROOT = Path(__file__).resolve().parents[1]
COMMAND = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"]


def collect_once(tree: Path, bytecode: bool) -> tuple[int, float, float, float]:
    """``(tests, pytest's collection s, wall s, CPU s)`` of one collection of ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    if bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(COMMAND, cwd=tree, env=env, capture_output=True, text=True).stdout
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    found = re.search(r"(\d+) tests? collected in ([\d.]+)s", out)
    if found is None:
        raise SystemExit(f"{tree}: no 'N tests collected in X s' in pytest's output:\n{out[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return int(found[1]), float(found[2]), wall, cpu


def export(ref: str, folder: Path) -> Path:
    """The tracked files of commit ``ref`` in ``folder``."""
    folder.mkdir()
    archive = subprocess.run(["git", "archive", ref], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="0725c05", help="git ref of the baseline tree (default 0725c05)")
    parser.add_argument("--repeats", type=int, default=3, help="collections of each tree (default 3)")
    parser.add_argument("--bytecode", action="store_true", help="let Python cache compiled modules (warm-up first)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        # `git stash create` makes a commit of the uncommitted edits without touching the tree (empty: none)
        now = subprocess.run(["git", "stash", "create"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
        trees = {f"baseline {args.baseline}": export(args.baseline, Path(tmp) / "baseline"),
                 "this tree": export(now.strip() or "HEAD", Path(tmp) / "now")}
        if args.bytecode:
            for tree in trees.values():
                collect_once(tree, True)
        runs: dict[str, list[tuple[int, float, float, float]]] = {name: [] for name in trees}
        for _ in range(args.repeats):
            for name, tree in trees.items():
                runs[name].append(collect_once(tree, args.bytecode))
    cache = "on" if args.bytecode else f"PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r}"
    print(f"python -m pytest --collect-only -q, {args.repeats} runs per tree in turns; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; bytecode cache: {cache}")
    load = os.getloadavg()[0]
    print(f"{'tree':24s} {'tests':>5s}  {'pytest s (median, min)':>22s}  {'wall s':>14s}  {'CPU s':>14s}")
    for name, rows in runs.items():
        cols = list(zip(*rows))
        figures = "  ".join(f"{statistics.median(c):6.2f} {min(c):6.2f}" for c in cols[1:])
        print(f"{name:24s} {cols[0][0]:5d}  {figures}")
    # the tree's name, not the baseline's ref, keys the figures (the ref is in the command line)
    record("bench_collect", sys.argv[1:], {
        ("baseline" if name.startswith("baseline") else "this tree"): {
            "tests": rows[0][0], "pytest_s": statistics.median(r[1] for r in rows),
            "wall_s": statistics.median(r[2] for r in rows), "cpu_s": statistics.median(r[3] for r in rows)}
        for name, rows in runs.items()} | {"load_at_end": round(load, 1)})


if __name__ == "__main__":
    main()
