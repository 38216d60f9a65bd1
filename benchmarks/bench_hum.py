"""Mains hum, a tension offset and a drift are harmless (issue 23, item 2): found, left out, same answer.

``datasets/paper-fig4`` (the lab, the paper's controller: 20 noise-injection runs of 1024 samples at
500 Hz) with sensor artefacts added to its logged columns (the controller does not see them), each
run with its own phase:

* ``hum 50``: 3 mN at 50 Hz and 1 mN at 100 and 150 Hz in T;
* ``hum 50 strong``: 20 mN at 50 Hz, 5 mN at 100 and 150 Hz in T;
* ``hum 60``: 10 mN at 60 Hz and 3 mN at 120 Hz in T, 20 mV at 60 Hz in u1;
* ``offset+drift``: T reads 20 mN high and drifts by 10 mN/s in every run;
* ``hum 50 strong, unmasked``: the strong hum with the assessment's bands emptied (what the mask buys);
* ``clean, hum bands out``: the clean log with the ``hum 50`` bands left out (what losing those lines
  alone costs);
* ``hum 50 strong, direct`` (and ``unmasked``): the strong hum with d1, d2 dropped, so the paper's
  direct estimator, where the hum the controller sees is correlated between u and T; its distance
  is from the clean log's direct fit.

For each: the hum lines the assessment finds (the runs together), the bands it leaves out, the
offset and drift notes; the identification (structure, each parameter's distance from the clean
log's in the standard errors ``identify`` reports) and, with ``--diagnose``, the diagnosis (best
effect, chain, verdict) through the one analysis (`tapeid.diagnose.analyse`). The baseline is the
clean log (0).

Usage: ``python benchmarks/bench_hum.py [--diagnose] [--cases hum50,offset...]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from types import MappingProxyType

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tapeid.data import load_dataset  # noqa: E402
from tapeid.diagnose import analyse  # noqa: E402
from tapeid.ident import assess_dataset, identify  # noqa: E402

SOURCE = ROOT / "datasets" / "paper-fig4"


def with_added(ds, add, seed: int = 5):
    """``ds`` with ``add(rng, t, signals)`` applied to each run's signals (a dict, edited in place)."""
    rng = np.random.default_rng(seed)
    runs = []
    for r in ds.runs:
        s = {k: np.array(v) for k, v in r.signals.items()}
        add(rng, np.asarray(r.t), s)
        runs.append(dataclasses.replace(r, signals=MappingProxyType(s)))
    return dataclasses.replace(ds, runs=tuple(runs))


def sines(lines):
    """``add`` of sinusoids ``[(signal, f_hz, amplitude), ...]``, each run and line its own phase."""
    def add(rng, t, s):
        for name, f, a in lines:
            s[name] = s[name] + a * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    return add


def no_d(add):
    """``add`` and then d1, d2 dropped (the direct estimator)."""
    def edit(rng, t, s):
        if add is not None:
            add(rng, t, s)
        s.pop("d1")
        s.pop("d2")
    return edit


STRONG = [("T", 50.0, 20e-3), ("T", 100.0, 5e-3), ("T", 150.0, 5e-3)]
#: the bands of ``hum 50`` (HUM_HALF_WIDTH_LINES = 4 lines of 1024 at 500 Hz either side of each line)
HUM50_BANDS = tuple((f - 4 * 500 / 1024, f + 4 * 500 / 1024) for f in (50.0, 100.0, 150.0))


def offset_drift(rng, t, s):
    s["T"] = s["T"] + 0.020 + 0.010 * (t - t[0])


#: key: (label, what is added, the bands forced (None: the assessment's), the baseline: "clean" or "direct")
CASES = {
    "hum50": ("hum 50", sines([("T", 50.0, 3e-3), ("T", 100.0, 1e-3), ("T", 150.0, 1e-3)]), None, "clean"),
    "hum50strong": ("hum 50 strong", sines(STRONG), None, "clean"),
    "hum60": ("hum 60", sines([("T", 60.0, 10e-3), ("T", 120.0, 3e-3), ("u1", 60.0, 20e-3)]), None, "clean"),
    "offset": ("offset+drift", offset_drift, None, "clean"),
    "unmasked": ("hum 50 strong, unmasked", sines(STRONG), (), "clean"),
    "bands": ("clean, hum bands out", None, HUM50_BANDS, "clean"),
    "direct": ("hum 50 strong, direct", no_d(sines(STRONG)), None, "direct"),
    "directunmasked": ("hum 50 strong, direct, unmasked", no_d(sines(STRONG)), (), "direct"),
}


