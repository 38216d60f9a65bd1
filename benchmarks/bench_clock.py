"""Accuracy of `identify` on logs whose clock is not clean: gaps and jittered stamps ("Clocks" of the format).

``datasets/paper-fig4`` (20 noise-injection runs of 1024 samples at 500 Hz) with its CSV time columns
perturbed: two samples lost in 3 (and 6) of the runs, each at its own place, and every stamp jittered
by up to 2 % and 10 % of a sample. For each, prints the fitted parameters' distance from the clean
log's, in the standard errors `identify` reports (the larger of the Fisher and the between-runs
jackknife) and, beside it, in the Fisher errors alone; the baseline is the clean log itself (0).
A gapped noise-injection run's segments are shorter than the 1024 samples of the whole runs; the
FRF takes each on its own DFT lines, and the reader keeps the ones of at least half that length
(`tapeid.data`'s ``min_noise_segment``; the others are in `Dataset.findings`): ``runs`` and ``s used``
are the noise-injection runs and seconds the FRF combines (before the estimator took runs of unequal
lengths: 17 runs, 34.8 s with gaps in 3 runs; 14 runs, 28.7 s with gaps in 6).

Usage: ``python benchmarks/bench_clock.py [--seed 7]``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tapeid.data import load_dataset  # noqa: E402
from tapeid.ident import identify  # noqa: E402

SOURCE = ROOT / "datasets" / "paper-fig4"


def perturbed(dest: Path, edit) -> Path:
    """A copy of paper-fig4 whose run files went through ``edit(run_number, lines)``."""
    shutil.copytree(SOURCE, dest)
    for p in sorted(dest.glob("run-*.csv")):
        lines = p.read_text().splitlines()
        p.write_text("\n".join(edit(int(p.stem[-2:]), lines)) + "\n")
    return dest


def gaps(runs):
    def edit(i, lines):
        k = 200 + 30 * i
        return lines[:k] + lines[k + 2:] if i in runs else lines
    return edit


def jitter(fraction, seed):
    rng = np.random.default_rng(seed)

    def edit(i, lines):
        return [lines[0]] + [f"{float(x.split(',', 1)[0]) + rng.uniform(-fraction, fraction) / 500:.9f},"
                             + x.split(",", 1)[1] for x in lines[1:]]
    return edit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        cases = {"clean (baseline)": SOURCE,
                 "gaps in 3 of 20 runs": perturbed(Path(d) / "g3", gaps((3, 9, 15))),
                 "gaps in 6 of 20 runs": perturbed(Path(d) / "g6", gaps((1, 4, 7, 10, 13, 16))),
                 "jitter 2 % of a sample": perturbed(Path(d) / "j2", jitter(0.02, args.seed)),
                 "jitter 10 % of a sample": perturbed(Path(d) / "j10", jitter(0.10, args.seed))}
        fits = {}
        for name, folder in cases.items():
            t0 = time.perf_counter()
            ds = load_dataset(folder)
            fits[name] = (ds, identify(ds), time.perf_counter() - t0)
    _, clean, _ = fits["clean (baseline)"]
    names = list(clean.fit.names)
    print(f"paper-fig4, structure {', '.join(clean.structure)}; clean: "
          + ", ".join(f"{n} = {clean.fit.params[n]:.6g} +- {clean.fit.standard_errors[n]:.3g}" for n in names))
    print(f"{'case':<26}{'runs':>5}{'s used':>8}  " + "".join(f"{n:>22}" for n in names) + f"{'time':>8}")
    print(f"{'':<26}{'':>5}{'':>8}  " + "".join(f"{'se (Fisher se)':>22}" for _ in names))
    for name, (ds, fit, dt) in fits.items():
        cells = []
        for n in names:
            diff = fit.fit.params[n] - clean.fit.params[n]
            se, sf = clean.fit.standard_errors[n], clean.fit.se_fisher[clean.fit.names.index(n)]
            cells.append(f"{diff / se:+.3f} ({diff / sf:+.3f})")
        same = "" if fit.structure == clean.structure else f"  structure {', '.join(fit.structure)}"
        noise = ds.runs_of_kind("noise_injection")
        used = sum(r.n_samples for r in noise) / ds.sample_rate_hz
        print(f"{name:<26}{len(noise):>5}{used:>8.2f}  " + "".join(f"{c:>22}" for c in cells)
              + f"{dt:>7.1f}s{same}")


if __name__ == "__main__":
    main()
