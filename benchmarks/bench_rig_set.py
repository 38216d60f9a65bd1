"""The rig-artefact set (issue 23, "What it must show"): identify and diagnose on logs as a test stand writes them.

Builds every case of tests/rig_set.py in a temporary folder (the lab and generator2, 500 Hz and
1 kHz, the paper's controller and a stiffer one, with and without library effects; each artefact
alone and three or four at once), runs ``tapeid identify DIR --json`` and ``tapeid diagnose DIR
--json`` on each (the command functions, in this process, as a user's command line calls them) and
prints one row per case: what identify selected and whether its structure and parameters are right
(the selection set's tolerances; the sensor gain within 1 %), what the diagnosis's chain holds and
whether it is right (the truth's effects, each parameter within 25 %), whether the two commands
agree (both answer with the same runs used and excluded, or both refuse with one message), and the
largest parameter error in identify's reported standard errors. Then the totals against the
targets (identify right on 95 %, diagnose on 90 %, no disagreement), and each clock case's fit
against the fit of the same simulation with a clean clock (jitter: within 0.2 se; gaps in 3 of
20 runs: within 1 se).

Measured on the 43 datasets (about 26 min on the shared 2-core machine): identify right on 43/43,
diagnose on 40/43, the commands agree on 42/43. Wrong: G5-noise4x (diagnose exits 3, "unexcited",
the median coherence of T 0.28 under its 0.3 gate, where identify answers the 5 ms sensor lag within
0.4 %), G5n-hum60 (60 Hz hum taken for reel 1's eccentricity: reel 1 turns at about 61 Hz), L1ks-combo
(the direct estimator's feedback bias under the stiff loops, a -5 dB dip in u1->V at 2-6 Hz, called
unexplained; the same logs with d logged are diagnosed none; since s8-bias a direct response's miss
within its per-line closed-loop bias bound is a note, not a gap: L1ks-combo none, and L5s-nod,
G5-nod still right, `--cases L5s-nod,G5-nod,L1ks-combo` 3/3 in 52 s). Jittered clocks: the fit is the clean
log's to the last digit; gaps in 3 of 20 runs: within 0.66 se (lab) and 0.50 se (generator2).

Usage: ``python benchmarks/bench_rig_set.py [--cases L5,G5-gaps,...] [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import rig_set as R  # noqa: E402  (tests/ on the path just above)

TARGETS = {"identify": 0.95, "diagnose": 0.90}
#: A clock case's parameters within this many of its clean base's standard errors.
WITHIN_SE = {"jitter-2%": 0.2, "jitter-10%": 0.2, "gaps": 1.0, "stamps": 1.0}


def _effects(effects: dict) -> str:
    return "+".join(f"{k}({','.join(f'{v:.4g}' for v in p.values())})" for k, p in sorted(effects.items())) or "none"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="", help="comma-separated labels (default: all " + str(len(R.CASES)) + ")")
    ap.add_argument("--keep", default="", help="build the datasets in this folder and keep them")
    args = ap.parse_args()
    cases = [R.BY_LABEL[c] for c in args.cases.split(",")] if args.cases else list(R.CASES)
    where = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="tapeid-rigset-"))
    cache, scores, outputs = {}, [], {}
    print(f"{len(cases)} datasets in {where}", flush=True)
    head = (f"{'case':<13}{'gen':<5}{'rate':>5} {'ctrl':<6}{'truth':<46}{'artefacts':<48}{'identify':<36}{'id':>3} "
            f"{'diagnose':<34}{'dg':>4}{'agree':>6}{'max|e|/se':>10}{'s':>6}")
    print(head, flush=True)
    t_all = time.perf_counter()
    for case in cases:
        t0 = time.perf_counter()
        folder = R.build(case, where / case.label, cache)
        t1 = time.perf_counter()
        o = R.run_commands(folder)
        s = R.score(case, o)
        outputs[case.label] = o
        for name in ("identify", "diagnose"):  # beside the dataset, to read a wrong case's answer
            (where / f"{case.label}.{name}.json").write_text(json.dumps(o[name], indent=1))
        scores.append(s)
        ident = "REFUSED" if s.identify_status == "refused" else "+".join(sorted(s.structure)) or "none"
        diag = s.diagnose_status.upper() if s.diagnose_status in ("refused", "declined") else \
            "+".join(sorted(s.chain)) or "none"
        z = s.max_se
        print(f"{case.label:<13}{'lab' if case.generator == 'lab' else 'g2':<5}{case.rate_hz:>5.0f} {case.controller:<6}"
              f"{('REFUSE: ' if case.refused else '') + _effects(case.effects):<46}{','.join(case.artefacts) or '-':<48}"
              f"{ident:<36}{'ok' if s.identify_ok else 'NO':>3} {diag:<34}{'ok' if s.diagnose_ok else 'NO':>4}"
              f"{'yes' if s.agree else 'NO':>6}{'-' if math.isnan(z) else f'{z:.2f}':>10}"
              f"{time.perf_counter() - t1:>6.0f}", flush=True)
        if s.why:
            print(f"{'':<13}  {s.why}", flush=True)
        errs = "  ".join(f"{k} {e:+.3g} ({zz:+.2f} se)" for k, (e, _, _, zz) in s.errors.items())
        if errs:
            print(f"{'':<13}  identify errors: {errs}; built in {t1 - t0:.0f} s", flush=True)
    n = len(scores)
    right_i = sum(s.identify_ok for s in scores)
    right_d = sum(s.diagnose_ok for s in scores)
    agree = sum(s.agree for s in scores)
    print(f"\n{n} datasets ({time.perf_counter() - t_all:.0f} s): identify right {right_i}/{n} = {right_i / n:.1%} "
          f"(target {TARGETS['identify']:.0%}: {'met' if right_i / n >= TARGETS['identify'] else 'NOT met'}); "
          f"diagnose right {right_d}/{n} = {right_d / n:.1%} (target {TARGETS['diagnose']:.0%}: "
          f"{'met' if right_d / n >= TARGETS['diagnose'] else 'NOT met'}); commands agree on {agree}/{n} "
          f"(target all: {'met' if agree == n else 'NOT met'})")
    print("\nclock cases against the same simulation's clean clock (difference in the clean fit's se):")
    for s in scores:
        case = s.case
        clock = [a for a in case.artefacts if a in WITHIN_SE]
        if not case.base or case.base not in outputs or not clock:
            continue
        fit, base = outputs[case.label]["identify"], outputs[case.base]["identify"]
        if fit is None or base is None:
            print(f"  {case.label:<13} vs {case.base}: no fit to compare")
            continue
        diff = R.compared_with_base(fit, base)
        limit = min(WITHIN_SE[a] for a in clock)
        worst = max(abs(v) for v in diff.values())
        same = fit["structure"] == base["structure"]
        print(f"  {case.label:<13} vs {case.base:<5} ({','.join(clock)}): "
              + "  ".join(f"{k} {v:+.3f}" for k, v in diff.items())
              + f"; max {worst:.3f} (limit {limit:g}: {'ok' if worst <= limit and same else 'NOT met'})"
              + ("" if same else f"; structure {fit['structure']} vs {base['structure']}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