def run_case(ds, bands, diagnose: bool):
    a = assess_dataset(ds)
    if bands is not None:
        a = dataclasses.replace(a, excluded_hz=tuple(bands))
    t0 = time.perf_counter()
    if diagnose and bands is None:
        an = analyse(ds)
        ident, diag = an.identification, an.diagnosis
    else:
        ident, diag = identify(ds, assessment=a), None
    return a, ident, diag, time.perf_counter() - t0


def describe(a) -> str:
    hum = [h for h in a.hum if h.run is None] or list(a.hum)
    lines = ", ".join(f"{h.signal} {h.describe()}" for h in hum) or "none"
    per_run = sum(h.run is not None for h in a.hum)
    bands = ", ".join(f"{lo:.1f}-{hi:.1f}" for lo, hi in a.excluded_hz) or "none"
    codes = [f.code for r in a.runs for f in r.findings]
    return (f"hum found: {lines} ({per_run} per-run line(s)); left out [Hz]: {bands}; notes: "
            f"{codes.count('tension_offset')} offset, {codes.count('tension_drift')} drift")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diagnose", action="store_true", help="also diagnose (the one analysis)")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated, of " + ", ".join(CASES))
    args = ap.parse_args()
    clean_ds = load_dataset(SOURCE)
    a0, clean, diag0, dt = run_case(clean_ds, None, args.diagnose)
    keys = args.cases.split(",")
    direct = None
    if any(CASES[k][3] == "direct" for k in keys):
        direct = run_case(with_added(clean_ds, no_d(None)), None, False)[1]
        print("clean, direct (baseline of the direct cases): " + ", ".join(
            f"{n} = {direct.fit.params[n]:.6g} +- {direct.fit.standard_errors[n]:.3g}" for n in direct.fit.names)
            + f"; structure {'+'.join(direct.structure)}")
    names = list(clean.fit.names)
    print(f"clean (baseline): {describe(a0)}")
    print(f"  structure {'+'.join(clean.structure)}; " + ", ".join(
        f"{n} = {clean.fit.params[n]:.6g} +- {clean.fit.standard_errors[n]:.3g}" for n in names)
        + f"; {len(clean.engine[0].freqs)} lines; {dt:.0f} s")
    if diag0 is not None:
        print(f"  diagnosis: best {diag0.best}, chain {'+'.join(diag0.chain) or 'none'}, explained {diag0.explained}")
    print(f"{'case':<26}{'structure':<40}{'lines':>6}  " + "".join(f"{'d' + n + '/se':>22}" for n in names))
    for key in keys:
        label, add, bands, base_name = CASES[key]
        base = direct if base_name == "direct" else clean
        ds = with_added(clean_ds, add) if add is not None else clean_ds
        a, ident, diag, dt = run_case(ds, bands, args.diagnose)
        same = ident.structure == base.structure
        row = "".join(f"{(ident.fit.params[n] - base.fit.params[n]) / base.fit.standard_errors[n]:>+22.3f}"
                      if n in ident.fit.params and n in base.fit.params else f"{'absent':>22}" for n in names)
        print(f"{label:<26}{'+'.join(ident.structure) + ('' if same else ' (differs)'):<40}"
              f"{len(ident.engine[0].freqs):>6}  {row}   {dt:.0f} s")
        print(f"  {describe(a)}")
        if diag is not None:
            print(f"  diagnosis: best {diag.best}, chain {'+'.join(diag.chain) or 'none'}, explained {diag.explained}"
                  f" (clean: {diag0.best}, {'+'.join(diag0.chain) or 'none'}, {diag0.explained})")


if __name__ == "__main__":
    main()
