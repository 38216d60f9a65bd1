"""The figures a benchmark run printed, kept as data for README.md's check (tools/readme_figures.py).

A benchmark whose figures README.md quotes ends with `record(name, argv, figures)`: it writes
``benchmarks/records/NAME.json``, one entry per command line (the arguments as given), holding the
commit it ran on (taken at its start; and whether the tree then had uncommitted changes), the UTC time, the machine's load
and the figures. ``python tools/readme_figures.py --records`` and tests/test_readme.py compare the
README's text with the last recorded run of each command line, and say so: a benchmark takes
minutes, so these figures are those of its last run, not recomputed by the test suite (rerun the
benchmark, commit its record and the README together).
"""

from __future__ import annotations

import datetime
import json
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "benchmarks" / "records"


def _git(*args: str) -> str:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


#: The commit the benchmark runs on, taken when it starts (this module is imported at its start).
_COMMIT = _git("rev-parse", "--short", "HEAD") or None
# (records/ itself left out: an earlier benchmark's record written since the commit is no change to the code)
_UNCOMMITTED = bool(_git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)benchmarks/records"))


def record(name: str, argv: list[str], figures: dict) -> Path:
    """Keep ``figures`` (plain numbers and words, nested dicts) of benchmark ``name`` run with ``argv``."""
    path = RECORDS / f"{name}.json"
    doc = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    doc.setdefault("benchmark", f"benchmarks/{name}.py")
    runs = doc.setdefault("runs", {})
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    runs[" ".join(argv)] = {
        "commit": _COMMIT,
        "uncommitted_changes": _UNCOMMITTED,
        "utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "load_1min": None if load is None else round(load, 2),
        "cpus": os.cpu_count(),
        "figures": figures,
    }
    RECORDS.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n", encoding="utf-8")
    tmp.replace(path)
    print(f"(figures kept in {path.relative_to(ROOT)} for README.md's check)")
    return path
