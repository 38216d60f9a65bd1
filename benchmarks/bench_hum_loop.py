"""Mains hum the controller sees (issue 23, item 2): the lab's tension sensor with 50 Hz hum in the loop.

The lab (the calibrated Fig. 4 plant, the paper's controller; 20 noise-injection runs of 1024
samples at 500 Hz, the loop gains and seed of ``datasets/paper-fig4``) run twice on the same noise:
once as it is, once with 20 mN of 50 Hz and 5 mN of 150 Hz added to the tension sensor's noise,
which the tension loop feeds back, so the hum is in the logged T and, through the controller, in
u1 and u2 (correlated with the tension). For each estimator (instrumented: d1, d2 logged; direct:
d dropped) it prints the hum lines the assessment finds, the bands it leaves out, and each
parameter's distance from the hum-free log's, in the standard errors `identify` reports, with the
bands left out (as tapeid does) and, beside it, without (the bands emptied): what the mask buys
when the hum is in the loop.

Usage: ``python benchmarks/bench_hum_loop.py``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path
from types import MappingProxyType

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tapeid.control import load_design  # noqa: E402
from tapeid.ident import assess_dataset, identify  # noqa: E402
from tapeid.lab import PAPER_FIG4_EFFECTS, Lab, noise_injection  # noqa: E402
from tapeid.lab._measurement import NoiseLevels  # noqa: E402 - the sensor noise the lab draws, hum added here

LINES = ((50.0, 0.020), (150.0, 0.005))


def lab_dataset(hum: bool):
    plain = NoiseLevels.draw

    def draw(self, rng, n_runs, n_samples):
        d, n = plain(self, rng, n_runs, n_samples)
        t = np.arange(n_samples) / 500.0
        phase = np.random.default_rng(9).uniform(0, 2 * np.pi, (n_runs, len(LINES)))
        for k, (f, a) in enumerate(LINES):
            n = n + a * np.sin(2 * np.pi * f * t[None, :] + phase[:, k:k + 1])
        return d, n

    if hum:
        NoiseLevels.draw = draw
    try:
        lab = Lab.create(load_design(ROOT / "design" / "paper.toml"), PAPER_FIG4_EFFECTS)
        return noise_injection(lab, seed=2, runs=20, gain_scale=(0.5, 0.5)).dataset  # as datasets/paper-fig4
    finally:
        NoiseLevels.draw = plain


def no_d(ds):
    runs = [dataclasses.replace(r, signals=MappingProxyType({k: v for k, v in r.signals.items()
                                                              if k not in ("d1", "d2")})) for r in ds.runs]
    return dataclasses.replace(ds, runs=tuple(runs))


def main() -> None:
    t0 = time.perf_counter()
    clean, hummed = lab_dataset(False), lab_dataset(True)
    print(f"lab: 2 x 20 runs in {time.perf_counter() - t0:.0f} s")
    for estimator, edit in (("instrumented", lambda d: d), ("direct", no_d)):
        base = identify(edit(clean))
        ds = edit(hummed)
        a = assess_dataset(ds)
        found = ", ".join(f"{h.signal} {h.describe()}" for h in a.hum if h.run is None) or "none"
        print(f"{estimator}: hum found (the runs together): {found}; left out [Hz]: "
              + ", ".join(f"{lo:.1f}-{hi:.1f}" for lo, hi in a.excluded_hz))
        masked = identify(ds, assessment=a)
        unmasked = identify(ds, assessment=dataclasses.replace(a, excluded_hz=()))
        print(f"  clean structure {'+'.join(base.structure)}; masked {'+'.join(masked.structure)}; "
              f"unmasked {'+'.join(unmasked.structure)}")
        print(f"  {'parameter':<20}{'clean':>12}{'+- se':>10}{'masked d/se':>14}{'unmasked d/se':>16}")
        for n in base.fit.names:
            se = base.fit.standard_errors[n]
            row = [f"{(fit.fit.params[n] - base.fit.params[n]) / se:>+14.2f}" if n in fit.fit.params
                   else f"{'absent':>14}" for fit in (masked, unmasked)]
            print(f"  {n:<20}{base.fit.params[n]:>12.5g}{se:>10.2g}{row[0]}  {row[1]}")


if __name__ == "__main__":
    main()
