"""Writes notebooks/05-sim-to-real.ipynb (unexecuted); the test suite executes it."""
from pathlib import Path

import nbformat as nbf

nb = nbf.v4.new_notebook()
md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
nb.cells = [
    md("""# 05 — The sim-to-real gap: the paper's own story, diagnosed

The paper found its run-time plant far from its model (Fig. 4: 22 Hz instead of 47 Hz, 128 deg of lag instead of 65)
and explained it by hand: *"the resonant frequency shifting was attributed to air entrainment"*, *"the steep phase
drop ... could be the result of a combination of propagation delays and unmodeled dynamics"*. `tapeid diagnose` does
this from the data: **where** the nominal model (the dataset's `[plant]` table) misses, **which** effect of the library
(`../shared/spec/diagnosis.md`) explains it (each fitted, scored with a penalised likelihood ratio, chained greedily),
and **how far** the gap shrinks. The diagnosis never reads the dataset's `[truth]`; this notebook does, afterwards,
to score it. Then a small blind check."""),
    code("""%matplotlib inline
import json
from functools import partial
from pathlib import Path

from IPython.display import display

from tapeid.data import load_dataset
from tapeid.diagnose import diagnose, lab_generator, plot_channels, plot_residual_spectrum, plot_shrink, run_blindcheck

ROOT = Path.cwd().parent
ds = load_dataset(ROOT / "datasets" / "paper-fig4")
d = diagnose(ds)
report = d.to_json()
print(d.summary())"""),
    md("## Where the nominal model misses"),
    code("""for w in report["where"][:12]:
    band = w.get("band_hz") or w.get("window_s")
    print(f"{w['channel']:>6} {w['quantity']:>10} {str(band):>22}: {w['size']:.3g} {w['unit']}")
display(plot_channels(d))"""),
    md("""### Is the gap real? The residual tests

A good model on noisy data must not be flagged. Besides the response's own covariance, the classical residual tests
(Ljung; MATLAB `resid`) judge it: the measured inputs replayed through the model, the tension residual tested for
whiteness (Ljung-Box, 25 lags) and each channel's residual for independence from the *injected* signal (the motor
inputs are correlated with the noise through the feedback; the injection is not), at the 1 % level. A channel's
frequency gaps are reported only when its independence test fails."""),
    code("""for label, t in report["residual_tests"].items():
    print(f"{label} model:")
    for c in t["channels"]:
        i, w = c["independence"], c["whiteness"]
        white = f"whiteness Q = {w['statistic']:9.1f} (dof {w['dof']}, p = {w['p_value']:.2g})" if w else "whiteness not tested"
        print(f"  {c['channel']}: independence S = {i['statistic']:8.1f} (dof {i['dof']}, p = {i['p_value']:.2g}) "
              f"{'FAIL' if c['flagged'] else 'pass'};  {white}")"""),
    md("## Which effects, in a chain, and how far each closes the gap"),
    code("""chain = report["chain"]
print(f"misfit measure: {report['misfit_measure']}")
for step in chain["steps"]:
    print(f"+ {step['effect']:<18} misfit {step['misfit_before']:8.2f} -> {step['misfit_after']:7.2f}   shrink {step['shrink']:.1%}")
print(f"chain: misfit {chain['misfit_before']:.1f} -> {chain['misfit_after']:.2f} (shrink {chain['shrink']:.1%}); "
      f"u->T relative gap {chain['gap_uT_rel_rms_before']:.2f} -> {chain['gap_uT_rel_rms_after']:.3f} "
      f"(shrink {chain['gap_uT_shrink']:.1%})")
truth = ds.truth["reported"]          # read only now, to score the answer
for effect, params in chain["params"].items():
    print(f"  {effect:<18} fitted {json.dumps({k: round(v, 6) for k, v in params.items()})}   truth {json.dumps(truth.get(effect))}")
print("testable:", ", ".join(report["testable"]))
for effect, why in report["untestable"].items():
    print(f"untestable: {effect}: {why}")
display(plot_shrink(d))
display(plot_residual_spectrum(d))"""),
    md("""## A blind check

The lab makes datasets with an effect drawn at random (or none) at a magnitude drawn from a stated range, the
`[truth]` table is stripped, and the diagnosis is scored (`tapeid blindcheck --cases 24 --seed 1` runs the full
check; `benchmarks/bench_diagnose.py` records it: 24/24 on the lab and on the independent generator)."""),
    code("""bc = run_blindcheck(3, seed=11, generator=partial(lab_generator, design=ROOT / "design" / "paper.toml"))
print(bc.summary())"""),
]
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, Path(__file__).resolve().parents[1] / "05-sim-to-real.ipynb")
