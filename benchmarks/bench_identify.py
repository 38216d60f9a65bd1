"""Speed and memory of the fitting engine, next to the previous engine in the same run; the selection table.

    python benchmarks/bench_identify.py [--dataset DATASET] [--selection N] [--seed S]

Each job runs in a fresh child process (its wall time and peak resident set are its own):

* ``import tapeid`` and loading the dataset;
* ``tapeid identify DATASET --json`` with the automatic structure selection, and with the fixed
  structure ``--fit K,D,tau,sensor_lag,amplifier_lag``;
* in one process: the automatic identification of DATASET, then of a second dataset on the same
  grid (``datasets/nominal-noise``): the engine is built once, so the second costs only its solves;
* the baseline: the previous engine (`FrequencyDomainFit`, one CasADi build per structure, retired
  by issue 22 item 4 and run from its last commit's tree, `_baseline`), K, D, tau and then each lag
  by a likelihood-ratio test, as `identify` did.

``--selection N`` also prints the structure-selection table of N cases (tests/selection_set.py:
the lab and generator2, single effects and pairs, two operating points).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _baseline import baseline_tree
from _record import record

ROOT = Path(__file__).resolve().parents[1]

TIMED = """
import json, sys, time
t0 = time.perf_counter()
{body}
print(json.dumps(out))
"""

BASELINE = """
from scipy import stats
from tapeid.data import load_dataset
from tapeid.ident import FrequencyDomainFit, estimate_frf, operating_point_of
ds = load_dataset({dataset!r}); op = operating_point_of(ds); frf = estimate_frf(ds)
def fit(names):
    return FrequencyDomainFit(names, fmin=2.0, fmax=150.0, hold=1 / ds.sample_rate_hz).fit(frf, ds.plant, op).result_
chosen = ["K", "D", "tau"]; res = fit(chosen)
for name in ("sensor_lag", "amplifier_lag"):
    trial = fit(chosen + [name])
    if 2 * (res.cost - trial.cost) > stats.chi2.isf(1e-3, 1):
        chosen.append(name); res = trial
out = {{"wall": time.perf_counter() - t0, "structure": chosen, "K": res.params["K"],
        "ratio": 2 * res.cost / res.dof}}
"""

SECOND = """
from tapeid.ident import identify
a = identify({dataset!r}); t1 = time.perf_counter()
b = identify({second!r}); t2 = time.perf_counter()
out = {{"first": t1 - t0, "second": t2 - t1, "structure": list(a.structure), "second_structure": list(b.structure)}}
"""


PEAK = "\nimport resource as _r, sys as _s; print('PEAK', _r.getrusage(_r.RUSAGE_SELF).ru_maxrss, file=_s.stderr)"


def child(code: str, capture: bool = False, cwd: Path = ROOT) -> tuple[float, float, dict | None]:
    """(wall [s], its own peak RSS [MB], parsed JSON stdout or None) of ``python -c code`` in a fresh
    child working in ``cwd`` (whose ``tapeid/`` it imports)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code + PEAK], check=True, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = float(proc.stderr.strip().splitlines()[-1].split()[1]) / 1024.0  # Linux reports kB
    doc = json.loads(proc.stdout.strip().splitlines()[-1]) if capture else None
    return wall, peak, doc


def cli(args: list[str]) -> str:
    return f"from tapeid.cli import main; rc = main({args!r})"


def selection_table(n: int, seed: int) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    import selection_set as S  # noqa: E402  (the tests' case maker)

    from tapeid.ident import identify

    scores = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in S.draw_cases(n, seed):
            path = S.make_case(case, Path(tmp) / case.label)
            t0 = time.perf_counter()
            scores.append(S.score(case, identify(path, jackknife=False), time.perf_counter() - t0))
            print(S.table(scores[-1:]).splitlines()[1], flush=True)
    print(S.table(scores))
    print(f"mean identify time per case {sum(s.seconds for s in scores) / len(scores):.2f} s (engine built once)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=str(ROOT / "datasets" / "paper-fig4"))
    ap.add_argument("--second", default=str(ROOT / "datasets" / "nominal-noise"))
    ap.add_argument("--selection", type=int, default=0, help="also print the selection table of N cases")
    ap.add_argument("--seed", type=int, default=1)
    argv = sys.argv[1:]
    a = ap.parse_args(argv)
    name = Path(a.dataset).name
    rows = []
    w, m, _ = child(f"import tapeid.cli; from tapeid.data import load_dataset; load_dataset({a.dataset!r})")
    rows.append(("import tapeid + load the dataset", w, m, "", "<= 1.5 s"))
    w, m, _ = child(cli(["identify", a.dataset, "--json"]))
    rows.append((f"tapeid identify {name} (automatic)", w, m, "", "<= 8 s, <= 600 MB"))
    w, m, _ = child(cli(["identify", a.dataset, "--json", "--fit", "K,D,tau,sensor_lag,amplifier_lag"]))
    rows.append((f"tapeid identify {name} --fit (fixed)", w, m, "", "<= 3 s"))
    w, m, doc = child(TIMED.format(body=SECOND.format(dataset=a.dataset, second=a.second)), capture=True)
    rows.append((f"in one process: {name} (automatic)", doc["first"], m, "+".join(doc["structure"]), ""))
    rows.append((f"  then {Path(a.second).name} (automatic)", doc["second"], m,
                 "+".join(doc["second_structure"]) or "nominal", "<= 2 s"))
    with baseline_tree() as tree:
        w, m, doc = child(TIMED.format(body=BASELINE.format(dataset=str(Path(a.dataset).resolve()))), capture=True,
                          cwd=tree)
    rows.append((f"baseline: previous engine, {name} (automatic)", doc["wall"], m,
                 "+".join(doc["structure"]), f"K {doc['K']:.1f}, 2V/nu {doc['ratio']:.3f}"))
    print(f"{'job':<52}{'wall [s]':>10}{'peak RSS [MB]':>15}  structure / note")
    for label, wall, peak, structure, note in rows:
        print(f"{label:<52}{wall:>10.2f}{peak:>15.0f}  {structure} {note}")
    figures = {key: {"wall_s": round(wall, 3), "peak_mb": round(peak, 1), "structure": structure}
               for key, (_, wall, peak, structure, _) in zip(
                   ("import", "automatic", "fixed", "first_in_process", "second_in_process", "baseline"), rows)}
    figures["baseline"]["note"] = rows[-1][4]
    record("bench_identify", argv, figures)
    if a.selection:
        selection_table(a.selection, a.seed)


if __name__ == "__main__":
    main()
