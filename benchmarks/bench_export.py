"""The exported C controller against the Python runtime (issue 26, item 3).

``tapeid export --design design/paper.toml`` into a temporary folder; its controller.c and
replay.c compiled with the system's cc (``-std=c99 -Wall -Wextra -Werror -O2``); every logged run
of tests/test_export.py's ``C_RUNS`` (the three start-ups of datasets/paper-startup, two
noise-injection runs of datasets/paper-fig4) replayed through the C step and through
`tapeid.control.ControllerRuntime` (CasADi, double precision) from the same start. Prints, per
run, the largest difference of the commands beside the tolerance (1e-4 V), and the time per step
of each.

Run:  python benchmarks/bench_export.py
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_export import C_TOLERANCE_V, c_against_runtime  # noqa: E402

from tapeid.cli import main  # noqa: E402


def run() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ctl"
        if main(["export", "--design", str(ROOT / "design" / "paper.toml"), "-o", str(out), "-q"]) != 0:
            raise SystemExit("tapeid export failed")
        t0 = time.perf_counter()
        rows = c_against_runtime(out)
        wall = time.perf_counter() - t0
    print(f"{'run':<22} {'samples':>7} {'largest |u_C - u_runtime| [V]':>30} {'tolerance [V]':>14}")
    for r in rows:
        print(f"{r['run']:<22} {len(r['u_c']):>7} {r['largest_v']:>30.3g} {C_TOLERANCE_V:>14.0e}")
    worst = max(r["largest_v"] for r in rows)
    print(f"largest over all runs: {worst:.3g} V ({'within' if worst <= C_TOLERANCE_V else 'OUTSIDE'} the tolerance);"
          f" compile + both replays {wall:.1f} s")


if __name__ == "__main__":
    run()
