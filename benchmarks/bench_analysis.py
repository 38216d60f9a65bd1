"""One analysis for every command (issue 22): ``tapeid identify``, ``diagnose`` and ``report`` on
``datasets/paper-fig4``, today's code against this tree's, side by side in one run.

"Today" is the tree at ``--baseline`` (a git revision, default the commit this work started from),
extracted with ``git archive`` into a temporary folder; "after" is this tree. Each command runs as
a user runs it (a fresh ``python -m tapeid.cli`` process), the two versions interleaved, their
order alternating between repeats, after one untimed warm-up of each (the compiled-model cache on
disk is shared; Python's bytecode cache kept in a temporary folder, as a user's Python keeps it beside
the sources: ``--no-bytecode`` compiles them on every command, as this machine's environment makes it
do). Wall time and the child's CPU time (user + system: less disturbed by other
processes on a shared machine) are printed, the median over the repeats, with the issue's targets.

Run:  python benchmarks/bench_analysis.py [--repeats 3] [--baseline 0725c05] [--dataset datasets/paper-fig4]
      [--no-bytecode]
(about 6 minutes with 3 repeats on two quiet cores)

Measured 2026-12-23, ``--repeats 2``, on the shared 2-core machine (load average 6-8), medians::

    job         today wall  after wall   today cpu   after cpu  issue today   target
    identify         12.3s       12.0s        4.9s        5.0s         5.4s     4.0s
    diagnose         35.4s       23.8s       15.3s        9.3s        17.4s     8.0s
    report           61.4s       38.3s       28.9s       18.9s        34.0s    15.0s

Measured 2026-12-24, ``--repeats 1 --baseline e85e271`` (load average 15-16 on the 2 cores: the wall
times are the machine's, the CPU times the commands')::

    job         today wall  after wall   today cpu   after cpu  issue today   target
    identify         99.6s      105.5s        5.4s        5.6s         5.4s     4.0s
    diagnose        178.1s      191.7s        9.8s       10.0s        17.4s     8.0s
    report          272.2s      185.8s       19.6s       18.5s        34.0s    15.0s

No change of the commands' own work beyond noise (a report written as JSON alone no longer draws its
figures; the default report draws all six). Where the CPU goes (cProfile, one report): the figures'
PNGs about 36 % (constrained layout and tick labels the most), the PDF about 22 % (half of it the
TrueType subsetting of six fonts), the identification's IPOPT solves and the diagnosis's replays
the rest; the engine build is 0.8 s (its serialised form, 350 MB and 5 s to load, is no cache).

Measured 2026-12-24 06:00 UTC after the speed work (branch ``speed``), ``--repeats 1 --baseline e85e271``
(load average 7-10 on the 2 cores; one repeat: a second or so of noise on each CPU figure)::

    job         today wall  after wall   today cpu   after cpu  issue today   target
    identify         16.5s       16.3s        6.4s        6.3s         5.4s     4.0s
    diagnose         28.0s       26.2s       11.1s       10.7s        17.4s     8.0s
    report           56.8s       46.9s       23.1s       21.3s        34.0s    15.0s

Against this branch's start (``--repeats 1 --baseline 8abe4be --jobs diagnose,report``, same hour;
e85e271 -> 8abe4be is other work that made the commands no faster)::

    job         today wall  after wall   today cpu   after cpu  issue today   target
    diagnose         17.1s       14.5s       11.3s        9.6s        17.4s     8.0s
    report           30.6s       28.8s       21.8s       18.9s        34.0s    15.0s

What that work changed, every output the same (``identify`` text and ``diagnose --json`` byte for byte
on the three shipped datasets, the six PNGs of paper-fig4 byte for byte, the PDF's text as pdftotext
reads it): the diagnosis's replays run a compiled sample (``Simulator(compile="sample")``, bit for bit
the VM's numbers) and load their compiled sensitivity steps by key without forming them (the
residual tests of the nominal model and the final chain 3.3 -> about 2.1 s CPU, the chain's
``which`` 1.8 -> 1.2 s); the PDF embeds one TrueType subset per face instead of
two (``ps.fonttype`` sizes matplotlib's subsets; ligatures off), 2.65 -> 2.2 s; the figures' titles
have a fixed height (matplotlib's own placement measures every tick label at each draw), about 7 %
of the figures' drawing; identify and diagnose no longer import tapeid.tune and the report's batch
and writers (about 0.15 s). Left: identify is its 19 IPOPT solves (~2.8 s: ~210 iterations of
~13 ms, 7 ms of which the SX forward derivative of the response polynomials, 1.2 M instructions in
CasADi's VM), the engine build (1.0 s, 0.6 s of it the MX Jacobian) and imports (~1.2 s, of which
~0.5 s compiling tapeid's sources: ``PYTHONDONTWRITEBYTECODE=1`` in the agents' environment).

The diagnosis no longer makes a second selection (it reuses identify's; ``tapeid diagnose`` now
includes the identification, about 5 s of its 9); what is left of the report is mostly the
figures and the PDF (about 8 s CPU of its 19: six PNGs and the pages).

Measured 2026-12-24 08:50 UTC after the second speed work (branch ``speed3``),
``python benchmarks/bench_analysis.py --repeats 1 --baseline e13b953`` (load average 8-9 on the
2 cores; one repeat: about a second of noise on each CPU figure)::

    job         today wall  after wall   today cpu   after cpu  issue today   target
    identify         11.9s        8.8s        5.8s        4.5s         5.4s     4.0s
    diagnose         19.3s       15.9s        8.4s        6.7s        17.4s     8.0s
    report           37.8s       31.6s       14.9s       12.8s        34.0s    15.0s

and at 09:00 UTC with ``--repeats 2`` (medians, load average 7-8; the wall times follow the load,
the report's two "after" walls 25.6 and 26.3 s against 27.3 and 22.7 s)::

    job         today wall  after wall   today cpu   after cpu  issue today   target
    identify          9.3s        7.9s        5.3s        4.4s         5.4s     4.0s
    diagnose         13.7s       11.3s        7.8s        6.4s        17.4s     8.0s
    report           25.0s       25.9s       14.6s       12.6s        34.0s    15.0s

What that work changed (each its own commit, with its measured gain; identify's text output, the
fit's values and diagnose --json the same to the printed digit, tests/test_selection.py,
test_consistency.py, test_identify.py pass): the backward elimination reuses a forward step's
optimum of the same structure (two of paper-fig4's three drop solves, 21 of 215 IPOPT iterations);
the jackknife's 20 leave-one-out FRFs by downdating the LPM normal equations (0.38 -> 0.12 s); the
engine's Jacobians and Hessian with respect to the slots the selection frees (beta, Kt, J_m left
out: 3 of the 14 directions of the forward sweep through the response polynomials, bit for bit the
same columns; the Hessian's Jacobian 9.5-10.2 -> 7.8-8.5 ms an iteration); the two 2 x 4 Bode
figures placed by fixed margins instead of constrained layout (their PNGs 1.46 -> 0.90 and
1.00 -> 0.67 s); one OpenBLAS thread in the command line (the diagnosis's 80 least-squares
projections of its replays 0.64 s CPU -> 0.02 s: OpenBLAS's threads spin on a busy machine).
Tried and left: skipping a lag's second start (or starting only from the lower of its two
starts) when the first settles inside its bounds: the same values, but paper-fig4's final fit
then ends "Solved_To_Acceptable_Level" instead of "Solve_Succeeded" (a printed result: the second
start is the winner's); a cached gradient (IPOPT asks for it twice at each iterate) as a CasADi
Callback: its Python round trip costs what the second evaluation did. Left in identify's 4.5 s:
imports ~1.2 s (about 0.2 s of it compiling tapeid's sources, ``PYTHONDONTWRITEBYTECODE=1`` in
the agents' environment), the engine build ~0.9 s (0.5 s of it the SX forward derivative of the
response polynomials), 17 IPOPT solves ~2.0 s (194 iterations; each ~7 ms of Hessian, ~1 ms of
gradient, asked twice). The targets in CPU time: diagnose and report below theirs, identify
0.4 s above.

Measured 2026-12-24 09:49-09:58 UTC after the third speed work (branch ``speed4``),
``python benchmarks/bench_analysis.py --repeats 2 --baseline e13b953`` (medians; load average
9-11 on the 2 cores, the identify "after" CPU 3.9 and 4.5 s in the two repeats)::

    job         today wall  after wall   today cpu   after cpu  issue today   target
    identify         14.1s       11.0s        5.6s        4.2s         5.4s     4.0s
    diagnose         18.8s       13.8s        7.9s        6.1s        17.4s     8.0s
    report           22.1s       17.3s       14.1s       11.3s        34.0s    15.0s

What that work changed (identify's text and --json byte for byte the same; tests/test_identify.py,
test_selection.py and test_interrupt.py's identify/diagnose stops pass): the engine's solves run
CasADi's iteration callback (the Ctrl-C check) every 8th IPOPT iteration, not at each: each run
of it evaluates the cost's gradient once more (paper-fig4: 457 -> 278 gradients for the same 194
iterates, 0.51-0.54 -> 0.33 s CPU; a Ctrl-C now stops a solve within 8 iterations, ~0.1 s);
identify and diagnose no longer import tapeid.control nor the logs fit (~5 ms: tapeid's own
imports are ~0.1 s of the ~0.45 s, the rest numpy 0.17 s, scipy.linalg/special 0.3 s, of which
~0.12 s is numpy's lazy submodules f2py, testing, ma... that scipy's array-API shim touches with
``hasattr`` on every name of ``dir(numpy)``). Tried and left: the response polynomials' forward
derivative (``fwd11_engine_polynomials``, 875 k SX instructions) compiled to C: a 24 MB source,
gcc -O0 100 s and 3.7 GB to compile, then 3.7 ms a call against ~6 ms in CasADi's VM (no cache
worth a first run of that length); the screen's cost map without its reduced data input (free to
build instead of 0.04 s, but each screen 0.18 s instead of 0.03 s). Left in identify's ~4.0-4.2 s
(quiet load): imports ~0.45 s plus interpreter start, the engine build ~0.7-0.8 s (0.69 s the MX
Jacobian of the residual, most of it forming the SX forward derivative; nlpsol 0.19 s; the
screen's map 0.04-0.08 s), 17 solves ~2.0 s (Hessian 193 x ~7.5 ms = 1.4-1.5 s, gradient 0.33 s,
cost 0.1 s), the FRF, the jackknife and the assessment ~0.4 s.

Measured 2026-12-24 15:42-15:48 UTC after the engine's chain-rule Jacobian (ad469a8),
``python benchmarks/bench_analysis.py --repeats 3 --baseline 0725c05`` (medians; a quiet machine,
load average 1.0-1.6 on the 2 cores; the third repeat's "after" identify 4.6 s when the load rose)::

    job         today wall  after wall   today cpu   after cpu  issue today   target
    identify          4.4s        3.2s        4.7s        3.2s         5.4s     4.0s
    diagnose         13.8s        5.2s       14.6s        5.2s        17.4s     8.0s
    report           28.2s       11.0s       29.0s       10.9s        34.0s    15.0s

Against 320cd19 (the commit before, ``--repeats 3 --baseline 320cd19 --jobs identify``, same
hour): identify 3.8 -> 3.3 s CPU. What changed: the residual's Jacobian by the chain rule through
the response polynomials, their Jacobian the SX Function's own (469 k instructions for the 14
fitted columns, 2.9 ms; CasADi's MX Jacobian pushed 14 forward directions through them, 1.1 M
instructions) and the grid level's forward sweep seeded with its columns; and the whitening as one
product with the block-diagonal Q (one node per direction instead of 64): the Hessian 9.4-11.1 ->
6.9-7.1 ms an iteration, the cost's gradient 3.0 -> 2.9 ms, the cost itself ~2 ms either way (the
response on the grid, not the whitening, is its cost). Identify's text and values the same to the printed digit
(the values within 1e-12 relative); paper-fig4's final fit now ends "Solved_To_Acceptable_Level"
(its cost settled to 1e-10) where it ended "Solve_Succeeded".
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _record import record  # benchmarks/_record.py, beside this script

ROOT = Path(__file__).resolve().parents[1]
#: The issue's table: today's figures and the targets [s].
TARGETS = {"report": (34.0, 15.0), "diagnose": (17.4, 8.0), "identify": (5.4, 4.0)}


def command(job: str, dataset: str, out: Path) -> list[str]:
    if job == "report":
        return ["report", dataset, "-o", str(out), "-q", "--overwrite"]
    return [job, dataset, "--json", "-q"]


def child_env(tree: Path, pycache: Path | None) -> dict[str, str]:
    """The environment of a command importing ``tree``'s tapeid; with ``pycache``, Python keeps its
    compiled sources there, as a user's Python does beside them (this machine's environment sets
    ``PYTHONDONTWRITEBYTECODE=1``, and every command then compiled tapeid's sources again: ~0.2 s)."""
    env = dict(os.environ, PYTHONPATH=str(tree), MPLBACKEND="Agg")
    if pycache is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(pycache)  # (outside both trees: nothing written into them)
    return env


