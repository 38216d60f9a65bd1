"""Wall time and peak memory of ``tapeid identify`` on a shipped 20-run dataset (issue 4: < 600 MB).

    python benchmarks/bench_identify.py [DATASET]

Runs the command in a child process (so that its peak resident set is its own) and prints the
wall time and the child's peak RSS, next to a baseline in the same run: the same child that only
imports tapeid and loads the dataset.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(code: str) -> tuple[float, float]:
    """(wall time [s], peak RSS [MB]) of ``python -c code`` run in a fresh child."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return wall, max(peak, before) / 1024.0  # Linux reports kB


def main() -> None:
    dataset = sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "datasets" / "paper-fig4")
    # the baseline first: ru_maxrss of children is the maximum over all of them so far
    base = child(f"import tapeid.cli; from tapeid.data import load_dataset; load_dataset({dataset!r})")
    full = child(f"import sys; from tapeid.cli import main; sys.exit(main(['identify', {dataset!r}, '--json']))")
    print(f"{'job':<40}{'wall [s]':>10}{'peak RSS [MB]':>15}")
    print(f"{'import tapeid + load the dataset':<40}{base[0]:>10.1f}{base[1]:>15.0f}")
    print(f"{'tapeid identify ' + Path(dataset).name + ' (auto)':<40}{full[0]:>10.1f}{full[1]:>15.0f}")
    print(f"target: peak RSS < 600 MB -> {'met' if full[1] < 600 else 'MISSED'}")


if __name__ == "__main__":
    main()