def timed(tree: Path, argv: list[str], pycache: Path | None = None) -> tuple[float, float, int]:
    """(wall [s], child CPU [s], exit status) of ``python -m tapeid.cli argv`` importing ``tree``'s tapeid."""
    env = child_env(tree, pycache)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # -P: no current folder on sys.path (with -m it would come before PYTHONPATH: this tree's tapeid
    # would be imported for "today" too)
    rc = subprocess.run([sys.executable, "-P", "-m", "tapeid.cli", *argv], cwd=ROOT, env=env,
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, rc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", default="0725c05", help="git revision of today's code")
    ap.add_argument("--dataset", default="datasets/paper-fig4")
    ap.add_argument("--jobs", default="identify,diagnose,report")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="the commands compile tapeid's sources every time (PYTHONDONTWRITEBYTECODE as this machine "
                         "sets it), not from Python's bytecode cache as on a user's machine")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="tapeid-bench-analysis-"))
    pycache = None if args.no_bytecode else work / "pycache"
    try:
        base = work / "baseline"
        base.mkdir()
        archive = subprocess.run(["git", "archive", args.baseline, "tapeid"], cwd=ROOT, capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive.stdout, check=True)
        trees = {"today": base, "after": ROOT}
        jobs = [j.strip() for j in args.jobs.split(",") if j.strip()]
        results: dict[tuple[str, str], list[tuple[float, float]]] = {}
        for job in jobs:
            for name, tree in trees.items():  # warm-up: the compiled-model cache, the OS's file cache
                check = subprocess.run([sys.executable, "-P", "-c", "import tapeid; print(tapeid.__file__)"],
                                       cwd=ROOT, env=child_env(tree, pycache), capture_output=True,
                                       text=True).stdout.strip()
                if job == jobs[0]:
                    print(f"  {name}: {check}", flush=True)
                timed(tree, command(job, args.dataset, work / f"warm-{name}"), pycache)
        for k in range(args.repeats):
            for job in jobs:
                order = list(trees.items()) if k % 2 == 0 else list(trees.items())[::-1]
                for name, tree in order:
                    wall, cpu, rc = timed(tree, command(job, args.dataset, work / f"out-{name}"), pycache)
                    results.setdefault((job, name), []).append((wall, cpu))
                    print(f"  repeat {k + 1} {job:<9} {name:<6} wall {wall:6.1f} s  cpu {cpu:6.1f} s  exit {rc}",
                          flush=True)
        print(f"\n`tapeid JOB {args.dataset}`, median of {args.repeats} (today = {args.baseline}, after = this tree)")
        print(f"{'job':<10}{'today wall':>12}{'after wall':>12}{'today cpu':>12}{'after cpu':>12}"
              f"{'issue today':>13}{'target':>9}")
        figures: dict = {"repeats": args.repeats, "baseline": args.baseline, "bytecode": pycache is not None}
        for job in jobs:
            tw = statistics.median(w for w, _ in results[(job, "today")])
            aw = statistics.median(w for w, _ in results[(job, "after")])
            tc = statistics.median(c for _, c in results[(job, "today")])
            ac = statistics.median(c for _, c in results[(job, "after")])
            issue, target = TARGETS.get(job, (float("nan"), float("nan")))
            print(f"{job:<10}{tw:>11.1f}s{aw:>11.1f}s{tc:>11.1f}s{ac:>11.1f}s{issue:>12.1f}s{target:>8.1f}s")
            figures[job] = {"today_wall_s": tw, "after_wall_s": aw, "today_cpu_s": tc, "after_cpu_s": ac,
                            "target_s": target}
        print(f"load average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())} (2 cores)")
        record("bench_analysis", sys.argv[1:], figures)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
